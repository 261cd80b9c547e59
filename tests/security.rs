//! DDS Security over the real node set: a secured lockstep run (`ipiv run --secure`, its
//! keystore made on first use) reproduces the plain run seed for seed while participants that
//! do not belong try to join it — this test's own plain participant publishing commands and
//! reading every topic, a plain recorder and a recorder whose identity comes from another CA
//! — and none of them receives a sample of the node set's topics; a capture of its traffic
//! holds no plain text of its diagnostics; on the real-time clock it keeps its deadlines while a
//! plain rclpy participant pushes the cart and hears nothing; bad keystores are refused by name.
//!
//! Runs inside a private loopback-only network namespace (`tests/netns`), on domains of its
//! own.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;

use common::{finish, in_netns, ipiv, peer, run_node_set};
use ipiv::ros::framework::context::DdsOptions;
use ipiv::ros::framework::runtime;
use ipiv::wire::msgs::{CartPoleState, Command as Cmd, Diagnostics, Header};
use ipiv::wire::topics;

/// The timing tests (deadline misses on the real-time clock) run alone in this binary: beside
/// the other secured runs on a 2-core machine a respawn's misses rose from ≤ 2 to 3 once.
static TIMING: std::sync::RwLock<()> = std::sync::RwLock::new(());

/// Held by a test that measures deadlines: no other test of this binary runs meanwhile.
fn alone() -> std::sync::RwLockWriteGuard<'static, ()> {
    TIMING.write().unwrap_or_else(|e| e.into_inner())
}

/// Held by every other test: they run side by side, but not beside a timing test.
fn beside_others() -> std::sync::RwLockReadGuard<'static, ()> {
    TIMING.read().unwrap_or_else(|e| e.into_inner())
}

/// True in a process of `test`'s own; otherwise runs `test` alone in a new process of this
/// test binary (asserting it passed) and returns false.
fn in_own_process(test: &str) -> bool {
    if std::env::var("IPIV_OWN_PROCESS").as_deref() == Ok(test) {
        return true;
    }
    let out = Command::new(std::env::current_exe().unwrap())
        .args([test, "--exact", "--nocapture", "--test-threads", "1"])
        .env("IPIV_OWN_PROCESS", test)
        .output()
        .unwrap();
    assert!(
        out.status.success() && String::from_utf8_lossy(&out.stdout).contains("1 passed"),
        "{test} in its own process:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    false
}

/// Per seed: the return, the flagged steps and the alternative steps.
fn episodes(doc: &serde_json::Value) -> BTreeMap<u64, (f64, u64, u64)> {
    doc["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            let n = |k: &str| e[k].as_u64().unwrap();
            (
                n("seed"),
                (
                    e["return"].as_f64().unwrap(),
                    n("flagged_steps"),
                    n("alternative_steps"),
                ),
            )
        })
        .collect()
}

/// `ipiv record` on `domain` for `seconds`, with `env`; its stdout (the per-topic counts).
fn recorder(domain: u16, out: &Path, seconds: u32, env: &[(&str, String)]) -> std::process::Child {
    let mut c = Command::new(ipiv());
    c.env("ROS_DOMAIN_ID", domain.to_string())
        .env("RUST_LOG", "error,rustdds=off")
        .args(["record", "--out"])
        .arg(out)
        .args(["--duration-s", &seconds.to_string()])
        .envs(env.iter().map(|(k, v)| (*k, v.as_str())))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c.spawn().unwrap()
}

/// The counts a recorder printed for the node set's data topics.
fn recorded(child: std::process::Child) -> (BTreeMap<String, u64>, String) {
    let out = child.wait_with_output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let mut counts = BTreeMap::new();
    for t in topics::ALL {
        let key = format!("{} ", t.name);
        if let Some(i) = text.find(&key) {
            let n: String = text[i + key.len()..]
                .chars()
                .take_while(char::is_ascii_digit)
                .collect();
            counts.insert(t.name.to_string(), n.parse().unwrap());
        }
    }
    (counts, text)
}

/// A thread that runs until stopped, and what it returns then.
struct Background<T> {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<T>,
}

impl<T: Send + 'static> Background<T> {
    /// Runs `work`, which should return once the flag it is given is set.
    fn spawn(work: impl FnOnce(&std::sync::atomic::AtomicBool) -> T + Send + 'static) -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let s = stop.clone();
        let thread = std::thread::spawn(move || work(&s));
        Self { stop, thread }
    }

    /// Stops it; what it returned.
    fn stop(self) -> T {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().unwrap()
    }
}

