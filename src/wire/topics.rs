//! Every topic of the node set in one place: its ROS name, its message type and its QoS.
//!
//! Names follow ROS conventions (lower-case, `/`-separated, a namespace per subsystem); types
//! are the `ipiv_msgs` package's (`msg/`). Every writer is Reliable, Volatile, KeepLast(DEPTH):
//! reliable so that lockstep never loses a step; KeepLast because RustDDS drops bursts under
//! KeepAll; volatile because these are streams, as ROS 2 streams are: an observer that joins a
//! running graph — `ros2 topic echo`, whose QoS follows the publishers' — gets the samples
//! from now on, not the writers' last thousand (with transient-local writers, `ros2 topic echo
//! --once` printed a sample 20 s old). The node set's own readers — the monitor, the recorder,
//! the nodes downstream — lose nothing from the first step all the same: every node waits until
//! its outputs have the readers it expects before its first sample, and a reliable volatile
//! writer keeps every sample written after it matched a reader for that reader, so a reader
//! that learns of the writer a moment later (discovery completes on each side on its own)
//! still gets them, acknowledged through the writer's heartbeats. Readers are volatile too: a
//! restarted node must not act on old samples; it gets the current one from the simulator's
//! re-send.
//!
//! The reliable send window ([`WINDOW`], a resource limit) is large on purpose: RustDDS blocks
//! a reliable writer once that many samples are unacknowledged by any matched reader, and a
//! reader whose process was killed (SIGKILL, no goodbye) stays matched until its participant's
//! lease runs out (50 s for RustDDS peers). With RustDDS's default window (8192) a killed
//! node would stall the lockstep graph after about two seconds until its lease expired. The
//! window only holds samples while they are unacknowledged, i.e. while a peer is dead.
//!
//! Readers' caches are bounded separately, by [`READER_LIMIT`]: RustDDS 0.15 keeps a reader's
//! received samples up to its resource limit although they were taken (its issue #325), so with
//! the window as their limit every node grew by ~1 MB/s up to 130–155 MB (460 MB in the
//! launcher); with a few histories' worth they stay flat (`tests/bench-memory`).

use std::time::Duration;

use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::QosProfile;

use crate::wire::diagnostic_msgs::DiagnosticArray;
use crate::wire::msgs::{CartPoleState, Command, Diagnostics, RosMessage};
use crate::wire::rcl_interfaces::{Log, ParameterEvent};

/// A topic of any message type: its name and type name (lists of topics, the recorder).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AnyTopic {
    /// The absolute ROS name, e.g. `/ipiv/diagnostics`.
    pub name: &'static str,
    /// `pkg/msg/Type`.
    pub type_name: &'static str,
}

impl AnyTopic {
    /// The package of the message type (`ipiv_msgs`).
    pub fn package(&self) -> &'static str {
        self.type_name.split('/').next().unwrap_or_default()
    }

    /// The bare type name (`Diagnostics`).
    pub fn type_short(&self) -> &'static str {
        self.type_name.rsplit('/').next().unwrap_or_default()
    }

    /// The name without its leading `/` (what `ros2_client::Name` wants as base name), and
    /// its namespace.
    pub fn namespace_and_base(&self) -> (&'static str, &'static str) {
        match self.name.rfind('/') {
            Some(0) | None => ("/", self.name.trim_start_matches('/')),
            Some(i) => (&self.name[..i], &self.name[i + 1..]),
        }
    }
}

/// One topic, typed by its message: publishers and subscriptions take a `Topic<M>` of their
/// own `M`, so a reader of the wrong type does not compile:
///
/// ```compile_fail
/// fn wrong(ctx: &ros2_client::Context, node: &mut ros2_client::Node) {
///     use ipiv::ros::framework::runtime;
///     use ipiv::wire::{msgs::Command, topics};
///     let _ = runtime::subscription::<Command>(ctx, node, topics::STATE);
/// }
/// ```
pub struct Topic<M> {
    /// Its name and type name; a `Topic<M>` derefs to it (`STATE.name`).
    pub any: AnyTopic,
    message: std::marker::PhantomData<fn() -> M>,
}

