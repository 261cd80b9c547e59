//! Messages as earlier versions of `ipiv_msgs` laid them out, so bags recorded by them still
//! read: `Diagnostics` before the detector statistic and the selection's parameters were added
//! (V1: the widest-interval test, K = 3, W = 1, w = 0.5, no hold), and before the filter's noise
//! estimate and skipped components were (V2: none reported), and before the plant flag and the
//! learned model were (V3: no flag, no model), and before the sensor monitor was (V4: none). A payload that does not decode as today's type
//! is tried as these, newest first, and the missing fields are filled so.

use serde::Deserialize;

use crate::wire::msgs::{Diagnostics, Header};

/// `ipiv_msgs/msg/Diagnostics` up to the sensor monitor: today's layout without its ten last
/// fields.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
pub struct DiagnosticsV4 {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    pub q: Vec<f64>,
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    pub width: Vec<f64>,
    pub ais: f64,
    pub detector: String,
    pub statistic: f64,
    pub flagged: bool,
    pub consecutive: u32,
    pub mode: String,
    pub backup_after: u32,
    pub window: u32,
    pub blend: f64,
    pub hold: u32,
    pub controller: String,
    pub used: String,
    pub estimate: Vec<f64>,
    pub estimator_reset: bool,
    pub invalid_input: bool,
    pub action: u8,
    pub noise_std: Vec<f64>,
    pub skipped: u8,
    pub plant_flagged: bool,
    pub plant_model: Vec<f64>,
}

impl From<DiagnosticsV4> for Diagnostics {
    fn from(d: DiagnosticsV4) -> Self {
        Self {
            header: d.header,
            episode: d.episode,
            step: d.step,
            q: d.q,
            lower: d.lower,
            upper: d.upper,
            width: d.width,
            ais: d.ais,
            detector: d.detector,
            statistic: d.statistic,
            flagged: d.flagged,
            consecutive: d.consecutive,
            mode: d.mode,
            backup_after: d.backup_after,
            window: d.window,
            blend: d.blend,
            hold: d.hold,
            controller: d.controller,
            used: d.used,
            estimate: d.estimate,
            estimator_reset: d.estimator_reset,
            invalid_input: d.invalid_input,
            action: d.action,
            noise_std: d.noise_std,
            skipped: d.skipped,
            plant_flagged: d.plant_flagged,
            plant_model: d.plant_model,
            ..Diagnostics::without_monitor()
        }
    }
}

/// `ipiv_msgs/msg/Diagnostics` up to the learned model: today's layout without its two last
/// fields.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
pub struct DiagnosticsV3 {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    pub q: Vec<f64>,
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    pub width: Vec<f64>,
    pub ais: f64,
    pub detector: String,
    pub statistic: f64,
    pub flagged: bool,
    pub consecutive: u32,
    pub mode: String,
    pub backup_after: u32,
    pub window: u32,
    pub blend: f64,
    pub hold: u32,
    pub controller: String,
    pub used: String,
    pub estimate: Vec<f64>,
    pub estimator_reset: bool,
    pub invalid_input: bool,
    pub action: u8,
    pub noise_std: Vec<f64>,
    pub skipped: u8,
}

impl From<DiagnosticsV3> for Diagnostics {
    fn from(d: DiagnosticsV3) -> Self {
        Self {
            header: d.header,
            episode: d.episode,
            step: d.step,
            q: d.q,
            lower: d.lower,
            upper: d.upper,
            width: d.width,
            ais: d.ais,
            detector: d.detector,
            statistic: d.statistic,
            flagged: d.flagged,
            consecutive: d.consecutive,
            mode: d.mode,
            backup_after: d.backup_after,
            window: d.window,
            blend: d.blend,
            hold: d.hold,
            controller: d.controller,
            used: d.used,
            estimate: d.estimate,
            estimator_reset: d.estimator_reset,
            invalid_input: d.invalid_input,
            action: d.action,
            noise_std: d.noise_std,
            skipped: d.skipped,
            plant_flagged: false,
            plant_model: Vec::new(),
            ..Diagnostics::without_monitor()
        }
    }
}

/// `ipiv_msgs/msg/Diagnostics` up to the noise-nobody-announces change: today's layout without
/// its two last fields.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
pub struct DiagnosticsV2 {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    pub q: Vec<f64>,
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    pub width: Vec<f64>,
    pub ais: f64,
    pub detector: String,
    pub statistic: f64,
    pub flagged: bool,
    pub consecutive: u32,
    pub mode: String,
    pub backup_after: u32,
    pub window: u32,
    pub blend: f64,
    pub hold: u32,
    pub controller: String,
    pub used: String,
    pub estimate: Vec<f64>,
    pub estimator_reset: bool,
    pub invalid_input: bool,
    pub action: u8,
}

impl From<DiagnosticsV2> for Diagnostics {
    fn from(d: DiagnosticsV2) -> Self {
        Self {
            header: d.header,
            episode: d.episode,
            step: d.step,
            q: d.q,
            lower: d.lower,
            upper: d.upper,
            width: d.width,
            ais: d.ais,
            detector: d.detector,
            statistic: d.statistic,
            flagged: d.flagged,
            consecutive: d.consecutive,
            mode: d.mode,
            backup_after: d.backup_after,
            window: d.window,
            blend: d.blend,
            hold: d.hold,
            controller: d.controller,
            used: d.used,
            estimate: d.estimate,
            estimator_reset: d.estimator_reset,
            invalid_input: d.invalid_input,
            action: d.action,
            noise_std: Vec::new(),
            skipped: 0,
            plant_flagged: false,
            plant_model: Vec::new(),
            ..Diagnostics::without_monitor()
        }
    }
}

/// `ipiv_msgs/msg/Diagnostics` up to the flags-that-mean-noise change.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
pub struct DiagnosticsV1 {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    pub q: Vec<f64>,
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    pub width: Vec<f64>,
    pub ais: f64,
    pub flagged: bool,
    pub consecutive: u32,
    pub mode: String,
    pub used: String,
    pub estimate: Vec<f64>,
    pub estimator_reset: bool,
    pub invalid_input: bool,
    pub action: u8,
}

impl From<DiagnosticsV1> for DiagnosticsV2 {
    fn from(d: DiagnosticsV1) -> Self {
        let widest = d.width.iter().copied().fold(f64::MIN, f64::max);
        // that version recorded which reference controller acted only as used = lqr
        let controller = if d.used == "lqr" { "lqr" } else { "ipiv" };
        Self {
            header: d.header,
            episode: d.episode,
            step: d.step,
            q: d.q,
            lower: d.lower,
            upper: d.upper,
            width: d.width,
            ais: d.ais,
            detector: "widest".into(),
            statistic: widest,
            flagged: d.flagged,
            consecutive: d.consecutive,
            mode: d.mode,
            backup_after: 3,
            window: 1,
            blend: 0.5,
            hold: 0,
            controller: controller.into(),
            used: d.used,
            estimate: d.estimate,
            estimator_reset: d.estimator_reset,
            invalid_input: d.invalid_input,
            action: d.action,
        }
    }
}

impl From<DiagnosticsV1> for Diagnostics {
    fn from(d: DiagnosticsV1) -> Self {
        DiagnosticsV2::from(d).into()
    }
}
