//! The arguments several commands share — the detector, the PI-triggered selection, what the
//! policy's filter is told, the plant's physics — the agents they load, the check that an
//! output file can be written before the work starts, and the flag Ctrl-C/SIGTERM sets.

use std::path::PathBuf;

use anyhow::{bail, Context};

use crate::agent::calibration::AisRule;
use crate::agent::detector::Statistic;
use crate::agent::selection::{Mode, SelectionConfig, SelectionParts};
use crate::agent::Checkpoint;
use crate::config::Algo;
use crate::env::noise::{NoiseKind, DEFAULT_WARMUP};
use crate::experiments::shipped;

/// The detector's rule and threshold (shared by `eval`, `run`, `policy` and `replay`).
#[derive(Debug, Clone, clap::Args, serde::Serialize, serde::Deserialize)]
pub struct DetectorArgs {
    /// The detector rule from the checkpoint's calibration.json: motion (the widths' step-to-step
    /// motion at the calibrated false-alarm budget), quantile (the widest interval at that
    /// budget) or mean (the thesis's AIS: mean width, tested against the widest interval);
    /// default: the calibration's own.
    #[arg(long)]
    pub ais_rule: Option<AisRule>,
    /// Acceptable interval size (raw Q units): the threshold of the rule's statistic (without
    /// --ais-rule: of the widest interval, as in the thesis); default: the calibrated one.
    #[arg(long)]
    pub ais: Option<f64>,
    /// Hysteresis: keep a step flagged while the detector fired within the last N steps
    /// (0: the thesis's per-step flag; 500 latches it for the episode); default 0, 10 in
    /// `ipiv run`.
    #[arg(long)]
    pub hold: Option<u32>,
}

/// The PI-triggered selection's parameters (shared by `eval`, `run` and `policy`).
#[derive(Debug, Clone, clap::Args, serde::Serialize, serde::Deserialize)]
pub struct SelectionArgs {
    #[command(flatten)]
    pub detector: DetectorArgs,
    /// K: backup acts once the current step and the previous K are flagged.
    #[arg(long, default_value_t = 3)]
    pub backup_after: u32,
    /// W: previous steps averaged by the rolling average.
    #[arg(long, default_value_t = 1)]
    pub window: usize,
    /// w: weight of the rolling average against the current Q.
    #[arg(long, default_value_t = 0.5)]
    pub blend: f64,
}

impl DetectorArgs {
    /// The detector: (statistic, threshold) of --ais-rule (or the calibration's default), with
    /// --ais replacing the threshold; --ais alone bounds the widest interval.
    pub fn detector(&self, ckpt: Option<&Checkpoint>) -> anyhow::Result<(Statistic, f64)> {
        match (self.ais, self.ais_rule) {
            (Some(ais), None) => Ok((Statistic::Widest, ais)),
            (Some(ais), Some(rule)) => Ok((rule.statistic(), ais)),
            (None, rule) => {
                let ckpt = ckpt.context("no IPIV checkpoint to take the AIS from; pass --ais")?;
                let s = ckpt.setting(rule)?;
                Ok((s.statistic, s.ais))
            }
        }
    }
}

impl SelectionArgs {
    /// The selection for `mode` with the detector of [`DetectorArgs::detector`].
    pub fn resolve(
        &self,
        mode: Mode,
        ckpt: Option<&Checkpoint>,
    ) -> anyhow::Result<SelectionConfig> {
        let (statistic, ais) = self.detector.detector(ckpt)?;
        Ok(SelectionParts {
            statistic,
            hold: self.detector.hold.unwrap_or(0),
            ..self.config(mode, ais)
        }
        .build()?)
    }

    /// The selection's parts for `mode` at single-step threshold `ais` (checked as they are
    /// built).
    pub fn config(&self, mode: Mode, ais: f64) -> SelectionParts {
        SelectionParts {
            mode,
            ais,
            statistic: Statistic::Widest,
            hold: 0,
            backup_after: self.backup_after,
            window: self.window,
            blend: self.blend,
        }
    }
}

