//! A small ROS 2 node framework over ros2-client, shared by every node and tool: the DDS
//! context (and its DDS Security: the enclave a process runs in, the SROS2 keystore it comes
//! from), the runtime, one node's skeleton (`node`), parameter services with descriptors,
//! managed-node lifecycle,
//! `/diagnostics` health reporting, `/rosout` logging, per-step log throttling, RustDDS's
//! errors of a secured start held back (`key_exchange_log`), real-time
//! priority, the platform-floor probe, latency histograms, a flag-raising Trigger service and ROS time (`/clock` under use_sim_time).

pub mod context;
pub mod floor;
pub mod health;
pub mod key_exchange_log;
pub mod keystore;
pub mod latency;
pub mod lifecycle;
pub mod log_throttle;
pub mod node;
pub mod parameter_services;
pub mod priority;
pub mod ros_time;
pub mod rosout;
pub mod runtime;
pub mod security;
pub mod trigger;
