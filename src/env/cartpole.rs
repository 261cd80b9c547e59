//! Gymnasium's CartPole-v1, bit for bit: f64 state, f32 observation, Euler integration,
//! strict termination thresholds and truncation at step 500.
//!
//! Source of every constant and of the operation order:
//! Farama-Foundation/Gymnasium `gymnasium/envs/classic_control/cartpole.py` (v1.4.0).
//! The reference traces in `tests/fixtures/gymnasium_cartpole_v1_traces.json` pin it.

use rand::Rng;

/// Observation size: cart position, cart velocity, pole angle, pole angular velocity.
pub const OBS_DIM: usize = 4;
/// Discrete actions: 0 pushes the cart left, 1 pushes it right.
pub const N_ACTIONS: usize = 2;

const GRAVITY: f64 = 9.8;
const MASS_CART: f64 = 1.0;
const MASS_POLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASS_POLE + MASS_CART;
/// Half the pole's length, as Gymnasium names it `length`.
const LENGTH: f64 = 0.5;
const POLE_MASS_LENGTH: f64 = MASS_POLE * LENGTH;
const FORCE_MAG: f64 = 10.0;
/// Seconds between state updates.
pub const TAU: f64 = 0.02;
const THETA_THRESHOLD_RADIANS: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
const X_THRESHOLD: f64 = 2.4;
/// Gymnasium's `TimeLimit` for CartPole-v1.
pub const MAX_EPISODE_STEPS: u32 = 500;
const RESET_BOUND: f64 = 0.05;

/// The pure dynamics: one Euler step of the cart-pole ODE.
#[derive(Debug, Clone, Copy, Default)]
pub struct Physics;

impl Physics {
    /// The horizontal force (N) that `action` applies; any non-zero action pushes right.
    pub fn force(action: usize) -> f64 {
        if action == 1 {
            FORCE_MAG
        } else {
            -FORCE_MAG
        }
    }

    /// Integrates `state` one step under `force`, in Gymnasium's exact operation order.
    pub fn step(state: [f64; 4], force: f64) -> [f64; 4] {
        let [x, x_dot, theta, theta_dot] = state;
        let costheta = theta.cos();
        let sintheta = theta.sin();
        let temp = (force + (POLE_MASS_LENGTH * (theta_dot * theta_dot)) * sintheta) / TOTAL_MASS;
        let thetaacc = (GRAVITY * sintheta - costheta * temp)
            / (LENGTH * (4.0 / 3.0 - (MASS_POLE * (costheta * costheta)) / TOTAL_MASS));
        let xacc = temp - (POLE_MASS_LENGTH * thetaacc) * costheta / TOTAL_MASS;
        [
            x + TAU * x_dot,
            x_dot + TAU * xacc,
            theta + TAU * theta_dot,
            theta_dot + TAU * thetaacc,
        ]
    }

    /// The dynamics linearised at the upright equilibrium (state 0, force 0) and discretised as
    /// Gymnasium integrates them (explicit Euler, τ = 0.02): `s' ≈ A s + B F`, exactly the
    /// Jacobian of [`Physics::step`] there.
    pub fn linearised_upright() -> ([[f64; 4]; 4], [f64; 4]) {
        // At θ = 0: temp = F/M, θ̈ = (gθ − F/M)/d with d = l(4/3 − m_p/M), ẍ = F/M − (m_p l/M) θ̈.
        let d = LENGTH * (4.0 / 3.0 - MASS_POLE / TOTAL_MASS);
        let theta_acc_theta = GRAVITY / d;
        let theta_acc_force = -1.0 / (TOTAL_MASS * d);
        let x_acc_theta = -POLE_MASS_LENGTH * theta_acc_theta / TOTAL_MASS;
        let x_acc_force = 1.0 / TOTAL_MASS - POLE_MASS_LENGTH * theta_acc_force / TOTAL_MASS;
        let a = [
            [1.0, TAU, 0.0, 0.0],
            [0.0, 1.0, TAU * x_acc_theta, 0.0],
            [0.0, 0.0, 1.0, TAU],
            [0.0, 0.0, TAU * theta_acc_theta, 1.0],
        ];
        let b = [0.0, TAU * x_acc_force, 0.0, TAU * theta_acc_force];
        (a, b)
    }