/// What the policy's Kalman filter is told about the noise (shared by `policy` and `replay
/// --redecide`).
#[derive(Debug, Clone, clap::Args, serde::Serialize, serde::Deserialize)]
pub struct EstimatorArgs {
    /// The state estimate's noise: auto (told nothing: it estimates the noise from its own
    /// innovations and follows changes) or a σ it is told (with --kf-noise and --kf-warmup).
    /// The modes estimate, filtered and model-backup act on the estimate; every diagnostics
    /// message carries it and the noise the filter assumed.
    #[arg(long, default_value = "auto")]
    pub kf_sigma: crate::control::KfSigma,
    /// The noise kind the filter assumes when told σ.
    #[arg(long, default_value = "uniform")]
    pub kf_noise: NoiseKind,
    /// The filter's process model: learned (no physics: a linear model of the accelerations
    /// identified on the training plant and learnt online; it raises the plant flag), nonlinear
    /// (an EKF told the physics: CartPole's own step) or linear.
    #[arg(long, default_value = "learned")]
    pub kf_model: crate::control::Model,
    /// Noise-free observations at the start of each episode the filter assumes when told σ.
    #[arg(long, default_value_t = DEFAULT_WARMUP)]
    pub kf_warmup: u32,
}

impl EstimatorArgs {
    /// What these say the filter is.
    pub fn spec(&self) -> crate::control::FilterSpec {
        crate::control::FilterSpec {
            sigma: self.kf_sigma,
            noise: self.kf_noise,
            model: self.kf_model,
            warmup: self.kf_warmup,
        }
    }

    /// The filter with process model `model` (σ checked as the noise injector checks it).
    pub fn filter_with(
        &self,
        model: crate::control::Model,
    ) -> anyhow::Result<crate::control::KalmanFilter> {
        self.spec()
            .filter_with(model)
            .with_context(|| format!("--kf-sigma {}", self.kf_sigma))
    }

    /// The filter with the --kf-model process model.
    pub fn filter(&self) -> anyhow::Result<crate::control::KalmanFilter> {
        self.filter_with(self.kf_model)
    }
}

/// The noise injected besides σ: its kind, the clean warm-up and a sensor fault (shared by
/// `eval`, `noise` and `run`).
#[derive(Debug, Clone, clap::Args, serde::Serialize, serde::Deserialize)]
pub struct InjectionArgs {
    /// Noise model: uniform (the thesis's) or gaussian (the noise node's ROS parameter `model`).
    #[arg(long, default_value = "uniform")]
    pub noise: NoiseKind,
    /// Noise-free observations at the start of each episode (ROS parameter `warmup`).
    #[arg(long, default_value_t = DEFAULT_WARMUP)]
    pub warmup: u32,
    /// The sensor's own noise σ₀ from power-on, of the same distribution, on every reading the
    /// noise does not take (the warm-up, σ = 0 episodes); σ counts as noise only above it (ROS
    /// parameter `baseline_sigma`; 0: the thesis's ideal sensor).
    #[arg(long, default_value_t = 0.0)]
    #[serde(default)]
    pub baseline_sigma: f64,
    /// A sensor fault besides the noise, from the end of the warm-up (its kinds: the fault
    /// table, [`crate::env::fault::FaultKind::TABLE`]).
    #[arg(long, default_value = "none", help = fault_help())]
    pub fault: crate::env::fault::Fault,
}

