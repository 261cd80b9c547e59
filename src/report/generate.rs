//! `ipiv report`'s orchestration: every section of docs/RESULTS.md run in turn — the thesis's
//! protocol on the shipped agents, PastAvgWindow = 30, the training seeds (trained here, or
//! reused), beyond the thesis, noise-aware training, the calibrated detector and the
//! scenarios — and the report written ([`super::markdown`]).

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use anyhow::Context;

use crate::agent::selection::{Mode, SelectionConfig, SelectionParts};
use crate::agent::{Checkpoint, PiController};
use crate::config::{Algo, Config};
use crate::env::noise::{NoiseKind, NoiseModel, DEFAULT_WARMUP};
use crate::experiments::protocol::{self, Method, Models, ProtocolConfig};
use crate::report;
use crate::{experiments::shipped, experiments::train};

/// What to report: `ipiv report`'s arguments.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Where to write the report (its figures go to `figures/` beside it).
    pub out: PathBuf,
    /// Episodes (seeds) per method and σ of the thesis's protocol.
    pub seeds: u64,
    /// Training seeds for the robustness section (0 skips it).
    pub train_seeds: u64,
    /// IPIV selection mode of the robustness section.
    pub seed_mode: Mode,
    /// Where the robustness runs are trained (reused when already there).
    pub runs: PathBuf,
    /// Seeds per method and σ of the sections beyond the thesis (0 skips them).
    pub beyond_seeds: u64,
    /// The README whose copy of the "In brief" section to rewrite (None: leave it).
    pub readme: Option<PathBuf>,
}

/// The protocol with the thesis's σ list and selection parameters.
fn thesis_protocol(
    methods: Vec<Method>,
    seeds: u64,
    ais: f64,
) -> crate::error::Result<ProtocolConfig> {
    Ok(ProtocolConfig {
        methods,
        sigmas: vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5],
        seeds,
        seed_base: crate::seed_register::REPORTING.start,
        noise: NoiseKind::Uniform,
        warmup: DEFAULT_WARMUP,
        baseline: 0.0,
        selection: SelectionConfig::thesis(Mode::None, ais)?,
        filter: crate::control::Model::default(),
        fault: crate::env::fault::Fault::none(),
        physics: crate::env::Plant::default(),
        nis_threshold: None,
    })
}

/// Noise-aware training's departures from the defaults.
#[derive(Debug, Clone, Copy)]
struct NoisyTraining {
    obs_noise_max: f64,
    total_steps: u64,
}

/// The report's noise-aware training (models/ipiv-noisy was trained so): σ ~ U(0, 0.5) per
/// episode, and 100 k steps, since its periodic evaluation (at σ = 0.25) seldom stops it early.
const NOISY: NoisyTraining = NoisyTraining {
    obs_noise_max: 0.5,
    total_steps: 100_000,
};

/// Trains `algo` at `seed` with the defaults (or noise-aware) into `dir`, unless a checkpoint
/// is already there.
fn trained(
    algo: Algo,
    seed: u64,
    noise: Option<NoisyTraining>,
    dir: &std::path::Path,
) -> anyhow::Result<Checkpoint> {
    let mut cfg = Config {
        seed,
        ..Config::for_algo(algo)
    };
    if let Some(n) = noise {
        cfg.train.obs_noise_max = n.obs_noise_max;
        cfg.train.total_steps = n.total_steps;
    }
    if dir.join(crate::agent::checkpoint::SUMMARY_FILE).is_file() {
        let ckpt = Checkpoint::load(dir)?;
        if ckpt.config == cfg {
            return Ok(ckpt);
        }
        eprintln!(
            "{}: trained with another config; training it again",
            dir.display()
        );
    }
    eprintln!("training {algo} seed {seed} into {}", dir.display());
    train::train(&cfg, dir, &AtomicBool::new(false), &mut |_| {})?;
    Ok(Checkpoint::load(dir)?)
}

/// The models of a trained pair: `vanilla` (if any) and the IPIV agent `ipiv`, no SA-DQN.
fn trained_models(vanilla: Option<&Checkpoint>, ipiv: &Checkpoint) -> Models {
    Models {
        vanilla: vanilla.map(Checkpoint::policy),
        sa_dqn: None,
        ipiv: Some(ipiv.policy()),
        ipiv_estimate: ipiv.estimate_policy(),
    }
}

