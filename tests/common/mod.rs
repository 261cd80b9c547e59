//! Helpers shared by the integration tests that start nodes: the binary, a private network
//! namespace per test run, node processes that die with the test, waiting on them, and the
//! rclpy peer (tests/ros_peer.py).
#![allow(dead_code)] // each test file uses a different subset

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

/// The ipiv binary under test.
pub fn ipiv() -> PathBuf {
    assert_cmd::cargo::cargo_bin("ipiv")
}

/// True inside a private network namespace; otherwise re-runs `test` in one (and returns
/// false, so the caller returns: the re-run's result is asserted here). Inside, the test's
/// time is written to `IPIV_TEST_TIMES` when it ends, pass or fail ([`TestClock`]).
pub fn in_netns(test: &str) -> bool {
    if std::env::var("IPIV_IN_NETNS").as_deref() == Ok("1") {
        TestClock::start(test);
        return true;
    }
    let out = Command::new(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/netns"))
        .arg(std::env::current_exe().unwrap())
        .args(["--exact", test, "--nocapture"])
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{test} failed inside its network namespace:\n{text}"
    );
    // A test name that drifted from its function's would run nothing there, and pass.
    assert!(
        text.contains("test result: ok. 1 passed"),
        "{test} did not run inside its network namespace (no such test?):\n{text}"
    );
    false
}

/// The time of the test running on this thread (libtest runs each test on a thread of its
/// own), appended as `SECONDS<TAB>BINARY<TAB>TEST` to the file `IPIV_TEST_TIMES`
/// names when the thread ends (`tests/run` sets it and prints the slowest after the run). A
/// file, not stderr: libtest's output capture may be gone by the time a thread-local drops.
pub struct TestClock {
    test: String,
    started: Instant,
}

thread_local! {
    static CLOCK: std::cell::RefCell<Option<TestClock>> = const { std::cell::RefCell::new(None) };
}

impl TestClock {
    fn start(test: &str) {
        if std::env::var_os("IPIV_TEST_TIMES").is_none() {
            return;
        }
        let clock = TestClock {
            test: test.to_string(),
            started: Instant::now(),
        };
        CLOCK.with(|c| *c.borrow_mut() = Some(clock));
    }
}

