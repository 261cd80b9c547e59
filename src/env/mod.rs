//! The plant and its sensor: CartPole-v1 (Gymnasium-exact physics), the plants that are not
//! Gymnasium's (drawn, changed), the observation noise and sensor faults, and the simulator
//! and noise-injector cores the nodes and the experiments drive (with the order of a node's
//! inputs).

mod cartpole;
pub mod fault;
pub mod noise;
pub mod order;
pub mod plant;
pub mod sim;

pub use cartpole::{
    CartPole, Params, Physics, Step, MAX_EPISODE_STEPS, N_ACTIONS, OBS_DIM, TAU,
    THETA_THRESHOLD_RADIANS,
};
pub use plant::Plant;
