//! The noise injector on the robot contract: reads a robot's `sensor_msgs/JointState`, adds
//! the noise model's draw to the cart's and the pole's positions and velocities (the other
//! joints and the efforts pass unchanged) and publishes the copy on another JointState topic,
//! which the policy reads. The lab's sensor faults (`--fault`, the `fault` parameter: bursts,
//! bias, drift, stuck, spikes, dropout, quantized, late, lost) come on top, as in the lab. Draws
//! come from the seed base's streams from power-on (a robot has no episodes), counted in
//! readings for the warm-up and the fault's onset; the `sigma`, `model`, `warmup` and `fault`
//! parameters apply from the next reading. A reading the fault loses is not published (the
//! policy hears nothing; a plant stepping on answers waits for one that never comes). A reading
//! the plant sends again (the same stamp) gets the same copy again, or nothing again; a bad one
//! (no such joint, unequal arrays, non-finite) is dropped with a warning at most once a second
//! and counted. The lab's attacks are not offered here.

use std::sync::{Arc, Mutex};

use ros2_client::Publisher;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::ros::framework::health::{self, Shared};
use crate::ros::framework::log_throttle::Throttle;
use crate::ros::framework::node::{Flow, Identity, NodeLoop, NodeSkeleton};
use crate::ros::nodes::noise_health::{noise_report, NoiseHealth};
use crate::ros::nodes::noise_parameters::{self as parameters, Injection};
use crate::wire::robot_msgs::{CartPoleJoints, JointState};
use crate::wire::topics::{self, Topic};

/// The injector's side of the robot contract.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotNoise {
    /// The true joint states it reads.
    pub input: String,
    /// The perturbed copy it publishes.
    pub output: String,
    pub joints: CartPoleJoints,
}

impl RobotNoise {
    pub fn validate(&self) -> Result<()> {
        topics::check_name(&self.input)?;
        topics::check_name(&self.output)?;
        if self.input == self.output {
            return Err(Error::invalid(
                "noisy joint states",
                format!("{:?} is also the topic read", self.output),
            ));
        }
        Ok(())
    }
}

/// The injector's settings beside its contract (the noise node's config, as it passes them).
#[derive(Debug, Clone, Copy)]
pub struct RobotNoiseSettings {
    /// An attack was asked for (refused: none is offered here yet).
    pub attack: bool,
    pub managed: bool,
    pub dds: crate::ros::framework::context::DdsOptions,
    pub model: crate::env::noise::NoiseModel,
    /// The sensor fault on top of the noise.
    pub fault: crate::env::fault::Fault,
    /// The streams of draws from power-on.
    pub seed_base: u64,
}

/// Runs the noise injector on the robot contract until a stop is requested.
pub fn run(cfg: &RobotNoiseSettings, robot: &RobotNoise) -> Result<()> {
    robot.validate()?;
    if cfg.attack {
        return Err(Error::invalid(
            "attack",
            "the robot contract's injector makes no attacks yet (noise and faults only)",
        ));
    }
    let shared = Arc::new(Mutex::new(Injection {
        model: cfg.model,
        fault: cfg.fault,
        epsilon: None,
    }));
    let mut sk = NodeSkeleton::new(
        Identity {
            name: "noise",
            description: "noise: joint-state noise injector",
        },
        &cfg.dds,
        cfg.managed,
        NoiseHealth {
            model: Some(cfg.model),
            fault: cfg.fault,
            ..Default::default()
        },
        |node| parameters::serve(node, &shared),
    )?;
    let out = sk.publisher(Topic::<JointState>::named(&robot.output)?)?;
    let input = Topic::<JointState>::named(&robot.input)?;
    let readings = sk.subscription_with(input, topics::sensor_qos())?;
    sk.start(noise_report())?;
    let stop = sk.take_stop();
    let mut logic = RobotNoiseLoop {
        robot,
        wanted: shared,
        core: crate::env::sim::NoiseCore::with_fault(cfg.model, cfg.fault, cfg.seed_base),
        readings: 0,
        health: sk.health.clone(),
        out,
        last: None,
        bad_input_log: Throttle::default(),
    };
    sk.run_loop(stop, &readings, input.name, None, &mut logic);
    std::thread::sleep(std::time::Duration::from_millis(100));
    Ok(())
}

struct RobotNoiseLoop<'a> {
    robot: &'a RobotNoise,
    wanted: Arc<Mutex<Injection>>,
    /// The noise and the fault, from power-on.
    core: crate::env::sim::NoiseCore,
    /// Readings perturbed since power-on (the warm-up and the fault's onset count them).
    readings: u32,
    health: Shared<NoiseHealth>,
    out: Publisher<JointState>,
    /// The last reading's stamp and its copy (None: the fault lost it), for a reading sent
    /// again.
    last: Option<(crate::wire::msgs::Time, Option<JointState>)>,
    bad_input_log: Throttle,
}

impl NodeLoop for RobotNoiseLoop<'_> {
    type Input = JointState;

    fn on_input(&mut self, msg: JointState) -> Flow {
        let stamp = msg.header.stamp;
        let again = (self.last.as_ref())
            .filter(|(t, _)| *t == stamp && stamp != Default::default())
            .map(|(_, copy)| copy.clone());
        let (copy, repeat) = match again {
            Some(copy) => (copy, true),
            None => match msg.cart_pole(&self.robot.joints) {
                Ok(state) => {
                    if let Ok(m) = self.wanted.lock() {
                        self.core.set_model(m.model);
                        self.core.set_fault(m.fault);
                    }
                    let (seen, _) = self.core.continuous_reading(self.readings, state);
                    self.readings = self.readings.saturating_add(1);
                    let lost = self.core.lost();
                    (
                        (!lost).then(|| msg.with_cart_pole(&self.robot.joints, seen)),
                        false,
                    )
                }
                Err(e) => {
                    health::update(&self.health, |h| {
                        h.states += 1;
                        h.dropped_non_finite += 1;
                    });
                    if let Some(held) = self.bad_input_log.admit(std::time::Instant::now()) {
                        tracing::warn!(
                            "dropped a reading of {}: {e}{}",
                            self.robot.input,
                            Throttle::suffix(held)
                        );
                    }
                    return Flow::Continue;
                }
            },
        };
        let (model, fault) = (self.core.model(), self.core.fault());
        health::update(&self.health, |h| {
            h.states += 1;
            h.observations += u64::from(copy.is_some());
            h.lost += u64::from(copy.is_none() && !repeat);
            h.model = Some(model);
            h.fault = fault;
        });
        if let Some(c) = &copy {
            if let Err(e) = self.out.publish(c.clone()) {
                tracing::error!("publishing {}: {e:?}", self.robot.output);
            }
        }
        self.last = Some((stamp, copy));
        Flow::Continue
    }
}
