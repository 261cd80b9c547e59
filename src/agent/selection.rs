//! PI-triggered action selection (thesis §4.3): pure, stateful state machines behind one trait.
//!
//! A step is *flagged* by the [`Detector`] when its statistic exceeds the acceptable interval
//! size: the widest interval, `max_a (U_a − L_a) > AIS` (the thesis's test), or the widths'
//! motion since the previous step (calibrated to a false-alarm budget). The modes differ in
//! what they do on flagged steps:
//! - `none`: argmax Q (Eq. 4.9), flags are only reported;
//! - `backup`: once the current step and the previous K are flagged (the authors' EpsLimit,
//!   K = 3), act with the separate vanilla network; one unflagged step resets the count;
//! - `rolling`: Q_i ← w·mean(midpoints of the last W steps' PIs) + (1 − w)·Q_i (Eq. 4.10 with
//!   W = 1, w = 0.5; the authors' code uses W = 30);
//! - `rolling+backup`: rolling while flagged, backup once the count passes K.
//!
//! Beyond the thesis, with a state estimate (a Kalman filter on the known dynamics, run by the
//! [`crate::agent::PiController`]):
//! - `estimate`: PI-triggered estimation — act on the observation while unflagged, on the
//!   estimate while flagged (the argmax of the checkpoint's companion network there, or of the
//!   IPIV network without one);
//! - `filtered`: always act on the estimate — the ablation that says how much of `estimate`'s
//!   gain comes from the intervals rather than from filtering;
//! - `hybrid`: the thesis's suggestion — the vanilla network while unflagged, IPIV-DQN while
//!   flagged;
//! - `model-backup`: IPIV-DQN while unflagged, the model-based controller (the LQR on the
//!   filter's estimate) while flagged — a safety controller the intervals hand over to.
//!
//! In those modes, with a filter told nothing, *flagged* (the published noise flag) is the
//! sensor's verdict: a firing while the filter takes the sensor for clean is the network
//! doubting a good reading, acted on as above but not flagged ([`Selector::veto`]).

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::agent::detector::{Detector, Statistic};
use crate::agent::policy::{argmax, Evaluation};
use crate::env::N_ACTIONS;
use crate::error::{Error, Result};

/// Which selection rule to apply on flagged steps (the thesis's four, then ours).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, strum::IntoStaticStr, strum::VariantArray)]
#[strum(serialize_all = "kebab-case")]
pub enum Mode {
    None,
    Rolling,
    Backup,
    #[strum(serialize = "rolling+backup")]
    RollingBackup,
    Estimate,
    Filtered,
    Hybrid,
    ModelBackup,
}

crate::names::named_enum!(Mode, "mode", "selection mode");

impl Mode {
    /// The thesis's modes, in its table order.
    pub const THESIS: [Mode; 4] = [Mode::None, Mode::Rolling, Mode::Backup, Mode::RollingBackup];
    /// Every mode: the thesis's, then ours.
    pub const ALL: &'static [Mode] = <Mode as strum::VariantArray>::VARIANTS;

    /// Whether the mode needs the vanilla network (as backup, or as the hybrid's default).
    pub fn needs_backup(self) -> bool {
        matches!(self, Self::Backup | Self::RollingBackup | Self::Hybrid)
    }

    /// Whether the mode acts on a state estimate (needs a Kalman filter).
    pub fn needs_estimate(self) -> bool {
        matches!(self, Self::Estimate | Self::Filtered | Self::ModelBackup)
    }
}

/// Which mechanism chose the action of one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, strum::IntoStaticStr, strum::VariantArray)]
#[strum(serialize_all = "kebab-case")]
pub enum Used {
    /// argmax of the IPIV network's Q.
    Ipiv,
    /// argmax of the rolling-average blend.
    Rolling,
    /// argmax of the vanilla backup network's Q.
    Backup,
    /// argmax of the vanilla network's Q (the hybrid's unflagged steps).
    Vanilla,
    /// argmax of the IPIV network's Q on the state estimate.
    Estimate,
    /// A reference LQR controller (the policy node's `--controller lqr…`); the intervals are
    /// still evaluated and reported.
    Lqr,
    /// The LQR on the estimate keeping the cart off its rail's end (a robot's continuous run:
    /// [`crate::agent::rail_guard`]).
    Rail,
}