/// The environment that runs a process in `enclave` of `keystore`, enforced.
fn secured_env(keystore: &Path, enclave: &str) -> Vec<(&'static str, String)> {
    vec![
        ("ROS_SECURITY_ENABLE", "true".to_string()),
        ("ROS_SECURITY_STRATEGY", "Enforce".to_string()),
        ("ROS_SECURITY_KEYSTORE", keystore.display().to_string()),
        ("ROS_SECURITY_ENCLAVE_OVERRIDE", enclave.to_string()),
    ]
}

/// `ipiv run ARGS --no-record` on `domain` with RustDDS's access-control decisions logged (its
/// secure discovery's INFO: whom each node set participant rejected, and why): the run
/// document and the node set's stderr.
fn run_logging_access(domain: u16, args: &[&str], dir: &Path) -> (serde_json::Value, String) {
    let json = dir.join("run.json");
    let out = Command::new(ipiv())
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env(
            "RUST_LOG",
            "warn,rustdds=error,rustdds::discovery::secure_discovery=info",
        )
        .arg("run")
        .args(args)
        .args(["--no-record", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "ipiv run {args:?}: {stderr}");
    let doc = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    (doc, stderr)
}

/// Counts, until stopped, the samples `sub` receives. (Taken as they come: a reader's samples
/// are gone once their writer's participant has left, so counting after a run finds none
/// even where the run reached it.)
fn listener<M: serde::de::DeserializeOwned + Send + 'static>(
    sub: ros2_client::Subscription<M>,
) -> Background<u64> {
    Background::spawn(move |stop| {
        let mut n = 0u64;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            match sub.take() {
                Ok(Some(_)) => n += 1,
                _ => std::thread::sleep(Duration::from_millis(1)),
            }
        }
        n
    })
}

/// A participant of this process (secured as `security::configure` set it, if at all) on
/// `domain`, pushing the cart with `action` at every step of two episodes and counting the
/// states it receives, until stopped. (Fields drop in order: the node before its spinner,
/// the spinner before the context.)
struct Intruder {
    pusher: Background<u64>,
    states: Background<u64>,
    _node: ros2_client::Node,
    _spinner: runtime::ServiceThread,
    _ctx: ipiv::ros::framework::context::Participant,
}

impl Intruder {
    fn start(domain: u16, name: &str, action: u8) -> Self {
        let ctx = DdsOptions {
            domain_id: domain,
            localhost_only: true,
            discovery_timeout_s: None,
        }
        .context()
        .unwrap();
        let mut node =
            ipiv::ros::framework::context::node(&ctx, name, ros2_client::NodeOptions::new())
                .unwrap();
        let command_pub = runtime::publisher::<Cmd>(&ctx, &mut node, topics::COMMAND).unwrap();
        let state_sub =
            runtime::subscription::<CartPoleState>(&ctx, &mut node, topics::STATE).unwrap();
        let spinner = runtime::spawn_spinner(&mut node).unwrap();
        Self {
            pusher: pusher(command_pub, 2, action),
            states: listener(state_sub),
            _node: node,
            _spinner: spinner,
            _ctx: ctx,
        }
    }

    /// The commands it sent and the states it heard.
    fn stop(self) -> (u64, u64) {
        (self.pusher.stop(), self.states.stop())
    }
}

