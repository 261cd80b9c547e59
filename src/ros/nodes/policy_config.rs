//! What the policy node is given — networks, selection, filter, reference controller, readers
//! — as a run plan carries it ([`PolicySpec`]: checkpoints by path) and as it runs
//! ([`PolicyConfig`]: networks loaded), and the controller it builds from that for the settings
//! its ROS parameters choose.

use crate::agent::sensor_monitor::SensorThresholds;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::agent::selection::{Mode, SelectionConfig};
use crate::agent::{PiController, Policy};
use crate::control::{FilterSpec, KalmanFilter, KfSigma, Model, ReferenceController};
use crate::error::Result;
use crate::experiments::protocol::Method;
use crate::ros::framework::context::DdsOptions;
use crate::ros::nodes::policy_parameters::{retuned, Settings};
use crate::ros::nodes::robot_contract::RobotContract;

/// What acts in the policy node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
pub enum Controller {
    /// IPIV-DQN with the selection mode.
    #[serde(rename = "ipiv")]
    Ipiv,
    /// The reference LQR on the observation.
    #[serde(rename = "lqr")]
    Lqr,
    /// The LQR on a (linear) Kalman filter's estimate (what --kf-sigma says: told σ, or
    /// nothing).
    #[value(name = "lqr+kf")]
    #[serde(rename = "lqr+kf")]
    LqrKf,
    /// The LQR on an extended Kalman filter's estimate (what --kf-sigma says).
    #[value(name = "lqr+ekf")]
    #[serde(rename = "lqr+ekf")]
    LqrEkf,
}

impl Controller {
    /// Its name, as `--controller` takes it and the diagnostics report it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Ipiv => "ipiv",
            Self::Lqr => "lqr",
            Self::LqrKf => "lqr+kf",
            Self::LqrEkf => "lqr+ekf",
        }
    }

    /// The evaluation method it is, with IPIV's `mode` and a filter told nothing (`auto`) or
    /// the noise. (The LQR on a linear filter told nothing has no method of its own.)
    pub fn method(self, mode: Mode, auto: bool) -> Method {
        match (self, auto) {
            (Self::Ipiv, false) => Method::Ipiv(mode),
            (Self::Ipiv, true) if mode.needs_estimate() => Method::IpivAuto(mode),
            (Self::Ipiv, true) => Method::Ipiv(mode),
            (Self::Lqr, _) => Method::Lqr,
            (Self::LqrKf, _) => Method::LqrKf, // `ipiv run` refuses it told nothing
            (Self::LqrEkf, false) => Method::LqrEkf,
            (Self::LqrEkf, true) => Method::LqrEkfAuto,
        }
    }

    /// The reference controller it is (None: IPIV acts), its filter from `filter`.
    pub fn reference(self, filter: &FilterSpec) -> Result<Option<ReferenceController>> {
        Ok(match self {
            Self::Ipiv => None,
            Self::Lqr => Some(ReferenceController::new(None)),
            Self::LqrKf => Some(ReferenceController::new(Some(
                filter.filter_with(Model::Linear)?,
            ))),
            Self::LqrEkf => Some(ReferenceController::new(Some(
                filter.filter_with(Model::Nonlinear)?,
            ))),
        })
    }
}

/// The policy node as a run plan carries it: its checkpoints by path (None: the shipped
/// ones), the selection already resolved (its AIS from the checkpoint), the filter and what
/// acts. Deserialising checks the selection through [`crate::agent::selection::SelectionParts::build`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicySpec {
    /// Start unconfigured (a managed lifecycle node) instead of active.
    pub managed: bool,
    pub dds: DdsOptions,
    pub ipiv: Option<PathBuf>,
    /// The vanilla network the backup modes act with.
    pub vanilla: Option<PathBuf>,
    #[serde(deserialize_with = "valid_selection")]
    pub selection: SelectionConfig,
    pub filter: FilterSpec,
    pub controller: Controller,
    pub command_readers: usize,
    pub diagnostics_readers: usize,
    /// The robot contract instead of the lab's (None: ipiv_msgs, episodes, lockstep).
    #[serde(default)]
    pub robot: Option<RobotContract>,
}

fn valid_selection<'de, D: serde::Deserializer<'de>>(d: D) -> Result<SelectionConfig, D::Error> {
    // read through SelectionParts::build, as every SelectionConfig is
    SelectionConfig::deserialize(d)
}

impl PolicySpec {
    /// The node's config with the networks loaded from its checkpoints.
    pub fn config(
        &self,
        ipiv: Policy,
        backup: Option<Policy>,
        estimate: Option<Policy>,
        sensor: Option<SensorThresholds>,
    ) -> Result<PolicyConfig> {
        Ok(PolicyConfig {
            managed: self.managed,
            dds: self.dds,
            ipiv,
            backup,
            estimate,
            selection: self.selection,
            filter: Some(self.filter.filter()?),
            reference: self.controller.reference(&self.filter)?,
            controller: self.controller.name().to_string(),
            command_readers: self.command_readers,
            diagnostics_readers: self.diagnostics_readers,
            robot: self.robot.clone(),
            sensor,
        })
    }
}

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
    /// The robot contract instead of the lab's.
    pub robot: Option<RobotContract>,
    /// The sensor monitor's thresholds (the IPIV checkpoint's calibration; None: no monitor).
    pub sensor: Option<SensorThresholds>,
}

/// The settings the node starts with (its configured selection, its filter's told σ), and
/// the controllers for them.
pub fn initial(
    cfg: &PolicyConfig,
) -> Result<(Settings, PiController, Option<ReferenceController>)> {
    let settings = Settings {
        selection: cfg.selection,
        kf_sigma: cfg
            .filter
            .as_ref()
            .map(crate::ros::nodes::policy_parameters::told),
    };
    let (pi, reference) = controller_for(cfg, settings)?;
    Ok((settings, pi, reference))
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
    let mut pi = PiController::new(cfg.ipiv.clone(), cfg.backup.clone(), s.selection, filter)?
        .with_estimate_net(cfg.estimate.clone());
    // the thresholds are for the told-nothing learned filter's innovations (what they were
    // calibrated on): a filter told σ or the physics gets no monitor
    let told_nothing = pi
        .filter()
        .is_some_and(|f| f.is_adaptive() && f.model() == crate::control::Model::Learned);
    if let (Some(t), true) = (cfg.sensor, told_nothing) {
        pi = pi.with_sensor_monitor(t);
    }
    Ok((pi, reference))
}

/// The settings the parameters want, if they changed from `current` and the controllers for
/// them could be built (then in `core` from its next step); the old ones are kept otherwise.
pub fn follow_parameters(
    cfg: &PolicyConfig,
    current: Settings,
    wanted: &std::sync::Mutex<Settings>,
    core: &mut crate::agent::PolicyCore,
) -> Option<Settings> {
    let wanted = wanted.lock().map(|s| *s).unwrap_or(current);
    if wanted == current {
        return None;
    }
    match controller_for(cfg, wanted) {
        Ok((c, r)) => {
            core.replace(c, r);
            Some(wanted)
        }
        Err(e) => {
            tracing::error!("keeping the old settings: {e}");
            None
        }
    }
}
