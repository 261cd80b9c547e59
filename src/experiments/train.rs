//! The training loop, readable top to bottom like CleanRL's dqn.py: ε-greedy acting, replay,
//! Double-DQN updates, hard target copies, periodic noiseless evaluation, and a checkpoint
//! (for IPIV agents with its AIS calibration).
//!
//! Metrics go to `metrics.jsonl` in the run directory, one JSON object per line:
//! - `{"kind":"episode", step, episode, return, eps}` at the end of every training episode;
//! - `{"kind":"update", step, loss, q_mean, picp, mpiw, sa_margin}` every 1 000 updates
//!   (`picp`/`mpiw`: IPIV's mean soft coverage and captured width; `sa_margin`: SA-DQN's mean
//!   adversarial margin);
//! - `{"kind":"eval", step, mean_return, std_return, min_return, wall_s}` at every evaluation.

use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use candle_core::Tensor;
use rand::Rng;
use serde_json::json;

use crate::agent::calibration::{calibrate, AisRule, DEFAULT_BUDGET, DEFAULT_CALIBRATION_EPISODES};
use crate::agent::checkpoint::{Checkpoint, ReturnStats, Summary};
use crate::agent::{Batch, Learner, Policy, ReplayBuffer, Transition};
use crate::config::Config;
use crate::control::{KalmanFilter, Model as FilterModel};
use crate::env::noise::{NoiseKind, NoiseModel, DEFAULT_WARMUP};
use crate::env::{CartPole, N_ACTIONS};
use crate::error::{Error, Result};
use crate::experiments::eval;
use crate::seeding::{stream, Stream};

/// The metrics file in a run directory.
pub const METRICS_FILE: &str = "metrics.jsonl";
/// Periodic evaluations during training use seeds from here on (the register's
/// `periodic-evaluation` range: no reporting seed is seen during training).
pub const TRAIN_EVAL_SEED_BASE: u64 = crate::seed_register::PERIODIC_EVALUATION.start;

/// A snapshot for a progress display.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub step: u64,
    pub total: u64,
    pub episodes: u64,
    pub last_return: f64,
    pub best_eval: f64,
}

/// The periodic evaluation's returns, acting as training does: on the filter's estimate with
/// train.obs_filter.
fn eval_returns(
    t: &crate::config::TrainConfig,
    policy: &Policy,
    noise: &NoiseModel,
    seeds: std::ops::Range<u64>,
) -> Result<Vec<f64>> {
    if t.obs_filter {
        let mut actor = eval::FilteredPolicy {
            policy: policy.clone(),
            filter: KalmanFilter::new(FilterModel::Nonlinear, *noise),
        };
        eval::actor_returns(&mut actor, noise, seeds)
    } else {
        eval::returns(policy, noise, seeds)
    }
}

/// The environment as the agent sees it in training: CartPole through each episode's noise —
/// with train.obs_noise_max > 0 each episode draws its σ (with 0 nothing is drawn and the
/// agent sees the environment's own observation) — and, with train.obs_filter, through that
/// episode's filter estimate.
struct Seen<'a> {
    t: &'a crate::config::TrainConfig,
    env: CartPole,
    reset_rng: rand_chacha::ChaCha8Rng,
    noise_rng: rand_chacha::ChaCha8Rng,
    noise: NoiseModel,
    filter: Option<KalmanFilter>,
}

impl<'a> Seen<'a> {
    /// The first episode and its first observation.
    fn new(cfg: &'a Config) -> Result<(Self, [f32; 4])> {
        let mut seen = Self {
            t: &cfg.train,
            env: CartPole::new(),
            reset_rng: stream(cfg.seed, Stream::Reset),
            noise_rng: stream(cfg.seed, Stream::TrainNoise),
            noise: NoiseModel::none(),
            filter: None,
        };
        let obs = seen.new_episode()?;
        Ok((seen, obs))
    }

