//! The noise injector on the robot contract: reads a robot's `sensor_msgs/JointState`, adds
//! the noise model's draw to the cart's and the pole's positions and velocities (the other
//! joints and the efforts pass unchanged) and publishes the copy on another JointState topic,
//! which the policy reads. Draws come from one seeded stream from power-on (a robot has no
//! episodes), counted in readings for the warm-up; the `sigma`, `model` and `warmup`
//! parameters apply from the next reading. A reading the plant sends again (the same stamp)
//! gets the same copy again; a bad one (no such joint, unequal arrays, non-finite) is dropped
//! with a warning at most once a second and counted. The lab's sensor faults and attacks are
//! not offered here.

use std::sync::{Arc, Mutex};

use rand_chacha::ChaCha8Rng;
use ros2_client::Publisher;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::ros::framework::health::{self, Shared};
use crate::ros::framework::log_throttle::Throttle;
use crate::ros::framework::node::{Flow, Identity, NodeLoop, NodeSkeleton};
use crate::ros::nodes::noise_health::{noise_report, NoiseHealth};
use crate::ros::nodes::noise_parameters::{self as parameters, Injection};
use crate::seeding::{stream, Stream};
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
    pub managed: bool,
    pub dds: crate::ros::framework::context::DdsOptions,
    pub model: crate::env::noise::NoiseModel,
    /// The stream of draws from power-on.
    pub seed_base: u64,
}

/// Runs the noise injector on the robot contract until a stop is requested.
pub fn run(cfg: &RobotNoiseSettings, robot: &RobotNoise) -> Result<()> {
    robot.validate()?;
    let shared = Arc::new(Mutex::new(Injection {
        model: cfg.model,
        fault: crate::env::fault::Fault::default(),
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
        model: cfg.model,
        rng: stream(cfg.seed_base, Stream::Noise),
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
    model: crate::env::noise::NoiseModel,
    rng: ChaCha8Rng,
    /// Readings perturbed since power-on (the warm-up counts them).
    readings: u32,
    health: Shared<NoiseHealth>,
    out: Publisher<JointState>,
    /// The last copy published, for a reading sent again.
    last: Option<JointState>,
    bad_input_log: Throttle,
}

impl NodeLoop for RobotNoiseLoop<'_> {
    type Input = JointState;

    fn on_input(&mut self, msg: JointState) -> Flow {
        let again = (self.last.as_ref())
            .filter(|l| {
                l.header.stamp == msg.header.stamp && msg.header.stamp != Default::default()
            })
            .cloned();
        let copy = match again {
            Some(copy) => copy,
            None => match msg.cart_pole(&self.robot.joints) {
                Ok(state) => {
                    if let Ok(m) = self.wanted.lock() {
                        self.model = m.model;
                    }
                    let seen = self.model.reading(self.readings, state, &mut self.rng);
                    self.readings = self.readings.saturating_add(1);
                    msg.with_cart_pole(&self.robot.joints, seen)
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
        let model = self.model;
        health::update(&self.health, |h| {
            h.states += 1;
            h.observations += 1;
            h.model = Some(model);
        });
        if let Err(e) = self.out.publish(copy.clone()) {
            tracing::error!("publishing {}: {e:?}", self.robot.output);
        }
        self.last = Some(copy);
        Flow::Continue
    }
}
