//! The thesis's evaluation protocol (§5): every method × every σ × every seed, one episode per
//! cell and seed, all methods seeing the same start state and noise for the same seed; and the
//! tables it reports (Table 5.2: returns; Table 5.3: noise detection).

use std::fmt::Write as _;

use crate::agent::selection::{Mode, SelectionConfig};
use std::collections::BTreeMap;

use crate::agent::{PiController, Policy, ReturnStats};
use crate::control::{KalmanFilter, Model as FilterModel, ReferenceController};
use crate::env::noise::{NoiseKind, NoiseModel};
use crate::error::{Error, Result};
use crate::experiments::eval::{run_episode_in, Conditions, EpisodeOutcome, FlagCounts};
use crate::stats::{self, Paired};

/// An evaluated method: a plain network, IPIV-DQN with one selection mode, or a reference
/// controller (LQR on the observation, or on the Kalman filter's estimate).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Method {
    Vanilla,
    SaDqn,
    Ipiv(Mode),
    /// An IPIV mode whose filter is told nothing about the noise (it estimates it online:
    /// [`KalmanFilter::adaptive`]).
    IpivAuto(Mode),
    Lqr,
    LqrKf,
    LqrEkf,
    /// The LQR on the learned-model filter told nothing about the noise (no physics, no σ).
    LqrEkfAuto,
    /// The LQR on the extended Kalman filter told the physics (Gymnasium's) and nothing about
    /// the noise: the reference the learned model replaced.
    LqrEkfPhysicsAuto,
    /// The oracle: the LQR designed on the true plant, on an EKF told the true plant and σ.
    Oracle,
}

impl Method {
    /// The thesis's six methods, in Table 5.2's order.
    pub const ALL: [Method; 6] = [
        Method::Vanilla,
        Method::SaDqn,
        Method::Ipiv(Mode::None),
        Method::Ipiv(Mode::Rolling),
        Method::Ipiv(Mode::Backup),
        Method::Ipiv(Mode::RollingBackup),
    ];

    /// The thesis's four IPIV modes and the two that act on the estimate, as the report's
    /// noise-aware sections compare them.
    pub const IPIV_MODES: [Method; 6] = [
        Method::Ipiv(Mode::None),
        Method::Ipiv(Mode::Rolling),
        Method::Ipiv(Mode::Backup),
        Method::Ipiv(Mode::RollingBackup),
        Method::Ipiv(Mode::Estimate),
        Method::Ipiv(Mode::Filtered),
    ];

    /// Every method: the thesis's six, our IPIV modes, the reference controllers, and those
    /// told nothing about the noise.
    pub const EVERY: [Method; 19] = [
        Method::Vanilla,
        Method::SaDqn,
        Method::Ipiv(Mode::None),
        Method::Ipiv(Mode::Rolling),
        Method::Ipiv(Mode::Backup),
        Method::Ipiv(Mode::RollingBackup),
        Method::Ipiv(Mode::Estimate),
        Method::Ipiv(Mode::Filtered),
        Method::Ipiv(Mode::Hybrid),
        Method::Ipiv(Mode::ModelBackup),
        Method::Lqr,
        Method::LqrKf,
        Method::LqrEkf,
        Method::IpivAuto(Mode::Estimate),
        Method::IpivAuto(Mode::Filtered),
        Method::IpivAuto(Mode::ModelBackup),
        Method::LqrEkfAuto,
        Method::LqrEkfPhysicsAuto,
        Method::Oracle,
    ];

    /// The name used on the command line and in files.
    pub fn name(self) -> String {
        match self {
            Self::Vanilla => "vanilla".into(),
            Self::SaDqn => "sa-dqn".into(),
            Self::Ipiv(m) => format!("ipiv-{m}"),
            Self::IpivAuto(m) => format!("ipiv-{m}-auto"),
            Self::Lqr => "lqr".into(),
            Self::LqrKf => "lqr+kf".into(),
            Self::LqrEkf => "lqr+ekf".into(),
            Self::LqrEkfAuto => "lqr+ekf-auto".into(),
            Self::LqrEkfPhysicsAuto => "lqr+ekf-auto-told-physics".into(),
            Self::Oracle => "oracle".into(),
        }
    }

