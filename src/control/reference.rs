//! The reference controllers of the evaluation: `lqr` (the LQR on the raw observation) and
//! `lqr+kf` (the LQR on the Kalman filter's estimate) — the model-based ceiling.

use crate::control::{KalmanFilter, Lqr};
use crate::env::{Physics, OBS_DIM};

/// LQR, optionally on a filtered state.
#[derive(Debug, Clone)]
pub struct ReferenceController {
    lqr: Lqr,
    filter: Option<KalmanFilter>,
    /// The oracle: told the true plant at every step (its gain and filter follow it).
    oracle: Option<crate::env::Params>,
}

impl ReferenceController {
    /// The shipped LQR gain, on the estimate of `filter` if given, else on the observation.
    pub fn new(filter: Option<KalmanFilter>) -> Self {
        Self {
            lqr: Lqr::shipped(),
            filter,
            oracle: None,
        }
    }

    /// The oracle: the LQR designed on the true plant, on `filter`'s estimate with the true
    /// plant's physics (both told the plant at every step: [`Self::told_plant`]).
    pub fn oracle(filter: KalmanFilter) -> Self {
        Self {
            oracle: Some(crate::env::Params::GYMNASIUM),
            ..Self::new(Some(filter))
        }
    }

    /// Tells the oracle the plant of this step (others ignore it): a plant it has not been
    /// told before gets its own gain.
    pub fn told_plant(&mut self, params: &crate::env::Params) {
        if self.oracle.is_none_or(|p| p == *params) {
            return;
        }
        // a plant inside Params' bounds is controllable: keep the last gain if it were not
        if let Ok(lqr) = Lqr::shipped_for(params) {
            self.lqr = lqr;
        }
        if let Some(f) = self.filter.as_mut() {
            f.set_physics(*params);
        }
        self.oracle = Some(*params);
    }

    /// Whether it acts on a filtered state.
    pub fn has_filter(&self) -> bool {
        self.filter.is_some()
    }

    /// Its filter, if it has one.
    pub fn filter(&self) -> Option<&KalmanFilter> {
        self.filter.as_ref()
    }

    /// Starts a new episode.
    pub fn reset(&mut self) {
        if let Some(f) = self.filter.as_mut() {
            f.reset();
        }
    }

    /// Its filter's next start is near rest ([`KalmanFilter::expect_start`]).
    pub fn expect_start(&mut self, std: [f64; 4]) {
        if let Some(f) = self.filter.as_mut() {
            f.expect_start(std);
        }
    }

    /// Step `step` passed without an observation (lost): its filter predicts through it.
    pub fn missed(&mut self, step: u32) {
        if let Some(f) = self.filter.as_mut() {
            f.missed(step);
        }
    }

    /// The action for the observation of step `step` (non-finite components read as 0 without
    /// a filter; predicted with one), and the state it acted on.
    pub fn act(&mut self, step: u32, obs: &[f32; OBS_DIM]) -> (usize, [f64; 4]) {
        let state = match self.filter.as_mut() {
            Some(f) => f.observe(step, obs).state,
            None => obs.map(|v| if v.is_finite() { f64::from(v) } else { 0.0 }),
        };
        let action = self.lqr.action(&state);
        let force = match self.oracle {
            Some(p) => p.force(action),
            None => Physics::force(action),
        };
        if let Some(f) = self.filter.as_mut() {
            f.applied(force);
        }
        (action, state)
    }
}
