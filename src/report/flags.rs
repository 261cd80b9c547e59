//! The report's section on flags that mean noise: the default (noise-aware) agent's calibrated
//! detector measured as a detector — false alarms on clean steps, episodes detected, delay after
//! the onset — beside the thesis's Table 5.3 and the model-based NIS reference on the same
//! episodes; the returns of the PI-triggered modes on it; what the intervals add, paired by
//! seed; and a figure of detection delay against false-alarm rate over thresholds.

use std::fmt::Write as _;
use std::path::Path;

use crate::agent::detector::{Detector, Statistic};
use crate::agent::selection::{Mode, SelectionConfig, SelectionParts};
use crate::agent::{Checkpoint, PiController, Policy};
use crate::env::noise::{NoiseKind, NoiseModel, DEFAULT_WARMUP};
use crate::error::{Error, Result};
use crate::experiments::protocol::{self, Method, Models, ProtocolConfig, Record};

/// The σ list of the section (the thesis's).
const SIGMAS: [f64; 6] = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5];

/// The hold of the main job's `estimate` (`ipiv run`'s default).
const HOLD: u32 = crate::agent::selection::MAIN_JOB_HOLD;

/// Clean-step quantiles the figure's thresholds sit at.
const SWEEP: [f64; 8] = [0.9, 0.95, 0.97, 0.98, 0.99, 0.995, 0.998, 0.999];

/// A paired difference: (label, records and method of the first, records and method of the
/// second).
type PairedRow<'a> = (&'a str, &'a [Record], Method, &'a [Record], Method);

/// What the section produced: its Markdown and its figures (path relative to the report,
/// caption).
pub struct FlagsSection {
    pub markdown: String,
    pub figures: Vec<(String, String)>,
}

/// Per-step detector statistics of `episodes` greedy episodes (mode none: the actions do not
/// depend on the flags) under uniform noise σ.
fn statistics(policy: &Policy, sigma: f64, seeds: u64) -> Result<Vec<Vec<(f64, f64)>>> {
    let noise = NoiseModel::new(NoiseKind::Uniform, sigma, DEFAULT_WARMUP)?;
    let mut c = PiController::new(
        policy.clone(),
        None,
        SelectionConfig::thesis(Mode::None, f64::MAX)?,
        None,
    )?;
    let first = crate::seed_register::REPORTING.start;
    (first..first + seeds)
        .map(|seed| {
            let mut motion = Detector::new(Statistic::Motion, f64::MAX);
            let mut widest = Detector::new(Statistic::Widest, f64::MAX);
            Ok(
                crate::experiments::eval::trace_episode(&mut c, &noise, seed)?
                    .iter()
                    .map(|d| (widest.statistic(&d.width), motion.statistic(&d.width)))
                    .collect(),
            )
        })
        .collect()
}

/// (false-alarm rate, median delay at each noisy σ) of thresholds at the clean quantiles
/// [`SWEEP`] of one statistic (`pick` chooses it from a step's pair).
fn sweep(
    clean: &[Vec<(f64, f64)>],
    noisy: &[Vec<Vec<(f64, f64)>>],
    pick: fn(&(f64, f64)) -> f64,
) -> Vec<(f64, Vec<f64>)> {
    let mut values: Vec<f64> = clean.iter().flatten().map(pick).collect();
    values.sort_by(f64::total_cmp);
    let onset = DEFAULT_WARMUP as usize;
    SWEEP
        .iter()
        .map(|&q| {
            let t = crate::stats::quantile(&values, q);
            let fa = values.iter().filter(|&&v| v > t).count() as f64 / values.len() as f64;
            let medians = noisy
                .iter()
                .map(|eps| {
                    let d: Vec<f64> = eps
                        .iter()
                        .filter(|e| e.len() > onset)
                        .map(|e| {
                            e[onset..]
                                .iter()
                                .position(|s| pick(s) > t)
                                .unwrap_or(e.len() - onset) as f64
                        })
                        .collect();
                    crate::stats::median(&d).unwrap_or(f64::NAN)
                })
                .collect();
            (fa, medians)
        })
        .collect()
}

/// The section's runs on the agent: every PI mode with the calibrated detector, the main
/// job's modes with the hold, the network alone on the estimate, always rolling and the
/// thesis's rule.
struct Runs<'a> {
    cal: &'a crate::agent::calibration::Calibration,
    /// Its false-alarm budget (the default agent has one).
    b: &'a crate::agent::calibration::Budgeted,
    setting: crate::agent::calibration::RuleSetting,
    base: ProtocolConfig,
    cfg: ProtocolConfig,
    records: Vec<Record>,
    held: Vec<Record>,
    alone: Vec<Record>,
    always: Vec<Record>,
    mean_rule: protocol::DetectorStats,
}