    /// The selection mode of an IPIV method (told σ or not), None for the others.
    pub fn ipiv_mode(self) -> Option<Mode> {
        match self {
            Self::Ipiv(m) | Self::IpivAuto(m) => Some(m),
            _ => None,
        }
    }

    /// Whether its filter estimates the noise itself (told nothing).
    pub fn adaptive(self) -> bool {
        matches!(
            self,
            Self::IpivAuto(_) | Self::LqrEkfAuto | Self::LqrEkfPhysicsAuto
        )
    }

    /// Whether the method needs the vanilla network.
    pub fn needs_vanilla(self) -> bool {
        match self {
            Self::Vanilla => true,
            Self::Ipiv(m) | Self::IpivAuto(m) => m.needs_backup(),
            _ => false,
        }
    }

    /// Whether the method runs a Kalman filter (told the cell's noise model, or, for the
    /// `-auto` methods, nothing).
    pub fn needs_filter(self) -> bool {
        match self {
            Self::LqrKf
            | Self::LqrEkf
            | Self::LqrEkfAuto
            | Self::LqrEkfPhysicsAuto
            | Self::Oracle => true,
            Self::Ipiv(m) | Self::IpivAuto(m) => m.needs_estimate(),
            _ => false,
        }
    }
}

impl std::str::FromStr for Method {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Self::EVERY
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                let known: Vec<String> = Self::EVERY.iter().map(|m| m.name()).collect();
                Error::invalid(
                    "method",
                    format!(
                        "unknown method {s:?} (expected one of {})",
                        known.join(", ")
                    ),
                )
            })
    }
}

/// The protocol's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct ProtocolConfig {
    pub methods: Vec<Method>,
    pub sigmas: Vec<f64>,
    /// Seeds per σ; episode k uses seed `seed_base + k`.
    pub seeds: u64,
    pub seed_base: u64,
    pub noise: NoiseKind,
    pub warmup: u32,
    /// The sensor's own noise σ₀ from power-on (0: the thesis's ideal sensor).
    pub baseline: f64,
    /// Selection parameters; `mode` is set per method.
    pub selection: SelectionConfig,
    /// The process model of the IPIV estimate modes' filter (`lqr+kf` is linear, `lqr+ekf`
    /// nonlinear, whatever this says).
    pub filter: FilterModel,
    /// A sensor fault besides the noise (`none`: the thesis's setting).
    pub fault: crate::env::fault::Fault,
    /// The plant (Gymnasium's unless model mismatch is studied: fixed, drawn per episode or
    /// changed at a step); no method is told it but the oracle.
    pub physics: crate::env::Plant,
    /// Run the model-based reference detector (NIS above this threshold) beside every IPIV
    /// method, on the same observations.
    pub nis_threshold: Option<f64>,
}

impl ProtocolConfig {
    /// The noise of the cells at `sigma`, on this sensor (its σ₀).
    pub fn noise_at(&self, sigma: f64) -> Result<NoiseModel> {
        NoiseModel::new(self.noise, sigma, self.warmup)?.with_baseline(self.baseline)
    }

    /// Checks the lists and values, naming what is wrong.
    pub fn validate(&self) -> Result<()> {
        if self.methods.is_empty() {
            return Err(Error::invalid(
                "methods",
                "empty list (name at least one method)",
            ));
        }
        if self.sigmas.is_empty() {
            return Err(Error::invalid(
                "sigma",
                "empty list (give at least one noise scale)",
            ));
        }
        for &s in &self.sigmas {
            self.noise_at(s)?;
        }
        if self.seeds == 0 {
            return Err(Error::invalid("seeds", "0 (need at least one seed per σ)"));
        }
        if self.seed_base.checked_add(self.seeds).is_none() {
            return Err(Error::invalid(
                "seed_base",
                format!(
                    "{} with {} seeds passes {} (choose a smaller --seed-base)",
                    self.seed_base,
                    self.seeds,
                    u64::MAX
                ),
            ));
        }
        Ok(())
    }
}

