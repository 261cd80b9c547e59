//! The JSON reports `ipiv run --json` and `ipiv replay --json` write, typed (serde): one
//! episode's line, the run's report with the simulator's summary, and the replay's.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde::{Deserialize, Serialize};

use crate::bag::replay::{Difference, WidthStats};
use crate::experiments::eval::EpisodeOutcome;
use crate::ros::nodes::sim_clock::SimSummary;

/// One episode as a report lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeReport {
    pub episode: u32,
    /// The seed of its start state and noise (`ipiv run`; a bag does not record it).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub seed: Option<u64>,
    #[serde(rename = "return")]
    pub ret: f64,
    pub steps: u32,
    /// Steps with a decision received (`steps` less the lost observations, and less any whose
    /// diagnostics never came).
    pub decided_steps: u32,
    pub flagged_steps: u32,
    pub first_flag: Option<u32>,
    pub alternative_steps: u32,
    pub invalid_inputs: u32,
    /// Steps the plant flag was up (the diagnostics' `plant_flagged`).
    #[serde(default)]
    pub plant_flagged_steps: u32,
    /// Clean (uncorrupted) steps, and how many of them were flagged (`ipiv run`, which knows
    /// what it injected).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub clean_steps: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub false_alarms: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub noisy_steps: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub noisy_flagged: Option<u32>,
    /// Steps from the noise's onset to the first flag on a corrupted step (None: never).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub detection_delay: Option<u32>,
    /// The plant flag against its ground truth (the simulator's plant known: `ipiv run`, or a
    /// bag with the simulator's parameters): steps on the training plant and how many of them
    /// it flagged (false alarms), steps on another plant and how many it flagged, and the steps
    /// from the first on another plant to its first flag.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub plant_flag: Option<PlantFlagReport>,
}

/// The plant flag of one episode against its ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlantFlagReport {
    pub training_plant_steps: u32,
    pub false_alarms: u32,
    pub other_plant_steps: u32,
    pub other_plant_flagged: u32,
    pub detection_delay: Option<u32>,
}

impl From<&crate::experiments::eval::FlagCounts> for PlantFlagReport {
    fn from(f: &crate::experiments::eval::FlagCounts) -> Self {
        Self {
            training_plant_steps: f.clean_steps,
            false_alarms: f.clean_flagged,
            other_plant_steps: f.noisy_steps,
            other_plant_flagged: f.noisy_flagged,
            detection_delay: f.delay,
        }
    }
}

/// The plant flag of one episode in words, for a per-episode line (", plant flag: …").
pub fn plant_flag_summary(f: &crate::experiments::eval::FlagCounts) -> String {
    let mut parts = Vec::new();
    if f.noisy_steps > 0 {
        let detected = match f.delay {
            Some(d) => format!("detected after {d} steps on it"),
            None => "not detected".to_string(),
        };
        parts.push(format!(
            "{} of {} steps on another plant ({detected})",
            f.noisy_flagged, f.noisy_steps
        ));
    }
    if f.clean_steps > 0 {
        parts.push(format!(
            "{} of {} on the training plant",
            f.clean_flagged, f.clean_steps
        ));
    }
    format!(", plant flag: {}", parts.join(", "))
}

impl EpisodeReport {
    /// Episode `episode` of a replay (no seed; the noise flag's ground truth, which the
    /// monitor may have had from the recorded observations, is not reported; the plant flag's
    /// when the bag says the plant).
    pub fn replayed(episode: u32, o: &EpisodeOutcome) -> Self {
        Self {
            episode,
            seed: None,
            ret: o.ret,
            steps: o.steps,
            decided_steps: o.decided,
            flagged_steps: o.flagged_steps,
            first_flag: o.first_flag,
            alternative_steps: o.alternative_steps,
            invalid_inputs: o.invalid_inputs,
            plant_flagged_steps: o.plant_flagged_steps,
            clean_steps: None,
            false_alarms: None,
            noisy_steps: None,
            noisy_flagged: None,
            detection_delay: None,
            plant_flag: o.plant.as_ref().map(PlantFlagReport::from),
        }
    }

    /// Episode `episode` of `ipiv run`, started from `seed`, with its flags scored.
    pub fn run(episode: u32, seed: u64, o: &EpisodeOutcome) -> Self {
        Self {
            seed: Some(seed),
            clean_steps: Some(o.flags.clean_steps),
            false_alarms: Some(o.flags.clean_flagged),
            noisy_steps: Some(o.flags.noisy_steps),
            noisy_flagged: Some(o.flags.noisy_flagged),
            detection_delay: o.flags.delay,
            ..Self::replayed(episode, o)
        }
    }
}

/// `ipiv run --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    pub sigma: f64,
    pub mode: String,
    pub episodes: Vec<EpisodeReport>,
    pub states_received: u64,
    pub diagnostics_received: u64,
    pub wall_s: f64,
    /// The bag recorded, if any.
    pub bag: Option<PathBuf>,
    /// The simulator's summary (None when it wrote none: it was stopped before the end).
    pub sim: Option<SimSummary>,
}

/// The re-decided steps of `ipiv replay --redecide`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Redecided {
    pub decided: u64,
    pub differences: Vec<Difference>,
}

/// `ipiv replay --json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    pub episodes: Vec<EpisodeReport>,
    pub widths: WidthStats,
    /// The selection mode the diagnostics name.
    pub mode: Option<String>,
    pub redecide: Option<Redecided>,
}

/// Writes `report` as pretty JSON to `path`.
pub fn write(path: &Path, report: &impl Serialize) -> anyhow::Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(report)?)
        .with_context(|| format!("writing {}", path.display()))
}
