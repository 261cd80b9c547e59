//! ipiv: IPIV-DQN — a Double DQN with prediction intervals — for noisy-sensor control.
//!
//! Crate map (dependencies point inward):
//! - [`env`]: Gymnasium-exact CartPole-v1; [`noise`]: seeded observation noise; [`fault`]:
//!   sensor faults beyond it;
//!   [`seeding`]: independent random streams from one master seed; [`seed_register`]: every
//!   range of seeds and its one use; [`spec`]: the `KEY=VALUE,…` lists options take.
//! - [`agent`]: the candle networks, losses, replay buffer, learner, acting and checkpoints.
//! - [`config`]: the one validated config tree saved with every model.
//! - [`control`]: model-based control — LQR and a Kalman filter on CartPole's known dynamics.
//! - [`train`], [`eval`]: the training loop and evaluation rollouts; [`bench`]: speed figures;
//!   [`tuning`]: the told-nothing filter's constants scored on the tuning seeds.
//! - [`shipped`]: the trained agents embedded in the binary.
//! - [`protocol`], [`report`]: the thesis's evaluation protocol, its tables and docs/RESULTS.md;
//!   its section on the calibrated detector, and how it is generated; [`scenarios`]: noise nobody
//!   announces (faults, model mismatch); [`plot`]: its figures (PNG).
//! - [`sim`]: the simulator and noise-injector cores the nodes and the evaluation share;
//!   [`order`]: how their inputs are ordered.
//! - Adapters, which the core never imports: [`wire`] (the message types and topics),
//!   [`monitor`] (episode outcomes from those messages), [`bag`] (rosbag2-compatible MCAP bags
//!   and replay), [`ros`] (the ROS 2 node set over DDS); [`commands`]: what each subcommand
//!   does; [`cli`]: the `ipiv` command line (`cli` and `commands` are the only code that uses
//!   clap and indicatif). Dependencies point down this list's order: cli → commands → ros →
//!   bag → monitor → wire → the core.

pub mod agent;
pub mod bag;
pub mod cli;
pub mod commands;
pub mod config;
pub mod control;
pub mod env;
pub mod error;
pub mod experiments;
pub mod monitor;
pub mod names;
pub mod plot;
pub mod report;
pub mod ros;
pub mod seed_register;
pub mod seeding;
pub mod spec;
pub mod stats;
pub mod wire;

pub use error::{Error, Result};
