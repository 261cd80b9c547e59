//! The policy node: IPIV-DQN with a PI-triggered selection mode. Subscribes to the perturbed
//! state (`/cartpole/observation`), publishes the command (`/cartpole/command`) and what it saw
//! and decided (`/ipiv/diagnostics`) for every step — the same [`PiController`] the offline
//! evaluation runs.
//!
//! ROS parameters, settable at run time: `mode` (`none`, `rolling`, `backup`,
//! `rolling+backup`; a backup mode needs the vanilla network) and `ais` (double > 0). A bad
//! value or unknown name is logged and refused; a change applies from the next step and
//! restarts the selector's history.
//!
//! An observation with a non-finite component is logged; the policy acts on it with those
//! components read as 0 (as offline) and says so in the diagnostics (`invalid_input`), so the
//! loop never stalls. A re-sent observation (same episode and step) gets the same command
//! again without a new decision; an ended episode's last observation gets none. A restarted
//! policy node starts with an empty selector history.

use std::pin::pin;
use std::sync::{Arc, Mutex};

use futures::StreamExt;
use ros2_client::{NodeOptions, ParameterValue};

use crate::agent::selection::{Mode, SelectionConfig};
use crate::agent::{Outcome, PiController, Policy, PolicyCore};
use crate::control::{KalmanFilter, KfSigma, ReferenceController};
use crate::error::Result;
use crate::ros::context::{node, DdsOptions};
use crate::ros::runtime;
use crate::wire::msgs::{CartPoleState, Command, Diagnostics};
use crate::wire::topics;

/// The policy node's parameters.
#[derive(Debug, Clone)]
pub struct PolicyConfig {
    pub dds: DdsOptions,
    pub ipiv: Policy,
    /// The vanilla network the backup modes act with.
    pub backup: Option<Policy>,
    /// The network that acts on the estimate (the checkpoint's companion; None: `ipiv`).
    pub estimate: Option<Policy>,
    pub selection: SelectionConfig,
    /// The state estimator (with the noise model it assumes) the estimate modes act on; with
    /// one, every diagnostics message carries the estimate.
    pub filter: Option<KalmanFilter>,
    /// A reference controller that acts instead of the IPIV selection (`--controller lqr…`);
    /// the IPIV network still evaluates every step for the diagnostics.
    pub reference: Option<ReferenceController>,
    /// What acts, by name, for the diagnostics: ipiv, lqr, lqr+kf or lqr+ekf.
    pub controller: String,
    /// Matched readers to wait for on `/cartpole/command` and on `/ipiv/diagnostics` before
    /// the first decision.
    pub command_readers: usize,
    pub diagnostics_readers: usize,
}

/// What the policy's ROS parameters set: the selection, and what its filter is told about the
/// noise (None: the node runs no filter — only a [`PolicyConfig`] built without one; the
/// command line always gives it one).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    pub selection: SelectionConfig,
    pub kf_sigma: Option<KfSigma>,
}

/// Applies one parameter change to `cur`, or says why it is refused.
pub fn set_parameter(
    cur: &Settings,
    has_backup: bool,
    name: &str,
    value: &ParameterValue,
) -> std::result::Result<Settings, String> {
    let sel = &cur.selection;
    let selection = match (name, value) {
        ("mode", ParameterValue::String(m)) => {
            let mode = m.parse::<Mode>().map_err(|e| e.to_string())?;
            if mode.needs_backup() && !has_backup {
                return Err(format!(
                    "mode {mode} needs the vanilla backup network, which this node was not given"
                ));
            }
            if mode.needs_estimate() && cur.kf_sigma.is_none() {
                return Err(format!(
                    "mode {mode} acts on a state estimate, but this node runs no Kalman filter (start it with --kf-sigma)"
                ));
            }
            SelectionConfig { mode, ..*sel }
        }
        ("ais", ParameterValue::Double(a)) => SelectionConfig { ais: *a, ..*sel },
        ("ais", ParameterValue::Integer(a)) => SelectionConfig {
            ais: *a as f64,
            ..*sel
        },
        ("kf_sigma", ParameterValue::Double(_) | ParameterValue::Integer(_) | ParameterValue::String(_)) => {
            let told = match value {
                ParameterValue::Double(d) => KfSigma::Told(*d),
                ParameterValue::Integer(i) => KfSigma::Told(*i as f64),
                ParameterValue::String(a) if a == "auto" => KfSigma::Auto,
                other => {
                    return Err(format!(
                        "kf_sigma cannot take {other:?} (auto, or a double σ ≥ 0)"
                    ))
                }
            };
            if cur.kf_sigma.is_none() {
                return Err(
                    "kf_sigma: this node runs no Kalman filter (start it with --kf-sigma)".into(),
                );
            }
            if let KfSigma::Told(s) = told {
                if !(0.0..=crate::ros::noise_node::MAX_SIGMA).contains(&s) {
                    return Err(format!(
                        "kf_sigma = {s} is out of range [0, {}]",
                        crate::ros::noise_node::MAX_SIGMA
                    ));
                }
            }
            return Ok(Settings {
                kf_sigma: Some(told),
                ..*cur
            });
        }
        ("mode" | "ais" | "kf_sigma", other) => {
            return Err(format!(
            "parameter {name} cannot take {other:?} (mode: string, ais: double, kf_sigma: auto or a double)"
        ))
        }
        _ => {
            return Err(format!(
                "unknown parameter {name:?} (this node has mode, ais and kf_sigma)"
            ))
        }
    };
    selection.validate().map_err(|e| e.to_string())?;
    Ok(Settings { selection, ..*cur })
}

