//! The agents: Q-networks in candle, their losses, the replay buffer, the Double-DQN learner,
//! acting, and checkpoints. Free of ROS, MCAP and CLI crates.

pub mod checkpoint;
pub mod learner;
pub mod loss;
pub mod model;
pub mod policy;
pub mod replay;

pub use checkpoint::{Checkpoint, ReturnStats, Summary};
pub use learner::{Learner, UpdateStats};
pub use model::{HeadKind, QNetwork};
pub use policy::{Decision, Evaluation, Policy};
pub use replay::{Batch, ReplayBuffer, Transition};
