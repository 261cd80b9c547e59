//! What the policy node is given — networks, selection, filter, reference controller, readers
//! — and the controller it builds from that for the settings its ROS parameters choose.

use crate::agent::selection::SelectionConfig;
use crate::agent::{PiController, Policy};
use crate::control::{KalmanFilter, KfSigma, ReferenceController};
use crate::error::Result;
use crate::ros::framework::context::DdsOptions;
use crate::ros::nodes::policy_parameters::{retuned, Settings};

/// The policy node's parameters.
#[derive(Debug, Clone)]
pub struct PolicyConfig {
    /// Start unconfigured (a managed lifecycle node) instead of active.
    pub managed: bool,
    pub dds: DdsOptions,
    pub ipiv: Policy,
    /// The vanilla network the backup modes act with.
    pub backup: Option<Policy>,
    /// The network that acts on the estimate (the checkpoint's companion; None: `ipiv`).
    pub estimate: Option<Policy>,
    pub selection: SelectionConfig,
    /// The state estimator (with the noise model it assumes) the estimate modes act on; with
    /// one, every diagnostics message carries the estimate.
    pub filter: Option<KalmanFilter>,
    /// A reference controller that acts instead of the IPIV selection (`--controller lqr…`);
    /// the IPIV network still evaluates every step for the diagnostics.
    pub reference: Option<ReferenceController>,
    /// What acts, by name, for the diagnostics: ipiv, lqr, lqr+kf or lqr+ekf.
    pub controller: String,
    /// Matched readers to wait for on `/cartpole/command` and on `/ipiv/diagnostics` before
    /// the first decision.
    pub command_readers: usize,
    pub diagnostics_readers: usize,
}

/// The controller for `s`: the selection, and the filters (the IPIV controller's and the
/// reference controller's) retuned to the σ they assume.
pub fn controller_for(
    cfg: &PolicyConfig,
    s: Settings,
) -> Result<(PiController, Option<ReferenceController>)> {
    let sigma = s.kf_sigma.unwrap_or(KfSigma::Told(0.0));
    let filter = cfg.filter.as_ref().map(|f| retuned(f, sigma)).transpose()?;
    let reference = match &cfg.reference {
        Some(r) => Some(match r.filter() {
            Some(f) => ReferenceController::new(Some(retuned(f, sigma)?)),
            None => r.clone(),
        }),
        None => None,
    };
    let pi = PiController::new(cfg.ipiv.clone(), cfg.backup.clone(), s.selection, filter)?
        .with_estimate_net(cfg.estimate.clone());
    Ok((pi, reference))
}
