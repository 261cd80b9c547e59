//! The model-based detection reference: a Kalman filter that assumes clean sensors, whose
//! normalized innovation squared (NIS, νᵀ S⁻¹ ν) tests every observation against the one-step
//! prediction of CartPole's known dynamics from the previous observation and the force applied.
//! With exact sensors the filter's estimate is the observation itself, so the innovation is the
//! prediction error and S its (diagonal) process variance. Thresholded at the same false-alarm
//! rate as the IPIV detector, it is the ceiling of detection when the physics is known.

use crate::env::Physics;

/// Per-step variance of the one-step prediction from an f32-rounded observation: the rounding
/// (~1e-7 relative), amplified over one step; the scale only normalises the dimensions, the
/// threshold is calibrated on clean rollouts.
const PREDICTION_VARIANCE: [f64; 4] = [1e-12, 1e-10, 1e-12, 1e-10];

/// The NIS of consecutive observations; [`NisMonitor::reset`] at every episode start.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NisMonitor {
    previous: Option<[f64; 4]>,
    force: f64,
}

impl NisMonitor {
    pub fn new() -> Self {
        Self::default()
    }

    /// Records the force applied after the latest observation.
    pub fn applied(&mut self, force: f64) {
        self.force = force;
    }

    /// Takes the next observation; its NIS, or None on the episode's first observation and
    /// when this or the previous one has a non-finite component (nothing to test).
    pub fn observe(&mut self, z: &[f32; 4]) -> Option<f64> {
        let z = z.map(f64::from);
        let finite = z.iter().all(|v| v.is_finite());
        let nis = match (self.previous, finite) {
            (Some(prev), true) => {
                let predicted = Physics::step(prev, self.force);
                Some(
                    (0..4)
                        .map(|i| (z[i] - predicted[i]).powi(2) / PREDICTION_VARIANCE[i])
                        .sum(),
                )
            }
            _ => None,
        };
        self.previous = finite.then_some(z);
        nis
    }

    /// Forgets the episode.
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_observations_have_a_small_nis_and_a_perturbed_one_a_large_nis() {
        let mut m = NisMonitor::new();
        let mut s = [0.01, -0.02, 0.03, 0.01];
        assert_eq!(m.observe(&s.map(|v| v as f32)), None);
        let mut clean = Vec::new();
        for k in 0..50 {
            let f = Physics::force(k % 2);
            m.applied(f);
            s = Physics::step(s, f);
            clean.push(m.observe(&s.map(|v| v as f32)).unwrap());
        }
        let worst = clean.iter().cloned().fold(0.0, f64::max);
        let f = Physics::force(0);
        m.applied(f);
        s = Physics::step(s, f);
        let mut z = s.map(|v| v as f32);
        z[1] += 0.05; // a 0.05 m/s sensor error
        let noisy = m.observe(&z).unwrap();
        assert!(
            noisy > 1e3 * worst.max(1e-3),
            "clean ≤ {worst}, noisy {noisy}"
        );
        assert_eq!(m.observe(&[f32::NAN, 0.0, 0.0, 0.0]), None);
        assert_eq!(m.observe(&z), None, "no finite previous observation");
    }
}
