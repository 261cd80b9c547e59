//! The node commands — `ipiv sim`, `ipiv noise`, `ipiv policy`, `ipiv record` and `ipiv view`
//! — each from its command line or from its part of a run plan (`--plan FILE`, as `ipiv run`
//! starts it), and what each prints; the nodes themselves live in `ros::nodes` and
//! `ros::tools`, `ipiv run` in [`crate::commands::run`].

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context as _};

use crate::agent::attack::{Attacker, Kind, Target};
use crate::commands::args::{load_agent, load_policy_agent};
use crate::commands::node_args::{ClockArg, NoiseArgs, PolicyArgs, RecordArgs, SimArgs, ViewArgs};
use crate::config::Algo;
use crate::ros::framework::priority::Priority;
use crate::ros::launch::plan::RunPlan;
use crate::ros::nodes::noise_node::{self, AttackPlan, NoiseConfig};
use crate::ros::nodes::policy_config::{self, PolicySpec};
use crate::ros::nodes::policy_node;
use crate::ros::nodes::sim_clock::Clock;
use crate::ros::nodes::sim_node::{self, SimConfig};

/// A child's part of the run plan in `path` (`what`: its name in an error), and the priority
/// the plan gives the nodes; in a secured plan the child runs in `node`'s enclave.
fn part<T>(
    path: &Path,
    pick: impl FnOnce(&RunPlan) -> Option<T>,
    (node, what): (&str, &str),
) -> anyhow::Result<(T, Option<Priority>)> {
    let plan = RunPlan::load(path)?;
    let part =
        pick(&plan).with_context(|| format!("the run plan {} has no {what}", path.display()))?;
    if let Some(keystore) = &plan.parts().security {
        use crate::ros::framework::security;
        security::configure(security::Settings::node_set(keystore, node));
    }
    Ok((part, plan.parts().scheduler.priority()))
}

