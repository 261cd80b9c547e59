//! `ipiv run`, the main job: its arguments, the run plan made from them once ([`plan`]), the
//! private network namespace it enters, the launch, and what it prints.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context as _};

use crate::agent::selection::Mode;
use crate::commands::args::{load_policy_agent, InjectionArgs, PhysicsArgs};
use crate::commands::node_args::{ClockArg, DdsArgs, PolicyModelArgs};
use crate::commands::reports::{self, EpisodeReport, RunReport};
use crate::commands::scratch::Scratch;
use crate::control::{FilterSpec, KfSigma};
use crate::experiments::eval::EpisodeOutcome;
use crate::experiments::protocol::{self, ProtocolConfig, Record};
use crate::ros::framework::context::DdsOptions;
use crate::ros::framework::priority::{self, Priority};
use crate::ros::launch::plan::{Parts, RunPlan, Scheduler};
use crate::ros::launch::{self, LaunchReport};
use crate::ros::nodes::noise_node::NoiseConfig;
use crate::ros::nodes::policy_config::PolicySpec;
use crate::ros::nodes::sim_clock::{Clock, SimSummary, READMIT_LIMIT};
use crate::ros::nodes::sim_node::SimConfig;
use crate::ros::tools::live_view::ViewConfig;
use crate::ros::tools::recorder::RecordConfig;

