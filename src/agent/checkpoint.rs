//! Checkpoint directories: `model.safetensors` + the resolved `config.toml` + `summary.json`,
//! written atomically and read back with errors that name the file and what does not fit.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use crate::agent::calibration::{AisRule, Calibration, RuleSetting};
use crate::agent::model::QNetwork;
use crate::agent::policy::Policy;
use crate::config::{Algo, Config};
use crate::error::{Error, Result};
use crate::seeding::{stream, Stream};

/// The weights file in a checkpoint directory.
pub const MODEL_FILE: &str = "model.safetensors";
/// The resolved config in a checkpoint directory.
pub const CONFIG_FILE: &str = "config.toml";
/// The training summary in a checkpoint directory.
pub const SUMMARY_FILE: &str = "summary.json";
/// The AIS calibration of an IPIV checkpoint.
pub const CALIBRATION_FILE: &str = "calibration.json";
/// A checkpoint's companion network for acting on state estimates (a checkpoint directory of
/// its own inside the IPIV checkpoint's).
pub const ESTIMATE_DIR: &str = "estimate";

pub use crate::stats::ReturnStats;

/// What a training run reports, saved as `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub algo: Algo,
    /// `ipiv`'s crate version that trained it.
    pub crate_version: String,
    pub env_steps: u64,
    pub episodes: u64,
    pub updates: u64,
    pub wall_time_s: f64,
    pub updates_per_s: f64,
    /// Environment step of the periodic evaluation whose weights were saved.
    pub saved_step: u64,
    /// The periodic evaluation of the saved weights.
    pub saved_eval: ReturnStats,
    /// Whether Ctrl-C stopped the run early.
    pub interrupted: bool,
}

/// A loaded checkpoint: its config, network and (if present) summary.
#[derive(Clone)]
pub struct Checkpoint {
    pub config: Config,
    pub net: QNetwork,
    pub vars: VarMap,
    pub summary: Option<Summary>,
    /// The AIS calibration (IPIV checkpoints, once calibrated).
    pub calibration: Option<Calibration>,
    /// Where it came from (a directory, or `<embedded:NAME>`).
    pub source: PathBuf,
    /// The companion network that acts on the filter's estimate while the intervals flag (the
    /// modes `estimate` and `filtered`), read from `estimate/` when an IPIV checkpoint's
    /// directory has one; without it the network itself acts on the estimate.
    pub estimate: Option<QNetwork>,
}

impl std::fmt::Debug for Checkpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Checkpoint")
            .field("config", &self.config)
            .field("summary", &self.summary)
            .field("calibration", &self.calibration)
            .field("source", &self.source)
            .field("estimate", &self.estimate.is_some())
            .finish_non_exhaustive()
    }
}

impl Checkpoint {
    /// The network wrapped for acting.
    pub fn policy(&self) -> Policy {
        Policy::new(self.net.clone())
    }

    /// The companion network for the estimate, wrapped for acting (see [`Self::estimate`]).
    pub fn estimate_policy(&self) -> Option<Policy> {
        self.estimate.clone().map(Policy::new)
    }

    /// Loads `dir`: config first (validated), then weights that must match it exactly.
    pub fn load(dir: &Path) -> Result<Self> {
        if !dir.is_dir() {
            return Err(Error::checkpoint(dir, "no such checkpoint directory"));
        }
        let config_path = dir.join(CONFIG_FILE);
        if !config_path.is_file() {
            return Err(Error::checkpoint(
                &config_path,
                "missing (every checkpoint has one)",
            ));
        }
        let config = Config::load(&config_path)?;
        let model_path = dir.join(MODEL_FILE);
        let bytes = std::fs::read(&model_path)
            .map_err(|e| Error::checkpoint(&model_path, e.to_string()))?;
        let summary_path = dir.join(SUMMARY_FILE);
        let summary = if summary_path.is_file() {
            let text =
                std::fs::read_to_string(&summary_path).map_err(|e| Error::io(&summary_path, e))?;
            Some(
                serde_json::from_str(&text)
                    .map_err(|e| Error::checkpoint(&summary_path, e.to_string()))?,
            )
        } else {
            None
        };
        let calibration_path = dir.join(CALIBRATION_FILE);
        let calibration = if calibration_path.is_file() {
            let text = std::fs::read_to_string(&calibration_path)
                .map_err(|e| Error::io(&calibration_path, e))?;
            let cal: Calibration = serde_json::from_str(&text)
                .map_err(|e| Error::checkpoint(&calibration_path, e.to_string()))?;
            cal.validate()
                .map_err(|e| Error::checkpoint(&calibration_path, e.to_string()))?;
            Some(cal)
        } else {
            None
        };
        let mut ckpt = Self::from_parts(config, &bytes, summary, &model_path, dir)?;
        ckpt.calibration = calibration;
        let companion = dir.join(ESTIMATE_DIR);
        if ckpt.config.algo == Algo::Ipiv && companion.is_dir() {
            ckpt.estimate = Some(Self::load(&companion)?.net);
        }
        Ok(ckpt)
    }

