//! The policy node on the robot contract ([`RobotContract`]): reads a robot's
//! `sensor_msgs/JointState`, decides once per controller period from the newest reading's
//! stamp ([`RobotCore`]: no episodes, gaps predicted through, the plant's resets followed), and
//! writes the effort controller's `Float64MultiArray` (and a `Float64` if asked) and
//! `/ipiv/diagnostics`, stamped with the reading each decision used, its `episode` counting the
//! plant's resets and its `step` the controller periods since the last one. `~/reset`
//! (`std_srvs/Trigger`) restarts the filter and the selector at the next reading, as a jump the
//! filter cannot explain does. It never waits for
//! its commands' readers and never blocks the plant: a reading the plant sends again (the same
//! stamp: a simulator in sim time waiting for its answer) gets the same efforts again.
//!
//! Bad readings — no such joint, arrays of unequal length, a non-finite value, a stamp from
//! before the newest decided or more than a second ahead of the node's clock — are dropped
//! with a warning at most once a second and counted in `/diagnostics`; a reading with a zero
//! stamp (`ros2 topic pub`'s) is stamped on arrival, by `/clock` under `use_sim_time`. `/clock`
//! going back restarts the controllers; decisions whose commands topic has no reader are
//! counted and warned of (at most once a second).

use std::sync::{Arc, Mutex};

use ros2_client::{Node, Publisher};

use crate::agent::robot_core::{Reading, RobotCore, Timing};
use crate::agent::selection::Decision;
use crate::agent::PolicyCore;
use crate::error::Result;
use crate::ros::framework::health::{self, Shared};
use crate::ros::framework::log_throttle::Throttle;
use crate::ros::framework::node::{Flow, Identity, NodeLoop, NodeSkeleton};
use crate::ros::framework::{ros_time, runtime, trigger};
use crate::ros::nodes::policy_config::{self, PolicyConfig};
use crate::ros::nodes::policy_health::{policy_report, PolicyHealth};
use crate::ros::nodes::policy_parameters::{self as parameters, Settings};
use crate::ros::nodes::robot_contract::RobotContract;
use crate::wire::msgs::{Diagnostics, Header, Time};
use crate::wire::robot_msgs::{Float64, Float64MultiArray, JointState};
use crate::wire::topics::{self, Topic};

/// Runs the policy node on the robot contract until a stop is requested.
pub fn run(cfg: &PolicyConfig, robot: &RobotContract) -> Result<()> {
    robot.validate()?;
    let (initial, controller, reference) = policy_config::initial(cfg)?;
    let shared = Arc::new(Mutex::new(initial));
    let reset_asked: Arc<Mutex<Option<ResetAsked>>> = Arc::default();
    let mut reset_service = None;
    let mut sk = NodeSkeleton::new(
        Identity {
            name: "policy",
            description: "policy: IPIV-DQN on a robot's joint states",
        },
        &cfg.dds,
        cfg.managed,
        PolicyHealth::new(&cfg.controller, &cfg.selection),
        |node| {
            let p = parameters::serve(node, &shared, cfg.backup.is_some(), &cfg.controller)?;
            let asked = reset_asked.clone();
            reset_service = Some(trigger::serve(
                node,
                "reset",
                move || {
                    let at = ResetAsked {
                        instant: ros_time::now(),
                        received: std::time::Instant::now(),
                    };
                    *asked.lock().unwrap_or_else(|e| e.into_inner()) = Some(at);
                },
                "the filter and the selector restart at the next reading stamped after this call",
            )?);
            Ok(p)
        },
    )?;
    let commands = sk.publisher(Topic::<Float64MultiArray>::named(&robot.commands)?)?;
    let effort = match &robot.effort {
        Some(t) => Some(sk.publisher(Topic::<Float64>::named(t)?)?),
        None => None,
    };
    let diagnostics_topic = Topic::<Diagnostics>::named(&robot.diagnostics)?;
    let diagnostics = sk.publisher(diagnostics_topic)?;
    let input = Topic::<JointState>::named(&robot.joint_states)?;
    let readings = sk.subscription_with(input, topics::sensor_qos())?;
    sk.start(policy_report())?;
    if !sk.wait_for_readers(
        &diagnostics,
        topics::DIAGNOSTICS.name,
        cfg.diagnostics_readers,
    )? {
        return Ok(());
    }
    let stop = sk.take_stop();
    let core = PolicyCore::new(controller, reference).on_rail(robot.rail_guard()?);
    let core = RobotCore::new(core, Timing::default());
    let mut logic = RobotPolicyLoop {
        cfg,
        robot,
        core,
        settings: initial,
        wanted: shared,
        reset_asked,
        reset_since: None,
        health: sk.health.clone(),
        node: sk.node(),
        commands,
        effort,
        diagnostics,
        last: None,
        bad_input_log: Throttle::default(),
        reset_log: Throttle::default(),
        clock_back: ros_time::clock_went_back(),
        heard: Heard::default(),
    };
    sk.run_loop(stop, &readings, input.name, None, &mut logic);
    std::thread::sleep(std::time::Duration::from_millis(100));
    drop(reset_service); // before the node
    Ok(())
}