#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub dds: DdsArgs,
    /// Episodes to run.
    #[arg(long, default_value_t = 5)]
    pub episodes: u32,
    /// Noise scale σ (raw state units; one outside its range is refused, naming it).
    #[arg(long, default_value_t = 0.1)]
    pub sigma: f64,
    #[command(flatten)]
    pub injection: InjectionArgs,
    #[command(flatten)]
    pub plant: PhysicsArgs,
    /// What the policy's state estimator is told about the noise: auto (nothing: it estimates
    /// the noise itself and follows changes made at run time), told (the injected noise's kind,
    /// σ and warm-up, as `ipiv eval`'s told-σ methods), or a σ.
    #[arg(long, default_value = "auto")]
    pub kf_sigma: String,
    /// Episode k uses seed SEED_BASE + k for its start state and its noise (as `ipiv eval`;
    /// default: the seed register's reporting range).
    #[arg(long, default_value_t = crate::seed_register::REPORTING.start)]
    pub seed_base: u64,
    #[command(flatten)]
    pub model: PolicyModelArgs,
    #[arg(long, value_enum, default_value = "lockstep")]
    pub clock: ClockArg,
    /// Real-time step period τ (1 ms to 60 s).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(Clock::PERIOD_MS))]
    pub period_ms: u64,
    /// With --clock real-time: run the node set under SCHED_FIFO at this priority (1–99; 0
    /// keeps the normal scheduler). Needs root or CAP_SYS_NICE; refused, the run goes on
    /// under the normal scheduler with a warning. Lockstep always runs normally (it keeps
    /// the CPUs busy, which SCHED_FIFO would let starve the machine).
    #[arg(long, default_value_t = priority::DEFAULT_RT_PRIORITY,
          value_parser = clap::value_parser!(u8).range(0..=i64::from(*priority::FIFO.end())))]
    pub rt_priority: u8,
    /// Readers beyond the node set (e.g. an rclpy subscriber) every node waits for (at most 64).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=64))]
    pub extra_readers: u8,
    /// Stop everything after this many seconds.
    #[arg(long, default_value_t = 600)]
    pub timeout_s: u64,
    /// Also write the episodes (and the simulator's summary) as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Bag directory to record every topic into (default: bags/<date-time>).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Do not record a bag.
    #[arg(long, conflicts_with = "record")]
    pub no_record: bool,
    /// Serve the topics live to Foxglove (its WebSocket protocol) on ADDR (default
    /// 127.0.0.1:8765); open launch_scripts/ipiv.foxglove-layout.json there. Watch with
    /// `--clock real-time`: lockstep runs an episode in a fraction of a second.
    #[arg(long, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = crate::ros::tools::live_view::DEFAULT_ADDR)]
    pub foxglove: Option<String>,
    /// Run on the host's network, visible to ROS 2 tools on this machine and LAN. By default
    /// the node set runs in a private loopback-only network namespace of its own.
    #[arg(long)]
    pub host_network: bool,
    /// DDS Security (SROS2): every process in its own enclave of this keystore (`/ipiv/sim`,
    /// `/ipiv/noise`, `/ipiv/policy`, `/ipiv/monitor`, `/ipiv/recorder`, `/ipiv/live_view`),
    /// each allowed only its own topics, discovery and data encrypted, enforced. Enclaves
    /// missing from it are made (the whole keystore on first use: `ipiv keystore create`);
    /// an sros2 keystore is used as it is. Default: ROS_SECURITY_KEYSTORE, else ./keystore.
    /// ROS_SECURITY_ENABLE=true without --secure secures the run with ROS_SECURITY_KEYSTORE
    /// as it is.
    #[arg(long, value_name = "KEYSTORE", num_args = 0..=1, default_missing_value = "")]
    pub secure: Option<PathBuf>,
    /// Restart a noise or policy node that dies, up to N times each (ROS 2 launch's
    /// `respawn`); the simulator is paused meanwhile, and steps on once the new node answers
    /// it (on the real-time clock, steadily: a second of periods when secured). A restarted
    /// policy starts its selector and filter afresh mid-episode, so only stateless modes
    /// (none) resume exactly.
    #[arg(long, default_value_t = 0)]
    pub respawn: u32,
    /// A node whose outputs have not met every reader they wait for (the node set's, the
    /// recorder's, --extra-readers') after this many seconds is started afresh on a new DDS
    /// participant, so discovery (and, secured, the key exchange) starts over with every peer;
    /// again each time, until --timeout-s. 0: wait on.
    #[arg(long, default_value_t = 30)]
    pub discovery_timeout_s: u32,
    /// Attack the observations instead of adding noise, from the end of the warm-up, as
    /// `ipiv eval --attack` does (the injector loads the network it attacks: --vanilla's for
    /// net=vanilla, --ipiv's for net=ipiv; σ is 0): pgd|pgd-aware|pgd-pipeline[:eps=E,steps=N,
    /// net=NAME] (pgd-pipeline copies the policy as launched: the IPIV controller, a mode that
    /// acts on the estimate).
    #[arg(long, conflicts_with = "sigma")]
    pub attack: Option<crate::agent::attack::AttackSpec>,
    /// Run on the robot contract with a MuJoCo plant in place of the simulator (--json FILE:
    /// the plant's summary):
    /// `mujoco[:MODEL]`, MODEL one of cartpole (dm_control's, the default), long-heavy, damped,
    /// weak-motor, short-weak, or an MJCF file. The plant publishes /joint_states and takes an
    /// effort controller's commands; the noise injector and the policy speak the same topics;
    /// --clock lockstep runs it in sim time (as fast as the loop answers), real-time on the
    /// wall clock. Needs the ROS env (tests/ros-env). --warmup defaults to 0 (noise from
    /// power-on).
    #[arg(long = "plant", value_name = "mujoco[:MODEL]")]
    pub mujoco: Option<crate::commands::args::PlantSpec>,
    #[command(flatten)]
    pub robot: crate::commands::args::PlantRunArgs,
    /// The run plan an `ipiv run` outside the namespace made (the rest of the command line is
    /// then ignored).
    #[arg(long, hide = true)]
    pub plan: Option<PathBuf>,
}

/// launch_scripts/netns, embedded: runs a command in a private loopback-only network namespace.
const NETNS_SCRIPT: &str = include_str!("../../launch_scripts/netns");

/// Names the file the isolated `ipiv run` writes to once it is inside its namespace.
const NETNS_MARKER_ENV: &str = "IPIV_NETNS_MARKER";

/// Tells the launcher outside that the namespace worked (call it first, before anything else
/// can fail, in a process [`rerun_isolated_with`] started).
pub(crate) fn mark_inside() {
    if let Some(marker) = std::env::var_os(NETNS_MARKER_ENV) {
        let _ = std::fs::write(marker, "inside\n");
    }
}

