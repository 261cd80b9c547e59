//! ROS 2 adapters. Today: the wire types that mirror `msg/` (the nodes, topics and DDS context
//! are not built yet). Nothing in the offline core imports this module.

pub mod msgs;