/// The policy node's state between readings.
struct RobotPolicyLoop<'a> {
    cfg: &'a PolicyConfig,
    robot: &'a RobotContract,
    core: RobotCore,
    settings: Settings,
    wanted: Arc<Mutex<Settings>>,
    /// `~/reset` was called (the newest call).
    reset_asked: Arc<Mutex<Option<ResetAsked>>>,
    /// When the reset being waited for was asked (its readings are stamped by a clock behind
    /// this node's if it waits long).
    reset_since: Option<std::time::Instant>,
    health: Shared<PolicyHealth>,
    node: &'a Node,
    commands: Publisher<Float64MultiArray>,
    effort: Option<Publisher<Float64>>,
    diagnostics: Publisher<Diagnostics>,
    /// The stamp and action of the newest decision, for a reading sent again.
    last: Option<(Time, usize)>,
    bad_input_log: Throttle,
    reset_log: Throttle,
    /// `/clock`'s count of going back ([`ros_time::clock_went_back`]) the controllers follow.
    clock_back: u64,
    heard: Heard,
}

/// A `~/reset` call: the node's time and the wall's monotonic clock when it came.
#[derive(Debug, Clone, Copy)]
struct ResetAsked {
    instant: Option<Time>,
    received: std::time::Instant,
}

/// How long a reset waits for a reading stamped after its call before it takes the next
/// reading whatever its stamp (a sensor whose clock is behind the node's).
const RESET_WAIT: std::time::Duration = std::time::Duration::from_millis(100);

/// Whether the effort commands have a reader, looked up at most once a
/// [`Heard::EVERY`] (the lookup walks the participant's discovered readers).
#[derive(Default)]
struct Heard {
    checked: Option<(std::time::Instant, bool)>,
    log: Throttle,
}

impl Heard {
    const EVERY: std::time::Duration = std::time::Duration::from_secs(1);

    /// Whether `topic` had a reader at the latest look, looking again if that is old.
    fn now(&mut self, node: &Node, topic: &str) -> bool {
        let t = std::time::Instant::now();
        match self.checked {
            Some((at, heard)) if t.duration_since(at) < Self::EVERY => heard,
            _ => {
                let heard = node.subscription_count(topic) > 0;
                self.checked = Some((t, heard));
                heard
            }
        }
    }
}

