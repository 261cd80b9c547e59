//! Speed figures (`ipiv bench`): environment steps/s, gradient updates/s per agent,
//! single-observation policy latency, and the cost of one attacked observation (PGD-10, what
//! the noise injector pays per step under attack, and the pipeline attack's). Medians over repeats; a benchmark, not
//! a timed test.

use std::time::Instant;

use rand::Rng;
use serde::Serialize;

use crate::agent::{Batch, Learner, Policy, QNetwork, ReplayBuffer, Transition};
use crate::config::{Algo, Config};
use crate::env::{CartPole, N_ACTIONS};
use crate::error::Result;
use crate::seeding::{stream, Stream};
use crate::stats::quantile;

/// How long each measurement runs.
#[derive(Debug, Clone, Copy)]
pub struct BenchSize {
    pub env_steps: u64,
    pub updates: u64,
    pub act_calls: usize,
    pub repeats: usize,
}

impl BenchSize {
    /// The size used for reported figures.
    pub fn full() -> Self {
        Self {
            env_steps: 2_000_000,
            updates: 500,
            act_calls: 20_000,
            repeats: 5,
        }
    }

    /// A few seconds in all, for smoke tests.
    pub fn quick() -> Self {
        Self {
            env_steps: 20_000,
            updates: 20,
            act_calls: 200,
            repeats: 1,
        }
    }
}

/// The measured figures.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub env_steps_per_s: f64,
    /// (agent, batch size, median updates/s)
    pub updates_per_s: Vec<(String, usize, f64)>,
    /// (agent, p50 µs, p99 µs) for one observation through `Policy::act`.
    pub act_latency_us: Vec<(String, f64, f64)>,
    /// (p50 µs, p99 µs) of one PGD-10 observation on the vanilla network's shape.
    pub pgd10_latency_us: (f64, f64),
    /// (p50 µs, p99 µs) of one pipeline-attacked observation (pgd-pipeline, 10 steps, through
    /// a copy of the IPIV controller on the told-nothing filter).
    pub pipeline10_latency_us: (f64, f64),
    pub threads: String,
}

/// Runs every measurement.
pub fn run(size: BenchSize) -> Result<BenchReport> {
    let env_steps_per_s = median(
        (0..size.repeats)
            .map(|_| env_rate(size.env_steps))
            .collect(),
    );
    let mut updates_per_s = Vec::new();
    let mut act_latency_us = Vec::new();
    for algo in [Algo::Vanilla, Algo::Ipiv, Algo::SaDqn] {
        let mut cfg = Config::for_algo(algo);
        cfg.sa_dqn.eps_ramp_start = 0; // measure SA-DQN with its attack switched on
        let rates = (0..size.repeats)
            .map(|_| update_rate(&cfg, size.updates))
            .collect::<Result<Vec<_>>>()?;
        updates_per_s.push((algo.name().to_string(), cfg.train.batch_size, median(rates)));
        let (p50, p99) = act_latency(&cfg, size.act_calls)?;
        act_latency_us.push((algo.name().to_string(), p50, p99));
    }
    Ok(BenchReport {
        env_steps_per_s,
        updates_per_s,
        act_latency_us,
        pgd10_latency_us: pgd_latency(&Config::for_algo(Algo::Vanilla), size.act_calls / 10)?,
        pipeline10_latency_us: pipeline_latency(size.act_calls / 10)?,
        threads: std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into()),
    })
}

impl BenchReport {
    /// The report as Markdown.
    pub fn to_markdown(&self) -> String {
        let mut s = format!(
            "RAYON_NUM_THREADS = {}\n\n| measure | value |\n|---|---|\n| CartPole steps/s | {:.0} |\n",
            self.threads, self.env_steps_per_s
        );
        for (algo, b, r) in &self.updates_per_s {
            s += &format!("| {algo} updates/s (batch {b}) | {r:.0} |\n");
        }
        for (algo, p50, p99) in &self.act_latency_us {
            s += &format!("| {algo} act latency p50 / p99 | {p50:.1} µs / {p99:.1} µs |\n");
        }
        let (p50, p99) = self.pgd10_latency_us;
        s += &format!("| PGD-10 attacked observation p50 / p99 | {p50:.1} µs / {p99:.1} µs |\n");
        let (p50, p99) = self.pipeline10_latency_us;
        s += &format!(
            "| pipeline-attacked observation (10 steps) p50 / p99 | {p50:.1} µs / {p99:.1} µs |\n"
        );
        s
    }
}

fn env_rate(steps: u64) -> f64 {
    let mut rng = stream(0, Stream::Reset);
    let mut env = CartPole::new();
    env.reset(&mut rng);
    let start = Instant::now();
    let mut acc = 0.0f32;
    for i in 0..steps {
        let s = env.step((i % 2) as usize);
        acc += s.obs[0];
        if s.terminated || s.truncated {
            env.reset(&mut rng);
        }
    }
    std::hint::black_box(acc);
    steps as f64 / start.elapsed().as_secs_f64()
}

