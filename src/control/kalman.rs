//! A Kalman filter for CartPole's state from noisy observations, driven by the force actually
//! applied, with a measurement covariance matching the noise model. Two process models:
//! - [`Model::Linear`]: the textbook filter on the dynamics linearised at upright and
//!   discretised ([`Physics::linearised_upright`]) — what `lqr+kf`, the model-based ceiling,
//!   uses;
//! - [`Model::Nonlinear`]: an extended Kalman filter — the prediction is CartPole's own step
//!   ([`Physics::step`]), the covariance propagates through its Jacobian at the estimate: the
//!   filter told the physics;
//! - [`Model::Learned`] (the default): no physics — an extended Kalman filter on the state
//!   augmented with the four coefficients of a linear model of the accelerations
//!   ([`crate::control::identify`]), which start from the model identified on the training
//!   plant's transitions and are learnt online from the innovations (a plant unlike the
//!   training one is followed within the episode). Its process noise is what that model left
//!   unexplained in the identification, and the coefficients may drift
//!   ([`PARAM_DRIFT`] of their prior per step) so that a plant that changes is followed too.
//!
//! What the first two assume to know: the cart-pole's physics (Gymnasium's constants), the force applied
//! after every observation (its own commands), and either
//! - the observation noise model ([`KalmanFilter::new`]) — its kind (uniform U(−σ, σ):
//!   variance σ²/3; Gaussian: σ²), σ and the warm-up, during which the observation is exact;
//! - or nothing about the noise ([`KalmanFilter::adaptive`]): it estimates each dimension's
//!   measurement variance from its own innovations over the last [`ADAPTIVE_WINDOW`] steps
//!   (covariance matching on the white part of the innovations: R̂ = ½ mean (ν_t − ν_{t−1})²
//!   − mean P⁻, at least [`MIN_WHITE_SHARE`] of that white part — a prior error that changes
//!   smoothly enters it less than P⁻ says — and at least a rounding to the smallest change
//!   between consecutive readings, s²/12), inflates its prior when the innovations are
//!   correlated in time (a fading memory for a plant unlike its model), skips a component whose
//!   innovation is beyond [`GATE`] standard deviations (an outlier; learnt from only when the
//!   next one is beyond it too, i.e. the noise changed), never measures a component that
//!   repeats its previous reading bit for bit and counts it frozen (a faulty sensor) once the
//!   prediction has left it by more than that smallest change (a quantized sensor repeats while
//!   the state stays within its resolution), so it follows a σ changed at run time within the
//!   window. It doubts its first readings: it starts from a wide measurement variance
//!   ([`FIRST_READING_VARIANCE`]) that it forgets as the window fills, so a noise present from
//!   the first reading is not taken for the state. It says when it takes the sensor for clean
//!   ([`KalmanFilter::sensor_clean`], [`CLEAN_STD`]).
//!
//! Process noise covers the linearisation error only. A non-finite observation component is not
//! measured that step (the prediction stands in for it); an estimate that turns non-finite is
//! reset to the observation and the reset reported.

use std::collections::VecDeque;

use nalgebra::{Matrix4, SMatrix, SVector, Vector4};

use crate::control::identify::{self, LinearModel};
use crate::env::noise::{NoiseKind, NoiseModel};
use crate::env::Physics;

/// Process noise variances [x, ẋ, θ, θ̇] per step of the linear model: its linearisation error
/// at the angles CartPole allows (|θ| ≤ 0.21 rad), ~1e-4 m/s and rad/s on the velocities.
const LINEAR_PROCESS_VARIANCE: [f64; 4] = [1e-10, 1e-8, 1e-10, 1e-8];
/// Process noise variances of the nonlinear model, which is exact: what is left is rounding
/// (the f32 observations), amplified by the unstable pole.
const NONLINEAR_PROCESS_VARIANCE: [f64; 4] = [1e-14, 1e-12, 1e-14, 1e-12];
/// Measurement variance of an exact observation (the f32 rounding of the state).
const EXACT_VARIANCE: f64 = 1e-12;
/// Steps of innovations the adaptive filter estimates its measurement variance from.
pub const ADAPTIVE_WINDOW: usize = 30;
/// The lag-1 autocorrelation of its innovations above which the adaptive filter takes them
/// for a wrong model and inflates its prior (chosen on seeds 9000–9099 among 12 configurations
/// tried; `ipiv tune-filter` scores it and its neighbours there).
pub const FADING_CORRELATION: f64 = 0.7;
/// The largest factor the adaptive filter inflates a prior variance by.
const MAX_FADING: f64 = 1e6;
/// The least share of the innovations' white part the adaptive filter leaves to the
/// measurement, whatever its prior variance claims (without it the estimate could collapse
/// and the filter reject every reading after: chosen among 0.25, 0.5, 0.75 and 0.9 on seeds
/// 9000–9099; `ipiv tune-filter` scores them there).
pub const MIN_WHITE_SHARE: f64 = 0.75;
/// The adaptive filter's outlier gate, in standard deviations of the innovation.
pub const GATE: f64 = 5.0;
/// The learned model's prior uncertainty: the standard deviation of each coefficient at an
/// episode's start, as a share of its identified value (a plant may differ from the training
/// one by this much and more).
pub const PARAM_PRIOR_SHARE: f64 = 0.5;
/// How far the learned coefficients may drift per step (a standard deviation, as a share of
/// their prior value): a plant that changes during an episode.
pub const PARAM_DRIFT: f64 = 1e-3;
/// Process noise variance per step of the learned model's positions (their integration is
/// exact up to rounding).
const LEARNED_POSITION_VARIANCE: f64 = 1e-10;

/// Readings in a row a component that never changed may repeat before it counts as frozen.
const FROZEN_RUN: u32 = 10;

/// The measurement noise's standard deviation (raw state units, each dimension) at or below
/// which the told-nothing filter takes its sensor for clean ([`KalmanFilter::sensor_clean`]):
/// while every dimension's estimate is at or below it and the reading is within the gate of
/// it of the prediction, a firing of the intervals' detector or of the outlier gate is no
/// noise flag (the modes that act on the estimate; [`crate::agent::selection::Selector::veto`]).
/// 1 cm and 0.01 rad: a sixth of the thesis's smallest noise (σ = 0.1, uniform: standard
/// deviation 0.058), over twenty times a 1 mm or 12-bit sensor's rounding (0.0003, 0.0004).
pub const CLEAN_STD: f64 = 0.01;

/// How much the adaptive filter doubts its first readings: the measurement variance it starts
/// from (per dimension), forgotten linearly as its window of innovations fills. Without it the
/// first reading was taken for the state and a noise present from power-on was learnt too late
/// (the LQR on it, σ = 0.5 from the first reading: 144.7 on the tuning seeds 9000–9099, 499.7
/// with it). Chosen on those seeds among 0, 0.01, 0.03, 0.1, 0.3, 1 and 3 (`ipiv tune-filter`:
/// 0.1 to 3 score alike). It fades with the innovations recorded per dimension, so a component
/// that is missing or skipped keeps it longer.
pub const FIRST_READING_VARIANCE: f64 = 0.3;

/// The told-nothing filter's adaptation constants (the shipped ones: [`Adaptation::SHIPPED`];
/// `ipiv tune-filter` scores others on the tuning seeds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Adaptation {
    /// Steps of innovations the noise variance is estimated from.
    pub window: usize,
    /// The innovations' lag-1 autocorrelation above which the prior is inflated.
    pub fading_correlation: f64,
    /// The least share of the innovations' white part left to the measurement.
    pub min_white_share: f64,
    /// The outlier gate, in standard deviations of the innovation.
    pub gate: f64,
    /// How much the first readings are doubted: a measurement variance the estimate starts
    /// from and forgets over the first window (0: the first reading is taken for the state).
    pub first_reading_variance: f64,
    /// The learned model's coefficients' standard deviation at the start, as a share of
    /// their prior ([`PARAM_PRIOR_SHARE`]).
    pub param_prior_share: f64,
    /// How far they may drift per step, as a share of their prior ([`PARAM_DRIFT`]).
    pub param_drift: f64,
    /// When two readings in a row are beyond the gate (the noise changed), the learned
    /// filter's noise estimate starts over from the first-reading doubt (chosen on the
    /// filter-tuning seeds 9000–9499: the main job after the warm-up at σ = 0.2 … 0.5 scored
    /// 500 / 500 / 498.4 / 497.5 with it, 499.2 / 497.5 / 491.7 / 485.4 without).
    pub relearn_on_change: bool,
    /// The noise's standard deviation at or below which the sensor counts as clean
    /// ([`CLEAN_STD`]; 0: never).
    pub clean_std: f64,
}

