//! ROS 2 adapters over the offline core: the DDS context, the three nodes, the recorder, the
//! player and the launcher (the wire types and topics they speak are in [`crate::wire`]).
//! Nothing in the offline core imports this module.

pub mod context;
pub mod floor;
pub mod health;
pub mod host_port;
pub mod latency;
pub mod launch;
pub mod lifecycle;
pub mod live_view;
pub mod log_throttle;
pub mod noise_node;
pub mod noise_parameters;
pub mod orphans;
pub mod parameter_services;
pub mod player;
pub mod policy_config;
pub mod policy_node;
pub mod policy_parameters;
pub mod priority;
pub mod recorder;
pub mod rosout;
pub mod runtime;
pub mod sim_clock;
pub mod sim_node;
pub mod sim_parameters;
pub mod tap;