    /// The calibration, or an error saying how to get one.
    pub fn calibration(&self) -> Result<&Calibration> {
        self.calibration.as_ref().ok_or_else(|| {
            Error::checkpoint(
                self.source.join(CALIBRATION_FILE),
                "missing: this checkpoint has no AIS; run `ipiv calibrate --model DIR` or pass --ais",
            )
        })
    }

    /// The detector setting of `rule` (default: the calibration's own).
    pub fn setting(&self, rule: Option<AisRule>) -> Result<RuleSetting> {
        self.calibration()?.setting(rule)
    }

    /// The thesis's AIS (the mean-width rule), for the reproduction tables.
    pub fn thesis_ais(&self) -> Result<f64> {
        Ok(self.calibration()?.mean_width)
    }

    /// Writes `calibration.json` into the checkpoint directory `dir`.
    pub fn save_calibration(dir: &Path, calibration: &Calibration) -> Result<()> {
        let json = serde_json::to_string_pretty(calibration)
            .map_err(|e| Error::checkpoint(dir, e.to_string()))?;
        write_atomic(&dir.join(CALIBRATION_FILE), &(json + "\n"))
    }

    /// Builds a checkpoint from in-memory parts (the binary's embedded agents).
    pub fn from_bytes(
        name: &str,
        config_toml: &str,
        model: &[u8],
        summary_json: &str,
    ) -> Result<Self> {
        let label = PathBuf::from(format!("<embedded:{name}>"));
        let config = Config::from_toml(config_toml)
            .map_err(|e| Error::checkpoint(label.join(CONFIG_FILE), e.to_string()))?;
        let summary = serde_json::from_str(summary_json).ok();
        Self::from_parts(config, model, summary, &label.join(MODEL_FILE), &label)
    }

    fn from_parts(
        config: Config,
        model: &[u8],
        summary: Option<Summary>,
        model_path: &Path,
        source: &Path,
    ) -> Result<Self> {
        let tensors = candle_core::safetensors::load_buffer(model, &Device::Cpu).map_err(|e| {
            Error::checkpoint(
                model_path,
                format!("not a readable safetensors file ({e}); is it truncated?"),
            )
        })?;
        let vars = VarMap::new();
        // The architecture comes from the config; the initial values are overwritten below.
        let net = QNetwork::new(&config, &vars, &mut stream(0, Stream::Init))?;
        set_vars(&vars, &tensors, model_path, &config)?;
        Ok(Self {
            config,
            net,
            vars,
            summary,
            calibration: None,
            source: source.to_path_buf(),
            estimate: None,
        })
    }

    /// Writes a checkpoint directory (each file via a temporary file and a rename).
    pub fn save(dir: &Path, config: &Config, vars: &VarMap, summary: &Summary) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let model_path = dir.join(MODEL_FILE);
        let tmp = dir.join(format!("{MODEL_FILE}.tmp"));
        vars.save(&tmp)
            .map_err(|e| Error::checkpoint(&tmp, e.to_string()))?;
        std::fs::rename(&tmp, &model_path).map_err(|e| Error::io(&model_path, e))?;
        write_atomic(&dir.join(CONFIG_FILE), &config.to_toml())?;
        let json = serde_json::to_string_pretty(summary)
            .map_err(|e| Error::checkpoint(dir, e.to_string()))?;
        write_atomic(&dir.join(SUMMARY_FILE), &(json + "\n"))
    }
}

/// Writes `text` to `path` through a temporary file and a rename.
pub fn write_atomic(path: &Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// Whether every value of a network tensor (f32) is finite: a diverged training's are not.
pub fn all_finite(t: &Tensor) -> Result<bool> {
    Ok(t.flatten_all()?
        .to_vec1::<f32>()?
        .iter()
        .all(|x| x.is_finite()))
}

/// Copies `tensors` into `vars`, requiring the same names and shapes.
fn set_vars(
    vars: &VarMap,
    tensors: &HashMap<String, Tensor>,
    path: &Path,
    config: &Config,
) -> Result<()> {
    let data = vars.data().lock().unwrap_or_else(|p| p.into_inner());
    let hint = format!(
        "the weights do not fit config.toml (algo = {}, net.hidden = {:?})",
        config.algo, config.net.hidden
    );
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let t = tensors
            .get(name)
            .ok_or_else(|| Error::checkpoint(path, format!("tensor {name:?} missing: {hint}")))?;
        if t.dims() != var.dims() {
            return Err(Error::checkpoint(
                path,
                format!(
                    "tensor {name:?} has shape {:?}, expected {:?}: {hint}",
                    t.dims(),
                    var.dims()
                ),
            ));
        }
        let t = t.to_dtype(var.dtype())?;
        if !all_finite(&t)? {
            return Err(Error::checkpoint(
                path,
                format!(
                    "tensor {name:?} holds NaN or infinite weights: the training that wrote it diverged"
                ),
            ));
        }
        var.set(&t)?;
    }
    if let Some(extra) = tensors.keys().find(|k| !data.contains_key(*k)) {
        return Err(Error::checkpoint(
            path,
            format!("unexpected tensor {extra:?}: {hint}"),
        ));
    }
    Ok(())
}