impl<M> Clone for Topic<M> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<M> Copy for Topic<M> {}

impl<M> std::fmt::Debug for Topic<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.any.fmt(f)
    }
}

impl<M> std::ops::Deref for Topic<M> {
    type Target = AnyTopic;
    fn deref(&self) -> &AnyTopic {
        &self.any
    }
}

impl<M: RosMessage> Topic<M> {
    const fn of(name: &'static str) -> Self {
        Self {
            any: AnyTopic {
                name,
                type_name: M::TYPE_NAME,
            },
            message: std::marker::PhantomData,
        }
    }

    /// A topic named at run time (the robot contract's, which a user renames), checked as a
    /// fully-qualified ROS name. A node names its few topics once as it starts: the name is
    /// kept for the process's life.
    pub fn named(name: &str) -> crate::error::Result<Self> {
        check_name(name)?;
        Ok(Self::of(Box::leak(name.to_string().into_boxed_str())))
    }
}

/// Whether `name` is a fully-qualified ROS topic name (`/` then `/`-separated tokens of
/// letters, digits and `_`, none starting with a digit, no `//`, no trailing `/`).
pub fn check_name(name: &str) -> crate::error::Result<()> {
    let bad = |why: &str| {
        Err(crate::error::Error::invalid(
            "topic name",
            format!("{name:?}: {why}"),
        ))
    };
    let Some(rest) = name.strip_prefix('/') else {
        return bad("must start with '/' (a fully-qualified name)");
    };
    if rest.is_empty() {
        return bad("names no topic");
    }
    for token in rest.split('/') {
        if token.is_empty() {
            return bad("has an empty token ('//' or a trailing '/')");
        }
        if token.starts_with(|c: char| c.is_ascii_digit()) {
            return bad("has a token that starts with a digit");
        }
        if !token.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return bad("may hold only letters, digits, '_' and '/'");
        }
    }
    Ok(())
}

/// The true CartPole state, published by the simulator.
pub const STATE: Topic<CartPoleState> = Topic::of("/cartpole/state");
/// The perturbed state, published by the noise injector; what the policy sees.
pub const OBSERVATION: Topic<CartPoleState> = Topic::of("/cartpole/observation");
/// The policy's command, applied by the simulator.
pub const COMMAND: Topic<Command> = Topic::of("/cartpole/command");
/// What IPIV-DQN saw and decided, every step.
pub const DIAGNOSTICS: Topic<Diagnostics> = Topic::of("/ipiv/diagnostics");

/// The robot contract's defaults ([`crate::ros::nodes::robot_contract`]), each renamed by
/// its node's flags: the joint states a joint_state_broadcaster publishes, the noise
/// injector's perturbed copy of them, and the commands of a ros2_control effort controller
/// named `effort_controller` (a JointGroupEffortController's `~/commands`).
pub const JOINT_STATES: &str = "/joint_states";
pub const NOISY_JOINT_STATES: &str = "/joint_states/noisy";
pub const EFFORT_COMMANDS: &str = "/effort_controller/commands";

/// Each node's health at 1 Hz, in diagnostic_updater's conventions ([`crate::ros::framework::health`]):
/// what robot-monitoring tools (diagnostic_aggregator, rqt_robot_monitor, Foxglove) read. Not
/// one of the node set's data topics ([`ALL`]).
pub const ROS_DIAGNOSTICS: Topic<DiagnosticArray> = Topic::of("/diagnostics");
/// Every node's log events at INFO and above, as rclcpp publishes them ([`crate::ros::framework::rosout`]);
/// the writer is ros2-client's own, with its QoS (transient-local, KeepLast(1), a lifespan of
/// 10 s; rcl's keeps 1000).
pub const ROSOUT: Topic<Log> = Topic::of("/rosout");
/// The parameters each node declared and every change accepted at run time
/// ([`crate::ros::framework::parameter_services`]). Our writers are transient-local (rcl's are volatile):
/// a node declares its parameters as it starts, before any reader can have matched, and a
/// recorder that joins a moment later still gets the declarations.
pub const PARAMETER_EVENTS: Topic<ParameterEvent> = Topic::of("/parameter_events");