fn runs<'a>(agent: &'a Checkpoint, vanilla: &Policy, seeds: u64) -> Result<Runs<'a>> {
    let cal = agent.calibration()?;
    let b = cal.budgeted.as_ref().ok_or_else(|| {
        Error::invalid("calibration", "the default agent has no false-alarm budget")
    })?;
    let setting = cal.setting(None)?;
    let base = ProtocolConfig {
        methods: vec![],
        sigmas: SIGMAS.to_vec(),
        seeds,
        seed_base: crate::seed_register::REPORTING.start,
        noise: NoiseKind::Uniform,
        warmup: DEFAULT_WARMUP,
        baseline: 0.0,
        selection: SelectionParts {
            statistic: setting.statistic,
            ..SelectionParts::thesis(Mode::None, setting.ais)
        }
        .build()?,
        filter: crate::control::Model::default(),
        fault: crate::env::fault::Fault::none(),
        physics: crate::env::Plant::default(),
        nis_threshold: Some(b.nis_threshold),
    };
    let models = Models {
        vanilla: Some(vanilla.clone()),
        sa_dqn: None,
        ipiv: Some(agent.policy()),
        ipiv_estimate: agent.estimate_policy(),
    };
    let cfg = ProtocolConfig {
        methods: Method::IPIV_MODES.to_vec(),
        ..base.clone()
    };
    let records = protocol::run(&cfg, &models, &mut || {})?;
    // The main job's estimate: flags held HOLD steps.
    let held_cfg = ProtocolConfig {
        methods: vec![
            Method::Ipiv(Mode::Estimate),
            Method::Ipiv(Mode::Rolling),
            Method::Ipiv(Mode::ModelBackup),
            Method::LqrKf,
        ],
        selection: cfg.selection.with_hold(HOLD),
        ..base.clone()
    };
    let held = protocol::run(&held_cfg, &models, &mut || {})?;
    // The same, with the IPIV network itself acting on the estimate (no companion).
    let alone_cfg = ProtocolConfig {
        methods: vec![Method::Ipiv(Mode::Estimate)],
        ..held_cfg.clone()
    };
    let alone = protocol::run(
        &alone_cfg,
        &Models {
            ipiv_estimate: None,
            ..models.clone()
        },
        &mut || {},
    )?;
    // Always rolling: every step flagged (any width exceeds a zero-width AIS).
    let always_cfg = ProtocolConfig {
        methods: vec![Method::Ipiv(Mode::Rolling)],
        selection: SelectionConfig::thesis(Mode::None, f64::MIN_POSITIVE)?,
        nis_threshold: None,
        ..base.clone()
    };
    let always = protocol::run(&always_cfg, &models, &mut || {})?;
    // The thesis's rule on the same agent: how many clean steps it flags.
    let mean_cfg = ProtocolConfig {
        methods: vec![Method::Ipiv(Mode::None)],
        sigmas: vec![0.0],
        selection: SelectionConfig::thesis(Mode::None, cal.mean_width)?,
        nis_threshold: None,
        ..base.clone()
    };
    let mean_rule = protocol::detector_stats(
        &protocol::run(&mean_cfg, &models, &mut || {})?,
        Method::Ipiv(Mode::None),
        0.0,
    );
    Ok(Runs {
        cal,
        b,
        setting,
        base,
        cfg,
        records,
        held,
        alone,
        always,
        mean_rule,
    })
}

fn pct(x: f64) -> String {
    format!("{:.1} %", 100.0 * x)
}