/// Applies a SCHED_FIFO priority to this process's threads from now on (a refusal warns).
fn apply(priority: Option<Priority>) {
    if let Some(p) = priority {
        p.apply();
    }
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
    let cfg = match &a.plan {
        Some(p) => {
            part(
                p,
                |plan| plan.parts().view.clone(),
                ("live_view", "live view"),
            )?
            .0
        }
        None => crate::ros::tools::live_view::ViewConfig {
            dds: a.dds.options()?,
            addr: crate::commands::node_args::parse_addr(&a.addr).context("--addr")?,
            duration: duration_arg(a.duration_s)?,
            robot: a.robot.topics(),
        },
    };
    let summary = crate::ros::tools::live_view::run(&cfg)?;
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
    let cfg = match &a.plan {
        Some(p) => {
            part(
                p,
                |plan| plan.parts().record.clone(),
                ("recorder", "recorder"),
            )?
            .0
        }
        None => crate::ros::tools::recorder::RecordConfig {
            dds: a.dds.options()?,
            duration: duration_arg(a.duration_s)?,
            robot: a.robot.topics(),
            out: a.out.unwrap_or_else(default_bag_dir),
            zstd: a.zstd,
        },
    };
    let summary = crate::ros::tools::recorder::run(&cfg)?;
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
    let (cfg, priority, quiet) = match &a.plan {
        Some(p) => {
            let (cfg, priority) = part(
                p,
                |plan| Some(plan.parts().sim.clone()),
                ("sim", "simulator"),
            )?;
            (cfg, priority, true) // `ipiv run` prints its own summary
        }
        None => {
            let real_time = a.clock == ClockArg::RealTime;
            let (ms, flag) = match real_time {
                true => (a.period_ms, "--period-ms"),
                false => (a.resend_ms, "--resend-ms"),
            };
            let cfg = SimConfig {
                managed: a.lifecycle.managed,
                dds: a.dds.options()?,
                seed_base: a.seed_base,
                start_episode: a.start_episode,
                episodes: a.episodes,
                clock: Clock::new(real_time, ms, flag)?,
                physics: a.plant.plant(),
                readers: usize::from(a.readers),
                await_answers: a.await_answers,
                summary: a.summary.clone(),
            };
            (cfg, a.sched.priority(), a.quiet)
        }
    };
    apply(priority);
    let s = sim_node::run(&cfg)?;
    if quiet {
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
    // (a pipeline attack copies the policy as the plan launches it)
    let (cfg, policy, priority) = match &a.plan {
        Some(p) => {
            let pick =
                |plan: &RunPlan| Some((plan.parts().noise.clone(), plan.parts().policy.clone()));
            let ((cfg, policy), priority) = part(p, pick, ("noise", "noise injector"))?;
            (cfg, Some(policy), priority)
        }
        None => (
            NoiseConfig {
                managed: a.lifecycle.managed,
                dds: a.dds.options()?,
                model: a.injection.model(a.sigma)?,
                fault: a.injection.fault,
                seed_base: a.seed_base,
                readers: usize::from(a.readers),
                attack: None,
                robot: a.robot.contract()?,
            },
            None,
            a.sched.priority(),
        ),
    };
    apply(priority);
    let from = cfg.model.warmup(); // from the end of the warm-up, as the noise starts
    let attacker = (cfg.attack.as_ref())
        .map(|p| attacker(p, from, policy.as_ref()))
        .transpose()?;
    noise_node::run(&cfg, attacker)?;
    Ok(())
}

/// The attacker `plan` says from step `from` on, its network loaded from its checkpoint (or
/// the shipped one); a pipeline attack copies `policy`, the policy node as launched.
fn attacker(plan: &AttackPlan, from: u32, policy: Option<&PolicySpec>) -> anyhow::Result<Attacker> {
    let ckpt = match plan.spec.target {
        Target::Vanilla => load_agent(&plan.checkpoint, Algo::Vanilla)?,
        Target::SaDqn => load_agent(&plan.checkpoint, Algo::SaDqn)?,
        Target::Ipiv => load_policy_agent(&plan.checkpoint)?,
    };
    let net = ckpt.policy().net().clone();
    let mut a = Attacker::new(plan.spec, net, plan.scale, from)?;
    if let Some(w) = plan.watched {
        a = a.watching(w);
    }
    match (plan.spec.kind, policy) {
        (Kind::Pipeline | Kind::Stealthy, Some(spec)) => {
            let copy = (policy_config(spec, load_policy_agent(&spec.ipiv)?))
                .and_then(|cfg| Ok(policy_config::initial(&cfg)?.1))
                .context("the pipeline attack's copy of the policy")?;
            Ok(a.through(copy)?)
        }
        (Kind::Pipeline | Kind::Stealthy, None) => bail!(
            "attack {}: a pipeline attack needs the run plan's policy to copy (ipiv run starts it)",
            plan.spec.spec()
        ),
        _ => Ok(a),
    }
}

/// The policy node's config from its spec and its IPIV checkpoint, the backup network loaded
/// from its checkpoint.
fn policy_config(
    spec: &PolicySpec,
    ipiv: crate::agent::Checkpoint,
) -> anyhow::Result<policy_config::PolicyConfig> {
    let vanilla =
        load_agent(&spec.vanilla, Algo::Vanilla).with_context(|| "loading the backup network")?;
    Ok(spec.config(
        ipiv.policy(),
        Some(vanilla.policy()),
        ipiv.estimate_policy(),
        ipiv.calibration.as_ref().and_then(|c| c.sensor),
    )?)
}

pub fn policy(a: PolicyArgs) -> anyhow::Result<()> {
    // The priority first: the threads a checkpoint's load starts run under it too.
    let (spec, ipiv) = match &a.plan {
        Some(p) => {
            let (spec, priority) = part(
                p,
                |plan| Some(plan.parts().policy.clone()),
                ("policy", "policy"),
            )?;
            apply(priority);
            let ipiv = load_policy_agent(&spec.ipiv)?;
            (spec, ipiv)
        }
        None => {
            apply(a.sched.priority());
            let ipiv = load_policy_agent(&a.model.ipiv)?;
            // the filter checked here, so a bad --kf-sigma is named as given
            a.estimator.filter()?;
            let spec = PolicySpec {
                managed: a.lifecycle.managed,
                dds: a.dds.options()?,
                ipiv: a.model.ipiv.clone(),
                vanilla: a.model.vanilla.clone(),
                selection: a.model.selection.resolve(a.model.mode(), Some(&ipiv))?,
                filter: a.estimator.spec(),
                controller: a.model.controller,
                command_readers: usize::from(a.command_readers),
                diagnostics_readers: usize::from(a.diagnostics_readers),
                robot: a.robot.contract()?,
            };
            (spec, ipiv)
        }
    };
    policy_node::run(&policy_config(&spec, ipiv)?)?;
    Ok(())
}