/// The robustness section's rows: vanilla and IPIV (mode `a.seed_mode`) trained at each
/// training seed, on the thesis's protocol.
fn seed_rows(a: &Plan) -> anyhow::Result<Vec<report::SeedRow>> {
    let mut rows = Vec::new();
    for seed in 0..a.train_seeds {
        let v = trained(
            Algo::Vanilla,
            seed,
            None,
            &a.runs.join(format!("vanilla-seed{seed}")),
        )?;
        let i = trained(
            Algo::Ipiv,
            seed,
            None,
            &a.runs.join(format!("ipiv-seed{seed}")),
        )?;
        let method = Method::Ipiv(a.seed_mode);
        let c = thesis_protocol(vec![Method::Vanilla, method], a.seeds, i.thesis_ais()?)?;
        let r = protocol::run(&c, &trained_models(Some(&v), &i), &mut || {})?;
        rows.push(report::SeedRow {
            train_seed: seed,
            first: c
                .sigmas
                .iter()
                .map(|&s| protocol::episode_returns(&r, Method::Vanilla, s))
                .collect(),
            second: c
                .sigmas
                .iter()
                .map(|&s| protocol::episode_returns(&r, method, s))
                .collect(),
        });
    }
    Ok(rows)
}

/// The σ list beyond the thesis.
const BEYOND_SIGMAS: [f64; 8] = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.75, 1.0];

/// Noise-aware training (with the robustness runs): seed 0, σ ~ U(0, 0.5) per episode — its
/// protocol, records and IPIV agent.
fn noise_trained(
    a: &Plan,
) -> anyhow::Result<Option<(ProtocolConfig, Vec<protocol::Record>, Checkpoint)>> {
    if a.beyond_seeds == 0 || a.train_seeds == 0 {
        return Ok(None);
    }
    let v = trained(
        Algo::Vanilla,
        0,
        Some(NOISY),
        &a.runs.join("vanilla-noisy-seed0"),
    )?;
    let i = trained(Algo::Ipiv, 0, Some(NOISY), &a.runs.join("ipiv-noisy-seed0"))?;
    let c = ProtocolConfig {
        sigmas: BEYOND_SIGMAS.to_vec(),
        ..thesis_protocol(
            std::iter::once(Method::Vanilla)
                .chain(Method::IPIV_MODES)
                .collect(),
            a.beyond_seeds,
            i.thesis_ais()?,
        )?
    };
    let r = protocol::run(&c, &trained_models(Some(&v), &i), &mut || {})?;
    Ok(Some((c, r, i)))
}

/// The noise-trained IPIV agent over the training seeds: rolling and filtered.
fn noisy_seed_rows(a: &Plan) -> anyhow::Result<Vec<report::SeedRow>> {
    let mut rows = Vec::new();
    if a.beyond_seeds == 0 {
        return Ok(rows);
    }
    for seed in 0..a.train_seeds {
        let dir = a.runs.join(format!("ipiv-noisy-seed{seed}"));
        let i = trained(Algo::Ipiv, seed, Some(NOISY), &dir)?;
        let (rolling, filtered) = (Method::Ipiv(Mode::Rolling), Method::Ipiv(Mode::Filtered));
        let c = ProtocolConfig {
            sigmas: BEYOND_SIGMAS.to_vec(),
            ..thesis_protocol(vec![rolling, filtered], a.beyond_seeds, i.thesis_ais()?)?
        };
        let r = protocol::run(&c, &trained_models(None, &i), &mut || {})?;
        let per = |method| {
            c.sigmas
                .iter()
                .map(|&s| protocol::episode_returns(&r, method, s))
                .collect()
        };
        rows.push(report::SeedRow {
            train_seed: seed,
            first: per(rolling),
            second: per(filtered),
        });
    }
    Ok(rows)
}

/// The command that regenerates the report.
fn command_line(a: &Plan) -> String {
    format!(
        "ipiv report --seeds {} --train-seeds {} --seed-mode {} --beyond-seeds {}{}",
        a.seeds,
        a.train_seeds,
        a.seed_mode,
        a.beyond_seeds,
        a.readme
            .as_ref()
            .map_or(String::new(), |r| format!(" --readme {}", r.display()))
    )
}

