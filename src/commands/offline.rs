//! The offline commands — `ipiv train`, `eval` (and `eval --scenarios`), `calibrate`, `report`
//! and `bench` — their arguments and what each prints.

use std::path::PathBuf;

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};

use crate::agent::calibration::{
    self as calibration, AisRule, DEFAULT_BUDGET, DEFAULT_CALIBRATION_EPISODES, DETECTION_SIGMAS,
};
use crate::agent::checkpoint::CALIBRATION_FILE;
use crate::agent::selection::Mode;
use crate::agent::Checkpoint;
use crate::commands::args::{
    load_agent, load_policy_agent, InjectionArgs, PhysicsArgs, SelectionArgs,
};
use crate::config::{Algo, Config};
use crate::experiments::protocol::{self, Method, Models, ProtocolConfig};
use crate::{experiments::bench, experiments::train, report};

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Agent to train: vanilla, ipiv or sa-dqn (ignored when --config names one with `algo`).
    #[arg(long, default_value = "ipiv")]
    pub algo: Algo,
    /// A TOML config (for instance a checkpoint's config.toml) to train from.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override the config's master seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override train.total_steps.
    #[arg(long)]
    pub total_steps: Option<u64>,
    /// Checkpoint directory (default: runs/<algo>-seed<seed>).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Methods, comma-separated: the thesis's vanilla, sa-dqn, ipiv-none, ipiv-rolling,
    /// ipiv-backup, ipiv-rolling+backup; ours ipiv-estimate, ipiv-filtered, ipiv-hybrid; the
    /// reference controllers lqr, lqr+kf, lqr+ekf (filters are told the noise model).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "vanilla,sa-dqn,ipiv-none,ipiv-rolling,ipiv-backup,ipiv-rolling+backup"
    )]
    pub methods: Vec<Method>,
    /// Noise scales σ (raw state units; one outside the range is refused, naming it),
    /// comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0,0.1,0.2,0.3,0.4,0.5")]
    pub sigma: Vec<f64>,
    /// Episodes (seeds) per method and σ (1 to a million).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub seeds: u64,
    /// First seed; episode k uses seed `seed_base + k` for its start state and its noise (the
    /// default is the seed register's reporting range; `ipiv seeds` lists every range).
    #[arg(long, default_value_t = crate::seed_register::REPORTING.start)]
    pub seed_base: u64,
    #[command(flatten)]
    pub injection: InjectionArgs,
    #[command(flatten)]
    pub plant: PhysicsArgs,
    /// Scenario table instead of the σ table: every scenario of `ipiv report`'s "Noise nobody
    /// announces" (bursts, bias, stuck, dropout, lost, spikes, ±30 % pole length) with its own
    /// methods, σ, faults and physics (only --seeds, --seed-base, the checkpoints, the detector
    /// flags and --csv apply; the default IPIV agent is the noise-aware one, hold 10).
    #[arg(long, conflicts_with_all = ["methods", "sigma", "noise", "warmup", "fault", "physics", "physics_draw", "plant_change", "kf_model", "sa_dqn"])]
    pub scenarios: bool,
    /// The sensor monitor's evidence on a sensor whose own noise is --baseline-sigma from
    /// power-on: its thresholds calibrated at --false-alarm-budget on the sensor at its normal,
    /// then each part alone and the combination per σ and per scenario (the main job deciding,
    /// with its own calibrated selection: only --seeds, --seed-base, --baseline-sigma, --ipiv
    /// and --recalibrate apply).
    #[arg(long, conflicts_with_all = ["methods", "sigma", "scenarios", "attack", "noise", "warmup", "fault", "physics", "physics_draw", "plant_change", "kf_model", "sa_dqn", "csv"])]
    pub sensor_evidence: bool,
    /// The sensor monitor's false-alarm budget when it is calibrated anew (--recalibrate): a
    /// share of the readings at the sensor's normal, in (0, 0.5).
    #[arg(long, default_value_t = 0.01, requires = "recalibrate")]
    pub false_alarm_budget: f64,
    /// Calibrate the monitor anew on this run's --baseline-sigma, at --false-alarm-budget, on
    /// this many episodes (from the register's sensor-calibration range); without it, the
    /// checkpoint's own thresholds (`ipiv calibrate --sensor`).
    #[arg(long, requires = "sensor_evidence",
          value_parser = clap::value_parser!(u64).range(1..=1000))]
    pub recalibrate: Option<u64>,
    /// Vanilla checkpoint (also IPIV's backup network); default: the shipped one.
    #[arg(long)]
    pub vanilla: Option<PathBuf>,
    /// SA-DQN checkpoint; default: the shipped one.
    #[arg(long)]
    pub sa_dqn: Option<PathBuf>,
    /// IPIV checkpoint; default: the shipped one.
    #[arg(long)]
    pub ipiv: Option<PathBuf>,
    #[command(flatten)]
    pub selection: SelectionArgs,
    /// Process model of the filter of the IPIV modes told σ: learned (a linear model
    /// identified on the training plant and learnt online, as the policy node's default),
    /// nonlinear (told the physics) or linear. The `-auto` methods are told nothing: their
    /// filter is always the learned one.
    #[arg(long, default_value = "learned")]
    pub kf_model: crate::control::Model,
    /// Also write every episode as CSV here.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Attack the observations instead of adding noise, from the end of the warm-up: untargeted
    /// PGD in an ℓ∞ box of ε clean-state standard deviations per dimension, crafted on the
    /// network `net` names (white-box against that network's policy, a transfer attack against
    /// every other method), as pgd[:eps=E,steps=N,net=vanilla|sa-dqn|ipiv,start=random|clean]
    /// (default steps 10, net vanilla, random start); pgd-aware (net ipiv) stays under the
    /// IPIV detector; pgd-pipeline (net ipiv, start clean) drives the told-nothing filter's
    /// estimate through a copy of ipiv-estimate-auto; --epsilon lists the εs; the cells run on
    /// every core. Without --ipiv
    /// the IPIV network is the thesis agent, as for every `ipiv eval` (`ipiv run`'s is the
    /// noise-aware one).
    #[arg(long, conflicts_with_all = ["sigma", "scenarios"])]
    pub attack: Option<crate::agent::attack::AttackArg>,
    /// With --attack: the box sizes ε, in clean-state standard deviations (default: the
    /// spec's eps if it gives one, else 0.02, 0.05, 0.1, 0.2, 0.5).
    #[arg(long, value_delimiter = ',', requires = "attack")]
    pub epsilon: Option<Vec<f64>>,
}