/// The networks the methods need (each only if a method uses it).
#[derive(Debug, Clone, Default)]
pub struct Models {
    pub vanilla: Option<Policy>,
    pub sa_dqn: Option<Policy>,
    pub ipiv: Option<Policy>,
    /// The IPIV checkpoint's companion network for the estimate, if it has one.
    pub ipiv_estimate: Option<Policy>,
}

/// One episode of one method at one σ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Record {
    pub method: Method,
    pub sigma: f64,
    pub seed: u64,
    pub outcome: EpisodeOutcome,
}

fn need<'a>(p: &'a Option<Policy>, what: &str, method: Method) -> Result<&'a Policy> {
    p.as_ref().ok_or_else(|| {
        Error::invalid(
            what,
            format!("method {} needs a {what} model", method.name()),
        )
    })
}

/// The filter `method` runs under the cell's noise model `noise` (told it, unless the method
/// is told nothing), if it runs one.
fn filter_for(cfg: &ProtocolConfig, method: Method, noise: NoiseModel) -> Option<KalmanFilter> {
    let model = match method {
        Method::LqrKf => FilterModel::Linear,
        Method::LqrEkf | Method::LqrEkfPhysicsAuto | Method::Oracle => FilterModel::Nonlinear,
        // told nothing: no σ, no physics
        Method::LqrEkfAuto | Method::IpivAuto(_) => FilterModel::Learned,
        _ => cfg.filter,
    };
    method.needs_filter().then(|| {
        if method.adaptive() {
            KalmanFilter::adaptive(model)
        } else {
            KalmanFilter::new(model, noise)
        }
    })
}

/// The IPIV controller of an IPIV method (`ipiv-MODE`, `ipiv-MODE-auto`) under the cell's
/// noise model `noise`, with its networks from `models`.
pub fn controller(
    cfg: &ProtocolConfig,
    models: &Models,
    method: Method,
    noise: NoiseModel,
) -> Result<PiController> {
    let Some(mode) = method.ipiv_mode() else {
        return Err(Error::invalid(
            "method",
            format!("{} is no IPIV method", method.name()),
        ));
    };
    let ipiv = need(&models.ipiv, "ipiv", method)?.clone();
    let backup = if mode.needs_backup() {
        Some(need(&models.vanilla, "vanilla", method)?.clone())
    } else {
        None
    };
    Ok(PiController::new(
        ipiv,
        backup,
        cfg.selection.with_mode(mode),
        filter_for(cfg, method, noise),
    )?
    .with_estimate_net(models.ipiv_estimate.clone()))
}

/// The actor `method` is under the cell's noise model `noise` (a filter is told it, unless the
/// method is told nothing), with its networks from `models`.
pub fn actor(
    cfg: &ProtocolConfig,
    models: &Models,
    method: Method,
    noise: NoiseModel,
) -> Result<Box<dyn crate::experiments::eval::Actor>> {
    Ok(match method {
        Method::Vanilla => Box::new(need(&models.vanilla, "vanilla", method)?.clone()),
        Method::SaDqn => Box::new(need(&models.sa_dqn, "sa-dqn", method)?.clone()),
        Method::Ipiv(_) | Method::IpivAuto(_) => Box::new(controller(cfg, models, method, noise)?),
        Method::Oracle => Box::new(ReferenceController::oracle(KalmanFilter::new(
            FilterModel::Nonlinear,
            noise,
        ))),
        Method::Lqr
        | Method::LqrKf
        | Method::LqrEkf
        | Method::LqrEkfAuto
        | Method::LqrEkfPhysicsAuto => {
            Box::new(ReferenceController::new(filter_for(cfg, method, noise)))
        }
    })
}