/// Whether this process is in the private namespace launch_scripts/netns made.
pub(crate) fn in_netns() -> bool {
    std::env::var("IPIV_IN_NETNS").as_deref() == Ok("1")
}

/// The files a run's processes share, in the launcher's scratch directory (removed when the
/// run ends, swept by the next launcher if this one is killed): the plan, the namespace's
/// marker, and the summary the simulator writes when it is not written next to `--json`.
pub struct RunFiles {
    pub scratch: Scratch,
    pub plan: PathBuf,
}

/// The run plan of `a`: every check a child would make, made here, once.
pub fn plan(a: &RunArgs) -> anyhow::Result<(RunPlan, RunFiles)> {
    let mode = a.model.mode.unwrap_or(Mode::Estimate); // the main job: PI-triggered estimation
    let mut selection = a.model.selection.clone();
    // flags held 10 steps
    (selection.detector.hold).get_or_insert(crate::agent::selection::MAIN_JOB_HOLD);
    if let Some(p) = &a.json {
        crate::commands::args::check_output("--json", p)?;
    }
    // an attack replaces the noise
    let sigma = if a.attack.is_some() { 0.0 } else { a.sigma };
    let model = a.injection.model(sigma)?;
    let kf_sigma = kf_sigma(&a.kf_sigma, sigma)?;
    let view = (a.foxglove.as_deref())
        .map(crate::commands::node_args::parse_addr)
        .transpose()
        .context("--foxglove")?;
    let ipiv = load_policy_agent(&a.model.ipiv)?;
    let selection = selection.resolve(mode, Some(&ipiv))?;
    let scratch = Scratch::new()?;
    let summary = (a.json.as_ref()).map_or_else(
        || scratch.file("sim.json"),
        |p| p.with_extension("sim.json"),
    );
    let dds = DdsOptions {
        discovery_timeout_s: Some(a.discovery_timeout_s).filter(|t| *t > 0),
        ..a.dds.options()?
    };
    let security = secured(a, dds.domain_id)?;
    // Every node waits for the node set's readers of its outputs: the monitor, the nodes
    // downstream, the recorder and any extra readers. Not for the live view: it is best effort
    // (a run goes on without it, and a respawned node must not wait for a view that died).
    let extra = usize::from(a.extra_readers) + usize::from(!a.no_record);
    let real_time = a.clock == ClockArg::RealTime;
    let policy = PolicySpec {
        managed: true,
        dds,
        ipiv: a.model.ipiv.clone(),
        vanilla: a.model.vanilla.clone(),
        selection,
        // told nothing (auto), or the noise the injector adds
        filter: FilterSpec {
            sigma: kf_sigma,
            noise: a.injection.noise,
            model: crate::control::Model::default(),
            warmup: a.injection.warmup,
        },
        controller: a.model.controller,
        command_readers: extra + 2,
        diagnostics_readers: extra + 1,
        robot: None,
    };
    let attack = (a.attack.map(|spec| attack_plan(a, spec, &policy))).transpose()?;
    let parts = Parts {
        // Each node starts unconfigured (managed); the launcher configures and activates it.
        sim: SimConfig {
            managed: true,
            dds,
            seed_base: a.seed_base,
            start_episode: 0,
            episodes: Some(a.episodes),
            clock: Clock::new(
                real_time,
                match real_time {
                    true => a.period_ms,
                    false => Clock::DEFAULT_RESEND_MS,
                },
                "--period-ms",
            )?,
            physics: a.plant.plant(),
            // (and the live view: the simulator is never respawned, and a view that died before
            // the first state ends the run)
            readers: extra + 2 + usize::from(view.is_some()),
            await_answers: steady_start(real_time, a.period_ms, security.is_some()),
            summary: Some(summary),
        },
        noise: NoiseConfig {
            managed: true,
            dds,
            model,
            fault: a.injection.fault,
            seed_base: a.seed_base,
            readers: extra + 2,
            attack,
            robot: None,
        },
        policy,
        record: (!a.no_record).then(|| RecordConfig {
            dds,
            out: a
                .record
                .clone()
                .unwrap_or_else(crate::commands::ros::default_bag_dir),
            zstd: false,
            duration: None,
            robot: Default::default(),
        }),
        view: view.map(|addr| ViewConfig {
            dds,
            addr,
            duration: None,
            robot: Default::default(),
        }),
        scheduler: Scheduler::Normal, // probed once the rest is known to be right
        timeout: Duration::from_secs(a.timeout_s),
        respawn: a.respawn,
        host_network: a.host_network,
        json: a.json.clone(),
        security,
    };
    let plan = RunPlan::new(parts)?.scheduled(scheduler(real_time, a.rt_priority));
    let file = scratch.file("plan.json");
    plan.write(&file)?;
    Ok((
        plan,
        RunFiles {
            scratch,
            plan: file,
        },
    ))
}

