//! The policy node's ROS parameters — `mode`, `ais` and `kf_sigma` — what they set, how each
//! change is checked (a bad value or unknown name is refused with the reason), and how the
//! filter is retuned to a σ set at run time.

use std::sync::{Arc, Mutex};

use ros2_client::{Node, ParameterValue};

use crate::ros::framework::parameter_services::{self, ParameterServices, Refusal, Spec};

use crate::agent::selection::{Mode, SelectionConfig, SelectionParts};
use crate::control::{KalmanFilter, KfSigma};
use crate::error::Result;

/// What the policy's ROS parameters set: the selection, and what its filter is told about the
/// noise (None: the node runs no filter — only a [`crate::ros::nodes::policy_config::PolicyConfig`] built without one; the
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
) -> std::result::Result<Settings, Refusal> {
    let sel = cur.selection.parts();
    let selection = match (name, value) {
        ("mode", ParameterValue::String(m)) => {
            let mode = m.parse::<Mode>()?;
            if mode.needs_backup() && !has_backup {
                return Err(Refusal::Invalid(format!(
                    "mode {mode} needs the vanilla backup network, which this node was not given"
                )));
            }
            if mode.needs_estimate() && cur.kf_sigma.is_none() {
                return Err(Refusal::Invalid(format!(
                    "mode {mode} acts on a state estimate, but this node runs no Kalman filter (start it with --kf-sigma)"
                )));
            }
            SelectionParts { mode, ..sel }
        }
        ("ais", ParameterValue::Double(a)) => SelectionParts { ais: *a, ..sel },
        ("ais", ParameterValue::Integer(a)) => SelectionParts {
            ais: *a as f64,
            ..sel
        },
        (
            "kf_sigma",
            ParameterValue::Double(_) | ParameterValue::Integer(_) | ParameterValue::String(_),
        ) => {
            let told = match value {
                ParameterValue::Double(d) => KfSigma::Told(*d),
                ParameterValue::Integer(i) => KfSigma::Told(*i as f64),
                ParameterValue::String(a) if a == "auto" => KfSigma::Auto,
                other => {
                    return Err(Refusal::WrongType {
                        name: name.into(),
                        given: format!("{other:?}"),
                        expected: format!(
                            "auto, or a double σ in {}",
                            crate::env::noise::sigma_range()
                        ),
                    })
                }
            };
            if cur.kf_sigma.is_none() {
                return Err(Refusal::Invalid(
                    "kf_sigma: this node runs no Kalman filter (start it with --kf-sigma)".into(),
                ));
            }
            if let KfSigma::Told(s) = told {
                if let Some(why) = crate::env::noise::sigma_refusal("kf_sigma", s) {
                    return Err(Refusal::Invalid(why));
                }
            }
            return Ok(Settings {
                kf_sigma: Some(told),
                ..*cur
            });
        }
        ("mode" | "ais" | "kf_sigma", other) => {
            return Err(Refusal::WrongType {
                name: name.into(),
                given: format!("{other:?}"),
                expected: "mode: string, ais: double, kf_sigma: auto or a double".into(),
            })
        }
        _ => {
            return Err(Refusal::Unknown {
                name: name.into(),
                known: "mode, ais and kf_sigma".into(),
            })
        }
    };
    let selection = selection.build()?;
    Ok(Settings { selection, ..*cur })
}

/// `filter` told `sigma` instead (same process model; a told σ keeps the kind and warm-up).
pub fn retuned(filter: &KalmanFilter, sigma: KfSigma) -> Result<KalmanFilter> {
    let n = filter.noise();
    sigma.filter(filter.model(), n.kind(), n.warmup())
}

/// What `filter` is told about the noise.
pub fn told(filter: &KalmanFilter) -> KfSigma {
    if filter.is_adaptive() {
        KfSigma::Auto
    } else {
        KfSigma::Told(filter.noise().sigma())
    }
}

/// The policy's parameters, with their descriptors, served on `node`: every change checked by
/// its descriptor and [`set_parameter`] and applied to `shared` (the node picks it up at its
/// next step); `controller` is read-only.
pub fn serve(
    node: &mut Node,
    shared: &Arc<Mutex<Settings>>,
    has_backup: bool,
    controller: &str,
) -> Result<ParameterServices> {
    let initial = shared
        .lock()
        .map(|s| *s)
        .unwrap_or_else(|p| *p.into_inner());
    let modes: Vec<&str> = Mode::ALL.iter().map(|m| m.name()).collect();
    let mut specs = vec![
        Spec::new(
            "mode",
            ParameterValue::String(initial.selection.mode().name().into()),
            "The PI-triggered selection mode: what acts on a flagged step",
        )
        .constraints(format!(
            "one of {} (a backup mode needs the vanilla network, an estimate mode a Kalman filter)",
            modes.join(", ")
        )),
        Spec::new(
            "ais",
            ParameterValue::Double(initial.selection.ais()),
            "Acceptable interval size: the detector flags a step whose statistic exceeds it",
        )
        .constraints("finite and > 0 (raw Q units)"),
        Spec::new(
            "controller",
            ParameterValue::String(controller.into()),
            "What acts: IPIV-DQN, or a reference LQR (the intervals are still reported)",
        )
        .read_only(),
    ];
    if let Some(k) = initial.kf_sigma {
        let value = match k {
            KfSigma::Told(s) => ParameterValue::Double(s),
            KfSigma::Auto => ParameterValue::String("auto".into()),
        };
        specs.push(
            Spec::new(
                "kf_sigma",
                value,
                "The noise the policy's Kalman filter assumes: estimated from its innovations, or told",
            )
            .dynamic()
            .constraints(format!(
                "auto, or a double σ in {}",
                crate::env::noise::sigma_range()
            )),
        );
    }
    parameter_services::serve(
        node,
        specs,
        parameter_services::folding(
            shared.clone(),
            move |s: &Settings, name: &str, value: &ParameterValue| {
                set_parameter(s, has_backup, name, value)
            },
            |s: &Settings| {
                tracing::info!(
                    "selection now mode {} ais {}, filter σ {}",
                    s.selection.mode(),
                    s.selection.ais(),
                    s.kf_sigma.map_or("none".into(), |k| k.to_string())
                )
            },
        ),
    )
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
        use crate::env::noise::NoiseKind;
        use crate::env::noise::NoiseModel;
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
            selection: SelectionConfig::thesis(Mode::None, 5.0).unwrap(),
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
        assert_eq!(r.unwrap().selection.mode(), Mode::Rolling);
        let r = set(
            &filtered,
            false,
            "mode",
            ParameterValue::String("estimate".into()),
        );
        assert_eq!(r.unwrap().selection.mode(), Mode::Estimate);
        let r = set(&plain, false, "ais", ParameterValue::Double(2.5));
        assert_eq!(r.unwrap().selection.ais(), 2.5);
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
            assert!(e.to_string().contains(says), "{name}: {e}");
        }
    }
}
