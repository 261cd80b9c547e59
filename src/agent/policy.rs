//! Acting with a trained network: one observation in, a greedy decision with its Q-values (and
//! prediction intervals) out. Non-finite inputs get a defined safe action and a flag.

use candle_core::{Device, Tensor};

use crate::agent::model::QNetwork;
use crate::env::{N_ACTIONS, OBS_DIM};
use crate::error::Result;

/// The network's view of one observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    /// Q-value per action.
    pub q: [f32; N_ACTIONS],
    /// Lower and upper bound per action (IPIV agents only).
    pub interval: Option<([f32; N_ACTIONS], [f32; N_ACTIONS])>,
}

/// A greedy decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    pub action: usize,
    pub eval: Evaluation,
    /// The observation had a NaN or infinite component; those components were read as 0 (the
    /// upright, centred, at-rest value) before acting, so the action is defined but uninformed.
    pub invalid_input: bool,
}

/// A network wrapped for single-observation acting.
#[derive(Debug, Clone)]
pub struct Policy {
    net: QNetwork,
}

impl Policy {
    /// Wraps a trained network.
    pub fn new(net: QNetwork) -> Self {
        Self { net }
    }

    /// The wrapped network.
    pub fn net(&self) -> &QNetwork {
        &self.net
    }

    /// Q-values (and intervals) for one finite observation.
    pub fn evaluate(&self, obs: &[f32; OBS_DIM]) -> Result<Evaluation> {
        let x = Tensor::from_slice(obs, (1, OBS_DIM), &Device::Cpu)?;
        let heads = self.net.forward(&x)?;
        let row = |t: &Tensor| -> Result<[f32; N_ACTIONS]> {
            let v: Vec<f32> = t.squeeze(0)?.to_vec1()?;
            let mut out = [0f32; N_ACTIONS];
            out.copy_from_slice(&v[..N_ACTIONS]);
            Ok(out)
        };
        let interval = match &heads.interval {
            Some(iv) => Some((row(&iv.lower)?, row(&iv.upper)?)),
            None => None,
        };
        Ok(Evaluation {
            q: row(&heads.q)?,
            interval,
        })
    }

    /// The greedy action for `obs` (argmax Q, ties to the lower index).
    pub fn act(&self, obs: &[f32; OBS_DIM]) -> Result<Decision> {
        let invalid_input = obs.iter().any(|v| !v.is_finite());
        let clean = if invalid_input {
            obs.map(|v| if v.is_finite() { v } else { 0.0 })
        } else {
            *obs
        };
        let eval = self.evaluate(&clean)?;
        Ok(Decision {
            action: argmax(&eval.q),
            eval,
            invalid_input,
        })
    }
}

/// Index of the largest value; ties and NaNs resolve to the lowest index.
pub fn argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate().skip(1) {
        if v > values[best] {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Algo, Config};
    use crate::seeding::{stream, Stream};
    use candle_nn::VarMap;

    fn policy(algo: Algo) -> Policy {
        let cfg = Config::for_algo(algo);
        let net = QNetwork::new(&cfg, &VarMap::new(), &mut stream(0, Stream::Init)).unwrap();
        Policy::new(net)
    }

    #[test]
    fn argmax_prefers_the_first_of_equals() {
        assert_eq!(argmax(&[1.0, 1.0]), 0);
        assert_eq!(argmax(&[0.0, 2.0]), 1);
    }

    #[test]
    fn nan_input_gives_the_zeroed_observation_s_action_and_a_flag() {
        for algo in [Algo::Vanilla, Algo::Ipiv] {
            let p = policy(algo);
            let bad = p.act(&[f32::NAN, 0.1, f32::INFINITY, -0.2]).unwrap();
            let same = p.act(&[0.0, 0.1, 0.0, -0.2]).unwrap();
            assert!(bad.invalid_input && !same.invalid_input);
            assert_eq!(bad.action, same.action);
            assert!(bad.eval.q.iter().all(|q| q.is_finite()));
        }
    }

    #[test]
    fn ipiv_policies_report_ordered_intervals() {
        let d = policy(Algo::Ipiv).act(&[0.0; 4]).unwrap();
        let (lo, hi) = d.eval.interval.unwrap();
        assert!(lo.iter().zip(hi).all(|(l, u)| *l < u));
        assert!(policy(Algo::Vanilla)
            .act(&[0.0; 4])
            .unwrap()
            .eval
            .interval
            .is_none());
    }
}