    /// Draws the next episode's noise (and filter), resets the environment and reads it.
    fn new_episode(&mut self) -> Result<[f32; 4]> {
        self.noise = if self.t.obs_noise_max > 0.0 {
            let sigma = self.noise_rng.random_range(0.0..=self.t.obs_noise_max);
            NoiseModel::new(NoiseKind::Uniform, sigma, DEFAULT_WARMUP)?
        } else {
            NoiseModel::none()
        };
        self.filter =
            (self.t.obs_filter).then(|| KalmanFilter::new(FilterModel::Nonlinear, self.noise));
        self.env.reset(&mut self.reset_rng);
        Ok(self.reading())
    }

    /// What the agent sees of the environment's state now.
    fn reading(&mut self) -> [f32; 4] {
        let step = self.env.steps();
        let raw = (self.noise)
            .apply(step, self.env.state(), &mut self.noise_rng)
            .map(|v| v as f32);
        match &mut self.filter {
            Some(f) => f.observe(step, &raw).state.map(|v| v as f32),
            None => raw,
        }
    }

    /// Steps the environment with `action`; the step and what the agent sees after it.
    fn step(&mut self, action: usize) -> (crate::env::Step, [f32; 4]) {
        if let Some(f) = self.filter.as_mut() {
            f.applied(crate::env::Physics::force(action));
        }
        let s = self.env.step(action);
        (s, self.reading())
    }
}

/// The training loop's counters, and the best evaluation so far.
#[derive(Default)]
struct Counters {
    step: u64,
    episodes: u64,
    updates: u64,
    last_return: f64,
    interrupted: bool,
    best: Option<Best>,
}

/// The periodic evaluation at `c.step`: logged, kept if the best; true when it reaches
/// train.stop_return.
fn evaluate(
    t: &crate::config::TrainConfig,
    learner: &Learner,
    policy: &Policy,
    eval_noise: &NoiseModel,
    c: &mut Counters,
    started: Instant,
    log: &mut dyn FnMut(serde_json::Value) -> Result<()>,
) -> Result<bool> {
    let k = c.step / t.eval_interval;
    let first = TRAIN_EVAL_SEED_BASE + k * u64::from(t.eval_episodes);
    let stats = ReturnStats::of(&eval_returns(
        t,
        policy,
        eval_noise,
        first..first + u64::from(t.eval_episodes),
    )?);
    log(
        json!({"kind": "eval", "step": c.step, "mean_return": stats.mean, "std_return": stats.std,
        "min_return": stats.min, "wall_s": started.elapsed().as_secs_f64()}),
    )?;
    if c.best.as_ref().is_none_or(|b| stats.mean > b.stats.mean) {
        c.best = Some(Best {
            step: c.step,
            stats,
            weights: snapshot(learner.online_vars())?,
        });
    }
    Ok(t.stop_return > 0.0 && stats.mean >= t.stop_return)
}

