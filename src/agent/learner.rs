//! The Double-DQN learner: online and target networks (separate VarMaps), Adam with global
//! gradient-norm clipping, and one `update` per minibatch for each of the three agents.

use candle_core::{Device, Tensor, Var, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use rand::Rng;

use crate::agent::loss::{gather_actions, huber, ipiv_loss, mse};
use crate::agent::model::{copy_vars, obs_tensor, sorted_vars, QNetwork};
use crate::agent::replay::Batch;
use crate::config::{Algo, Config, TdLoss};
use crate::env::N_ACTIONS;
use crate::error::Result;
use crate::seeding::{stream, Stream};

/// What one gradient update reports (for the metrics log).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    /// The total loss minimised.
    pub loss: f32,
    /// Mean Q of the taken actions.
    pub q_mean: f32,
    /// IPIV: mean soft PICP over actions (0 for the other agents).
    pub picp: f32,
    /// IPIV: mean captured interval width over actions (0 for the other agents).
    pub mpiw: f32,
    /// SA-DQN: mean hinge margin of the regulariser (0 for the other agents).
    pub sa_margin: f32,
}

/// Online network, target network and optimiser.
pub struct Learner {
    cfg: Config,
    online: QNetwork,
    online_vars: VarMap,
    target: QNetwork,
    target_vars: VarMap,
    opt: AdamW,
    /// The online variables in name order (see [`sorted_vars`]).
    params: Vec<Var>,
    attack_rng: rand_chacha::ChaCha8Rng,
}

impl Learner {
    /// New networks initialised from the config's seed; the target starts as a copy.
    pub fn new(cfg: &Config) -> Result<Self> {
        let mut init = stream(cfg.seed, Stream::Init);
        let online_vars = VarMap::new();
        let online = QNetwork::new(cfg, &online_vars, &mut init)?;
        let target_vars = VarMap::new();
        let target = QNetwork::new(cfg, &target_vars, &mut init)?;
        copy_vars(&online_vars, &target_vars)?;
        let params = sorted_vars(&online_vars);
        let opt = AdamW::new(
            params.clone(),
            ParamsAdamW {
                lr: cfg.train.lr,
                weight_decay: 0.0,
                ..ParamsAdamW::default()
            },
        )?;
        Ok(Self {
            cfg: cfg.clone(),
            online,
            online_vars,
            target,
            target_vars,
            opt,
            params,
            attack_rng: stream(cfg.seed, Stream::Attack),
        })
    }

    /// The network being trained.
    pub fn online(&self) -> &QNetwork {
        &self.online
    }

    /// The online network's variables (what a checkpoint saves).
    pub fn online_vars(&self) -> &VarMap {
        &self.online_vars
    }

    /// Hard target update: target ← online.
    pub fn sync_target(&mut self) -> Result<()> {
        copy_vars(&self.online_vars, &self.target_vars)
    }

    /// The Double-DQN target of every transition: r + γ·(1 − terminal)·Q_target(s′, a*) with
    /// a* = argmax_a Q_online(s′, a) — the online net picks, the target net values. Detached.
    pub fn td_target(&self, batch: &Batch) -> Result<Tensor> {
        let b = batch.len();
        let next_obs = obs_tensor(&batch.next_obs)?;
        let rewards = Tensor::from_slice(&batch.rewards, b, &Device::Cpu)?;
        let not_done = (1.0 - Tensor::from_slice(&batch.terminals, b, &Device::Cpu)?)?;
        let best_next = self.online.q_values(&next_obs)?.argmax(D::Minus1)?;
        let q_next = gather_actions(&self.target.q_values(&next_obs)?, &best_next)?;
        Ok((rewards + (not_done * q_next)?.affine(self.cfg.train.gamma, 0.0)?)?.detach())
    }

    /// One gradient step on `batch`; `env_step` drives SA-DQN's ε ramp. The statistics cost a
    /// few extra tensor reads, so they are only filled in when `want_stats` is set.
    pub fn update(
        &mut self,
        batch: &Batch,
        env_step: u64,
        want_stats: bool,
    ) -> Result<UpdateStats> {
        let b = batch.len();
        let obs = obs_tensor(&batch.obs)?;
        let actions = Tensor::from_slice(&batch.actions, b, &Device::Cpu)?;
        let y = self.td_target(batch)?;

        let mut stats = UpdateStats::default();
        let heads = self.online.forward(&obs)?;
        let loss = match (self.cfg.algo, &heads.interval) {
            (Algo::Ipiv, Some(iv)) => {
                let mask = one_hot(&batch.actions, b)?;
                // Targets of the actions not taken equal the detached prediction (authors' code).
                let y_full = ((heads.q.detach() * (1.0 - &mask)?)?
                    + y.unsqueeze(1)?.broadcast_mul(&mask)?)?;
                let (loss, st) = ipiv_loss(
                    &iv.upper,
                    &iv.lower,
                    &heads.q,
                    &y_full,
                    &mask,
                    &self.cfg.ipiv,
                )?;
                if want_stats {
                    stats.picp = mean(&st.picp_soft()?);
                    stats.mpiw = mean(&st.mpiw_capt()?);
                }
                loss
            }
            _ => {
                let q_taken = gather_actions(&heads.q, &actions)?;
                let td = match self.cfg.train.td_loss {
                    TdLoss::Mse => mse(&q_taken, &y)?,
                    TdLoss::Huber => huber(&q_taken, &y)?,
                };
                if self.cfg.algo == Algo::SaDqn {
                    let (reg, margin) = self.sa_regulariser(&obs, &heads.q, env_step)?;
                    if want_stats {
                        stats.sa_margin = margin.to_scalar()?;
                    }
                    (td + reg)?
                } else {
                    td
                }
            }
        };
        if want_stats {
            stats.q_mean = gather_actions(&heads.q, &actions)?
                .mean_all()?
                .to_scalar()?;
            stats.loss = loss.to_scalar()?;
        }
        let mut grads = loss.backward()?;
        clip_grad_norm(&self.params, &mut grads, self.cfg.train.grad_clip_norm)?;
        self.opt.step(&grads)?;
        Ok(stats)
    }