/// Runs the protocol; `on_episode` is called after every episode (for a progress bar).
pub fn run(
    cfg: &ProtocolConfig,
    models: &Models,
    on_episode: &mut dyn FnMut(),
) -> Result<Vec<Record>> {
    cfg.validate()?;
    let mut records = Vec::new();
    for &method in &cfg.methods {
        for &sigma in &cfg.sigmas {
            let noise = cfg.noise_at(sigma)?;
            let mut actor = actor(cfg, models, method, noise)?;
            let nis = cfg.nis_threshold.filter(|_| method.ipiv_mode().is_some());
            for seed in cfg.seed_base..cfg.seed_base + cfg.seeds {
                let conditions = Conditions {
                    noise,
                    fault: cfg.fault,
                    physics: cfg.physics,
                };
                let outcome = run_episode_in(actor.as_mut(), &conditions, seed, nis)?;
                records.push(Record {
                    method,
                    sigma,
                    seed,
                    outcome,
                });
                on_episode();
            }
        }
    }
    Ok(records)
}

/// Detection statistics of one cell (thesis Table 5.3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Share of episodes with at least one flagged step.
    pub episodes_flagged: f64,
    /// Mean step index of the first flag, over the episodes that have one.
    pub first_flag: Option<f64>,
    /// Its standard deviation over those episodes.
    pub first_flag_std: Option<f64>,
    /// Share of the decided steps (all but lost observations) that were flagged.
    pub flagged_steps: f64,
    /// Share of the decided steps acted by the mode's alternative.
    pub alternative_steps: f64,
}

impl Detection {
    /// The table cell of the first flag: mean ± std, or – without one.
    pub fn first_flag_cell(&self) -> String {
        match (self.first_flag, self.first_flag_std) {
            (Some(f), Some(sd)) => format!("{f:.1} ± {sd:.1}"),
            _ => "–".to_string(),
        }
    }
}

/// The outcomes of one cell (`sigma` holds ε in an attacked evaluation's records).
pub fn cell(
    records: &[Record],
    method: Method,
    sigma: f64,
) -> impl Iterator<Item = &EpisodeOutcome> {
    records
        .iter()
        .filter(move |r| r.method == method && r.sigma == sigma)
        .map(|r| &r.outcome)
}

/// Return statistics of one cell.
pub fn returns(records: &[Record], method: Method, sigma: f64) -> ReturnStats {
    ReturnStats::of(
        &cell(records, method, sigma)
            .map(|o| o.ret)
            .collect::<Vec<_>>(),
    )
}

/// One cell's episode returns, in seed order.
pub fn episode_returns(records: &[Record], method: Method, sigma: f64) -> Vec<f64> {
    by_seed(records, method, sigma).into_values().collect()
}

/// One cell's returns by seed.
pub fn by_seed(records: &[Record], method: Method, sigma: f64) -> BTreeMap<u64, f64> {
    records
        .iter()
        .filter(|r| r.method == method && r.sigma == sigma)
        .map(|r| (r.seed, r.outcome.ret))
        .collect()
}

/// Method `ma` in `a` minus method `mb` in `b` at `sigma`, paired by seed.
pub fn paired(a: &[Record], ma: Method, b: &[Record], mb: Method, sigma: f64) -> Paired {
    stats::paired(&by_seed(a, ma, sigma), &by_seed(b, mb, sigma))
}

/// A paired difference as a table cell: `+d ± h`, tagged *noise* when the interval holds 0.
pub fn paired_cell(p: Paired) -> String {
    let tag = if p.within_noise() { " *noise*" } else { "" };
    format!("{:+.1} ± {:.1}{tag}", p.mean, p.half_width)
}