crate::names::named_enum!(Used, "used", "action source");

/// Whether a step acted by `used` in `mode` took the alternative to the mode's normal choice
/// (Table 5.3's "alternative steps", the thesis's "steps using backup/rolling"): the rolling average, the backup, the estimate, or —
/// in the hybrid — IPIV-DQN, and the model-based controller in the modes that act on the
/// estimate (model-backup's flagged steps; any such mode's under the plant flag or its rail guard). By name, as
/// the diagnostics carry them.
pub fn is_alternative(mode: &str, used: &str) -> bool {
    matches!(used, "rolling" | "backup" | "estimate")
        || (mode == "hybrid" && used == "ipiv")
        || (matches!(mode, "model-backup" | "estimate" | "filtered")
            && matches!(used, "lqr" | "rail"))
}

/// The hold of the main job (`ipiv run`): a flag stays on 10 steps (0.2 s) after the detector
/// last fired, so PI-triggered actions do not flicker with the per-step evidence (chosen among
/// 3, 5, 10, 20 and 50 on seeds 5000–5099, which no reported figure uses).
pub const MAIN_JOB_HOLD: u32 = 10;

/// The parameters of a selector as they are written (a file, a run plan, the command line, a
/// ROS parameter): checked into a [`SelectionConfig`] by [`SelectionParts::build`], the one
/// place their rules are written.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SelectionParts {
    pub mode: Mode,
    /// Acceptable interval size, raw Q units: the threshold of `statistic`.
    pub ais: f64,
    /// What the AIS bounds: the widest interval (the thesis) or the widths' motion.
    #[serde(default)]
    pub statistic: Statistic,
    /// Hysteresis: a step stays flagged while the detector fired within the last `hold` steps
    /// (0: only the steps it fires on, the thesis's rule; 500: latched for the episode).
    #[serde(default)]
    pub hold: u32,
    /// K: backup fires when the current step and the previous K are flagged (Table 5.1: 3).
    pub backup_after: u32,
    /// W: previous steps whose PI midpoints the rolling average uses (Eq. 4.10: 1).
    pub window: usize,
    /// w: weight of the rolling average against the current Q (Eq. 4.10: 0.5).
    pub blend: f64,
}

impl SelectionParts {
    /// The thesis's parameters for `mode` at `ais`, unchecked.
    pub fn thesis(mode: Mode, ais: f64) -> Self {
        Self {
            mode,
            ais,
            statistic: Statistic::Widest,
            hold: 0,
            backup_after: 3,
            window: 1,
            blend: 0.5,
        }
    }

    /// The selector's parameters, each checked, the first bad one named.
    pub fn build(self) -> Result<SelectionConfig> {
        crate::agent::detector::check_ais("ais", self.ais)?;
        if self.window > crate::env::MAX_EPISODE_STEPS as usize {
            return Err(Error::invalid(
                "window",
                format!(
                    "{} (an episode has at most {} previous steps to average)",
                    self.window,
                    crate::env::MAX_EPISODE_STEPS
                ),
            ));
        }
        if self.window == 0 {
            return Err(Error::invalid(
                "window",
                "0 (the rolling average needs ≥ 1 previous step)",
            ));
        }
        if !(0.0..=1.0).contains(&self.blend) {
            return Err(Error::invalid(
                "blend",
                format!("{} (must be in [0, 1])", crate::error::shown(self.blend)),
            ));
        }
        Ok(SelectionConfig { parts: self })
    }
}

/// The parameters of a selector, valid by construction: built by [`SelectionParts::build`]
/// (or [`SelectionConfig::thesis`]) and read back from text through it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "SelectionParts", into = "SelectionParts")]
pub struct SelectionConfig {
    parts: SelectionParts,
}

impl TryFrom<SelectionParts> for SelectionConfig {
    type Error = Error;
    fn try_from(p: SelectionParts) -> Result<Self> {
        p.build()
    }
}

impl From<SelectionConfig> for SelectionParts {
    fn from(c: SelectionConfig) -> Self {
        c.parts
    }
}