/// `filter` told `sigma` instead (same process model; a told σ keeps the kind and warm-up).
fn retuned(filter: &KalmanFilter, sigma: KfSigma) -> Result<KalmanFilter> {
    let n = filter.noise();
    sigma.filter(filter.model(), n.kind(), n.warmup())
}

/// What `filter` is told about the noise.
fn told(filter: &KalmanFilter) -> KfSigma {
    if filter.is_adaptive() {
        KfSigma::Auto
    } else {
        KfSigma::Told(filter.noise().sigma())
    }
}

/// Runs the policy node until a stop is requested.
pub fn run(cfg: &PolicyConfig) -> Result<()> {
    let mut stop_rx = runtime::stop_signal()?;
    // The controller for some settings: the selection, and the filters (the IPIV controller's
    // and the reference controller's) retuned to the σ they assume.
    let controller_for = |s: Settings| -> Result<(PiController, Option<ReferenceController>)> {
        let sigma = s.kf_sigma.unwrap_or(KfSigma::Told(0.0));
        let filter = cfg.filter.as_ref().map(|f| retuned(f, sigma)).transpose()?;
        let reference = match &cfg.reference {
            Some(r) => Some(match r.filter() {
                Some(f) => ReferenceController::new(Some(retuned(f, sigma)?)),
                None => r.clone(),
            }),
            None => None,
        };
        let pi = PiController::new(cfg.ipiv.clone(), cfg.backup.clone(), s.selection, filter)?
            .with_estimate_net(cfg.estimate.clone());
        Ok((pi, reference))
    };
    let initial = Settings {
        selection: cfg.selection,
        kf_sigma: cfg.filter.as_ref().map(told),
    };
    let (controller, reference) = controller_for(initial)?;
    let ctx = cfg.dds.context()?;
    let has_backup = cfg.backup.is_some();
    let shared = Arc::new(Mutex::new(initial));
    let (validate, apply) = (shared.clone(), shared.clone());
    let mut options = NodeOptions::new()
        .declare_parameter(
            "mode",
            ParameterValue::String(cfg.selection.mode.name().into()),
        )
        .declare_parameter("ais", ParameterValue::Double(cfg.selection.ais));
    match initial.kf_sigma {
        Some(KfSigma::Told(s)) => {
            options = options.declare_parameter("kf_sigma", ParameterValue::Double(s));
        }
        Some(KfSigma::Auto) => {
            options = options.declare_parameter("kf_sigma", ParameterValue::String("auto".into()));
        }
        None => {}
    }
    let options = options
        .allow_undeclared_parameters(true)
        .parameter_validator(Box::new(move |name, value| {
            let current = *validate.lock().map_err(|_| "poisoned".to_string())?;
            set_parameter(&current, has_backup, name, value)
                .map(|_| ())
                .inspect_err(|why| tracing::warn!("rejected parameter change: {why}"))
        }))
        .parameter_set_action(Box::new(move |name, value| {
            let mut s = apply.lock().map_err(|_| "poisoned".to_string())?;
            *s = set_parameter(&s, has_backup, name, value)?;
            tracing::info!(
                "selection now mode {} ais {}, filter σ {}",
                s.selection.mode,
                s.selection.ais,
                s.kf_sigma.map_or("none".into(), |k| k.to_string())
            );
            Ok(())
        }));
    let mut node = node(&ctx, "policy", options)?;
    let command_pub = runtime::publisher::<Command>(&ctx, &mut node, topics::COMMAND)?;
    let diag_pub = runtime::publisher::<Diagnostics>(&ctx, &mut node, topics::DIAGNOSTICS)?;
    let obs_sub = runtime::subscription::<CartPoleState>(&ctx, &mut node, topics::OBSERVATION)?;
    runtime::spawn_spinner(&mut node)?;
    if !runtime::wait_for_readers(
        &node,
        &command_pub,
        topics::COMMAND.name,
        cfg.command_readers,
        &mut stop_rx,
    ) || !runtime::wait_for_readers(
        &node,
        &diag_pub,
        topics::DIAGNOSTICS.name,
        cfg.diagnostics_readers,
        &mut stop_rx,
    ) {
        return Ok(());
    }

    let mut settings = initial;
    let mut core = PolicyCore::new(controller, reference);
    let mut last_command: Option<Command> = None;
    let mut observations = pin!(runtime::samples_until_stopped(
        &obs_sub,
        topics::OBSERVATION.name,
        stop_rx
    ));
    futures::executor::block_on(async {
        while let Some(obs) = observations.next().await {
            let wanted = shared.lock().map(|s| *s).unwrap_or(settings);
            if wanted != settings {
                match controller_for(wanted) {
                    Ok((c, r)) => {
                        core.replace(c, r);
                        settings = wanted;
                    }
                    Err(e) => tracing::error!("keeping the old settings: {e}"),
                }
            }
            if let Err(e) = obs.state() {
                tracing::warn!("acting on a bad observation, non-finite parts read as 0: {e}");
            }
            let input = [obs.x, obs.x_dot, obs.theta, obs.theta_dot].map(|v| v as f32);
            let ended = obs.terminated || obs.truncated;
            let (decision, invalid) = match core.observe(obs.episode, obs.step, ended, &input) {
                Ok(Outcome::Decided {
                    decision,
                    invalid_input,
                }) => (decision, invalid_input),
                Ok(Outcome::Repeat { decision, .. }) => {
                    // The same observation again: the same command (as first sent).
                    let cmd = match last_command
                        .as_ref()
                        .filter(|c| (c.episode, c.step) == (obs.episode, obs.step))
                    {
                        Some(c) => c.clone(),
                        None => Command::new(
                            runtime::header(&node, "cartpole"),
                            obs.episode,
                            obs.step,
                            decision.action,
                        ),
                    };
                    if let Err(e) = command_pub.publish(cmd) {
                        tracing::error!("publishing {}: {e:?}", topics::COMMAND.name);
                    }
                    continue;
                }
                Ok(Outcome::Ended) => continue, // the episode ended: nothing to decide
                Ok(Outcome::Stale) => {
                    if core.stale() == 1 {
                        tracing::warn!(
                            "dropped observation for episode {} step {}: older than episode {:?} already decided (logged once)",
                            obs.episode,
                            obs.step,
                            core.newest()
                        );
                    }
                    continue;
                }
                Ok(Outcome::OutOfRange) => {
                    tracing::warn!(
                        "dropped observation: CartPoleState.step: {} at episode {} (CartPole-v1 episodes end by step {})",
                        obs.step,
                        obs.episode,
                        crate::env::MAX_EPISODE_STEPS
                    );
                    continue;
                }
                Err(e) => {
                    tracing::error!(
                        "no decision for episode {} step {}: {e}",
                        obs.episode,
                        obs.step
                    );
                    continue;
                }
            };
            let header = runtime::header(&node, "cartpole");
            let cmd = Command::new(header.clone(), obs.episode, obs.step, decision.action);
            if let Err(e) = command_pub.publish(cmd.clone()) {
                tracing::error!("publishing {}: {e:?}", topics::COMMAND.name);
            }
            let diag = Diagnostics::from_decision(
                header,
                obs.episode,
                obs.step,
                &decision,
                invalid,
                &settings.selection,
                &cfg.controller,
            );
            if let Err(e) = diag_pub.publish(diag) {
                tracing::error!("publishing {}: {e:?}", topics::DIAGNOSTICS.name);
            }
            last_command = Some(cmd);
        }
    });
    if core.stale() > 0 {
        tracing::info!("dropped {} stale observation(s) in all", core.stale());
    }
    // Let reliable delivery of the last samples finish before the participant goes away.
    std::thread::sleep(std::time::Duration::from_millis(100));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `ros2 param set /ipiv/policy kf_sigma S` rebuilds the filter through `retuned`: the new
    /// σ, the same kind, warm-up and process model — and the estimate follows the new σ (a
    /// filter told σ = 0 returns the observation; one told 0.3 smooths it).
    #[test]
    fn a_retuned_filter_assumes_the_new_sigma_and_keeps_the_rest() {
        use crate::control::Model;
        use crate::noise::NoiseKind;
        use crate::noise::NoiseModel;
        let f = KalmanFilter::new(
            Model::Linear,
            NoiseModel::new(NoiseKind::Gaussian, 0.05, 7).unwrap(),
        );
        let r = retuned(&f, KfSigma::Told(0.3)).unwrap();
        let n = r.noise();
        assert_eq!(
            (n.kind(), n.warmup(), r.model()),
            (NoiseKind::Gaussian, 7, Model::Linear)
        );
        assert_eq!(n.sigma(), 0.3);
        assert!(
            retuned(&f, KfSigma::Told(-1.0)).is_err(),
            "a negative σ is refused"
        );
        let auto = retuned(&f, KfSigma::Auto).unwrap();
        assert!(auto.is_adaptive() && auto.model() == Model::Linear);
        assert_eq!(told(&auto), KfSigma::Auto);
        assert_eq!(told(&r), KfSigma::Told(0.3));
        let estimate = |mut k: KalmanFilter| {
            k.observe(10, &[0.0; 4]);
            k.applied(0.0);
            k.observe(11, &[0.2, 0.0, 0.0, 0.0]).state[0]
        };
        let (told_zero, told_03) = (
            estimate(retuned(&f, KfSigma::Told(0.0)).unwrap()),
            estimate(r),
        );
        assert!((told_zero - f64::from(0.2f32)).abs() < 1e-9, "{told_zero}");
        assert!(
            told_03 < 0.15,
            "σ = 0.3 should distrust the jump: {told_03}"
        );
    }

    #[test]
    fn parameters_are_checked_and_named() {
        let plain = Settings {
            selection: SelectionConfig::thesis(Mode::None, 5.0),
            kf_sigma: None,
        };
        let filtered = Settings {
            kf_sigma: Some(KfSigma::Told(0.2)),
            ..plain
        };
        let set = |s: &Settings, backup: bool, name: &str, v: ParameterValue| {
            set_parameter(s, backup, name, &v)
        };
        let r = set(
            &plain,
            true,
            "mode",
            ParameterValue::String("rolling".into()),
        );
        assert_eq!(r.unwrap().selection.mode, Mode::Rolling);
        let r = set(
            &filtered,
            false,
            "mode",
            ParameterValue::String("estimate".into()),
        );
        assert_eq!(r.unwrap().selection.mode, Mode::Estimate);
        let r = set(&plain, false, "ais", ParameterValue::Double(2.5));
        assert_eq!(r.unwrap().selection.ais, 2.5);
        let r = set(&filtered, false, "kf_sigma", ParameterValue::Double(0.4));
        assert_eq!(r.unwrap().kf_sigma, Some(KfSigma::Told(0.4)));
        let r = set(&filtered, false, "kf_sigma", ParameterValue::Integer(1));
        assert_eq!(r.unwrap().kf_sigma, Some(KfSigma::Told(1.0)));
        let r = set(
            &filtered,
            false,
            "kf_sigma",
            ParameterValue::String("auto".into()),
        );
        assert_eq!(r.unwrap().kf_sigma, Some(KfSigma::Auto));
        for (s, backup, name, v, says) in [
            (
                plain,
                false,
                "mode",
                ParameterValue::String("backup".into()),
                "needs the vanilla",
            ),
            (
                plain,
                true,
                "mode",
                ParameterValue::String("argmax".into()),
                "argmax",
            ),
            (plain, true, "ais", ParameterValue::Double(-1.0), "ais"),
            (
                plain,
                true,
                "ais",
                ParameterValue::Double(f64::INFINITY),
                "ais",
            ),
            (
                plain,
                true,
                "mode",
                ParameterValue::Integer(1),
                "cannot take",
            ),
            (
                plain,
                true,
                "sigma",
                ParameterValue::Double(0.1),
                "unknown parameter",
            ),
            (
                plain,
                true,
                "mode",
                ParameterValue::String("estimate".into()),
                "runs no Kalman filter",
            ),
            (
                plain,
                true,
                "kf_sigma",
                ParameterValue::Double(0.1),
                "runs no Kalman filter",
            ),
            (
                filtered,
                true,
                "kf_sigma",
                ParameterValue::Double(-0.1),
                "out of range",
            ),
            (
                filtered,
                true,
                "kf_sigma",
                ParameterValue::Double(f64::NAN),
                "out of range",
            ),
            (
                filtered,
                true,
                "kf_sigma",
                ParameterValue::String("x".into()),
                "cannot take",
            ),
            (
                filtered,
                true,
                "kf_sigma",
                ParameterValue::Boolean(true),
                "cannot take",
            ),
        ] {
            let e = set(&s, backup, name, v).unwrap_err();
            assert!(e.contains(says), "{name}: {e}");
        }
    }
}
