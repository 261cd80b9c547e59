//! The ROS subcommands — `ipiv sim`, `ipiv noise`, `ipiv policy` and `ipiv run` — their
//! arguments and what each prints; the nodes themselves live in the `*_node` modules.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context as _};

use crate::agent::selection::Mode;
use crate::commands::args::{load_agent, load_policy_agent};
use crate::commands::args::{EstimatorArgs, InjectionArgs, PhysicsArgs};
use crate::commands::node_args::{
    value_name, ClockArg, ControllerArg, DdsArgs, LifecycleArgs, NodeSet, NoiseArgs, PolicyArgs,
    PolicyModelArgs, RecordArgs, SchedArgs, SimArgs, ViewArgs, DEFAULT_RESEND_MS,
};
use crate::commands::reports::{self, EpisodeReport, RunReport};
use crate::config::Algo;
use crate::control::{Model as FilterModel, ReferenceController};
use crate::env::noise::NoiseModel;
use crate::experiments::protocol::{self, ProtocolConfig, Record};
use crate::ros::launch::{self, LaunchConfig};
use crate::ros::nodes::noise_node::{self, NoiseConfig};
use crate::ros::nodes::policy_config::PolicyConfig;
use crate::ros::nodes::policy_node;
use crate::ros::nodes::sim_clock::Clock;
use crate::ros::nodes::sim_clock::SimSummary;
use crate::ros::nodes::sim_node::{self, SimConfig};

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
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(crate::commands::node_args::PERIOD_MS))]
    pub period_ms: u64,
    /// With --clock real-time: run the node set under SCHED_FIFO at this priority (1–99; 0
    /// keeps the normal scheduler). Needs root or CAP_SYS_NICE; refused, the run goes on
    /// under the normal scheduler with a warning. Lockstep always runs normally (it keeps
    /// the CPUs busy, which SCHED_FIFO would let starve the machine).
    #[arg(long, default_value_t = crate::ros::framework::priority::DEFAULT_RT_PRIORITY,
          value_parser = clap::value_parser!(u8).range(0..=99))]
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
    /// Restart a noise or policy node that dies, up to N times each (ROS 2 launch's
    /// `respawn`); the simulator holds its episode meanwhile. A restarted policy starts its
    /// selector and filter afresh mid-episode, so only stateless modes (none) resume exactly.
    #[arg(long, default_value_t = 0)]
    pub respawn: u32,
}

/// launch_scripts/netns, embedded: runs a command in a private loopback-only network namespace.
const NETNS_SCRIPT: &str = include_str!("../../launch_scripts/netns");

/// Re-runs this `ipiv run` inside a private network namespace; returns its exit status.
/// Names the file the isolated `ipiv run` writes to once it is inside its namespace.
const NETNS_MARKER_ENV: &str = "IPIV_NETNS_MARKER";

/// Runs this command again inside a private network namespace; (its exit status, whether it
/// got inside — false when the namespace could not be made). `listener`: the live view's host
/// port, inherited by the command and closed here once it has started.
fn rerun_isolated(
    listener: Option<std::net::TcpListener>,
) -> anyhow::Result<(std::process::ExitStatus, bool)> {
    let exe = std::env::current_exe().context("finding the ipiv executable")?;
    let marker = tempfile::Builder::new()
        .prefix("ipiv-netns-")
        .tempfile()
        .context("creating a temporary file")?;
    let mut cmd = std::process::Command::new("bash");
    cmd.arg("-c")
        .arg(NETNS_SCRIPT)
        .arg("netns")
        .arg(exe)
        .args(std::env::args_os().skip(1))
        .env(NETNS_MARKER_ENV, marker.path());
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
    let status = child
        .wait()
        .context("waiting for the run in its private network namespace")?;
    let inside = std::fs::metadata(marker.path()).is_ok_and(|m| m.len() > 0);
    Ok((status, inside))
}

