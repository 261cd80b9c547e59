//! The LQR controller: the discrete algebraic Riccati equation solved by doubling on CartPole's
//! linearised dynamics ([`crate::env::Physics::linearised_upright`]); CartPole's action is the sign of the
//! LQR force (push right when u = −K s > 0), so any stabilising gain is bang-bang here.

use nalgebra::{Matrix4, RowVector4, Vector4};

use crate::error::{Error, Result};

/// State cost of the shipped gain: [x, ẋ, θ, θ̇]; the pole angle matters most.
pub const STATE_COST: [f64; 4] = [1.0, 1.0, 10.0, 1.0];
/// Force cost of the shipped gain.
pub const FORCE_COST: f64 = 0.1;

/// A state-feedback gain K (u = −K s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lqr {
    k: RowVector4<f64>,
}

impl Lqr {
    /// The gain for state cost diag(`q`) and force cost `r`.
    pub fn new(q: [f64; 4], r: f64) -> Result<Self> {
        Self::for_plant(&crate::env::Params::GYMNASIUM, q, r)
    }

    /// The shipped costs' gain designed on `params`' plant (the oracle: told the true plant).
    pub fn shipped_for(params: &crate::env::Params) -> Result<Self> {
        Self::for_plant(params, STATE_COST, FORCE_COST)
    }

    /// The gain for state cost diag(`q`) and force cost `r` on `params`' plant.
    pub fn for_plant(params: &crate::env::Params, q: [f64; 4], r: f64) -> Result<Self> {
        if !(r.is_finite() && r > 0.0) || q.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(Error::invalid(
                "lqr costs",
                format!("state cost {q:?} must be ≥ 0 and force cost {r} > 0, all finite"),
            ));
        }
        let (a, b) = params.linearised_upright();
        let a = Matrix4::from_fn(|i, j| a[i][j]);
        let b = Vector4::from(b);
        let q = Matrix4::from_diagonal(&Vector4::from(q));
        // The structured doubling algorithm (Chu et al. 2005): the plain Riccati recursion is
        // numerically unstable here (the controllability matrix has condition ~1e11).
        let (mut ak, mut g, mut h) = (a, b * b.transpose() / r, q);
        for _ in 0..100 {
            let w = (Matrix4::identity() + g * h)
                .try_inverse()
                .ok_or_else(|| Error::invalid("lqr costs", "singular doubling step"))?;
            let next_a = ak * w * ak;
            let next_g = g + ak * w * g * ak.transpose();
            let next_h = h + ak.transpose() * h * w * ak;
            let done = (next_h - h).abs().max() <= 1e-12 * next_h.abs().max();
            (ak, g, h) = (next_a, next_g, next_h);
            if done {
                let k = (b.transpose() * h * a) / (r + (b.transpose() * h * b)[0]);
                if k.iter().all(|v| v.is_finite()) {
                    return Ok(Self { k });
                }
                break;
            }
        }
        Err(Error::invalid(
            "lqr costs",
            "the Riccati equation did not converge",
        ))
    }

    /// The shipped gain ([`STATE_COST`], [`FORCE_COST`]).
    pub fn shipped() -> Self {
        // The costs are constants that converge (checked by a test), so this cannot fail.
        Self::new(STATE_COST, FORCE_COST).unwrap_or(Self {
            k: RowVector4::zeros(),
        })
    }

    /// K, the gain.
    pub fn gain(&self) -> [f64; 4] {
        [self.k[0], self.k[1], self.k[2], self.k[3]]
    }

    /// The LQR force u = −K s (N, unclipped).
    pub fn force(&self, s: &[f64; 4]) -> f64 {
        -(self.k * Vector4::from(*s))[0]
    }

    /// CartPole's action: 1 (push right) when the LQR force is positive, else 0.
    pub fn action(&self, s: &[f64; 4]) -> usize {
        usize::from(self.force(s) > 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Physics;

    #[test]
    fn the_gain_stabilises_the_linear_model() {
        let lqr = Lqr::shipped();
        assert_ne!(lqr.gain(), [0.0; 4]);
        let (a, b) = Physics::linearised_upright();
        let a = Matrix4::from_fn(|i, j| a[i][j]);
        let closed = a - Vector4::from(b) * lqr.k;
        let radius = closed
            .complex_eigenvalues()
            .iter()
            .map(|e| e.norm())
            .fold(0.0, f64::max);
        assert!(radius < 1.0, "spectral radius {radius}");
    }

    #[test]
    fn it_pushes_towards_the_falling_pole_and_balances_the_real_cart_pole() {
        let lqr = Lqr::shipped();
        assert_eq!(lqr.action(&[0.0, 0.0, 0.05, 0.0]), 1);
        assert_eq!(lqr.action(&[0.0, 0.0, -0.05, 0.0]), 0);
        // Bang-bang on the nonlinear dynamics, from a tilted start: 500 steps upright.
        let mut s = [0.03, -0.02, 0.04, 0.03];
        for t in 0..500 {
            s = Physics::step(s, Physics::force(lqr.action(&s)));
            assert!(!Physics::is_terminal(s), "fell at step {t}: {s:?}");
        }
    }

    #[test]
    fn bad_costs_are_refused_by_name() {
        for (q, r) in [
            ([1.0; 4], 0.0),
            ([1.0, f64::NAN, 1.0, 1.0], 1.0),
            ([-1.0; 4], 1.0),
        ] {
            let e = Lqr::new(q, r).unwrap_err().to_string();
            assert!(e.contains("lqr costs"), "{e}");
        }
    }
}