/// What `--kf-sigma` tells the policy's filter: auto, a σ, or `told` (the injected `sigma`).
pub(crate) fn kf_sigma(arg: &str, sigma: f64) -> anyhow::Result<KfSigma> {
    match arg {
        "told" => Ok(KfSigma::Told(sigma)),
        other => {
            (other.parse::<KfSigma>()).map_err(|e| anyhow::anyhow!("--kf-sigma: {e} (or told)"))
        }
    }
}

/// The keystore a run is secured with: `--secure`'s (its missing enclaves made; an empty
/// value: ROS_SECURITY_KEYSTORE, else ./keystore), else ROS_SECURITY_KEYSTORE as it is when
/// ROS_SECURITY_ENABLE=true; absolute, for the children. Every enclave the run uses (the
/// recorder's unless `--no-record`, the live view's with `--foxglove`) is checked here, for
/// `domain` too, before any process starts. (`--enclave` is refused: each process has its own.)
fn secured(a: &RunArgs, domain: u16) -> anyhow::Result<Option<PathBuf>> {
    if a.dds.enclave.is_some() {
        bail!("--enclave: ipiv run gives each of its processes its own enclave (--secure)");
    }
    let Some(keystore) = secured_keystore(a.secure.as_deref())? else {
        return Ok(None);
    };
    let (recording, viewing) = (!a.no_record, a.foxglove.is_some());
    use crate::ros::framework::security;
    let optional = [("recorder", recording), ("live_view", viewing)];
    let used = ["sim", "noise", "policy", "monitor"]
        .into_iter()
        .chain(optional.into_iter().filter(|o| o.1).map(|o| o.0));
    for node in used {
        let checked = security::locate(&security::Settings::node_set(&keystore, node))
            .and_then(|e| e.map_or(Ok(()), |e| security::check_domain(&e.dir, domain)));
        checked.with_context(|| format!("--secure {}", keystore.display()))?;
    }
    Ok(Some(keystore))
}

/// [`secured`]'s keystore, its missing enclaves made if `--secure` named it.
fn secured_keystore(secure: Option<&std::path::Path>) -> anyhow::Result<Option<PathBuf>> {
    use crate::ros::framework::keystore;
    let env_keystore = std::env::var("ROS_SECURITY_KEYSTORE")
        .ok()
        .filter(|k| !k.is_empty());
    let path = match secure {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        Some(_) => PathBuf::from(env_keystore.unwrap_or_else(|| "keystore".into())),
        None if std::env::var("ROS_SECURITY_ENABLE").as_deref() == Ok("true") => {
            let k = env_keystore.context(
                "ROS_SECURITY_ENABLE=true: ROS_SECURITY_KEYSTORE is not set (or run with --secure KEYSTORE)",
            )?;
            return Ok(Some(std::path::absolute(k)?));
        }
        None => return Ok(None),
    };
    let made = keystore::create(&path, &keystore::node_set_grants())?;
    if !made.is_empty() {
        eprintln!(
            "keystore {}: made enclaves {}",
            path.display(),
            made.join(", ")
        );
    }
    Ok(Some(std::path::absolute(&path)?))
}

