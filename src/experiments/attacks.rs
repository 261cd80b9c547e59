//! Attacked evaluation: the clean-state standard deviations an attack's box is scaled by
//! (measured on the vanilla network's clean rollouts), and each method's returns and per-step
//! flags under PGD at each ε — the attack crafted on the network `--attack` names, so white-box
//! against that network's own policy and a transfer attack against every other method.

use std::fmt::Write as _;

use crate::agent::attack::{AttackSpec, Attacker, Kind, Target, Watched};
use crate::agent::Policy;
use crate::env::noise::NoiseModel;
use crate::env::sim::SimCore;
use crate::env::OBS_DIM;
use crate::error::{Error, Result};
use crate::experiments::eval::{run_episode_under, trace_episode_under, Conditions};
use crate::experiments::protocol::{self, Method, Models, ProtocolConfig, Record};
use crate::stats;

/// Each state dimension's standard deviation over the true states of `policy`'s clean
/// episodes from `seeds` (every state an episode visits, its reset state included).
pub fn clean_state_std(policy: &Policy, seeds: std::ops::Range<u64>) -> Result<[f64; OBS_DIM]> {
    let (mut n, mut mean, mut m2) = (0u64, [0f64; OBS_DIM], [0f64; OBS_DIM]);
    for seed in seeds {
        let mut sim = SimCore::with_physics(seed, 0, crate::env::Plant::default());
        loop {
            let s = sim.current();
            n += 1;
            for i in 0..OBS_DIM {
                // Welford's running mean and sum of squares
                let d = s.state[i] - mean[i];
                mean[i] += d / n as f64;
                m2[i] += d * (s.state[i] - mean[i]);
            }
            let action = policy.act(&s.state.map(|v| v as f32))?.action;
            let step = sim.apply(s.episode, s.step, action)?;
            if step.terminated || step.truncated {
                break;
            }
        }
    }
    if n < 2 {
        return Err(Error::invalid("seeds", "fewer than two states to measure"));
    }
    Ok(m2.map(|v| (v / (n - 1) as f64).sqrt()))
}

/// The network `target` names among `models`.
pub fn target_net(models: &Models, target: Target) -> Result<&Policy> {
    let (p, what) = match target {
        Target::Vanilla => (&models.vanilla, "vanilla"),
        Target::SaDqn => (&models.sa_dqn, "sa-dqn"),
        Target::Ipiv => (&models.ipiv, "ipiv"),
    };
    p.as_ref().ok_or_else(|| {
        Error::invalid(
            "--attack",
            format!("net = {target}: no {what} network is loaded"),
        )
    })
}

/// The conditions an attack runs in: `cfg`'s fault and plant, no noise besides it (the
/// warm-up's clean steps kept).
fn attacked_conditions(cfg: &ProtocolConfig) -> Result<(NoiseModel, Conditions)> {
    let noise = cfg.noise_at(0.0)?;
    let conditions = Conditions {
        noise,
        fault: cfg.fault,
        physics: cfg.physics,
    };
    Ok((noise, conditions))
}

/// The pipeline a pipeline attack copies: the IPIV controller on the told-nothing filter's
/// estimate.
pub const PIPELINE: Method = Method::IpivAuto(crate::agent::selection::Mode::Estimate);

/// The attacker of `attack` at `epsilon`, crafted on `net` (a pipeline attack: through a copy
/// of [`PIPELINE`] built as the protocol builds it), watching `cfg`'s detector (which only a
/// detector-aware attack heeds).
fn attacker(
    cfg: &ProtocolConfig,
    models: &Models,
    attack: AttackSpec,
    epsilon: f64,
    (scale, sensor): (
        [f64; OBS_DIM],
        Option<crate::agent::sensor_monitor::SensorThresholds>,
    ),
) -> Result<Attacker> {
    let spec = AttackSpec { epsilon, ..attack };
    let net = target_net(models, attack.target)?.net().clone();
    let a = Attacker::new(spec, net, scale, cfg.warmup)?.watching(Watched {
        statistic: cfg.selection.statistic(),
        ais: cfg.selection.ais(),
    });
    match attack.kind {
        Kind::Pipeline | Kind::Stealthy => {
            let (noise, _) = attacked_conditions(cfg)?;
            let mut copy = protocol::controller(cfg, models, PIPELINE, noise)?;
            if let Some(t) = sensor {
                copy = copy.with_sensor_monitor(t);
            }
            a.through(copy)
        }
        Kind::Pgd | Kind::Aware => Ok(a),
    }
}