impl SelectionConfig {
    /// The thesis's parameters for `mode` at `ais` (refused unless `ais` is one).
    pub fn thesis(mode: Mode, ais: f64) -> Result<Self> {
        SelectionParts::thesis(mode, ais).build()
    }

    /// Its parameters, to change some and build again.
    pub fn parts(&self) -> SelectionParts {
        self.parts
    }

    /// The same in mode `mode` (every mode takes every valid setting).
    pub fn with_mode(self, mode: Mode) -> Self {
        Self {
            parts: SelectionParts { mode, ..self.parts },
        }
    }

    /// The same with hold `hold` (every hold is valid).
    pub fn with_hold(self, hold: u32) -> Self {
        Self {
            parts: SelectionParts { hold, ..self.parts },
        }
    }

    pub fn mode(&self) -> Mode {
        self.parts.mode
    }

    pub fn ais(&self) -> f64 {
        self.parts.ais
    }

    pub fn statistic(&self) -> Statistic {
        self.parts.statistic
    }

    pub fn hold(&self) -> u32 {
        self.parts.hold
    }

    pub fn backup_after(&self) -> u32 {
        self.parts.backup_after
    }

    pub fn window(&self) -> usize {
        self.parts.window
    }

    pub fn blend(&self) -> f64 {
        self.parts.blend
    }
}

/// Whether a reading flags its step whatever the intervals say: a missing (non-finite)
/// component in every mode, and a component the estimator skipped (frozen, an outlier) in the
/// modes that act on the estimate (`mode` None: unknown, as in a bag of another version).
pub fn forces_flag(mode: Option<Mode>, invalid_input: bool, skipped: u8) -> bool {
    invalid_input || (skipped > 0 && mode.is_some_and(Mode::needs_estimate))
}

/// Everything one decision exposes (what `/ipiv/diagnostics` publishes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    pub action: usize,
    /// The IPIV network's Q, L, U and U − L per action.
    pub q: [f32; N_ACTIONS],
    pub lower: [f32; N_ACTIONS],
    pub upper: [f32; N_ACTIONS],
    pub width: [f32; N_ACTIONS],
    pub ais: f64,
    /// The statistic the detector tests against the AIS, and its value this step.
    pub detector: Statistic,
    pub statistic: f64,
    /// The detector fired this step (or the input was faulty).
    pub fired: bool,
    /// The noise flag: a firing within the hold that the state estimator did not take for a
    /// clean sensor's ([`Selector::veto`]; the modes that act on the estimate may act on it
    /// unflagged, where the network doubts a clean reading).
    pub flagged: bool,
    /// Consecutive steps the network doubted (a firing within the hold, vetoed or not), up to
    /// and including this one.
    pub consecutive: u32,
    pub mode: Mode,
    pub used: Used,
    /// The state estimate of this step, when the controller runs a filter.
    pub estimate: Option<[f64; 4]>,
    /// The filter restarted from this observation (episode start, or it had diverged).
    pub estimator_reset: bool,
    /// Observation components the filter did not measure (non-finite, frozen, outliers): a
    /// non-finite one flags the step in every mode, the others in the modes that act on the
    /// estimate.
    pub skipped: u8,
    /// The measurement noise's standard deviation per dimension the filter assumed: told, or
    /// estimated online.
    pub noise_std: Option<[f64; 4]>,
    /// The filter's largest innovation this step, in its expected standard deviations
    /// ([`crate::control::Estimate::innovation`]).
    pub innovation: Option<f64>,
    /// What the filter believes of the plant, when it learns its model.
    pub plant: Option<crate::control::PlantBelief>,
    /// The filter's innovation per component ([`crate::control::Estimate::residual`]).
    pub residual: Option<[f64; 4]>,
    /// The sensor monitor's word on the reading, when the controller runs one.
    pub sensor: Option<crate::agent::sensor_monitor::SensorReading>,
}

impl Decision {
    /// See [`is_alternative`].
    pub fn alternative(&self) -> bool {
        is_alternative(self.mode.name(), self.used.name())
    }
}

