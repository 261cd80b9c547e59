//! The simulator's ROS parameters: what it was started with — its clock, period and physics —
//! declared read-only, so `ros2 param get/describe` shows them and a set is refused.

use crate::error::Result;
use crate::ros::parameter_services::{self, ParameterServices, Spec};
use crate::ros::sim_clock::Clock;

/// The simulator's parameters: what it was started with, read-only (`ros2 param get/describe`).
pub fn serve(
    node: &mut ros2_client::Node,
    clock: Clock,
    physics: crate::env::Plant,
) -> Result<ParameterServices> {
    use ros2_client::ParameterValue::{Integer, String as Text};
    let period = match clock {
        Clock::Lockstep { resend } => resend,
        Clock::RealTime { period } => period,
    };
    let ms = i64::try_from(period.as_millis()).unwrap_or(i64::MAX);
    let specs =
        vec![
        Spec::new("clock", Text(clock.name().into()), "How the simulator advances").read_only(),
        Spec::new(
            "period_ms",
            Integer(ms),
            "Real time: the step period; lockstep: how often a state nobody answered is re-sent",
        )
        .read_only(),
        Spec::new(
            "physics",
            Text(physics.base.spec()),
            "The plant's constants over Gymnasium's (model mismatch when not empty)",
        )
        .read_only(),
        Spec::new(
            "physics_draw",
            Text(physics.draw.map(|d| d.spec()).unwrap_or_default()),
            "Physics drawn per episode, NAME=MIN..MAX,... (empty: not drawn)",
        )
        .read_only(),
        Spec::new(
            "plant_change",
            Text(physics.change.map(|c| c.spec()).unwrap_or_default()),
            "The plant's change during an episode, step=N,NAME=VALUE,... (empty: none)",
        )
        .read_only(),
    ];
    parameter_services::serve(
        node,
        specs,
        // Every parameter is read-only: the descriptors refuse each change first.
        Box::new(|_| Err("the simulator's parameters are read-only".into())),
    )
}