/// The plant's physics (shared by `eval`, `sim` and `run`).
#[derive(Debug, Clone, clap::Args, serde::Serialize, serde::Deserialize)]
pub struct PhysicsArgs {
    /// The plant's physics, as NAME=VALUE,… over Gymnasium's constants (gravity, masscart,
    /// masspole, length, force_mag; e.g. length=0.65): model mismatch, which the filters and
    /// the policy are not told.
    #[arg(long, default_value = "", value_parser = parse_physics)]
    pub physics: crate::env::Params,
    /// Physics drawn per episode, each parameter uniformly from a range, as NAME=MIN..MAX,…
    /// (e.g. length=0.3..0.8), or `standard` (half-length 0.3–0.8 m, cart 0.5–2 kg, pole
    /// 0.05–0.2 kg, force 8–12 N); seeded by the episode's seed, hidden from the policy (ROS
    /// parameter `physics_draw`).
    #[arg(long, value_parser = parse_draw)]
    pub physics_draw: Option<crate::env::plant::Draw>,
    /// A plant that changes during the episode: from step N on, the parameters given, as
    /// step=N,NAME=VALUE,… (e.g. step=250,length=0.75: a payload picked up; ROS parameter
    /// `plant_change`).
    #[arg(long, value_parser = parse_change)]
    pub plant_change: Option<crate::env::plant::Change>,
}

/// `--fault`'s help, with the kinds from the fault table.
fn fault_help() -> String {
    format!(
        "A sensor fault besides the noise, from the end of the warm-up: {}, as \
         KIND[:KEY=VALUE,…] (e.g. bursts:on=50,off=150; the fault table in docs/RESULTS.md; ROS \
         parameter `fault`)",
        crate::env::fault::FaultKind::list()
    )
}

impl InjectionArgs {
    /// The injected noise at `sigma`, on this sensor (its σ₀), checked.
    pub fn model(&self, sigma: f64) -> anyhow::Result<crate::env::noise::NoiseModel> {
        use anyhow::Context;
        crate::env::noise::NoiseModel::new(self.noise, sigma, self.warmup)
            .context("--sigma")?
            .with_baseline(self.baseline_sigma)
            .context("--baseline-sigma")
    }
}

impl PhysicsArgs {
    /// The plant these say.
    pub fn plant(&self) -> crate::env::Plant {
        crate::env::Plant {
            base: self.physics,
            draw: self.physics_draw,
            change: self.plant_change,
        }
    }
}

/// `--physics-draw`: NAME=MIN..MAX,… or `standard`.
pub fn parse_draw(s: &str) -> Result<crate::env::plant::Draw, String> {
    crate::env::plant::Draw::parse(s).map_err(|e| e.to_string())
}

/// `--plant-change`: step=N,NAME=VALUE,….
pub fn parse_change(s: &str) -> Result<crate::env::plant::Change, String> {
    crate::env::plant::Change::parse(s).map_err(|e| e.to_string())
}

/// `--physics`: Gymnasium's constants changed by NAME=VALUE,….
pub fn parse_physics(s: &str) -> Result<crate::env::Params, String> {
    crate::env::Params::parse(s).map_err(|e| e.to_string())
}

/// Loads `path` (or the shipped agent) and checks that it is an `algo` agent.
pub fn load_agent(path: &Option<PathBuf>, algo: Algo) -> anyhow::Result<Checkpoint> {
    let ckpt = match path {
        Some(p) => Checkpoint::load(p)?,
        None => shipped::load(algo)?,
    };
    if ckpt.config.algo != algo {
        bail!(
            "checkpoint {}: is a {} agent, but --{} needs a {} agent",
            ckpt.source.display(),
            ckpt.config.algo,
            algo,
            algo
        );
    }
    Ok(ckpt)
}

/// The IPIV agent of the policy node and the node set: `path`, or by default the shipped
/// noise-aware agent, whose intervals see noise (the thesis-protocol agent's do not).
pub fn load_policy_agent(path: &Option<PathBuf>) -> anyhow::Result<Checkpoint> {
    match path {
        Some(_) => load_agent(path, Algo::Ipiv),
        None => Ok(shipped::noise_aware()?),
    }
}