/// What a selector may ask for besides the IPIV network's evaluation of the observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Alternative {
    /// The vanilla network's Q on the observation.
    Vanilla,
    /// The IPIV network's Q on the state estimate.
    Estimate,
    /// The model-based controller's choice on the state estimate, as a Q with 1 for its
    /// action and 0 for the others.
    Model,
}

/// A PI-triggered action selector.
pub trait ActionSelector {
    /// Chooses the action for one step from the IPIV network's evaluation; `other` is called
    /// only when the mode needs another Q (the vanilla network's, or the one on the estimate).
    fn select(
        &mut self,
        eval: &Evaluation,
        other: &mut dyn FnMut(Alternative) -> Result<[f32; N_ACTIONS]>,
    ) -> Result<Decision>;

    /// Forgets the episode's history.
    fn reset(&mut self);
}

/// The one selector implementation; `mode` picks the rule.
#[derive(Debug, Clone)]
pub struct Selector {
    cfg: SelectionConfig,
    detector: Detector,
    /// Steps since the detector last fired (None: not yet this episode).
    since_fired: Option<u32>,
    /// Steps since it last fired unvetoed: the noise flag's (None: not yet this episode).
    since_noise: Option<u32>,
    consecutive: u32,
    /// PI midpoints of previous steps, newest last (at most `window`).
    history: VecDeque<[f32; N_ACTIONS]>,
    /// The next step fires whatever the intervals say (its input was found faulty).
    forced: bool,
    /// The next step does not fire on the intervals (the sensor was found clean).
    vetoed: bool,
}

impl Selector {
    /// A selector on `cfg` (valid by construction).
    pub fn new(cfg: SelectionConfig) -> Result<Self> {
        Ok(Self {
            cfg,
            detector: Detector::new(cfg.statistic(), cfg.ais()),
            since_fired: None,
            since_noise: None,
            consecutive: 0,
            history: VecDeque::with_capacity(cfg.window()),
            forced: false,
            vetoed: false,
        })
    }

    /// The selection mode.
    pub fn mode(&self) -> Mode {
        self.cfg.mode()
    }

    /// Makes the next step fire (and the flag hold from there): its observation is known to
    /// be faulty — a component missing, frozen or an outlier, as the state estimator found.
    pub fn force_flag(&mut self) {
        self.forced = true;
    }

    /// Makes the next step's firing (the intervals' or a forced one) no noise flag: the state
    /// estimator takes the sensor for clean, so wide intervals are the network's doubt and a
    /// reading past the gate within a clean sensor's noise, not noise. The action is chosen
    /// as without it (acting on the estimate where the network doubts costs nothing on a
    /// clean sensor, and the companion network may do better there); only the flag is not
    /// raised ([`Decision::flagged`]).
    pub fn veto(&mut self) {
        self.vetoed = true;
    }

    fn rolling_q(&self, q: &[f32; N_ACTIONS]) -> [f32; N_ACTIONS] {
        if self.history.is_empty() {
            return *q;
        }
        let n = self.history.len() as f32;
        let w = self.cfg.blend() as f32;
        std::array::from_fn(|i| {
            let avg = self.history.iter().map(|m| m[i]).sum::<f32>() / n;
            w * avg + (1.0 - w) * q[i]
        })
    }
}

