//! Calibration of the noise detector on rollouts of the trained IPIV agent, saved as
//! `calibration.json`. Three rules, each a [`Detector`] setting:
//! - `mean` (thesis §4.3): AIS = the mean interval width over all actions on noiseless
//!   rollouts (the first 20), tested against the *widest* interval — kept for the reproduction tables; it
//!   flags far more than half of the clean steps of a well-trained agent;
//! - `quantile`: the widest-interval threshold at which at most `budget` of the clean steps
//!   flag;
//! - `motion`: the threshold on the widths' step-to-step motion at which at most `budget` of
//!   the clean steps flag (the default: measured to detect noise within a few steps, where
//!   the widest width needs a hundred at σ = 0.1).
//!
//! The false-alarm rates recorded are in-sample: the share of the calibration's clean steps
//! that the detector, run exactly as the selector runs it, flags. Detection delays are measured
//! on noisy calibration rollouts (uniform noise after the thesis's warm-up, σ ∈
//! [`DETECTION_SIGMAS`], their own seeds). Also calibrated at the same budget: the threshold
//! of the model-based reference detector ([`NisMonitor`]).

use serde::{Deserialize, Serialize};

use crate::agent::detector::{Detector, Statistic};
use crate::agent::Policy;
use crate::control::NisMonitor;
use crate::env::noise::{NoiseKind, NoiseModel, DEFAULT_WARMUP};
use crate::env::{CartPole, Physics, N_ACTIONS};
use crate::error::{Error, Result};
use crate::seeding::{stream, Stream};

/// Calibration rollouts use seeds from here on (the register's `calibration` range).
pub const CALIBRATION_SEED_BASE: u64 = crate::seed_register::CALIBRATION.start;

/// Noisy calibration rollouts (the recorded detection delays) use seeds from here on (the
/// register's `detection-calibration` range).
pub const DETECTION_SEED_BASE: u64 = crate::seed_register::DETECTION_CALIBRATION.start;

/// Clean episodes a calibration rolls out unless told otherwise (training calibrates with
/// this many).
pub const DEFAULT_CALIBRATION_EPISODES: u64 = 100;

/// Clean episodes the thesis's mean rule averages over (the first of the calibration's; what
/// this project's reproduction tables were calibrated with).
pub const THESIS_CALIBRATION_EPISODES: usize = 20;

/// The default false-alarm budget: the share of clean steps allowed to flag.
pub const DEFAULT_BUDGET: f64 = 0.01;

/// Noise scales of the noisy calibration rollouts.
pub const DETECTION_SIGMAS: [f64; 3] = [0.1, 0.2, 0.3];

/// Which rule sets the detector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, strum::IntoStaticStr, strum::VariantArray)]
#[strum(serialize_all = "kebab-case")]
pub enum AisRule {
    /// The thesis's: AIS = mean width over all actions, single-step test.
    Mean,
    /// The clean widest-width quantile for the budget.
    Quantile,
    /// The clean width-motion quantile for the budget.
    Motion,
}

crate::names::named_enum!(AisRule, "ais rule", "rule");

impl AisRule {
    /// The statistic the rule bounds.
    pub fn statistic(self) -> Statistic {
        match self {
            Self::Mean | Self::Quantile => Statistic::Widest,
            Self::Motion => Statistic::Motion,
        }
    }
}

/// One rule's detector setting and what it does on the calibration's clean steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuleSetting {
    pub statistic: Statistic,
    /// The threshold, raw Q units.
    pub ais: f64,
    /// Share of the calibration's clean steps this setting flags.
    pub false_alarm_rate: f64,
    /// Median steps from the noise onset to the first flag on the noisy calibration rollouts,
    /// per σ of [`DETECTION_SIGMAS`] (an episode never flagged counts as its noisy length;
    /// None where no rollout reached the onset).
    pub median_delay: Vec<Option<f64>>,
}

