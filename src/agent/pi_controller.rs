//! The IPIV policy as a controller: the IPIV network, the optional vanilla backup network and a
//! PI-triggered selector — what the evaluation protocol and the policy node both call.

use crate::agent::selection::{ActionSelector, Decision, SelectionConfig, Selector};
use crate::agent::Policy;
use crate::env::OBS_DIM;
use crate::error::{Error, Result};

/// IPIV network + backup network + selector.
#[derive(Debug, Clone)]
pub struct PiController {
    ipiv: Policy,
    backup: Option<Policy>,
    selector: Selector,
}

impl PiController {
    /// Checks that `ipiv` has an interval head and that a mode that needs the backup has one.
    pub fn new(ipiv: Policy, backup: Option<Policy>, cfg: SelectionConfig) -> Result<Self> {
        if ipiv.net().kind() != crate::agent::HeadKind::Interval {
            return Err(Error::invalid(
                "ipiv model",
                "not an IPIV network (it has no interval head)",
            ));
        }
        if cfg.mode.needs_backup() && backup.is_none() {
            return Err(Error::invalid(
                "backup model",
                format!("mode {} needs a vanilla backup network", cfg.mode),
            ));
        }
        Ok(Self {
            ipiv,
            backup,
            selector: Selector::new(cfg)?,
        })
    }

    /// Decides one step; the flag says whether `obs` had non-finite components (read as 0).
    pub fn decide(&mut self, obs: &[f32; OBS_DIM]) -> Result<(Decision, bool)> {
        let d = self.ipiv.act(obs)?;
        let backup = &self.backup;
        let decision = self.selector.select(&d.eval, &mut || match backup {
            Some(b) => Ok(b.act(obs)?.eval.q),
            None => Err(Error::invalid("backup model", "missing")),
        })?;
        Ok((decision, d.invalid_input))
    }

    /// Starts a new episode.
    pub fn reset(&mut self) {
        self.selector.reset();
    }
}
