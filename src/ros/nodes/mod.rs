//! The node set: the simulator (with its lockstep and real-time clock), the noise injector and
//! the policy, each wiring its core to its topics, with its ROS parameters and its
//! `/diagnostics` health.

pub mod noise_health;
pub mod noise_loop;
pub mod noise_node;
pub mod noise_parameters;
pub mod policy_config;
pub mod policy_health;
pub mod policy_loop;
pub mod policy_node;
pub mod policy_parameters;
pub mod robot_contract;
pub mod robot_noise;
pub mod robot_policy;
pub mod sim_clock;
pub mod sim_health;
pub mod sim_loop;
pub mod sim_node;
pub mod sim_parameters;