/// Every topic of the node set's data, in pipeline order.
pub const ALL: [AnyTopic; 4] = [STATE.any, OBSERVATION.any, COMMAND.any, DIAGNOSTICS.any];

/// What a bag records: the data topics and the three every ROS 2 node set has besides them —
/// what `ros2 bag record -a` would keep of the node set.
pub const RECORDED: [AnyTopic; 7] = [
    STATE.any,
    OBSERVATION.any,
    COMMAND.any,
    DIAGNOSTICS.any,
    ROS_DIAGNOSTICS.any,
    ROSOUT.any,
    PARAMETER_EVENTS.any,
];

/// History depth of every topic.
pub const DEPTH: usize = 1000;

/// Unacknowledged samples a reliable writer may hold: a 50 s lease at 5 000 steps/s.
pub const WINDOW: usize = 262_144;

/// Samples a reader's cache may hold: its history depth, with room for a burst.
pub const READER_LIMIT: usize = 4 * DEPTH;

/// What the writers of `topic` offer (what a bag's `offered_qos_profiles` says and `ipiv bag
/// play` offers again): [`qos`], but `/rosout`'s writers are ros2-client's own, with its QoS,
/// and `/parameter_events`'s are transient-local ([`PARAMETER_EVENTS`]).
pub fn offered_qos(topic: &str) -> QosProfile {
    if topic == ROSOUT.name {
        QosProfile::publisher_default()
            .reliability_reliable(WhenFull::Wait(Duration::ZERO))
            .durability(Durability::TransientLocal)
            .history(History::KeepLast { depth: 1 })
            .lifespan(Some(Duration::from_secs(10)))
    } else if topic == PARAMETER_EVENTS.name {
        qos().durability(Durability::TransientLocal)
    } else {
        qos()
    }
}

/// What a reader of a robot's sensor stream requests: best effort, so that it matches a
/// driver's sensor-data writer (best effort) as well as a reliable joint_state_broadcaster,
/// and a short history, since only the newest reading counts.
pub fn sensor_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_best_effort()
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// The QoS every writer of the node set offers and every reader requests.
pub fn qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Wait(Duration::from_millis(100)))
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: DEPTH })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_split_into_namespace_and_base() {
        assert_eq!(DIAGNOSTICS.name, "/ipiv/diagnostics");
        assert_eq!(DIAGNOSTICS.namespace_and_base(), ("/ipiv", "diagnostics"));
        assert_eq!(STATE.namespace_and_base(), ("/cartpole", "state"));
        assert_eq!(
            (DIAGNOSTICS.package(), DIAGNOSTICS.type_short()),
            ("ipiv_msgs", "Diagnostics")
        );
    }

    #[test]
    fn run_time_names_are_checked_as_ros_names() {
        assert_eq!(
            Topic::<CartPoleState>::named("/robot_1/joint_states")
                .unwrap()
                .name,
            "/robot_1/joint_states"
        );
        for bad in ["joint_states", "/", "/a//b", "/a/", "/1a", "/a-b", "/a b"] {
            let e = check_name(bad).unwrap_err().to_string();
            assert!(e.contains(&format!("{bad:?}")), "{e}");
        }
    }

    #[test]
    fn topic_names_are_unique() {
        for (i, a) in RECORDED.iter().enumerate() {
            assert!(RECORDED[i + 1..].iter().all(|b| b.name != a.name));
        }
        assert_eq!(RECORDED[..ALL.len()], ALL);
    }
}