/// `bags/<UTC date-time>`, the default bag directory.
pub fn default_bag_dir() -> PathBuf {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rem) = (now / 86_400, now % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    PathBuf::from(format!(
        "bags/ipiv_{y:04}_{m:02}_{d:02}-{:02}_{:02}_{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    ))
}

/// A `--duration-s` as a Duration, or why not.
fn duration_arg(d: Option<f64>) -> anyhow::Result<Option<Duration>> {
    d.map(|d| {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration-s {d:?} must be a number of seconds > 0");
        }
        let too_long = || format!("--duration-s {d:?} is longer than this clock can count");
        let dur = Duration::try_from_secs_f64(d).with_context(too_long)?;
        std::time::Instant::now()
            .checked_add(dur)
            .with_context(too_long)?;
        Ok(dur)
    })
    .transpose()
}

pub fn view(a: ViewArgs) -> anyhow::Result<()> {
    let a = match &a.node_set {
        Some(p) => NodeSet::load(p)?
            .view
            .context("the node set's config has no live view")?,
        None => a,
    };
    let summary = crate::ros::tools::live_view::run(&crate::ros::tools::live_view::ViewConfig {
        dds: a.dds.options()?,
        addr: crate::commands::node_args::parse_addr(&a.addr).context("--addr")?,
        duration: duration_arg(a.duration_s)?,
    })?;
    eprintln!(
        "live view on ws://{} logged {}{}",
        summary.addr,
        summary
            .forwarded
            .iter()
            .map(|(t, n)| format!("{t} {n}"))
            .collect::<Vec<_>>()
            .join(", "),
        if summary.bad > 0 {
            format!("; {} samples unreadable", summary.bad)
        } else {
            String::new()
        }
    );
    Ok(())
}

pub fn record(a: RecordArgs) -> anyhow::Result<()> {
    let a = match &a.node_set {
        Some(p) => NodeSet::load(p)?
            .record
            .context("the node set's config has no recorder")?,
        None => a,
    };
    let duration = duration_arg(a.duration_s)?;
    let out = a.out.unwrap_or_else(default_bag_dir);
    let summary = crate::ros::tools::recorder::run(&crate::ros::tools::recorder::RecordConfig {
        dds: a.dds.options()?,
        out,
        zstd: a.zstd,
        duration,
    })?;
    let n: u64 = summary.topics.iter().map(|t| t.count).sum();
    eprintln!(
        "recorded {n} messages ({}) into {}",
        summary
            .topics
            .iter()
            .map(|t| format!("{} {}", t.name, t.count))
            .collect::<Vec<_>>()
            .join(", "),
        summary.dir.display()
    );
    Ok(())
}

pub fn sim(a: SimArgs) -> anyhow::Result<()> {
    let a = match &a.node_set {
        Some(p) => NodeSet::load(p)?.sim,
        None => a,
    };
    a.sched.apply();
    if a.start_episode
        .checked_add(a.episodes.unwrap_or(1))
        .is_none()
    {
        bail!(
            "--start-episode {} {}: the episode index would pass {} (the wire's uint32)",
            a.start_episode,
            a.episodes
                .map_or("and running until stopped".to_string(), |n| format!(
                    "with --episodes {n}"
                )),
            u32::MAX
        );
    }
    let cfg = SimConfig {
        managed: a.lifecycle.managed,
        dds: a.dds.options()?,
        seed_base: a.seed_base,
        start_episode: a.start_episode,
        episodes: a.episodes,
        clock: match a.clock {
            ClockArg::Lockstep => Clock::Lockstep {
                resend: Duration::from_millis(a.resend_ms),
            },
            ClockArg::RealTime => Clock::RealTime {
                period: Duration::from_millis(a.period_ms),
            },
        },
        physics: a.plant.plant(),
        readers: usize::from(a.readers),
        summary: a.summary,
    };
    let s = sim_node::run(&cfg)?;
    if a.quiet {
        return Ok(());
    }
    eprintln!(
        "sim: {} episodes, {} steps in {:.2} s ({:.0} steps/s); latency p50 {:.0} µs p99 {:.0} µs; {} deadline misses, {} stale and {} rejected commands",
        s.episodes.len(),
        s.steps,
        s.wall_s,
        s.steps_per_s,
        s.latency_us_p50,
        s.latency_us_p99,
        s.deadline_misses,
        s.commands_stale,
        s.commands_rejected
    );
    Ok(())
}

pub fn noise(a: NoiseArgs) -> anyhow::Result<()> {
    let a = match &a.node_set {
        Some(p) => NodeSet::load(p)?.noise,
        None => a,
    };
    a.sched.apply();
    noise_node::run(&NoiseConfig {
        managed: a.lifecycle.managed,
        dds: a.dds.options()?,
        model: NoiseModel::new(a.injection.noise, a.sigma, a.injection.warmup)
            .context("--sigma")?,
        fault: a.injection.fault,
        seed_base: a.seed_base,
        readers: usize::from(a.readers),
    })?;
    Ok(())
}

pub fn policy(a: PolicyArgs) -> anyhow::Result<()> {
    let a = match &a.node_set {
        Some(p) => NodeSet::load(p)?.policy,
        None => a,
    };
    a.sched.apply();
    let ipiv = load_policy_agent(&a.model.ipiv)?;
    let vanilla = load_agent(&a.model.vanilla, Algo::Vanilla)
        .with_context(|| "loading the backup network")?;
    policy_node::run(&PolicyConfig {
        managed: a.lifecycle.managed,
        dds: a.dds.options()?,
        ipiv: ipiv.policy(),
        backup: Some(vanilla.policy()),
        estimate: ipiv.estimate_policy(),
        selection: a.model.selection.resolve(a.model.mode(), Some(&ipiv))?,
        filter: Some(a.estimator.filter()?),
        reference: match a.model.controller {
            ControllerArg::Ipiv => None,
            ControllerArg::Lqr => Some(ReferenceController::new(None)),
            ControllerArg::LqrKf => Some(ReferenceController::new(Some(
                a.estimator.filter_with(FilterModel::Linear)?,
            ))),
            ControllerArg::LqrEkf => Some(ReferenceController::new(Some(
                a.estimator.filter_with(FilterModel::Nonlinear)?,
            ))),
        },
        controller: value_name(&a.model.controller),
        command_readers: usize::from(a.command_readers),
        diagnostics_readers: usize::from(a.diagnostics_readers),
    })?;
    Ok(())
}

pub fn run(mut a: RunArgs) -> anyhow::Result<()> {
    // The main job's defaults: PI-triggered estimation, flags held 10 steps.
    a.model.mode.get_or_insert(Mode::Estimate);
    a.model
        .selection
        .detector
        .hold
        .get_or_insert(crate::agent::selection::MAIN_JOB_HOLD);
    if let Some(p) = &a.json {
        crate::commands::args::check_output("--json", p)?;
    }
    // What is injected and what the policy is told, checked before anything starts (or enters
    // a namespace).
    crate::env::noise::NoiseModel::new(a.injection.noise, a.sigma, a.injection.warmup)
        .context("--sigma")?;
    let kf_sigma = match a.kf_sigma.as_str() {
        "told" => crate::control::KfSigma::Told(a.sigma),
        other => other
            .parse::<crate::control::KfSigma>()
            .map_err(|e| anyhow::anyhow!("--kf-sigma: {e} (or told)"))?,
    };
    if a.model.controller == ControllerArg::LqrKf && kf_sigma == crate::control::KfSigma::Auto {
        bail!("--controller lqr+kf is the linear filter told σ (the model-based ceiling): give --kf-sigma told or a σ, or use lqr+ekf, which also runs told nothing");
    }
    // Refused before entering the namespace, so it is said once.
    if matches!(a.clock, ClockArg::Lockstep)
        && a.injection.fault.kind() == crate::env::fault::FaultKind::Lost
    {
        bail!(
            "--fault {} with --clock lockstep: a lockstep simulator waits for the answer to every \
             state, and a lost observation gets none; use --clock real-time (the simulator holds \
             the last command meanwhile)",
            a.injection.fault
        );
    }
    let foxglove = a
        .foxglove
        .as_deref()
        .map(crate::commands::node_args::parse_addr)
        .transpose()
        .context("--foxglove")?;
    if !a.host_network && std::env::var("IPIV_IN_NETNS").as_deref() != Ok("1") {
        // The live view's port is the host's: bound here, handed to the view inside, which
        // relays it (ros::host_port), so Foxglove on this machine can connect.
        let host_listener = foxglove
            .map(crate::ros::tools::host_port::bind_inheritable)
            .transpose()
            .context("--foxglove")?;
        let (status, inside) = rerun_isolated(host_listener)?;
        if !status.success() {
            if inside && status.code() == Some(130) {
                return Err(crate::error::Error::Interrupted.into()); // (the run inside said so too)
            }
            if inside {
                bail!("the node set failed in its private network namespace ({status}; see above)");
            }
            bail!(
                "could not enter a private network namespace ({status}): `unshare` (util-linux) \
                 or `ip` (iproute2) is missing, or user namespaces are disabled; run with \
                 --host-network to join the host's network instead"
            );
        }
        return Ok(());
    }
    if let Some(marker) = std::env::var_os(NETNS_MARKER_ENV) {
        // Tell the launcher outside that the namespace worked.
        let _ = std::fs::write(marker, "inside\n");
    }
    // Check what the children would refuse before starting any of them.
    NoiseModel::new(a.injection.noise, a.sigma, a.injection.warmup)?;
    if a.seed_base.checked_add(u64::from(a.episodes)).is_none() {
        bail!(
            "--seed-base {} with --episodes {}: the seeds would pass {}",
            a.seed_base,
            a.episodes,
            u64::MAX
        );
    }
    let ipiv = load_policy_agent(&a.model.ipiv)?;
    let selection = a.model.selection.resolve(a.model.mode(), Some(&ipiv))?;
    let ais = selection.ais;
    // The simulator's summary: next to --json, else in a private temporary file (removed when
    // the run ends).
    let mut summary_file = None;
    let summary_path = Some(match &a.json {
        Some(p) => p.with_extension("sim.json"),
        None => summary_file
            .insert(
                tempfile::Builder::new()
                    .prefix("ipiv-run-")
                    .suffix(".sim.json")
                    .tempfile()
                    .context("creating a temporary file for the simulator's summary")?,
            )
            .path()
            .to_path_buf(),
    });
    let clock = value_name(&a.clock);
    // Real time: the three nodes run SCHED_FIFO (the launcher, monitor and recorder do not, so
    // they never delay a node). Whether it is granted is tried on a thread of our own first.
    let rt_priority = match (a.clock, a.rt_priority) {
        (ClockArg::RealTime, p) if p > 0 => Some(p),
        _ => None,
    };
    let granted = rt_priority.filter(|&p| {
        match std::thread::spawn(move || crate::ros::framework::priority::set_fifo(p)).join() {
            Ok(Ok(())) => true,
            Ok(Err(e)) => {
                eprintln!("warning: {e}");
                false
            }
            Err(_) => false,
        }
    });
    let scheduler = match (rt_priority, granted) {
        (_, Some(p)) => format!("SCHED_FIFO priority {p} for the sim, noise and policy nodes"),
        (Some(_), None) => "the normal scheduler (SCHED_FIFO refused)".to_string(),
        (None, None) => "the normal scheduler".to_string(),
    };
    // Only a granted priority is passed on (a refused one would warn three times more).
    let sched = SchedArgs {
        rt_priority: granted.unwrap_or(0),
    };
    // Every node waits for the node set's readers of its outputs: the monitor, the nodes
    // downstream, the recorder and any extra readers. Not for the live view: it is best effort
    // (a run goes on without it, and a respawned node must not wait for a view that died).
    // At most 65 (--extra-readers ≤ 64 and the recorder): every count below fits a u8.
    let extra = a.extra_readers.saturating_add(u8::from(!a.no_record));
    let record = (!a.no_record).then(|| a.record.clone().unwrap_or_else(default_bag_dir));
    let node_set = NodeSet {
        sim: SimArgs {
            dds: a.dds.clone(),
            sched: sched.clone(),
            // Started unconfigured; the launcher configures and activates each.
            lifecycle: LifecycleArgs { managed: true },
            seed_base: a.seed_base,
            start_episode: 0,
            episodes: Some(a.episodes),
            clock: a.clock,
            plant: a.plant.clone(),
            period_ms: a.period_ms,
            resend_ms: DEFAULT_RESEND_MS,
            readers: extra.saturating_add(2),
            summary: summary_path.clone(),
            quiet: true,
            node_set: None,
        },
        noise: NoiseArgs {
            dds: a.dds.clone(),
            sched: sched.clone(),
            // Started unconfigured; the launcher configures and activates each.
            lifecycle: LifecycleArgs { managed: true },
            sigma: a.sigma,
            injection: a.injection.clone(),
            seed_base: a.seed_base,
            readers: extra.saturating_add(2),
            node_set: None,
        },
        policy: PolicyArgs {
            dds: a.dds.clone(),
            sched,
            // Started unconfigured; the launcher configures and activates each.
            lifecycle: LifecycleArgs { managed: true },
            model: a.model.clone(),
            // The policy's filter is told nothing (auto), or the noise the injector adds.
            estimator: EstimatorArgs {
                kf_sigma,
                kf_noise: a.injection.noise,
                kf_model: crate::control::Model::default(),
                kf_warmup: a.injection.warmup,
            },
            command_readers: extra.saturating_add(2),
            diagnostics_readers: extra.saturating_add(1),
            node_set: None,
        },
        record: record.as_ref().map(|dir| RecordArgs {
            dds: a.dds.clone(),
            out: Some(dir.clone()),
            zstd: false,
            duration_s: None,
            node_set: None,
        }),
        view: a.foxglove.as_ref().map(|addr| ViewArgs {
            dds: a.dds.clone(),
            addr: addr.clone(),
            duration_s: None,
            node_set: None,
        }),
    };
    let node_set_file = tempfile::Builder::new()
        .prefix("ipiv-node-set-")
        .suffix(".json")
        .tempfile()
        .context("creating a temporary file for the node set's config")?;
    node_set.write(node_set_file.path())?;
    let cfg = LaunchConfig {
        dds: a.dds.options()?,
        episodes: a.episodes,
        node_set: node_set_file.path().to_path_buf(),
        record,
        view: a.foxglove.is_some(),
        host_listener: match a.foxglove {
            Some(_) => crate::ros::tools::host_port::claim()?,
            None => None,
        },
        timeout: Duration::from_secs(a.timeout_s),
        onset: crate::experiments::eval::onset(&NoiseModel::new(
            a.injection.noise,
            a.sigma,
            a.injection.warmup,
        )?)
        .or(
            (a.injection.fault.kind() != crate::env::fault::FaultKind::None)
                .then_some(a.injection.warmup),
        ),
        plant: Some((a.plant.plant(), a.seed_base)),
        respawn: a.respawn,
    };
    println!(
        "node set: sim ({clock}{}), noise ({} σ={} after {} clean steps{}), policy ({}, IPIV mode {}, AIS {:.2}, filter told {}); {} episodes from seed {}",
        if a.plant.plant().is_gymnasium() { String::new() } else { format!(", {}", a.plant.plant().describe()) },
        a.injection.noise, crate::error::shown(a.sigma), a.injection.warmup,
        if a.injection.fault.kind() == crate::env::fault::FaultKind::None { String::new() } else { format!(", fault {}", a.injection.fault) },
        value_name(&a.model.controller), a.model.mode(), ais,
        match kf_sigma { crate::control::KfSigma::Auto => "nothing (auto)".to_string(), k => format!("σ = {k}") },
        a.episodes, a.seed_base
    );
    let report = launch::run(&cfg, &mut |episode, o| {
        let first = o
            .first_flag
            .map_or("never".to_string(), |t| format!("step {t}"));
        let f = &o.flags;
        let undecided = match o.steps - o.decided.min(o.steps) {
            0 => String::new(),
            n => format!(", {n} steps without a decision"),
        };
        let detected = match (cfg.onset, f.delay) {
            (None, _) => String::new(),
            (Some(_), Some(d)) => format!(", noise detected {d} steps after onset"),
            (Some(_), None) if f.noisy_steps == 0 => ", ended before the noise".to_string(),
            (Some(_), None) => ", noise not detected".to_string(),
        };
        // the plant flag against its ground truth, where there is something to say
        let plant = match &o.plant {
            Some(p) if !a.plant.plant().is_gymnasium() || o.plant_flagged_steps > 0 => {
                crate::commands::reports::plant_flag_summary(p)
            }
            _ => String::new(),
        };
        println!(
            "episode {episode} (seed {}): return {:.0}, flagged {} of {} decided steps ({:.1} %){undecided}, false alarms {} of {} clean steps{detected}, first flag {first}, alternative (rolling/backup/estimate) {} steps{plant}",
            a.seed_base.wrapping_add(u64::from(episode)),
            o.ret,
            o.flagged_steps,
            o.decided,
            100.0 * f64::from(o.flagged_steps) / f64::from(o.decided.max(1)),
            f.clean_flagged,
            f.clean_steps,
            o.alternative_steps
        );
    })?;
    // The offline method this run is: told nothing, or told the injected σ (any other σ has
    // no offline counterpart; it is labelled as told, and said so).
    let told_other = matches!(kf_sigma, crate::control::KfSigma::Told(s) if s != a.sigma);
    if told_other {
        println!(
            "note: the policy's filter is told σ = {kf_sigma} while the injector adds σ = {}; the tables label it as the told-σ method, whose offline counterpart is told the injected σ",
            a.sigma
        );
    }
    let method = a
        .model
        .controller
        .method(a.model.mode(), kf_sigma == crate::control::KfSigma::Auto);
    let records: Vec<Record> = report
        .episodes
        .iter()
        .map(|&(k, outcome)| Record {
            method,
            sigma: a.sigma,
            seed: a.seed_base.wrapping_add(u64::from(k)),
            outcome,
        })
        .collect();
    let pcfg = ProtocolConfig {
        methods: vec![method],
        sigmas: vec![a.sigma],
        seeds: u64::from(a.episodes),
        seed_base: a.seed_base,
        noise: a.injection.noise,
        warmup: a.injection.warmup,
        selection,
        filter: crate::control::Model::default(),
        fault: a.injection.fault,
        physics: a.plant.plant(),
        nis_threshold: None,
    };
    let steps: u64 = report
        .episodes
        .iter()
        .map(|(_, o)| u64::from(o.steps))
        .sum();
    println!(
        "\n{} episodes, {steps} steps in {:.2} s over DDS ({:.0} steps/s)\n\n{}\n{}",
        report.episodes.len(),
        report.wall_s,
        steps as f64 / report.wall_s.max(1e-9),
        protocol::returns_table(&pcfg, &records),
        protocol::detection_table(&pcfg, &records)
    );
    // The simulator's summary, typed (none when it was stopped before it wrote one).
    let sim: Option<SimSummary> = summary_path
        .as_ref()
        .and_then(|p| std::fs::read_to_string(p).ok())
        .filter(|t| !t.trim().is_empty()) // the temporary file, never written
        .map(|t| serde_json::from_str(&t))
        .transpose()
        .context("the simulator's summary")?;
    drop(summary_file); // removes the temporary summary
    if let Some(s) = &sim {
        println!(
            "simulator ({clock}): {:.0} steps/s; state → command latency p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs; {} deadline misses (latest late command {:.1} ms), {} simulator overruns; {} stale and {} rejected commands; {} re-sent states",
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
        if a.clock == ClockArg::RealTime {
            println!("scheduler: {scheduler}");
            println!(
                "platform floor: a bare {:.0} ms timer beside the simulator woke > 10 ms late {} times in {} ticks (p99 {:.0} µs, max {:.1} ms); deadline misses: {} coincide with such a stall, {} attributable to the node set",
                a.period_ms,
                s.floor_stalls,
                s.floor_ticks,
                s.floor_late_us_p99,
                s.floor_late_us_max / 1e3,
                s.misses_platform,
                s.misses_node_set,
            );
        }
    }
    if let Some(b) = &report.bag {
        println!(
            "bag: {} (`ipiv bag info {}`, `ipiv replay {}`)",
            b.display(),
            b.display(),
            b.display()
        );
    }
    if let Some(path) = &a.json {
        reports::write(
            path,
            &RunReport {
                sigma: a.sigma,
                mode: a.model.mode().name().to_string(),
                episodes: report
                    .episodes
                    .iter()
                    .map(|(k, o)| {
                        EpisodeReport::run(*k, a.seed_base.wrapping_add(u64::from(*k)), o)
                    })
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