/// Detection statistics of one cell.
pub fn detection(records: &[Record], method: Method, sigma: f64) -> Detection {
    let eps: Vec<&EpisodeOutcome> = cell(records, method, sigma).collect();
    let n = eps.len().max(1) as f64;
    // Shares of the decided steps: a lost observation is flagged by nobody.
    let steps = eps
        .iter()
        .map(|o| f64::from(o.decided))
        .sum::<f64>()
        .max(1.0);
    let firsts: Vec<f64> = eps
        .iter()
        .filter_map(|o| o.first_flag.map(f64::from))
        .collect();
    let (first_mean, first_std) = mean_std(&firsts);
    Detection {
        episodes_flagged: firsts.len() as f64 / n,
        first_flag: first_mean,
        first_flag_std: first_std,
        flagged_steps: eps.iter().map(|o| f64::from(o.flagged_steps)).sum::<f64>() / steps,
        alternative_steps: eps
            .iter()
            .map(|o| f64::from(o.alternative_steps))
            .sum::<f64>()
            / steps,
    }
}

/// Mean and sample standard deviation (None for an empty list; std 0 for one value).
fn mean_std(v: &[f64]) -> (Option<f64>, Option<f64>) {
    if v.is_empty() {
        return (None, None);
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (Some(mean), Some(var.sqrt()))
}

/// A detector's statistics over the episodes of one cell, measured as a detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorStats {
    /// Share of clean steps (σ = 0 episodes, warm-up steps) flagged, and how many there were.
    pub false_alarm_rate: f64,
    pub clean_steps: u64,
    /// Share of the episodes that reached the noise onset with a flag at or after it, and how
    /// many reached it.
    pub detected: f64,
    pub noisy_episodes: u64,
    /// Steps from the onset to the first flag at or after it: mean, std, median (detected
    /// episodes only).
    pub delay_mean: Option<f64>,
    pub delay_std: Option<f64>,
    pub delay_median: Option<f64>,
    /// Share of noisy steps flagged.
    pub noisy_flagged: f64,
}

impl DetectorStats {
    /// The statistics of a cell's per-episode counts.
    pub fn of<'a>(counts: impl IntoIterator<Item = &'a FlagCounts>) -> Self {
        let (mut clean, mut clean_flagged, mut noisy, mut noisy_flagged) = (0u64, 0u64, 0u64, 0u64);
        let (mut reached, mut delays) = (0u64, Vec::new());
        for c in counts {
            clean += u64::from(c.clean_steps);
            clean_flagged += u64::from(c.clean_flagged);
            noisy += u64::from(c.noisy_steps);
            noisy_flagged += u64::from(c.noisy_flagged);
            if c.noisy_steps > 0 {
                reached += 1;
                delays.extend(c.delay.map(f64::from));
            }
        }
        let (delay_mean, delay_std) = mean_std(&delays);
        let delay_median = stats::median(&delays);
        let share = stats::share;
        Self {
            false_alarm_rate: share(clean_flagged, clean),
            clean_steps: clean,
            detected: share(delays.len() as u64, reached),
            noisy_episodes: reached,
            delay_mean,
            delay_std,
            delay_median,
            noisy_flagged: share(noisy_flagged, noisy),
        }
    }

    /// The table row's cells after the first two.
    fn cells(&self) -> String {
        let pct = |x: f64| {
            if x.is_nan() {
                "–".to_string()
            } else {
                format!("{:.1} %", 100.0 * x)
            }
        };
        let delay = match (self.delay_mean, self.delay_std) {
            (Some(m), Some(s)) => format!("{m:.1} ± {s:.1}"),
            _ => "–".into(),
        };
        let median = self.delay_median.map_or("–".into(), |m| format!("{m:.1}"));
        format!(
            "{} ({} steps) | {} of {} | {delay} | {median} | {} |",
            pct(self.false_alarm_rate),
            self.clean_steps,
            pct(self.detected),
            self.noisy_episodes,
            pct(self.noisy_flagged)
        )
    }
}

/// The IPIV detector's statistics of one cell.
pub fn detector_stats(records: &[Record], method: Method, sigma: f64) -> DetectorStats {
    DetectorStats::of(cell(records, method, sigma).map(|o| &o.flags))
}