/// The injector's attack: crafted on the policy's own network for net=ipiv (or `--vanilla`'s,
/// or the shipped SA-DQN), its box scaled as offline, watching the policy's detector (a
/// pipeline attack copies the policy as the plan launches it: the IPIV controller in a mode
/// that acts on the estimate).
fn attack_plan(
    a: &RunArgs,
    spec: crate::agent::attack::AttackSpec,
    policy: &PolicySpec,
) -> anyhow::Result<crate::ros::nodes::noise_node::AttackPlan> {
    use crate::agent::attack::{Target, Watched};
    let selection = &policy.selection;
    if spec.kind.through_pipeline()
        && policy.controller != crate::ros::nodes::policy_config::Controller::Ipiv
    {
        anyhow::bail!(
            "--attack {}: the pipeline attack copies the IPIV controller, and --controller {} acts instead of it",
            spec.spec(),
            policy.controller.name()
        );
    }
    if spec.kind.through_pipeline() && !selection.mode().needs_estimate() {
        anyhow::bail!(
            "--attack {}: the pipeline attack copies a policy that acts on its filter's estimate, and mode {} does not (use an estimate mode, such as the default)",
            spec.spec(),
            selection.mode()
        );
    }
    let vanilla =
        crate::commands::args::load_agent(&a.model.vanilla, crate::config::Algo::Vanilla)?;
    let range = crate::seed_register::ATTACK_SCALE;
    let scale =
        crate::experiments::attacks::clean_state_std(&vanilla.policy(), range.start..range.end)?;
    Ok(crate::ros::nodes::noise_node::AttackPlan {
        spec,
        checkpoint: match spec.target {
            Target::Vanilla => a.model.vanilla.clone(),
            Target::SaDqn => None,
            Target::Ipiv => a.model.ipiv.clone(),
        },
        scale,
        watched: Some(Watched {
            statistic: selection.statistic(),
            ais: selection.ais(),
        }),
    })
}

/// How long a secured real-time node set's loop must answer, period after period, before its
/// clock starts: its endpoints get their keys after they matched, its recorder's and live
/// view's too, and a second covers those exchanges (measured: see docs/USAGE.md, "Security").
pub const SECURED_STEADY_START: Duration = Duration::from_secs(1);

/// The periods in a row the simulator's loop must answer before a real-time clock starts: one
/// (the paths are up), a second's worth when `secured` ([`SECURED_STEADY_START`]).
fn steady_start(real_time: bool, period_ms: u64, secured: bool) -> u32 {
    match (real_time, secured) {
        (false, _) => 0,
        (true, false) => 1,
        (true, true) => {
            let ms = SECURED_STEADY_START.as_millis() as u64;
            u32::try_from(ms.div_ceil(period_ms.max(1)))
                .unwrap_or(u32::MAX)
                .max(1)
        }
    }
}

/// Real time: the three nodes run SCHED_FIFO at `p` if it is granted, tried on a thread of
/// our own first (lockstep always runs under the normal scheduler).
fn scheduler(real_time: bool, p: u8) -> Scheduler {
    let Some(p) = Priority::new(p).ok().filter(|_| real_time) else {
        return Scheduler::Normal;
    };
    match std::thread::spawn(move || priority::set_fifo(u8::from(p))).join() {
        Ok(Ok(())) => Scheduler::Fifo(p),
        Ok(Err(e)) => {
            eprintln!("warning: {e}");
            Scheduler::Refused
        }
        Err(_) => Scheduler::Refused,
    }
}

/// Runs `ipiv run` (with `--plan`) again inside a private network namespace; (its exit
/// status, whether it got inside — false when the namespace could not be made). `listener`:
/// the live view's host port, inherited by the command and closed here once it has started.
fn rerun_isolated(
    files: &RunFiles,
    listener: Option<std::net::TcpListener>,
) -> anyhow::Result<(std::process::ExitStatus, bool)> {
    let args = [
        "run".into(),
        "--plan".into(),
        files.plan.as_os_str().to_owned(),
    ];
    rerun_isolated_with(&args, listener, &files.scratch)
}

