//! The agents: Q-networks in candle, their losses, the replay buffer, the Double-DQN learner,
//! acting, checkpoints, and the policy's per-step logic the node and replay share. Free of ROS, MCAP and CLI crates.

pub mod attack;
pub mod calibration;
pub mod checkpoint;
pub mod detector;
pub mod learner;
pub mod loss;
pub mod model;
pub mod pi_controller;
pub mod policy;
pub mod policy_core;
pub mod rail_guard;
pub mod replay;
pub mod robot_core;
pub mod selection;
pub mod sensor_monitor;

pub use calibration::Calibration;
pub use checkpoint::{Checkpoint, ReturnStats, Summary};
pub use learner::{Learner, UpdateStats};
pub use model::{HeadKind, QNetwork};
pub use pi_controller::PiController;
pub use policy::{Decision, Evaluation, Policy};
pub use policy_core::{Outcome, PolicyCore};
pub use replay::{Batch, ReplayBuffer, Transition};