/// The reference detector's statistics on the same episodes, if it ran.
pub fn nis_stats(records: &[Record], method: Method, sigma: f64) -> Option<DetectorStats> {
    let counts: Vec<&FlagCounts> = cell(records, method, sigma)
        .filter_map(|o| o.nis.as_ref())
        .collect();
    (!counts.is_empty()).then(|| DetectorStats::of(counts))
}

/// Detection measured as detection, per IPIV method and σ: false alarms on clean steps,
/// episodes detected, delay after the onset; with the NIS reference on the same episodes.
pub fn detector_table(cfg: &ProtocolConfig, records: &[Record]) -> String {
    let mut s = String::from(
        "| detector | σ | false alarms (clean steps) | episodes detected | delay after onset (mean ± std) | median delay | noisy steps flagged |\n|---|---|---|---|---|---|---|\n",
    );
    for &m in cfg.methods.iter().filter(|m| m.ipiv_mode().is_some()) {
        for &sigma in &cfg.sigmas {
            let _ = writeln!(
                s,
                "| {} | {sigma} | {}",
                m.name(),
                detector_stats(records, m, sigma).cells()
            );
        }
    }
    if let Some(&m) = cfg.methods.iter().find(|m| m.ipiv_mode().is_some()) {
        for &sigma in &cfg.sigmas {
            if let Some(n) = nis_stats(records, m, sigma) {
                let _ = writeln!(
                    s,
                    "| NIS reference (on {}) | {sigma} | {}",
                    m.name(),
                    n.cells()
                );
            }
        }
    }
    s
}

/// A Markdown table header: `first`, then one column per σ.
pub fn header(cfg: &ProtocolConfig, first: &str) -> String {
    let mut s = format!("| {first} |");
    for sigma in &cfg.sigmas {
        let _ = write!(s, " σ={} |", crate::error::shown(*sigma));
    }
    s += "\n|---|";
    s += &"---|".repeat(cfg.sigmas.len());
    s + "\n"
}

/// A table with one row per method in `methods` and one column per σ, `cell` filling each.
pub fn method_table<'a>(
    cfg: &ProtocolConfig,
    first: &str,
    methods: impl IntoIterator<Item = &'a Method>,
    cell: impl Fn(Method, f64) -> String,
) -> String {
    let mut s = header(cfg, first);
    for &m in methods {
        let _ = write!(s, "| {} |", m.name());
        for &sigma in &cfg.sigmas {
            let _ = write!(s, " {} |", cell(m, sigma));
        }
        s += "\n";
    }
    s
}

/// Table 5.2: mean ± std of the return per method and σ.
pub fn returns_table(cfg: &ProtocolConfig, records: &[Record]) -> String {
    method_table(cfg, "method", &cfg.methods, |m, sigma| {
        let r = returns(records, m, sigma);
        format!("{:.2} ± {:.2}", r.mean, r.std)
    })
}

/// The seed of every bootstrap interval of the tables (fixed: the report is reproducible).
pub const CI_SEED: u64 = 95;

/// What the interval tables show, for the text around them.
pub fn ci_note() -> String {
    format!(
        "95 % percentile-bootstrap interval of the mean over the episodes ({} resamples); it \
         stays within the returns (never above 500). An interval of zero width means every \
         episode of the cell gave the same return: these seeds agree, which is not a certainty \
         about the mean.",
        stats::BOOTSTRAP_RESAMPLES
    )
}

/// The 95 % percentile-bootstrap interval of each cell's mean ([`ci_note`]).
pub fn ci_table(cfg: &ProtocolConfig, records: &[Record]) -> String {
    method_table(
        cfg,
        "method (95 % CI of the mean)",
        &cfg.methods,
        |m, sigma| {
            let v: Vec<f64> = cell(records, m, sigma).map(|o| o.ret).collect();
            match stats::bootstrap_ci95(&v, CI_SEED) {
                Some((lo, hi)) => format!("[{lo:.1}, {hi:.1}]"),
                None => "–".into(),
            }
        },
    )
}