/// Runs `ipiv ARGS` inside a private network namespace ([`rerun_isolated`]).
pub(crate) fn rerun_isolated_with(
    args: &[std::ffi::OsString],
    listener: Option<std::net::TcpListener>,
    scratch: &Scratch,
) -> anyhow::Result<(std::process::ExitStatus, bool)> {
    let exe = std::env::current_exe().context("finding the ipiv executable")?;
    let marker = scratch.file("netns-marker");
    let mut cmd = std::process::Command::new("bash");
    cmd.arg("-c")
        .arg(NETNS_SCRIPT)
        .arg("netns")
        .arg(exe)
        .args(args)
        .env(NETNS_MARKER_ENV, &marker);
    if let Some(l) = &listener {
        use std::os::fd::AsRawFd;
        cmd.env(
            crate::ros::tools::host_port::FD_ENV,
            l.as_raw_fd().to_string(),
        );
    }
    // Killed outright, this process takes the run inside down with it (SIGTERM: it stops its
    // nodes as on Ctrl-C).
    crate::ros::launch::orphans::die_with_parent(&mut cmd);
    let mut child = cmd
        .spawn()
        .context("starting bash to enter a private network namespace")?;
    // The child has its copy: once the view inside is gone, nothing holds the port open.
    drop(listener);
    // Ctrl-C or SIGTERM here is passed on to the run inside (a terminal's Ctrl-C reaches it
    // too), which stops as on Ctrl-C while this process waits for it; then this process ends
    // as usual, removing its scratch directory.
    let inside_pid = nix::unistd::Pid::from_raw(child.id() as i32);
    if let Err(e) = ctrlc::set_handler(move || {
        let _ = nix::sys::signal::kill(inside_pid, nix::sys::signal::Signal::SIGTERM);
    }) {
        tracing::warn!("a stop here will not reach the run inside its namespace: {e}");
    }
    let status = child
        .wait()
        .context("waiting for the run in its private network namespace")?;
    let inside = std::fs::metadata(&marker).is_ok_and(|m| m.len() > 0);
    Ok((status, inside))
}

/// The same run inside a private network namespace (the live view's port bound here, on the
/// host, and relayed inside by `ros::tools::host_port`, so Foxglove on this machine connects).
fn run_isolated(plan: &RunPlan, files: &RunFiles) -> anyhow::Result<()> {
    let host_listener = (plan.parts().view.as_ref())
        .map(|v| crate::ros::tools::host_port::bind_inheritable(v.addr))
        .transpose()
        .context("--foxglove")?;
    let (status, inside) = rerun_isolated(files, host_listener)?;
    if status.success() {
        return Ok(());
    }
    if inside && status.code() == Some(130) {
        return Err(crate::error::Error::Interrupted.into()); // (the run inside said so too)
    }
    if inside {
        bail!("the node set failed in its private network namespace ({status}; see above)");
    }
    bail!(
        "could not enter a private network namespace ({status}): `unshare` (util-linux) or `ip` \
         (iproute2) is missing, or user namespaces are disabled; run with --host-network to \
         join the host's network instead"
    )
}

/// `ipiv run`: parse → plan → launch (in a private namespace unless --host-network) → print
/// (`--plant`: [`crate::commands::robot_run`], which the command line dispatches to).
pub fn run(a: RunArgs) -> anyhow::Result<()> {
    let Some(plan_file) = &a.plan else {
        let (plan, files) = plan(&a)?;
        if !a.host_network && !in_netns() {
            return run_isolated(&plan, &files);
        }
        return launch_and_print(&plan, &files.plan);
    };
    mark_inside();
    let plan = RunPlan::load(plan_file)?;
    if !plan.parts().host_network && !in_netns() {
        bail!(
            "--plan {}: this run plan runs in a private network namespace, and this process is \
             not in one (`ipiv run` makes it)",
            plan_file.display()
        );
    }
    launch_and_print(&plan, plan_file)
}

