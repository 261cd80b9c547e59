//! `ipiv run --plant mujoco[:MODEL]`: the node set on the robot contract — the MuJoCo plant node
//! (`launch_scripts/mujoco_plant.py`, in the ROS env `tests/ros-env` installs) in place of the
//! simulator, the noise injector and the policy on `/joint_states` and an effort controller's
//! commands — in a private network namespace unless `--host-network`; the plant scores the
//! episodes (Gymnasium's rule on the model), and they are printed, and written with `--json`.
//! The run is recorded (unless `--no-record`): the joint states, true and perturbed, the
//! commands and the diagnostics, which `ipiv replay` scores; `--foxglove` serves them live.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

use crate::commands::args::PlantSpec;
use crate::commands::node_args::{value_name, ClockArg};
use crate::commands::run::RunArgs;
use crate::wire::topics;

/// The plant's summary (what `mujoco_plant.py --summary` writes), the parts printed.
#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
pub struct PlantSummary {
    pub model: String,
    pub clock: String,
    pub returns: Vec<u32>,
    pub steps: u64,
    pub falls: u32,
    pub no_answer: u64,
    pub deadline_misses: u64,
    pub errors: Vec<String>,
    #[serde(default)]
    pub latency_us: Option<Latency>,
    #[serde(default)]
    pub flags: Option<serde_json::Value>,
    #[serde(default)]
    pub pushes: u64,
    /// The cart's largest distance from the rail's middle, metres.
    #[serde(default)]
    pub max_abs_x_m: f64,
    #[serde(default)]
    pub sigma_changes: Vec<SigmaChange>,
}

/// A σ change the plant asked the noise injector for, and its answer.
#[derive(Debug, Clone, Copy, serde::Deserialize, serde::Serialize)]
pub struct SigmaChange {
    pub step: u64,
    pub sigma: f64,
    pub accepted: bool,
}

