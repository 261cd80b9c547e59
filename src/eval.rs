//! Evaluation rollouts: a policy acting on (optionally noisy) CartPole episodes, one episode per
//! seed, each seed giving its own reset and noise streams so that every method sees the same
//! start state and the same noise sequence for the same seed.

use crate::agent::Policy;
use crate::env::CartPole;
use crate::error::Result;
use crate::noise::NoiseModel;
use crate::seeding::{stream, Stream};

/// What one evaluation episode produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeOutcome {
    /// The undiscounted return (= steps survived, at most 500).
    pub ret: f64,
    pub steps: u32,
    /// Steps at which the observation had a non-finite component.
    pub invalid_inputs: u32,
}

/// Runs one episode of `policy` under `noise`; the seed fixes the start state and the noise.
pub fn run_episode(policy: &Policy, noise: &NoiseModel, seed: u64) -> Result<EpisodeOutcome> {
    let mut reset_rng = stream(seed, Stream::Reset);
    let mut noise_rng = stream(seed, Stream::Noise);
    let mut env = CartPole::new();
    env.reset(&mut reset_rng);
    let mut out = EpisodeOutcome {
        ret: 0.0,
        steps: 0,
        invalid_inputs: 0,
    };
    loop {
        let obs = noise.observe(env.steps(), env.state(), &mut noise_rng);
        let d = policy.act(&obs)?;
        out.invalid_inputs += u32::from(d.invalid_input);
        let step = env.step(d.action);
        out.ret += f64::from(step.reward);
        out.steps += 1;
        if step.terminated || step.truncated {
            return Ok(out);
        }
    }
}

/// The returns of `policy` over `seeds`, one episode each.
pub fn returns(
    policy: &Policy,
    noise: &NoiseModel,
    seeds: impl IntoIterator<Item = u64>,
) -> Result<Vec<f64>> {
    seeds
        .into_iter()
        .map(|s| run_episode(policy, noise, s).map(|o| o.ret))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::QNetwork;
    use crate::config::{Algo, Config};
    use candle_nn::VarMap;

    #[test]
    fn the_same_seed_gives_the_same_episode() {
        let cfg = Config::for_algo(Algo::Vanilla);
        let net = QNetwork::new(&cfg, &VarMap::new(), &mut stream(1, Stream::Init)).unwrap();
        let p = Policy::new(net);
        let noise = NoiseModel::new(crate::noise::NoiseKind::Uniform, 0.2, 0).unwrap();
        let a = returns(&p, &noise, 0..5).unwrap();
        assert_eq!(a, returns(&p, &noise, 0..5).unwrap());
        assert!(a.iter().all(|r| (1.0..=500.0).contains(r)));
    }
}
