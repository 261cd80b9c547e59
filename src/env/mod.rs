//! The CartPole-v1 environment: Gymnasium-exact physics and the episode bookkeeping around it.

mod cartpole;
pub mod plant;

pub use cartpole::{CartPole, Params, Physics, Step, MAX_EPISODE_STEPS, N_ACTIONS, OBS_DIM, TAU};
pub use plant::Plant;
