//! The noise-injector node: subscribes to the true state (`/cartpole/state`) and publishes the
//! perturbed copy on `/cartpole/observation` (noise per episode from its seed, after the
//! warm-up; see [`NoiseCore`]).
//!
//! ROS parameters, settable at run time (`ros2 param set /ipiv/noise sigma 0.2`): `sigma`
//! (double, 0 ≤ σ ≤ [`MAX_SIGMA`](crate::env::noise::MAX_SIGMA)), `model` (`uniform` or `gaussian`), `warmup` (integer ≥ 0),
//! `fault` (a sensor fault, `KIND[:KEY=VALUE,…]` as `--fault`: [`crate::env::fault`]), and
//! while it attacks `attack_epsilon` (double, 0 ≤ ε ≤
//! [`MAX_EPSILON`](crate::agent::attack::MAX_EPSILON); a restarted injector starts again from
//! the plan's ε).
//! An out-of-range value, a wrong type or an unknown name is logged and rejected (the
//! setter gets the reason); a change applies from the next state on.
//!
//! A state with a non-finite component is logged and dropped. A re-sent state (same episode
//! and step as the last one) gets the same perturbed copy again, without drawing new noise —
//! and an observation the `lost` fault kept back stays lost (a lockstep simulator, which
//! re-sends until answered, then waits: that is logged).

use std::sync::{Arc, Mutex};

use crate::agent::attack::{AttackSpec, Attacker, Watched};
use crate::env::fault::Fault;
use crate::env::noise::NoiseModel;
use crate::env::sim::NoiseCore;
use crate::error::Result;
use crate::ros::framework::context::DdsOptions;
use crate::ros::framework::node::{Identity, NodeSkeleton};
use crate::ros::nodes::noise_health::{noise_report, NoiseHealth};
use crate::ros::nodes::noise_loop::NoiseLoop;
use crate::ros::nodes::noise_parameters::{self as parameters, Injection};
use crate::wire::msgs::CartPoleState;
use crate::wire::topics;

/// The noise injector's parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseConfig {
    /// Start unconfigured (a managed lifecycle node) instead of active.
    pub managed: bool,
    pub dds: DdsOptions,
    pub model: NoiseModel,
    pub fault: Fault,
    /// Episode k draws from the noise stream of seed `seed_base + k`.
    pub seed_base: u64,
    /// Matched `/cartpole/observation` readers to wait for before the first sample.
    pub readers: usize,
    /// An attack on the observations besides the noise (None: none).
    #[serde(default)]
    pub attack: Option<AttackPlan>,
    /// The robot contract instead of the lab's (None: ipiv_msgs states).
    #[serde(default)]
    pub robot: Option<crate::ros::nodes::robot_noise::RobotNoise>,
}

/// An attack the injector makes ([`crate::agent::attack`]): its spec, the checkpoint of the
/// network it is crafted on (None: the shipped one), the clean-state standard deviations its
/// box is scaled by, and the detector a detector-aware attack stays under (a pipeline attack
/// copies the plan's policy part).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttackPlan {
    pub spec: AttackSpec,
    pub checkpoint: Option<std::path::PathBuf>,
    pub scale: [f64; 4],
    pub watched: Option<Watched>,
}

/// Runs the noise injector until a stop is requested; `attacker`: its attack, built from
/// `cfg.attack` with the network loaded.
pub fn run(cfg: &NoiseConfig, attacker: Option<Attacker>) -> Result<()> {
    if let Some(robot) = &cfg.robot {
        let settings = crate::ros::nodes::robot_noise::RobotNoiseSettings {
            attack: cfg.attack.is_some() || attacker.is_some(),
            managed: cfg.managed,
            dds: cfg.dds,
            model: cfg.model,
            fault: cfg.fault,
            seed_base: cfg.seed_base,
        };
        return crate::ros::nodes::robot_noise::run(&settings, robot);
    }
    let shared = Arc::new(Mutex::new(Injection {
        model: cfg.model,
        fault: cfg.fault,
        epsilon: attacker.as_ref().map(Attacker::epsilon),
    }));
    let mut sk = NodeSkeleton::new(
        Identity {
            name: "noise",
            description: "noise: observation noise injector",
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
    let obs_pub = sk.publisher::<CartPoleState>(topics::OBSERVATION)?;
    let state_sub = sk.subscription::<CartPoleState>(topics::STATE)?;
    sk.start(noise_report())?;
    if !sk.wait_for_readers(&obs_pub, topics::OBSERVATION.name, cfg.readers)? {
        return Ok(());
    }
    let stop = sk.take_stop();
    let core = NoiseCore::with_fault(cfg.model, cfg.fault, cfg.seed_base);
    let mut logic = NoiseLoop::new(core, shared, sk.health.clone(), obs_pub);
    logic.attack = attacker.map(|a| (a, cfg.seed_base));
    sk.run_loop(stop, &state_sub, topics::STATE.name, None, &mut logic);
    let order = logic.order;
    if order.stale > 0 {
        tracing::info!("dropped {} stale state(s) in all", order.stale);
    }
    // Let reliable delivery of the last samples finish before the participant goes away.
    std::thread::sleep(std::time::Duration::from_millis(100));
    Ok(())
}
