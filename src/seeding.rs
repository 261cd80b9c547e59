//! Independent, reproducible random streams derived from one master seed.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// What a stream is used for; each purpose gets its own ChaCha stream of the master seed, so
/// adding draws to one (say, more exploration) never shifts another (say, the noise).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// Episode start states.
    Reset = 1,
    /// Observation noise.
    Noise = 2,
    /// ε-greedy exploration.
    Explore = 3,
    /// Replay-buffer sampling.
    Sample = 4,
    /// Weight initialisation.
    Init = 5,
    /// SA-DQN's PGD random starts.
    Attack = 6,
    /// Start states of the periodic evaluations during training.
    EvalReset = 7,
    /// Noise-aware training: each episode's σ and its observation noise.
    TrainNoise = 8,
    /// Sensor faults (every kind of [`crate::env::fault::FaultKind::TABLE`]).
    Fault = 9,
    /// Physics drawn per episode ([`crate::env::Plant`]).
    Plant = 10,
}

/// The generator for `purpose` under `seed`.
pub fn stream(seed: u64, purpose: Stream) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(purpose as u64);
    rng
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: u64 = stream(3, Stream::Noise).random();
        let b: u64 = stream(3, Stream::Noise).random();
        let c: u64 = stream(3, Stream::Reset).random();
        let d: u64 = stream(4, Stream::Noise).random();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, d);
    }
}