/// Table 5.3 for every IPIV method: episodes with a flag, mean step of the first flag, flagged
/// steps, steps acted by rolling/backup.
pub fn detection_table(cfg: &ProtocolConfig, records: &[Record]) -> String {
    let mut s = String::from(
        "| method | σ | episodes flagged | steps until first flag | flagged steps | alternative steps (rolling, backup, estimate) |\n|---|---|---|---|---|---|\n",
    );
    for &m in cfg.methods.iter().filter(|m| m.ipiv_mode().is_some()) {
        for &sigma in &cfg.sigmas {
            let d = detection(records, m, sigma);
            let first = d.first_flag_cell();
            let _ = writeln!(
                s,
                "| {} | {sigma} | {:.0} % | {first} | {:.1} % | {:.1} % |",
                m.name(),
                100.0 * d.episodes_flagged,
                100.0 * d.flagged_steps,
                100.0 * d.alternative_steps
            );
        }
    }
    s
}

/// The header of [`plant_csv`]'s five columns.
pub const PLANT_CSV_COLUMNS: &str =
    "plant_training_steps,plant_false_alarms,plant_other_steps,plant_other_flagged,plant_delay";

/// The plant flag's five CSV columns (training-plant steps, its false alarms, other-plant
/// steps, those flagged, the delay): empty where it was not scored.
pub fn plant_csv(p: Option<&crate::experiments::eval::FlagCounts>) -> String {
    p.map_or(",,,,".to_string(), |p| {
        format!(
            "{},{},{},{},{}",
            p.clean_steps,
            p.clean_flagged,
            p.noisy_steps,
            p.noisy_flagged,
            p.delay.map_or(String::new(), |d| d.to_string())
        )
    })
}

