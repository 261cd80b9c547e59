//! The cart-pole's dynamics identified from data, not copied from the simulator: a linear model
//! of its accelerations, `ẍ = a_x θ + b_x F` and `θ̈ = a_θ θ + b_θ F` (F: the commanded force),
//! integrated as the observations step (explicit Euler, τ = 0.02), fitted by least squares to
//! observed transitions. What it assumes is the structure (positions integrate velocities;
//! the pole's angle and the push drive the accelerations), not one constant of the plant.
//! The learned filter ([`crate::control::Model::Learned`]) starts from [`nominal`] and adapts
//! the four coefficients online.

use std::sync::OnceLock;

use crate::env::{CartPole, Params, Physics, TAU};
use crate::error::{Error, Result};
use crate::seeding::{stream, Stream};

/// One observed transition: the observation, the force commanded after it, the next
/// observation.
pub type Transition = ([f64; 4], f64, [f64; 4]);

/// A linear model of the accelerations and how well it fits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearModel {
    /// `[a_x, b_x, a_θ, b_θ]`: ẍ = a_x θ + b_x F, θ̈ = a_θ θ + b_θ F.
    pub coef: [f64; 4],
    /// The variance per step of what the model leaves unexplained in ẋ and θ̇ (the
    /// nonlinearity it leaves out): the process noise of a filter on it.
    pub residual: [f64; 2],
    /// Transitions it was fitted to.
    pub transitions: usize,
}

impl LinearModel {
    /// The coefficients of `params`'s plant linearised at upright, for the force commanded
    /// as CartPole-v1's (±10 N; a plant with another `force_mag` pushes harder or softer) —
    /// what a model learnt on that plant should come to. The ground truth of "the plant is not
    /// the model".
    pub fn of_plant(params: &Params) -> [f64; 4] {
        let (a, b) = params.linearised_upright();
        let scale = params.force_mag / Params::GYMNASIUM.force_mag;
        [
            a[1][2] / TAU,
            b[1] / TAU * scale,
            a[3][2] / TAU,
            b[3] / TAU * scale,
        ]
    }

    /// Least squares on `transitions`: each velocity's change over τ regressed on (θ, F).
    pub fn identify(transitions: &[Transition]) -> Result<Self> {
        let mut coef = [0.0; 4];
        let mut residual = [0.0; 2];
        for (row, v) in [(0usize, 1usize), (1, 3)] {
            // normal equations of the 2-regressor fit
            let (mut stt, mut stf, mut sff, mut sty, mut sfy) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for (s, f, next) in transitions {
                let y = (next[v] - s[v]) / TAU;
                let th = s[2];
                stt += th * th;
                stf += th * f;
                sff += f * f;
                sty += th * y;
                sfy += f * y;
            }
            let det = stt * sff - stf * stf;
            if !(det.is_finite() && det > 1e-12 * (stt * sff).max(f64::MIN_POSITIVE)) {
                return Err(Error::invalid(
                    "identification",
                    format!(
                        "{} transitions do not excite the pole's angle and the force \
                         independently (a singular fit)",
                        transitions.len()
                    ),
                ));
            }
            let a = (sff * sty - stf * sfy) / det;
            let b = (stt * sfy - stf * sty) / det;
            coef[2 * row] = a;
            coef[2 * row + 1] = b;
            let ss: f64 = transitions
                .iter()
                .map(|(s, f, next)| (next[v] - s[v] - TAU * (a * s[2] + b * f)).powi(2))
                .sum();
            residual[row] = ss / (transitions.len() as f64 - 2.0).max(1.0);
        }
        Ok(Self {
            coef,
            residual,
            transitions: transitions.len(),
        })
    }

    /// The transitions of `episodes` episodes of `params`'s plant under random actions (what
    /// a replay buffer holds early in training), observed as CartPole returns them (f32),
    /// from the episode seeds `seed_base…`.
    pub fn experience(params: Params, seed_base: u64, episodes: u64) -> Vec<Transition> {
        use rand::Rng;
        let mut out = Vec::new();
        for seed in seed_base..seed_base + episodes {
            let mut env = CartPole::with_params(params);
            let mut obs = env.reset(&mut stream(seed, Stream::Reset));
            let mut act = stream(seed, Stream::Explore);
            loop {
                let action = act.random_range(0..2usize);
                let step = env.step(action);
                out.push((
                    obs.map(f64::from),
                    Physics::force(action),
                    step.obs.map(f64::from),
                ));
                obs = step.obs;
                if step.terminated || step.truncated {
                    break;
                }
            }
        }
        out
    }
}

/// Whether `params`' plant differs from the training plant by more than `tolerance` in one of
/// its linearised coefficients (as a share of the training plant's): the ground truth of "the
/// plant is not the model".
pub fn differs(params: &Params, tolerance: f64) -> bool {
    let nominal = LinearModel::of_plant(&Params::GYMNASIUM);
    LinearModel::of_plant(params)
        .iter()
        .zip(nominal)
        .any(|(c, n)| ((c - n) / n).abs() > tolerance)
}

/// The learned filter's prior: the model identified from the training plant's experience
/// (CartPole-v1, the plant every shipped agent trained on; 100 episodes of random actions
/// from the seed register's `identification` range).
pub fn nominal() -> &'static LinearModel {
    static NOMINAL: OnceLock<LinearModel> = OnceLock::new();
    NOMINAL.get_or_init(|| {
        let r = crate::seed_register::IDENTIFICATION;
        let data = LinearModel::experience(Params::GYMNASIUM, r.start, r.end - r.start);
        // 100 episodes of a plant that moves under random pushes excite both regressors
        LinearModel::identify(&data).expect("random pushes excite the angle and the force")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identified_from_the_training_plant_it_comes_close_to_the_linearisation() {
        let m = nominal();
        let truth = LinearModel::of_plant(&Params::GYMNASIUM);
        assert!(m.transitions > 1000, "{}", m.transitions);
        // a_x, the pole's pull on the cart, is the smallest and the most bent by the angles
        // random pushes reach (−0.64 against −0.72): 15 %; the others 5 %
        for ((got, want), tol) in m.coef.iter().zip(truth).zip([0.15, 0.05, 0.05, 0.05]) {
            assert!(
                (got - want).abs() < tol * want.abs(),
                "identified {:?}, linearised {truth:?}",
                m.coef
            );
        }
        // what it leaves out is the nonlinearity: small, not zero
        assert!(m.residual.iter().all(|r| *r > 0.0 && *r < 1e-3), "{m:?}");
    }

    #[test]
    fn a_longer_pole_is_identified_as_one() {
        let long = Params::parse("length=0.75").unwrap();
        let m = LinearModel::identify(&LinearModel::experience(
            long,
            crate::seed_register::FILTER_TUNING.start,
            50,
        ))
        .unwrap();
        let truth = LinearModel::of_plant(&long);
        assert!(
            (m.coef[3] - truth[3]).abs() < 0.05 * truth[3].abs(),
            "{m:?}"
        );
        assert!((m.coef[3] - nominal().coef[3]).abs() > 0.2 * truth[3].abs());
        assert!(differs(&long, 0.15) && !differs(&Params::GYMNASIUM, 0.0));
    }

    #[test]
    fn transitions_that_do_not_excite_the_fit_are_refused_by_name() {
        let still = vec![([0.0; 4], 10.0, [0.0, 0.2, 0.0, -0.3]); 20];
        let e = LinearModel::identify(&still).unwrap_err().to_string();
        assert!(
            e.contains("identification") && e.contains("singular"),
            "{e}"
        );
    }
}
