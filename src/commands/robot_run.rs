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

/// dm_control's cart-pole's rail (and the shipped variants'): the slider's range, ±1.8 m.
pub const DM_CONTROL_HALF_TRAVEL_M: f64 = 1.8;

/// The robot run's own flags (with `--plant`): the rail, and a continuous run with pushes and σ
/// changed while it runs.
#[derive(Debug, Clone, clap::Args)]
pub struct PlantRunArgs {
    /// With --plant: the cart's travel either side of its 0, metres, which the policy's rail
    /// guard keeps it inside (`ipiv policy --rail`); 0: no guard. Default: the rail of
    /// dm_control's cart-pole and of the shipped variants.
    #[arg(long, value_name = "M", default_value_t = DM_CONTROL_HALF_TRAVEL_M, requires = "mujoco")]
    pub rail: f64,
    /// With --plant: one continuous run of this many seconds (sim or wall time, as --clock)
    /// instead of --episodes: started once, never reset, ended only by a fall.
    #[arg(long, value_name = "S", requires = "mujoco")]
    pub continuous_s: Option<f64>,
    /// With --continuous-s: push the cart every S seconds, alternating sides.
    #[arg(long, value_name = "S", requires = "continuous_s")]
    pub push_every_s: Option<f64>,
    /// The push: a change of the cart's velocity, m/s.
    #[arg(
        long,
        value_name = "V",
        default_value_t = 0.5,
        requires = "push_every_s"
    )]
    pub push_dv: f64,
    /// With --plant: set the noise injector's σ at run times, T:S[,T:S…] (seconds:σ), as
    /// `ros2 param set /ipiv/noise sigma S` does (the plant calls its set_parameters).
    #[arg(long, value_name = "T:S,...", requires = "mujoco")]
    pub set_sigma: Option<SigmaSchedule>,
}

/// σ changes at run times (`--set-sigma`), in time order.
#[derive(Debug, Clone, PartialEq)]
pub struct SigmaSchedule(pub Vec<(f64, f64)>);

impl std::str::FromStr for SigmaSchedule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let mut out = Vec::new();
        for part in s.split(',').filter(|p| !p.trim().is_empty()) {
            let (t, sigma) = part
                .split_once(':')
                .ok_or_else(|| format!("{part:?}: each change is T:S (seconds:σ)"))?;
            let num = |v: &str, what: &str| {
                (v.trim().parse::<f64>())
                    .map_err(|_| format!("{part:?}: {what} {v:?} is not a number"))
            };
            let (t, sigma) = (num(t, "the time")?, num(sigma, "σ")?);
            if !(t.is_finite() && t >= 0.0) {
                return Err(format!("{part:?}: the time must be ≥ 0 s"));
            }
            if let Some(why) = crate::env::noise::sigma_refusal("σ", sigma) {
                return Err(format!("{part:?}: {why}"));
            }
            out.push((t, sigma));
        }
        if out.is_empty() {
            return Err("no change given (T:S[,T:S…])".into());
        }
        out.sort_by(|a, b| a.0.total_cmp(&b.0));
        Ok(Self(out))
    }
}

impl PlantRunArgs {
    /// Checks the numbers, naming the flag.
    fn check(&self) -> anyhow::Result<()> {
        crate::agent::rail_guard::RailGuard::optional(self.rail).context("--rail")?;
        for (flag, v) in [
            ("--continuous-s", self.continuous_s),
            ("--push-every-s", self.push_every_s),
        ] {
            if let Some(v) = v.filter(|v| !(0.02..=86_400.0).contains(v)) {
                bail!("{flag}: {v} s is not in [0.02, 86400]");
            }
        }
        if !(self.push_dv.is_finite() && self.push_dv.abs() <= 10.0) {
            bail!("--push-dv: {} m/s is not in [-10, 10]", self.push_dv);
        }
        Ok(())
    }

    /// The plant's flags for these.
    fn plant_flags(&self) -> Vec<String> {
        let mut f = Vec::new();
        if let Some(s) = self.continuous_s {
            f.extend(["--continuous".into(), "--duration-s".into(), s.to_string()]);
        }
        if let Some(p) = self.push_every_s {
            f.extend(["--push-every-s".into(), p.to_string()]);
            f.extend(["--push-dv".into(), self.push_dv.to_string()]);
        }
        if let Some(SigmaSchedule(changes)) = &self.set_sigma {
            let v: Vec<String> = changes.iter().map(|(t, s)| format!("{t}:{s}")).collect();
            f.extend(["--set-sigma".into(), v.join(",")]);
        }
        f
    }
}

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
        (a.respawn > 0, "--respawn"),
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
    if fault.kind() == crate::env::fault::FaultKind::Lost && a.clock != ClockArg::RealTime {
        bail!(
            "--fault {fault} with --plant's sim clock: the plant steps a period once its reading \
             is answered, and a lost reading gets no answer; use --clock real-time (the plant \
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
    a.robot.check()?; // here, before a namespace is made for the run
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
    a.robot.check()?;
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
        spawn(&mut noise_command(&exe, a), "the noise injector")?,
        spawn(&mut policy_command(&exe, a), "the policy")?,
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
    let status = plant_child.and_then(|c| wait_for(c, Duration::from_secs(a.timeout_s), &stopped));
    for n in &mut nodes {
        stop(n);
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

/// Waits for the plant to end, or stops it after `timeout` or on Ctrl-C/SIGTERM (`stopped`).
fn wait_for(
    mut child: Child,
    timeout: Duration,
    stopped: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<std::process::ExitStatus> {
    let started = Instant::now();
    loop {
        if let Some(s) = child.try_wait().context("waiting for the MuJoCo plant")? {
            return Ok(s);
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

/// SIGTERM (the node stops as on Ctrl-C), then SIGKILL after 5 s.
fn stop(child: &mut Child) {
    use nix::sys::signal::{kill, Signal};
    use nix::unistd::Pid;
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
        if let (Some(med), Some(max)) = (got.get(got.len() / 2), got.last()) {
            println!(
                "  after a push the θ estimate's error was back under its level before it within {med} decision(s) (median), {max} at most; {never} of {} never within 500",
                back.len()
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sigma_schedule_reads_in_time_order_and_bad_ones_are_named() {
        let s: SigmaSchedule = "400:0.1, 200:0.3".parse().unwrap();
        assert_eq!(s.0, [(200.0, 0.3), (400.0, 0.1)]);
        for (bad, want) in [
            ("200", "T:S"),
            ("x:0.1", "the time \"x\""),
            ("-1:0.1", "≥ 0 s"),
            ("10:-0.1", "out of range"),
            ("10:nan", "out of range"),
            ("", "no change"),
        ] {
            let e = bad.parse::<SigmaSchedule>().unwrap_err();
            assert!(e.contains(want), "{bad:?}: {e}");
        }
    }
}
