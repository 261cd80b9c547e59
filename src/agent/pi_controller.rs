//! The IPIV policy as a controller: the IPIV network, the optional vanilla network (backup, or
//! the hybrid's default), an optional Kalman-filter state estimate, the LQR of `model-backup`,
//! and a PI-triggered selector
//! — what the evaluation protocol and the policy node both call.

use crate::agent::selection::{ActionSelector, Alternative, Decision, SelectionConfig, Selector};
use crate::agent::Policy;
use crate::control::{KalmanFilter, Lqr};
use crate::env::{Physics, OBS_DIM};
use crate::error::{Error, Result};

/// IPIV network + vanilla network + state estimator + selector.
#[derive(Debug, Clone)]
pub struct PiController {
    ipiv: Policy,
    backup: Option<Policy>,
    filter: Option<KalmanFilter>,
    /// The model-based controller of `model-backup`.
    lqr: Lqr,
    selector: Selector,
}

impl PiController {
    /// Checks that `ipiv` has an interval head, that a mode that needs the vanilla network has
    /// one and that a mode that acts on an estimate has a filter. With a filter, every decision
    /// carries its estimate, whatever the mode.
    pub fn new(
        ipiv: Policy,
        backup: Option<Policy>,
        cfg: SelectionConfig,
        filter: Option<KalmanFilter>,
    ) -> Result<Self> {
        if ipiv.net().kind() != crate::agent::HeadKind::Interval {
            return Err(Error::invalid(
                "ipiv model",
                "not an IPIV network (it has no interval head)",
            ));
        }
        if cfg.mode.needs_backup() && backup.is_none() {
            return Err(Error::invalid(
                "backup model",
                format!("mode {} needs a vanilla network", cfg.mode),
            ));
        }
        if cfg.mode.needs_estimate() && filter.is_none() {
            return Err(Error::invalid(
                "estimator",
                format!(
                    "mode {} acts on a state estimate, which needs the observation noise model the Kalman filter assumes (kind, σ, warm-up)",
                    cfg.mode
                ),
            ));
        }
        Ok(Self {
            ipiv,
            backup,
            filter,
            lqr: Lqr::shipped(),
            selector: Selector::new(cfg)?,
        })
    }

    /// Decides step `step` of the episode on observation `obs`; the flag says whether `obs`
    /// had non-finite components (read as 0 by the networks; the filter predicts them).
    pub fn decide(&mut self, step: u32, obs: &[f32; OBS_DIM]) -> Result<(Decision, bool)> {
        let estimate = self.filter.as_mut().map(|f| f.observe(step, obs));
        let d = self.ipiv.act(obs)?;
        let (ipiv, backup, lqr) = (&self.ipiv, &self.backup, &self.lqr);
        let mut decision = self.selector.select(&d.eval, &mut |alt| match alt {
            Alternative::Vanilla => match backup {
                Some(b) => Ok(b.act(obs)?.eval.q),
                None => Err(Error::invalid("backup model", "missing")),
            },
            Alternative::Estimate => match &estimate {
                Some(e) => Ok(ipiv.act(&e.state.map(|v| v as f32))?.eval.q),
                None => Err(Error::invalid("estimator", "missing")),
            },
            Alternative::Model => match &estimate {
                Some(e) => {
                    let a = lqr.action(&e.state);
                    Ok(std::array::from_fn(|i| f32::from(u8::from(i == a))))
                }
                None => Err(Error::invalid("estimator", "missing")),
            },
        })?;
        if let (Some(f), Some(e)) = (self.filter.as_mut(), estimate) {
            f.applied(Physics::force(decision.action));
            decision.estimate = Some(e.state);
            decision.estimator_reset = e.reset;
        }
        Ok((decision, d.invalid_input))
    }

    /// Starts a new episode.
    pub fn reset(&mut self) {
        self.selector.reset();
        if let Some(f) = self.filter.as_mut() {
            f.reset();
        }
    }

    /// The filter, if the controller runs one.
    pub fn filter(&self) -> Option<&KalmanFilter> {
        self.filter.as_ref()
    }
}
