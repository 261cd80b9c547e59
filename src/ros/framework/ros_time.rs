//! A node's ROS time for the stamps the node set makes (its headers: diagnostics, health, a
//! zero-stamp reading's): the wall clock, or under `use_sim_time` the newest `/clock`
//! (`rosgraph_msgs/Clock`), as rclcpp's is; `/rosout` keeps the wall's. ros2-client 0.12's own
//! simulated time subscribes to `/clock` as `builtin_interfaces/Time`, a type no ROS 2 clock
//! publisher offers (its reader never matches rclpy's or Gazebo's), so the node follows
//! `/clock` itself ([`crate::ros::framework::node`]) and keeps the time here.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use crate::ros::framework::log_throttle::Throttle;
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

/// How many times `/clock` went back (a simulator reset or restarted).
static CLOCK_BACK: AtomicU64 = AtomicU64::new(0);

/// A `/clock` sample came. One earlier than the newest (a simulator reset or restarted:
/// rclcpp takes it as it comes, and so does this) is counted ([`clock_went_back`]) and said at
/// most once a second.
pub fn set(t: Time) {
    static LOG: Mutex<Option<Throttle>> = Mutex::new(None);
    let Ok(mut now) = SIM_NOW.lock() else {
        return;
    };
    if let Some(prev) = now.filter(|p| (p.sec, p.nanosec) > (t.sec, t.nanosec)) {
        CLOCK_BACK.fetch_add(1, Ordering::SeqCst);
        let mut log = LOG.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(held) = log
            .get_or_insert_with(Throttle::default)
            .admit(Instant::now())
        {
            tracing::warn!(
                "/clock went back from {}.{:09} s to {}.{:09} s (the simulator reset?): the \
                 robot policy restarts its controllers{}",
                prev.sec,
                prev.nanosec,
                t.sec,
                t.nanosec,
                Throttle::suffix(held)
            );
        }
    }
    *now = Some(t);
}

/// How many times `/clock` has gone back since the process started.
pub fn clock_went_back() -> u64 {
    CLOCK_BACK.load(Ordering::SeqCst)
}

/// The node's time now: under `use_sim_time` the newest `/clock` (None before the first),
/// else the wall's (the system clock, as rclcpp's and ros2-client's `ROSTime::now`).
pub fn now() -> Option<Time> {
    if use_sim_time() {
        return SIM_NOW.lock().ok().and_then(|t| *t);
    }
    let d = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .ok()?;
    Some(Time {
        sec: i32::try_from(d.as_secs()).ok()?,
        nanosec: d.subsec_nanos(),
    })
}
