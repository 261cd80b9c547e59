//! What the node set says on the wire, shared by the DDS adapters ([`crate::ros`]) and the bags
//! ([`crate::bag`]): the message types that mirror `msg/`, and every topic's name, type and QoS.

pub mod diagnostic_msgs;
pub mod lifecycle_msgs;
pub mod msgs;
pub mod rcl_interfaces;
pub mod robot_msgs;
pub mod topics;