/// Launches `plan` (in `plan_file`) and prints its heading, its episodes and its tables.
fn launch_and_print(plan: &RunPlan, plan_file: &std::path::Path) -> anyhow::Result<()> {
    // the launcher's own participant (the monitor) runs in its enclave too
    if let Some(keystore) = &plan.parts().security {
        use crate::ros::framework::security;
        security::configure(security::Settings::node_set(keystore, "monitor"));
    }
    let host_listener = match plan.parts().view {
        Some(_) => crate::ros::tools::host_port::claim()?,
        None => None,
    };
    println!("{}", heading(plan));
    let report = launch::run(plan, plan_file, host_listener, &mut |episode, o| {
        println!("{}", episode_line(plan, episode, o))
    })?;
    let p = plan.parts();
    if let Some(s) = plan.told_other() {
        println!(
            "note: the policy's filter is told σ = {s} while the injector adds σ = {}; the tables label it as the told-σ method, whose offline counterpart is told the injected σ",
            p.noise.model.sigma()
        );
    }
    println!("{}", tables(plan, &report));
    // The simulator's summary, typed (none when it was stopped before it wrote one).
    let sim: Option<SimSummary> = (p.sim.summary.as_ref())
        .and_then(|p| std::fs::read_to_string(p).ok())
        .filter(|t| !t.trim().is_empty()) // (an empty one: cut short while it was written)
        .map(|t| serde_json::from_str(&t))
        .transpose()
        .context("the simulator's summary")?;
    if let Some(s) = &sim {
        println!("{}", simulator_lines(plan, s));
    }
    if let Some(b) = &report.bag {
        let b = b.display();
        println!("bag: {b} (`ipiv bag info {b}`, `ipiv replay {b}`)");
    }
    if let Some(path) = &p.json {
        let seed = |k: u32| p.sim.seed_base.wrapping_add(u64::from(k));
        let episodes = report.episodes.iter();
        reports::write(
            path,
            &RunReport {
                sigma: p.noise.model.sigma(),
                mode: p.policy.selection.mode().name().to_string(),
                episodes: episodes
                    .map(|(k, o)| EpisodeReport::run(*k, seed(*k), o))
                    .collect(),
                states_received: report.states_received,
                diagnostics_received: report.diagnostics_received,
                wall_s: report.wall_s,
                bag: report.bag.clone(),
                sim,
            },
        )?;
    }
    Ok(())
}

/// The line that says what runs.
fn heading(plan: &RunPlan) -> String {
    let p = plan.parts();
    let (noise, fault, plant) = (&p.noise.model, p.noise.fault, p.sim.physics);
    let none = crate::env::fault::FaultKind::None;
    format!(
        "node set: sim ({}{}), noise ({} σ={} after {} clean steps{}), policy ({}, IPIV mode {}, AIS {:.2}, filter told {}); {} episodes from seed {}",
        p.sim.clock.name(),
        if plant.is_gymnasium() { String::new() } else { format!(", {}", plant.describe()) },
        noise.kind(), crate::error::shown(noise.sigma()), noise.warmup(),
        match (fault.kind() == none, &p.noise.attack) {
            (true, None) => String::new(),
            (false, None) => format!(", fault {fault}"),
            (true, Some(at)) => format!(", attack {}", at.spec.spec()),
            (false, Some(at)) => format!(", fault {fault}, attack {}", at.spec.spec()),
        },
        p.policy.controller.name(), p.policy.selection.mode(), p.policy.selection.ais(),
        match p.policy.filter.sigma { KfSigma::Auto => "nothing (auto)".to_string(), k => format!("σ = {k}") },
        plan.episodes(), p.sim.seed_base
    )
}

/// An episode's line: its return, its flags against the truth, the plant flag.
fn episode_line(plan: &RunPlan, episode: u32, o: &EpisodeOutcome) -> String {
    let first = o
        .first_flag
        .map_or("never".to_string(), |t| format!("step {t}"));
    let f = &o.flags;
    let undecided = match o.steps - o.decided.min(o.steps) {
        0 => String::new(),
        n => format!(", {n} steps without a decision"),
    };
    let detected = match (plan.onset(), f.delay) {
        (None, _) => String::new(),
        (Some(_), Some(d)) => format!(", noise detected {d} steps after onset"),
        (Some(_), None) if f.noisy_steps == 0 => ", ended before the noise".to_string(),
        (Some(_), None) => ", noise not detected".to_string(),
    };
    // the plant flag against its ground truth, where there is something to say
    let plant = match &o.plant {
        Some(p) if !plan.parts().sim.physics.is_gymnasium() || o.plant_flagged_steps > 0 => {
            reports::plant_flag_summary(p)
        }
        _ => String::new(),
    };
    format!(
        "episode {episode} (seed {}): return {:.0}, flagged {} of {} decided steps ({:.1} %){undecided}, false alarms {} of {} clean steps{detected}, first flag {first}, alternative (rolling/backup/estimate) {} steps{plant}",
        plan.parts().sim.seed_base.wrapping_add(u64::from(episode)),
        o.ret,
        o.flagged_steps,
        o.decided,
        100.0 * f64::from(o.flagged_steps) / f64::from(o.decided.max(1)),
        f.clean_flagged,
        f.clean_steps,
        o.alternative_steps
    )
}

