//! `ipiv tune-filter`: the told-nothing filter's adaptation constants scored on the tuning
//! seeds — the shipped ones, and each constant varied alone around them — by the LQR acting on
//! the filter's estimate (`lqr+ekf-auto`: the filter's quality, no network) in every scenario
//! of the scenario table. The table a choice of constants rests on.

use std::fmt::Write as _;
use std::ops::Range;

use crate::control::kalman::Adaptation;
use crate::control::{KalmanFilter, Model, ReferenceController};
use crate::env::noise::{NoiseKind, NoiseModel};
use crate::error::Result;
use crate::experiments::eval::{run_episode_in, Conditions};
use crate::experiments::scenarios::SCENARIOS;

/// One configuration tried: a label and its constants.
pub type Candidate = (String, Adaptation);

/// The shipped constants, then each varied alone over a few values.
pub fn candidates() -> Vec<Candidate> {
    let s = Adaptation::SHIPPED;
    let mut out = vec![("shipped".to_string(), s)];
    for window in [15, 20, 50] {
        out.push((format!("window {window}"), Adaptation { window, ..s }));
    }
    for fading_correlation in [0.5, 0.6, 0.8, 0.9, f64::INFINITY] {
        let label = if fading_correlation.is_finite() {
            format!("fading above {fading_correlation}")
        } else {
            "no fading".to_string()
        };
        out.push((
            label,
            Adaptation {
                fading_correlation,
                ..s
            },
        ));
    }
    for min_white_share in [0.0, 0.25, 0.5, 0.9] {
        out.push((
            format!("white share ≥ {min_white_share}"),
            Adaptation {
                min_white_share,
                ..s
            },
        ));
    }
    for gate in [3.0, 4.0, 6.0, f64::INFINITY] {
        let label = if gate.is_finite() {
            format!("gate {gate} σ")
        } else {
            "no gate".to_string()
        };
        out.push((label, Adaptation { gate, ..s }));
    }
    for param_prior_share in [0.1, 0.25, 1.0] {
        out.push((
            format!("coefficients' prior ±{param_prior_share}"),
            Adaptation {
                param_prior_share,
                ..s
            },
        ));
    }
    for param_drift in [0.0, 3e-4, 3e-3, 1e-2] {
        out.push((
            format!("coefficients' drift {param_drift}/step"),
            Adaptation { param_drift, ..s },
        ));
    }
    out.push((
        "no relearning on a noise change".to_string(),
        Adaptation {
            relearn_on_change: false,
            ..s
        },
    ));
    for first_reading_variance in [0.0, 0.01, 0.03, 0.1, 1.0, 3.0] {
        out.push((
            format!("first-reading variance {first_reading_variance}"),
            Adaptation {
                first_reading_variance,
                ..s
            },
        ));
    }
    out
}

/// The σ of the columns with noise from the first reading (no warm-up).
pub const NO_WARMUP_SIGMAS: [f64; 4] = [0.0, 0.2, 0.3, 0.5];

/// The table's columns: every scenario of [`SCENARIOS`] (after the thesis's warm-up), then
/// uniform noise from the first reading at [`NO_WARMUP_SIGMAS`].
pub fn columns() -> Result<Vec<(String, Conditions)>> {
    let mut out = Vec::new();
    for sc in SCENARIOS {
        out.push((sc.name.to_string(), sc.conditions()?));
    }
    for sigma in NO_WARMUP_SIGMAS {
        out.push((
            format!("uniform σ={sigma}, no warm-up"),
            Conditions::from(NoiseModel::new(NoiseKind::Uniform, sigma, 0)?),
        ));
    }
    Ok(out)
}

/// Mean returns of the LQR on the told-nothing filter with process model `model` and
/// `constants`, per column of [`columns`], over `seeds`.
pub fn score(model: Model, constants: Adaptation, seeds: Range<u64>) -> Result<Vec<f64>> {
    let n = seeds.end.saturating_sub(seeds.start).max(1) as f64;
    columns()?
        .iter()
        .map(|(_, conditions)| {
            let mut actor = ReferenceController::new(Some(
                KalmanFilter::adaptive(model).with_adaptation(constants),
            ));
            let mut sum = 0.0;
            for seed in seeds.clone() {
                sum += run_episode_in(&mut actor, conditions, seed, None)?.ret;
            }
            Ok(sum / n)
        })
        .collect()
}

