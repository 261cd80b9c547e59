//! The noise-injector node: subscribes to the true state (`/cartpole/state`) and publishes the
//! perturbed copy on `/cartpole/observation` (noise per episode from its seed, after the
//! warm-up; see [`NoiseCore`]).
//!
//! ROS parameters, settable at run time (`ros2 param set /ipiv/noise sigma 0.2`): `sigma`
//! (double, 0 ≤ σ ≤ [`MAX_SIGMA`]), `model` (`uniform` or `gaussian`), `warmup` (integer ≥ 0),
//! `fault` (a sensor fault, `KIND[:KEY=VALUE,…]` as `--fault`: [`crate::fault`]).
//! An out-of-range value, a wrong type or an unknown name is logged and rejected (the
//! setter gets the reason); a change applies from the next state on.
//!
//! A state with a non-finite component is logged and dropped. A re-sent state (same episode
//! and step as the last one) gets the same perturbed copy again, without drawing new noise.

use std::pin::pin;
use std::sync::{Arc, Mutex};

use futures::StreamExt;
use ros2_client::{NodeOptions, ParameterValue};

use crate::error::Result;
use crate::fault::Fault;
use crate::noise::{NoiseKind, NoiseModel};
use crate::ros::context::{node, DdsOptions};
use crate::ros::runtime;
use crate::sim::{NoiseCore, SimState};
use crate::wire::msgs::CartPoleState;
use crate::wire::topics;

/// The largest σ the parameter accepts (raw state units; the pole falls long before).
pub const MAX_SIGMA: f64 = 10.0;

/// The noise injector's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseConfig {
    pub dds: DdsOptions,
    pub model: NoiseModel,
    pub fault: Fault,
    /// Episode k draws from the noise stream of seed `seed_base + k`.
    pub seed_base: u64,
    /// Matched `/cartpole/observation` readers to wait for before the first sample.
    pub readers: usize,
}

/// What the noise injector's ROS parameters set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Injection {
    pub model: NoiseModel,
    pub fault: Fault,
}

/// Applies one parameter change, or says why it is refused.
pub fn set_parameter(
    cur: &Injection,
    name: &str,
    value: &ParameterValue,
) -> std::result::Result<Injection, String> {
    match (name, value) {
        ("fault", ParameterValue::String(spec)) => {
            let fault = spec.parse::<Fault>().map_err(|e| e.to_string())?;
            Ok(Injection { fault, ..*cur })
        }
        ("fault", other) => Err(format!(
            "parameter fault cannot take {other:?} (a string KIND[:KEY=VALUE,…], e.g. bursts:on=50,off=150)"
        )),
        _ => Ok(Injection {
            model: set_noise(&cur.model, name, value)?,
            ..*cur
        }),
    }
}

/// Applies one change of the white noise's parameters, or says why it is refused.
fn set_noise(
    model: &NoiseModel,
    name: &str,
    value: &ParameterValue,
) -> std::result::Result<NoiseModel, String> {
    let rebuild = |kind: NoiseKind, sigma: f64, warmup: u32| {
        NoiseModel::new(kind, sigma, warmup).map_err(|e| e.to_string())
    };
    match (name, value) {
        ("sigma", ParameterValue::Double(s)) => {
            if !(0.0..=MAX_SIGMA).contains(s) {
                return Err(format!("sigma = {s} is out of range [0, {MAX_SIGMA}]"));
            }
            rebuild(model.kind(), *s, model.warmup())
        }
        ("sigma", ParameterValue::Integer(s)) => set_noise(
            model,
            name,
            &ParameterValue::Double(*s as f64), // `ros2 param set … sigma 0` sends an integer
        ),
        ("model", ParameterValue::String(k)) => {
            let kind = k.parse::<NoiseKind>().map_err(|e| e.to_string())?;
            rebuild(kind, model.sigma(), model.warmup())
        }
        ("warmup", ParameterValue::Integer(w)) => {
            let w = u32::try_from(*w).map_err(|_| format!("warmup = {w} must be ≥ 0"))?;
            rebuild(model.kind(), model.sigma(), w)
        }
        ("sigma" | "model" | "warmup", other) => Err(format!(
            "parameter {name} cannot take {other:?} (sigma: double, model: string, warmup: integer)"
        )),
        _ => Err(format!(
            "unknown parameter {name:?} (this node has sigma, model, warmup and fault)"
        )),
    }
}