/// The section's opening: the detector and the thesis's rule on the same agent.
fn intro(r: &Runs, seeds: u64) -> String {
    let (cal, setting, base, b) = (r.cal, &r.setting, &r.base, r.b);
    let mean_rule = &r.mean_rule;
    let mut s = String::from("\n## Flags that mean noise: the calibrated detector\n\n");
    let _ = write!(
        s,
        "The default agent of the node set (`models/ipiv-noisy`, noise-aware training) with its \
         calibrated detector: rule `{}` — the {} statistic above **{:.3}**, the threshold at which \
         {} of the calibration's clean steps flag (budget {}; {} noiseless calibration episodes, \
         seeds from {}). The thesis's rule on the same agent (AIS = mean width {:.3}, tested \
         against the widest interval) flags {} of clean steps on the seeds below. Seeds {}–{} per \
         σ (the seed register's reporting range: disjoint from training's and calibration's \
         seeds, looked at during design). Reproduction tables above keep the thesis's rule on \
         the thesis-protocol agent.\n\n",
        b.default_rule,
        setting.statistic,
        setting.ais,
        pct(setting.false_alarm_rate),
        pct(b.budget),
        cal.episodes,
        cal.seed_base,
        cal.mean_width,
        pct(mean_rule.false_alarm_rate),
        base.seed_base,
        base.seed_base + seeds - 1
    );
    s
}

/// Detection measured as detection, and the thesis's Table 5.3.
fn detection(r: &Runs, s: &mut String) {
    let (cfg, records) = (&r.cfg, &r.records);
    *s += "### Detection, measured as detection\n\nFalse alarms: flagged clean steps (σ = 0 \
          episodes and warm-up steps). Detected: episodes that reached the onset and were \
          flagged at or after it. Delay: steps from the onset (step 50) to the first flag at or \
          after it. The NIS reference is a Kalman filter on the known physics that assumes clean \
          sensors, its normalized innovation squared thresholded at the same budget, run on the \
          same observations.\n\n";
    *s += &protocol::detector_table(cfg, records);
    *s += "\nAs the thesis's Table 5.3 (steps from the episode's start, ± std over the episodes; \
          the thesis's in parentheses):\n\n| method | σ | episodes flagged | steps until first \
          flag | alternative steps |\n|---|---|---|---|---|\n";
    for &m in &cfg.methods {
        for &sigma in cfg.sigmas.iter().filter(|&&x| x > 0.0) {
            let d = protocol::detection(records, m, sigma);
            let thesis = crate::report::THESIS_TABLE_5_3
                .iter()
                .find(|t| t.0 == sigma)
                .map_or(String::new(), |t| {
                    format!(" ({:.0} % / {} / {:.0} %)", t.1, t.2, t.3)
                });
            let first = d.first_flag_cell();
            let _ = writeln!(
                *s,
                "| {} | {sigma} | {:.0} % | {first} | {:.1} %{thesis} |",
                m.name(),
                100.0 * d.episodes_flagged,
                100.0 * d.alternative_steps
            );
        }
    }
}

/// The returns with the calibrated detector, the main job's with the hold.
fn returns(r: &Runs, s: &mut String) {
    let (cfg, records, held) = (&r.cfg, &r.records, &r.held);
    *s += "\n### Returns with the calibrated detector\n\nMean ± std over the seeds; \
          `estimate (hold …)` is the main job's default (flags held that many steps after the \
          detector last fired). `estimate` and `filtered` act on the filter's estimate with the \
          agent's companion network (`models/ipiv-noisy/estimate`, trained on such estimates: \
          `train.obs_filter`); the IPIV network acts on the raw observation and its intervals \
          flag.\n\n";
    *s += &protocol::returns_table(cfg, records);
    let held_fa = protocol::detector_stats(held, Method::Ipiv(Mode::Estimate), 0.0);
    for (i, m) in [
        Method::Ipiv(Mode::Estimate),
        Method::Ipiv(Mode::ModelBackup),
        Method::LqrKf,
    ]
    .into_iter()
    .enumerate()
    {
        let label = if m == Method::LqrKf {
            m.name()
        } else {
            format!("{} (hold {HOLD})", m.name())
        };
        let _ = write!(*s, "{}| {label} |", if i == 0 { "" } else { "\n" });
        for &sigma in &SIGMAS {
            let r = protocol::returns(held, m, sigma);
            let _ = write!(*s, " {:.2} ± {:.2} |", r.mean, r.std);
        }
    }
    let _ = write!(
        *s,
        "\n\n`model-backup` hands flagged steps to the model-based controller (the LQR on the \
         Kalman estimate, `lqr+kf` — told the physics and the noise): its returns are that \
         controller's, the intervals only decide when it takes over. Held {HOLD} steps, a false \
         alarm flags the steps after it too: {} of clean steps are flagged with the hold \
         (σ = 0), {} without.\n\n{}\n\n",
        pct(held_fa.false_alarm_rate),
        pct(protocol::detector_stats(records, Method::Ipiv(Mode::Estimate), 0.0).false_alarm_rate),
        protocol::ci_note()
    );
    *s += &protocol::ci_table(cfg, records);
}