impl Adaptation {
    pub const SHIPPED: Self = Self {
        window: ADAPTIVE_WINDOW,
        fading_correlation: FADING_CORRELATION,
        min_white_share: MIN_WHITE_SHARE,
        gate: GATE,
        first_reading_variance: FIRST_READING_VARIANCE,
        param_prior_share: PARAM_PRIOR_SHARE,
        param_drift: PARAM_DRIFT,
        relearn_on_change: true,
        clean_std: CLEAN_STD,
    };
}

impl Default for Adaptation {
    fn default() -> Self {
        Self::SHIPPED
    }
}

/// The adaptive filter's noise estimate: per dimension, the last [`Adaptation::window`]
/// innovations and prior variances.
#[derive(Debug, Clone, Default)]
struct Adaptive {
    constants: Adaptation,
    nu: [VecDeque<f64>; 4],
    prior: [VecDeque<f64>; 4],
    /// The previous observation, to see a frozen component.
    last_z: Option<[f32; 4]>,
    /// The last [`Adaptation::window`] readings of each component that differed from the one
    /// before: the smallest gap between any two of them is a quantized sensor's resolution (all
    /// its readings lie on one grid), or (a continuous one) near 0.
    readings: [VecDeque<f64>; 4],
    /// The last [`Adaptation::window`] changes of each component between consecutive readings
    /// (those that changed): their smallest is a quantized sensor's resolution, but for a
    /// velocity under CartPole's bang-bang force the change one step's force makes (~0.2).
    changes: [VecDeque<f64>; 4],
    /// Readings in a row each component has repeated.
    run: [u32; 4],
    /// Whether each component's previous innovation was beyond the gate.
    gated: [bool; 4],
    /// Whether the last reading was within the gate of a clean sensor's noise
    /// ([`Adaptation::clean_std`]) of the prediction in every component.
    quiet: bool,
    /// Components skipped as outliers or frozen, over the filter's life.
    rejected: u64,
}

/// The variance of a rounding to a grid of step `s`, s²/12 (0 for no grid: `s` infinite).
fn rounding_variance(s: f64) -> f64 {
    if s.is_finite() {
        s * s / 12.0
    } else {
        0.0
    }
}

impl Adaptive {
    /// The measurement variance of dimension `i`: the white part of its innovations — half
    /// the mean squared difference of consecutive ones, which a prediction error that changes
    /// smoothly (a wrong model) hardly enters — less the prior variance, but at least
    /// [`MIN_WHITE_SHARE`] of that white part, and at least [`Self::change_floor`].
    fn variance(&self, i: usize) -> f64 {
        self.white(i).max(self.change_floor(i)).max(EXACT_VARIANCE)
    }

    /// What the innovations say of the sensor alone: the white part, at least the rounding
    /// to the sensor's resolution ([`Self::rounding`]) but without [`Self::change_floor`].
    fn sensor_variance(&self, i: usize) -> f64 {
        self.white(i).max(self.rounding(i)).max(EXACT_VARIANCE)
    }

    /// The white part of dimension `i`'s innovations (see [`Self::variance`]), at least the
    /// first readings' doubt.
    fn white(&self, i: usize) -> f64 {
        let nu = &self.nu[i];
        // the first readings' doubt, forgotten as the window fills
        let doubt = self.constants.first_reading_variance
            * (1.0 - nu.len() as f64 / self.constants.window.max(1) as f64).max(0.0);
        if nu.len() < 2 {
            return doubt;
        }
        let n = (nu.len() - 1) as f64;
        let d2: f64 = nu
            .iter()
            .zip(nu.iter().skip(1))
            .map(|(a, b)| (b - a).powi(2))
            .sum::<f64>()
            / n;
        (d2 / 2.0 - self.prior_mean(i))
            .max(self.constants.min_white_share * d2 / 2.0)
            .max(doubt)
    }

    /// How much this step's prior variance `prior` of dimension `i` must grow to explain its
    /// innovations beyond the measurement variance (≥ 1: a fading-memory factor). Only when
    /// the innovations are correlated from step to step beyond [`FADING_CORRELATION`] — a
    /// wrong model, whose prediction errors change smoothly; white noise that has just grown
    /// is the measurement variance's to learn, not the model's. `r`: dimension `i`'s
    /// measurement variance, [`Self::variance`]. Against this step's prior, not the window's:
    /// a prior already inflated (and not shrunk since, the gate having skipped the reading) is
    /// not inflated again.
    fn fading(&self, i: usize, r: f64, prior: f64) -> f64 {
        let nu = &self.nu[i];
        let n = nu.len();
        if n < 2 {
            return 1.0;
        }
        let c0: f64 = nu.iter().map(|v| v * v).sum::<f64>() / n as f64;
        let c1: f64 = nu
            .iter()
            .zip(nu.iter().skip(1))
            .map(|(a, b)| a * b)
            .sum::<f64>()
            / (n - 1) as f64;
        if c1 <= self.constants.fading_correlation * c0 || c0 <= r + prior {
            return 1.0;
        }
        ((c0 - r) / prior.max(EXACT_VARIANCE)).clamp(1.0, MAX_FADING)
    }

    /// Forgets what it learnt (the count of rejected readings stays).
    fn restart(&mut self) {
        *self = Self {
            rejected: self.rejected,
            constants: self.constants,
            ..Self::default()
        };
    }

    /// The smallest gap between the last window of distinct readings of component `i`: the
    /// sensor's resolution (∞ before it changed).
    fn resolution(&self, i: usize) -> f64 {
        let mut v: Vec<f64> = self.readings[i].iter().copied().collect();
        v.sort_by(f64::total_cmp);
        v.windows(2)
            .map(|w| w[1] - w[0])
            .filter(|&d| d > 0.0)
            .fold(f64::INFINITY, f64::min)
    }

    /// The smallest change between consecutive readings component `i` has shown over the
    /// last window of changes (∞ before it changed).
    fn min_step(&self, i: usize) -> f64 {
        self.changes[i]
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min)
    }

    /// The variance of a rounding to the sensor's resolution s, s²/12: what a quantized
    /// sensor's readings are at least off by, however still the state (0 before it changed;
    /// negligible for a continuous sensor).
    fn rounding(&self, i: usize) -> f64 {
        rounding_variance(self.resolution(i))
    }

    /// The measurement variance's floor: a rounding to the smallest change between
    /// consecutive readings, s²/12. For a quantized sensor that is its resolution; for a
    /// velocity under the bang-bang force it is the change of one step's force, so the learned
    /// filter never takes a velocity reading for closer than that. The floor was meant as the
    /// rounding alone; measured without it (the resolution instead) on the tuning seeds
    /// 9000–9029, σ = 0.3, the learned coefficients grow confident enough on the clean warm-up's
    /// velocities that the plant flag fires on the training plant (188 of 500 steps an
    /// episode, return 421.3 against 500), so it stays.
    fn change_floor(&self, i: usize) -> f64 {
        rounding_variance(self.min_step(i))
    }

    /// Whether each component of `z` repeats the previous reading bit for bit (and keeps
    /// those that do not, and their changes, to learn the sensor's resolution).
    fn repeats(&mut self, z: &[f32; 4]) -> [bool; 4] {
        let last = self.last_z.replace(*z);
        let repeats: [bool; 4] = std::array::from_fn(|i| match last {
            Some(l) if l[i].to_bits() == z[i].to_bits() => true,
            Some(l) => {
                let (z, l) = (f64::from(z[i]), f64::from(l[i]));
                let window = self.constants.window.max(2);
                let d = (z - l).abs();
                if d.is_finite() && d > 0.0 {
                    let changes = &mut self.changes[i];
                    while changes.len() >= window {
                        changes.pop_front();
                    }
                    changes.push_back(d);
                }
                if z.is_finite() {
                    let readings = &mut self.readings[i];
                    if readings.is_empty() && l.is_finite() {
                        readings.push_back(l);
                    }
                    while readings.len() >= window {
                        readings.pop_front();
                    }
                    readings.push_back(z);
                }
                false
            }
            None => false,
        });
        for (run, repeated) in self.run.iter_mut().zip(repeats) {
            *run = if repeated { *run + 1 } else { 0 };
        }
        repeats
    }

    fn record(&mut self, i: usize, nu: f64, prior: f64) {
        if !(nu.is_finite() && prior.is_finite()) {
            return; // an absurd reading teaches nothing
        }
        while self.nu[i].len() >= self.constants.window.max(2) {
            self.nu[i].pop_front();
            self.prior[i].pop_front();
        }
        self.nu[i].push_back(nu);
        self.prior[i].push_back(prior);
    }

    /// The mean prior variance of dimension `i` over the window.
    fn prior_mean(&self, i: usize) -> f64 {
        let p = &self.prior[i];
        p.iter().sum::<f64>() / p.len().max(1) as f64
    }
}