    /// Gymnasium's termination test (strict inequalities).
    pub fn is_terminal(state: [f64; 4]) -> bool {
        let [x, _, theta, _] = state;
        !(-X_THRESHOLD..=X_THRESHOLD).contains(&x)
            || !(-THETA_THRESHOLD_RADIANS..=THETA_THRESHOLD_RADIANS).contains(&theta)
    }
}

/// What one call to [`CartPole::step`] returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The new state cast to f32, as Gymnasium returns it.
    pub obs: [f32; 4],
    /// +1 on every step, the terminating one included.
    pub reward: f32,
    /// The pole fell or the cart left the track.
    pub terminated: bool,
    /// The 500-step time limit was reached (Gymnasium's `TimeLimit` sets this whether or not
    /// the same step also terminated).
    pub truncated: bool,
}

/// One CartPole-v1 episode at a time: the f64 state and the step counter.
#[derive(Debug, Clone)]
pub struct CartPole {
    state: [f64; 4],
    steps: u32,
    max_steps: u32,
}

impl Default for CartPole {
    fn default() -> Self {
        Self::new()
    }
}

impl CartPole {
    /// A CartPole at the upright origin; call [`CartPole::reset`] before stepping.
    pub fn new() -> Self {
        Self {
            state: [0.0; 4],
            steps: 0,
            max_steps: MAX_EPISODE_STEPS,
        }
    }

    /// Starts an episode from U(−0.05, 0.05)^4 drawn from `rng`; returns the observation.
    pub fn reset(&mut self, rng: &mut impl Rng) -> [f32; 4] {
        let state = std::array::from_fn(|_| rng.random_range(-RESET_BOUND..RESET_BOUND));
        self.reset_to(state)
    }

    /// Starts an episode from an exact state (used to replay reference traces).
    pub fn reset_to(&mut self, state: [f64; 4]) -> [f32; 4] {
        self.state = state;
        self.steps = 0;
        self.observation()
    }

    /// Applies `action` for one τ and reports the outcome.
    pub fn step(&mut self, action: usize) -> Step {
        self.state = Physics::step(self.state, Physics::force(action));
        self.steps += 1;
        let terminated = Physics::is_terminal(self.state);
        Step {
            obs: self.observation(),
            reward: 1.0,
            terminated,
            truncated: self.steps >= self.max_steps,
        }
    }

    /// The exact f64 state.
    pub fn state(&self) -> [f64; 4] {
        self.state
    }

    /// Steps taken in the current episode.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// The state as the f32 observation Gymnasium returns.
    pub fn observation(&self) -> [f32; 4] {
        self.state.map(|v| v as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upright_at_rest_is_an_equilibrium_under_zero_force() {
        assert_eq!(Physics::step([0.0; 4], 0.0), [0.0; 4]);
    }

    #[test]
    fn push_right_accelerates_the_cart_right_and_the_pole_left() {
        let s = Physics::step([0.0; 4], Physics::force(1));
        assert!(s[1] > 0.0 && s[3] < 0.0, "{s:?}");
    }

    #[test]
    fn thresholds_are_strict() {
        assert!(!Physics::is_terminal([X_THRESHOLD, 0.0, 0.0, 0.0]));
        assert!(Physics::is_terminal([X_THRESHOLD + 1e-12, 0.0, 0.0, 0.0]));
        assert!(!Physics::is_terminal([
            0.0,
            0.0,
            -THETA_THRESHOLD_RADIANS,
            0.0
        ]));
    }

    #[test]
    fn the_linearisation_is_the_jacobian_of_the_step_at_upright() {
        let (a, b) = Physics::linearised_upright();
        let h = 1e-6;
        for j in 0..4 {
            let mut plus = [0.0; 4];
            let mut minus = [0.0; 4];
            plus[j] = h;
            minus[j] = -h;
            let (fp, fm) = (Physics::step(plus, 0.0), Physics::step(minus, 0.0));
            for i in 0..4 {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                assert!(
                    (fd - a[i][j]).abs() < 1e-6,
                    "A[{i}][{j}] {} vs {fd}",
                    a[i][j]
                );
            }
        }
        let (fp, fm) = (Physics::step([0.0; 4], h), Physics::step([0.0; 4], -h));
        for i in 0..4 {
            let fd = (fp[i] - fm[i]) / (2.0 * h);
            assert!((fd - b[i]).abs() < 1e-6, "B[{i}] {} vs {fd}", b[i]);
        }
    }
}
