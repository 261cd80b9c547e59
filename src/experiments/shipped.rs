//! The trained agents shipped in `models/`, embedded in the binary so `ipiv` works anywhere.

use crate::agent::Checkpoint;
use crate::config::Algo;
use crate::error::Result;

macro_rules! embedded {
    ($dir:literal) => {
        (
            include_str!(concat!("../../models/", $dir, "/config.toml")),
            include_bytes!(concat!("../../models/", $dir, "/model.safetensors")).as_slice(),
            include_str!(concat!("../../models/", $dir, "/summary.json")),
        )
    };
}

/// The shipped noise-aware IPIV agent (`models/ipiv-noisy`, trained with σ ~ U(0, 0.5) per
/// episode): the default of the policy node and `ipiv run`, because its intervals see noise.
/// Its companion `models/ipiv-noisy/estimate` (trained on the filter's estimates,
/// `train.obs_filter`) acts on the estimate while the intervals flag.
pub fn noise_aware() -> Result<Checkpoint> {
    let (config, model, summary) = embedded!("ipiv-noisy");
    let mut ckpt = Checkpoint::from_bytes("ipiv-noisy", config, model, summary)?;
    let (config, model, summary) = embedded!("ipiv-noisy/estimate");
    ckpt.estimate =
        Some(Checkpoint::from_bytes("ipiv-noisy/estimate", config, model, summary)?.net);
    let text = include_str!("../../models/ipiv-noisy/calibration.json");
    ckpt.calibration = Some(serde_json::from_str(text).map_err(|e| {
        crate::error::Error::checkpoint("<embedded:ipiv-noisy>/calibration.json", e.to_string())
    })?);
    Ok(ckpt)
}

