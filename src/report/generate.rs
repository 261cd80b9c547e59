//! `ipiv report`'s orchestration: every section of docs/RESULTS.md run in turn — the thesis's
//! protocol on the shipped agents, PastAvgWindow = 30, the training seeds (trained here, or
//! reused), beyond the thesis, noise-aware training, the calibrated detector and the
//! scenarios — and the report written ([`super::markdown`]).

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use anyhow::Context;

use crate::agent::selection::{Mode, SelectionConfig};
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
fn thesis_protocol(methods: Vec<Method>, seeds: u64, ais: f64) -> ProtocolConfig {
    ProtocolConfig {
        methods,
        sigmas: vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5],
        seeds,
        seed_base: crate::seed_register::REPORTING.start,
        noise: NoiseKind::Uniform,
        warmup: DEFAULT_WARMUP,
        selection: SelectionConfig::thesis(Mode::None, ais),
        filter: crate::control::Model::default(),
        fault: crate::env::fault::Fault::none(),
        physics: crate::env::Plant::default(),
        nis_threshold: None,
    }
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

/// Runs every section and writes the report to `a.out`.
pub fn generate(a: &Plan) -> anyhow::Result<()> {
    let (vanilla, sa_dqn, ipiv) = (
        shipped::load(Algo::Vanilla)?,
        shipped::load(Algo::SaDqn)?,
        shipped::load(Algo::Ipiv)?,
    );
    let cfg = thesis_protocol(Method::ALL.to_vec(), a.seeds, ipiv.thesis_ais()?);
    let models = Models {
        vanilla: Some(vanilla.policy()),
        sa_dqn: Some(sa_dqn.policy()),
        ipiv: Some(ipiv.policy()),
        ipiv_estimate: ipiv.estimate_policy(),
    };
    let records = protocol::run(&cfg, &models, &mut || {})?;
    // The rolling modes with the thesis's PastAvgWindow = 30.
    let window30_cfg = ProtocolConfig {
        methods: vec![
            Method::Ipiv(Mode::Rolling),
            Method::Ipiv(Mode::RollingBackup),
        ],
        selection: SelectionConfig {
            window: 30,
            ..cfg.selection
        },
        ..cfg.clone()
    };
    let window30 = protocol::run(&window30_cfg, &models, &mut || {})?;
    let mut seed_rows = Vec::new();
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
        let c = thesis_protocol(vec![Method::Vanilla, method], a.seeds, i.thesis_ais()?);
        let m = Models {
            vanilla: Some(v.policy()),
            sa_dqn: None,
            ipiv: Some(i.policy()),
            ipiv_estimate: i.estimate_policy(),
        };
        let r = protocol::run(&c, &m, &mut || {})?;
        seed_rows.push(report::SeedRow {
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
    // Beyond the thesis: the ceiling and the estimate modes, σ up to 1.0.
    let sigmas = vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.75, 1.0];
    let beyond_methods = vec![
        Method::Vanilla,
        Method::Ipiv(Mode::None),
        Method::Ipiv(Mode::Estimate),
        Method::Ipiv(Mode::Filtered),
        Method::Ipiv(Mode::Hybrid),
        Method::Lqr,
        Method::LqrKf,
        Method::LqrEkf,
    ];
    let beyond_cfg = ProtocolConfig {
        sigmas: sigmas.clone(),
        ..thesis_protocol(beyond_methods, a.beyond_seeds, ipiv.thesis_ais()?)
    };
    let beyond_records = if a.beyond_seeds > 0 {
        protocol::run(&beyond_cfg, &models, &mut || {})?
    } else {
        Vec::new()
    };
    // Noise-aware training (with the robustness runs): seed 0, σ ~ U(0, 0.5) per episode.
    let noisy = if a.beyond_seeds > 0 && a.train_seeds > 0 {
        let v = trained(
            Algo::Vanilla,
            0,
            Some(NOISY),
            &a.runs.join("vanilla-noisy-seed0"),
        )?;
        let i = trained(Algo::Ipiv, 0, Some(NOISY), &a.runs.join("ipiv-noisy-seed0"))?;
        let c = ProtocolConfig {
            sigmas: sigmas.clone(),
            ..thesis_protocol(
                std::iter::once(Method::Vanilla)
                    .chain(Method::IPIV_MODES)
                    .collect(),
                a.beyond_seeds,
                i.thesis_ais()?,
            )
        };
        let m = Models {
            vanilla: Some(v.policy()),
            sa_dqn: None,
            ipiv: Some(i.policy()),
            ipiv_estimate: i.estimate_policy(),
        };
        let r = protocol::run(&c, &m, &mut || {})?;
        Some((c, r, i))
    } else {
        None
    };
    // The noise-trained IPIV agent over the training seeds: rolling and filtered.
    let mut noisy_seed_rows = Vec::new();
    if a.beyond_seeds > 0 {
        for seed in 0..a.train_seeds {
            let dir = a.runs.join(format!("ipiv-noisy-seed{seed}"));
            let i = trained(Algo::Ipiv, seed, Some(NOISY), &dir)?;
            let (rolling, filtered) = (Method::Ipiv(Mode::Rolling), Method::Ipiv(Mode::Filtered));
            let c = ProtocolConfig {
                sigmas: sigmas.clone(),
                ..thesis_protocol(vec![rolling, filtered], a.beyond_seeds, i.thesis_ais()?)
            };
            let m = Models {
                vanilla: None,
                sa_dqn: None,
                ipiv: Some(i.policy()),
                ipiv_estimate: i.estimate_policy(),
            };
            let r = protocol::run(&c, &m, &mut || {})?;
            let per = |method| {
                c.sigmas
                    .iter()
                    .map(|&s| protocol::episode_returns(&r, method, s))
                    .collect()
            };
            noisy_seed_rows.push(report::SeedRow {
                train_seed: seed,
                first: per(rolling),
                second: per(filtered),
            });
        }
    }
    let command = format!(
        "ipiv report --seeds {} --train-seeds {} --seed-mode {} --beyond-seeds {}{}",
        a.seeds,
        a.train_seeds,
        a.seed_mode,
        a.beyond_seeds,
        a.readme
            .as_ref()
            .map_or(String::new(), |r| format!(" --readme {}", r.display()))
    );
    let beyond = (a.beyond_seeds > 0).then(|| report::Beyond {
        cfg: &beyond_cfg,
        records: &beyond_records,
        noise_trained: noisy
            .as_ref()
            .map(|(c, r, _)| (c, r.as_slice(), NOISY.obs_noise_max)),
        noisy_seed_rows: &noisy_seed_rows,
    });
    // Fig. 5.3/5.4: the widest interval over one episode (seed 0), noiseless and at σ = 0.3.
    let trace =
        |agent: &Checkpoint, label: &str| -> anyhow::Result<(String, Vec<report::Trace>, f64)> {
            let ais = agent.thesis_ais()?;
            let mut traces = Vec::new();
            for sigma in [0.0, 0.3] {
                let mut c = PiController::new(
                    agent.policy(),
                    None,
                    SelectionConfig::thesis(Mode::None, ais),
                    None,
                )?;
                let noise = NoiseModel::new(NoiseKind::Uniform, sigma, DEFAULT_WARMUP)?;
                traces.push(report::Trace {
                    label: format!("σ = {sigma}"),
                    decisions: crate::experiments::eval::trace_episode(&mut c, &noise, 0)?,
                });
            }
            Ok((
                format!(
                    "Fig. 5.{} — interval width and AIS over one episode, {label}",
                    3
                ),
                traces,
                ais,
            ))
        };
    let mut widths = vec![trace(&ipiv, "shipped IPIV agent")?];
    if let Some((_, _, i)) = &noisy {
        let (mut title, t, ais) = trace(i, "noise-trained IPIV agent")?;
        title = title.replacen("5.3", "5.4", 1);
        widths.push((title, t, ais));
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
    // Noise nobody announces: told nothing, faults and model mismatch, on the default agent.
    let scenarios = (a.beyond_seeds > 0)
        .then(|| -> anyhow::Result<_> {
            let agent = shipped::noise_aware()?;
            let sel = crate::experiments::scenarios::main_job_selection(&agent)?;
            let models = Models {
                vanilla: Some(vanilla.policy()),
                sa_dqn: None,
                ipiv: Some(agent.policy()),
                ipiv_estimate: agent.estimate_policy(),
            };
            let sweep_cfg =
                crate::experiments::scenarios::sweep_config(sel, a.beyond_seeds, reporting.start);
            let sweep = protocol::run(&sweep_cfg, &models, &mut || {})?;
            let results = crate::experiments::scenarios::run(
                &crate::experiments::scenarios::METHODS,
                &models,
                sel,
                a.beyond_seeds,
                reporting.start,
                &mut || {},
            )?;
            let step = crate::experiments::scenarios::sigma_step(
                &models,
                sel,
                Mode::Estimate,
                reporting.clone(),
            )?;
            let warmup0_cfg = ProtocolConfig {
                warmup: 0,
                ..sweep_cfg.clone()
            };
            let warmup0 = protocol::run(&warmup0_cfg, &models, &mut || {})?;
            let markdown = crate::experiments::scenarios::markdown(
                (&sweep_cfg, &sweep),
                (&warmup0_cfg, &warmup0),
                &results,
                &step,
                a.beyond_seeds,
                reporting.start,
            );
            Ok((markdown, sweep_cfg, sweep, results, warmup0_cfg, warmup0))
        })
        .transpose()?;
    let brief = match (&scenarios, &chance) {
        (Some((_, sweep_cfg, sweep, results, warmup0_cfg, warmup0)), Some(chance)) => Some(
            crate::report::brief::body(&crate::report::brief::BriefInput {
                sweep: (sweep_cfg, sweep),
                warmup0: (warmup0_cfg, warmup0),
                scenarios: results,
                chance,
                seeds: reporting.clone(),
            }),
        ),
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
        scenarios: scenarios.as_ref().map(|s| s.0.as_str()),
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