    /// SA-DQN: κ·mean_b max(margin_b(ŝ_b), −c) with ŝ from PGD; returns (term, mean margin).
    fn sa_regulariser(
        &mut self,
        obs: &Tensor,
        q_clean: &Tensor,
        step: u64,
    ) -> Result<(Tensor, Tensor)> {
        let sa = self.cfg.sa_dqn.clone();
        let ramp = if step < sa.eps_ramp_start {
            0.0
        } else if sa.eps_ramp_steps == 0 {
            1.0
        } else {
            ((step - sa.eps_ramp_start) as f64 / sa.eps_ramp_steps as f64).min(1.0)
        };
        let eps = sa.epsilon * ramp;
        if eps <= 0.0 || sa.kappa <= 0.0 {
            let zero = Tensor::zeros((), candle_core::DType::F32, &Device::Cpu)?;
            return Ok((zero.clone(), zero));
        }
        let labels: Vec<u32> = q_clean.argmax(D::Minus1)?.to_vec1()?;
        let onehot = one_hot(&labels, labels.len())?;
        let adv = self.pgd(obs, &onehot, eps)?;
        let margin = margin(&self.online.q_values(&adv)?, &onehot)?;
        let hinged = margin.clamp(-sa.margin_c as f32, f32::MAX)?;
        Ok(((hinged.mean_all()? * sa.kappa)?, margin.mean_all()?))
    }

    /// PGD maximising the margin in the ε-box around `obs` (random start, K sign steps of ε/K).
    fn pgd(&mut self, obs: &Tensor, onehot: &Tensor, eps: f64) -> Result<Tensor> {
        let k = self.cfg.sa_dqn.pgd_steps.max(1);
        let n = obs.elem_count();
        let start: Vec<f32> = (0..n)
            .map(|_| self.attack_rng.random_range(-eps..=eps) as f32)
            .collect();
        let lo = (obs - eps)?;
        let hi = (obs + eps)?;
        let mut x = (obs + Tensor::from_vec(start, obs.shape(), &Device::Cpu)?)?;
        for _ in 0..k {
            let xv = Var::from_tensor(&x)?;
            let m = margin(&self.online.q_values(xv.as_tensor())?, onehot)?.sum_all()?;
            let grads = m.backward()?;
            let Some(g) = grads.get(xv.as_tensor()) else {
                break;
            };
            x = (x + (g.sign()? * (eps / k as f64))?)?
                .maximum(&lo)?
                .minimum(&hi)?;
        }
        Ok(x.detach())
    }
}

/// `max_{a≠y} Q(a) − Q(y)` per row, with y given one-hot: `[B]`.
fn margin(q: &Tensor, onehot: &Tensor) -> Result<Tensor> {
    let others = (q - (onehot * 1e9)?)?.max(D::Minus1)?;
    let own = (q * onehot)?.sum(D::Minus1)?;
    Ok((others - own)?)
}

/// A `[B, A]` f32 one-hot matrix of `actions`.
fn one_hot(actions: &[u32], b: usize) -> Result<Tensor> {
    let mut m = vec![0f32; b * N_ACTIONS];
    for (row, &a) in actions.iter().enumerate() {
        m[row * N_ACTIONS + a as usize] = 1.0;
    }
    Ok(Tensor::from_vec(m, (b, N_ACTIONS), &Device::Cpu)?)
}

/// Scales `grads` so that their global L2 norm is at most `max_norm`.
fn clip_grad_norm(
    vars: &[Var],
    grads: &mut candle_core::backprop::GradStore,
    max_norm: f64,
) -> Result<()> {
    let mut sq = 0f32;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            sq += g.sqr()?.sum_all()?.to_scalar::<f32>()?;
        }
    }
    let norm = f64::from(sq.sqrt());
    if norm > max_norm && norm.is_finite() {
        let scale = max_norm / norm;
        for v in vars {
            if let Some(g) = grads.remove(v.as_tensor()) {
                grads.insert(v.as_tensor(), (g * scale)?);
            }
        }
    }
    Ok(())
}

