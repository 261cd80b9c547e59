//! A node's ROS time for the stamps the node set makes (its headers: diagnostics, health, a
//! zero-stamp reading's): the wall clock, or under `use_sim_time` the newest `/clock`
//! (`rosgraph_msgs/Clock`), as rclcpp's is; `/rosout` keeps the wall's. ros2-client 0.12's own
//! simulated time subscribes to `/clock` as `builtin_interfaces/Time`, a type no ROS 2 clock
//! publisher offers (its reader never matches rclpy's or Gazebo's), so the node follows
//! `/clock` itself ([`crate::ros::framework::node`]) and keeps the time here.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use ros2_client::Node;

use crate::wire::msgs::Time;

/// Whether this process's node keeps ROS time from `/clock`.
static SIM_TIME: AtomicBool = AtomicBool::new(false);

/// The newest `/clock` (None: none yet).
static SIM_NOW: Mutex<Option<Time>> = Mutex::new(None);

/// Makes this process's node take its time from `/clock` (`use_sim_time`).
pub fn set_use_sim_time(on: bool) {
    SIM_TIME.store(on, Ordering::SeqCst);
}

/// Whether this process's node takes its time from `/clock`.
pub fn use_sim_time() -> bool {
    SIM_TIME.load(Ordering::SeqCst)
}

/// A `/clock` sample came.
pub fn set(t: Time) {
    if let Ok(mut now) = SIM_NOW.lock() {
        *now = Some(t);
    }
}

/// The node's time now: under `use_sim_time` the newest `/clock` (None before the first),
/// else the wall's.
pub fn now(node: &Node) -> Option<Time> {
    if use_sim_time() {
        return SIM_NOW.lock().ok().and_then(|t| *t);
    }
    let ns = node.time_now().to_nanos();
    Some(Time {
        sec: ns.div_euclid(1_000_000_000) as i32,
        nanosec: ns.rem_euclid(1_000_000_000) as u32,
    })
}
