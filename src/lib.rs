//! ipiv: IPIV-DQN — a Double DQN with prediction intervals — for noisy-sensor control.
//!
//! Crate map (dependencies point inward; tests/module_graph.rs checks that every module named
//! here exists and that every top-level module is named):
//! - [`env`](mod@env): Gymnasium-exact CartPole-v1; [`env::noise`]: seeded observation noise;
//!   [`env::fault`]: sensor faults beyond it; [`env::plant`]: the plant's physics, drawn or
//!   changed; [`env::sim`]: the simulator and noise-injector cores the nodes and the evaluation
//!   share; [`env::order`]: how their inputs are ordered.
//! - [`seeding`]: independent random streams from one master seed; [`seed_register`]: every
//!   range of seeds and its one use; [`spec`]: the `KEY=VALUE,…` lists options take;
//!   [`names`]: enums named on the command line, in files and on the wire; [`stats`]: statistics
//!   of returns; [`error`]: the crate's errors.
//! - [`agent`]: the candle networks, losses, replay buffer, learner, acting and checkpoints;
//!   [`agent::policy_core`] and [`agent::robot_core`]: the policy over the lab's episodes and
//!   over a robot's stamped readings.
//! - [`config`]: the one validated config tree saved with every model.
//! - [`control`]: model-based control — LQR and the Kalman filters, on known or learned
//!   dynamics ([`control::identify`]).
//! - [`experiments`]: what the evaluation runs — [`experiments::train`],
//!   [`experiments::eval`]: the training loop and evaluation rollouts;
//!   [`experiments::bench`]: speed figures; [`experiments::tuning`]: the told-nothing filter's
//!   constants scored on the tuning seeds; [`experiments::shipped`]: the trained agents
//!   embedded in the binary.
//! - [`experiments::protocol`], [`report`]: the thesis's evaluation protocol, its tables and
//!   docs/RESULTS.md; [`experiments::scenarios`]: noise nobody announces (faults, model
//!   mismatch); [`experiments::attacks`]: adversarial noise; [`plot`]: the figures (PNG).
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
