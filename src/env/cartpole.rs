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
/// Half the pole's length, as Gymnasium names it `length`.
const LENGTH: f64 = 0.5;
const FORCE_MAG: f64 = 10.0;
/// The range each physical parameter accepts (a tenth to ten times Gymnasium's value).
const PARAM_RANGE: (f64, f64) = (0.1, 10.0);
/// Seconds between state updates.
pub const TAU: f64 = 0.02;
/// CartPole-v1 ends an episode when the pole leans further than this from upright (12°).
pub const THETA_THRESHOLD_RADIANS: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
const X_THRESHOLD: f64 = 2.4;
/// Gymnasium's `TimeLimit` for CartPole-v1.
pub const MAX_EPISODE_STEPS: u32 = 500;
const RESET_BOUND: f64 = 0.05;

/// The physical parameters of a cart-pole, under Gymnasium's names. [`Params::GYMNASIUM`] is
/// CartPole-v1's; another set makes a plant that differs from the model the controllers'
/// filters assume (model mismatch: they keep [`Physics`], the nominal model).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Params {
    pub gravity: f64,
    pub masscart: f64,
    pub masspole: f64,
    /// Half the pole's length.
    pub length: f64,
    pub force_mag: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self::GYMNASIUM
    }
}

impl Params {
    /// CartPole-v1's constants.
    pub const GYMNASIUM: Params = Params {
        gravity: GRAVITY,
        masscart: MASS_CART,
        masspole: MASS_POLE,
        length: LENGTH,
        force_mag: FORCE_MAG,
    };

    /// The names [`Params::set`] and [`Params::parse`] accept.
    pub const NAMES: [&'static str; 5] = ["gravity", "masscart", "masspole", "length", "force_mag"];

    /// Sets one parameter by name; it must lie within a tenth to ten times Gymnasium's value.
    pub fn set(&mut self, name: &str, value: f64) -> crate::error::Result<()> {
        let (field, nominal) = match name {
            "gravity" => (&mut self.gravity, GRAVITY),
            "masscart" => (&mut self.masscart, MASS_CART),
            "masspole" => (&mut self.masspole, MASS_POLE),
            "length" => (&mut self.length, LENGTH),
            "force_mag" => (&mut self.force_mag, FORCE_MAG),
            other => {
                return Err(crate::error::Error::invalid(
                    "physics",
                    format!(
                        "unknown parameter {other:?} (expected one of {})",
                        Self::NAMES.join(", ")
                    ),
                ))
            }
        };
        let (lo, hi) = (PARAM_RANGE.0 * nominal, PARAM_RANGE.1 * nominal);
        if !(lo..=hi).contains(&value) {
            // the bounds are computed (0.1 × 9.8 = 0.9800000000000001): shown to 9 decimals
            let bound = |b: f64| crate::error::shown((b * 1e9).round() / 1e9);
            return Err(crate::error::Error::invalid(
                "physics",
                format!(
                    "{name} = {} is outside [{}, {}] (a tenth to ten times CartPole-v1's {nominal})",
                    crate::error::shown(value),
                    bound(lo),
                    bound(hi)
                ),
            ));
        }
        *field = value;
        Ok(())
    }

    /// Gymnasium's constants changed by `NAME=VALUE[,NAME=VALUE…]` (e.g. `length=0.65`); the
    /// empty string is Gymnasium's.
    pub fn parse(spec: &str) -> crate::error::Result<Self> {
        use crate::spec::Bad;
        let invalid = |why: String| crate::error::Error::invalid("physics", why);
        let mut p = Self::GYMNASIUM;
        for pair in crate::spec::pairs(spec) {
            let (name, value) = pair.map_err(|bad| match bad {
                Bad::NotPair(item) => {
                    invalid(format!("{item:?} is not NAME=VALUE (e.g. length=0.65)"))
                }
                Bad::Twice(name) => invalid(format!("{name} is given twice (in {spec:?})")),
            })?;
            let v: f64 = value
                .parse()
                .map_err(|_| invalid(format!("{name} = {value:?} is not a number")))?;
            p.set(name, v)?;
        }
        Ok(p)
    }

    /// The parameters that differ from Gymnasium's, as `NAME=VALUE,…` (empty: none).
    pub fn spec(&self) -> String {
        let g = Self::GYMNASIUM;
        [
            ("gravity", self.gravity, g.gravity),
            ("masscart", self.masscart, g.masscart),
            ("masspole", self.masspole, g.masspole),
            ("length", self.length, g.length),
            ("force_mag", self.force_mag, g.force_mag),
        ]
        .iter()
        .filter(|(_, v, n)| v != n)
        .map(|(k, v, _)| format!("{k}={v}"))
        .collect::<Vec<_>>()
        .join(",")
    }

    /// The horizontal force (N) that `action` applies; any non-zero action pushes right.
    pub fn force(&self, action: usize) -> f64 {
        if action == 1 {
            self.force_mag
        } else {
            -self.force_mag
        }
    }

    /// Integrates `state` one step under `force`, in Gymnasium's exact operation order (its
    /// `total_mass` and `polemass_length` are computed as it computes them at construction).
    pub fn step(&self, state: [f64; 4], force: f64) -> [f64; 4] {
        let total_mass = self.masspole + self.masscart;
        let polemass_length = self.masspole * self.length;
        let [x, x_dot, theta, theta_dot] = state;
        let costheta = theta.cos();
        let sintheta = theta.sin();
        let temp = (force + (polemass_length * (theta_dot * theta_dot)) * sintheta) / total_mass;
        let thetaacc = (self.gravity * sintheta - costheta * temp)
            / (self.length * (4.0 / 3.0 - (self.masspole * (costheta * costheta)) / total_mass));
        let xacc = temp - (polemass_length * thetaacc) * costheta / total_mass;
        [
            x + TAU * x_dot,
            x_dot + TAU * xacc,
            theta + TAU * theta_dot,
            theta_dot + TAU * thetaacc,
        ]
    }
}

impl Params {
    /// This plant's dynamics linearised at the upright equilibrium (state 0, force 0) and
    /// discretised as Gymnasium integrates them (explicit Euler, τ = 0.02): `s' ≈ A s + B F`,
    /// exactly the Jacobian of [`Params::step`] there.
    pub fn linearised_upright(&self) -> ([[f64; 4]; 4], [f64; 4]) {
        let total_mass = self.masspole + self.masscart;
        let polemass_length = self.masspole * self.length;
        // At θ = 0: temp = F/M, θ̈ = (gθ − F/M)/d with d = l(4/3 − m_p/M), ẍ = F/M − (m_p l/M) θ̈.
        let d = self.length * (4.0 / 3.0 - self.masspole / total_mass);
        let theta_acc_theta = self.gravity / d;
        let theta_acc_force = -1.0 / (total_mass * d);
        let x_acc_theta = -polemass_length * theta_acc_theta / total_mass;
        let x_acc_force = 1.0 / total_mass - polemass_length * theta_acc_force / total_mass;
        let a = [
            [1.0, TAU, 0.0, 0.0],
            [0.0, 1.0, TAU * x_acc_theta, 0.0],
            [0.0, 0.0, 1.0, TAU],
            [0.0, 0.0, TAU * theta_acc_theta, 1.0],
        ];
        let b = [0.0, TAU * x_acc_force, 0.0, TAU * theta_acc_force];
        (a, b)
    }
}

/// The nominal dynamics (CartPole-v1's [`Params::GYMNASIUM`]): one Euler step of the cart-pole
/// ODE — what the controllers and their filters assume.
#[derive(Debug, Clone, Copy, Default)]
pub struct Physics;

impl Physics {
    /// The horizontal force (N) that `action` applies; any non-zero action pushes right.
    pub fn force(action: usize) -> f64 {
        Params::GYMNASIUM.force(action)
    }