impl Drop for TestClock {
    fn drop(&mut self) {
        use std::io::Write;
        let Some(path) = std::env::var_os("IPIV_TEST_TIMES") else {
            return;
        };
        let binary = std::env::current_exe()
            .ok()
            .and_then(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
            .map(|s| s.rsplit_once('-').map_or(s.clone(), |(b, _)| b.to_string()))
            .unwrap_or_default();
        let line = format!(
            "{:.1}\t{binary}\t{}\n",
            self.started.elapsed().as_secs_f64(),
            self.test
        );
        // (one write of one short line: lines of tests ending together do not interleave)
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(path)
        {
            let _ = f.write_all(line.as_bytes());
        }
    }
}

/// A loopback TCP port free a moment ago (for a live view's address).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A node process that is killed when the test ends, pass or fail.
pub struct Node(Child);

impl std::ops::Deref for Node {
    type Target = Child;
    fn deref(&self) -> &Child {
        &self.0
    }
}

impl std::ops::DerefMut for Node {
    fn deref_mut(&mut self) -> &mut Child {
        &mut self.0
    }
}

impl From<Child> for Node {
    fn from(c: Child) -> Self {
        Node(c)
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

pub fn node(domain: u16, args: &[&str], stderr: Option<&Path>) -> Node {
    let mut c = Command::new(ipiv());
    c.args(args)
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("RUST_LOG", "warn,rustdds=error")
        .stdin(Stdio::null());
    if let Some(p) = stderr {
        c.stderr(std::fs::File::create(p).unwrap());
    }
    Node(c.spawn().unwrap())
}

pub fn wait_exit(c: &mut Child, within: Duration) -> std::process::ExitStatus {
    let deadline = Instant::now() + within;
    loop {
        if let Some(s) = c.try_wait().unwrap() {
            return s;
        }
        if Instant::now() > deadline {
            let _ = c.kill();
            panic!("process did not exit within {within:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Starts `tests/ros_peer.py MODE OUT ARGS…` with rclpy's environment (target/rosenv/env.sh).
pub fn peer(domain: u16, mode: &str, out: &Path, args: &[&str], log: &Path) -> Node {
    let env = std::env::var("IPIV_ROS_ENV").expect(
        "IPIV_ROS_ENV is unset: run the tests with tests/run, which sets up rclpy (tests/ros-env)",
    );
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/ros_peer.py");
    let child = Command::new("bash")
        .arg("-c")
        .arg(r#"source "$1" && shift && exec python "$@""#)
        .arg("peer")
        .arg(env)
        .arg(script)
        .arg(mode)
        .arg(out)
        .args(args)
        .env("ROS_DOMAIN_ID", domain.to_string())
        .stdin(Stdio::null())
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .unwrap();
    Node::from(child)
}

/// Waits for a peer to finish; its stderr is in the failure message.
pub fn finish(p: &mut Node, log: &Path) {
    let status = wait_exit(p, Duration::from_secs(120));
    assert!(
        status.success(),
        "peer failed: {}",
        std::fs::read_to_string(log).unwrap_or_default()
    );
}

pub fn interrupt(c: &mut Child) -> std::process::ExitStatus {
    kill(Pid::from_raw(c.id() as i32), Signal::SIGINT).unwrap();
    wait_exit(c, Duration::from_secs(10))
}

/// Runs `ipiv run ARGS --json DIR/run.json` on `domain` (no bag unless ARGS has --record);
/// asserts it succeeded; returns its stdout and the JSON document.
pub fn run_node_set(domain: u16, args: &[&str], dir: &Path) -> (String, serde_json::Value) {
    try_run_node_set(domain, args, dir).unwrap_or_else(|text| panic!("{text}"))
}

/// [`run_node_set`], its failure returned: the command, its stdout and its stderr.
pub fn try_run_node_set(
    domain: u16,
    args: &[&str],
    dir: &Path,
) -> Result<(String, serde_json::Value), String> {
    let json = dir.join("run.json");
    let mut c = Command::new(ipiv());
    c.env("ROS_DOMAIN_ID", domain.to_string())
        .arg("run")
        .args(args);
    if !args.contains(&"--record") {
        c.arg("--no-record");
    }
    // (a launcher that does not end within its own --timeout-s and a minute fails the test
    // instead of holding the test run)
    let limit = args
        .iter()
        .position(|a| *a == "--timeout-s")
        .and_then(|i| args.get(i + 1)?.parse::<u64>().ok())
        .unwrap_or(600)
        + 60;
    let (out_path, err_path) = (dir.join("run.stdout"), dir.join("run.stderr"));
    let mut child = c
        .arg("--json")
        .arg(&json)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out_path).unwrap())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(limit);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break Some(s);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stdout = std::fs::read_to_string(&out_path).unwrap_or_default();
    let stderr = std::fs::read_to_string(&err_path).unwrap_or_default();
    match status {
        Some(s) if s.success() => {}
        Some(_) => return Err(format!("ipiv run {args:?}: {stdout}\n{stderr}")),
        None => {
            return Err(format!(
                "ipiv run {args:?} did not exit within {limit} s (killed): {stdout}\n{stderr}"
            ))
        }
    }
    let doc = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    Ok((stdout, doc))
}

/// A run document's per-seed returns.
pub fn returns_by_seed(doc: &serde_json::Value) -> BTreeMap<u64, f64> {
    doc["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| (e["seed"].as_u64().unwrap(), e["return"].as_f64().unwrap()))
        .collect()
}

/// The offline evaluation's per-seed (return, flagged steps).
pub fn offline(method: &str, sigma: f64, seeds: u32, dir: &Path) -> BTreeMap<u64, (f64, u32)> {
    offline_with(method, sigma, seeds, dir, &[])
}

/// [`offline`] with more `ipiv eval` arguments (another checkpoint, say).
pub fn offline_with(
    method: &str,
    sigma: f64,
    seeds: u32,
    dir: &Path,
    extra: &[&str],
) -> BTreeMap<u64, (f64, u32)> {
    let csv = dir.join(format!("{method}-{sigma}.csv"));
    let seeds = seeds.to_string();
    let sigma = sigma.to_string();
    let args = [
        &["--methods", method, "--seeds", &seeds][..],
        extra,
        &["--sigma", &sigma],
    ];
    eval_to_csv(&args.concat(), &csv);
    csv_columns(&csv, &["return", "flagged_steps"])
        .into_iter()
        .map(|(seed, f)| (seed, (f[0].parse().unwrap(), f[1].parse().unwrap())))
        .collect()
}

/// Runs `ipiv eval ARGS --csv CSV`, which must succeed.
pub fn eval_to_csv(args: &[&str], csv: &Path) {
    let out = Command::new(ipiv())
        .arg("eval")
        .args(args)
        .arg("--csv")
        .arg(csv)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "ipiv eval {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The columns `names` of an `ipiv eval --csv` file, per seed.
pub fn csv_columns(csv: &Path, names: &[&str]) -> BTreeMap<u64, Vec<String>> {
    let text = std::fs::read_to_string(csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let at = |name: &str| {
        header
            .iter()
            .position(|&h| h == name)
            .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
    };
    let (seed, cols): (usize, Vec<usize>) = (at("seed"), names.iter().map(|n| at(n)).collect());
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[seed].parse().unwrap(),
                cols.iter().map(|&c| f[c].to_string()).collect(),
            )
        })
        .collect()
}

/// The plant-flagged steps per seed of the CSV [`offline_with`] wrote for `method` at `sigma`.
pub fn offline_plant_flags(method: &str, sigma: f64, dir: &Path) -> BTreeMap<u64, u64> {
    offline_column(method, sigma, dir, "plant_flagged_steps")
        .into_iter()
        .map(|(k, v)| (k, v.parse().unwrap()))
        .collect()
}

/// Column `name` of the offline CSV [`offline_with`] wrote, by seed (as text: empty where the
/// episode has none).
pub fn offline_column(method: &str, sigma: f64, dir: &Path, name: &str) -> BTreeMap<u64, String> {
    csv_columns(&dir.join(format!("{method}-{sigma}.csv")), &[name])
        .into_iter()
        .map(|(seed, mut f)| (seed, f.remove(0)))
        .collect()
}

/// The child of `parent` running `ipiv NAME` (only this test's: its parent is the test's own
/// process), if there is one.
pub fn child_named(parent: u32, name: &str) -> Option<i32> {
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: i32 = e.file_name().to_str()?.parse().ok()?;
        let stat = std::fs::read_to_string(e.path().join("stat")).ok()?;
        // pid (comm) state ppid …: the fields after the last ')'.
        let ppid: u32 = stat
            .rsplit(')')
            .next()?
            .split_whitespace()
            .nth(1)?
            .parse()
            .ok()?;
        let cmd = std::fs::read_to_string(e.path().join("cmdline")).ok()?;
        (ppid == parent && cmd.split('\0').nth(1) == Some(name)).then_some(pid)
    })
}
