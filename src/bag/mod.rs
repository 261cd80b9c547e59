//! rosbag2-compatible MCAP bags: CDR payloads, `ros2msg` schemas from `msg/`, the bag writer
//! (directory with `metadata.yaml` + `<name>_0.mcap`), a reader that survives truncation and
//! reads earlier message layouts, and replay evaluation. Nothing in the offline core imports this module.

pub mod cdr;
pub mod legacy;
pub mod metadata;
pub mod reader;
pub mod replay;
pub mod schema;
pub mod writer;