/// Trains `cfg` and writes the checkpoint to `out_dir`; stops early (saving) when `stop` is set.
pub fn train(
    cfg: &Config,
    out_dir: &Path,
    stop: &AtomicBool,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<Summary> {
    cfg.validate()?;
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let metrics_path = out_dir.join(METRICS_FILE);
    let mut metrics = std::io::BufWriter::new(
        std::fs::File::create(&metrics_path).map_err(|e| Error::io(&metrics_path, e))?,
    );
    let mut log = |v: serde_json::Value| -> Result<()> {
        writeln!(metrics, "{v}").map_err(|e| Error::io(&metrics_path, e))
    };

    let t = &cfg.train;
    let started = Instant::now();
    let mut learner = Learner::new(cfg)?;
    // The network's tensors share storage with the optimised variables, so this policy always
    // acts with the current weights.
    let policy = Policy::new(learner.online().clone());
    let mut buffer = ReplayBuffer::new(t.buffer_size);
    let mut batch = Batch::default();
    let mut explore_rng = stream(cfg.seed, Stream::Explore);
    let mut sample_rng = stream(cfg.seed, Stream::Sample);
    let (mut seen, mut obs) = Seen::new(cfg)?;
    let mut ep_return = 0.0;
    let mut c = Counters::default();
    let eval_noise = if t.obs_noise_max > 0.0 {
        NoiseModel::new(NoiseKind::Uniform, t.obs_noise_max / 2.0, DEFAULT_WARMUP)?
    } else {
        NoiseModel::none()
    };

    while c.step < t.total_steps {
        if stop.load(Ordering::Relaxed) {
            c.interrupted = true;
            break;
        }
        let eps = epsilon(cfg, c.step);
        let action = if explore_rng.random::<f64>() < eps {
            explore_rng.random_range(0..N_ACTIONS)
        } else {
            policy.act(&obs)?.action
        };
        let (s, next_obs) = seen.step(action);
        buffer.push(&Transition {
            obs,
            action: action as u32,
            reward: s.reward,
            next_obs,
            terminal: s.terminated,
        });
        obs = next_obs;
        ep_return += f64::from(s.reward);
        c.step += 1;
        let step = c.step;
        if s.terminated || s.truncated {
            c.episodes += 1;
            c.last_return = ep_return;
            log(
                json!({"kind": "episode", "step": step, "episode": c.episodes, "return": ep_return, "eps": eps}),
            )?;
            ep_return = 0.0;
            obs = seen.new_episode()?;
        }

        if step >= t.learning_starts && step % t.train_freq == 0 {
            for _ in 0..t.gradient_steps {
                buffer.sample_into(t.batch_size, &mut sample_rng, &mut batch);
                c.updates += 1;
                let log_now = c.updates % 1000 == 0;
                let st = learner.update(&batch, step, log_now)?;
                if log_now {
                    log(
                        json!({"kind": "update", "step": step, "loss": st.loss, "q_mean": st.q_mean,
                        "picp": st.picp, "mpiw": st.mpiw, "sa_margin": st.sa_margin}),
                    )?;
                }
            }
        }
        if step % t.target_update_interval == 0 {
            learner.sync_target()?;
        }
        if step % t.eval_interval == 0
            && step >= t.learning_starts
            && evaluate(t, &learner, &policy, &eval_noise, &mut c, started, &mut log)?
        {
            break;
        }
        if step % 500 == 0 {
            on_progress(&Progress {
                step,
                total: t.total_steps,
                episodes: c.episodes,
                last_return: c.last_return,
                best_eval: c.best.as_ref().map_or(f64::NAN, |b| b.stats.mean),
            });
        }
    }
    metrics.flush().map_err(|e| Error::io(&metrics_path, e))?;
    save(
        cfg,
        out_dir,
        &learner,
        &policy,
        &eval_noise,
        c,
        started,
        &metrics_path,
    )
}

/// Saves the trained agent — the best evaluation's weights with train.keep_best — with its
/// summary and, for IPIV, its calibration; refuses a diverged one.
#[allow(clippy::too_many_arguments)]
fn save(
    cfg: &Config,
    out_dir: &Path,
    learner: &Learner,
    policy: &Policy,
    eval_noise: &NoiseModel,
    c: Counters,
    started: Instant,
    metrics_path: &Path,
) -> Result<Summary> {
    let t = &cfg.train;
    let (saved_step, saved_eval) = match (&c.best, t.keep_best) {
        (Some(b), true) => {
            restore(learner.online_vars(), &b.weights)?;
            (b.step, b.stats)
        }
        _ => {
            let first = TRAIN_EVAL_SEED_BASE;
            let seeds = first..first + u64::from(t.eval_episodes);
            (
                c.step,
                ReturnStats::of(&eval_returns(t, policy, eval_noise, seeds)?),
            )
        }
    };
    let wall = started.elapsed().as_secs_f64();
    let summary = Summary {
        algo: cfg.algo,
        crate_version: env!("CARGO_PKG_VERSION").to_string(),
        env_steps: c.step,
        episodes: c.episodes,
        updates: c.updates,
        wall_time_s: wall,
        updates_per_s: c.updates as f64 / wall.max(1e-9),
        saved_step,
        saved_eval,
        interrupted: c.interrupted,
    };
    // A diverged training would save weights no load accepts (and a calibration of NaNs).
    if let Some(name) = non_finite(learner.online_vars())? {
        return Err(Error::invalid(
            "training",
            format!(
                "diverged: {name} holds NaN or infinite weights after {} steps, so nothing \
                 was saved (metrics in {}; try a smaller train.lr, or other ipiv / sa_dqn settings)",
                c.step,
                metrics_path.display()
            ),
        ));
    }
    Checkpoint::save(out_dir, cfg, learner.online_vars(), &summary)?;
    if cfg.algo == crate::config::Algo::Ipiv {
        let cal = calibrate(
            policy,
            DEFAULT_CALIBRATION_EPISODES,
            DEFAULT_BUDGET,
            AisRule::Motion,
        )?;
        Checkpoint::save_calibration(out_dir, &cal)?;
    }
    Ok(summary)
}

/// The first variable (by name) holding a NaN or infinite weight, if any.
fn non_finite(vars: &candle_nn::VarMap) -> Result<Option<String>> {
    let data = vars.data().lock().unwrap_or_else(|p| p.into_inner());
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        if !crate::agent::checkpoint::all_finite(data[name].as_tensor())? {
            return Ok(Some(name.clone()));
        }
    }
    Ok(None)
}

