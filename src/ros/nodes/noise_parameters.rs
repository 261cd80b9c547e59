//! The noise injector's ROS parameters — `sigma`, `model`, `warmup`, `fault` and, when it
//! attacks, `attack_epsilon` — what they set and how each change is checked (an out-of-range
//! value, a wrong type or an unknown name is refused with the reason).

use std::sync::{Arc, Mutex};

use ros2_client::{Node, ParameterValue};

use crate::error::Result;
use crate::ros::framework::parameter_services::{self, ParameterServices, Range, Refusal, Spec};

use crate::env::fault::Fault;
use crate::env::noise::{NoiseKind, NoiseModel};

use crate::agent::attack::MAX_EPSILON;
use crate::env::noise::MAX_SIGMA;

/// What the noise injector's ROS parameters set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Injection {
    pub model: NoiseModel,
    pub fault: Fault,
    /// The attack's box, in clean-state standard deviations (None: it makes no attack).
    pub epsilon: Option<f64>,
}

/// Applies one parameter change, or says why it is refused.
pub fn set_parameter(
    cur: &Injection,
    name: &str,
    value: &ParameterValue,
) -> std::result::Result<Injection, Refusal> {
    match (name, value) {
        ("fault", ParameterValue::String(spec)) => {
            let fault = spec.parse::<Fault>()?;
            Ok(Injection { fault, ..*cur })
        }
        ("fault", other) => Err(Refusal::WrongType {
            name: name.into(),
            given: format!("{other:?}"),
            expected: "a string KIND[:KEY=VALUE,…], e.g. bursts:on=50,off=150".into(),
        }),
        ("attack_epsilon", v) => {
            let e = match v {
                ParameterValue::Double(e) => *e,
                // `ros2 param set … attack_epsilon 0` sends an integer
                ParameterValue::Integer(e) => *e as f64,
                other => {
                    return Err(Refusal::WrongType {
                        name: name.into(),
                        given: format!("{other:?}"),
                        expected: "a double (clean-state standard deviations)".into(),
                    })
                }
            };
            if cur.epsilon.is_none() {
                return Err(Refusal::Invalid(
                    "this injector makes no attack (`ipiv run --attack SPEC` starts one)".into(),
                ));
            }
            if !(e.is_finite() && (0.0..=MAX_EPSILON).contains(&e)) {
                return Err(Refusal::OutOfRange {
                    name: name.into(),
                    value: crate::error::shown(e),
                    range: format!("[0, {MAX_EPSILON}] clean-state standard deviations"),
                });
            }
            Ok(Injection {
                epsilon: Some(e),
                ..*cur
            })
        }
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
) -> std::result::Result<NoiseModel, Refusal> {
    let rebuild = |kind: NoiseKind, sigma: f64, warmup: u32| {
        (NoiseModel::new(kind, sigma, warmup))
            .and_then(|m| m.with_baseline(model.baseline()))
            .map_err(Refusal::from)
    };
    match (name, value) {
        ("sigma", ParameterValue::Double(s)) => {
            if let Some(why) = crate::env::noise::sigma_refusal("sigma", *s) {
                return Err(Refusal::Invalid(why));
            }
            rebuild(model.kind(), *s, model.warmup())
        }
        ("sigma", ParameterValue::Integer(s)) => set_noise(
            model,
            name,
            &ParameterValue::Double(*s as f64), // `ros2 param set … sigma 0` sends an integer
        ),
        ("model", ParameterValue::String(k)) => {
            let kind = k.parse::<NoiseKind>()?;
            rebuild(kind, model.sigma(), model.warmup())
        }
        ("warmup", ParameterValue::Integer(w)) => {
            let w = u32::try_from(*w).map_err(|_| Refusal::OutOfRange {
                name: "warmup".into(),
                value: w.to_string(),
                range: "≥ 0".into(),
            })?;
            rebuild(model.kind(), model.sigma(), w)
        }
        ("baseline_sigma", ParameterValue::Double(b)) => {
            if let Some(why) = crate::env::noise::sigma_refusal("baseline_sigma", *b) {
                return Err(Refusal::Invalid(why));
            }
            model.with_baseline(*b).map_err(Refusal::from)
        }
        ("baseline_sigma", ParameterValue::Integer(b)) => {
            set_noise(model, name, &ParameterValue::Double(*b as f64))
        }
        ("sigma" | "model" | "warmup" | "baseline_sigma", other) => Err(Refusal::WrongType {
            name: name.into(),
            given: format!("{other:?}"),
            expected: "sigma: double, model: string, warmup: integer, baseline_sigma: double"
                .into(),
        }),
        _ => Err(Refusal::Unknown {
            name: name.into(),
            known: "sigma, model, warmup, baseline_sigma, fault and (attacking) attack_epsilon"
                .into(),
        }),
    }
}

/// The injector's parameters, with their descriptors, served on `node`: every change checked
/// by its descriptor and [`set_parameter`] and applied to `shared` (the node picks it up at its
/// next state).
pub fn serve(node: &mut Node, shared: &Arc<Mutex<Injection>>) -> Result<ParameterServices> {
    let initial = shared
        .lock()
        .map(|s| *s)
        .unwrap_or_else(|p| *p.into_inner());
    let mut specs = vec![
        Spec::new(
            "sigma",
            ParameterValue::Double(initial.model.sigma()),
            "Noise scale σ (raw state units) of the white noise after the warm-up",
        )
        .range(Range::Float {
            from: 0.0,
            to: MAX_SIGMA,
        }),
        Spec::new(
            "model",
            ParameterValue::String(initial.model.kind().name().into()),
            "The white noise's distribution: s' ~ U(s − σ, s + σ) or N(s, σ²) per dimension",
        )
        .constraints("uniform or gaussian"),
        Spec::new(
            "warmup",
            ParameterValue::Integer(i64::from(initial.model.warmup())),
            "Noise-free observations at the start of each episode",
        )
        .range(Range::Integer {
            from: 0,
            to: i64::from(u32::MAX),
        }),
        Spec::new(
            "baseline_sigma",
            ParameterValue::Double(initial.model.baseline()),
            "The sensor's own noise σ₀, of the same distribution, on every reading the noise \
             event does not take (the warm-up, σ = 0; 0: an ideal sensor)",
        )
        .range(Range::Float {
            from: 0.0,
            to: MAX_SIGMA,
        }),
        Spec::new(
            "fault",
            ParameterValue::String(initial.fault.spec()),
            "A sensor fault besides the white noise, from the end of the warm-up",
        )
        .constraints(format!(
            "KIND[:KEY=VALUE,…] with KIND {} (the fault table in docs/RESULTS.md)",
            crate::env::fault::FaultKind::list()
        )),
    ];
    if let Some(e) = initial.epsilon {
        specs.push(
            Spec::new(
                "attack_epsilon",
                ParameterValue::Double(e),
                "The attack's ℓ∞ box, ε clean-state standard deviations each way, from the next step",
            )
            .range(Range::Float {
                from: 0.0,
                to: MAX_EPSILON,
            }),
        );
    }
    parameter_services::serve(
        node,
        specs,
        parameter_services::folding(shared.clone(), set_parameter, |m: &Injection| {
            tracing::info!(
                "noise now {} sigma {} warmup {} baseline {}, fault {}",
                m.model.kind(),
                m.model.sigma(),
                m.model.warmup(),
                m.model.baseline(),
                m.fault
            )
        }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameters_are_checked_and_named() {
        let m = Injection {
            model: NoiseModel::new(NoiseKind::Uniform, 0.1, 50).unwrap(),
            fault: Fault::none(),
            epsilon: None,
        };
        let attacking = Injection {
            epsilon: Some(0.1),
            ..m
        };
        let e = set_parameter(&attacking, "attack_epsilon", &ParameterValue::Double(0.5));
        assert_eq!(e.unwrap().epsilon, Some(0.5));
        let z = set_parameter(&attacking, "attack_epsilon", &ParameterValue::Integer(0));
        assert_eq!(z.unwrap().epsilon, Some(0.0));
        for (v, says) in [
            (ParameterValue::Double(-0.1), "out of range"),
            (ParameterValue::Double(f64::NAN), "out of range"),
            (ParameterValue::Double(10.5), "out of range"),
            (ParameterValue::String("x".into()), "cannot take"),
        ] {
            let e = set_parameter(&attacking, "attack_epsilon", &v).unwrap_err();
            assert!(e.to_string().contains(says), "{v:?}: {e}");
        }
        let none = set_parameter(&m, "attack_epsilon", &ParameterValue::Double(0.1));
        assert!(none.unwrap_err().to_string().contains("makes no attack"));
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
        // the sensor's own noise: set, kept through other changes, refused by name
        let b = set_parameter(&m, "baseline_sigma", &ParameterValue::Double(0.02)).unwrap();
        assert_eq!(b.model.baseline(), 0.02);
        let kept = set_parameter(&b, "sigma", &ParameterValue::Double(0.3)).unwrap();
        assert_eq!((kept.model.sigma(), kept.model.baseline()), (0.3, 0.02));
        for v in [-0.01, f64::NAN, f64::INFINITY] {
            let e = set_parameter(&m, "baseline_sigma", &ParameterValue::Double(v)).unwrap_err();
            assert!(e.to_string().contains("baseline_sigma"), "{v}: {e}");
        }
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
                ParameterValue::String("quantized:res=0".into()),
                "not a resolution",
            ),
            (
                "fault",
                ParameterValue::String("quantized:res=0.001+-1+0.001+0.001".into()),
                "not a resolution",
            ),
            (
                "fault",
                ParameterValue::String("late:steps=11".into()),
                "1 to 10",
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
            assert!(e.to_string().contains(says), "{name}: {e}");
        }
    }
}