/// The table: a row per candidate, a column per [`columns`] entry, then the mean and the worst
/// of the scenario columns (after the warm-up) and of those without a warm-up.
pub fn table(
    model: Model,
    candidates: &[Candidate],
    seeds: Range<u64>,
    on_row: &mut dyn FnMut(),
) -> Result<String> {
    let cols = columns()?;
    let mut s = String::from("| constants |");
    for (name, _) in &cols {
        let _ = write!(s, " {name} |");
    }
    s.push_str(
        " mean (warm-up) | worst (warm-up) | mean (no warm-up) | worst (no warm-up) |\n|---|",
    );
    s.push_str(&"---|".repeat(cols.len() + 4));
    s.push('\n');
    let summary = |v: &[f64]| {
        (
            v.iter().sum::<f64>() / v.len().max(1) as f64,
            v.iter().copied().fold(f64::INFINITY, f64::min),
        )
    };
    for (label, c) in candidates {
        let r = score(model, *c, seeds.clone())?;
        let (warm, cold) = r.split_at(SCENARIOS.len());
        let _ = write!(s, "| {label} |");
        for v in &r {
            let _ = write!(s, " {v:.1} |");
        }
        let ((mw, ww), (mc, wc)) = (summary(warm), summary(cold));
        let _ = writeln!(s, " {mw:.1} | {ww:.1} | {mc:.1} | {wc:.1} |");
        on_row();
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::protocol::{self, Method, Models, ProtocolConfig};

    #[test]
    fn told_the_physics_the_shipped_constants_score_what_the_protocol_scores() {
        let seeds = crate::seed_register::FILTER_TUNING.first(3);
        let ours = score(Model::Nonlinear, Adaptation::SHIPPED, seeds.clone()).unwrap();
        for (sc, mine) in SCENARIOS.iter().zip(&ours) {
            let conditions = sc.conditions().unwrap();
            let cfg = ProtocolConfig {
                methods: vec![Method::LqrEkfPhysicsAuto],
                sigmas: vec![sc.sigma],
                seeds: 3,
                seed_base: seeds.start,
                noise: NoiseKind::Uniform,
                warmup: conditions.noise.warmup(),
                baseline: 0.0,
                selection: crate::agent::selection::SelectionConfig::thesis(
                    crate::agent::selection::Mode::None,
                    1.0,
                )
                .unwrap(),
                filter: Model::Nonlinear,
                fault: conditions.fault,
                physics: conditions.physics,
                nis_threshold: None,
            };
            let models = Models {
                vanilla: None,
                sa_dqn: None,
                ipiv: None,
                ipiv_estimate: None,
            };
            let r = protocol::run(&cfg, &models, &mut || {}).unwrap();
            let mean = protocol::returns(&r, Method::LqrEkfPhysicsAuto, sc.sigma).mean;
            assert_eq!(mean, *mine, "{}", sc.name);
        }
    }

    /// The white-share floor earns its keep on the tuning seeds: without it the stuck sensor
    /// and the shorter pole lose more (474.6 against 463.6 and 500.0 against 416.3, 100
    /// episodes each; `ipiv tune-filter`).
    #[test]
    fn without_the_white_share_floor_the_stuck_sensor_and_the_shorter_pole_lose_more() {
        let seeds = crate::seed_register::FILTER_TUNING.first(100);
        let column = |name: &str| {
            SCENARIOS
                .iter()
                .position(|s| s.name.starts_with(name))
                .unwrap()
        };
        let shipped = score(Model::Nonlinear, Adaptation::SHIPPED, seeds.clone()).unwrap();
        let floorless = score(
            Model::Nonlinear,
            Adaptation {
                min_white_share: 0.0,
                ..Adaptation::SHIPPED
            },
            seeds,
        )
        .unwrap();
        for name in ["stuck", "pole −30"] {
            let k = column(name);
            assert!(
                shipped[k] > floorless[k],
                "{name}: {} with the floor, {} without",
                shipped[k],
                floorless[k]
            );
        }
    }

    #[test]
    fn other_constants_change_the_filter() {
        // no gate and no fading: a spike or a wrong model is taken at its word
        let seeds = crate::seed_register::FILTER_TUNING.first(5);
        let loose = Adaptation {
            gate: f64::INFINITY,
            fading_correlation: f64::INFINITY,
            ..Adaptation::SHIPPED
        };
        assert_ne!(
            score(Model::Nonlinear, loose, seeds.clone()).unwrap(),
            score(Model::Nonlinear, Adaptation::SHIPPED, seeds).unwrap()
        );
        assert!(candidates().len() > 10);
        assert_eq!(candidates()[0].1, Adaptation::SHIPPED);
    }
}