/// Every episode as CSV.
pub fn csv(records: &[Record]) -> String {
    // the plant flag against its ground truth, where the filter learns the plant (else empty)
    let mut s = format!("method,sigma,seed,return,steps,decided,flagged_steps,first_flag,alternative_steps,invalid_inputs,plant_flagged_steps,{PLANT_CSV_COLUMNS}\n");
    for r in records {
        let o = &r.outcome;
        let first = o.first_flag.map_or(String::new(), |f| f.to_string());
        let plant = plant_csv(o.plant.as_ref());
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{plant}",
            r.method.name(),
            r.sigma,
            r.seed,
            o.ret,
            o.steps,
            o.decided,
            o.flagged_steps,
            first,
            o.alternative_steps,
            o.invalid_inputs,
            o.plant_flagged_steps
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn method_names_round_trip_and_unknown_ones_are_named() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>().unwrap(), m);
        }
        let e = "ipiv-magic".parse::<Method>().unwrap_err().to_string();
        assert!(
            e.contains("ipiv-magic") && e.contains("ipiv-rolling+backup"),
            "{e}"
        );
    }

    fn cfg() -> ProtocolConfig {
        ProtocolConfig {
            methods: vec![Method::Vanilla],
            sigmas: vec![0.0],
            seeds: 1,
            seed_base: 0,
            noise: NoiseKind::Uniform,
            warmup: 50,
            baseline: 0.0,
            selection: SelectionConfig::thesis(Mode::None, 40.0).unwrap(),
            filter: crate::control::Model::default(),
            fault: crate::env::fault::Fault::none(),
            physics: crate::env::Plant::default(),
            nis_threshold: None,
        }
    }

    #[test]
    fn empty_lists_zero_seeds_and_negative_sigma_are_named() {
        let mut c = cfg();
        c.sigmas.clear();
        assert!(c.validate().unwrap_err().to_string().contains("sigma"));
        let mut c = cfg();
        c.sigmas = vec![0.1, -0.2];
        assert!(c.validate().unwrap_err().to_string().contains("-0.2"));
        let mut c = cfg();
        c.seeds = 0;
        assert!(c.validate().unwrap_err().to_string().contains("seeds"));
        let mut c = cfg();
        c.methods.clear();
        assert!(c.validate().unwrap_err().to_string().contains("methods"));
    }

    #[test]
    fn a_method_without_its_model_is_an_error() {
        let e = run(&cfg(), &Models::default(), &mut || {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("vanilla"), "{e}");
    }

    #[test]
    fn detector_statistics_split_false_alarms_from_detections() {
        use crate::experiments::eval::FlagCounts;
        // onset 2: steps 0, 1 clean; flags at 1 (false alarm), 3 and 4
        let a = FlagCounts::of(
            (0..6).map(|t| (t, [1, 3, 4].contains(&t), [1, 3, 4].contains(&t))),
            Some(2),
        );
        assert_eq!(
            (
                a.clean_steps,
                a.clean_flagged,
                a.noisy_steps,
                a.noisy_flagged,
                a.delay
            ),
            (2, 1, 4, 2, Some(1))
        );
        // never flagged after the onset; ended before it; no noise at all
        let b = FlagCounts::of((0..6).map(|t| (t, false, false)), Some(2));
        let c = FlagCounts::of((0..2).map(|t| (t, true, true)), Some(2));
        let d = FlagCounts::of((0..4).map(|t| (t, t == 3, t == 3)), None);
        assert_eq!(
            (c.noisy_steps, c.delay, d.clean_flagged, d.delay),
            (0, None, 1, None)
        );
        let s = DetectorStats::of([&a, &b, &c, &d]);
        assert_eq!(s.clean_steps, 2 + 2 + 2 + 4);
        assert!((s.false_alarm_rate - 4.0 / 10.0).abs() < 1e-12);
        assert_eq!(
            s.noisy_episodes, 2,
            "c never reached the onset, d has no noise"
        );
        assert!((s.detected - 0.5).abs() < 1e-12);
        assert_eq!((s.delay_mean, s.delay_median), (Some(1.0), Some(1.0)));
        assert!((s.noisy_flagged - 2.0 / 8.0).abs() < 1e-12);
        // a flag held over the onset from a false alarm is no detection: the delay counts from
        // the first firing after it
        let held = FlagCounts::of(
            (0..6).map(|t| (t, (1..=3).contains(&t), [1, 4].contains(&t))),
            Some(2),
        );
        assert_eq!((held.noisy_flagged, held.delay), (2, Some(2)));
    }

    #[test]
    fn detection_statistics_count_what_the_episodes_report() {
        let o = |steps, flagged, first: Option<u32>, alt| EpisodeOutcome {
            ret: f64::from(steps),
            steps,
            decided: steps,
            flagged_steps: flagged,
            first_flag: first,
            alternative_steps: alt,
            invalid_inputs: 0,
            plant_flagged_steps: 0,
            flags: Default::default(),
            nis: None,
            plant: None,
        };
        let m = Method::Ipiv(Mode::Backup);
        let records = vec![
            Record {
                method: m,
                sigma: 0.1,
                seed: 0,
                outcome: o(100, 10, Some(60), 5),
            },
            Record {
                method: m,
                sigma: 0.1,
                seed: 1,
                // 300 steps, 50 of them lost: nobody decided, so nobody flagged them.
                outcome: EpisodeOutcome {
                    decided: 250,
                    ..o(300, 30, Some(80), 15)
                },
            },
            Record {
                method: m,
                sigma: 0.1,
                seed: 2,
                outcome: o(100, 0, None, 0),
            },
        ];
        let d = detection(&records, m, 0.1);
        assert!((d.episodes_flagged - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(d.first_flag, Some(70.0));
        assert!((d.flagged_steps - 40.0 / 450.0).abs() < 1e-12);
        assert!((d.alternative_steps - 20.0 / 450.0).abs() < 1e-12);
    }
}