fn mean(v: &[f32]) -> f32 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f32>() / v.len() as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::replay::{ReplayBuffer, Transition};
    use rand::SeedableRng;

    fn batch() -> Batch {
        let mut buf = ReplayBuffer::new(64);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for k in 0..64u32 {
            let o: [f32; 4] = std::array::from_fn(|_| rng.random_range(-0.1..0.1));
            buf.push(&Transition {
                obs: o,
                action: k % 2,
                reward: 1.0,
                next_obs: o.map(|v| v * 1.1),
                terminal: k % 10 == 0,
            });
        }
        let mut b = Batch::default();
        buf.sample_into(32, &mut rng, &mut b);
        b
    }

    #[test]
    fn every_algo_updates_with_a_finite_loss_and_changes_the_weights() {
        for algo in [Algo::Vanilla, Algo::Ipiv, Algo::SaDqn] {
            let mut cfg = Config::for_algo(algo);
            cfg.sa_dqn.eps_ramp_start = 0;
            let mut l = Learner::new(&cfg).unwrap();
            let x = obs_tensor(&[0.01, 0.0, -0.01, 0.0]).unwrap();
            let before = l.online().q_values(&x).unwrap().to_vec2::<f32>().unwrap();
            let s = l.update(&batch(), 100_000, true).unwrap();
            assert!(s.loss.is_finite(), "{algo}: {s:?}");
            if algo == Algo::SaDqn {
                assert!(s.sa_margin < 0.0, "the clean label should still win: {s:?}");
            }
            let after = l.online().q_values(&x).unwrap().to_vec2::<f32>().unwrap();
            assert_ne!(before, after, "{algo}");
        }
    }

    /// The target computed by hand, row by row in plain f32, from each network's Q-values:
    /// a learner whose networks disagree on the next action (the online one trained a few
    /// steps, the target not synced) so that swapping them, or taking max_a Q_target (plain
    /// DQN), gives other numbers.
    #[test]
    fn the_double_dqn_target_has_the_online_net_pick_and_the_target_net_value() {
        let mut cfg = Config::for_algo(Algo::Vanilla);
        cfg.train.lr = 0.05;
        let mut l = Learner::new(&cfg).unwrap();
        let b = batch();
        for _ in 0..5 {
            l.update(&b, 0, false).unwrap();
        }
        let next = obs_tensor(&b.next_obs).unwrap();
        let q_online = l
            .online()
            .q_values(&next)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        let q_target = l.target.q_values(&next).unwrap().to_vec2::<f32>().unwrap();
        let argmax = |row: &[f32]| crate::agent::policy::argmax(row);
        let gamma = cfg.train.gamma as f32;
        let got = l.td_target(&b).unwrap().to_vec1::<f32>().unwrap();
        let mut discriminating = 0;
        for k in 0..b.len() {
            let value = q_target[k][argmax(&q_online[k])];
            let want = b.rewards[k] + gamma * (1.0 - b.terminals[k]) * value;
            assert!(
                (got[k] - want).abs() < 1e-4,
                "row {k}: {} vs {want}",
                got[k]
            );
            let swapped = q_online[k][argmax(&q_target[k])];
            let plain = q_target[k][argmax(&q_target[k])];
            if b.terminals[k] == 0.0
                && ((swapped - value).abs() > 1e-3 || (plain - value).abs() > 1e-3)
            {
                discriminating += 1;
            }
        }
        assert!(
            discriminating > 0,
            "no row tells Double DQN from its variants: the test shows nothing"
        );
    }

    #[test]
    fn the_target_follows_the_online_net_only_on_sync() {
        let cfg = Config::for_algo(Algo::Vanilla);
        let mut l = Learner::new(&cfg).unwrap();
        let x = obs_tensor(&[0.01, 0.0, -0.01, 0.0]).unwrap();
        let t0 = l.target.q_values(&x).unwrap().to_vec2::<f32>().unwrap();
        l.update(&batch(), 0, false).unwrap();
        assert_eq!(t0, l.target.q_values(&x).unwrap().to_vec2::<f32>().unwrap());
        l.sync_target().unwrap();
        assert_eq!(
            l.online.q_values(&x).unwrap().to_vec2::<f32>().unwrap(),
            l.target.q_values(&x).unwrap().to_vec2::<f32>().unwrap()
        );
    }

    #[test]
    fn clipping_bounds_the_global_norm() {
        let v = Var::new(&[3.0f32, 4.0], &Device::Cpu).unwrap();
        let loss = (v.as_tensor() * Tensor::new(&[3.0f32, 4.0], &Device::Cpu).unwrap())
            .unwrap()
            .sum_all()
            .unwrap();
        let mut g = loss.backward().unwrap();
        clip_grad_norm(std::slice::from_ref(&v), &mut g, 1.0).unwrap();
        let gv = g.get(v.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
        assert!((gv[0] - 0.6).abs() < 1e-6 && (gv[1] - 0.8).abs() < 1e-6);
    }
}
