//! The noise-injector node: subscribes to the true state (`/cartpole/state`) and publishes the
//! perturbed copy on `/cartpole/observation` (noise per episode from its seed, after the
//! warm-up; see [`NoiseCore`]).
//!
//! ROS parameters, settable at run time (`ros2 param set /ipiv/noise sigma 0.2`): `sigma`
//! (double, 0 ≤ σ ≤ [`MAX_SIGMA`](crate::env::noise::MAX_SIGMA)), `model` (`uniform` or `gaussian`), `warmup` (integer ≥ 0),
//! `fault` (a sensor fault, `KIND[:KEY=VALUE,…]` as `--fault`: [`crate::env::fault`]).
//! An out-of-range value, a wrong type or an unknown name is logged and rejected (the
//! setter gets the reason); a change applies from the next state on.
//!
//! A state with a non-finite component is logged and dropped. A re-sent state (same episode
//! and step as the last one) gets the same perturbed copy again, without drawing new noise —
//! and an observation the `lost` fault kept back stays lost (a lockstep simulator, which
//! re-sends until answered, then waits: that is logged).

use std::pin::pin;
use std::sync::{Arc, Mutex};

use futures::StreamExt;

use crate::env::fault::Fault;
use crate::env::noise::NoiseModel;
use crate::env::sim::{NoiseCore, SimState};
use crate::error::Result;
use crate::ros::framework::context::DdsOptions;
use crate::ros::framework::health;
use crate::ros::framework::node::{Identity, NodeSkeleton};
use crate::ros::framework::runtime;
use crate::ros::nodes::noise_health::{noise_report, NoiseHealth};
use crate::ros::nodes::noise_parameters::{self as parameters, Injection};
use crate::wire::msgs::CartPoleState;
use crate::wire::topics;

/// The noise injector's parameters.
#[derive(Debug, Clone, PartialEq)]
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
}

/// Runs the noise injector until a stop is requested.
pub fn run(cfg: &NoiseConfig) -> Result<()> {
    let shared = Arc::new(Mutex::new(Injection {
        model: cfg.model,
        fault: cfg.fault,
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
    if !sk.wait_for_readers(&obs_pub, topics::OBSERVATION.name, cfg.readers) {
        return Ok(());
    }
    let (lifecycle, health, stop_rx) = (sk.lifecycle.clone(), sk.health.clone(), sk.take_stop());

    let mut core = NoiseCore::with_fault(cfg.model, cfg.fault, cfg.seed_base);
    let mut order = crate::env::order::InputOrder::default();
    // The last perturbed state and whether it was lost, for re-sent inputs.
    let mut last: Option<(SimState, bool)> = None;
    let mut lost_resends =
        crate::ros::framework::log_throttle::Throttle::new(std::time::Duration::from_secs(5));
    let mut states = pin!(runtime::samples_until_stopped(
        &state_sub,
        topics::STATE.name,
        stop_rx
    ));
    futures::executor::block_on(async {
        while let Some(msg) = states.next().await {
            if !lifecycle.is_active() {
                continue; // not active: publishes nothing
            }
            // One update of the counters per state, whichever way it goes.
            let count = |f: &dyn Fn(&mut NoiseHealth)| {
                health::update(&health, |h| {
                    h.states += 1;
                    f(h)
                })
            };
            let s = match msg.to_sim() {
                Ok(s) => s,
                Err(e) => {
                    tracing::warn!("dropped state: {e}");
                    count(&|h| h.dropped_non_finite += 1);
                    continue;
                }
            };
            let class = order.classify(s.episode, s.step);
            let repeat = class == crate::env::order::Order::Repeat;
            let seen = match (class, last) {
                (crate::env::order::Order::Stale, _) => {
                    if order.stale == 1 {
                        tracing::warn!(
                            "dropped state for episode {} step {}: older than episode {:?} already perturbed (logged once; `ipiv noise` counts them)",
                            s.episode,
                            s.step,
                            order.newest()
                        );
                    }
                    count(&|h| h.dropped_stale += 1);
                    continue;
                }
                (crate::env::order::Order::Repeat, Some(l)) => l,
                _ => {
                    if let Ok(m) = shared.lock() {
                        if m.model != core.model() {
                            core.set_model(m.model);
                        }
                        if m.fault != core.fault() {
                            core.set_fault(m.fault);
                        }
                    }
                    (core.perturb(&s), core.lost())
                }
            };
            last = Some(seen);
            let (seen, lost) = seen;
            let (model, fault) = (core.model(), core.fault());
            if lost {
                count(&|h| {
                    h.lost += u64::from(!repeat);
                    h.model = Some(model);
                    h.fault = fault;
                });
                if repeat {
                    if let Some(held) = lost_resends.admit(std::time::Instant::now()) {
                        tracing::warn!(
                            "episode {} step {} re-sent, but the fault lost its observation: a lockstep simulator waits for an answer that never comes (run the lost fault on a real-time clock){}",
                            s.episode,
                            s.step,
                            crate::ros::framework::log_throttle::Throttle::suffix(held)
                        );
                    }
                }
                continue;
            }
            count(&|h| {
                h.observations += 1;
                h.model = Some(model);
                h.fault = fault;
            });
            if let Err(e) = obs_pub.publish(CartPoleState::from_sim(msg.header.clone(), &seen)) {
                tracing::error!("publishing {}: {e:?}", topics::OBSERVATION.name);
            }
        }
    });
    if order.stale > 0 {
        tracing::info!("dropped {} stale state(s) in all", order.stale);
    }
    // Let reliable delivery of the last samples finish before the participant goes away.
    std::thread::sleep(std::time::Duration::from_millis(100));
    Ok(())
}
