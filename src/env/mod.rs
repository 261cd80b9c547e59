//! The CartPole-v1 environment: Gymnasium-exact physics and the episode bookkeeping around it.

mod cartpole;

pub use cartpole::{CartPole, Physics, Step, N_ACTIONS, OBS_DIM};