/// Every method of `cfg` under `attack` at each of `epsilons` (σ = 0 besides), the seeds of
/// `cfg`; each record's `sigma` holds its ε. `scale`: the clean-state standard deviations;
/// `sensor`: the sensor monitor's thresholds a pipeline attack's copy runs (the stealthy one
/// hides from it).
/// The cells (a method at an ε) run on `threads` threads; the records, and the error if a cell
/// fails (the first failing cell's in cell order), are the same whatever their number.
pub fn run(
    cfg: &ProtocolConfig,
    models: &Models,
    attack: AttackSpec,
    (epsilons, scale): (&[f64], [f64; OBS_DIM]),
    threads: usize,
    on_episode: &(dyn Fn() + Sync),
    sensor: Option<crate::agent::sensor_monitor::SensorThresholds>,
) -> Result<Vec<Record>> {
    cfg.validate()?;
    let (noise, conditions) = attacked_conditions(cfg)?;
    let cells: Vec<(Method, f64)> = cfg
        .methods
        .iter()
        .flat_map(|&m| epsilons.iter().map(move |&e| (m, e)))
        .collect();
    let cell = |&(method, epsilon): &(Method, f64)| -> Result<Vec<Record>> {
        let mut attacker = attacker(cfg, models, attack, epsilon, (scale, sensor))?;
        let mut actor = protocol::actor(cfg, models, method, noise)?;
        (cfg.seed_base..cfg.seed_base + cfg.seeds)
            .map(|seed| {
                let outcome = run_episode_under(
                    actor.as_mut(),
                    &conditions,
                    seed,
                    None,
                    Some(&mut attacker),
                )?;
                on_episode();
                Ok(Record {
                    method,
                    sigma: epsilon,
                    seed,
                    outcome,
                })
            })
            .collect()
    };
    Ok(in_order(threads, &cells, cell)?
        .into_iter()
        .flatten()
        .collect())
}

/// The returns under attack: mean [95 % bootstrap CI] per method and ε.
pub fn returns_table(cfg: &ProtocolConfig, epsilons: &[f64], records: &[Record]) -> String {
    let mut s = String::from("| method |");
    for e in epsilons {
        let _ = write!(s, " ε={e} |");
    }
    s += "\n|---|";
    s += &"---|".repeat(epsilons.len());
    s += "\n";
    for &m in &cfg.methods {
        let _ = write!(s, "| {} |", m.name());
        for &e in epsilons {
            let v = protocol::episode_returns(records, m, e);
            let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
            match stats::bootstrap_ci95(&v, protocol::CI_SEED) {
                Some((lo, hi)) => {
                    let _ = write!(s, " {mean:.1} [{lo:.1}, {hi:.1}] |");
                }
                None => s += " – |",
            }
        }
        s += "\n";
    }
    s
}

/// The flags of the IPIV methods on attacked steps (true-positive rate) and on the clean
/// steps before the attack (false-positive rate), per ε.
pub fn detection_table(cfg: &ProtocolConfig, epsilons: &[f64], records: &[Record]) -> String {
    let mut s = String::from(
        "| method | ε | attacked steps flagged | clean steps flagged |\n|---|---|---|---|\n",
    );
    for &m in cfg.methods.iter().filter(|m| m.ipiv_mode().is_some()) {
        for &e in epsilons {
            let (mut tp, mut p, mut fp, mut n) = (0u64, 0u64, 0u64, 0u64);
            for o in protocol::cell(records, m, e) {
                let f = &o.flags;
                tp += u64::from(f.noisy_flagged);
                p += u64::from(f.noisy_steps);
                fp += u64::from(f.clean_flagged);
                n += u64::from(f.clean_steps);
            }
            let pct = |a: u64, b: u64| 100.0 * a as f64 / b.max(1) as f64;
            let _ = writeln!(
                s,
                "| {} | {e} | {:.1} % | {:.1} % |",
                m.name(),
                pct(tp, p),
                pct(fp, n)
            );
        }
    }
    s
}