/// Runs the noise injector until a stop is requested.
pub fn run(cfg: &NoiseConfig) -> Result<()> {
    let mut stop_rx = runtime::stop_signal()?;
    let ctx = cfg.dds.context()?;
    let shared = Arc::new(Mutex::new(Injection {
        model: cfg.model,
        fault: cfg.fault,
    }));
    let validate = shared.clone();
    let apply = shared.clone();
    let kind_name = cfg.model.kind().name();
    let options = NodeOptions::new()
        .declare_parameter("sigma", ParameterValue::Double(cfg.model.sigma()))
        .declare_parameter("model", ParameterValue::String(kind_name.into()))
        .declare_parameter(
            "warmup",
            ParameterValue::Integer(i64::from(cfg.model.warmup())),
        )
        .declare_parameter("fault", ParameterValue::String(cfg.fault.spec()))
        // Undeclared names reach the validator, which logs and refuses them.
        .allow_undeclared_parameters(true)
        .parameter_validator(Box::new(move |name, value| {
            let current = *validate.lock().map_err(|_| "poisoned".to_string())?;
            set_parameter(&current, name, value)
                .map(|_| ())
                .inspect_err(|why| {
                    tracing::warn!("rejected parameter change: {why}");
                })
        }))
        .parameter_set_action(Box::new(move |name, value| {
            let mut m = apply.lock().map_err(|_| "poisoned".to_string())?;
            *m = set_parameter(&m, name, value)?;
            tracing::info!(
                "noise now {} sigma {} warmup {}, fault {}",
                m.model.kind(),
                m.model.sigma(),
                m.model.warmup(),
                m.fault
            );
            Ok(())
        }));
    let mut node = node(&ctx, "noise", options)?;
    let obs_pub = runtime::publisher::<CartPoleState>(&ctx, &mut node, topics::OBSERVATION)?;
    let state_sub = runtime::subscription::<CartPoleState>(&ctx, &mut node, topics::STATE)?;
    runtime::spawn_spinner(&mut node)?;
    if !runtime::wait_for_readers(
        &node,
        &obs_pub,
        topics::OBSERVATION.name,
        cfg.readers,
        &mut stop_rx,
    ) {
        return Ok(());
    }

    let mut core = NoiseCore::with_fault(cfg.model, cfg.fault, cfg.seed_base);
    let mut order = crate::order::InputOrder::default();
    let mut last: Option<SimState> = None; // the last perturbed state, for re-sent inputs
    let mut states = pin!(runtime::samples_until_stopped(
        &state_sub,
        topics::STATE.name,
        stop_rx
    ));
    futures::executor::block_on(async {
        while let Some(msg) = states.next().await {
            let s = match msg.to_sim() {
                Ok(s) => s,
                Err(e) => {
                    tracing::warn!("dropped state: {e}");
                    continue;
                }
            };
            let seen = match (order.classify(s.episode, s.step), last) {
                (crate::order::Order::Stale, _) => {
                    if order.stale == 1 {
                        tracing::warn!(
                            "dropped state for episode {} step {}: older than episode {:?} already perturbed (logged once; `ipiv noise` counts them)",
                            s.episode,
                            s.step,
                            order.newest()
                        );
                    }
                    continue;
                }
                (crate::order::Order::Repeat, Some(l)) => l,
                _ => {
                    if let Ok(m) = shared.lock() {
                        if m.model != core.model() {
                            core.set_model(m.model);
                        }
                        if m.fault != core.fault() {
                            core.set_fault(m.fault);
                        }
                    }
                    core.perturb(&s)
                }
            };
            last = Some(seen);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameters_are_checked_and_named() {
        let m = Injection {
            model: NoiseModel::new(NoiseKind::Uniform, 0.1, 50).unwrap(),
            fault: Fault::none(),
        };
        let s = set_parameter(&m, "sigma", &ParameterValue::Double(0.3)).unwrap();
        assert_eq!((s.model.sigma(), s.model.warmup()), (0.3, 50));
        assert_eq!(
            set_parameter(&m, "sigma", &ParameterValue::Integer(0))
                .unwrap()
                .model
                .sigma(),
            0.0
        );
        let g = set_parameter(&m, "model", &ParameterValue::String("gaussian".into())).unwrap();
        assert_eq!(g.model.kind(), NoiseKind::Gaussian);
        assert_eq!(
            set_parameter(&m, "warmup", &ParameterValue::Integer(0))
                .unwrap()
                .model
                .warmup(),
            0
        );
        let f = set_parameter(&m, "fault", &ParameterValue::String("stuck:on=5".into())).unwrap();
        assert_eq!(
            (f.fault.spec(), f.model),
            ("stuck:on=5,off=100".into(), m.model)
        );
        for (name, v, says) in [
            ("sigma", ParameterValue::Double(-0.1), "out of range"),
            ("sigma", ParameterValue::Double(f64::NAN), "out of range"),
            ("sigma", ParameterValue::Double(11.0), "out of range"),
            ("sigma", ParameterValue::String("x".into()), "cannot take"),
            ("model", ParameterValue::String("pink".into()), "pink"),
            ("warmup", ParameterValue::Integer(-1), "warmup"),
            (
                "fault",
                ParameterValue::String("pink".into()),
                "unknown fault model",
            ),
            (
                "fault",
                ParameterValue::String("bursts:on=-1".into()),
                "at least 1 step",
            ),
            (
                "fault",
                ParameterValue::String("dropout:p=2".into()),
                "outside [0, 1]",
            ),
            (
                "fault",
                ParameterValue::String("spikes:amp=2".into()),
                "unknown parameter \"amp\"",
            ),
            ("fault", ParameterValue::Double(1.0), "cannot take"),
            (
                "gain",
                ParameterValue::Double(1.0),
                "unknown parameter \"gain\"",
            ),
        ] {
            let e = set_parameter(&m, name, &v).unwrap_err();
            assert!(e.contains(says), "{name}: {e}");
        }
    }
}