impl ActionSelector for Selector {
    fn select(
        &mut self,
        eval: &Evaluation,
        other: &mut dyn FnMut(Alternative) -> Result<[f32; N_ACTIONS]>,
    ) -> Result<Decision> {
        let (lower, upper) = eval.interval.ok_or_else(|| {
            Error::invalid(
                "model",
                "PI-triggered selection needs an IPIV network (it has no interval head)",
            )
        })?;
        let width: [f32; N_ACTIONS] = std::array::from_fn(|i| upper[i] - lower[i]);
        let (statistic, fired) = self.detector.update(&width);
        // both taken every step (a veto or a force is for this step only)
        let (forced, vetoed) = (
            std::mem::take(&mut self.forced),
            std::mem::take(&mut self.vetoed),
        );
        let fired = fired || forced;
        let noise_fired = fired && !vetoed;
        let since = |n: Option<u32>, now: bool| {
            if now {
                Some(0)
            } else {
                n.map(|n| n.saturating_add(1))
            }
        };
        self.since_fired = since(self.since_fired, fired);
        self.since_noise = since(self.since_noise, noise_fired);
        let held = |n: Option<u32>| n.is_some_and(|n| n <= self.cfg.hold());
        // `acting`: the network doubts (its detector fired within the hold) — what the
        // action follows; `flagged`: the same, less what the estimator took for a clean sensor
        let (acting, flagged) = (held(self.since_fired), held(self.since_noise));
        self.consecutive = if acting { self.consecutive + 1 } else { 0 };
        let backup_due = self.consecutive > self.cfg.backup_after();
        let mode = self.cfg.mode();
        let (action, used) = match (acting, mode) {
            (_, Mode::Filtered) | (true, Mode::Estimate) => {
                (argmax(&other(Alternative::Estimate)?), Used::Estimate)
            }
            (false, Mode::Hybrid) => (argmax(&other(Alternative::Vanilla)?), Used::Vanilla),
            (true, Mode::ModelBackup) => (argmax(&other(Alternative::Model)?), Used::Lqr),
            (false, _) | (true, Mode::None | Mode::Hybrid) => (argmax(&eval.q), Used::Ipiv),
            (true, Mode::Backup | Mode::RollingBackup) if backup_due => {
                (argmax(&other(Alternative::Vanilla)?), Used::Backup)
            }
            (true, Mode::Backup) => (argmax(&eval.q), Used::Ipiv),
            (true, Mode::Rolling | Mode::RollingBackup) => {
                (argmax(&self.rolling_q(&eval.q)), Used::Rolling)
            }
        };
        if self.history.len() == self.cfg.window() {
            self.history.pop_front();
        }
        self.history
            .push_back(std::array::from_fn(|i| 0.5 * (upper[i] + lower[i])));
        Ok(Decision {
            action,
            q: eval.q,
            lower,
            upper,
            width,
            ais: self.cfg.ais(),
            detector: self.cfg.statistic(),
            statistic,
            fired,
            flagged,
            consecutive: self.consecutive,
            mode,
            used,
            estimate: None,
            estimator_reset: false,
            skipped: 0,
            noise_std: None,
            innovation: None,
            plant: None,
            residual: None,
            sensor: None,
        })
    }