#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// IPIV checkpoint directory; calibration.json is written into it.
    #[arg(long)]
    pub model: PathBuf,
    /// Noiseless episodes to roll out (and half as many noisy ones per σ, for the recorded
    /// detection delays).
    #[arg(long, default_value_t = DEFAULT_CALIBRATION_EPISODES,
          value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub episodes: u64,
    /// False-alarm budget: the share of clean steps allowed to flag, in (0, 1).
    #[arg(long, default_value_t = DEFAULT_BUDGET)]
    pub budget: f64,
    /// The rule the checkpoint uses by default: motion, quantile or mean.
    #[arg(long, default_value = "motion")]
    pub rule: AisRule,
    /// Calibrate the sensor monitor only (its thresholds at --budget, on the main job's
    /// episodes of a sensor at its own noise --baseline-sigma), keeping the rest of the
    /// checkpoint's calibration.
    #[arg(long)]
    pub sensor: bool,
    /// The range of the sensor's own noise σ₀ the monitor is calibrated over, LO,HI (or one
    /// σ₀): uniform, from power-on; each threshold the most cautious of the calibrations at
    /// LO, the middle and HI.
    #[arg(long, value_delimiter = ',', num_args = 1..=2, default_value = "0.01,0.03", requires = "sensor")]
    pub baseline_sigma: Vec<f64>,
    /// Episodes the monitor is calibrated on (the register's sensor-calibration range).
    #[arg(long, default_value_t = 300, requires = "sensor",
          value_parser = clap::value_parser!(u64).range(1..=1000))]
    pub sensor_episodes: u64,
}