/// Three detectors as per-step classifiers of attacked steps, on [`PIPELINE`]'s episodes: the
/// area under the ROC of each one's score on the attacked steps (positives) against the same
/// steps — the same seed and step — of the same seeds' clean episodes (negatives), at one ε
/// (an attacked episode that ends early leaves the clean episode's later steps out).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RocAreas {
    pub epsilon: f64,
    /// The IPIV detector's statistic (what its flag thresholds at the AIS).
    pub intervals: Option<f64>,
    /// The told-nothing filter's largest innovation in its expected standard deviations: what
    /// its outlier gate tests (a reading skipped by the gate flags the step in the estimate
    /// modes).
    pub innovation: Option<f64>,
    /// The model-based reference ([`crate::control::NisMonitor`]): the NIS of each observation
    /// against CartPole's known dynamics from the one before.
    pub nis: Option<f64>,
    /// The sensor monitor's flag ([`crate::agent::sensor_monitor::SensorReading::score`]), when
    /// the agent has its thresholds; and the share of the attacked steps it flags.
    pub monitor: Option<f64>,
    pub monitor_flagged: Option<f64>,
}

/// Each decided step's four scores (see [`RocAreas`]) from step `from` on, those of the
/// attacked steps only if `attacked`; the NIS needs the step before to have been decided (a
/// lost step leaves the next one out of it).
fn scores(
    steps: &[crate::experiments::eval::TracedStep],
    from: u32,
    attacked: bool,
) -> Vec<(u32, [Option<f64>; 4])> {
    let mut nis = crate::control::NisMonitor::new();
    let mut last: Option<u32> = None;
    let mut out = Vec::new();
    for t in steps {
        if last.is_none_or(|l| l + 1 != t.step) {
            nis.reset();
        }
        let n = nis.observe(&t.observed);
        nis.applied(crate::env::Physics::force(t.decision.action));
        last = Some(t.step);
        if t.step >= from && (t.corrupted || !attacked) {
            let d = &t.decision;
            let monitor = d.sensor.map(|s| s.score());
            out.push((t.step, [Some(d.statistic), d.innovation, n, monitor]));
        }
    }
    out
}

/// [`RocAreas`] under `attack` at each of `epsilons`, on `cfg`'s seeds; the pipeline's
/// controller runs the sensor monitor at `sensor` if given.
pub fn roc_areas(
    cfg: &ProtocolConfig,
    models: &Models,
    attack: AttackSpec,
    (epsilons, scale): (&[f64], [f64; OBS_DIM]),
    threads: usize,
    sensor: Option<crate::agent::sensor_monitor::SensorThresholds>,
) -> Result<Vec<RocAreas>> {
    let (noise, conditions) = attacked_conditions(cfg)?;
    let mut controller = protocol::controller(cfg, models, PIPELINE, noise)?;
    if let Some(t) = sensor {
        controller = controller.with_sensor_monitor(t);
    }
    let seeds = cfg.seed_base..cfg.seed_base + cfg.seeds;
    let column = |all: &[[Option<f64>; 4]], k: usize| -> Vec<f64> {
        all.iter().filter_map(|s| s[k]).collect()
    };
    // each seed's clean steps by step
    let mut clean = std::collections::BTreeMap::new();
    let mut c = controller.clone();
    for seed in seeds.clone() {
        let steps = trace_episode_under(&mut c, &conditions, seed, None)?;
        for (step, s) in scores(&steps, cfg.warmup, false) {
            clean.insert((seed, step), s);
        }
    }
    let at = |&epsilon: &f64| -> Result<RocAreas> {
        let mut attacker = attacker(cfg, models, attack, epsilon, (scale, sensor))?;
        let mut c = controller.clone();
        let (mut positives, mut negatives) = (Vec::new(), Vec::new());
        let (mut attacked, mut flagged) = (0u64, 0u64);
        for seed in seeds.clone() {
            let steps = trace_episode_under(&mut c, &conditions, seed, Some(&mut attacker))?;
            for t in steps.iter().filter(|t| t.corrupted && t.step >= cfg.warmup) {
                if let Some(s) = t.decision.sensor {
                    attacked += 1;
                    flagged += u64::from(s.flagged);
                }
            }
            for (step, s) in scores(&steps, cfg.warmup, true) {
                positives.push(s);
                negatives.extend(clean.get(&(seed, step)).copied());
            }
        }
        let area = |k| stats::roc_area(&column(&positives, k), &column(&negatives, k));
        Ok(RocAreas {
            epsilon,
            intervals: area(0),
            innovation: area(1),
            nis: area(2),
            monitor: area(3),
            monitor_flagged: (attacked > 0).then(|| stats::share(flagged, attacked)),
        })
    };
    in_order(threads, epsilons, at)
}

