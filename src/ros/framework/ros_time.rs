//! A node's ROS time, as rclcpp keeps it: the wall clock, or under `use_sim_time` the newest
//! `/clock` (`rosgraph_msgs/Clock`; zero until one came). ros2-client 0.12's own simulated time
//! subscribes to `/clock` as `builtin_interfaces/Time`, a type no ROS 2 clock publisher offers
//! (its reader never matches rclpy's or Gazebo's), so the process follows `/clock` itself.

use std::pin::pin;
use std::sync::{Arc, Mutex, OnceLock};

use futures::StreamExt;
use ros2_client::{Context, Node};

use crate::error::Result;
use crate::ros::framework::runtime::{self, ServiceThread};
use crate::wire::msgs::Time;
use crate::wire::robot_msgs::Clock;
use crate::wire::topics::Topic;

/// The newest `/clock`, once this process follows it.
static SIM_NOW: OnceLock<Arc<Mutex<Time>>> = OnceLock::new();

/// The thread following `/clock`: dropping it stops following.
pub struct ClockFollower {
    _thread: ServiceThread,
}

/// Under `use_sim_time` ([`crate::ros::framework::context::use_sim_time`]), follows `/clock`
/// on `node`; None otherwise.
pub fn follow(ctx: &Context, node: &mut Node) -> Result<Option<ClockFollower>> {
    if !crate::ros::framework::context::use_sim_time() {
        return Ok(None);
    }
    let now = SIM_NOW
        .get_or_init(|| Arc::new(Mutex::new(Time::default())))
        .clone();
    let topic = Topic::<Clock>::named("/clock")?;
    let qos = crate::wire::topics::sensor_qos();
    let clock = runtime::subscription_with(ctx, node, topic, qos)?;
    let thread = ServiceThread::spawn("clock", move |stop| {
        futures::executor::block_on(async {
            let mut ticks = pin!(clock.async_stream().take_until(stop));
            while let Some(t) = ticks.next().await {
                if let (Ok((c, _)), Ok(mut n)) = (t, now.lock()) {
                    *n = c.clock;
                }
            }
        })
    })?;
    Ok(Some(ClockFollower { _thread: thread }))
}

/// The node's time now: the newest `/clock` under `use_sim_time`, else the wall's.
pub fn now(node: &Node) -> Time {
    match SIM_NOW.get() {
        Some(t) => t.lock().map(|t| *t).unwrap_or_default(),
        None => runtime::stamp(node.time_now()),
    }
}
