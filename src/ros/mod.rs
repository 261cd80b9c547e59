//! ROS 2 adapters over the offline core: the wire types that mirror `msg/`, the topics, the
//! DDS context, the three nodes, the recorder, the monitor and the launcher. Nothing in the offline core
//! imports this module.

pub mod commands;
pub mod context;
pub mod floor;
pub mod latency;
pub mod launch;
pub mod monitor;
pub mod msgs;
pub mod noise_node;
pub mod player;
pub mod policy_node;
pub mod priority;
pub mod recorder;
pub mod runtime;
pub mod sim_node;
pub mod topics;
