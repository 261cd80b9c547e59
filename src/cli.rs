//! The `ipiv` command line (clap derive): train, eval and bench.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use crate::agent::{Checkpoint, ReturnStats};
use crate::config::{Algo, Config};
use crate::noise::{NoiseKind, NoiseModel, DEFAULT_WARMUP};
use crate::{bench, eval, shipped, train};

/// IPIV-DQN: a Double DQN whose prediction intervals say when to distrust the sensors.
#[derive(Debug, Parser)]
#[command(name = "ipiv", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train an agent and write a checkpoint directory.
    Train(TrainArgs),
    /// Evaluate agents (the shipped ones by default) on CartPole-v1 under observation noise.
    Eval(EvalArgs),
    /// Measure environment steps/s, updates/s and policy latency.
    Bench(BenchArgs),
}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Agent to train: vanilla, ipiv or sa-dqn (ignored when --config names one).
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
    /// Checkpoint directories to evaluate (repeatable); default: the shipped agents.
    #[arg(long = "model")]
    pub models: Vec<PathBuf>,
    /// Shipped agents to evaluate when no --model is given.
    #[arg(long, value_delimiter = ',', default_value = "vanilla,ipiv,sa-dqn")]
    pub algos: Vec<Algo>,
    /// Noise scales σ (raw state units), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub sigma: Vec<f64>,
    /// Episodes (seeds) per agent and σ.
    #[arg(long, default_value_t = 20)]
    pub seeds: u64,
    /// First seed; episode k uses seed `seed_base + k`.
    #[arg(long, default_value_t = 0)]
    pub seed_base: u64,
    /// Noise model: uniform (the thesis's) or gaussian.
    #[arg(long, default_value = "uniform")]
    pub noise: NoiseKind,
    /// Noise-free observations at the start of each episode.
    #[arg(long, default_value_t = DEFAULT_WARMUP)]
    pub warmup: u32,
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

/// Parses the command line and runs it.
pub fn run() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Train(a) => train_cmd(a),
        Command::Eval(a) => eval_cmd(a),
        Command::Bench(a) => bench_cmd(a),
    }
}

fn train_cmd(a: TrainArgs) -> anyhow::Result<()> {
    let mut cfg = match &a.config {
        Some(p) => Config::load(p)?,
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
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .context("installing the Ctrl-C handler")?;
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

fn eval_cmd(a: EvalArgs) -> anyhow::Result<()> {
    if a.sigma.is_empty() {
        bail!("--sigma: give at least one noise scale");
    }
    if a.seeds == 0 {
        bail!("--seeds: need at least one seed");
    }
    let noises = a
        .sigma
        .iter()
        .map(|&s| NoiseModel::new(a.noise, s, a.warmup).context("--sigma"))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let agents: Vec<(String, Checkpoint)> = if a.models.is_empty() {
        a.algos
            .iter()
            .map(|&algo| Ok((format!("{algo} (shipped)"), shipped::load(algo)?)))
            .collect::<anyhow::Result<_>>()?
    } else {
        a.models
            .iter()
            .map(|p| Ok((p.display().to_string(), Checkpoint::load(p)?)))
            .collect::<anyhow::Result<_>>()?
    };
    println!(
        "CartPole-v1, {} noise after {} clean steps, seeds {}..{}\n",
        match a.noise {
            NoiseKind::Uniform => "uniform",
            NoiseKind::Gaussian => "gaussian",
        },
        a.warmup,
        a.seed_base,
        a.seed_base + a.seeds - 1
    );
    println!("| agent | σ | mean ± std | 95 % CI | min | max | episodes |");
    println!("|---|---|---|---|---|---|---|");
    for (name, ckpt) in &agents {
        let policy = ckpt.policy();
        for noise in &noises {
            let r = eval::returns(&policy, noise, a.seed_base..a.seed_base + a.seeds)?;
            let s = ReturnStats::of(&r);
            println!(
                "| {name} | {:.2} | {:.1} ± {:.1} | ± {:.1} | {:.0} | {:.0} | {} |",
                noise.sigma,
                s.mean,
                s.std,
                s.ci95(),
                s.min,
                s.max,
                s.episodes
            );
        }
    }
    Ok(())
}

fn bench_cmd(a: BenchArgs) -> anyhow::Result<()> {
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