/// Fig. 5.3/5.4: the widest interval over one episode (seed 0), noiseless and at σ = 0.3, of
/// `agent` (Fig. 5.`figure`).
fn width_trace(
    agent: &Checkpoint,
    label: &str,
    figure: u32,
) -> anyhow::Result<(String, Vec<report::Trace>, f64)> {
    let ais = agent.thesis_ais()?;
    let mut traces = Vec::new();
    for sigma in [0.0, 0.3] {
        let mut c = PiController::new(
            agent.policy(),
            None,
            SelectionConfig::thesis(Mode::None, ais)?,
            None,
        )?;
        let noise = NoiseModel::new(NoiseKind::Uniform, sigma, DEFAULT_WARMUP)?;
        traces.push(report::Trace {
            label: format!("σ = {sigma}"),
            decisions: crate::experiments::eval::trace_episode(&mut c, &noise, 0)?,
        });
    }
    Ok((
        format!("Fig. 5.{figure} — interval width and AIS over one episode, {label}"),
        traces,
        ais,
    ))
}

/// The scenario section's runs: the told-nothing sweep (with the warm-up and without), the
/// scenario table and the σ step, on the default agent.
struct Scenarios {
    markdown: String,
    sweep_cfg: ProtocolConfig,
    sweep: Vec<protocol::Record>,
    results: Vec<(
        crate::experiments::scenarios::Scenario,
        Vec<protocol::Record>,
    )>,
    warmup0_cfg: ProtocolConfig,
    warmup0: Vec<protocol::Record>,
}

/// Noise nobody announces: told nothing, faults and model mismatch, on the default agent.
fn scenarios(
    a: &Plan,
    vanilla: &Checkpoint,
    reporting: std::ops::Range<u64>,
) -> anyhow::Result<Scenarios> {
    use crate::experiments::scenarios as sc;
    let agent = shipped::noise_aware()?;
    let sel = sc::main_job_selection(&agent)?;
    let models = Models {
        vanilla: Some(vanilla.policy()),
        sa_dqn: None,
        ipiv: Some(agent.policy()),
        ipiv_estimate: agent.estimate_policy(),
    };
    let sweep_cfg = sc::sweep_config(sel, a.beyond_seeds, reporting.start);
    let sweep = protocol::run(&sweep_cfg, &models, &mut || {})?;
    let results = sc::run(
        &sc::METHODS,
        &models,
        sel,
        a.beyond_seeds,
        reporting.start,
        &mut || {},
    )?;
    let step = sc::sigma_step(&models, sel, Mode::Estimate, reporting.clone())?;
    let warmup0_cfg = ProtocolConfig {
        warmup: 0,
        ..sweep_cfg.clone()
    };
    let warmup0 = protocol::run(&warmup0_cfg, &models, &mut || {})?;
    let markdown = sc::markdown(
        (&sweep_cfg, &sweep),
        (&warmup0_cfg, &warmup0),
        &results,
        &step,
        a.beyond_seeds,
        reporting.start,
    );
    Ok(Scenarios {
        markdown,
        sweep_cfg,
        sweep,
        results,
        warmup0_cfg,
        warmup0,
    })
}

/// The thesis's protocol on the shipped agents, and its rolling modes with PastAvgWindow = 30:
/// (protocol, records, window-30 protocol, its records).
fn thesis_tables(
    a: &Plan,
    ipiv: &Checkpoint,
    models: &Models,
) -> anyhow::Result<(
    ProtocolConfig,
    Vec<protocol::Record>,
    ProtocolConfig,
    Vec<protocol::Record>,
)> {
    let cfg = thesis_protocol(Method::ALL.to_vec(), a.seeds, ipiv.thesis_ais()?)?;
    let records = protocol::run(&cfg, models, &mut || {})?;
    let window30_cfg = ProtocolConfig {
        methods: vec![
            Method::Ipiv(Mode::Rolling),
            Method::Ipiv(Mode::RollingBackup),
        ],
        selection: SelectionParts {
            window: 30,
            ..cfg.selection.parts()
        }
        .build()?,
        ..cfg.clone()
    };
    let window30 = protocol::run(&window30_cfg, models, &mut || {})?;
    Ok((cfg, records, window30_cfg, window30))
}

/// Beyond the thesis: the ceiling and the estimate modes, σ up to 1.0 (no runs without
/// beyond seeds).
fn beyond_runs(
    a: &Plan,
    ipiv: &Checkpoint,
    models: &Models,
) -> anyhow::Result<(ProtocolConfig, Vec<protocol::Record>)> {
    let methods = vec![
        Method::Vanilla,
        Method::Ipiv(Mode::None),
        Method::Ipiv(Mode::Estimate),
        Method::Ipiv(Mode::Filtered),
        Method::Ipiv(Mode::Hybrid),
        Method::Lqr,
        Method::LqrKf,
        Method::LqrEkf,
    ];
    let cfg = ProtocolConfig {
        sigmas: BEYOND_SIGMAS.to_vec(),
        ..thesis_protocol(methods, a.beyond_seeds, ipiv.thesis_ais()?)?
    };
    let records = if a.beyond_seeds > 0 {
        protocol::run(&cfg, models, &mut || {})?
    } else {
        Vec::new()
    };
    Ok((cfg, records))
}

