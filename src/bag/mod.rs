//! rosbag2-compatible MCAP bags: CDR payloads, `ros2msg` schemas from `msg/`, the bag writer
//! (directory with `metadata.yaml` + `<name>_0.mcap`), a reader that survives truncation and
//! reads earlier message layouts, and replay evaluation (of the lab's runs and of a robot's). Nothing in the offline core imports this module.

pub mod cdr;
pub mod legacy;
pub mod metadata;
pub mod reader;
pub mod replay;
pub mod robot_replay;
pub mod schema;
pub mod writer;