/// The budgeted rules (calibration.json files written before budgets lack them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Budgeted {
    /// Share of clean steps allowed to flag.
    pub budget: f64,
    /// The rule a checkpoint uses unless told otherwise.
    pub default_rule: AisRule,
    pub quantile: RuleSetting,
    pub motion: RuleSetting,
    /// Threshold of the model-based reference detector's NIS at the same budget, and the share
    /// of clean steps it flags.
    pub nis_threshold: f64,
    pub nis_false_alarm_rate: f64,
}

/// The calibration, saved as `calibration.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// The thesis's AIS: mean U − L over every action of every clean step of the first
    /// [`THESIS_CALIBRATION_EPISODES`] episodes (raw Q units).
    #[serde(alias = "ais")]
    pub mean_width: f64,
    pub episodes: u64,
    pub steps: u64,
    pub seed_base: u64,
    /// Percentiles of the widest interval per clean step: p50, p90, p95, p99 and the maximum.
    pub p50: f64,
    pub p90: f64,
    pub p95: f64,
    pub p99: f64,
    pub max: f64,
    /// The rules calibrated to a false-alarm budget.
    #[serde(default)]
    pub budgeted: Option<Budgeted>,
    /// The sensor monitor's thresholds (`ipiv calibrate --sensor`), on a sensor with its own
    /// noise σ₀.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensor: Option<crate::agent::sensor_monitor::SensorThresholds>,
}

impl Calibration {
    /// Checks what a detector would use: every width and threshold finite and > 0, the budget
    /// a share in (0, 1). A file edited or written by a diverged training fails here, by name.
    pub fn validate(&self) -> Result<()> {
        // each is a threshold some AIS rule tests against
        let positive = crate::agent::detector::check_ais;
        positive("mean_width", self.mean_width)?;
        for (name, v) in [
            ("p50", self.p50),
            ("p90", self.p90),
            ("p95", self.p95),
            ("p99", self.p99),
            ("max", self.max),
        ] {
            positive(name, v)?;
        }
        if let Some(b) = &self.budgeted {
            if !(b.budget > 0.0 && b.budget < 1.0) {
                return Err(Error::invalid(
                    "budgeted.budget",
                    format!(
                        "{} (a share of clean steps, in (0, 1))",
                        crate::error::shown(b.budget)
                    ),
                ));
            }
            positive("budgeted.quantile.ais", b.quantile.ais)?;
            positive("budgeted.motion.ais", b.motion.ais)?;
            positive("budgeted.nis_threshold", b.nis_threshold)?;
        }
        if let Some(s) = &self.sensor {
            s.validate()?;
        }
        Ok(())
    }

    /// The detector setting of `rule` (default: the calibration's own default, or `mean` in
    /// files from before budgets).
    pub fn setting(&self, rule: Option<AisRule>) -> Result<RuleSetting> {
        let rule = rule.unwrap_or(match &self.budgeted {
            Some(b) => b.default_rule,
            None => AisRule::Mean,
        });
        match (rule, &self.budgeted) {
            (AisRule::Mean, _) => Ok(RuleSetting {
                statistic: Statistic::Widest,
                ais: self.mean_width,
                false_alarm_rate: f64::NAN,
                median_delay: Vec::new(),
            }),
            (AisRule::Quantile, Some(b)) => Ok(b.quantile.clone()),
            (AisRule::Motion, Some(b)) => Ok(b.motion.clone()),
            (r, None) => Err(Error::invalid(
                "ais rule",
                format!(
                    "{r}: this calibration has no false-alarm budget (written by an older ipiv); rerun `ipiv calibrate --model DIR`"
                ),
            )),
        }
    }
}

/// What calibration needs of one rollout: every step's widths and NIS.
struct Rollout {
    widths: Vec<[f32; N_ACTIONS]>,
    nis: Vec<Option<f64>>,
}

