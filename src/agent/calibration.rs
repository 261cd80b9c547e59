//! AIS calibration (thesis §4.3): the acceptable interval size is the mean interval width over
//! all actions on noiseless rollouts of the trained IPIV agent, with the width distribution
//! kept so that other rules (a percentile, say) can be chosen.

use serde::{Deserialize, Serialize};

use crate::agent::Policy;
use crate::env::CartPole;
use crate::error::{Error, Result};
use crate::seeding::{stream, Stream};

/// Calibration rollouts use seeds from here on (disjoint from training's evaluation seeds and
/// from the reporting seeds 0, 1, …).
pub const CALIBRATION_SEED_BASE: u64 = 2_000_000;

/// Episodes a calibration rolls out unless told otherwise (training calibrates with this many).
pub const DEFAULT_CALIBRATION_EPISODES: u64 = 20;

/// The calibrated AIS and the width distribution behind it, saved as `calibration.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// Mean U − L over every action of every step (raw Q units): the AIS.
    pub ais: f64,
    pub episodes: u64,
    pub steps: u64,
    pub seed_base: u64,
    /// Width percentiles: p50, p90, p95, p99 and the maximum.
    pub p50: f64,
    pub p90: f64,
    pub p95: f64,
    pub p99: f64,
    pub max: f64,
}

/// Rolls out `policy` (an IPIV network) greedily and noiselessly for `episodes` episodes.
pub fn calibrate(policy: &Policy, episodes: u64) -> Result<Calibration> {
    if episodes == 0 {
        return Err(Error::invalid(
            "episodes",
            "0 (calibration needs at least one episode)",
        ));
    }
    let mut widths = Vec::new();
    for k in 0..episodes {
        let mut env = CartPole::new();
        let mut obs = env.reset(&mut stream(CALIBRATION_SEED_BASE + k, Stream::Reset));
        loop {
            let eval = policy.evaluate(&obs)?;
            let (lo, hi) = eval.interval.ok_or_else(|| {
                Error::invalid(
                    "model",
                    "AIS calibration needs an IPIV network (it has no interval head)",
                )
            })?;
            widths.extend(lo.iter().zip(hi).map(|(l, u)| f64::from(u - l)));
            let s = env.step(crate::agent::policy::argmax(&eval.q));
            obs = s.obs;
            if s.terminated || s.truncated {
                break;
            }
        }
    }
    let ais = widths.iter().sum::<f64>() / widths.len() as f64;
    let steps = (widths.len() / crate::env::N_ACTIONS) as u64;
    widths.sort_by(f64::total_cmp);
    let pct = |p: f64| widths[((widths.len() - 1) as f64 * p).round() as usize];
    Ok(Calibration {
        ais,
        episodes,
        steps,
        seed_base: CALIBRATION_SEED_BASE,
        p50: pct(0.5),
        p90: pct(0.9),
        p95: pct(0.95),
        p99: pct(0.99),
        max: pct(1.0),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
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
    fn the_ais_is_the_mean_width_and_percentiles_are_ordered() {
        let c = calibrate(&policy(Algo::Ipiv), 3).unwrap();
        // an untrained head has widths near U0 − L0 = 50
        assert!((c.ais - 50.0).abs() < 5.0, "{c:?}");
        assert!(c.p50 <= c.p90 && c.p90 <= c.p95 && c.p95 <= c.p99 && c.p99 <= c.max);
        assert!(c.steps >= 3);
    }

    #[test]
    fn a_vanilla_network_cannot_be_calibrated() {
        assert!(calibrate(&policy(Algo::Vanilla), 1)
            .unwrap_err()
            .to_string()
            .contains("interval"));
    }
}