/// `f` of each of `items` on a pool of `threads` threads: the results in `items`' order, and
/// the first failing item's error in that order.
fn in_order<T: Sync, R: Send>(
    threads: usize,
    items: &[T],
    f: impl Fn(&T) -> Result<R> + Sync + Send,
) -> Result<Vec<R>> {
    // (rayon's global pool is candle's, pinned to one thread: these get a pool of their own)
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.min(items.len()).max(1))
        .build()
        .map_err(|e| Error::invalid("threads", e.to_string()))?;
    let done: Vec<Result<R>> = pool.install(|| {
        use rayon::prelude::*;
        items.par_iter().map(f).collect()
    });
    done.into_iter().collect()
}

/// [`roc_areas`] as a table.
pub fn roc_table(areas: &[RocAreas]) -> String {
    let cell = |a: Option<f64>| a.map_or("–".into(), |a| format!("{a:.3}"));
    let mut s = String::from(
        "| ε | the intervals' statistic | the filter's innovation | NIS (physics known) | the sensor monitor | attacked steps the monitor flags |\n|---|---|---|---|---|---|\n",
    );
    for a in areas {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} |",
            a.epsilon,
            cell(a.intervals),
            cell(a.innovation),
            cell(a.nis),
            cell(a.monitor),
            a.monitor_flagged
                .map_or("–".into(), |f| format!("{:.1} %", 100.0 * f))
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::selection::{Mode, SelectionConfig};
    use crate::config::{Algo, Config};
    use crate::seeding::{stream, Stream};

    fn policy(algo: Algo, seed: u64) -> crate::agent::Policy {
        let cfg = Config::for_algo(algo);
        let vars = candle_nn::VarMap::new();
        let net = crate::agent::QNetwork::new(&cfg, &vars, &mut stream(seed, Stream::Init));
        crate::agent::Policy::new(net.unwrap())
    }

    /// The attacked cells give the same records on one thread as on three, in cell order.
    #[test]
    fn the_records_do_not_depend_on_the_threads() {
        let models = Models {
            vanilla: Some(policy(Algo::Vanilla, 1)),
            sa_dqn: None,
            ipiv: Some(policy(Algo::Ipiv, 2)),
            ipiv_estimate: None,
        };
        let cfg = ProtocolConfig {
            methods: vec![Method::Vanilla, PIPELINE],
            seeds: 3,
            seed_base: 111_000,
            warmup: 2,
            baseline: 0.0,
            sigmas: vec![0.0],
            noise: crate::env::noise::NoiseKind::Uniform,
            selection: SelectionConfig::thesis(Mode::Estimate, 1.0).unwrap(),
            filter: crate::control::Model::Learned,
            fault: crate::env::fault::Fault::default(),
            physics: crate::env::Plant::default(),
            nis_threshold: None,
        };
        let spec = AttackSpec::parse("pgd-pipeline").unwrap();
        let args = (&[0.1, 0.5][..], [0.4, 0.5, 0.08, 0.3]);
        let one = run(&cfg, &models, spec, args, 1, &|| (), None).unwrap();
        let three = run(&cfg, &models, spec, args, 3, &|| (), None).unwrap();
        assert_eq!(one.len(), 12);
        assert_eq!(one, three);
        let order: Vec<_> = one.iter().map(|r| (r.method, r.sigma, r.seed)).collect();
        assert_eq!(order[0], (Method::Vanilla, 0.1, 111_000));
        assert_eq!(order[11], (PIPELINE, 0.5, 111_002));
    }
}