fn update_rate(cfg: &Config, updates: u64) -> Result<f64> {
    let mut learner = Learner::new(cfg)?;
    let mut buf = ReplayBuffer::new(10_000);
    let mut rng = stream(0, Stream::Sample);
    for _ in 0..10_000 {
        let o: [f32; 4] = std::array::from_fn(|_| rng.random_range(-0.2..0.2));
        buf.push(&Transition {
            obs: o,
            action: rng.random_range(0..N_ACTIONS) as u32,
            reward: 1.0,
            next_obs: o.map(|v| v * 1.01),
            terminal: rng.random::<f64>() < 0.05,
        });
    }
    let mut batch = Batch::default();
    let start = Instant::now();
    for _ in 0..updates {
        buf.sample_into(cfg.train.batch_size, &mut rng, &mut batch);
        learner.update(&batch, 1_000_000, false)?;
    }
    Ok(updates as f64 / start.elapsed().as_secs_f64())
}

fn act_latency(cfg: &Config, calls: usize) -> Result<(f64, f64)> {
    let net = QNetwork::new(cfg, &candle_nn::VarMap::new(), &mut stream(0, Stream::Init))?;
    let policy = Policy::new(net);
    let mut rng = stream(1, Stream::Reset);
    let mut times = Vec::with_capacity(calls);
    for _ in 0..calls {
        let o: [f32; 4] = std::array::from_fn(|_| rng.random_range(-0.2..0.2));
        let t = Instant::now();
        std::hint::black_box(policy.act(&o)?);
        times.push(t.elapsed().as_secs_f64() * 1e6);
    }
    times.sort_by(f64::total_cmp);
    Ok((quantile(&times, 0.5), quantile(&times, 0.99)))
}

fn pgd_latency(cfg: &Config, calls: usize) -> Result<(f64, f64)> {
    use crate::agent::attack::{AttackSpec, Attacker};
    let net = QNetwork::new(cfg, &candle_nn::VarMap::new(), &mut stream(0, Stream::Init))?;
    let mut attacker = Attacker::new(AttackSpec::default(), net, [0.4, 0.5, 0.08, 0.3], 0)?;
    let mut rng = stream(2, Stream::Reset);
    let mut times = Vec::with_capacity(calls.max(1));
    for k in 0..calls.max(1) {
        let o: [f64; 4] = std::array::from_fn(|_| rng.random_range(-0.2..0.2));
        let t = Instant::now();
        std::hint::black_box(attacker.observe(k as u64 / 100, 1, &o)?);
        times.push(t.elapsed().as_secs_f64() * 1e6);
    }
    times.sort_by(f64::total_cmp);
    Ok((quantile(&times, 0.5), quantile(&times, 0.99)))
}

/// The pipeline attack's cost per observation along CartPole trajectories of 100 steps (a
/// new episode each), on the IPIV network's shape and the told-nothing learned filter.
fn pipeline_latency(calls: usize) -> Result<(f64, f64)> {
    use crate::agent::attack::{AttackSpec, Attacker};
    use crate::agent::selection::{Mode, SelectionConfig};
    let cfg = Config::for_algo(Algo::Ipiv);
    let net = QNetwork::new(
        &cfg,
        &candle_nn::VarMap::new(),
        &mut stream(0, Stream::Init),
    )?;
    let victim = crate::agent::PiController::new(
        Policy::new(net.clone()),
        None,
        SelectionConfig::thesis(Mode::Estimate, 1.0)?,
        Some(crate::control::KalmanFilter::adaptive(
            crate::control::Model::Learned,
        )),
    )?;
    let spec = AttackSpec::parse("pgd-pipeline")?;
    let mut attacker = Attacker::new(spec, net, [0.4, 0.5, 0.08, 0.3], 0)?.through(victim)?;
    let mut times = Vec::with_capacity(calls.max(1));
    let mut state = [0.01, 0.0, 0.02, 0.0];
    for k in 0..calls.max(1) {
        let (episode, step) = (k as u64 / 100, (k % 100) as u32);
        if step == 0 {
            state = [0.01, 0.0, 0.02, 0.0];
        }
        let t = Instant::now();
        std::hint::black_box(attacker.observe(episode, step, &state)?);
        times.push(t.elapsed().as_secs_f64() * 1e6);
        state = crate::env::Physics::step(state, crate::env::Physics::force(k % 2));
    }
    times.sort_by(f64::total_cmp);
    Ok((quantile(&times, 0.5), quantile(&times, 0.99)))
}

fn median(v: Vec<f64>) -> f64 {
    crate::stats::median(&v).unwrap_or(f64::NAN)
}