#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Where to write the report.
    #[arg(long, default_value = "docs/RESULTS.md")]
    pub out: PathBuf,
    /// Episodes (seeds) per method and σ (1 to 100: the seed register's reporting range).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    pub seeds: u64,
    /// Training seeds for the robustness section (0 skips it; at most 100).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(0..=100))]
    pub train_seeds: u64,
    /// IPIV selection mode for the robustness section.
    #[arg(long, default_value = "none")]
    pub seed_mode: Mode,
    /// Where the robustness runs are trained (reused when already there).
    #[arg(long, default_value = "runs/report")]
    pub runs: PathBuf,
    /// Seeds per method and σ of the section beyond the thesis (model-based ceiling, estimate
    /// modes, σ up to 1.0; 0 skips it; at most the reporting range's 100).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(0..=100_000))]
    pub beyond_seeds: u64,
    /// A README whose copy of the report's "In brief" section to rewrite (between its
    /// `results:begin` / `results:end` markers), e.g. `--readme README.md`.
    #[arg(long)]
    pub readme: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct TuneFilterArgs {
    /// Episodes per scenario and configuration, from the seed register's `filter-tuning`
    /// range (9000 on; 1 to 500).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=500))]
    pub seeds: u64,
    /// The filter's process model: learned (the default's: no physics), nonlinear (told the
    /// physics) or linear.
    #[arg(long, default_value = "learned")]
    pub kf_model: crate::control::Model,
    /// Only the first N configurations (the shipped constants first).
    #[arg(long)]
    pub only: Option<usize>,
}

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// A few seconds instead of the full measurement.
    #[arg(long)]
    pub quick: bool,
    /// Print JSON instead of Markdown.
    #[arg(long)]
    pub json: bool,
}

pub fn train(a: TrainArgs) -> anyhow::Result<()> {
    let mut cfg = match &a.config {
        Some(p) => {
            let mut c = Config::load(p)?;
            // A config without an `algo` key (say, one that only sets train.obs_noise_max)
            // trains the --algo agent.
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            let names_algo = text
                .parse::<toml::Table>()
                .is_ok_and(|t| t.contains_key("algo"));
            if !names_algo {
                c.algo = a.algo;
            }
            c
        }
        None => Config::for_algo(a.algo),
    };
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    if let Some(n) = a.total_steps {
        cfg.train.total_steps = n;
    }
    cfg.validate()?;
    let out = a
        .out
        .unwrap_or_else(|| PathBuf::from(format!("runs/{}-seed{}", cfg.algo, cfg.seed)));
    let stop = crate::commands::args::stop_flag()?;
    let bar = ProgressBar::new(cfg.train.total_steps);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} steps {msg} [{elapsed} < {eta}]")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let summary = train::train(&cfg, &out, &stop, &mut |p| {
        bar.set_position(p.step);
        bar.set_message(format!(
            "ep {} last {:.0} best eval {:.1}",
            p.episodes, p.last_return, p.best_eval
        ));
    })
    .with_context(|| format!("training {} into {}", cfg.algo, out.display()))?;
    bar.finish_and_clear();
    println!(
        "{} seed {}: saved step {} eval {:.1} ± {:.1} ({} episodes); {} steps, {} updates, {:.1} s, {:.0} updates/s{}",
        cfg.algo,
        cfg.seed,
        summary.saved_step,
        summary.saved_eval.mean,
        summary.saved_eval.std,
        summary.saved_eval.episodes,
        summary.env_steps,
        summary.updates,
        summary.wall_time_s,
        summary.updates_per_s,
        if summary.interrupted { " (interrupted)" } else { "" }
    );
    println!("checkpoint: {}", out.display());
    Ok(())
}