/// Whether a noise estimate `std` has followed a rise to `truth` (within a factor 2) — the
/// criterion the adaptation figures use.
pub fn noise_followed(std: f64, truth: f64) -> bool {
    (truth / 2.0..=truth * 2.0).contains(&std)
}

/// Whether a noise estimate `std` has followed the noise of scale `truth` going away (below a
/// tenth of it).
pub fn noise_gone(std: f64, truth: f64) -> bool {
    std < truth / 10.0
}

/// What a filter is told about the observation noise: nothing (it estimates it online), or σ.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum KfSigma {
    /// Told nothing: [`KalmanFilter::adaptive`].
    #[default]
    Auto,
    /// Told σ (with the noise kind and warm-up given beside it).
    Told(f64),
}

impl std::fmt::Display for KfSigma {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Auto => f.write_str("auto"),
            Self::Told(s) => f.write_str(&crate::error::shown(*s)),
        }
    }
}

impl std::str::FromStr for KfSigma {
    type Err = crate::error::Error;
    fn from_str(s: &str) -> crate::error::Result<Self> {
        if s == "auto" {
            return Ok(Self::Auto);
        }
        match s.parse::<f64>() {
            Ok(v) if crate::env::noise::is_sigma(v) => Ok(Self::Told(v)),
            _ => Err(crate::error::Error::invalid(
                "kf-sigma",
                format!(
                    "{s:?} (expected auto, or a noise scale σ in {})",
                    crate::env::noise::sigma_range()
                ),
            )),
        }
    }
}

impl From<KfSigma> for String {
    fn from(k: KfSigma) -> String {
        k.to_string()
    }
}

impl TryFrom<String> for KfSigma {
    type Error = crate::error::Error;
    fn try_from(s: String) -> crate::error::Result<Self> {
        s.parse()
    }
}

impl KfSigma {
    /// The filter with process model `model` this says, assuming noise of `kind` after
    /// `warmup` clean steps when told σ.
    pub fn filter(
        self,
        model: Model,
        kind: NoiseKind,
        warmup: u32,
    ) -> crate::error::Result<KalmanFilter> {
        Ok(match self {
            // told nothing, it keeps the kind and warm-up a later told σ would assume
            Self::Auto => {
                KalmanFilter::adaptive_keeping(model, NoiseModel::new(kind, 0.0, warmup)?)
            }
            Self::Told(s) => KalmanFilter::new(model, NoiseModel::new(kind, s, warmup)?),
        })
    }
}

/// What a filter is told and the process model it runs: enough to build it, as a run plan
/// carries it to the policy node.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterSpec {
    /// Told nothing (auto) or σ.
    pub sigma: KfSigma,
    /// The noise kind it assumes when told σ.
    pub noise: NoiseKind,
    pub model: Model,
    /// The clean steps at an episode's start it assumes when told σ.
    pub warmup: u32,
}

impl FilterSpec {
    /// The filter, with process model `model` instead of its own.
    pub fn filter_with(&self, model: Model) -> crate::error::Result<KalmanFilter> {
        self.sigma.filter(model, self.noise, self.warmup)
    }

    /// The filter.
    pub fn filter(&self) -> crate::error::Result<KalmanFilter> {
        self.filter_with(self.model)
    }
}

/// The process model of a filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, strum::IntoStaticStr, strum::VariantArray)]
#[strum(serialize_all = "kebab-case")]
pub enum Model {
    /// Linearised at upright (the classic KF).
    Linear,
    /// CartPole's nonlinear step (an EKF told the physics).
    Nonlinear,
    /// A linear model of the accelerations learnt online from the training plant's (an EKF on
    /// the state and the model's coefficients; no physics).
    #[default]
    Learned,
}

crate::names::named_enum!(Model, "filter model", "filter model");

/// One step's estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The filtered state [x, ẋ, θ, θ̇].
    pub state: [f64; 4],
    /// The filter was (re)started from this observation: the episode's first step, or the
    /// estimate had turned non-finite.
    pub reset: bool,
    /// Observation components it did not measure: non-finite, or (adaptive filter) frozen or
    /// beyond the outlier gate.
    pub skipped: u8,
    /// The largest innovation among the finite components it tested (a repeat is not tested),
    /// in standard deviations of the innovation it expected (prior and measurement variance):
    /// what the outlier gate compares with [`Adaptation::gate`]. None when it predicted nothing
    /// (an episode's start, an exact reading) or no component was tested; after a divergence
    /// it is the innovation that led there (possibly not finite).
    pub innovation: Option<f64>,
    /// Each component's innovation z − x̂⁻ in the observation's own units (NaN where it was not
    /// tested: not finite, a repeat, or nothing predicted): what a monitor of the sensor
    /// compares with the sensor's own normal ([`crate::agent::sensor_monitor`]).
    pub residual: [f64; 4],
}

/// The filter; one per controller, [`KalmanFilter::reset`] at every episode start.
#[derive(Debug, Clone)]
pub struct KalmanFilter {
    a: Matrix4<f64>,
    b: Vector4<f64>,
    q: Matrix4<f64>,
    model: Model,
    noise: NoiseModel,
    /// The estimate after the last observation, and its covariance.
    x: Option<(Vector4<f64>, Matrix4<f64>)>,
    /// The force applied since the last observation.
    force: f64,
    /// Resets after a non-finite estimate, over the filter's life.
    pub divergences: u64,
    /// Told nothing about the noise: the online estimate of it (None: told `noise`).
    adaptive: Option<Adaptive>,
    /// [`Model::Nonlinear`]'s physics (Gymnasium's; the oracle is told the true plant's).
    physics: crate::env::Params,
    /// [`Model::Learned`]: the model it starts from, and its estimate of the state augmented
    /// with the model's coefficients, with their joint covariance (instead of `x`).
    prior: LinearModel,
    augmented: Option<(SVector<f64, 8>, SMatrix<f64, 8, 8>)>,
    /// What the state is known to start from at the next start (standard deviations around
    /// rest, upright at the origin: [`Self::expect_start`]); taken by that start.
    start_prior: Option<[f64; 4]>,
}

/// What the learned filter believes of the plant: the coefficients `[a_x, b_x, a_θ, b_θ]`
/// (see [`LinearModel`]), their standard deviations, and those it started from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantBelief {
    pub coef: [f64; 4],
    pub std: [f64; 4],
    pub prior: [f64; 4],
}

/// How far (a share of the prior) a learned coefficient must have moved for the plant flag:
/// beyond it the plant is not the model it trained on. Also the ground truth's tolerance
/// ([`crate::control::identify::differs`]).
pub const PLANT_TOLERANCE: f64 = 0.15;
/// How sure the learned filter must be of the move: beyond the tolerance by this many of the
/// coefficient's standard deviations (a coefficient the episode does not excite stays
/// uncertain and raises nothing).
pub const PLANT_SIGNIFICANCE: f64 = 3.0;

impl PlantBelief {
    /// The plant flag: a coefficient has moved beyond [`PLANT_TOLERANCE`] of its prior, by
    /// [`PLANT_SIGNIFICANCE`] standard deviations.
    pub fn departs(&self) -> bool {
        (0..4).any(|j| {
            let p = self.prior[j].abs();
            (self.coef[j] - self.prior[j]).abs()
                > PLANT_TOLERANCE * p + PLANT_SIGNIFICANCE * self.std[j]
        })
    }
}

impl KalmanFilter {
    /// A filter with process model `model` for observations perturbed by `noise`.
    pub fn new(model: Model, noise: NoiseModel) -> Self {
        let (a, b) = Physics::linearised_upright();
        Self {
            a: Matrix4::from_fn(|i, j| a[i][j]),
            b: Vector4::from(b),
            q: Matrix4::from_diagonal(&Vector4::from(match model {
                // the learned model keeps its own ([`Self::learned_process`])
                Model::Linear | Model::Learned => LINEAR_PROCESS_VARIANCE,
                Model::Nonlinear => NONLINEAR_PROCESS_VARIANCE,
            })),
            model,
            noise,
            x: None,
            force: 0.0,
            divergences: 0,
            adaptive: None,
            prior: *identify::nominal(),
            augmented: None,
            physics: crate::env::Params::GYMNASIUM,
            start_prior: None,
        }
    }