/// Publishes, every 100 ms until stopped, a command `action` for every step of `episodes`
/// episodes (an intruder trying to drive the cart whatever step it is at); the commands sent.
fn pusher(publisher: ros2_client::Publisher<Cmd>, episodes: u32, action: u8) -> Background<u64> {
    Background::spawn(move |stop| {
        let mut sent = 0u64;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            for episode in 0..episodes {
                for step in 0..500 {
                    let c = Cmd::new(Header::default(), episode, step, action.into());
                    let _ = publisher.publish(c);
                    sent += 1;
                }
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        sent
    })
}

#[test]
fn a_secured_run_reproduces_the_plain_run_and_outsiders_get_nothing() {
    let _timing = beside_others();
    if !in_netns("a_secured_run_reproduces_the_plain_run_and_outsiders_get_nothing") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let keystore = dir.path().join("keystore");
    let noisy = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv-noisy");
    let args = [
        "--episodes",
        "3",
        "--sigma",
        "0.3",
        "--ipiv",
        noisy,
        "--hold",
        "10",
        "--timeout-s",
        "180",
    ];
    // The outsiders, on the run's domain: this test's participant, then a plain recorder and
    // one whose identity and permissions come from another CA (a keystore of its own).
    let d = 92;
    let dds = DdsOptions {
        domain_id: d,
        localhost_only: true,
        discovery_timeout_s: None,
    };
    let ctx = dds.context().unwrap();
    let _spinner;
    let mut me =
        ipiv::ros::framework::context::node(&ctx, "intruder", ros2_client::NodeOptions::new())
            .unwrap();
    let command_pub = runtime::publisher::<Cmd>(&ctx, &mut me, topics::COMMAND).unwrap();
    // (no reader of the commands here: it would read this participant's own)
    let listen = |me: &mut ros2_client::Node| {
        let state = runtime::subscription::<CartPoleState>(&ctx, me, topics::STATE).unwrap();
        let obs = runtime::subscription::<CartPoleState>(&ctx, me, topics::OBSERVATION).unwrap();
        let diag = runtime::subscription::<Diagnostics>(&ctx, me, topics::DIAGNOSTICS).unwrap();
        [listener(state), listener(obs), listener(diag)]
    };
    let heard = listen(&mut me);
    _spinner = runtime::spawn_spinner(&mut me).unwrap();
    // The plain run first, on the same domain: this participant hears every topic of it.
    let (_, plain) = run_node_set(d, &args, dir.path());
    let plain = episodes(&plain);
    assert_eq!(plain.len(), 3);
    let heard_plain = heard.map(Background::stop);
    assert!(heard_plain.iter().all(|&n| n > 0), "{heard_plain:?}");
    let heard = listen(&mut me);

    let foreign = dir.path().join("foreign");
    let made = Command::new(ipiv())
        .args(["keystore", "create"])
        .arg(&foreign)
        .output()
        .unwrap();
    assert!(made.status.success(), "{made:?}");
    // (the recorders of the secured run: made again if it has to run once more)
    let recorders = |attempt: u32| {
        let plain = recorder(d, &dir.path().join(format!("plain_bag{attempt}")), 40, &[]);
        let other_ca = recorder(
            d,
            &dir.path().join(format!("foreign_bag{attempt}")),
            40,
            &secured_env(&foreign, "/ipiv/recorder"),
        );
        (plain, other_ca)
    };
    let (mut plain_rec, mut foreign_rec) = recorders(0);
    // it pushes the cart right at every step of every episode, all the while
    let pusher = pusher(command_pub, 3, 1);
    // The secured run, its keystore made on first use.
    let secure = [&args[..], &["--secure", keystore.to_str().unwrap()]].concat();
    let started = Instant::now();
    // A start whose handshakes stalled (a reader that never matches: docs/LIMITS.md, "A reader
    // that never matches", seen in 2 of about 8 full runs here, with the intruders on the
    // domain, before `ipiv run` started such a node afresh) is said and run once more if it
    // still times out; every check below is made on the run that ran.
    let (stdout, secured) = match common::try_run_node_set(d, &secure, dir.path()) {
        Ok(run) => run,
        Err(text)
            if text.contains("matched reader(s), have")
                && text.contains("timed out: after")
                && text.contains("with 0 of 3 episodes") =>
        {
            let waits: Vec<&str> = (text.lines())
                .filter(|l| l.contains("matched reader(s), have"))
                .take(1)
                .collect();
            // (straight to stderr: libtest does not capture it, so a passing run says so too)
            use std::io::Write as _;
            let _ = writeln!(
                std::io::stderr(),
                "a_secured_run_reproduces_the_plain_run_and_outsiders_get_nothing: the secured \
                 run's start stalled ({waits:?}, {:.0} s); running it once more",
                started.elapsed().as_secs_f64()
            );
            for r in [&mut plain_rec, &mut foreign_rec] {
                let _ = r.kill();
                let _ = r.wait();
            }
            (plain_rec, foreign_rec) = recorders(1);
            run_node_set(d, &secure, dir.path())
        }
        Err(text) => panic!("{text}"),
    };
    assert!(stdout.contains("node set:"), "{stdout}");
    for enclave in ["sim", "noise", "policy", "monitor"] {
        assert!(
            keystore
                .join("enclaves/ipiv")
                .join(enclave)
                .join("cert.pem")
                .exists(),
            "{enclave}"
        );
    }
    let sent = pusher.stop();
    assert!(sent > 3_000, "the intruder sent only {sent} commands");
    assert_eq!(
        episodes(&secured),
        plain,
        "the secured run (with the intruders) differs from the plain one ({:.0} s)",
        started.elapsed().as_secs_f64()
    );
    let heard = heard.map(Background::stop);
    assert_eq!(
        heard,
        [0, 0, 0],
        "the plain participant received samples of the secured run"
    );
    for (name, child) in [("plain", plain_rec), ("another CA's", foreign_rec)] {
        let (mut counts, text) = recorded(child);
        assert_eq!(counts.len(), topics::ALL.len(), "{name} recorder: {text}");
        if name == "plain" {
            // the plain recorder hears the plain intruder's commands, and only those
            counts.remove(topics::COMMAND.name);
        }
        assert!(
            counts.values().all(|&n| n == 0),
            "{name} recorder: {counts:?}\n{text}"
        );
    }
}

/// Runs `ipiv run ARGS` on `domain` while a plain rclpy participant (`ros_peer.py intrude`)
/// reads the data topics and pushes the cart at every step; the run document and what rclpy
/// heard and sent.
fn with_rclpy_intruder(
    domain: u16,
    args: &[&str],
    dir: &Path,
) -> (serde_json::Value, serde_json::Value) {
    let (out, log) = (dir.join("rclpy.jsonl"), dir.join("rclpy.log"));
    let mut rclpy = peer(domain, "intrude", &out, &["120"], &log);
    std::thread::sleep(Duration::from_secs(2)); // (rclpy up before the run)
    let (_, doc) = run_node_set(domain, args, dir);
    std::fs::write(dir.join("rclpy.jsonl.stop"), "").unwrap();
    finish(&mut rclpy, &log);
    let text = std::fs::read_to_string(&out).unwrap();
    let got = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    (doc, got)
}

/// A secured run on the real-time clock (50 Hz) while a plain rclpy participant (Fast DDS) on
/// its domain reads state, observation and diagnostics and pushes the cart at every step: the
/// clock starts once the loop first answers (the secured paths come up after they matched),
/// the episode is the policy's (500 steps), none of the intruder's commands arrives, the node
/// set misses at most 1 % of its deadlines, and rclpy hears nothing — where on the same plain
/// run it hears every topic and the simulator rejects its commands for steps not yet reached.
#[test]
fn a_secured_real_time_run_keeps_its_deadlines_while_rclpy_gets_nothing() {
    let _timing = alone();
    if !in_netns("a_secured_real_time_run_keeps_its_deadlines_while_rclpy_gets_nothing") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let keystore = dir.path().join("keystore");
    let noisy = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv-noisy");
    let args = [
        "--episodes",
        "1",
        "--clock",
        "real-time",
        "--ipiv",
        noisy,
        "--timeout-s",
        "120",
    ];
    let plain_dir = dir.path().join("plain");
    std::fs::create_dir(&plain_dir).unwrap();
    let (plain, got) = with_rclpy_intruder(99, &args, &plain_dir);
    let heard = got["heard"].as_object().unwrap();
    assert!(heard.values().all(|v| v.as_u64() > Some(0)), "{got}");
    assert!(
        plain["sim"]["commands_rejected"].as_u64() > Some(0),
        "{}",
        plain["sim"]
    );

    let secure = [&args[..], &["--secure", keystore.to_str().unwrap()]].concat();
    let (doc, got) = with_rclpy_intruder(98, &secure, dir.path());
    let sim = &doc["sim"];
    let n = |k: &str| sim[k].as_u64().unwrap();
    assert_eq!(episodes(&doc).len(), 1, "{doc}");
    assert_eq!(doc["episodes"][0]["return"].as_f64(), Some(500.0), "{sim}");
    assert_eq!(
        n("commands_rejected"),
        0,
        "an intruder's command arrived: {sim}"
    );
    // (a stall of the machine itself, seen by the bare timer beside it, is not the node set's)
    assert!(n("misses_node_set") <= n("steps") / 100, "{sim}");
    assert!(got["sent"].as_u64().unwrap() > 10_000, "{got}");
    let heard = got["heard"].as_object().unwrap();
    assert!(
        heard.values().all(|v| v == 0),
        "rclpy heard the secured run: {got}"
    );
}

/// A secured real-time run whose policy node is killed (SIGKILL) mid-episode and restarted by
/// the launcher (`--respawn`): the simulator is paused while the node is restarted and resumes
/// only once the new node, its secured paths new, answers steadily — so the run misses at most
/// 2 deadlines in all (the steps between the death and the pause), where it would otherwise
/// miss every step of the restart and the key exchange.
#[test]
fn a_secured_policy_killed_mid_run_is_readmitted_before_the_clock_counts_on_it() {
    let _timing = alone();
    if !in_netns("a_secured_policy_killed_mid_run_is_readmitted_before_the_clock_counts_on_it") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let keystore = dir.path().join("keystore");
    let json = dir.path().join("run.json");
    let err_path = dir.path().join("run.err");
    let noisy = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv-noisy");
    let run = Command::new(ipiv())
        .env("ROS_DOMAIN_ID", "96")
        .env("RUST_LOG", "warn,ipiv::ros::nodes::sim_clock=info")
        .args([
            "run",
            "--episodes",
            "3",
            "--clock",
            "real-time",
            "--ipiv",
            noisy,
        ])
        .args(["--secure", keystore.to_str().unwrap(), "--respawn", "1"])
        .args(["--timeout-s", "150", "--no-record", "--json"])
        .arg(&json)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .unwrap();
    let mut run = common::Node::from(run);
    // Once the real-time clock has started (the secured start waits a second or more), a few
    // seconds into the first episode.
    let deadline = Instant::now() + Duration::from_secs(90);
    while !std::fs::read_to_string(&err_path)
        .unwrap()
        .contains("the real-time clock starts")
    {
        assert!(Instant::now() < deadline, "the clock never started");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(3));
    let policy = common::child_named(run.id(), "policy").expect("the policy node");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(policy),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    let status = common::wait_exit(&mut run, Duration::from_secs(180));
    let err = std::fs::read_to_string(&err_path).unwrap();
    assert!(status.success(), "{err}");
    assert!(err.contains("restarting it (1 of 1)"), "{err}");
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let sim = &doc["sim"];
    let n = |k: &str| sim[k].as_u64().unwrap();
    assert_eq!((n("pauses"), n("readmissions")), (1, 1), "{sim}");
    assert!(n("deadline_misses") <= 2, "{sim}\n{err}");
    assert_eq!(episodes(&doc).len(), 3, "{doc}");
}

/// A secured run whose keystore lacks a node's enclave, or holds a bad file, refuses to start
/// and names what is wrong.
#[test]
fn a_bad_keystore_is_refused_by_name() {
    let _timing = beside_others();
    // (a node that wrongly passed its checks would open DDS sockets: in the namespace)
    if !in_netns("a_bad_keystore_is_refused_by_name") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let ks = dir.path().join("ks");
    let run = |env: &[(&str, &str)]| {
        let out = Command::new(ipiv())
            .args(["run", "--episodes", "1", "--no-record", "--timeout-s", "30"])
            .envs(env.iter().copied())
            .output()
            .unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let made = Command::new(ipiv())
        .args(["keystore", "create"])
        .arg(&ks)
        .output()
        .unwrap();
    assert!(made.status.success(), "{made:?}");
    let k = ks.display().to_string();
    let env = [
        ("ROS_SECURITY_ENABLE", "true"),
        ("ROS_SECURITY_STRATEGY", "Enforce"),
        ("ROS_SECURITY_KEYSTORE", k.as_str()),
    ];
    // the policy's key truncated: the run names the file before any node starts
    let key = ks.join("enclaves/ipiv/policy/key.pem");
    let original = std::fs::read(&key).unwrap();
    std::fs::write(&key, &original[..40]).unwrap();
    let e = run(&env);
    assert!(e.contains("enclaves/ipiv/policy/key.pem"), "{e}");
    std::fs::write(&key, &original).unwrap();
    // an enclave missing
    std::fs::remove_dir_all(ks.join("enclaves/ipiv/noise")).unwrap();
    let e = run(&env);
    assert!(e.contains("/ipiv/noise"), "{e}");
    // ROS_SECURITY_ENABLE without a keystore, enforced
    let e = run(&[
        ("ROS_SECURITY_ENABLE", "true"),
        ("ROS_SECURITY_STRATEGY", "Enforce"),
    ]);
    assert!(e.contains("ROS_SECURITY_KEYSTORE"), "{e}");
    // a node given a wrong enclave name (a node that wrongly started would wait for its
    // readers: bounded)
    let out = Command::new("timeout")
        .arg("60")
        .arg(ipiv())
        .args(["sim", "--episodes", "1", "--enclave", "/ipiv/nobody"])
        .envs(env.iter().copied())
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("/ipiv/nobody"), "{e}");
}

/// A participant with a valid identity (the recorder's) that presents permissions of its own
/// making — signed by another CA, granting it every topic — pushes the cart at every step and
/// reads the state, and the secured run is the plain one while it hears nothing; the node
/// set's own log says it rejected those permissions (the forger, trusting another CA, also
/// refuses the node set's). With its real permissions it cannot even be the simulator (a
/// simulator started in the recorder's enclave fails at its first endpoint: its own stack
/// refuses first).
#[test]
fn a_valid_identity_with_forged_permissions_cannot_drive_the_cart() {
    let _timing = beside_others();
    let name = "a_valid_identity_with_forged_permissions_cannot_drive_the_cart";
    // (its security settings are the process's: not shared with the other tests' threads)
    if !in_netns(name) || !in_own_process(name) {
        return;
    }
    use ipiv::ros::framework::{keystore, security};
    let dir = tempfile::tempdir().unwrap();
    let ks = dir.path().join("keystore");
    keystore::create(&ks, &keystore::node_set_grants()).unwrap();
    // the recorder's identity with its real permissions: no simulator
    let out = Command::new("timeout")
        .arg("60")
        .arg(ipiv())
        .env("ROS_DOMAIN_ID", "95")
        .env("RUST_LOG", "error,rustdds=off")
        .args(["sim", "--episodes", "1"])
        .envs(secured_env(&ks, "/ipiv/recorder"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && e.contains("not allowed by security") && e.contains("/ipiv/sim"),
        "{e}"
    );

    // the same identity, with permissions and governance its own CA signed
    let real = ks.join("enclaves/ipiv/recorder");
    let forged = dir.path().join("forged");
    let enclave = forged.join("enclaves/ipiv/recorder");
    std::fs::create_dir_all(&enclave).unwrap();
    for f in ["cert.pem", "key.pem", "identity_ca.cert.pem"] {
        std::fs::copy(real.join(f), enclave.join(f)).unwrap();
    }
    let evil = keystore::Authority::new(keystore::CA_NAME).unwrap();
    std::fs::write(
        enclave.join("permissions_ca.cert.pem"),
        evil.cert.to_pem().unwrap(),
    )
    .unwrap();
    let everything = keystore::Grant {
        enclave: "/ipiv/recorder".into(),
        publish: vec!["*".into()],
        subscribe: vec!["*".into()],
    };
    let permissions = keystore::permissions_xml(&everything, 0, 10);
    std::fs::write(
        enclave.join("permissions.p7s"),
        evil.sign(permissions.as_bytes()).unwrap(),
    )
    .unwrap();
    std::fs::write(
        enclave.join("governance.p7s"),
        evil.sign(keystore::governance_xml().as_bytes()).unwrap(),
    )
    .unwrap();
    security::check(&enclave).unwrap(); // valid, as far as its own files go
    security::configure(security::Settings {
        keystore: forged.clone(),
        enclave: "/ipiv/recorder".into(),
        strategy: security::Strategy::Enforce,
    });

    let noisy = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv-noisy");
    let args = [
        "--episodes",
        "2",
        "--sigma",
        "0.2",
        "--ipiv",
        noisy,
        "--timeout-s",
        "180",
    ];
    let d = 93;
    let intruder = Intruder::start(d, "intruder", 0);
    let secure = [&args[..], &["--secure", ks.to_str().unwrap()]].concat();
    let (secured, log) = run_logging_access(d, &secure, dir.path());
    let (sent, heard) = intruder.stop();
    assert!(sent > 2_000);
    // the node set itself refused it (not only the forger's stack the node set)
    assert!(
        log.contains("Could not verify signature on remote permissions document")
            && log.contains("Rejecting the remote"),
        "the node set's log names no rejection of the forged permissions:\n{log}"
    );
    assert_eq!(
        heard, 0,
        "the forged participant read the simulator's states"
    );
    let (_, plain) = run_node_set(94, &args, dir.path());
    assert_eq!(episodes(&secured), episodes(&plain));
}

/// An enclave under `root` for `cn`, signed by `ca` of the node set's `keystore`: an identity
/// valid until `until` (since yesterday) and the permissions document `xml`; it passes the
/// checks a node makes before it starts.
fn enclave_until(
    keystore: &Path,
    ca: &ipiv::ros::framework::keystore::Authority,
    root: &Path,
    cn: &str,
    until: chrono::DateTime<chrono::Utc>,
    xml: &str,
) {
    let dir = root.join("enclaves").join(cn.trim_start_matches('/'));
    std::fs::create_dir_all(&dir).unwrap();
    let shared = keystore.join("enclaves/ipiv/recorder");
    for f in [
        "identity_ca.cert.pem",
        "permissions_ca.cert.pem",
        "governance.p7s",
    ] {
        std::fs::copy(shared.join(f), dir.join(f)).unwrap(); // (the links' contents)
    }
    let group = openssl::ec::EcGroup::from_curve_name(openssl::nid::Nid::X9_62_PRIME256V1).unwrap();
    let key =
        openssl::pkey::PKey::from_ec_key(openssl::ec::EcKey::generate(&group).unwrap()).unwrap();
    let yesterday = chrono::Utc::now() - chrono::Duration::days(1);
    let cert = ca.certify_between(cn, &key, yesterday, until).unwrap();
    std::fs::write(dir.join("key.pem"), key.private_key_to_pem_pkcs8().unwrap()).unwrap();
    std::fs::write(dir.join("cert.pem"), cert.to_pem().unwrap()).unwrap();
    std::fs::write(
        dir.join("permissions.p7s"),
        ca.sign(xml.as_bytes()).unwrap(),
    )
    .unwrap();
    ipiv::ros::framework::security::check(&dir).unwrap();
}

/// Two participants that started while their papers were good, and whose papers have run out
/// when the secured run begins, each refused by the node set itself (its log says so; each
/// outsider's own stack still holds it valid):
/// - a recorder whose identity and permissions (valid together, as sros2 and `ipiv keystore`
///   make them) expired: it records nothing, while the node set's own recorder identity,
///   started beside it, records the run;
/// - a participant whose grant to publish every topic ran out, leaving it a valid identity and
///   a grant to read the state only: it reads the state, and none of the commands it pushes
///   for every step arrives (the run equals the plain one, no command rejected).
#[test]
fn the_node_set_itself_refuses_an_expired_identity_and_a_writer_its_grant_no_longer_allows() {
    let _timing = beside_others();
    let name =
        "the_node_set_itself_refuses_an_expired_identity_and_a_writer_its_grant_no_longer_allows";
    // (its security settings are the process's: not shared with the other tests' threads)
    if !in_netns(name) || !in_own_process(name) {
        return;
    }
    use ipiv::ros::framework::{keystore, security};
    let dir = tempfile::tempdir().unwrap();
    let ks = dir.path().join("keystore");
    keystore::create(&ks, &keystore::node_set_grants()).unwrap();
    let ca = keystore::Authority::load(&ks).unwrap();
    let now = chrono::Utc::now();
    let (yesterday, lapse) = (
        now - chrono::Duration::days(1),
        // (time to start both outsiders on a loaded machine)
        now + chrono::Duration::seconds(20),
    );
    let in_ten_days = now + chrono::Duration::days(10);
    let d = 101;

    // the recorder's grant for another subject, it and its identity running out at `lapse`
    let recorders = keystore::node_set_grants()
        .into_iter()
        .find(|g| g.enclave == "/ipiv/recorder")
        .unwrap();
    let lapsing = keystore::Grant {
        enclave: "/ipiv/lapsed".into(),
        ..recorders
    };
    let root = dir.path().join("lapsed");
    let xml = keystore::permissions_xml_of(&[(&lapsing, yesterday, lapse)]);
    enclave_until(&ks, &ca, &root, "/ipiv/lapsed", lapse, &xml);
    let lapsed_rec = recorder(
        d,
        &dir.path().join("lapsed_bag"),
        50,
        &secured_env(&root, "/ipiv/lapsed"),
    );

    // every topic until `lapse`, then only the state to read, with an identity still valid
    let everything = keystore::Grant {
        enclave: "/ipiv/turncoat".into(),
        publish: vec!["*".into()],
        subscribe: vec!["*".into()],
    };
    let reader = keystore::Grant {
        enclave: "/ipiv/turncoat".into(),
        publish: vec!["rt/nothing".into()],
        subscribe: vec![format!("rt{}", topics::STATE.name)],
    };
    let root = dir.path().join("turncoat");
    let xml = keystore::permissions_xml_of(&[
        (&everything, yesterday, lapse),
        (&reader, lapse, in_ten_days),
    ]);
    enclave_until(&ks, &ca, &root, "/ipiv/turncoat", in_ten_days, &xml);
    security::configure(security::Settings {
        keystore: root,
        enclave: "/ipiv/turncoat".into(),
        strategy: security::Strategy::Enforce,
    });
    let turncoat = Intruder::start(d, "turncoat", 0);

    // The papers run out; then the node set starts, and a recorder of its own beside it.
    let wait = (lapse - chrono::Utc::now()).num_milliseconds() + 2_000;
    std::thread::sleep(Duration::from_millis(wait.max(0) as u64));
    let own_rec = recorder(
        d,
        &dir.path().join("own_bag"),
        40,
        &secured_env(&ks, "/ipiv/recorder"),
    );
    let noisy = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv-noisy");
    // Eight episodes (a few seconds): the turncoat, which the node set does not wait for, has
    // its key exchange with the simulator done well within the run even on a loaded machine
    // (with two, about a second, it once was not).
    let args = [
        "--episodes",
        "8",
        "--sigma",
        "0.2",
        "--ipiv",
        noisy,
        "--timeout-s",
        "120",
    ];
    let secure = [&args[..], &["--secure", ks.to_str().unwrap()]].concat();
    let (secured, log) = run_logging_access(d, &secure, dir.path());
    let (sent, heard) = turncoat.stop();
    assert!(sent > 2_000);
    let (_, plain) = run_node_set(102, &args, dir.path());
    assert_eq!(episodes(&secured), episodes(&plain));
    assert_eq!(secured["sim"]["commands_rejected"], 0, "{}", secured["sim"]);
    let rejected = |why: &str| log.lines().any(|l| l.contains(why));
    assert!(
        rejected("to publish to topic rt/cartpole/command. Rejecting."),
        "the node set's log names no rejected command writer:\n{log}"
    );
    assert!(
        rejected("No valid grants with the subject name") && rejected("Rejecting the remote"),
        "the node set's log names no rejected expired participant:\n{log}"
    );
    let (mut counts, text) = recorded(lapsed_rec);
    assert_eq!(counts.len(), topics::ALL.len(), "{text}");
    // (the turncoat's commands reach it: the two met while both were valid)
    counts.remove(topics::COMMAND.name);
    assert!(
        counts.values().all(|&n| n == 0),
        "expired recorder: {counts:?}"
    );
    let (counts, text) = recorded(own_rec);
    assert!(
        counts[topics::STATE.name] > 0,
        "the node set's recorder: {text}"
    );
    // it is still a participant of the run, reading what its grant allows
    assert!(heard > 0, "the turncoat read no state");
}

/// Counts, until stopped, the loopback UDP packets to one domain's ports, and those holding
/// each of `needles` (a raw socket on `lo`: this process is root in its private namespace).
fn sniffer(domain: u16, needles: &'static [&'static [u8]]) -> Background<(u64, Vec<u64>)> {
    {
        // RTPS's ports for a domain: 7400 + 250 × domain and the 250 after it (other tests'
        // domains run beside this one)
        let ports = 7400 + 250 * u32::from(domain)..7400 + 250 * (u32::from(domain) + 1);
        let fd = unsafe {
            libc::socket(
                libc::AF_PACKET,
                libc::SOCK_RAW,
                i32::from((libc::ETH_P_ALL as u16).to_be()),
            )
        };
        assert!(fd >= 0, "raw socket: {}", std::io::Error::last_os_error());
        let timeout = libc::timeval {
            tv_sec: 0,
            tv_usec: 100_000,
        };
        let set = unsafe {
            libc::setsockopt(
                fd,
                libc::SOL_SOCKET,
                libc::SO_RCVTIMEO,
                std::ptr::addr_of!(timeout).cast(),
                std::mem::size_of::<libc::timeval>() as u32,
            )
        };
        assert_eq!(set, 0);
        Background::spawn(move |stop| {
            let (mut packets, mut hits) = (0u64, vec![0u64; needles.len()]);
            let mut buf = vec![0u8; 70_000];
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let n = unsafe { libc::recv(fd, buf.as_mut_ptr().cast(), buf.len(), 0) };
                if n <= 0 {
                    continue;
                }
                let p = &buf[..n as usize];
                // Ethernet (14 bytes on lo), IPv4, UDP: the destination port
                let udp_port = |p: &[u8]| -> Option<u32> {
                    let ip = p.get(14..)?;
                    if ip.first()? >> 4 != 4 || *ip.get(9)? != 17 {
                        return None;
                    }
                    let udp = ip.get(usize::from(ip[0] & 0x0f) * 4..)?;
                    Some(u32::from(u16::from_be_bytes([*udp.get(2)?, *udp.get(3)?])))
                };
                if !udp_port(p).is_some_and(|port| ports.contains(&port)) {
                    continue;
                }
                packets += 1;
                for (k, w) in needles.iter().enumerate() {
                    if p.windows(w.len()).any(|x| x == *w) {
                        hits[k] += 1;
                    }
                }
            }
            unsafe { libc::close(fd) };
            (packets, hits)
        })
    }
}