/// The best periodic evaluation so far and the weights that gave it.
struct Best {
    step: u64,
    stats: ReturnStats,
    weights: Vec<(String, Tensor)>,
}

/// Linear ε decay from `eps_start` to `eps_end` over `eps_fraction · total_steps`.
pub fn epsilon(cfg: &Config, step: u64) -> f64 {
    let t = &cfg.train;
    let horizon = (t.eps_fraction * t.total_steps as f64).max(1.0);
    let frac = (step as f64 / horizon).min(1.0);
    t.eps_start + frac * (t.eps_end - t.eps_start)
}

fn snapshot(vars: &candle_nn::VarMap) -> Result<Vec<(String, Tensor)>> {
    let data = vars.data().lock().unwrap_or_else(|p| p.into_inner());
    data.iter()
        .map(|(n, v)| Ok((n.clone(), v.as_tensor().copy()?)))
        .collect()
}

fn restore(vars: &candle_nn::VarMap, tensors: &[(String, Tensor)]) -> Result<()> {
    let data = vars.data().lock().unwrap_or_else(|p| p.into_inner());
    for (name, t) in tensors {
        if let Some(v) = data.get(name) {
            v.set(t)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Algo;

    #[test]
    fn a_nan_weight_is_found_by_name() {
        let vars = candle_nn::VarMap::new();
        let add = |name: &str, v: f64| {
            let init = candle_nn::Init::Const(v);
            vars.get(
                (2,),
                name,
                init,
                candle_core::DType::F32,
                &candle_core::Device::Cpu,
            )
            .unwrap();
        };
        add("a", 1.0);
        assert_eq!(non_finite(&vars).unwrap(), None);
        add("c", f64::INFINITY);
        add("b", f64::NAN);
        assert_eq!(non_finite(&vars).unwrap().as_deref(), Some("b"));
    }

    #[test]
    fn epsilon_decays_linearly_then_holds() {
        let cfg = Config::for_algo(Algo::Vanilla);
        let h = (cfg.train.eps_fraction * cfg.train.total_steps as f64) as u64;
        assert_eq!(epsilon(&cfg, 0), cfg.train.eps_start);
        assert!((epsilon(&cfg, h) - cfg.train.eps_end).abs() < 1e-12);
        assert!((epsilon(&cfg, 10 * h) - cfg.train.eps_end).abs() < 1e-12);
        let mid = epsilon(&cfg, h / 2);
        assert!((mid - (cfg.train.eps_start + cfg.train.eps_end) / 2.0).abs() < 1e-3);
    }
}