impl RobotPolicyLoop<'_> {
    fn publish_efforts(&mut self, action: usize) {
        if !self.heard.now(self.node, &self.robot.commands) {
            health::update(&self.health, |h| h.unheard_efforts += 1);
            if let Some(held) = self.heard.log.admit(std::time::Instant::now()) {
                tracing::warn!(
                    "nobody reads {}: the efforts go nowhere (is the effort controller \
                     loaded and active, on that topic?){}",
                    self.robot.commands,
                    Throttle::suffix(held)
                );
            }
        }
        let msg = Float64MultiArray::flat(self.robot.efforts(action));
        if let Err(e) = self.commands.publish(msg) {
            tracing::error!("publishing {}: {e:?}", self.robot.commands);
        }
        if let Some(p) = &self.effort {
            if let Err(e) = p.publish(Float64 {
                data: self.robot.cart_force(action),
            }) {
                tracing::error!("publishing the cart's effort: {e:?}");
            }
        }
    }

    fn decided(&mut self, stamp: Time, decision: &Decision, period: u32) {
        self.publish_efforts(decision.action);
        let header = Header {
            stamp,
            frame_id: self.robot.joints.cart.clone(),
        };
        let diag = Diagnostics::from_decision(
            header,
            self.core.resets(),
            period,
            decision,
            false,
            &self.settings.selection,
            &self.cfg.controller,
        );
        if let Err(e) = self.diagnostics.publish(diag) {
            tracing::error!("publishing {}: {e:?}", self.robot.diagnostics);
        }
        self.last = Some((stamp, decision.action));
        let selection = self.settings.selection;
        health::update(&self.health, |h| h.decided(decision, false, &selection));
    }

    /// Takes a `~/reset` call to the core: the controllers restart at the first reading
    /// stamped after the call, or after [`RESET_WAIT`] at the next one.
    fn follow_reset(&mut self) {
        let asked = (self.reset_asked.lock())
            .map(|mut a| a.take())
            .unwrap_or_else(|mut e| e.get_mut().take());
        if let Some(a) = asked {
            let instant = a.instant.map(|t| runtime::time_ns(&t) as f64 * 1e-9);
            self.core.reset(instant);
            self.reset_since = Some(a.received);
        }
        match self.reset_since {
            Some(_) if !self.core.reset_pending() => self.reset_since = None,
            Some(at) if at.elapsed() > RESET_WAIT => {
                self.core.reset(None);
                self.reset_since = None;
            }
            _ => {}
        }
    }

    /// A dropped reading: counted (`stale`: as such, else as refused), and said at most once
    /// a second.
    fn dropped(&mut self, why: &str, stale: bool) {
        health::update(&self.health, |h| {
            if stale {
                h.dropped_stale += 1
            } else {
                h.refused_readings += 1
            }
        });
        if let Some(held) = self.bad_input_log.admit(std::time::Instant::now()) {
            tracing::warn!(
                "dropped a reading of {}: {why}{}",
                self.robot.joint_states,
                Throttle::suffix(held)
            );
        }
    }
}

impl NodeLoop for RobotPolicyLoop<'_> {
    type Input = JointState;

    fn on_input(&mut self, msg: JointState) -> Flow {
        health::update(&self.health, |h| h.inputs += 1);
        if let Some(s) = policy_config::follow_parameters(
            self.cfg,
            self.settings,
            &self.wanted,
            self.core.core_mut(),
        ) {
            self.settings = s;
            self.core.restart_controllers();
        }
        self.follow_reset();
        let clock_back = ros_time::clock_went_back();
        if clock_back != self.clock_back {
            health::update(&self.health, |h| {
                h.clock_back += clock_back - self.clock_back
            });
            self.clock_back = clock_back;
            self.core.clock_went_back();
        }
        let state = match msg.cart_pole(&self.robot.joints) {
            Ok(s) => s,
            Err(e) => {
                self.dropped(&e.to_string(), false);
                return Flow::Continue;
            }
        };
        // A zero stamp is `ros2 topic pub`'s, or under use_sim_time a simulator's first instant.
        let unstamped = msg.header.stamp == Time::default();
        let stamp = match (unstamped, ros_time::now()) {
            (false, _) => msg.header.stamp,
            (true, Some(now)) => now,
            (true, None) => {
                self.dropped(
                    "a zero stamp, and no /clock yet to stamp it by (use_sim_time)",
                    false,
                );
                return Flow::Continue;
            }
        };
        let sent_again = !unstamped || ros_time::use_sim_time();
        if let Some((_, action)) = (self.last).filter(|(t, _)| sent_again && *t == stamp) {
            // the plant sent the same reading again: the same answer
            self.publish_efforts(action);
            return Flow::Continue;
        }
        let seconds = runtime::time_ns(&stamp) as f64 * 1e-9;
        let now = ros_time::now().map(|t| runtime::time_ns(&t) as f64 * 1e-9);
        if let Some(Err(e)) = now.map(|now| self.core.check_not_ahead(seconds, now)) {
            self.dropped(&e.to_string(), false);
            return Flow::Continue;
        }
        match self.core.reading(seconds, &state) {
            Ok(Reading::Decided {
                decision,
                period,
                reset,
                missed,
            }) => {
                if let Some(cause) = reset {
                    health::update(&self.health, |h| h.plant_resets += 1);
                    if let Some(held) = self.reset_log.admit(std::time::Instant::now()) {
                        tracing::info!(
                            "controllers restarted ({}){}",
                            cause.name(),
                            Throttle::suffix(held)
                        );
                    }
                }
                health::update(&self.health, |h| h.missed += u64::from(missed));
                self.decided(stamp, &decision, period);
            }
            Ok(Reading::SamePeriod) => {}
            Ok(Reading::Stale) => self.dropped("stamped before the newest reading decided", true),
            Err(e) => self.dropped(&e.to_string(), false),
        }
        Flow::Continue
    }
}
