//! A Kalman filter for CartPole's state from noisy observations, driven by the force actually
//! applied, with a measurement covariance matching the noise model. Two process models:
//! - [`Model::Linear`]: the textbook filter on the dynamics linearised at upright and
//!   discretised ([`Physics::linearised_upright`]) — what `lqr+kf`, the model-based ceiling,
//!   uses;
//! - [`Model::Nonlinear`]: an extended Kalman filter — the prediction is CartPole's own step
//!   ([`Physics::step`]), the covariance propagates through its Jacobian at the estimate.
//!
//! What it assumes to know: the cart-pole's physics (Gymnasium's constants), the force applied
//! after every observation (its own commands), and the observation noise model — its kind
//! (uniform U(−σ, σ): variance σ²/3; Gaussian: σ²), σ and the warm-up, during which the
//! observation is exact. Process noise covers the linearisation error only. A non-finite
//! observation component is not measured that step (the prediction stands in for it); an
//! estimate that turns non-finite is reset to the observation and the reset reported.

use nalgebra::{Matrix4, Vector4};

use crate::env::Physics;
use crate::noise::{NoiseKind, NoiseModel};

/// Process noise variances [x, ẋ, θ, θ̇] per step of the linear model: its linearisation error
/// at the angles CartPole allows (|θ| ≤ 0.21 rad), ~1e-4 m/s and rad/s on the velocities.
const LINEAR_PROCESS_VARIANCE: [f64; 4] = [1e-10, 1e-8, 1e-10, 1e-8];
/// Process noise variances of the nonlinear model, which is exact: what is left is rounding
/// (the f32 observations), amplified by the unstable pole.
const NONLINEAR_PROCESS_VARIANCE: [f64; 4] = [1e-14, 1e-12, 1e-14, 1e-12];
/// Measurement variance of an exact observation (the f32 rounding of the state).
const EXACT_VARIANCE: f64 = 1e-12;

/// The process model of a filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Model {
    /// Linearised at upright (the classic KF).
    Linear,
    /// CartPole's nonlinear step (an EKF).
    #[default]
    Nonlinear,
}

impl Model {
    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Linear => "linear",
            Self::Nonlinear => "nonlinear",
        }
    }
}

impl std::str::FromStr for Model {
    type Err = crate::error::Error;
    fn from_str(s: &str) -> crate::error::Result<Self> {
        match s {
            "linear" => Ok(Self::Linear),
            "nonlinear" => Ok(Self::Nonlinear),
            _ => Err(crate::error::Error::invalid(
                "filter model",
                format!("unknown filter model {s:?} (expected linear or nonlinear)"),
            )),
        }
    }
}

/// One step's estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The filtered state [x, ẋ, θ, θ̇].
    pub state: [f64; 4],
    /// The filter was (re)started from this observation: the episode's first step, or the
    /// estimate had turned non-finite.
    pub reset: bool,
}

/// The filter; one per controller, [`KalmanFilter::reset`] at every episode start.
#[derive(Debug, Clone)]
pub struct KalmanFilter {
    a: Matrix4<f64>,
    b: Vector4<f64>,
    q: Matrix4<f64>,
    model: Model,
    noise: NoiseModel,
    /// The estimate after the last observation, and its covariance.
    x: Option<(Vector4<f64>, Matrix4<f64>)>,
    /// The force applied since the last observation.
    force: f64,
    /// Resets after a non-finite estimate, over the filter's life.
    pub divergences: u64,
}

impl KalmanFilter {
    /// A filter with process model `model` for observations perturbed by `noise`.
    pub fn new(model: Model, noise: NoiseModel) -> Self {
        let (a, b) = Physics::linearised_upright();
        Self {
            a: Matrix4::from_fn(|i, j| a[i][j]),
            b: Vector4::from(b),
            q: Matrix4::from_diagonal(&Vector4::from(match model {
                Model::Linear => LINEAR_PROCESS_VARIANCE,
                Model::Nonlinear => NONLINEAR_PROCESS_VARIANCE,
            })),
            model,
            noise,
            x: None,
            force: 0.0,
            divergences: 0,
        }
    }

    /// The noise model it assumes.
    pub fn noise(&self) -> NoiseModel {
        self.noise
    }

    /// Its process model.
    pub fn model(&self) -> Model {
        self.model
    }

    /// The predicted state after `force` from `x`, and the Jacobian of that step.
    fn predict(&self, x: &Vector4<f64>, force: f64) -> (Vector4<f64>, Matrix4<f64>) {
        match self.model {
            Model::Linear => (self.a * x + self.b * force, self.a),
            Model::Nonlinear => {
                let s: [f64; 4] = (*x).into();
                let next = Vector4::from(Physics::step(s, force));
                // Central differences: the step is smooth and cheap.
                let h = 1e-6;
                let jac = Matrix4::from_fn(|i, j| {
                    let (mut plus, mut minus) = (s, s);
                    plus[j] += h;
                    minus[j] -= h;
                    (Physics::step(plus, force)[i] - Physics::step(minus, force)[i]) / (2.0 * h)
                });
                (next, jac)
            }
        }
    }

    /// Forgets the episode.
    pub fn reset(&mut self) {
        self.x = None;
        self.force = 0.0;
    }

    /// Records the force applied after the latest observation (±10 N).
    pub fn applied(&mut self, force: f64) {
        self.force = force;
    }

