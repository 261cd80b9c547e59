//! A tap on every topic a bag records: one observer of each, read as one stream of CDR samples with
//! their publish times — what the recorder writes to a bag and the live view serves to Foxglove.

use futures::{Stream, StreamExt};
use ros2_client::{MessageInfo, Node, ROSTime, ReadResult, Subscription};

use crate::bag::cdr;
use crate::error::Result;
use crate::ros::framework::runtime;
use crate::wire::diagnostic_msgs::DiagnosticArray;
use crate::wire::msgs::{CartPoleState, Command, Diagnostics, Header, Time};
use crate::wire::rcl_interfaces::{Log, ParameterEvent};
use crate::wire::robot_msgs::{Float64MultiArray, JointState};
use crate::wire::topics::{self, Topic};

/// One sample a tap read.
#[derive(Debug)]
pub enum Tapped {
    /// A sample of `topic`, re-encoded as CDR, and when its writer published it (its source
    /// timestamp, or its header's stamp when DDS gives none), in ns since the epoch.
    Sample {
        topic: &'static str,
        cdr: Vec<u8>,
        publish_ns: u64,
    },
    /// A sample of `topic` that could not be read or encoded, and why.
    Bad { topic: &'static str, why: String },
}

/// Observers of every topic in [`topics::RECORDED`].
pub struct Tap {
    states: Subscription<CartPoleState>,
    observations: Subscription<CartPoleState>,
    commands: Subscription<Command>,
    diagnostics: Subscription<Diagnostics>,
    health: Subscription<DiagnosticArray>,
    logs: Subscription<Log>,
    parameter_events: Subscription<ParameterEvent>,
    /// A robot's joint states and effort commands, by their run-time names.
    joint_states: Vec<(&'static str, Subscription<JointState>)>,
    efforts: Vec<(&'static str, Subscription<Float64MultiArray>)>,
}

/// The robot contract's topics a tap observes besides [`topics::RECORDED`] (their names are
/// the user's): joint states, true and perturbed, and effort controllers' commands.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotTopics {
    pub joint_states: Vec<String>,
    pub commands: Vec<String>,
}

fn ns(t: ROSTime) -> u64 {
    u64::try_from(t.to_nanos()).unwrap_or(0)
}

/// A stamp in ns since the epoch (0 before it).
fn time_ns(t: &Time) -> u64 {
    u64::try_from(runtime::time_ns(t)).unwrap_or(0)
}

fn header_ns(h: &Header) -> u64 {
    time_ns(&h.stamp)
}

fn tapped<M: serde::Serialize>(
    topic: &'static str,
    r: ReadResult<(M, MessageInfo)>,
    stamp: impl Fn(&M) -> u64,
) -> Tapped {
    match r {
        Ok((m, info)) => {
            let publish_ns = info.source_timestamp().map(ns).unwrap_or_else(|| stamp(&m));
            match cdr::encode(&m) {
                Ok(cdr) => Tapped::Sample {
                    topic,
                    cdr,
                    publish_ns,
                },
                Err(e) => Tapped::Bad {
                    topic,
                    why: e.to_string(),
                },
            }
        }
        Err(e) => Tapped::Bad {
            topic,
            why: format!("undecodable sample: {e:?}"),
        },
    }
}

impl Tap {
    /// Observes every recorded topic on `node`, with the node set's QoS
    /// ([`runtime::subscription`]).
    pub fn new(ctx: &ros2_client::Context, node: &mut Node) -> Result<Self> {
        Self::with_robot(ctx, node, &RobotTopics::default())
    }

    /// Observes every recorded topic and `robot`'s, these best effort (so that a sensor
    /// driver's best-effort writer matches as well as a reliable one).
    pub fn with_robot(
        ctx: &ros2_client::Context,
        node: &mut Node,
        robot: &RobotTopics,
    ) -> Result<Self> {
        let mut joint_states = Vec::new();
        for name in &robot.joint_states {
            let t = Topic::<JointState>::named(name)?;
            let sub = runtime::subscription_with(ctx, node, t, topics::sensor_qos())?;
            joint_states.push((t.name, sub));
        }
        let mut efforts = Vec::new();
        for name in &robot.commands {
            let t = Topic::<Float64MultiArray>::named(name)?;
            let sub = runtime::subscription_with(ctx, node, t, topics::sensor_qos())?;
            efforts.push((t.name, sub));
        }
        Ok(Self {
            joint_states,
            efforts,
            states: runtime::subscription(ctx, node, topics::STATE)?,
            observations: runtime::subscription(ctx, node, topics::OBSERVATION)?,
            commands: runtime::subscription(ctx, node, topics::COMMAND)?,
            diagnostics: runtime::subscription(ctx, node, topics::DIAGNOSTICS)?,
            health: runtime::subscription(ctx, node, topics::ROS_DIAGNOSTICS)?,
            logs: runtime::subscription(ctx, node, topics::ROSOUT)?,
            parameter_events: runtime::subscription(ctx, node, topics::PARAMETER_EVENTS)?,
        })
    }

    /// Every sample the observers read, as they arrive.
    pub fn stream(&self) -> impl Stream<Item = Tapped> + '_ {
        let s = self.states.async_stream().map(|r| {
            tapped(topics::STATE.name, r, |m: &CartPoleState| {
                header_ns(&m.header)
            })
        });
        let o = self.observations.async_stream().map(|r| {
            tapped(topics::OBSERVATION.name, r, |m: &CartPoleState| {
                header_ns(&m.header)
            })
        });
        let c = self
            .commands
            .async_stream()
            .map(|r| tapped(topics::COMMAND.name, r, |m: &Command| header_ns(&m.header)));
        let d = self.diagnostics.async_stream().map(|r| {
            tapped(topics::DIAGNOSTICS.name, r, |m: &Diagnostics| {
                header_ns(&m.header)
            })
        });
        let h = self.health.async_stream().map(|r| {
            tapped(topics::ROS_DIAGNOSTICS.name, r, |m: &DiagnosticArray| {
                header_ns(&m.header)
            })
        });
        let l = self
            .logs
            .async_stream()
            .map(|r| tapped(topics::ROSOUT.name, r, |m: &Log| time_ns(&m.stamp)));
        let p = self.parameter_events.async_stream().map(|r| {
            tapped(topics::PARAMETER_EVENTS.name, r, |m: &ParameterEvent| {
                time_ns(&m.stamp)
            })
        });
        let joints = self.joint_states.iter().map(|(name, sub)| {
            let name = *name;
            (sub.async_stream())
                .map(move |r| tapped(name, r, |m: &JointState| header_ns(&m.header)))
                .boxed_local()
        });
        // the commands have no header: no publish time but DDS's
        let efforts = self.efforts.iter().map(|(name, sub)| {
            let name = *name;
            (sub.async_stream())
                .map(move |r| tapped(name, r, |_: &Float64MultiArray| 0))
                .boxed_local()
        });
        futures::stream::select_all(
            [
                s.boxed_local(),
                o.boxed_local(),
                c.boxed_local(),
                d.boxed_local(),
                h.boxed_local(),
                l.boxed_local(),
                p.boxed_local(),
            ]
            .into_iter()
            .chain(joints)
            .chain(efforts),
        )
    }
}