#[derive(Debug, Clone, Copy, serde::Deserialize, serde::Serialize)]
pub struct Latency {
    pub n: u64,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// What `--plant` does not combine with yet, named.
fn refuse_unsupported(a: &RunArgs) -> anyhow::Result<()> {
    let refused = [
        (a.attack.is_some(), "--attack"),
        (a.secure.is_some(), "--secure"),
        (
            a.plant.physics != crate::env::Params::default(),
            "--physics",
        ),
        (a.plant.physics_draw.is_some(), "--physics-draw"),
        (a.plant.plant_change.is_some(), "--plant-change"),
    ];
    if let Some((_, flag)) = refused.iter().find(|(on, _)| *on) {
        bail!("{flag} is not offered with --plant yet (the robot contract's run is noise, policy and plant only)");
    }
    let fault = a.injection.fault;
    use crate::env::fault::FaultKind;
    if matches!(fault.kind(), FaultKind::Lost | FaultKind::Dropout) && a.clock != ClockArg::RealTime
    {
        bail!(
            "--fault {fault} with --plant's sim clock: the plant steps a period once its reading \
             is answered, and a lost reading (a dropout's NaN too: the robot contract's policy \
             drops a reading it cannot read) gets no answer; use --clock real-time (the plant \
             holds the last effort meanwhile)"
        );
    }
    Ok(())
}

/// The ROS env's `env.sh` the plant runs in: IPIV_ROS_ENV, else `target/rosenv/env.sh` beside
/// this executable's target directory or under the current directory.
fn ros_env() -> anyhow::Result<PathBuf> {
    if let Some(p) = std::env::var_os("IPIV_ROS_ENV") {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe().context("finding the ipiv executable")?;
    let candidates = (exe.parent().and_then(Path::parent))
        .map(|target| target.join("rosenv/env.sh"))
        .into_iter()
        .chain(std::iter::once(PathBuf::from("target/rosenv/env.sh")));
    for c in candidates {
        if c.is_file() {
            return Ok(c.canonicalize().unwrap_or(c));
        }
    }
    bail!(
        "the MuJoCo plant runs in the ROS env (rclpy and mujoco from PyPI), and none was found: \
         run tests/ros-env once (it prints the env.sh to give as IPIV_ROS_ENV)"
    )
}

/// `launch_scripts/mujoco_plant.py`, from the source tree this executable was built in or the
/// current directory.
fn plant_script() -> anyhow::Result<PathBuf> {
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("launch_scripts/mujoco_plant.py");
    let here = PathBuf::from("launch_scripts/mujoco_plant.py");
    [built, here]
        .into_iter()
        .find(|p| p.is_file())
        .context("launch_scripts/mujoco_plant.py not found (run from the repository)")
}

/// `ipiv run --plant …`: this command again inside a private network namespace unless
/// `--host-network` (or already inside one), where [`run`] runs it.
pub fn command(a: RunArgs) -> anyhow::Result<()> {
    let Some(plant) = a.mujoco.clone() else {
        bail!("ipiv run without --plant is the lab's run (crate::commands::run)");
    };
    // here, before a namespace is made for the run
    a.robot.check(a.clock == ClockArg::RealTime, a.timeout_s)?;
    if !a.host_network && !crate::commands::run::in_netns() {
        let args: Vec<_> = std::env::args_os().skip(1).collect();
        // the live view's port bound here, on the host, and relayed inside (as `ipiv run`'s)
        let listener = view_addr(&a)?
            .map(crate::ros::tools::host_port::bind_inheritable)
            .transpose()
            .context("--foxglove")?;
        let scratch = crate::commands::scratch::Scratch::new()?;
        let (status, inside) =
            crate::commands::run::rerun_isolated_with(&args, listener, &scratch)?;
        return match (status.success(), inside) {
            (true, _) => Ok(()),
            (false, true) => {
                bail!("the robot run failed in its private network namespace ({status}; see above)")
            }
            (false, false) => bail!(
                "could not enter a private network namespace ({status}); run with \
                 --host-network to join the host's network instead"
            ),
        };
    }
    crate::commands::run::mark_inside();
    run(&a, &plant)
}

/// Runs `a` with the MuJoCo plant `plant` here.
pub fn run(a: &RunArgs, plant: &PlantSpec) -> anyhow::Result<()> {
    refuse_unsupported(a)?;
    a.robot.check(a.clock == ClockArg::RealTime, a.timeout_s)?;
    let env = ros_env()?;
    let script = plant_script()?;
    let exe = std::env::current_exe().context("finding the ipiv executable")?;
    // --json FILE: the plant's summary (its returns, latencies and the flags scored)
    // Ctrl-C or SIGTERM (a launcher outside that died, too): everything stops as at the end
    let stopped = crate::commands::args::stop_flag()?;
    let scratch = crate::commands::scratch::Scratch::new()?;
    let summary_file = match &a.json {
        Some(p) => p.clone(),
        None => scratch.file("plant.json"),
    };
    // the recorder first, so that it hears the first reading (the plant waits for it)
    let bag = (!a.no_record).then(|| {
        a.record
            .clone()
            .unwrap_or_else(crate::commands::ros::default_bag_dir)
    });
    let mut recorder = match &bag {
        Some(dir) => Some(spawn(&mut record_command(&exe, dir), "the recorder")?),
        None => None,
    };
    // the live view: best effort, as `ipiv run`'s (the run goes on without it)
    let mut view = match view_addr(a)? {
        Some(addr) => {
            let mut cmd = Command::new(&exe);
            cmd.args(["view", "--robot", "--addr", &addr.to_string()]);
            let listener = crate::ros::tools::host_port::claim()?;
            crate::ros::tools::host_port::hand_to(&mut cmd, listener);
            let spawned = spawn(&mut cmd, "the live view");
            // the view has its copy of the host port (if any): ours closes, so once the view
            // is gone a client is refused instead of left waiting
            if let Some(fd) = listener {
                crate::ros::tools::host_port::close(fd);
            }
            Some(spawned?)
        }
        None => None,
    };
    let mut nodes = vec![
        Supervised::start("the noise injector", Box::new(|| noise_command(&exe, a)))?,
        Supervised::start("the policy", Box::new(|| policy_command(&exe, a)))?,
    ];
    let mut plant_cmd = plant_command(&env, &script, a, plant, &summary_file);
    // every reader of the true joint states before the first reading: the noise injector, and
    // the recorder and the live view when they run (each counts as one)
    let readers = 1 + usize::from(bag.is_some()) + usize::from(view.is_some());
    plant_cmd.args(["--joint-states-readers", &readers.to_string()]);
    let length = match a.robot.continuous_s {
        Some(secs) => format!("one continuous run of {secs} s"),
        None => format!("{} episode(s)", a.episodes),
    };
    println!(
        "ipiv run: MuJoCo plant {} ({} clock), σ = {}, {length}, mode {}",
        plant.model,
        if a.clock == ClockArg::RealTime {
            "real-time"
        } else {
            "sim"
        },
        a.sigma,
        a.model
            .mode
            .map_or("estimate".to_string(), |m| m.name().to_string())
    );
    let plant_child = spawn(&mut plant_cmd, "the MuJoCo plant");
    let status = plant_child.and_then(|c| {
        let limit = Duration::from_secs(a.timeout_s);
        wait_for(c, limit, &stopped, &mut nodes, a.respawn)
    });
    for n in &mut nodes {
        stop(&mut n.child);
    }
    if let Some(v) = &mut view {
        stop(v);
    }
    if let (Some(r), Some(dir)) = (&mut recorder, &bag) {
        stop(r); // it finishes the bag
        println!("recorded into {} (ipiv replay scores it)", dir.display());
    }
    let status = status?;
    let text = std::fs::read_to_string(&summary_file)
        .with_context(|| format!("the plant's summary {}", summary_file.display()))?;
    let s: PlantSummary = serde_json::from_str(&text).context("the plant's summary")?;
    print_summary(a, &s);
    if !status.success() || !s.errors.is_empty() {
        bail!(
            "the MuJoCo plant's run failed ({status}): {}",
            s.errors.join("; ")
        );
    }
    Ok(())
}

fn noise_command(exe: &Path, a: &RunArgs) -> Command {
    let mut c = Command::new(exe);
    // noise from power-on unless a warm-up is asked for
    let warmup = if a.injection.warmup == crate::env::noise::DEFAULT_WARMUP {
        0
    } else {
        a.injection.warmup
    };
    c.args(["noise", "--robot", "--readers", "0"])
        .args(["--sigma", &a.sigma.to_string()])
        .args(["--noise", &value_name_of(a.injection.noise)])
        .args(["--warmup", &warmup.to_string()])
        .args(["--baseline-sigma", &a.injection.baseline_sigma.to_string()])
        .args(["--fault", &a.injection.fault.spec()])
        .args(["--seed-base", &a.seed_base.to_string()]);
    c
}

/// Where `--foxglove` serves the live view, if asked.
fn view_addr(a: &RunArgs) -> anyhow::Result<Option<std::net::SocketAddr>> {
    (a.foxglove.as_deref())
        .map(crate::commands::node_args::parse_addr)
        .transpose()
        .context("--foxglove")
}

/// The recorder of the robot run's topics: the true and the perturbed joint states, the
/// commands, and the node set's diagnostics, logs and parameters.
fn record_command(exe: &Path, dir: &Path) -> Command {
    let mut c = Command::new(exe);
    c.args(["record", "--robot", "--out"]).arg(dir);
    c
}

fn value_name_of(k: crate::env::noise::NoiseKind) -> String {
    <&'static str>::from(k).to_string()
}

fn policy_command(exe: &Path, a: &RunArgs) -> Command {
    let mut c = Command::new(exe);
    let mode = a
        .model
        .mode
        .unwrap_or(crate::agent::selection::Mode::Estimate);
    let hold = (a.model.selection.detector.hold).unwrap_or(crate::agent::selection::MAIN_JOB_HOLD);
    // (checked by `ipiv policy` as it starts)
    let kf = crate::commands::run::kf_sigma(&a.kf_sigma, a.sigma)
        .map_or_else(|_| a.kf_sigma.clone(), |k| k.to_string());
    c.args(["policy", "--robot", "--command-readers", "0"])
        .args(["--joint-states", topics::NOISY_JOINT_STATES])
        .args(["--mode", mode.name()])
        .args(["--hold", &hold.to_string()])
        .args(["--kf-sigma", &kf])
        .args(["--controller", &value_name(&a.model.controller)])
        .args(["--rail", &a.robot.rail.to_string()]);
    let d = &a.model.selection.detector;
    if let Some(r) = d.ais_rule {
        c.args(["--ais-rule", <&'static str>::from(r)]);
    }
    if let Some(v) = d.ais {
        c.args(["--ais", &v.to_string()]);
    }
    for (flag, p) in [("--ipiv", &a.model.ipiv), ("--vanilla", &a.model.vanilla)] {
        if let Some(p) = p {
            c.arg(flag).arg(p);
        }
    }
    if a.clock != ClockArg::RealTime {
        // the plant's sim time, as a ROS user runs a node beside a simulator
        c.args(["--ros-args", "-p", "use_sim_time:=true"]);
    }
    c
}

fn plant_command(
    env: &Path,
    script: &Path,
    a: &RunArgs,
    plant: &PlantSpec,
    summary: &Path,
) -> Command {
    let clock = if a.clock == ClockArg::RealTime {
        "real-time"
    } else {
        "sim"
    };
    let mut c = Command::new("bash");
    c.arg("-c")
        .arg(r#"source "$0" && exec python "$@""#)
        .arg(env)
        .arg(script)
        .args(["--model", &plant.model, "--clock", clock])
        .args(["--episodes", &a.episodes.to_string()])
        .args(["--seed-base", &a.seed_base.to_string()])
        .args(["--start-timeout-s", "120", "--diagnostics"])
        .args(a.robot.plant_flags())
        .arg("--summary")
        .arg(summary);
    c
}

fn spawn(cmd: &mut Command, what: &str) -> anyhow::Result<Child> {
    crate::ros::launch::orphans::die_with_parent(cmd);
    cmd.spawn().with_context(|| format!("starting {what}"))
}

/// A node of the robot run, which `--respawn` starts afresh when it exits during the run.
struct Supervised<'a> {
    name: &'static str,
    command: Box<dyn Fn() -> Command + 'a>,
    child: Child,
    /// Its fresh starts so far.
    respawned: u32,
}

impl<'a> Supervised<'a> {
    fn start(name: &'static str, command: Box<dyn Fn() -> Command + 'a>) -> anyhow::Result<Self> {
        let child = spawn(&mut command(), name)?;
        Ok(Self {
            name,
            command,
            child,
            respawned: 0,
        })
    }
}

/// A node that exited during the run: started afresh up to `respawn` times each (its filter
/// and selector start from power-on; a noise injector's streams from the seed base, with the σ
/// and fault of its command line; the plant holds the last effort meanwhile, and in sim time
/// sends its reading again for up to 5 s), else the run fails naming it.
fn supervise(nodes: &mut [Supervised], respawn: u32) -> anyhow::Result<()> {
    for n in nodes {
        let Some(status) = n
            .child
            .try_wait()
            .with_context(|| format!("waiting for {}", n.name))?
        else {
            continue;
        };
        if n.respawned >= respawn {
            bail!(
                "{} exited during the run ({status}){}",
                n.name,
                if respawn == 0 {
                    "; --respawn N starts it afresh"
                } else {
                    ", and --respawn's fresh starts are spent"
                }
            );
        }
        n.respawned += 1;
        eprintln!(
            "ipiv run: {} exited ({status}); started afresh ({} of --respawn {respawn})",
            n.name, n.respawned
        );
        n.child = spawn(&mut (n.command)(), n.name)?;
    }
    Ok(())
}

/// Waits for the plant to end, or stops it after `timeout` or on Ctrl-C/SIGTERM (`stopped`),
/// or when a node exits and `respawns` do not allow a fresh start.
fn wait_for(
    mut child: Child,
    timeout: Duration,
    stopped: &std::sync::atomic::AtomicBool,
    nodes: &mut [Supervised],
    respawn: u32,
) -> anyhow::Result<std::process::ExitStatus> {
    let started = Instant::now();
    loop {
        if let Some(s) = child.try_wait().context("waiting for the MuJoCo plant")? {
            return Ok(s);
        }
        if let Err(e) = supervise(nodes, respawn) {
            stop(&mut child);
            return Err(e);
        }
        if stopped.load(std::sync::atomic::Ordering::Relaxed) {
            stop(&mut child);
            return Err(crate::error::Error::Interrupted.into());
        }
        if started.elapsed() > timeout {
            stop(&mut child);
            bail!(
                "the MuJoCo plant ran past --timeout-s {}",
                timeout.as_secs()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// SIGTERM (the node stops as on Ctrl-C), then SIGKILL after 5 s; nothing for a child already
/// waited for (its pid may be another process's by now).
fn stop(child: &mut Child) {
    use nix::sys::signal::{kill, Signal};
    use nix::unistd::Pid;
    if matches!(child.try_wait(), Ok(Some(_))) {
        return;
    }
    let pid = Pid::from_raw(child.id() as i32);
    let _ = kill(pid, Signal::SIGTERM);
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(5) {
        if matches!(child.try_wait(), Ok(Some(_))) {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
}

fn print_summary(a: &RunArgs, s: &PlantSummary) {
    let episodes = if a.robot.continuous_s.is_some() {
        &[][..] // one run with no episode: its account is below
    } else {
        &s.returns[..]
    };
    for (k, r) in episodes.iter().enumerate() {
        println!("episode {k} (seed {}): return {r}", a.seed_base + k as u64);
    }
    let values: Vec<f64> = episodes.iter().map(|&r| f64::from(r)).collect();
    if !values.is_empty() {
        let st = crate::stats::ReturnStats::of(&values);
        println!(
            "return {:.1} (std {:.1}, 95% CI ± {:.1}, min {}) over {} episode(s); {} fell",
            st.mean,
            st.std,
            st.ci95(),
            st.min,
            st.episodes,
            s.falls
        );
    }
    if let Some(l) = s.latency_us {
        println!(
            "reading → effort latency at the plant: p50 {:.0} µs, p99 {:.0} µs (n {}); deadline misses {}, readings unanswered {}",
            l.p50, l.p99, l.n, s.deadline_misses, s.no_answer
        );
    }
    if let Some(secs) = a.robot.continuous_s {
        print_continuous(a, s, secs);
    }
    if let Some(mut f) = s.flags.clone() {
        if let Some(m) = f.as_object_mut() {
            m.remove("push_recovery"); // summed up above; --json keeps it
        }
        println!("flags: {f}");
    }
}

/// A continuous run's account: how long it held, its pushes, its σ changes, and how soon after
/// each push the θ estimate's error was back under its level before the push.
fn print_continuous(a: &RunArgs, s: &PlantSummary, secs: f64) {
    let held = s.steps as f64 * crate::env::TAU;
    let pushes = match a.robot.push_every_s {
        Some(every) => format!(
            ", {} push(es) of {} m/s every {every} s",
            s.pushes, a.robot.push_dv
        ),
        None => String::new(),
    };
    let fell = if s.falls > 0 { "fell" } else { "no fall" };
    println!(
        "continuous: {held:.1} of {secs} s{pushes}: {fell}; the cart at most {:.2} m from the rail's middle",
        s.max_abs_x_m
    );
    for c in &s.sigma_changes {
        let t = c.step as f64 * crate::env::TAU;
        let answer = if c.accepted {
            "accepted"
        } else {
            "REFUSED or unanswered"
        };
        println!("  σ set to {} at {t:.1} s: {answer}", c.sigma);
    }
    let back: Option<Vec<Option<u64>>> = (s.flags.as_ref())
        .and_then(|f| f.get("push_recovery")?.as_array().cloned())
        .map(|v| {
            v.iter()
                .map(|p| p.get("back_after").and_then(|b| b.as_u64()))
                .collect()
        });
    if let Some(back) = back.filter(|b| !b.is_empty()) {
        let mut got: Vec<u64> = back.iter().flatten().copied().collect();
        got.sort_unstable();
        let never = back.len() - got.len();
        match (got.get(got.len() / 2), got.last()) {
            (Some(med), Some(max)) => println!(
                "  after a push the θ estimate's error was back under its level before it within {med} decision(s) (median), {max} at most; {never} of {} never within 500",
                back.len()
            ),
            _ => println!(
                "  after none of the {} push(es) was the θ estimate's error back under its level before it within 500 decisions",
                back.len()
            ),
        }
    }
}