    fn reset(&mut self) {
        self.detector.reset();
        self.forced = false;
        self.vetoed = false;
        self.since_fired = None;
        self.since_noise = None;
        self.consecutive = 0;
        self.history.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An evaluation with Q, and intervals of the given widths centred on `mid`.
    fn ev(q: [f32; 2], mid: [f32; 2], width: f32) -> Evaluation {
        Evaluation {
            q,
            interval: Some((mid.map(|m| m - width / 2.0), mid.map(|m| m + width / 2.0))),
        }
    }

    fn run(mode: Mode, steps: &[Evaluation]) -> Vec<Decision> {
        let mut s = Selector::new(SelectionConfig::thesis(mode, 10.0).unwrap()).unwrap();
        steps
            .iter()
            .map(|e| s.select(e, &mut |_| Ok([0.0, 1.0])).unwrap()) // backup always says 1
            .collect()
    }

    #[test]
    fn none_only_reports_flags() {
        let d = run(Mode::None, &[ev([1.0, 0.0], [1.0, 0.0], 20.0); 6]);
        assert!(d
            .iter()
            .all(|d| d.flagged && d.action == 0 && d.used == Used::Ipiv));
        assert_eq!(
            d.iter().map(|d| d.consecutive).collect::<Vec<_>>(),
            vec![1, 2, 3, 4, 5, 6]
        );
    }

    #[test]
    fn backup_fires_after_k_plus_one_flagged_steps_and_one_clean_step_resets() {
        let wide = ev([1.0, 0.0], [1.0, 0.0], 20.0);
        let narrow = ev([1.0, 0.0], [1.0, 0.0], 5.0);
        let d = run(Mode::Backup, &[wide, wide, wide, wide, wide, narrow, wide]);
        let used: Vec<Used> = d.iter().map(|d| d.used).collect();
        use Used::*;
        assert_eq!(used, vec![Ipiv, Ipiv, Ipiv, Backup, Backup, Ipiv, Ipiv]);
        assert_eq!(d[3].action, 1);
        assert_eq!(d[5].consecutive, 0);
        assert_eq!(d[6].consecutive, 1);
    }

    #[test]
    fn the_flag_is_strictly_wider_than_the_ais_on_any_action() {
        let mut s = Selector::new(SelectionConfig::thesis(Mode::None, 10.0).unwrap()).unwrap();
        let at = Evaluation {
            q: [0.0; 2],
            interval: Some(([0.0, 0.0], [10.0, 3.0])),
        };
        let over = Evaluation {
            q: [0.0; 2],
            interval: Some(([0.0, 0.0], [1.0, 10.5])),
        };
        assert!(!s.select(&at, &mut |_| unreachable!()).unwrap().flagged);
        assert!(s.select(&over, &mut |_| unreachable!()).unwrap().flagged);
    }

    #[test]
    fn rolling_blends_the_previous_midpoints_as_eq_4_10() {
        // step 1 unflagged, midpoints (10, 0); step 2 flagged with Q = (0, 4):
        // Eq. 4.10 gives 0.5·(10, 0) + 0.5·(0, 4) = (5, 2) → action 0 (raw Q says 1)
        let d = run(
            Mode::Rolling,
            &[
                ev([10.0, 0.0], [10.0, 0.0], 5.0),
                ev([0.0, 4.0], [0.0, 4.0], 20.0),
            ],
        );
        assert_eq!((d[1].used, d[1].action), (Used::Rolling, 0));
        // and the backup network is never consulted in rolling mode
        let mut s = Selector::new(SelectionConfig::thesis(Mode::Rolling, 10.0).unwrap()).unwrap();
        for _ in 0..10 {
            s.select(&ev([0.0, 1.0], [0.0, 1.0], 50.0), &mut |_| unreachable!())
                .unwrap();
        }
    }

    #[test]
    fn rolling_window_averages_w_previous_steps() {
        let mut cfg = SelectionParts::thesis(Mode::Rolling, 10.0);
        cfg.window = 2;
        cfg.blend = 1.0;
        let mut s = Selector::new(cfg.build().unwrap()).unwrap();
        for mid in [[0.0, 0.0], [4.0, 0.0], [0.0, 2.0]] {
            s.select(&ev(mid, mid, 1.0), &mut |_| unreachable!())
                .unwrap();
        }
        // window holds (4, 0) and (0, 2): mean (2, 1) → action 0 although Q says 1
        let d = s
            .select(&ev([0.0, 9.0], [0.0, 9.0], 30.0), &mut |_| unreachable!())
            .unwrap();
        assert_eq!((d.used, d.action), (Used::Rolling, 0));
    }

    #[test]
    fn rolling_backup_rolls_first_then_backs_up() {
        let wide = ev([1.0, 0.0], [1.0, 0.0], 20.0);
        let used: Vec<Used> = run(Mode::RollingBackup, &[wide; 5])
            .iter()
            .map(|d| d.used)
            .collect();
        use Used::*;
        assert_eq!(used, vec![Rolling, Rolling, Rolling, Backup, Backup]);
    }

    /// A vetoed firing (the estimator took the sensor for clean) is acted on as any other,
    /// but raises no noise flag, neither that step nor through the hold; a firing after it,
    /// unvetoed, flags again; a forced one vetoed does not flag either.
    #[test]
    fn a_vetoed_firing_is_acted_on_but_not_flagged() {
        let (wide, narrow) = (
            ev([1.0, 0.0], [1.0, 0.0], 20.0),
            ev([1.0, 0.0], [1.0, 0.0], 5.0),
        );
        let mut cfg = SelectionParts::thesis(Mode::Estimate, 10.0);
        cfg.hold = 2;
        let mut s = Selector::new(cfg.build().unwrap()).unwrap();
        let mut step = |e: &Evaluation, veto: bool, force: bool| {
            if veto {
                s.veto();
            }
            if force {
                s.force_flag();
            }
            let d = s.select(e, &mut |_| Ok([0.0, 1.0])).unwrap();
            (d.fired, d.flagged, d.used)
        };
        use Used::*;
        assert_eq!(step(&wide, true, false), (true, false, Estimate));
        assert_eq!(step(&narrow, false, false), (false, false, Estimate)); // held, unflagged
        assert_eq!(step(&wide, false, false), (true, true, Estimate));
        assert_eq!(step(&narrow, true, false), (false, true, Estimate)); // the hold stands
        assert_eq!(step(&narrow, false, false), (false, true, Estimate));
        assert_eq!(step(&narrow, false, false), (false, false, Ipiv));
        assert_eq!(step(&narrow, true, true), (true, false, Estimate));
        // a veto is for one step, fired or not: the next firing flags
        for _ in 0..3 {
            step(&narrow, false, false);
        }
        assert_eq!(step(&narrow, true, false), (false, false, Ipiv));
        assert_eq!(step(&narrow, false, true), (true, true, Estimate));
    }

    /// A forced flag is for its own step: one on a step the detector also fired does not carry
    /// over to the next (hold 0, so the next step stands on its own).
    #[test]
    fn a_force_on_a_firing_step_is_for_that_step_only() {
        let (wide, narrow) = (
            ev([1.0, 0.0], [1.0, 0.0], 20.0),
            ev([1.0, 0.0], [1.0, 0.0], 5.0),
        );
        let mut s = Selector::new(SelectionConfig::thesis(Mode::Estimate, 10.0).unwrap()).unwrap();
        s.force_flag();
        let d = s.select(&wide, &mut |_| Ok([0.0, 1.0])).unwrap();
        assert!(d.fired && d.flagged);
        let d = s.select(&narrow, &mut |_| Ok([0.0, 1.0])).unwrap();
        assert!(!d.fired && !d.flagged, "{d:?}");
    }

    #[test]
    fn estimate_acts_on_the_estimate_exactly_while_flagged_and_filtered_always() {
        let (wide, narrow) = (
            ev([1.0, 0.0], [1.0, 0.0], 20.0),
            ev([1.0, 0.0], [1.0, 0.0], 5.0),
        );
        let steps = [narrow, wide, wide, narrow];
        for (mode, want) in [
            (
                Mode::Estimate,
                [Used::Ipiv, Used::Estimate, Used::Estimate, Used::Ipiv],
            ),
            (Mode::Filtered, [Used::Estimate; 4]),
        ] {
            let mut s = Selector::new(SelectionConfig::thesis(mode, 10.0).unwrap()).unwrap();
            let d: Vec<Decision> = steps
                .iter()
                .map(|e| {
                    s.select(e, &mut |alt| {
                        assert_eq!(alt, Alternative::Estimate, "{mode}");
                        Ok([0.0, 1.0]) // the estimate says 1, the observation 0
                    })
                    .unwrap()
                })
                .collect();
            assert_eq!(d.iter().map(|d| d.used).collect::<Vec<_>>(), want, "{mode}");
            for d in &d {
                assert_eq!(d.action, usize::from(d.used == Used::Estimate));
                assert_eq!(d.alternative(), d.used == Used::Estimate);
            }
        }
    }

    #[test]
    fn hybrid_acts_with_vanilla_while_unflagged_and_ipiv_while_flagged() {
        let (wide, narrow) = (
            ev([1.0, 0.0], [1.0, 0.0], 20.0),
            ev([1.0, 0.0], [1.0, 0.0], 5.0),
        );
        let mut s = Selector::new(SelectionConfig::thesis(Mode::Hybrid, 10.0).unwrap()).unwrap();
        let d: Vec<Decision> = [narrow, wide, narrow]
            .iter()
            .map(|e| {
                s.select(e, &mut |alt| {
                    assert_eq!(alt, Alternative::Vanilla);
                    Ok([0.0, 1.0])
                })
                .unwrap()
            })
            .collect();
        let got: Vec<(Used, usize, bool)> = d
            .iter()
            .map(|d| (d.used, d.action, d.alternative()))
            .collect();
        assert_eq!(
            got,
            [
                (Used::Vanilla, 1, false),
                (Used::Ipiv, 0, true),
                (Used::Vanilla, 1, false)
            ]
        );
    }

    #[test]
    fn hold_keeps_a_flag_for_that_many_steps_after_the_detector_fired() {
        let (wide, narrow) = (
            ev([1.0, 0.0], [1.0, 0.0], 20.0),
            ev([1.0, 0.0], [1.0, 0.0], 5.0),
        );
        let mut cfg = SelectionParts::thesis(Mode::None, 10.0);
        cfg.hold = 2;
        let mut s = Selector::new(cfg.build().unwrap()).unwrap();
        let flags: Vec<bool> = [narrow, wide, narrow, narrow, narrow, wide, narrow]
            .iter()
            .map(|e| s.select(e, &mut |_| unreachable!()).unwrap().flagged)
            .collect();
        assert_eq!(flags, [false, true, true, true, false, true, true]);
        s.reset();
        assert!(!s.select(&narrow, &mut |_| unreachable!()).unwrap().flagged);
    }

    #[test]
    fn model_backup_hands_flagged_steps_to_the_model_based_controller() {
        let (wide, narrow) = (
            ev([1.0, 0.0], [1.0, 0.0], 20.0),
            ev([1.0, 0.0], [1.0, 0.0], 5.0),
        );
        let mut s =
            Selector::new(SelectionConfig::thesis(Mode::ModelBackup, 10.0).unwrap()).unwrap();
        let got: Vec<(Used, usize, bool)> = [narrow, wide, narrow]
            .iter()
            .map(|e| {
                let d = s
                    .select(e, &mut |alt| {
                        assert_eq!(alt, Alternative::Model);
                        Ok([0.0, 1.0]) // the LQR says 1
                    })
                    .unwrap();
                (d.used, d.action, d.alternative())
            })
            .collect();
        assert_eq!(
            got,
            [
                (Used::Ipiv, 0, false),
                (Used::Lqr, 1, true),
                (Used::Ipiv, 0, false)
            ]
        );
    }

    #[test]
    fn reset_forgets_count_and_history() {
        let mut s = Selector::new(SelectionConfig::thesis(Mode::Backup, 10.0).unwrap()).unwrap();
        for _ in 0..3 {
            s.select(&ev([1.0, 0.0], [1.0, 0.0], 20.0), &mut |_| Ok([0.0, 1.0]))
                .unwrap();
        }
        s.reset();
        let d = s
            .select(&ev([1.0, 0.0], [1.0, 0.0], 20.0), &mut |_| Ok([0.0, 1.0]))
            .unwrap();
        assert_eq!((d.consecutive, d.used), (1, Used::Ipiv));
    }

    #[test]
    fn bad_parameters_and_names_are_rejected_by_name() {
        let mut c = SelectionParts::thesis(Mode::None, 0.0);
        assert!(c.build().unwrap_err().to_string().contains("ais"));
        c.ais = 40.0;
        c.window = 0;
        assert!(c.build().unwrap_err().to_string().contains("window"));
        c.window = 1;
        c.blend = 1.5;
        assert!(c.build().unwrap_err().to_string().contains("blend"));
        // read from text through the same rules
        let text = r#"{"mode":"none","ais":-1,"backup_after":3,"window":1,"blend":0.5}"#;
        let e = serde_json::from_str::<SelectionConfig>(text)
            .unwrap_err()
            .to_string();
        assert!(e.contains("ais"), "{e}");
        let good = SelectionConfig::thesis(Mode::Rolling, 2.5).unwrap();
        let back: SelectionConfig =
            serde_json::from_str(&serde_json::to_string(&good).unwrap()).unwrap();
        assert_eq!(back, good);
        assert!("rolling-avg"
            .parse::<Mode>()
            .unwrap_err()
            .to_string()
            .contains("rolling-avg"));
        assert_eq!(
            "rolling+backup".parse::<Mode>().unwrap(),
            Mode::RollingBackup
        );
    }

    #[test]
    fn a_network_without_intervals_is_an_error_not_a_panic() {
        let mut s = Selector::new(SelectionConfig::thesis(Mode::None, 10.0).unwrap()).unwrap();
        let e = Evaluation {
            q: [0.0; 2],
            interval: None,
        };
        assert!(s.select(&e, &mut |_| unreachable!()).is_err());
    }
}