/// A capture of a secured run's loopback traffic holds none of what its diagnostics say in
/// plain text (the policy's mode and detector, as CDR strings); the same capture of the plain
/// run holds them. (Topic names do cross in plain text: in the permissions documents the
/// authentication handshake exchanges, as DDS Security specifies, and in RustDDS's topic
/// announcements, which it does not protect.)
#[test]
fn a_capture_of_a_secured_run_holds_no_plaintext() {
    let _timing = beside_others();
    if !in_netns("a_capture_of_a_secured_run_holds_no_plaintext") {
        return;
    }
    // CDR strings: a 4-byte length (the terminating NUL counted), the text, a NUL
    const NEEDLES: &[&[u8]] = &[b"\x09\0\0\0estimate\0", b"\x07\0\0\0motion\0"];
    let dir = tempfile::tempdir().unwrap();
    let ks = dir.path().join("keystore");
    let args = ["--episodes", "2", "--timeout-s", "180"];
    let sniff = sniffer(96, NEEDLES);
    let (_, plain) = run_node_set(96, &args, dir.path());
    let (plain_packets, plain_hits) = sniff.stop();
    assert!(
        plain_hits.iter().all(|&h| h > 10),
        "plain run: {plain_hits:?} of {plain_packets} packets"
    );
    let secure = [&args[..], &["--secure", ks.to_str().unwrap()]].concat();
    let sniff = sniffer(97, NEEDLES);
    let (_, secured) = run_node_set(97, &secure, dir.path());
    let (packets, hits) = sniff.stop();
    // the diagnostics did cross, encrypted: the monitor got every one the plain run's did
    let received = |doc: &serde_json::Value| doc["diagnostics_received"].as_u64().unwrap();
    assert!(received(&plain) > 500);
    assert_eq!(received(&secured), received(&plain));
    assert_eq!(episodes(&secured), episodes(&plain));
    assert!(packets > 1000, "{packets} packets");
    assert!(
        hits.iter().all(|&h| h == 0),
        "secured run: {hits:?} of {packets} packets hold plaintext"
    );
}