    /// The next start of the estimate (the next observation with no estimate before it) is
    /// known to be near rest, upright at the origin: each component within `std` of 0 (a
    /// plant reset to CartPole-v1's start, whose uniform ±0.05 has std 0.05/√3). That start
    /// fuses the reading with this prior instead of taking the reading as it is, so a first
    /// reading far off under heavy noise does not start the estimate there. Kept over
    /// [`Self::reset`]; used once.
    pub fn expect_start(&mut self, std: [f64; 4]) {
        self.start_prior = Some(std);
    }

    /// The start from reading `z` with variances `r`: the reading, or its fusion with the
    /// start prior if one is expected (taken), per component; (estimate, variance).
    fn start_from(&mut self, z: f64, r: f64, i: usize) -> (f64, f64) {
        let z = if z.is_finite() { z } else { 0.0 };
        match self.start_prior {
            Some(std) => {
                let s2 = std[i] * std[i];
                (z * s2 / (s2 + r), s2 * r / (s2 + r))
            }
            None => (z, r),
        }
    }

    /// Tells [`Model::Nonlinear`] the plant's physics (the oracle; others ignore it).
    pub fn set_physics(&mut self, physics: crate::env::Params) {
        self.physics = physics;
    }

    /// A filter with process model `model` told nothing about the noise: it estimates the
    /// measurement variance online (see the module's description).
    pub fn adaptive(model: Model) -> Self {
        Self::adaptive_keeping(model, NoiseModel::none())
    }

    /// [`Self::adaptive`], keeping `noise`'s kind and warm-up for a σ told later.
    fn adaptive_keeping(model: Model, noise: NoiseModel) -> Self {
        Self {
            adaptive: Some({
                let mut a = Adaptive::default();
                a.restart();
                a
            }),
            ..Self::new(model, noise)
        }
    }

    /// The filter told nothing with other adaptation constants (a filter told σ ignores them).
    pub fn with_adaptation(mut self, constants: Adaptation) -> Self {
        if let Some(a) = self.adaptive.as_mut() {
            a.constants = constants;
        }
        self
    }

    /// Whether it estimates the noise itself.
    pub fn is_adaptive(&self) -> bool {
        self.adaptive.is_some()
    }

    /// The noise model it was told (σ = 0 for an adaptive filter, which is told nothing; its
    /// kind and warm-up are what a σ told later would assume).
    pub fn noise(&self) -> NoiseModel {
        self.noise
    }

    /// The measurement noise's standard deviation per dimension that it assumes for the
    /// observation of step `t`: told, or estimated from the innovations so far (after an
    /// observation: including that observation's).
    pub fn noise_std(&self, t: u32) -> [f64; 4] {
        std::array::from_fn(|i| self.variance(t, i).sqrt())
    }

    /// Whether a told-nothing filter takes its sensor for clean after its last reading: every
    /// dimension's
    /// estimated noise at or below [`Adaptation::clean_std`] (the first readings' doubt
    /// counts: not before the window has seen enough), and this step's reading within the
    /// gate of that noise of the prediction in every component (where a noise that has just
    /// begun shows first, but not always: at σ = 0.1 a first noisy reading is that close
    /// about one step in sixteen). A reading the filter skipped (past the gate, frozen) within
    /// that distance is no sign of a faulty sensor either. Always false when told the noise.
    pub fn sensor_clean(&self) -> bool {
        self.adaptive.as_ref().is_some_and(|a| {
            let c = a.constants.clean_std;
            a.quiet && (0..4).all(|i| a.sensor_variance(i) <= c * c)
        })
    }

    /// Step `t` passed without an observation (it was lost): the estimate is predicted through
    /// it with the force last applied, which the plant held. Before an episode's first
    /// observation there is nothing to predict.
    pub fn missed(&mut self, t: u32) {
        if self.x.is_none() && self.augmented.is_none() {
            return;
        }
        // A frozen sensor is told by its reading repeating: a step without one changes that
        // comparison's reference for nobody.
        let last = self.adaptive.as_ref().and_then(|a| a.last_z);
        if self.observe(t, &[f32::NAN; 4]).reset {
            // The prediction diverged, and there is no reading to restart from: the next
            // observation starts the estimate afresh.
            self.x = None;
            self.augmented = None;
        }
        if let Some(a) = self.adaptive.as_mut() {
            a.last_z = last;
        }
    }

    /// Observation components skipped by the adaptive filter as outliers or frozen.
    pub fn rejected(&self) -> u64 {
        self.adaptive.as_ref().map_or(0, |a| a.rejected)
    }

    /// Its process model.
    pub fn model(&self) -> Model {
        self.model
    }

    /// The predicted state after `force` from `x`, and the Jacobian of that step.
    fn predict(&self, x: &Vector4<f64>, force: f64) -> (Vector4<f64>, Matrix4<f64>) {
        match self.model {
            // the learned model predicts the augmented state ([`Self::predict_learned`])
            Model::Linear | Model::Learned => (self.a * x + self.b * force, self.a),
            Model::Nonlinear => {
                let s: [f64; 4] = (*x).into();
                let next = Vector4::from(self.physics.step(s, force));
                // Central differences: the step is smooth and cheap.
                let h = 1e-6;
                let jac = Matrix4::from_fn(|i, j| {
                    let (mut plus, mut minus) = (s, s);
                    plus[j] += h;
                    minus[j] -= h;
                    (self.physics.step(plus, force)[i] - self.physics.step(minus, force)[i])
                        / (2.0 * h)
                });
                (next, jac)
            }
        }
    }

    /// The learned model's prediction of the augmented state after `force`, and its Jacobian.
    fn predict_learned(x: &SVector<f64, 8>, force: f64) -> (SVector<f64, 8>, SMatrix<f64, 8, 8>) {
        use crate::env::TAU;
        let (th, c) = (x[2], [x[4], x[5], x[6], x[7]]);
        let mut next = *x;
        next[0] = x[0] + TAU * x[1];
        next[1] = x[1] + TAU * (c[0] * th + c[1] * force);
        next[2] = x[2] + TAU * x[3];
        next[3] = x[3] + TAU * (c[2] * th + c[3] * force);
        let mut jac = SMatrix::<f64, 8, 8>::identity();
        jac[(0, 1)] = TAU;
        jac[(1, 2)] = TAU * c[0];
        jac[(1, 4)] = TAU * th;
        jac[(1, 5)] = TAU * force;
        jac[(2, 3)] = TAU;
        jac[(3, 2)] = TAU * c[2];
        jac[(3, 6)] = TAU * th;
        jac[(3, 7)] = TAU * force;
        (next, jac)
    }

    /// The learned model's process noise: the identification's residuals on the velocities,
    /// the coefficients' drift.
    fn learned_process(&self) -> SMatrix<f64, 8, 8> {
        let m = &self.prior;
        let drift = self.constants().param_drift;
        let mut q = [LEARNED_POSITION_VARIANCE; 8];
        q[1] = m.residual[0].max(LEARNED_POSITION_VARIANCE);
        q[3] = m.residual[1].max(LEARNED_POSITION_VARIANCE);
        for j in 0..4 {
            q[4 + j] = (drift * m.coef[j]).powi(2);
        }
        SMatrix::from_diagonal(&SVector::from(q))
    }

    /// The learned filter's start at observation `z` with measurement variances `r`: the
    /// coefficients (and their covariance) `coef`, or the prior's.
    fn start_learned(
        &self,
        z: &Vector4<f64>,
        r: &[f64; 4],
        coef: Option<(SVector<f64, 4>, SMatrix<f64, 4, 4>)>,
    ) -> (SVector<f64, 8>, SMatrix<f64, 8, 8>) {
        let share = self.constants().param_prior_share;
        let (c, pc) = coef.unwrap_or_else(|| {
            let c = SVector::from(self.prior.coef);
            let pc = SMatrix::from_diagonal(&c.map(|v| (share * v).powi(2)));
            (c, pc)
        });
        let mut x = SVector::<f64, 8>::zeros();
        let mut p = SMatrix::<f64, 8, 8>::zeros();
        for i in 0..4 {
            x[i] = if z[i].is_finite() { z[i] } else { 0.0 };
            p[(i, i)] = r[i];
            x[4 + i] = c[i];
        }
        p.fixed_view_mut::<4, 4>(4, 4).copy_from(&pc);
        (x, p)
    }

