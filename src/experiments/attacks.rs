//! Attacked evaluation: the clean-state standard deviations an attack's box is scaled by
//! (measured on the vanilla network's clean rollouts), and each method's returns and per-step
//! flags under PGD at each ε — the attack crafted on the network `--attack` names, so white-box
//! against that network's own policy and a transfer attack against every other method.

use std::fmt::Write as _;

use crate::agent::attack::{AttackSpec, Attacker, Target, Watched};
use crate::agent::Policy;
use crate::env::noise::NoiseModel;
use crate::env::sim::SimCore;
use crate::env::OBS_DIM;
use crate::error::{Error, Result};
use crate::experiments::eval::{run_episode_under, trace_episode_under, Conditions};
use crate::experiments::protocol::{self, Models, ProtocolConfig, Record};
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
    let noise = NoiseModel::new(cfg.noise, 0.0, cfg.warmup)?;
    let conditions = Conditions {
        noise,
        fault: cfg.fault,
        physics: cfg.physics,
    };
    Ok((noise, conditions))
}

/// The attacker of `attack` at `epsilon`, crafted on `net`, watching `cfg`'s detector (which
/// only a detector-aware attack heeds).
fn attacker(
    cfg: &ProtocolConfig,
    attack: AttackSpec,
    epsilon: f64,
    net: &crate::agent::QNetwork,
    scale: [f64; OBS_DIM],
) -> Result<Attacker> {
    let spec = AttackSpec { epsilon, ..attack };
    Ok(
        Attacker::new(spec, net.clone(), scale, cfg.warmup)?.watching(Watched {
            statistic: cfg.selection.statistic,
            ais: cfg.selection.ais,
        }),
    )
}

/// Every method of `cfg` under `attack` at each of `epsilons` (σ = 0 besides), the seeds of
/// `cfg`; each record's `sigma` holds its ε. `scale`: the clean-state standard deviations.
pub fn run(
    cfg: &ProtocolConfig,
    models: &Models,
    attack: AttackSpec,
    epsilons: &[f64],
    scale: [f64; OBS_DIM],
    on_episode: &mut dyn FnMut(),
) -> Result<Vec<Record>> {
    cfg.validate()?;
    let net = target_net(models, attack.target)?.net().clone();
    let (noise, conditions) = attacked_conditions(cfg)?;
    let mut records = Vec::new();
    for &method in &cfg.methods {
        for &epsilon in epsilons {
            let mut attacker = attacker(cfg, attack, epsilon, &net, scale)?;
            let mut actor = protocol::actor(cfg, models, method, noise)?;
            for seed in cfg.seed_base..cfg.seed_base + cfg.seeds {
                let outcome = run_episode_under(
                    actor.as_mut(),
                    &conditions,
                    seed,
                    None,
                    Some(&mut attacker),
                )?;
                records.push(Record {
                    method,
                    sigma: epsilon,
                    seed,
                    outcome,
                });
                on_episode();
            }
        }
    }
    Ok(records)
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

/// The IPIV detector as a per-step classifier of attacked steps: the area under the ROC of its
/// statistic on the attacked steps (positives) against every step of the same seeds' clean
/// episodes (negatives), per ε, for the IPIV network acting alone (ipiv-none) — the
/// statistic the flags threshold, under `attack`.
pub fn roc_areas(
    cfg: &ProtocolConfig,
    models: &Models,
    attack: AttackSpec,
    epsilons: &[f64],
    scale: [f64; OBS_DIM],
) -> Result<Vec<(f64, Option<f64>)>> {
    let ipiv = target_net(models, Target::Ipiv)?.clone();
    let net = target_net(models, attack.target)?.net().clone();
    let (_, conditions) = attacked_conditions(cfg)?;
    let selection = crate::agent::selection::SelectionConfig {
        mode: crate::agent::selection::Mode::None,
        ..cfg.selection
    };
    let mut controller = crate::agent::PiController::new(ipiv, None, selection, None)?;
    let seeds = cfg.seed_base..cfg.seed_base + cfg.seeds;
    let mut negatives = Vec::new();
    for seed in seeds.clone() {
        let steps = trace_episode_under(&mut controller, &conditions, seed, None)?;
        negatives.extend(steps.iter().map(|t| t.decision.statistic));
    }
    let mut out = Vec::new();
    for &epsilon in epsilons {
        let mut attacker = attacker(cfg, attack, epsilon, &net, scale)?;
        let mut positives = Vec::new();
        for seed in seeds.clone() {
            let steps =
                trace_episode_under(&mut controller, &conditions, seed, Some(&mut attacker))?;
            positives.extend(
                steps
                    .iter()
                    .filter(|t| t.corrupted)
                    .map(|t| t.decision.statistic),
            );
        }
        out.push((epsilon, stats::roc_area(&positives, &negatives)));
    }
    Ok(out)
}