/// Runs every section and writes the report to `a.out`.
pub fn generate(a: &Plan) -> anyhow::Result<()> {
    let (vanilla, sa_dqn, ipiv) = (
        shipped::load(Algo::Vanilla)?,
        shipped::load(Algo::SaDqn)?,
        shipped::load(Algo::Ipiv)?,
    );
    let models = Models {
        vanilla: Some(vanilla.policy()),
        sa_dqn: Some(sa_dqn.policy()),
        ipiv: Some(ipiv.policy()),
        ipiv_estimate: ipiv.estimate_policy(),
    };
    let (cfg, records, window30_cfg, window30) = thesis_tables(a, &ipiv, &models)?;
    let seed_rows = seed_rows(a)?;
    let (beyond_cfg, beyond_records) = beyond_runs(a, &ipiv, &models)?;
    let noisy = noise_trained(a)?;
    let noisy_seed_rows = noisy_seed_rows(a)?;
    let command = command_line(a);
    let beyond = (a.beyond_seeds > 0).then(|| report::Beyond {
        cfg: &beyond_cfg,
        records: &beyond_records,
        noise_trained: noisy
            .as_ref()
            .map(|(c, r, _)| (c, r.as_slice(), NOISY.obs_noise_max)),
        noisy_seed_rows: &noisy_seed_rows,
    });
    let mut widths = vec![width_trace(&ipiv, "shipped IPIV agent", 3)?];
    if let Some((_, _, i)) = &noisy {
        widths.push(width_trace(i, "noise-trained IPIV agent", 4)?);
    }
    let fig_dir = a
        .out
        .parent()
        .unwrap_or(std::path::Path::new("."))
        .join("figures");
    let mut figures = report::draw_figures(
        &fig_dir,
        "figures",
        &cfg,
        &records,
        beyond.as_ref(),
        &widths,
    )?;
    // The calibrated detector on the default agent (shipped: no training needed).
    let flags = (a.beyond_seeds > 0)
        .then(|| {
            crate::report::flags::run(
                &shipped::noise_aware()?,
                &vanilla.policy(),
                a.beyond_seeds,
                &fig_dir,
                "figures",
            )
        })
        .transpose()?;
    if let Some(f) = &flags {
        figures.extend(f.figures.iter().cloned());
    }
    // The detector against chance, per σ and per scenario.
    let reporting = crate::seed_register::REPORTING.start
        ..crate::seed_register::REPORTING.start + a.beyond_seeds;
    let chance = (a.beyond_seeds > 0)
        .then(|| {
            crate::report::chance::run(
                &shipped::noise_aware()?,
                reporting.clone(),
                &fig_dir,
                "figures",
            )
        })
        .transpose()?;
    if let Some(c) = &chance {
        figures.extend(c.figures.iter().cloned());
    }
    let scenarios = (a.beyond_seeds > 0)
        .then(|| scenarios(a, &vanilla, reporting.clone()))
        .transpose()?;
    let brief = match (&scenarios, &chance) {
        (Some(s), Some(chance)) => Some(crate::report::brief::body(
            &crate::report::brief::BriefInput {
                sweep: (&s.sweep_cfg, &s.sweep),
                warmup0: (&s.warmup0_cfg, &s.warmup0),
                scenarios: &s.results,
                chance,
                seeds: reporting.clone(),
            },
        )),
        _ => None,
    };
    let flags_text = flags
        .as_ref()
        .map(|f| f.markdown.clone() + chance.as_ref().map_or("", |c| c.markdown.as_str()));
    let text = report::markdown(&report::ReportInput {
        command: &command,
        cfg: &cfg,
        records: &records,
        calibration: ipiv.calibration.as_ref(),
        seed_rows: &seed_rows,
        seed_mode: a.seed_mode,
        window30: Some((&window30_cfg, &window30)),
        beyond,
        brief: brief.as_deref(),
        flags: flags_text.as_deref(),
        scenarios: scenarios.as_ref().map(|s| s.markdown.as_str()),
        figures: &figures,
    });
    if let Some(parent) = a.out.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    std::fs::write(&a.out, text).with_context(|| format!("writing {}", a.out.display()))?;
    if let (Some(readme), Some(body)) = (&a.readme, &brief) {
        crate::report::brief::update_readme(readme, body)?;
    }
    Ok(())
}