    /// Its adaptation constants (the shipped ones for a filter told σ).
    fn constants(&self) -> Adaptation {
        self.adaptive
            .as_ref()
            .map_or(Adaptation::SHIPPED, |a| a.constants)
    }

    /// What the learned filter believes of the plant (None: another model, or no
    /// observation yet this episode).
    pub fn plant_belief(&self) -> Option<PlantBelief> {
        let (x, p) = self.augmented.as_ref()?;
        Some(PlantBelief {
            coef: std::array::from_fn(|j| x[4 + j]),
            std: std::array::from_fn(|j| p[(4 + j, 4 + j)].max(0.0).sqrt()),
            prior: self.prior.coef,
        })
    }

    /// Forgets the episode (an adaptive filter also its noise estimate, so that an episode
    /// does not depend on the one before).
    pub fn reset(&mut self) {
        self.x = None;
        self.augmented = None;
        self.force = 0.0;
        if let Some(a) = self.adaptive.as_mut() {
            a.restart();
        }
    }

    /// Records the force applied after the latest observation (±10 N).
    pub fn applied(&mut self, force: f64) {
        self.force = force;
    }

    /// The measurement variance of component `i` of the observation at step `t`.
    fn variance(&self, t: u32, i: usize) -> f64 {
        if let Some(a) = &self.adaptive {
            return a.variance(i);
        }
        if !self.noise.is_noisy_step(t) {
            return EXACT_VARIANCE;
        }
        let s = self.noise.sigma();
        match self.noise.kind() {
            NoiseKind::Uniform => s * s / 3.0,
            NoiseKind::Gaussian => s * s,
        }
        .max(EXACT_VARIANCE)
    }

    /// Takes the observation of step `t` (after the force recorded by [`Self::applied`]) and
    /// returns the estimate of the true state.
    pub fn observe(&mut self, t: u32, z32: &[f32; 4]) -> Estimate {
        let z = Vector4::from(z32.map(f64::from));
        let r: [f64; 4] = std::array::from_fn(|i| self.variance(t, i));
        let frozen: [bool; 4] = match self.adaptive.as_mut() {
            Some(a) => a.repeats(z32),
            None => [false; 4],
        };
        let exact = self.adaptive.is_none()
            && !self.noise.is_noisy_step(t)
            && z.iter().all(|v| v.is_finite());
        let nonfinite = z.iter().filter(|v| !v.is_finite()).count() as u8;
        if self.model == Model::Learned {
            return self.observe_learned(&z, &r, &frozen, nonfinite);
        }
        let (x, p) = match self.x {
            Some(xp) if !exact => xp,
            // The episode's first observation, or an exact one (warm-up, σ = 0): the estimate
            // is the observation itself (fused with the start prior, if one is expected, at a
            // start).
            previous => {
                let (mut x, mut v) = (Vector4::zeros(), Vector4::zeros());
                for i in 0..4 {
                    (x[i], v[i]) = if previous.is_none() {
                        self.start_from(z[i], r[i], i)
                    } else {
                        (if z[i].is_finite() { z[i] } else { 0.0 }, r[i])
                    };
                }
                if previous.is_none() {
                    self.start_prior = None;
                }
                let p = Matrix4::from_diagonal(&v);
                self.x = Some((x, p));
                return Estimate {
                    state: x.into(),
                    reset: previous.is_none(),
                    skipped: nonfinite,
                    innovation: None,
                    residual: [f64::NAN; 4],
                };
            }
        };
        // Predict with the force applied, then update on the finite components only.
        let (x_prior, f) = self.predict(&x, self.force);
        let p = f * p * f.transpose() + self.q;
        let (x, p, skipped, innovation, residual) =
            update(self.adaptive.as_mut(), x_prior, p, &z, &r, &frozen, false);
        if x.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite()) {
            self.x = Some((x, p));
            return Estimate {
                state: x.into(),
                reset: false,
                skipped,
                innovation,
                residual,
            };
        }
        let r0 = self.diverged(&r);
        let x = z.map(|v| if v.is_finite() { v } else { 0.0 });
        let p = Matrix4::from_diagonal(&Vector4::from(r0));
        self.x = Some((x, p));
        Estimate {
            state: x.into(),
            reset: true,
            skipped,
            innovation,
            residual,
        }
    }

    /// The estimate turned non-finite: counts it, and returns the measurement variances to
    /// restart from — `r` (told), or (told nothing) those of a noise estimate started anew:
    /// what it learnt led here, so it learns again from the first readings' doubt.
    fn diverged(&mut self, r: &[f64; 4]) -> [f64; 4] {
        self.divergences += 1;
        match self.adaptive.as_mut() {
            Some(a) => {
                a.restart();
                std::array::from_fn(|i| a.variance(i))
            }
            None => *r,
        }
    }

    /// [`Self::observe`] for the learned model: the same predict-and-update on the state
    /// augmented with the model's coefficients.
    fn observe_learned(
        &mut self,
        z: &Vector4<f64>,
        r: &[f64; 4],
        frozen: &[bool; 4],
        nonfinite: u8,
    ) -> Estimate {
        let head = |x: &SVector<f64, 8>| -> [f64; 4] { std::array::from_fn(|i| x[i]) };
        let (x, p) = match self.augmented {
            // An exact observation (warm-up, σ = 0) is measured with the exact variance, so
            // the model still learns from it.
            Some(xp) => xp,
            // The episode's first observation: the state is the observation itself.
            previous => {
                let coef = previous.map(|(x, p)| {
                    (
                        x.fixed_rows::<4>(4).into_owned(),
                        p.fixed_view::<4, 4>(4, 4).into_owned(),
                    )
                });
                let mut xp = self.start_learned(z, r, coef);
                if previous.is_none() && self.start_prior.is_some() {
                    for i in 0..4 {
                        (xp.0[i], xp.1[(i, i)]) = self.start_from(z[i], r[i], i);
                    }
                    self.start_prior = None;
                }
                self.augmented = Some(xp);
                return Estimate {
                    state: head(&xp.0),
                    reset: previous.is_none(),
                    skipped: nonfinite,
                    innovation: None,
                    residual: [f64::NAN; 4],
                };
            }
        };
        let (x_prior, f) = Self::predict_learned(&x, self.force);
        let p = f * p * f.transpose() + self.learned_process();
        let (x, p, skipped, innovation, residual) =
            update(self.adaptive.as_mut(), x_prior, p, z, r, frozen, true);
        if x.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite()) {
            self.augmented = Some((x, p));
            return Estimate {
                state: head(&x),
                reset: false,
                skipped,
                innovation,
                residual,
            };
        }
        let r0 = self.diverged(r);
        // what it learnt led here: the model starts from its prior again
        let xp = self.start_learned(z, &r0, None);
        self.augmented = Some(xp);
        Estimate {
            state: head(&xp.0),
            reset: true,
            skipped,
            innovation,
            residual,
        }
    }
}