/// Checks, before any work, that `path` (given as `flag`) can be written as a file: not a
/// directory, in a directory that exists — so a long run does not fail at its end.
pub fn check_output(flag: &str, path: &std::path::Path) -> anyhow::Result<()> {
    if path.is_dir() {
        anyhow::bail!(
            "{flag} {}: is a directory (give a file name)",
            path.display()
        );
    }
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(std::path::Path::new("."));
    if !dir.is_dir() {
        anyhow::bail!(
            "{flag} {}: the directory {} does not exist",
            path.display(),
            dir.display()
        );
    }
    tempfile::NamedTempFile::new_in(dir)
        .map(drop)
        .with_context(|| {
            format!(
                "{flag} {}: cannot write in {}",
                path.display(),
                dir.display()
            )
        })
}

/// A flag that Ctrl-C or SIGTERM sets, for an offline command that stops between steps (installs
/// the process's one signal handler).
pub fn stop_flag() -> anyhow::Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let flag = std::sync::Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .context("installing the Ctrl-C/SIGTERM handler")?;
    Ok(stop)
}

/// The plant `ipiv run --plant` names ([`crate::commands::robot_run`]): MuJoCo with a model (a shipped name or an MJCF file).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlantSpec {
    pub model: String,
}

/// The models shipped in `launch_scripts/models` (their names as `mujoco_plant.py` takes them).
pub const MODELS: [&str; 5] = [
    "cartpole",
    "long-heavy",
    "damped",
    "weak-motor",
    "short-weak",
];

impl std::str::FromStr for PlantSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (kind, model) = s.split_once(':').unwrap_or((s, "cartpole"));
        if kind != "mujoco" {
            return Err(format!(
                "{s:?}: the plant is mujoco[:MODEL] (MODEL: {} or an MJCF file)",
                MODELS.join(", ")
            ));
        }
        if model.is_empty() {
            return Err(format!("{s:?}: no model after ':'"));
        }
        if !MODELS.contains(&model) && !std::path::Path::new(model).is_file() {
            return Err(format!(
                "{s:?}: {model:?} is neither a shipped model ({}) nor an MJCF file",
                MODELS.join(", ")
            ));
        }
        Ok(Self {
            model: model.to_string(),
        })
    }
}

/// dm_control's cart-pole's rail (and the shipped variants'): the slider's range, ±1.8 m.
pub const DM_CONTROL_HALF_TRAVEL_M: f64 = 1.8;

/// The robot run's own flags (with `--plant`): the rail, and a continuous run with pushes and σ
/// changed while it runs.
#[derive(Debug, Clone, clap::Args)]
pub struct PlantRunArgs {
    /// With --plant: the cart's travel either side of its 0, metres, which the policy's rail
    /// guard keeps it inside (`ipiv policy --rail`); 0: no guard. Default: the rail of
    /// dm_control's cart-pole and of the shipped variants.
    #[arg(long, value_name = "M", default_value_t = DM_CONTROL_HALF_TRAVEL_M, requires = "mujoco")]
    pub rail: f64,
    /// With --plant: one continuous run of this many seconds (sim or wall time, as --clock)
    /// instead of --episodes: started once, never reset, ended only by a fall.
    #[arg(long, value_name = "S", requires = "mujoco")]
    pub continuous_s: Option<f64>,
    /// With --continuous-s: push the cart every S seconds, alternating sides.
    #[arg(long, value_name = "S", requires = "continuous_s")]
    pub push_every_s: Option<f64>,
    /// The push: a change of the cart's velocity, m/s.
    #[arg(
        long,
        value_name = "V",
        default_value_t = 0.5,
        requires = "push_every_s"
    )]
    pub push_dv: f64,
    /// With --continuous-s: set the noise injector's σ at run times, T:S[,T:S…] (seconds
    /// into the run, within it: σ), as `ros2 param set /ipiv/noise sigma S` does (the plant
    /// calls its set_parameters).
    #[arg(long, value_name = "T:S,...", requires = "continuous_s")]
    pub set_sigma: Option<SigmaSchedule>,
}

/// σ changes at run times (`--set-sigma`), in time order.
#[derive(Debug, Clone, PartialEq)]
pub struct SigmaSchedule(pub Vec<(f64, f64)>);