    /// The measurement variance of the observation at step `t`.
    fn variance(&self, t: u32) -> f64 {
        if !self.noise.is_noisy_step(t) {
            return EXACT_VARIANCE;
        }
        let s = self.noise.sigma();
        match self.noise.kind() {
            NoiseKind::Uniform => s * s / 3.0,
            NoiseKind::Gaussian => s * s,
        }
        .max(EXACT_VARIANCE)
    }

    /// Takes the observation of step `t` (after the force recorded by [`Self::applied`]) and
    /// returns the estimate of the true state.
    pub fn observe(&mut self, t: u32, z: &[f32; 4]) -> Estimate {
        let z = Vector4::from(z.map(f64::from));
        let r = self.variance(t);
        let start = |z: Vector4<f64>| {
            let z = z.map(|v| if v.is_finite() { v } else { 0.0 });
            (z, Matrix4::from_diagonal_element(r))
        };
        let exact = !self.noise.is_noisy_step(t) && z.iter().all(|v| v.is_finite());
        let (x, p) = match self.x {
            Some(xp) if !exact => xp,
            // The episode's first observation, or an exact one (warm-up, σ = 0): the estimate
            // is the observation itself.
            previous => {
                let (x, p) = start(z);
                self.x = Some((x, p));
                return Estimate {
                    state: x.into(),
                    reset: previous.is_none(),
                };
            }
        };
        // Predict with the force applied, then update on the finite components only.
        let (mut x, f) = self.predict(&x, self.force);
        let mut p = f * p * f.transpose() + self.q;
        for i in 0..4 {
            if !z[i].is_finite() {
                continue;
            }
            // Sequential scalar updates (H = e_iᵀ, diagonal R) — the same as one joint update.
            let s = p[(i, i)] + r;
            let k = p.column(i) / s;
            let dx = k * (z[i] - x[i]);
            let dp = k * p.row(i);
            x += dx;
            p -= dp;
        }
        if x.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite()) {
            self.x = Some((x, p));
            return Estimate {
                state: x.into(),
                reset: false,
            };
        }
        self.divergences += 1;
        let (x, p) = start(z);
        self.x = Some((x, p));
        Estimate {
            state: x.into(),
            reset: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Lqr;
    use crate::seeding::{stream, Stream};

    /// RMS error of the raw observation and of the estimate on θ over an LQR-driven episode.
    fn errors(model: Model, noise: NoiseModel, seed: u64) -> (f64, f64) {
        let mut kf = KalmanFilter::new(model, noise);
        let mut rng = stream(seed, Stream::Noise);
        let lqr = Lqr::shipped();
        let mut s = [0.02, 0.01, -0.03, 0.02];
        let (mut raw, mut est) = (0.0, 0.0);
        for t in 0..300 {
            let z = noise.apply(t, s, &mut rng).map(|v| v as f32);
            let e = kf.observe(t, &z);
            raw += (f64::from(z[2]) - s[2]).powi(2);
            est += (e.state[2] - s[2]).powi(2);
            let f = Physics::force(lqr.action(&e.state));
            kf.applied(f);
            s = Physics::step(s, f);
        }
        ((raw / 300.0).sqrt(), (est / 300.0).sqrt())
    }

    #[test]
    fn the_estimate_is_far_closer_to_the_truth_than_the_observation() {
        for kind in [NoiseKind::Uniform, NoiseKind::Gaussian] {
            let noise = NoiseModel::new(kind, 0.5, 50).unwrap();
            let (raw, linear) = errors(Model::Linear, noise, 3);
            assert!(
                raw > 0.2 && linear < raw / 8.0,
                "{kind:?}: raw {raw} estimate {linear}"
            );
            // With the exact dynamics it is better still, though not by much: the unstable
            // pole keeps an error of order sqrt(λ² − 1)·σ whatever the model.
            let (_, ekf) = errors(Model::Nonlinear, noise, 3);
            assert!(ekf < linear, "{kind:?}: linear {linear} nonlinear {ekf}");
        }
    }

    #[test]
    fn without_noise_the_estimate_is_the_observation() {
        let mut kf = KalmanFilter::new(Model::Linear, NoiseModel::none());
        let z = [0.1f32, -0.2, 0.03, 0.4];
        assert!(kf.observe(0, &z).reset);
        kf.applied(10.0);
        let z2 = [0.11f32, -0.1, 0.035, 0.3];
        let e = kf.observe(1, &z2);
        assert_eq!(e.state, z2.map(f64::from));
    }

    #[test]
    fn a_nan_component_is_predicted_and_a_diverged_filter_restarts() {
        let noise = NoiseModel::new(NoiseKind::Uniform, 0.3, 0).unwrap();
        let mut kf = KalmanFilter::new(Model::Nonlinear, noise);
        kf.observe(0, &[0.0, 0.0, 0.01, 0.0]);
        kf.applied(10.0);
        let e = kf.observe(1, &[0.0, f32::NAN, 0.01, 0.0]);
        assert!(!e.reset && e.state.iter().all(|v| v.is_finite()));
        assert!(
            e.state[1] > 0.0,
            "the push right shows in the predicted velocity"
        );
        kf.applied(f64::NAN);
        let e = kf.observe(2, &[0.0, 0.0, 0.02, 0.0]);
        assert!(e.reset && kf.divergences == 1);
        assert_eq!(e.state, [0.0, 0.0, f64::from(0.02f32), 0.0]);
    }
}