    /// Integrates `state` one step under `force`, in Gymnasium's exact operation order.
    pub fn step(state: [f64; 4], force: f64) -> [f64; 4] {
        Params::GYMNASIUM.step(state, force)
    }

    /// The dynamics linearised at the upright equilibrium (state 0, force 0) and discretised as
    /// Gymnasium integrates them (explicit Euler, τ = 0.02): `s' ≈ A s + B F`, exactly the
    /// Jacobian of [`Physics::step`] there.
    pub fn linearised_upright() -> ([[f64; 4]; 4], [f64; 4]) {
        Params::GYMNASIUM.linearised_upright()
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
    params: Params,
}

impl Default for CartPole {
    fn default() -> Self {
        Self::new()
    }
}

impl CartPole {
    /// A CartPole at the upright origin; call [`CartPole::reset`] before stepping.
    pub fn new() -> Self {
        Self::with_params(Params::GYMNASIUM)
    }

    /// A cart-pole with other physical parameters (the same start states, limits and rewards).
    pub fn with_params(params: Params) -> Self {
        Self {
            state: [0.0; 4],
            steps: 0,
            max_steps: MAX_EPISODE_STEPS,
            params,
        }
    }

    /// Its physical parameters.
    pub fn params(&self) -> Params {
        self.params
    }

    /// Changes its physical parameters from the next step on (the state stays).
    pub fn set_params(&mut self, params: Params) {
        self.params = params;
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
        self.state = self.params.step(self.state, self.params.force(action));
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
    fn other_physics_are_set_by_name_and_checked() {
        let p = Params::parse("length=0.65, force_mag=12").unwrap();
        assert_eq!((p.length, p.force_mag, p.masspole), (0.65, 12.0, MASS_POLE));
        assert_eq!(p.spec(), "length=0.65,force_mag=12");
        assert_eq!(Params::parse("").unwrap(), Params::GYMNASIUM);
        // a longer pole falls more slowly
        let tilt = [0.0, 0.0, 0.1, 0.0];
        assert!(p.step(tilt, 0.0)[3] < Physics::step(tilt, 0.0)[3]);
        for (bad, says) in [
            ("length", "NAME=VALUE"),
            ("length=x", "not a number"),
            ("length=-0.5", "outside"),
            ("length=NaN", "outside"),
            ("mass=1", "unknown parameter \"mass\""),
            ("length=0.6,length=0.7", "length is given twice"),
            ("length=1e308", "length = 1e308 is outside [0.05, 5]"),
            ("gravity=-9.8", "gravity = -9.8 is outside [0.98, 98]"),
            ("masspole=1e-300", "masspole = 1e-300 is outside [0.01, 1]"),
        ] {
            let e = Params::parse(bad).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("physics"), "{bad}: {e}");
        }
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