/// The steps over DDS, and the returns and detection tables as `ipiv eval` prints them.
fn tables(plan: &RunPlan, report: &LaunchReport) -> String {
    let p = plan.parts();
    let method = plan.method();
    let sigma = p.noise.model.sigma();
    let records: Vec<Record> = (report.episodes.iter())
        .map(|&(k, outcome)| Record {
            method,
            sigma,
            seed: p.sim.seed_base.wrapping_add(u64::from(k)),
            outcome,
        })
        .collect();
    let pcfg = ProtocolConfig {
        methods: vec![method],
        sigmas: vec![sigma],
        seeds: u64::from(plan.episodes()),
        seed_base: p.sim.seed_base,
        noise: p.noise.model.kind(),
        warmup: p.noise.model.warmup(),
        baseline: p.noise.model.baseline(),
        selection: p.policy.selection,
        filter: p.policy.filter.model,
        fault: p.noise.fault,
        physics: p.sim.physics,
        nis_threshold: None,
    };
    let steps: u64 = report
        .episodes
        .iter()
        .map(|(_, o)| u64::from(o.steps))
        .sum();
    format!(
        "\n{} episodes, {steps} steps in {:.2} s over DDS ({:.0} steps/s)\n\n{}\n{}",
        report.episodes.len(),
        report.wall_s,
        steps as f64 / report.wall_s.max(1e-9),
        protocol::returns_table(&pcfg, &records),
        protocol::detection_table(&pcfg, &records)
    )
}

/// What the simulator measured, and on a real-time clock the scheduler and the platform's
/// floor.
fn simulator_lines(plan: &RunPlan, s: &SimSummary) -> String {
    let clock = plan.parts().sim.clock;
    let mut out = format!(
        "simulator ({}): {:.0} steps/s; state → command latency p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs; {} deadline misses (latest late command {:.1} ms), {} simulator overruns; {} stale and {} rejected commands; {} re-sent states",
        clock.name(),
        s.steps_per_s,
        s.latency_us_p50,
        s.latency_us_p99,
        s.latency_us_max,
        s.deadline_misses,
        s.late_us_max / 1e3,
        s.overruns,
        s.commands_stale,
        s.commands_rejected,
        s.resends,
    );
    if let Clock::RealTime { period } = clock {
        out += &format!(
            "\nclock: started {:.2} s after the first state went out, when the loop first answered it{}\nscheduler: {}\nplatform floor: a bare {:.0} ms timer beside the simulator woke > 10 ms late {} times in {} ticks (p99 {:.0} µs, max {:.1} ms); deadline misses: {} coincide with such a stall, {} attributable to the node set",
            s.start_wait_s,
            match s.pauses {
                0 => String::new(),
                n => format!(
                    "; paused {n} time(s) (a node restarted), for up to {:.2} s until its next step; re-admitted {} time(s) once the loop answered steadily, {} time(s) stepped on without it after {} s",
                    s.pause_s_max,
                    s.readmissions,
                    s.readmit_gave_up,
                    READMIT_LIMIT.as_secs()
                ),
            },
            plan.parts().scheduler.describe(),
            period.as_secs_f64() * 1e3,
            s.floor_stalls,
            s.floor_ticks,
            s.floor_late_us_p99,
            s.floor_late_us_max / 1e3,
            s.misses_platform,
            s.misses_node_set,
        );
    }
    out
}