impl std::str::FromStr for SigmaSchedule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let mut out = Vec::new();
        for part in s.split(',').filter(|p| !p.trim().is_empty()) {
            let (t, sigma) = part
                .split_once(':')
                .ok_or_else(|| format!("{part:?}: each change is T:S (seconds:σ)"))?;
            let num = |v: &str, what: &str| {
                (v.trim().parse::<f64>())
                    .map_err(|_| format!("{part:?}: {what} {v:?} is not a number"))
            };
            let (t, sigma) = (num(t, "the time")?, num(sigma, "σ")?);
            if !(t.is_finite() && t >= 0.0) {
                return Err(format!("{part:?}: the time must be ≥ 0 s"));
            }
            if let Some(why) = crate::env::noise::sigma_refusal("σ", sigma) {
                return Err(format!("{part:?}: {why}"));
            }
            out.push((t, sigma));
        }
        if out.is_empty() {
            return Err("no change given (T:S[,T:S…])".into());
        }
        out.sort_by(|a, b| a.0.total_cmp(&b.0));
        Ok(Self(out))
    }
}

impl PlantRunArgs {
    /// Checks the numbers, naming the flag; a continuous run on the wall clock (`real_time`)
    /// must fit in `timeout_s` with the start's 120 s.
    pub fn check(&self, real_time: bool, timeout_s: u64) -> anyhow::Result<()> {
        crate::agent::rail_guard::RailGuard::optional(self.rail).context("--rail")?;
        for (flag, v) in [
            ("--continuous-s", self.continuous_s),
            ("--push-every-s", self.push_every_s),
        ] {
            if let Some(v) = v.filter(|v| !(0.02..=86_400.0).contains(v)) {
                bail!("{flag}: {v} s is not in [0.02, 86400]");
            }
        }
        if !(self.push_dv.is_finite() && self.push_dv.abs() <= 10.0) {
            bail!("--push-dv: {} m/s is not in [-10, 10]", self.push_dv);
        }
        let length = self.continuous_s.unwrap_or(0.0);
        if let Some(SigmaSchedule(changes)) = &self.set_sigma {
            if let Some((t, _)) = changes.iter().find(|(t, _)| !(0.02..length).contains(t)) {
                bail!("--set-sigma: a change at {t} s is not within the run's ({length} s, from its first period at 0.02 s)");
            }
        }
        if real_time && length + 120.0 > timeout_s as f64 {
            bail!("--continuous-s {length} on the wall clock does not fit in --timeout-s {timeout_s} with the start's 120 s: give --timeout-s {}", (length + 180.0).ceil());
        }
        Ok(())
    }

    /// The plant's flags for these.
    pub fn plant_flags(&self) -> Vec<String> {
        let mut f = Vec::new();
        if let Some(s) = self.continuous_s {
            f.extend(["--continuous".into(), "--duration-s".into(), s.to_string()]);
        }
        if let Some(p) = self.push_every_s {
            f.extend(["--push-every-s".into(), p.to_string()]);
            f.extend(["--push-dv".into(), self.push_dv.to_string()]);
        }
        if let Some(SigmaSchedule(changes)) = &self.set_sigma {
            let v: Vec<String> = changes.iter().map(|(t, s)| format!("{t}:{s}")).collect();
            f.extend(["--set-sigma".into(), v.join(",")]);
        }
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sigma_schedule_reads_in_time_order_and_bad_ones_are_named() {
        let s: SigmaSchedule = "400:0.1, 200:0.3".parse().unwrap();
        assert_eq!(s.0, [(200.0, 0.3), (400.0, 0.1)]);
        for (bad, want) in [
            ("200", "T:S"),
            ("x:0.1", "the time \"x\""),
            ("-1:0.1", "≥ 0 s"),
            ("10:-0.1", "out of range"),
            ("10:nan", "out of range"),
            ("", "no change"),
        ] {
            let e = bad.parse::<SigmaSchedule>().unwrap_err();
            assert!(e.contains(want), "{bad:?}: {e}");
        }
    }
}
