//! ROS 2 adapters over the offline core (the wire types and topics they speak are in
//! [`crate::wire`]); nothing in the offline core imports this module. Four kinds:
//! - [`framework`]: a small ROS 2 node framework over ros2-client — the DDS context, the
//!   runtime (publishers, subscriptions, spinner, stop signal), parameter services, lifecycle,
//!   `/diagnostics` health, `/rosout`, real-time priority and timing probes;
//! - [`nodes`]: the simulator, the noise injector and the policy, each a thin adapter over its
//!   core, with its parameters;
//! - [`tools`]: the recorder, the player, the live view (Foxglove) and what they share;
//! - [`launch`]: `ipiv run`'s launcher and monitor loop.

pub mod framework;
pub mod launch;
pub mod nodes;
pub mod tools;