/// `ipiv eval --sensor-evidence`: the sensor monitor calibrated, then scored per σ and per
/// scenario on the default agent's main job.
fn sensor_evidence(a: EvalArgs) -> anyhow::Result<()> {
    crate::agent::sensor_monitor::check_budget("--false-alarm-budget", a.false_alarm_budget)?;
    if a.seeds == 0 || a.seed_base.checked_add(a.seeds).is_none() {
        bail!("--seeds {} from --seed-base {}: need at least one seed, and the seeds must not pass {}", a.seeds, a.seed_base, u64::MAX);
    }
    let ipiv = load_policy_agent(&a.ipiv)?;
    let baseline = a.injection.baseline_sigma;
    crate::env::noise::NoiseModel::none().with_baseline(baseline)?;
    let started = std::time::Instant::now();
    let (thresholds, whose) = match a.recalibrate {
        Some(n) => {
            let cal = crate::seed_register::SENSOR_CALIBRATION.first(n);
            let t = crate::report::sensor::calibrate(&ipiv, [baseline; 2], a.false_alarm_budget, cal.clone())?;
            (t, format!("calibrated anew on seeds {}–{}", cal.start, cal.end - 1))
        }
        None => (
            ipiv.calibration()?.sensor.with_context(|| format!("checkpoint {}: its calibration has no sensor monitor; run `ipiv calibrate --sensor --model DIR`, or give --recalibrate N", ipiv.source.display()))?,
            "the checkpoint's own".to_string(),
        ),
    };
    let bar = ProgressBar::new(
        (crate::report::chance::SIGMAS.len() + crate::experiments::scenarios::SCENARIOS.len())
            as u64,
    );
    let rows = crate::report::sensor::evidence(
        &ipiv,
        thresholds,
        baseline,
        a.seed_base..a.seed_base + a.seeds,
        &mut |what| {
            bar.set_message(what.to_string());
            bar.inc(1);
        },
    )?;
    bar.finish_and_clear();
    let seeds = a.seed_base..a.seed_base + a.seeds;
    print!(
        "{}",
        crate::report::sensor::document(&ipiv, &thresholds, &whose, baseline, seeds, &rows)
    );
    eprintln!(
        "ipiv eval --sensor-evidence: {:.1} s",
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// `ipiv eval --scenarios`: the scenario table on the default agent (the main job's setting:
/// flags held 10 steps unless --hold says otherwise).
fn scenarios(mut a: EvalArgs) -> anyhow::Result<()> {
    let vanilla = load_agent(&a.vanilla, Algo::Vanilla)?;
    let ipiv = load_policy_agent(&a.ipiv)?;
    a.selection
        .detector
        .hold
        .get_or_insert(crate::agent::selection::MAIN_JOB_HOLD);
    let selection = a.selection.resolve(Mode::None, Some(&ipiv))?;
    let models = Models {
        vanilla: Some(vanilla.policy()),
        sa_dqn: None,
        ipiv: Some(ipiv.policy()),
        ipiv_estimate: ipiv.estimate_policy(),
    };
    if a.seeds == 0 || a.seed_base.checked_add(a.seeds).is_none() {
        bail!("--seeds {} from --seed-base {}: need at least one seed, and the seeds must not pass {}", a.seeds, a.seed_base, u64::MAX);
    }
    let methods = crate::experiments::scenarios::METHODS;
    let bar = ProgressBar::new(
        (crate::experiments::scenarios::SCENARIOS.len() * methods.len()) as u64 * a.seeds,
    );
    let started = std::time::Instant::now();
    let results = crate::experiments::scenarios::run(
        &methods,
        &models,
        selection,
        a.seeds,
        a.seed_base,
        &mut || bar.inc(1),
    )?;
    bar.finish_and_clear();
    println!(
        "Noise nobody announces: ipiv {} (hold {}), in {:.1} s. {}\n\n{}\n\n{}\n{}\n{}",
        ipiv.source.display(),
        selection.hold(),
        started.elapsed().as_secs_f64(),
        crate::experiments::scenarios::note(a.seeds, a.seed_base),
        crate::seed_register::describe(a.seed_base..a.seed_base + a.seeds),
        crate::experiments::scenarios::returns_table(&results, &methods),
        crate::experiments::scenarios::paired_table(&results),
        crate::experiments::scenarios::detection_table(&results)
    );
    if let Some(p) = &a.csv {
        // one CSV with the scenario as its first column
        let mut out = String::new();
        for (k, (sc, records)) in results.iter().enumerate() {
            for (i, line) in protocol::csv(records).lines().enumerate() {
                match (i, k) {
                    (0, 0) => out.push_str(&format!("scenario,{line}\n")),
                    (0, _) => {}
                    _ => out.push_str(&format!("\"{}\",{line}\n", sc.name)),
                }
            }
        }
        std::fs::write(p, out).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

/// The first item of a list that an earlier one repeats.
fn repeated<T: PartialEq>(items: &[T]) -> Option<&T> {
    items
        .iter()
        .enumerate()
        .find(|(i, x)| items[..*i].contains(x))
        .map(|(_, x)| x)
}

/// The checkpoints `ipiv eval` needs — vanilla, SA-DQN, IPIV, each only if asked — and the
/// selection the IPIV checkpoint's calibration gives (unused without one).
#[allow(clippy::type_complexity)]
fn checkpoints(
    a: &EvalArgs,
    vanilla: bool,
    sa_dqn: bool,
    ipiv: bool,
) -> anyhow::Result<(
    Option<Checkpoint>,
    Option<Checkpoint>,
    Option<Checkpoint>,
    crate::agent::selection::SelectionConfig,
)> {
    let load = |wanted: bool, path: &Option<PathBuf>, algo| {
        wanted.then(|| load_agent(path, algo)).transpose()
    };
    let vanilla = load(vanilla, &a.vanilla, Algo::Vanilla)?;
    let sa_dqn = load(sa_dqn, &a.sa_dqn, Algo::SaDqn)?;
    let ipiv = load(ipiv, &a.ipiv, Algo::Ipiv)?;
    let selection = match &ipiv {
        Some(c) => a.selection.resolve(Mode::None, Some(c))?,
        // unused (no IPIV method), but a valid one all the same
        None => a.selection.config(Mode::None, f64::MAX).build()?,
    };
    Ok((vanilla, sa_dqn, ipiv, selection))
}

/// The protocol `a` asks for at `sigmas`, with `selection` and the NIS reference's threshold.
fn protocol_config(
    a: &EvalArgs,
    sigmas: Vec<f64>,
    selection: crate::agent::selection::SelectionConfig,
    nis_threshold: Option<f64>,
) -> ProtocolConfig {
    ProtocolConfig {
        methods: a.methods.clone(),
        sigmas,
        seeds: a.seeds,
        seed_base: a.seed_base,
        noise: a.injection.noise,
        warmup: a.injection.warmup,
        baseline: a.injection.baseline_sigma,
        selection,
        filter: a.kf_model,
        fault: a.injection.fault,
        physics: a.plant.plant(),
        nis_threshold,
    }
}

pub fn eval(a: EvalArgs) -> anyhow::Result<()> {
    if let Some(p) = &a.csv {
        crate::commands::args::check_output("--csv", p)?;
    }
    if a.scenarios {
        return scenarios(a);
    }
    if a.sensor_evidence {
        return sensor_evidence(a);
    }
    if let Some(attack) = a.attack {
        let epsilons = match (&a.epsilon, attack.eps_given) {
            (Some(_), true) => {
                bail!("--attack gives eps and --epsilon gives the εs: give them once")
            }
            (Some(e), false) => e.clone(),
            (None, true) => vec![attack.spec.epsilon],
            (None, false) => crate::agent::attack::DEFAULT_EPSILONS.to_vec(),
        };
        if let Some(e) = repeated(&epsilons) {
            bail!("--epsilon: {} is given twice", crate::error::shown(*e));
        }
        return attacked(&a, attack.spec, &epsilons);
    }
    if let Some(m) = repeated(&a.methods) {
        bail!("--methods: {} is given twice", m.name());
    }
    if let Some(s) = repeated(&a.sigma) {
        bail!("--sigma: {} is given twice", crate::error::shown(*s));
    }
    let uses = |f: fn(&Method) -> bool| a.methods.iter().any(f);
    let (vanilla, sa_dqn, ipiv, selection) = checkpoints(
        &a,
        uses(|m| m.needs_vanilla()),
        uses(|m| *m == Method::SaDqn),
        uses(|m| m.ipiv_mode().is_some()),
    )?;
    let nis = (ipiv.as_ref())
        .and_then(|c| c.calibration.as_ref())
        .and_then(|c| c.budgeted.as_ref())
        .map(|b| b.nis_threshold);
    let cfg = protocol_config(&a, a.sigma.clone(), selection, nis);
    cfg.validate()?;
    let models = Models {
        vanilla: vanilla.as_ref().map(Checkpoint::policy),
        sa_dqn: sa_dqn.as_ref().map(Checkpoint::policy),
        ipiv: ipiv.as_ref().map(Checkpoint::policy),
        ipiv_estimate: ipiv.as_ref().and_then(Checkpoint::estimate_policy),
    };
    let total = (cfg.methods.len() * cfg.sigmas.len()) as u64 * cfg.seeds;
    let bar = ProgressBar::new(total);
    let started = std::time::Instant::now();
    let records = protocol::run(&cfg, &models, &mut || bar.inc(1))?;
    bar.finish_and_clear();
    println!(
        "{}",
        eval_heading(
            &a,
            [&vanilla, &sa_dqn, &ipiv],
            selection,
            records.len(),
            started.elapsed().as_secs_f64()
        )
    );
    println!(
        "{}\n",
        crate::seed_register::describe(a.seed_base..a.seed_base + a.seeds)
    );
    println!(
        "Episode return, mean ± std (Table 5.2)\n\n{}",
        protocol::returns_table(&cfg, &records)
    );
    println!(
        "{}\n\n{}",
        protocol::ci_note(),
        protocol::ci_table(&cfg, &records)
    );
    if cfg.methods.iter().any(|m| m.ipiv_mode().is_some()) {
        println!(
            "Noise detection (Table 5.3)\n\n{}",
            protocol::detection_table(&cfg, &records)
        );
        println!(
            "Noise detection as a detector (noise onset at step {}; NIS reference: a Kalman filter assuming clean sensors, at the calibration's budget)\n\n{}",
            a.injection.warmup,
            protocol::detector_table(&cfg, &records)
        );
    }
    if let Some(path) = &a.csv {
        std::fs::write(path, protocol::csv(&records))
            .with_context(|| format!("writing {}", path.display()))?;
        println!("episodes: {}", path.display());
    }
    Ok(())
}

/// `ipiv eval --attack`: every method under PGD at each ε, with the clean-state standard
/// deviations the box is scaled by.
fn attacked(
    a: &EvalArgs,
    attack: crate::agent::attack::AttackSpec,
    epsilons: &[f64],
) -> anyhow::Result<()> {
    use crate::agent::attack::Target;
    use crate::experiments::attacks;
    for &e in epsilons {
        crate::agent::attack::AttackSpec {
            epsilon: e,
            ..attack
        }
        .validate()
        .context("--epsilon")?;
    }
    let uses = |f: fn(&Method) -> bool| a.methods.iter().any(f);
    // the vanilla network always: its clean episodes scale the box
    let (vanilla, sa_dqn, ipiv, selection) = checkpoints(
        a,
        true,
        uses(|m| *m == Method::SaDqn) || attack.target == Target::SaDqn,
        uses(|m| m.ipiv_mode().is_some()) || attack.target == Target::Ipiv,
    )?;
    let cfg = protocol_config(a, vec![0.0], selection, None);
    let models = Models {
        vanilla: vanilla.as_ref().map(Checkpoint::policy),
        sa_dqn: sa_dqn.as_ref().map(Checkpoint::policy),
        ipiv: ipiv.as_ref().map(Checkpoint::policy),
        ipiv_estimate: ipiv.as_ref().and_then(Checkpoint::estimate_policy),
    };
    let range = crate::seed_register::ATTACK_SCALE;
    let scale_net = models.vanilla.as_ref().context("the vanilla network")?;
    let scale = attacks::clean_state_std(scale_net, range.start..range.end)?;
    let total = (cfg.methods.len() * epsilons.len()) as u64 * cfg.seeds;
    let bar = ProgressBar::new(total);
    let started = std::time::Instant::now();
    let threads = std::thread::available_parallelism().map_or(1, usize::from);
    let sensor = ipiv
        .as_ref()
        .and_then(|c| c.calibration.as_ref())
        .and_then(|c| c.sensor);
    let records = attacks::run(
        &cfg,
        &models,
        attack,
        (epsilons, scale),
        threads,
        &|| bar.inc(1),
        sensor,
    )?;
    bar.finish_and_clear();
    println!(
        "Attack {} from step {} at ε = {}, {} episodes in {:.1} s",
        attack.search(),
        a.injection.warmup,
        epsilons
            .iter()
            .map(|e| e.to_string())
            .collect::<Vec<_>>()
            .join(", "),
        records.len(),
        started.elapsed().as_secs_f64()
    );
    println!(
        "The box: ε × the clean-state standard deviations [x, ẋ, θ, θ̇] = [{}], measured on the vanilla network's clean episodes (seeds {}–{}, the register's {})",
        scale.map(|v| format!("{v:.4}")).join(", "),
        range.start,
        range.end - 1,
        range.name
    );
    println!(
        "{}
",
        crate::seed_register::describe(a.seed_base..a.seed_base + a.seeds)
    );
    println!(
        "Episode return under attack, mean [95 % CI]\n\n{}",
        attacks::returns_table(&cfg, epsilons, &records)
    );
    if cfg.methods.iter().any(|m| m.ipiv_mode().is_some()) {
        println!(
            "The flag on attacked steps and on the clean steps before the attack\n\n{}",
            attacks::detection_table(&cfg, epsilons, &records)
        );
    }
    if models.ipiv.is_some() {
        let areas = attacks::roc_areas(&cfg, &models, attack, (epsilons, scale), threads, sensor)?;
        println!(
            "Per-step detection of the attacked steps against the same steps of the same seeds' clean episodes, on {}'s episodes: ROC area per ε (the intervals' statistic is {})\n\n{}",
            attacks::PIPELINE.name(),
            cfg.selection.statistic(),
            attacks::roc_table(&areas)
        );
    }
    if let Some(path) = &a.csv {
        std::fs::write(path, protocol::csv(&records))
            .with_context(|| format!("writing {}", path.display()))?;
        println!("episodes (their sigma column holds ε): {}", path.display());
    }
    Ok(())
}

/// The heading `ipiv eval` prints above its tables: the conditions, the seeds, the agents, the
/// detector and how long it took.
fn eval_heading(
    a: &EvalArgs,
    [vanilla, sa_dqn, ipiv]: [&Option<Checkpoint>; 3],
    selection: crate::agent::selection::SelectionConfig,
    episodes: usize,
    elapsed_s: f64,
) -> String {
    let ais = selection.ais();
    let names = |c: &Option<Checkpoint>| {
        c.as_ref()
            .map_or("–".into(), |c| c.source.display().to_string())
    };
    format!(
        "CartPole-v1, {} noise after {} clean steps{}{}, seeds {}..{} per σ; vanilla {}, sa-dqn {}, ipiv {}; {}; {} episodes in {:.1} s\n",
        a.injection.noise.name(),
        a.injection.warmup,
        if a.injection.fault == crate::env::fault::Fault::none() {
            String::new()
        } else {
            format!(", fault {}", a.injection.fault)
        },
        if a.plant.plant().is_gymnasium() {
            String::new()
        } else {
            format!(", {}", a.plant.plant().describe())
        },
        a.seed_base,
        a.seed_base + a.seeds - 1,
        names(vanilla),
        names(sa_dqn),
        names(ipiv),
        if ipiv.is_some() {
            format!(
                "AIS {} on the {} statistic, K {}, W {}, w {}",
                crate::error::shown((ais * 100.0).round() / 100.0),
                selection.statistic(),
                a.selection.backup_after,
                a.selection.window,
                crate::error::shown(a.selection.blend)
            )
        } else {
            "no IPIV method, no detector".into()
        },
        episodes,
        elapsed_s
    )
}

pub fn calibrate(a: CalibrateArgs) -> anyhow::Result<()> {
    if a.sensor {
        crate::agent::sensor_monitor::check_budget("--budget", a.budget)?;
    }
    let ckpt = Checkpoint::load(&a.model)?;
    if ckpt.config.algo != Algo::Ipiv {
        bail!(
            "checkpoint {}: is a {} agent; only IPIV agents have intervals to calibrate",
            a.model.display(),
            ckpt.config.algo
        );
    }
    if a.sensor {
        return calibrate_sensor(&a, ckpt);
    }
    let cal = calibration::calibrate(&ckpt.policy(), a.episodes, a.budget, a.rule)?;
    Checkpoint::save_calibration(&a.model, &cal)?;
    let b = cal
        .budgeted
        .as_ref()
        .context("calibration without a budget")?;
    let rate = |r: f64| format!("{:.2} %", 100.0 * r);
    println!(
        "{} noiseless episodes, {} steps (seeds from {}); widest interval p50 {:.3}, p90 {:.3}, p95 {:.3}, p99 {:.3}, max {:.3}",
        cal.episodes, cal.steps, cal.seed_base, cal.p50, cal.p90, cal.p95, cal.p99, cal.max,
    );
    println!(
        "mean rule (thesis): AIS {:.3} on the widest interval",
        cal.mean_width
    );
    for (name, s) in [("quantile", &b.quantile), ("motion", &b.motion)] {
        println!(
            "{name} rule: AIS {:.3} on the {} statistic, clean steps flagged {}; median delay after onset at σ {:?}: {} steps",
            s.ais,
            s.statistic,
            rate(s.false_alarm_rate),
            DETECTION_SIGMAS,
            s.median_delay
                .iter()
                .map(|d| d.map_or("–".to_string(), |d| format!("{d:.1}")))
                .collect::<Vec<_>>()
                .join(" / ")
        );
    }
    println!(
        "NIS reference: threshold {:.4e}, clean steps flagged {}\nbudget {}, default rule {}\nwrote {} (the sensor monitor's thresholds follow from these: `ipiv calibrate --sensor --model DIR` calibrates them anew)",
        b.nis_threshold,
        rate(b.nis_false_alarm_rate),
        rate(b.budget),
        b.default_rule,
        a.model.join(CALIBRATION_FILE).display()
    );
    Ok(())
}

/// `ipiv calibrate --sensor`: the sensor monitor's thresholds, written into the checkpoint's
/// calibration beside what it has.
fn calibrate_sensor(a: &CalibrateArgs, mut ckpt: Checkpoint) -> anyhow::Result<()> {
    if a.baseline_sigma.len() > 2 {
        bail!(
            "--baseline-sigma: {} values (give one σ₀, or the range LO,HI)",
            a.baseline_sigma.len()
        );
    }
    for &b in &a.baseline_sigma {
        crate::env::noise::NoiseModel::none().with_baseline(b)?;
    }
    let range = [
        a.baseline_sigma[0],
        *a.baseline_sigma.last().context("--baseline-sigma")?,
    ];
    let seeds = crate::seed_register::SENSOR_CALIBRATION.first(a.sensor_episodes);
    let t = crate::report::sensor::calibrate(&ckpt, range, a.budget, seeds.clone())?;
    let mut cal = ckpt.calibration()?.clone();
    cal.sensor = Some(t);
    Checkpoint::save_calibration(&a.model, &cal)?;
    ckpt.calibration = Some(cal);
    println!(
        "sensor monitor on {} episodes (seeds {}–{}) at σ₀ = {} … {}: {}\nwrote {}",
        seeds.end - seeds.start,
        seeds.start,
        seeds.end - 1,
        range[0],
        range[1],
        crate::report::sensor::thresholds_line(&t),
        a.model.join(CALIBRATION_FILE).display()
    );
    Ok(())
}

pub fn report(a: ReportArgs) -> anyhow::Result<()> {
    // the report creates its directory itself; a directory in place of the file is refused
    if a.out.is_dir() {
        bail!(
            "--out {}: is a directory (give a file name)",
            a.out.display()
        );
    }
    // Every section runs on the seed register's reporting range: no more seeds than it has.
    let reporting = crate::seed_register::REPORTING;
    for (flag, n) in [("--seeds", a.seeds), ("--beyond-seeds", a.beyond_seeds)] {
        if n > reporting.len() {
            bail!(
                "{flag} {n}: the report runs on the seed register's reporting range, {}–{} ({} \
                 seeds); declare a larger range in src/seed_register.rs first",
                reporting.start,
                reporting.end - 1,
                reporting.len()
            );
        }
    }
    if let Some(r) = &a.readme {
        if a.beyond_seeds == 0 {
            bail!(
                "--readme {}: the README quotes the sections beyond the thesis, which \
                 --beyond-seeds 0 skips",
                r.display()
            );
        }
        report::brief::check_readme(r)?;
    }
    report::generate::generate(&report::generate::Plan {
        out: a.out.clone(),
        seeds: a.seeds,
        train_seeds: a.train_seeds,
        seed_mode: a.seed_mode,
        runs: a.runs,
        beyond_seeds: a.beyond_seeds,
        readme: a.readme,
    })?;
    println!("wrote {}", a.out.display());
    Ok(())
}

pub fn tune_filter(a: TuneFilterArgs) -> anyhow::Result<()> {
    let seeds = crate::seed_register::FILTER_TUNING.first(a.seeds);
    let mut candidates = crate::experiments::tuning::candidates();
    candidates.truncate(a.only.unwrap_or(usize::MAX));
    let bar = ProgressBar::new(candidates.len() as u64);
    let started = std::time::Instant::now();
    let table =
        crate::experiments::tuning::table(a.kf_model, &candidates, seeds.clone(), &mut || {
            bar.inc(1)
        })?;
    bar.finish_and_clear();
    println!(
        "The told-nothing filter's adaptation constants, each varied alone around the shipped \
         ones: mean return of the LQR on its estimate per scenario (the scenario table's), {} \
         episodes each, in {:.1} s.\n{}\n\n{table}",
        a.seeds,
        started.elapsed().as_secs_f64(),
        crate::seed_register::describe(seeds)
    );
    Ok(())
}

pub fn bench(a: BenchArgs) -> anyhow::Result<()> {
    let size = if a.quick {
        bench::BenchSize::quick()
    } else {
        bench::BenchSize::full()
    };
    let report = bench::run(size)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.to_markdown());
    }
    Ok(())
}