/// The shipped agent for `algo` (the thesis protocol's) (trained with `ipiv train --config models/<algo>/config.toml`).
pub fn load(algo: Algo) -> Result<Checkpoint> {
    let (config, model, summary) = match algo {
        Algo::Vanilla => embedded!("vanilla"),
        Algo::Ipiv => embedded!("ipiv"),
        Algo::SaDqn => embedded!("sa-dqn"),
    };
    let mut ckpt = Checkpoint::from_bytes(algo.name(), config, model, summary)?;
    if algo == Algo::Ipiv {
        let text = include_str!("../../models/ipiv/calibration.json");
        ckpt.calibration = Some(serde_json::from_str(text).map_err(|e| {
            crate::error::Error::checkpoint("<embedded:ipiv>/calibration.json", e.to_string())
        })?);
    }
    Ok(ckpt)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shipped_agent_loads_with_its_own_algo() {
        for algo in [Algo::Vanilla, Algo::Ipiv, Algo::SaDqn] {
            let c = load(algo).unwrap();
            assert_eq!(c.config.algo, algo);
            assert!(c.summary.is_some(), "{algo}: summary.json unreadable");
            assert_eq!(c.calibration.is_some(), algo == Algo::Ipiv, "{algo}");
        }
        let n = noise_aware().unwrap();
        assert_eq!(n.config.algo, Algo::Ipiv);
        assert!(n.config.train.obs_noise_max > 0.0);
        assert!(n.estimate.is_some(), "the companion for the estimate");
        assert!(n.calibration.unwrap().budgeted.is_some());
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv-noisy");
        let on_disk = Checkpoint::load(std::path::Path::new(dir)).unwrap();
        assert!(on_disk.estimate.is_some(), "{dir}/estimate is read too");
    }

    /// The default agent in mode `estimate` (flags held as in `ipiv run`) with its companion,
    /// on the estimate of a filter *told the physics and σ* — the companion's training setting,
    /// not the main job's told-nothing filter (tests/docs.rs's README transcript runs that) — at
    /// the σ the targets name, on the tuning range `scenario-checks-a` (30000–30029, looked at);
    /// and the same agent without its companion (the IPIV network acting on the estimate
    /// itself) for contrast, so the test fails if the companion is not the one acting.
    #[test]
    fn the_default_agent_balances_on_a_told_filters_estimate_with_its_companion() {
        use crate::agent::selection::{Mode, SelectionParts, MAIN_JOB_HOLD};
        use crate::control::{KalmanFilter, Model};
        use crate::env::noise::{NoiseKind, NoiseModel, DEFAULT_WARMUP};
        let ckpt = noise_aware().unwrap();
        let setting = ckpt.setting(None).unwrap();
        let cfg = SelectionParts {
            statistic: setting.statistic,
            hold: MAIN_JOB_HOLD,
            ..SelectionParts::thesis(Mode::Estimate, setting.ais)
        }
        .build()
        .unwrap();
        let mean = |sigma: f64, companion: bool| -> f64 {
            let noise = NoiseModel::new(NoiseKind::Uniform, sigma, DEFAULT_WARMUP).unwrap();
            let filter = KalmanFilter::new(Model::Nonlinear, noise);
            let mut c = crate::agent::PiController::new(ckpt.policy(), None, cfg, Some(filter))
                .unwrap()
                .with_estimate_net(if companion {
                    ckpt.estimate_policy()
                } else {
                    None
                });
            let seeds = crate::seed_register::SCENARIO_CHECKS_A.first(30);
            let n = seeds.end - seeds.start;
            seeds
                .map(|s| {
                    crate::experiments::eval::run_episode(&mut c, &noise, s)
                        .unwrap()
                        .ret
                })
                .sum::<f64>()
                / n as f64
        };
        for (sigma, target) in [(0.0, 495.0), (0.3, 495.0), (0.5, 470.0)] {
            let m = mean(sigma, true);
            assert!(m >= target, "σ = {sigma}: mean {m} < {target}");
        }
        let alone = mean(0.5, false);
        assert!(
            alone < mean(0.5, true) - 10.0,
            "without the companion σ = 0.5 gives {alone}: the companion makes no difference"
        );
    }

    /// Noiseless returns of the shipped agents on the reporting range's seeds 0–19 (looked at
    /// during design; training never sees them: its evaluations use the periodic-evaluation
    /// range), at the 500 RESULTS.md reports for them.
    #[test]
    fn shipped_agents_meet_their_noiseless_targets_on_reporting_seeds_0_to_19() {
        let noise = crate::env::noise::NoiseModel::none();
        for (algo, target) in [
            (Algo::Vanilla, 500.0),
            (Algo::Ipiv, 500.0),
            (Algo::SaDqn, 500.0),
        ] {
            let r = crate::experiments::eval::returns(&load(algo).unwrap().policy(), &noise, 0..20)
                .unwrap();
            let mean = r.iter().sum::<f64>() / r.len() as f64;
            assert!(mean >= target, "{algo}: mean {mean} < {target}");
        }
    }

    /// The default agent's calibrated detector on noiseless seeds it was never calibrated,
    /// trained or tuned on: its false alarms stay within a binomial upper bound of the budget
    /// (four standard deviations of a binomial count over these steps). False alarms come in
    /// clusters (a hard stretch of one episode), so the rate of a seed set varies more than a
    /// binomial's; below, the test only asks for a quarter of the budget, so a detector that
    /// has gone dead fails too.
    #[test]
    fn the_default_detector_keeps_its_false_alarm_budget_on_seeds_it_was_not_calibrated_on() {
        use crate::agent::selection::{Mode, SelectionParts};
        let ckpt = noise_aware().unwrap();
        let setting = ckpt.setting(None).unwrap();
        let budget = ckpt
            .calibration
            .as_ref()
            .unwrap()
            .budgeted
            .as_ref()
            .unwrap()
            .budget;
        let cfg = SelectionParts {
            statistic: setting.statistic,
            ..SelectionParts::thesis(Mode::None, setting.ais)
        }
        .build()
        .unwrap();
        let mut c = crate::agent::PiController::new(ckpt.policy(), None, cfg, None).unwrap();
        let noise = crate::env::noise::NoiseModel::none();
        let (mut steps, mut flagged) = (0u64, 0u64);
        for seed in crate::seed_register::UNIT_TEST_CHECKS.first(60) {
            let o = crate::experiments::eval::run_episode(&mut c, &noise, seed).unwrap();
            steps += u64::from(o.steps);
            flagged += u64::from(o.flagged_steps);
        }
        let n = steps as f64;
        let bound = 4.0 * (n * budget * (1.0 - budget)).sqrt();
        let expected = n * budget;
        assert!(
            flagged as f64 <= expected + bound && flagged as f64 >= expected / 4.0,
            "{flagged} of {steps} clean steps flagged; budget {budget} expects {expected:.0} ± {bound:.0}"
        );
    }
}
