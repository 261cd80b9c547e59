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
    let mut reset_rng = stream(cfg.seed, Stream::Reset);
    let mut explore_rng = stream(cfg.seed, Stream::Explore);
    let mut sample_rng = stream(cfg.seed, Stream::Sample);
    let eval_seeds = |k: u64| TRAIN_EVAL_SEED_BASE + k * u64::from(t.eval_episodes);
    // The periodic evaluation acts as training does: on the filter's estimate with obs_filter.
    let eval_returns = |noise: &NoiseModel, seeds: std::ops::Range<u64>| -> Result<Vec<f64>> {
        if t.obs_filter {
            let mut actor = eval::FilteredPolicy {
                policy: policy.clone(),
                filter: KalmanFilter::new(FilterModel::Nonlinear, *noise),
            };
            eval::actor_returns(&mut actor, noise, seeds)
        } else {
            eval::returns(&policy, noise, seeds)
        }
    };

    // Noise-aware training (train.obs_noise_max > 0): each episode draws its σ, and the agent
    // sees the state through that episode's noise. With 0 nothing is drawn and `obs` is the
    // environment's own observation, so noiseless training is unchanged.
    let mut noise_rng = stream(cfg.seed, Stream::TrainNoise);
    let draw_noise = |rng: &mut rand_chacha::ChaCha8Rng| -> Result<NoiseModel> {
        if t.obs_noise_max > 0.0 {
            let sigma = rng.random_range(0.0..=t.obs_noise_max);
            NoiseModel::new(NoiseKind::Uniform, sigma, DEFAULT_WARMUP)
        } else {
            Ok(NoiseModel::none())
        }
    };
    // With train.obs_filter the agent sees the episode's filter estimate of that observation.
    let filter_for = |noise: NoiseModel| {
        t.obs_filter
            .then(|| KalmanFilter::new(FilterModel::Nonlinear, noise))
    };
    let seen = |filter: &mut Option<KalmanFilter>, step: u32, raw: [f64; 4]| -> [f32; 4] {
        let raw = raw.map(|v| v as f32);
        match filter {
            Some(f) => f.observe(step, &raw).state.map(|v| v as f32),
            None => raw,
        }
    };
    let mut episode_noise = draw_noise(&mut noise_rng)?;
    let mut filter = filter_for(episode_noise);
    let mut env = CartPole::new();
    env.reset(&mut reset_rng);
    let mut obs = seen(
        &mut filter,
        0,
        episode_noise.apply(0, env.state(), &mut noise_rng),
    );
    let (mut episodes, mut ep_return, mut last_return) = (0u64, 0.0, 0.0);
    let mut updates = 0u64;
    let mut best: Option<Best> = None;
    let mut interrupted = false;
    let mut step = 0u64;
    let eval_noise = if t.obs_noise_max > 0.0 {
        NoiseModel::new(NoiseKind::Uniform, t.obs_noise_max / 2.0, DEFAULT_WARMUP)?
    } else {
        NoiseModel::none()
    };

    while step < t.total_steps {
        if stop.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        let eps = epsilon(cfg, step);
        let action = if explore_rng.random::<f64>() < eps {
            explore_rng.random_range(0..N_ACTIONS)
        } else {
            policy.act(&obs)?.action
        };
        if let Some(f) = filter.as_mut() {
            f.applied(crate::env::Physics::force(action));
        }
        let s = env.step(action);
        let next_obs = seen(
            &mut filter,
            env.steps(),
            episode_noise.apply(env.steps(), env.state(), &mut noise_rng),
        );
        buffer.push(&Transition {
            obs,
            action: action as u32,
            reward: s.reward,
            next_obs,
            terminal: s.terminated,
        });
        obs = next_obs;
        ep_return += f64::from(s.reward);
        step += 1;
        if s.terminated || s.truncated {
            episodes += 1;
            last_return = ep_return;
            log(
                json!({"kind": "episode", "step": step, "episode": episodes, "return": ep_return, "eps": eps}),
            )?;
            ep_return = 0.0;
            episode_noise = draw_noise(&mut noise_rng)?;
            filter = filter_for(episode_noise);
            env.reset(&mut reset_rng);
            obs = seen(
                &mut filter,
                0,
                episode_noise.apply(0, env.state(), &mut noise_rng),
            );
        }

        if step >= t.learning_starts && step % t.train_freq == 0 {
            for _ in 0..t.gradient_steps {
                buffer.sample_into(t.batch_size, &mut sample_rng, &mut batch);
                updates += 1;
                let log_now = updates % 1000 == 0;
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
        if step % t.eval_interval == 0 && step >= t.learning_starts {
            let k = step / t.eval_interval;
            let seeds = eval_seeds(k)..eval_seeds(k) + u64::from(t.eval_episodes);
            let stats = ReturnStats::of(&eval_returns(&eval_noise, seeds)?);
            log(
                json!({"kind": "eval", "step": step, "mean_return": stats.mean, "std_return": stats.std,
                "min_return": stats.min, "wall_s": started.elapsed().as_secs_f64()}),
            )?;
            if best.as_ref().is_none_or(|b| stats.mean > b.stats.mean) {
                best = Some(Best {
                    step,
                    stats,
                    weights: snapshot(learner.online_vars())?,
                });
            }
            if t.stop_return > 0.0 && stats.mean >= t.stop_return {
                break;
            }
        }
        if step % 500 == 0 {
            on_progress(&Progress {
                step,
                total: t.total_steps,
                episodes,
                last_return,
                best_eval: best.as_ref().map_or(f64::NAN, |b| b.stats.mean),
            });
        }
    }

    let (saved_step, saved_eval) = match (&best, t.keep_best) {
        (Some(b), true) => {
            restore(learner.online_vars(), &b.weights)?;
            (b.step, b.stats)
        }
        _ => {
            let seeds = eval_seeds(0)..eval_seeds(0) + u64::from(t.eval_episodes);
            (step, ReturnStats::of(&eval_returns(&eval_noise, seeds)?))
        }
    };
    let wall = started.elapsed().as_secs_f64();
    let summary = Summary {
        algo: cfg.algo,
        crate_version: env!("CARGO_PKG_VERSION").to_string(),
        env_steps: step,
        episodes,
        updates,
        wall_time_s: wall,
        updates_per_s: updates as f64 / wall.max(1e-9),
        saved_step,
        saved_eval,
        interrupted,
    };
    metrics.flush().map_err(|e| Error::io(&metrics_path, e))?;
    // A diverged training would save weights no load accepts (and a calibration of NaNs).
    if let Some(name) = non_finite(learner.online_vars())? {
        return Err(Error::invalid(
            "training",
            format!(
                "diverged: {name} holds NaN or infinite weights after {step} steps, so nothing \
                 was saved (metrics in {}; try a smaller train.lr, or other ipiv / sa_dqn settings)",
                metrics_path.display()
            ),
        ));
    }
    Checkpoint::save(out_dir, cfg, learner.online_vars(), &summary)?;
    if cfg.algo == crate::config::Algo::Ipiv {
        let cal = calibrate(
            &policy,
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