/// One measurement update of a state of `N` ≥ 4 dimensions whose first four are observed:
/// the prior `x_prior` with covariance `p` (after the process noise), the observation `z`
/// with measurement variances `r`; an adaptive filter's estimate (`adaptive`) inflates the
/// observed dimensions' prior when its innovations say the model is wrong, learns from the
/// innovations and skips outlying components and those that `repeat` their previous reading;
/// a repeat counts as frozen (skipped, a faulty sensor) when the prediction is further from
/// it than the smallest change the sensor has shown (a quantized sensor repeats while the
/// state stays within its resolution of the reading; a frozen one while the state moves away).
/// `learned`: the model is learnt online (it relearns the noise when it changes). Returns the
/// posterior, the components counted as not measured, the largest tested innovation in its
/// standard deviations ([`Estimate::innovation`]) and each tested component's innovation
/// ([`Estimate::residual`]).
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
fn update<const N: usize>(
    mut adaptive: Option<&mut Adaptive>,
    x_prior: SVector<f64, N>,
    mut p: SMatrix<f64, N, N>,
    z: &Vector4<f64>,
    r: &[f64; 4],
    repeats: &[bool; 4],
    learned: bool,
) -> (
    SVector<f64, N>,
    SMatrix<f64, N, N>,
    u8,
    Option<f64>,
    [f64; 4],
) {
    let mut x = x_prior;
    let p_prior = p; // what the model alone says: the fading factor is learnt against it
    if let Some(a) = adaptive.as_deref() {
        let d = SVector::<f64, N>::from_fn(|i, _| {
            if i < 4 {
                a.fading(i, r[i], p_prior[(i, i)]).sqrt()
            } else {
                1.0
            }
        });
        p = SMatrix::<f64, N, N>::from_diagonal(&d) * p * SMatrix::<f64, N, N>::from_diagonal(&d);
    }
    let mut skipped = 0u8;
    let mut innovation: Option<f64> = None;
    let mut residual = [f64::NAN; 4];
    if let Some(a) = adaptive.as_deref_mut() {
        a.quiet = z.iter().all(|v| v.is_finite());
    }
    for i in 0..4 {
        if !z[i].is_finite() {
            skipped += 1;
            continue;
        }
        if !repeats[i] {
            let sd = (z[i] - x_prior[i]).abs() / (p[(i, i)] + r[i]).sqrt();
            innovation = Some(innovation.map_or(sd, |m: f64| m.max(sd)));
            residual[i] = z[i] - x_prior[i];
        }
        if let Some(a) = adaptive.as_deref_mut() {
            let nu = z[i] - x_prior[i];
            let s = p[(i, i)] + r[i];
            let gate = a.constants.gate;
            a.quiet &= nu.abs() <= gate * a.constants.clean_std;
            if repeats[i] {
                // never measured (a repeat adds nothing a quantized sensor would not have
                // shown before), but reported as skipped — a faulty sensor — only when the
                // state is predicted further from it than the sensor's smallest change (before
                // the component ever changed, once it repeated FROZEN_RUN readings in a row:
                // a quantized sensor changes within a few steps of a moving cart-pole)
                let step = a.min_step(i);
                let frozen = if step.is_finite() {
                    nu.abs() > step
                } else {
                    a.run[i] >= FROZEN_RUN
                };
                if frozen {
                    a.rejected += 1;
                    skipped += 1;
                }
                continue;
            }
            let outlier = nu * nu > gate * gate * s;
            // One innovation beyond the gate is an outlier, skipped and not learnt from;
            // a second in a row is the noise having changed, which the estimate learns —
            // anew: what it knew of the old noise goes, and the readings are doubted as at
            // power-on (the first-reading doubt applies again as the window refills). The
            // learned model only (`learned`): through the skipped readings its prediction drifts,
            // where a filter told the physics predicts exactly and keeps its estimate.
            if outlier && a.gated[i] && a.constants.relearn_on_change && learned {
                a.nu[i].clear();
                a.prior[i].clear();
            }
            if !outlier || a.gated[i] {
                a.record(i, nu, p_prior[(i, i)]);
            }
            a.gated[i] = outlier;
            if outlier {
                a.rejected += 1;
                skipped += 1;
                continue;
            }
        }
        // Sequential scalar updates (H = e_iᵀ, diagonal R) — the same as one joint update.
        let s = p[(i, i)] + r[i];
        let k = p.column(i) / s;
        let dx = k * (z[i] - x[i]);
        let dp = k * p.row(i);
        x += dx;
        p -= dp;
    }
    (x, p, skipped, innovation, residual)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Lqr;
    use crate::seeding::{stream, Stream};

    #[test]
    fn kf_sigma_reads_auto_or_a_sigma_and_refuses_the_rest_by_name() {
        assert_eq!("auto".parse::<KfSigma>().unwrap(), KfSigma::Auto);
        assert_eq!("0.3".parse::<KfSigma>().unwrap(), KfSigma::Told(0.3));
        assert_eq!("10".parse::<KfSigma>().unwrap(), KfSigma::Told(10.0));
        for bad in ["-1", "NaN", "inf", "10.5", "1e308", "x", ""] {
            let e = bad.parse::<KfSigma>().unwrap_err().to_string();
            assert!(
                e.contains("kf-sigma") && e.contains(&format!("{bad:?}")),
                "{bad}: {e}"
            );
        }
    }

    /// The innovation the gate tests: none on the first reading, small on clean ones, large on
    /// one that lies by 1 cm / 0.01 rad (a clean sensor's noise bound, CLEAN_STD), in the
    /// expected standard deviations; a filter told σ = 0 predicts nothing (each reading is
    /// the state), so it has none.
    #[test]
    fn the_innovation_is_small_on_clean_readings_and_large_on_one_that_lies() {
        let exact = NoiseModel::new(NoiseKind::Uniform, 0.0, 0).unwrap();
        let mut told = KalmanFilter::new(Model::Nonlinear, exact);
        let mut kf = KalmanFilter::adaptive(Model::Learned);
        let lqr = Lqr::shipped();
        let mut s = [0.02, 0.01, -0.03, 0.02];
        let mut clean: f64 = 0.0;
        for t in 0..100 {
            let z = s.map(|v| v as f32);
            assert_eq!(told.observe(t, &z).innovation, None);
            let e = kf.observe(t, &z);
            match t {
                0 => assert_eq!(e.innovation, None),
                _ => clean = clean.max(e.innovation.unwrap()),
            }
            let f = Physics::force(lqr.action(&e.state));
            kf.applied(f);
            s = Physics::step(s, f);
        }
        let mut z = s.map(|v| v as f32);
        z[2] += CLEAN_STD as f32;
        let lying = kf.observe(100, &z).innovation.unwrap();
        assert!(lying > 5.0 * clean, "clean ≤ {clean}, lying {lying}");
    }

    /// RMS error of the raw observation and of the estimate on θ over an LQR-driven episode.
    fn errors(model: Model, noise: NoiseModel, seed: u64) -> (f64, f64) {
        let mut kf = KalmanFilter::new(model, noise);
        let mut rng = stream(seed, Stream::Noise);
        let lqr = Lqr::shipped();
        let mut s = [0.02, 0.01, -0.03, 0.02];
        let (mut raw, mut est) = (0.0, 0.0);
        for t in 0..300 {
            let z = noise.apply(t, s, &mut rng).map(|v| v as f32);
            let e = kf.observe(t, &z);
            raw += (f64::from(z[2]) - s[2]).powi(2);
            est += (e.state[2] - s[2]).powi(2);
            let f = Physics::force(lqr.action(&e.state));
            kf.applied(f);
            s = Physics::step(s, f);
        }
        ((raw / 300.0).sqrt(), (est / 300.0).sqrt())
    }

    #[test]
    fn the_estimate_is_far_closer_to_the_truth_than_the_observation() {
        for kind in [NoiseKind::Uniform, NoiseKind::Gaussian] {
            let noise = NoiseModel::new(kind, 0.5, 50).unwrap();
            let (raw, linear) = errors(Model::Linear, noise, 3);
            assert!(
                raw > 0.2 && linear < raw / 8.0,
                "{kind:?}: raw {raw} estimate {linear}"
            );
            // With the exact dynamics it is better still, though not by much: the unstable
            // pole keeps an error of order sqrt(λ² − 1)·σ whatever the model.
            let (_, ekf) = errors(Model::Nonlinear, noise, 3);
            assert!(ekf < linear, "{kind:?}: linear {linear} nonlinear {ekf}");
        }
    }

    /// Steps the adaptive filter takes to follow σ stepped 0 → 0.4 → 0 (at steps 50 and 250)
    /// under an LQR acting on it: until its θ noise estimate is within a factor 2 of the truth
    /// (0.4/√3 for uniform noise), and until it is below a tenth of that again; and whether
    /// the pole stayed up.
    fn adaptation(seed: u64) -> (u32, u32, bool) {
        let mut kf = KalmanFilter::adaptive(Model::Nonlinear);
        let noisy = NoiseModel::new(NoiseKind::Uniform, 0.4, 0).unwrap();
        let mut rng = stream(seed, Stream::Noise);
        let lqr = Lqr::shipped();
        let mut s = [0.02, 0.01, -0.03, 0.02];
        let truth = 0.4 / 3f64.sqrt();
        let (mut rise, mut fall) = (None, None);
        let mut up = true;
        for t in 0..450u32 {
            let on = (50..250).contains(&t);
            let z = if on { noisy.apply(t, s, &mut rng) } else { s }.map(|v| v as f32);
            let e = kf.observe(t, &z);
            let std = kf.noise_std(t)[2];
            if on && rise.is_none() && noise_followed(std, truth) {
                rise = Some(t - 50);
            }
            if t >= 250 && fall.is_none() && noise_gone(std, truth) {
                fall = Some(t - 250);
            }
            let f = Physics::force(lqr.action(&e.state));
            kf.applied(f);
            s = Physics::step(s, f);
            up &= !Physics::is_terminal(s);
        }
        (rise.unwrap_or(u32::MAX), fall.unwrap_or(u32::MAX), up)
    }

    #[test]
    fn told_nothing_it_follows_a_sigma_stepped_up_and_down_within_the_window() {
        let (mut rises, mut falls, mut fell) = (Vec::new(), Vec::new(), 0);
        for seed in crate::seed_register::FILTER_TUNING.first(20) {
            let (rise, fall, up) = adaptation(seed);
            fell += usize::from(!up);
            rises.push(rise);
            falls.push(fall);
        }
        rises.sort_unstable();
        falls.sort_unstable();
        let window = ADAPTIVE_WINDOW as u32;
        assert!(fell <= 1, "the pole fell in {fell} of 20 episodes");
        assert!(
            rises[19] <= window && falls[19] <= window + 1,
            "rise {rises:?} fall {falls:?}"
        );
        println!(
            "steps to follow σ 0 → 0.4: median {}, max {}; 0.4 → 0: median {}, max {}",
            rises[10], rises[19], falls[10], falls[19]
        );
    }

    /// The fading fix, directly: against this step's prior, a prior the factor has already
    /// inflated (and the gate left un-updated) is not inflated again; against the window's
    /// mean prior, as before the fix, the same factor would be applied once more — step after
    /// step, compounding.
    #[test]
    fn the_fading_factor_does_not_inflate_a_prior_it_already_inflated() {
        let mut a = Adaptive::default();
        let clean_prior = 1e-6;
        // a window of smoothly drifting innovations: a wrong model's, correlated in time
        for k in 0..30 {
            a.record(0, 0.05 + 0.001 * f64::from(k), clean_prior);
        }
        let r = a.variance(0);
        let first = a.fading(0, r, clean_prior);
        assert!(first > 10.0, "a wrong model inflates the prior ({first})");
        let inflated = clean_prior * first;
        assert_eq!(a.fading(0, r, inflated), 1.0, "inflated twice");
        // the form before the fix: the window's mean prior — the model's priors recorded step
        // by step, which the inflation never enters — gives the same factor once more
        let again = a.fading(0, r, a.prior_mean(0));
        assert!(
            (again - first).abs() < 1e-9 * first,
            "{again} against {first}"
        );
    }

    /// A noise onset is not a wrong model. The first readings after σ goes 0 → 0.4 are beyond
    /// the gate and, in a window of clean innovations, look correlated; the fading factor was
    /// learnt against the window's clean prior variances and applied to a prior it had already
    /// inflated (the gate skipped the update that would have shrunk it), so it compounded step
    /// after step until the filter took the next reading for the state (0.39 rad off on a
    /// σ-step episode of the tuning range). The fix itself is checked directly by
    /// `the_fading_factor_does_not_inflate_a_prior_it_already_inflated`; this is the episode-level
    /// bound: LQR on the estimate, the noise of tuning seeds 9000–9099 (the register's
    /// `filter-tuning`), the 50 steps after the onset (or until the pole fell), θ estimate
    /// errors beyond 0.15 rad. Before the first-reading doubt they were 19 learnt against the
    /// window's prior (the largest 0.338 rad) and 9 after the fix (0.295); with the doubt, 9
    /// (0.296) now, and 5 (0.232) learnt against the window's prior — so on these seeds the
    /// bound no longer tells the two apart, and the test is a regression bound only.
    /// Deterministic (seeded streams).
    #[test]
    fn told_nothing_a_noise_onset_does_not_make_it_trust_the_next_reading() {
        let noisy = NoiseModel::new(NoiseKind::Uniform, 0.4, 0).unwrap();
        let lqr = Lqr::shipped();
        let (mut worst, mut at, mut far) = (0.0f64, 0, 0);
        for seed in crate::seed_register::FILTER_TUNING.first(100) {
            let mut kf = KalmanFilter::adaptive(Model::Nonlinear);
            let mut rng = stream(seed, Stream::Noise);
            let mut s = [0.02, 0.01, -0.03, 0.02];
            for t in 0..100u32 {
                let z = if t >= 50 {
                    noisy.apply(t, s, &mut rng)
                } else {
                    s
                }
                .map(|v| v as f32);
                let e = kf.observe(t, &z);
                let err = (e.state[2] - s[2]).abs();
                if t >= 50 {
                    far += usize::from(err > 0.15);
                    if err > worst {
                        (worst, at) = (err, seed);
                    }
                }
                let f = Physics::force(lqr.action(&e.state));
                kf.applied(f);
                s = Physics::step(s, f);
                if Physics::is_terminal(s) {
                    break;
                }
            }
        }
        println!("θ errors beyond 0.15 rad: {far}; the largest {worst:.3} rad (seed {at})");
        assert!(
            far <= 14 && worst < 0.32,
            "{far} θ errors beyond 0.15 rad; the largest {worst} rad (seed {at})"
        );
    }

    /// Under steady noise with readings dropped, the adaptive filter's noise estimate must not
    /// collapse: a prior error that changes smoothly enters the innovations' white part less
    /// than its variance, so subtracting all of it once drove R̂ to the floor, every later
    /// reading beyond the gate, and the filter lost the pole (LQR on it). A regression bound,
    /// not a proof of the white-share floor: on these tuning seeds (9000–9019) the lowest
    /// estimate is 0.19 of the truth with the floor and 0.34 without it (tried with
    /// [`MIN_WHITE_SHARE`] = 0), and the pole stays up either way; what the floor does is shown
    /// by `tuning::tests::without_the_white_share_floor_the_stuck_sensor_and_the_shorter_pole_lose_more`.
    #[test]
    fn told_nothing_its_noise_estimate_stays_above_an_eighth_of_the_truth_under_steady_noise() {
        use rand::Rng;
        let noise = NoiseModel::new(NoiseKind::Uniform, 0.1, 50).unwrap();
        let truth = 0.1 / 3f64.sqrt();
        let lqr = Lqr::shipped();
        let (mut fell, mut lowest) = (0, f64::MAX);
        for seed in crate::seed_register::FILTER_TUNING.first(20) {
            let mut kf = KalmanFilter::adaptive(Model::Nonlinear);
            let mut rng = stream(seed, Stream::Noise);
            let mut drop = stream(seed, Stream::Fault);
            let mut s = [0.02, 0.01, -0.03, 0.02];
            for t in 0..500u32 {
                let mut z = noise.apply(t, s, &mut rng).map(|v| v as f32);
                if t >= 50 && drop.random_bool(0.2) {
                    z = [f32::NAN; 4];
                }
                let e = kf.observe(t, &z);
                if t >= 50 + ADAPTIVE_WINDOW as u32 {
                    lowest = kf.noise_std(t).into_iter().fold(lowest, f64::min);
                }
                let f = Physics::force(lqr.action(&e.state));
                kf.applied(f);
                s = Physics::step(s, f);
                if Physics::is_terminal(s) {
                    fell += 1;
                    break;
                }
            }
        }
        println!("the pole fell in {fell} of 20; lowest noise std {lowest} (truth {truth})");
        assert!(
            fell == 0 && lowest > truth / 8.0,
            "the pole fell in {fell} of 20; lowest noise std {lowest} (truth {truth})"
        );
    }

    #[test]
    fn told_nothing_it_skips_frozen_and_outlying_components_and_flags_them() {
        let mut kf = KalmanFilter::adaptive(Model::Nonlinear);
        let lqr = Lqr::shipped();
        let mut s = [0.02, 0.01, -0.03, 0.02];
        let mut frozen = None;
        for t in 0..120u32 {
            let mut z = s.map(|v| v as f32);
            if (60..80).contains(&t) {
                z[2] = *frozen.get_or_insert(z[2]); // θ stuck from step 60
            }
            if t == 100 {
                z[0] += 1.0; // a spike on x
            }
            let e = kf.observe(t, &z);
            let expect = u8::from((61..80).contains(&t) || t == 100);
            assert_eq!(e.skipped, expect, "t = {t}");
            if t == 79 {
                assert!(
                    (e.state[2] - s[2]).abs() < 1e-3,
                    "θ predicted through the freeze: {} vs {}",
                    e.state[2],
                    s[2]
                );
            }
            let f = Physics::force(lqr.action(&e.state));
            kf.applied(f);
            s = Physics::step(s, f);
        }
        assert_eq!(kf.rejected(), 20);
        let a = kf.adaptive.as_ref().unwrap();
        for i in 0..4 {
            assert_eq!(a.nu[i].len(), a.prior[i].len(), "dimension {i}");
            assert!(
                a.nu[i].len() <= ADAPTIVE_WINDOW,
                "dimension {i}: {}",
                a.nu[i].len()
            );
        }
        assert_eq!(a.nu[0].len(), ADAPTIVE_WINDOW, "120 steps fill the window");
    }

    /// A quantized sensor from power-on, σ = 0: its rounding is no outlier and no frozen
    /// reading (the learned filter, under an LQR): its noise estimate stays at least at the
    /// rounding's variance, s²/12, of its resolution.
    #[test]
    fn a_quantized_sensor_is_neither_an_outlier_nor_frozen() {
        let res = [0.001, 0.001, 2.0 * std::f64::consts::PI / 4096.0, 0.0015];
        let mut kf = KalmanFilter::adaptive(Model::Learned);
        let lqr = Lqr::shipped();
        let mut s = [0.02, 0.01, -0.03, 0.02];
        let mut repeats = 0;
        let mut last = [f32::NAN; 4];
        for t in 0..500u32 {
            let z: [f32; 4] = std::array::from_fn(|i| ((s[i] / res[i]).round() * res[i]) as f32);
            repeats += (0..4).filter(|&i| z[i] == last[i]).count();
            last = z;
            let e = kf.observe(t, &z);
            assert_eq!(e.skipped, 0, "t = {t}");
            if t > 100 {
                let std = kf.noise_std(t);
                for i in [0, 2] {
                    assert!(std[i] >= 0.9 * res[i] / 12f64.sqrt(), "t = {t}: {std:?}");
                }
            }
            let f = Physics::force(lqr.action(&e.state));
            kf.applied(f);
            s = Physics::step(s, f);
            assert!(!Physics::is_terminal(s), "fell at {t}");
        }
        assert!(repeats > 50, "the sensor repeated only {repeats} readings");
        assert!(
            kf.sensor_clean(),
            "a 12-bit sensor's rounding taken for noise"
        );
    }

    /// The sensor is taken for clean once its window has shown no noise — on a clean sensor,
    /// not during the first readings' doubt — and not from the first reading of a noise that
    /// begins (σ = 0.1 at step 100), nor at any step after.
    #[test]
    fn the_sensor_is_clean_when_its_innovations_say_so_and_not_once_noise_begins() {
        let mut kf = KalmanFilter::adaptive(Model::Learned);
        let lqr = Lqr::shipped();
        let mut rng = stream(7, Stream::Noise);
        let noise = NoiseModel::new(NoiseKind::Uniform, 0.1, 100).unwrap();
        let mut s = [0.02, 0.01, -0.03, 0.02];
        let mut clean = Vec::new();
        for t in 0..300u32 {
            let z = noise.apply(t, s, &mut rng).map(|v| v as f32);
            let e = kf.observe(t, &z);
            clean.push(kf.sensor_clean());
            let f = Physics::force(lqr.action(&e.state));
            kf.applied(f);
            s = Physics::step(s, f);
        }
        assert!(
            !clean[0],
            "clean from the first reading, before any evidence"
        );
        assert!(clean[60..100].iter().all(|&c| c), "{:?}", &clean[60..100]);
        assert!(clean[100..].iter().all(|&c| !c), "clean under noise");
        // told the noise, it never says so
        let told = NoiseModel::new(NoiseKind::Uniform, 0.0, 0).unwrap();
        assert!(!KalmanFilter::new(Model::Learned, told).sensor_clean());
    }

    /// The same quantized sensor stuck for 30 steps, and one component frozen from the first
    /// reading: both are caught as frozen (skipped), where the quantized readings were not.
    #[test]
    fn a_quantized_sensor_that_sticks_and_one_frozen_from_the_start_are_caught() {
        let res = [0.001, 0.001, 2.0 * std::f64::consts::PI / 4096.0, 0.0015];
        let quantize = |s: &[f64; 4]| -> [f32; 4] {
            std::array::from_fn(|i| ((s[i] / res[i]).round() * res[i]) as f32)
        };
        let lqr = Lqr::shipped();
        // stuck from step 200 to 229
        let mut kf = KalmanFilter::adaptive(Model::Learned);
        let mut s = [0.02, 0.01, -0.03, 0.02];
        let (mut held, mut caught) = (None, 0);
        for t in 0..260u32 {
            let z = if (200..230).contains(&t) {
                *held.get_or_insert(quantize(&s))
            } else {
                quantize(&s)
            };
            let e = kf.observe(t, &z);
            if (200..230).contains(&t) {
                caught += u32::from(e.skipped > 0);
            } else {
                assert_eq!(e.skipped, 0, "t = {t}");
            }
            let f = Physics::force(lqr.action(&e.state));
            kf.applied(f);
            s = Physics::step(s, f);
        }
        assert!(caught >= 20, "{caught} of 30 stuck steps caught");
        // θ frozen at its first reading, the others live: once the prediction leaves the gate
        let mut kf = KalmanFilter::adaptive(Model::Learned);
        let mut s = [0.02, 0.01, -0.03, 0.02];
        let first = quantize(&s)[2];
        let mut caught = 0;
        for t in 0..100u32 {
            let mut z = quantize(&s);
            z[2] = first;
            let e = kf.observe(t, &z);
            caught += u32::from(e.skipped > 0);
            let f = Physics::force(lqr.action(&e.state));
            kf.applied(f);
            s = Physics::step(s, f);
        }
        assert!(
            caught > 0,
            "θ frozen from the first reading was never caught"
        );
    }

    #[test]
    fn without_noise_the_estimate_is_the_observation() {
        let mut kf = KalmanFilter::new(Model::Linear, NoiseModel::none());
        let z = [0.1f32, -0.2, 0.03, 0.4];
        assert!(kf.observe(0, &z).reset);
        kf.applied(10.0);
        let z2 = [0.11f32, -0.1, 0.035, 0.3];
        let e = kf.observe(1, &z2);
        assert_eq!(e.state, z2.map(f64::from));
    }

    #[test]
    fn a_nan_component_is_predicted_and_a_diverged_filter_restarts() {
        let noise = NoiseModel::new(NoiseKind::Uniform, 0.3, 0).unwrap();
        let mut kf = KalmanFilter::new(Model::Nonlinear, noise);
        kf.observe(0, &[0.0, 0.0, 0.01, 0.0]);
        kf.applied(10.0);
        let e = kf.observe(1, &[0.0, f32::NAN, 0.01, 0.0]);
        assert!(!e.reset && e.state.iter().all(|v| v.is_finite()));
        assert!(
            e.state[1] > 0.0,
            "the push right shows in the predicted velocity"
        );
        kf.applied(f64::NAN);
        let e = kf.observe(2, &[0.0, 0.0, 0.02, 0.0]);
        assert!(e.reset && kf.divergences == 1);
        assert_eq!(e.state, [0.0, 0.0, f64::from(0.02f32), 0.0]);
    }

    #[test]
    fn an_expected_start_fuses_the_first_reading_with_the_prior_once() {
        for model in [Model::Linear, Model::Learned] {
            let mut kf = KalmanFilter::adaptive(model);
            kf.expect_start([0.01; 4]);
            kf.reset(); // an episode's reset keeps it
            let far = [0.3f32, -0.3, 0.3, -0.3];
            let e = kf.observe(0, &far);
            assert!(e.reset, "{model:?}");
            assert!(
                e.state.iter().all(|v| v.abs() < 0.01),
                "{model:?}: a noisy first reading pulled the start to {:?}",
                e.state
            );
            // used once: the next start takes the reading as it is
            kf.reset();
            let e = kf.observe(0, &far);
            assert_eq!(e.state, far.map(f64::from), "{model:?}");
        }
        // told σ: the same (after a warm-up, a told filter's warm-up readings are exact)
        let told = NoiseModel::new(crate::env::noise::NoiseKind::Uniform, 0.3, 0).unwrap();
        let mut kf = KalmanFilter::new(Model::Linear, told);
        kf.expect_start([0.01; 4]);
        let e = kf.observe(0, &[0.3f32, -0.3, 0.3, -0.3]);
        assert!(e.state.iter().all(|v| v.abs() < 0.01), "{:?}", e.state);
    }
}