/// One greedy episode of `policy` (acting on the observation it is given) under `noise`.
fn rollout(policy: &Policy, noise: &NoiseModel, seed: u64) -> Result<Rollout> {
    let mut env = CartPole::new();
    env.reset(&mut stream(seed, Stream::Reset));
    let mut rng = stream(seed, Stream::Noise);
    let mut obs = noise.apply(0, env.state(), &mut rng).map(|v| v as f32);
    let mut nis = NisMonitor::new();
    let mut out = Rollout {
        widths: Vec::new(),
        nis: Vec::new(),
    };
    for t in 0.. {
        let eval = policy.evaluate(&obs)?;
        let (lo, hi) = eval.interval.ok_or_else(|| {
            Error::invalid(
                "model",
                "AIS calibration needs an IPIV network (it has no interval head)",
            )
        })?;
        out.widths.push(std::array::from_fn(|i| hi[i] - lo[i]));
        out.nis.push(nis.observe(&obs));
        let action = crate::agent::policy::argmax(&eval.q);
        nis.applied(Physics::force(action));
        let s = env.step(action);
        if s.terminated || s.truncated {
            break;
        }
        obs = noise.apply(t + 1, env.state(), &mut rng).map(|v| v as f32);
    }
    Ok(out)
}

/// `statistic` of every step of a rollout, from a fresh detector.
fn statistics(statistic: Statistic, r: &Rollout) -> Vec<f64> {
    let mut d = Detector::new(statistic, f64::INFINITY);
    r.widths.iter().map(|w| d.statistic(w)).collect()
}

/// The smallest threshold of the sorted `values` that at most `budget` of them exceed.
fn threshold_for(sorted: &[f64], budget: f64) -> f64 {
    let allowed = (budget * sorted.len() as f64).floor() as usize;
    sorted[sorted.len() - 1 - allowed.min(sorted.len() - 1)]
}

use crate::stats::{median, quantile};

/// The setting of `statistic` at `budget` over the clean rollouts, with its delays on the
/// noisy ones (one list per σ).
fn setting_for(
    statistic: Statistic,
    clean: &[Rollout],
    noisy: &[Vec<Rollout>],
    budget: f64,
) -> RuleSetting {
    let mut values: Vec<f64> = clean
        .iter()
        .flat_map(|r| statistics(statistic, r))
        .collect();
    values.sort_by(f64::total_cmp);
    let ais = threshold_for(&values, budget);
    let flagged = |r: &Rollout| -> Vec<bool> {
        let mut d = Detector::new(statistic, ais);
        r.widths.iter().map(|w| d.update(w).1).collect()
    };
    let clean_flagged: usize = clean
        .iter()
        .map(|r| flagged(r).into_iter().filter(|&f| f).count())
        .sum();
    let onset = DEFAULT_WARMUP as usize;
    let median_delay = noisy
        .iter()
        .map(|eps| {
            median(
                &eps.iter()
                    .filter(|r| r.widths.len() > onset)
                    .map(|r| {
                        let f = flagged(r);
                        f[onset..]
                            .iter()
                            .position(|&x| x)
                            .unwrap_or(f.len() - onset) as f64
                    })
                    .collect::<Vec<_>>(),
            )
        })
        .collect();
    RuleSetting {
        statistic,
        ais,
        false_alarm_rate: clean_flagged as f64 / values.len().max(1) as f64,
        median_delay,
    }
}