/// What the intervals add, paired by seed.
fn paired(r: &Runs, s: &mut String) {
    let (cfg, records, held, always, alone) = (&r.cfg, &r.records, &r.held, &r.always, &r.alone);
    *s += "\n### What the intervals add (paired by seed)\n\nDifferences of returns on the same \
          seeds (same start states, same noise), mean with its 95 % CI (Student t over the \
          seeds); *noise* marks an interval containing 0. Positive cells credit the intervals.\n\n";
    *s += &protocol::header(cfg, "difference");
    let (est, filt, roll) = (
        Method::Ipiv(Mode::Estimate),
        Method::Ipiv(Mode::Filtered),
        Method::Ipiv(Mode::Rolling),
    );
    let held_est = format!("estimate (hold {HOLD}) − filtered");
    let held_roll = format!("rolling (hold {HOLD}) − always rolling");
    let held_model = format!("model-backup (hold {HOLD}) − lqr+kf");
    let companion = format!("estimate (hold {HOLD}): companion − the IPIV network on the estimate");
    let model = Method::Ipiv(Mode::ModelBackup);
    let rows: [PairedRow; 6] = [
        ("estimate − filtered", records, est, records, filt),
        (&held_est, held, est, records, filt),
        ("rolling − always rolling", records, roll, always, roll),
        (&held_roll, held, roll, always, roll),
        (&held_model, held, model, held, Method::LqrKf),
        (&companion, held, est, alone, est),
    ];
    for (name, ra, ma, rb, mb) in rows {
        let _ = write!(*s, "| {name} |");
        for &sigma in &SIGMAS {
            let _ = write!(
                *s,
                " {} |",
                protocol::paired_cell(protocol::paired(ra, ma, rb, mb, sigma))
            );
        }
        *s += "\n";
    }
}

/// Delay against false alarms over thresholds, both statistics: the figure and its caption.
fn delay_figure(
    agent: &Checkpoint,
    base: &ProtocolConfig,
    seeds: u64,
    dir: &Path,
    prefix: &str,
) -> Result<(String, String)> {
    let policy = agent.policy();
    let clean = statistics(&policy, 0.0, seeds)?;
    let noisy_sigmas = [0.1, 0.2];
    let noisy: Vec<Vec<Vec<(f64, f64)>>> = noisy_sigmas
        .iter()
        .map(|&x| statistics(&policy, x, seeds))
        .collect::<Result<_>>()?;
    let mut series = Vec::new();
    for (name, pick) in [
        (
            "widths' motion",
            (|p: &(f64, f64)| p.1) as fn(&(f64, f64)) -> f64,
        ),
        ("widest interval", |p: &(f64, f64)| p.0),
    ] {
        let pts = sweep(&clean, &noisy, pick);
        for (k, sigma) in noisy_sigmas.iter().enumerate() {
            series.push((
                format!("{name}, σ = {sigma}"),
                pts.iter().map(|(fa, m)| (100.0 * fa, m[k])).collect(),
            ));
        }
    }
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = "detection_delay_vs_false_alarms.png";
    crate::plot::lines(
        &dir.join(name),
        "Median detection delay versus false-alarm rate (thresholds at clean quantiles)",
        (
            "clean steps flagged (%)",
            "median delay after onset (steps)",
        ),
        &series,
        &[],
        crate::plot::Legend::UpperRight,
    )?;
    let caption = format!(
        "Median detection delay against the false-alarm rate, over thresholds, for the widths' \
         motion and the widest interval (default agent, seeds {}–{}; an episode never flagged \
         counts as its noisy length)",
        base.seed_base,
        base.seed_base + seeds - 1
    );
    Ok((format!("{prefix}/{name}"), caption))
}

/// Runs the section on `agent` (with `vanilla` as the backup network) over the first `seeds`
/// of the register's reporting range per σ; figures go to `dir`, named `prefix/…`.
pub fn run(
    agent: &Checkpoint,
    vanilla: &Policy,
    seeds: u64,
    dir: &Path,
    prefix: &str,
) -> Result<FlagsSection> {
    let r = runs(agent, vanilla, seeds)?;
    let mut s = intro(&r, seeds);
    detection(&r, &mut s);
    returns(&r, &mut s);
    paired(&r, &mut s);
    let figure = delay_figure(agent, &r.base, seeds, dir, prefix)?;
    Ok(FlagsSection {
        markdown: s,
        figures: vec![figure],
    })
}