/// Calibrates `policy` (an IPIV network) on `episodes` noiseless rollouts (and `episodes / 2`
/// noisy ones per σ, for the recorded delays) at false-alarm `budget`; `default_rule` is the
/// rule its checkpoint will use by default.
pub fn calibrate(
    policy: &Policy,
    episodes: u64,
    budget: f64,
    default_rule: AisRule,
) -> Result<Calibration> {
    if episodes == 0 {
        return Err(Error::invalid(
            "episodes",
            "0 (calibration needs at least one episode)",
        ));
    }
    if !(budget > 0.0 && budget < 1.0) {
        return Err(Error::invalid(
            "budget",
            format!(
                "{} (the false-alarm budget is a share of clean steps, in (0, 1))",
                crate::error::shown(budget)
            ),
        ));
    }
    let clean: Vec<Rollout> = (0..episodes)
        .map(|k| rollout(policy, &NoiseModel::none(), CALIBRATION_SEED_BASE + k))
        .collect::<Result<_>>()?;
    let noisy_per_sigma = (episodes / 2).max(1);
    let noisy: Vec<Vec<Rollout>> = DETECTION_SIGMAS
        .iter()
        .map(|&sigma| {
            let noise = NoiseModel::new(NoiseKind::Uniform, sigma, DEFAULT_WARMUP)?;
            (0..noisy_per_sigma)
                .map(|k| rollout(policy, &noise, DETECTION_SEED_BASE + k))
                .collect::<Result<Vec<_>>>()
        })
        .collect::<Result<_>>()?;
    let all: Vec<f64> = clean
        .iter()
        .take(THESIS_CALIBRATION_EPISODES)
        .flat_map(|r| r.widths.iter().flat_map(|w| w.map(f64::from)))
        .collect();
    let mean_width = all.iter().sum::<f64>() / all.len() as f64;
    let mut widest_sorted: Vec<f64> = clean
        .iter()
        .flat_map(|r| statistics(Statistic::Widest, r))
        .collect();
    widest_sorted.sort_by(f64::total_cmp);
    let steps = widest_sorted.len() as u64;

    let mut nis_sorted: Vec<f64> = clean
        .iter()
        .flat_map(|r| r.nis.iter().flatten().copied())
        .collect();
    nis_sorted.sort_by(f64::total_cmp);
    let (nis_threshold, nis_false_alarm_rate) = if nis_sorted.is_empty() {
        (f64::MAX, 0.0) // nothing to test: never flags (and stays valid JSON)
    } else {
        let t = threshold_for(&nis_sorted, budget);
        let flagged = nis_sorted.iter().filter(|&&v| v > t).count();
        (t, flagged as f64 / steps as f64)
    };
    Ok(Calibration {
        mean_width,
        episodes,
        steps,
        seed_base: CALIBRATION_SEED_BASE,
        p50: quantile(&widest_sorted, 0.5),
        p90: quantile(&widest_sorted, 0.9),
        p95: quantile(&widest_sorted, 0.95),
        p99: quantile(&widest_sorted, 0.99),
        max: quantile(&widest_sorted, 1.0),
        budgeted: Some(Budgeted {
            budget,
            default_rule,
            quantile: setting_for(Statistic::Widest, &clean, &noisy, budget),
            motion: setting_for(Statistic::Motion, &clean, &noisy, budget),
            nis_threshold,
            nis_false_alarm_rate,
        }),
        // the monitor's thresholds follow from these (the main job acts on them): calibrated
        // anew after them, by `ipiv calibrate --sensor`
        sensor: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::selection::{ActionSelector, Mode, SelectionParts, Selector};
    use crate::agent::QNetwork;
    use crate::config::{Algo, Config};
    use candle_nn::VarMap;

    fn policy(algo: Algo) -> Policy {
        let net = QNetwork::new(
            &Config::for_algo(algo),
            &VarMap::new(),
            &mut stream(0, Stream::Init),
        )
        .unwrap();
        Policy::new(net)
    }

    #[test]
    fn the_thesis_ais_is_the_mean_width_and_percentiles_are_ordered() {
        let c = calibrate(&policy(Algo::Ipiv), 3, 0.05, AisRule::Motion).unwrap();
        // an untrained head has widths near U0 − L0 = 50
        assert!((c.mean_width - 50.0).abs() < 5.0, "{c:?}");
        assert!(c.p50 <= c.p90 && c.p90 <= c.p95 && c.p95 <= c.p99 && c.p99 <= c.max);
        assert!(c.steps >= 3);
        assert_eq!(c.setting(Some(AisRule::Mean)).unwrap().ais, c.mean_width);
        // It survives calibration.json, also where no noisy rollout reached the onset.
        let back: Calibration = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(
            back.setting(None).unwrap().ais,
            c.setting(None).unwrap().ais
        );
        let default = c.setting(None).unwrap();
        assert_eq!(default.statistic, Statistic::Motion);
        assert_eq!(default.ais, c.budgeted.as_ref().unwrap().motion.ais);
    }

    /// The statistic calibrated is the statistic the selector flags: replaying the clean
    /// calibration rollouts through a `Selector` with each calibrated setting flags exactly the
    /// recorded share of steps. (A selector testing another statistic — the widest width
    /// against the motion threshold, the mean width — gives another share.)
    #[test]
    fn the_selector_flags_exactly_the_calibrated_share_of_clean_steps() {
        let p = policy(Algo::Ipiv);
        let c = calibrate(&p, 4, 0.05, AisRule::Motion).unwrap();
        let b = c.budgeted.clone().unwrap();
        for setting in [b.quantile, b.motion] {
            assert!(setting.false_alarm_rate <= 0.05, "{setting:?}");
            assert!(setting.false_alarm_rate > 0.0, "{setting:?}");
            let mut cfg = SelectionParts::thesis(Mode::None, setting.ais);
            cfg.statistic = setting.statistic;
            let mut sel = Selector::new(cfg.build().unwrap()).unwrap();
            let (mut flagged, mut steps) = (0usize, 0usize);
            for k in 0..c.episodes {
                sel.reset();
                let mut env = CartPole::new();
                let mut obs = env.reset(&mut stream(CALIBRATION_SEED_BASE + k, Stream::Reset));
                loop {
                    let eval = p.evaluate(&obs).unwrap();
                    let d = sel.select(&eval, &mut |_| unreachable!()).unwrap();
                    flagged += usize::from(d.flagged);
                    steps += 1;
                    let s = env.step(d.action);
                    obs = s.obs;
                    if s.terminated || s.truncated {
                        break;
                    }
                }
            }
            assert_eq!(steps as u64, c.steps);
            let rate = flagged as f64 / steps as f64;
            assert_eq!(rate, setting.false_alarm_rate, "{setting:?}");
        }
    }

    #[test]
    fn bad_budgets_episodes_and_networks_are_named_errors() {
        let p = policy(Algo::Ipiv);
        for b in [0.0, 1.0, -0.1, f64::NAN] {
            let e = calibrate(&p, 1, b, AisRule::Motion)
                .unwrap_err()
                .to_string();
            assert!(e.contains("budget"), "{e}");
        }
        assert!(calibrate(&p, 0, 0.01, AisRule::Motion)
            .unwrap_err()
            .to_string()
            .contains("episodes"));
        assert!(calibrate(&policy(Algo::Vanilla), 1, 0.01, AisRule::Motion)
            .unwrap_err()
            .to_string()
            .contains("interval"));
    }

    #[test]
    fn an_old_calibration_reads_as_the_mean_rule_and_refuses_budgeted_rules() {
        let old = r#"{"ais": 4.5, "episodes": 20, "steps": 10000, "seed_base": 2000000,
            "p50": 4.6, "p90": 5.1, "p95": 5.5, "p99": 6.5, "max": 8.6}"#;
        let c: Calibration = serde_json::from_str(old).unwrap();
        assert_eq!(c.setting(None).unwrap().ais, 4.5);
        let e = c.setting(Some(AisRule::Motion)).unwrap_err().to_string();
        assert!(e.contains("motion"), "{e}");
        assert!(e.contains("ipiv calibrate"), "{e}");
    }

    #[test]
    fn the_threshold_leaves_at_most_the_budget_above_it() {
        let v: Vec<f64> = (0..100).map(f64::from).collect();
        let t = threshold_for(&v, 0.05);
        assert_eq!(v.iter().filter(|&&x| x > t).count(), 5);
        assert_eq!(threshold_for(&v, 0.001), 99.0);
    }
}
