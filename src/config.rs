//! The one typed, validated configuration tree (serde + TOML), saved with every checkpoint.
//!
//! Every hyperparameter is a field with a documented default. Where the thesis's Table 5.1 gives a
//! value (α, β, λ, γ) it is the default; where the thesis's value does not train within this
//! machine's budget (its learning rate 1e-4 and 1 M-step ε schedule), the default is one that
//! trains reliably here, and the field's doc says so.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Which agent to train.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, strum::IntoStaticStr, strum::VariantArray)]
#[strum(serialize_all = "kebab-case")]
pub enum Algo {
    /// Double DQN with a plain Q head (the baseline and IPIV's backup network).
    #[default]
    Vanilla,
    /// IPIV-DQN: Double DQN whose head gives U, L and v per action.
    Ipiv,
    /// Double DQN with the SA-DQN PGD robustness regulariser.
    SaDqn,
}

crate::names::named_enum!(Algo, "algo", "algorithm");

/// The temporal-difference loss of the vanilla and SA-DQN agents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TdLoss {
    /// Squared error, thesis Eq. 4.6.
    Mse,
    /// Huber (smooth L1, δ = 1), as SA-DQN and Stable-Baselines3 use.
    Huber,
}

/// Which rows of the batch enter each action's PICP and MPIW in the IPIV loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PiRows {
    /// All B rows, the non-taken ones with their own prediction as target (the authors' code;
    /// reproduces `ipiv_loss_reference.json`). Drifts: see `agent::loss`.
    All,
    /// Only the rows whose action is a (the thesis's "only for the selected action").
    Taken,
}

/// The whole configuration of one training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Which agent to train.
    pub algo: Algo,
    /// Master seed: every random stream (reset, exploration, sampling, weights, PGD) derives from it.
    pub seed: u64,
    pub net: NetConfig,
    pub train: TrainConfig,
    pub ipiv: IpivConfig,
    pub sa_dqn: SaDqnConfig,
}

/// The MLP backbone shared by all agents.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetConfig {
    /// Hidden layer widths (ReLU). The authors use 4×64 + 32 with BatchNorm, rl-zoo 256×256;
    /// 128×128 without BatchNorm trains as reliably here at 3× rl-zoo's update rate.
    pub hidden: Vec<usize>,
}

/// The Double-DQN training loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Environment steps to train for (at most; see `stop_return`).
    pub total_steps: u64,
    /// Environment steps of random play before the first gradient update.
    pub learning_starts: u64,
    /// Replay buffer capacity (transitions).
    pub buffer_size: usize,
    /// Minibatch size per gradient update.
    pub batch_size: usize,
    /// Adam learning rate. The thesis's 1e-4 (with its 1 M-step ε schedule) does not train within
    /// this machine's budget; rl-zoo's 2.3e-3 does.
    pub lr: f64,
    /// Discount factor γ (thesis Table 5.1).
    pub gamma: f64,
    /// Do `gradient_steps` updates every `train_freq` environment steps.
    pub train_freq: u64,
    /// Gradient updates per training round.
    pub gradient_steps: u64,
    /// Copy the online network into the target network every this many environment steps
    /// (rl-zoo: 10; the authors copy every 200 episodes).
    pub target_update_interval: u64,
    /// ε-greedy exploration: start value.
    pub eps_start: f64,
    /// ε-greedy exploration: final value.
    pub eps_end: f64,
    /// Fraction of `total_steps` over which ε decays linearly.
    pub eps_fraction: f64,
    /// Clip the global gradient norm to this value (the authors clip at 1.0).
    pub grad_clip_norm: f64,
    /// Loss of the vanilla and SA-DQN agents.
    pub td_loss: TdLoss,
    /// Run a noiseless evaluation every this many environment steps.
    pub eval_interval: u64,
    /// Episodes per periodic evaluation.
    pub eval_episodes: u32,
    /// Stop early once a periodic evaluation's mean return reaches this (0 disables).
    pub stop_return: f64,
    /// Save the weights of the best periodic evaluation, not the last ones.
    pub keep_best: bool,
    /// Noise-aware training: when > 0, each episode draws σ ~ U(0, obs_noise_max) and the agent
    /// acts on and learns from observations with uniform noise of that σ after the usual
    /// warm-up (a baseline beyond the thesis, which trains noiseless); periodic evaluations
    /// then run at σ = obs_noise_max / 2. 0 trains noiseless.
    pub obs_noise_max: f64,
    /// The agent acts on and learns from the estimate of a Kalman filter (the EKF, told the
    /// episode's noise) instead of the raw observation — the inputs the `estimate` and
    /// `filtered` modes feed it. Periodic evaluations act so too. Meant with obs_noise_max > 0;
    /// with 0 the filter is told the observations are exact and passes them through.
    pub obs_filter: bool,
}

/// The IPIV-DQN prediction-interval head and loss (thesis Eq. 4.4–4.8, PIVEN).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpivConfig {
    /// Initial bias of every upper bound U (authors' code: 80).
    pub u0: f64,
    /// Initial bias of every lower bound L (authors' code: 30).
    pub l0: f64,
    /// Target miscoverage: the PIs aim for PICP ≥ 1 − α (thesis: 0.15).
    pub alpha: f64,
    /// Weight of the PI loss against the Q (MSE) loss (thesis: 0.9).
    pub beta: f64,
    /// Weight λ of the coverage penalty (thesis: 15).
    pub lambda: f64,
    /// Softening factor s of the soft coverage, in 1/(Q units). PIVEN's 160 is for targets
    /// normalised to unit scale; on raw Q-values (up to 100) σ(160·d) is a step for |d| > 0.03,
    /// the coverage term has no gradient and every run here diverged; 1.0 trains.
    pub soften: f64,
    /// Rows entering PICP_a and MPIW_a (and N in λ·√N).
    pub pi_rows: PiRows,
}

/// The SA-DQN PGD regulariser (chenhongge/SA_DQN).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SaDqnConfig {
    /// Weight κ of the regulariser (SA-DQN uses 0.005–0.02).
    pub kappa: f64,
    /// Radius ε of the ℓ∞ perturbation box, in raw state units, once fully ramped.
    pub epsilon: f64,
    /// PGD steps per attack (SA-DQN: 5).
    pub pgd_steps: u32,
    /// Hinge c: margins below −c are not pushed further.
    pub margin_c: f64,
    /// Environment step at which ε starts ramping up from 0.
    pub eps_ramp_start: u64,
    /// Environment steps over which ε ramps to its final value.
    pub eps_ramp_steps: u64,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            algo: Algo::Vanilla,
            seed: 0,
            net: NetConfig::default(),
            train: TrainConfig::default(),
            ipiv: IpivConfig::default(),
            sa_dqn: SaDqnConfig::default(),
        }
    }
}

impl Default for NetConfig {
    fn default() -> Self {
        Self {
            hidden: vec![128, 128],
        }
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        // rl-baselines3-zoo's CartPole-v1 DQN settings (hyperparams/dqn.yml), which train to 500
        // in 50 k steps, with the evaluation cadence and early stop of this project.
        Self {
            total_steps: 50_000,
            learning_starts: 1_000,
            buffer_size: 100_000,
            batch_size: 64,
            lr: 2.3e-3,
            gamma: 0.99,
            train_freq: 256,
            gradient_steps: 128,
            target_update_interval: 10,
            eps_start: 1.0,
            eps_end: 0.04,
            eps_fraction: 0.16,
            grad_clip_norm: 10.0,
            td_loss: TdLoss::Huber,
            eval_interval: 1_000,
            eval_episodes: 20,
            stop_return: 500.0,
            keep_best: true,
            obs_noise_max: 0.0,
            obs_filter: false,
        }
    }
}

impl Default for IpivConfig {
    fn default() -> Self {
        Self {
            u0: 80.0,
            l0: 30.0,
            alpha: 0.15,
            beta: 0.9,
            lambda: 15.0,
            soften: 1.0,
            pi_rows: PiRows::Taken,
        }
    }
}

impl Default for SaDqnConfig {
    fn default() -> Self {
        Self {
            kappa: 0.01,
            epsilon: 0.05,
            pgd_steps: 5,
            margin_c: 1.0,
            eps_ramp_start: 5_000,
            eps_ramp_steps: 20_000,
        }
    }
}

fn check(ok: bool, field: &str, value: impl std::fmt::Display, rule: &str) -> Result<()> {
    if ok {
        Ok(())
    } else {
        Err(Error::invalid(field, format!("{value} ({rule})")))
    }
}

/// [`check`] for a real number, which must also be finite (shown as written, 1e308 not 309
/// digits).
fn check_f(ok: bool, field: &str, value: f64, rule: &str) -> Result<()> {
    check(
        ok && value.is_finite(),
        field,
        crate::error::shown(value),
        rule,
    )
}

/// The widest hidden layer a config may ask for (a 4096 × 4096 layer is 64 MiB of f32).
pub const MAX_HIDDEN: usize = 4096;
/// The largest replay buffer (16 floats and a few ints per transition: ~1 GiB).
pub const MAX_BUFFER: usize = 10_000_000;

impl Config {
    /// The defaults for `algo`.
    pub fn for_algo(algo: Algo) -> Self {
        Self {
            algo,
            ..Self::default()
        }
    }

    /// Reads and validates a TOML config; unknown keys and bad values are errors naming them.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_toml(&text).map_err(|e| match e {
            Error::Config { message, .. } => Error::Config {
                path: path.to_path_buf(),
                message,
            },
            other => Error::Config {
                path: path.to_path_buf(),
                message: other.to_string(),
            },
        })
    }

    /// Parses and validates TOML text.
    pub fn from_toml(text: &str) -> Result<Self> {
        let cfg: Self = toml::from_str(text).map_err(|e| Error::Config {
            path: "<text>".into(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The config as TOML text.
    pub fn to_toml(&self) -> String {
        // Serialising a tree of plain fields cannot fail.
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# unserialisable config: {e}"))
    }

    /// Checks every field's domain; the error names the first offending field.
    pub fn validate(&self) -> Result<()> {
        check_net(&self.net)?;
        check_train(&self.train)?;
        check_ipiv(&self.ipiv)?;
        check_sa_dqn(&self.sa_dqn)
    }
}

fn check_net(net: &NetConfig) -> Result<()> {
    check(
        !net.hidden.is_empty() && net.hidden.len() <= 16,
        "net.hidden",
        format!("{:?}", net.hidden),
        "1 to 16 hidden layers",
    )?;
    for (i, &w) in net.hidden.iter().enumerate() {
        check(
            (1..=MAX_HIDDEN).contains(&w),
            &format!("net.hidden[{i}]"),
            w,
            &format!("widths must be in [1, {MAX_HIDDEN}]"),
        )?;
    }
    Ok(())
}

fn check_train(t: &TrainConfig) -> Result<()> {
    check_f(
        crate::env::noise::is_sigma(t.obs_noise_max),
        "train.obs_noise_max",
        t.obs_noise_max,
        &format!(
            "must be a noise scale in {}",
            crate::env::noise::sigma_range()
        ),
    )?;
    check(
        t.total_steps > 0,
        "train.total_steps",
        t.total_steps,
        "must be ≥ 1",
    )?;
    check(
        t.learning_starts < t.total_steps,
        "train.learning_starts",
        t.learning_starts,
        "must be < train.total_steps (updates start after it)",
    )?;
    check(
        t.batch_size > 0,
        "train.batch_size",
        t.batch_size,
        "must be ≥ 1",
    )?;
    check(
        t.buffer_size >= t.batch_size && t.buffer_size <= MAX_BUFFER,
        "train.buffer_size",
        t.buffer_size,
        &format!("must be in [train.batch_size, {MAX_BUFFER}]"),
    )?;
    check_f(
        t.lr > 0.0 && t.lr <= 10.0,
        "train.lr",
        t.lr,
        "must be in (0, 10]",
    )?;
    check_f(
        (0.0..1.0).contains(&t.gamma),
        "train.gamma",
        t.gamma,
        "must be in [0, 1)",
    )?;
    check(
        t.train_freq > 0 && t.train_freq <= t.total_steps,
        "train.train_freq",
        t.train_freq,
        "must be in [1, train.total_steps]",
    )?;
    check(
        (1..=100_000).contains(&t.gradient_steps),
        "train.gradient_steps",
        t.gradient_steps,
        "must be in [1, 100000]",
    )?;
    check(
        t.target_update_interval > 0 && t.target_update_interval <= t.total_steps,
        "train.target_update_interval",
        t.target_update_interval,
        "must be in [1, train.total_steps]",
    )?;
    for (name, v) in [
        ("train.eps_start", t.eps_start),
        ("train.eps_end", t.eps_end),
    ] {
        check_f((0.0..=1.0).contains(&v), name, v, "must be in [0, 1]")?;
    }
    check_f(
        t.eps_fraction > 0.0 && t.eps_fraction <= 1.0,
        "train.eps_fraction",
        t.eps_fraction,
        "must be in (0, 1]",
    )?;
    check_f(
        t.grad_clip_norm > 0.0,
        "train.grad_clip_norm",
        t.grad_clip_norm,
        "must be a finite number > 0",
    )?;
    check(
        t.eval_interval > 0,
        "train.eval_interval",
        t.eval_interval,
        "must be ≥ 1",
    )?;
    check(
        (1..=10_000).contains(&t.eval_episodes),
        "train.eval_episodes",
        t.eval_episodes,
        "must be in [1, 10000]",
    )?;
    check_f(
        (0.0..=500.0).contains(&t.stop_return),
        "train.stop_return",
        t.stop_return,
        "a return in [0, 500]; 0 disables",
    )?;
    Ok(())
}

fn check_ipiv(p: &IpivConfig) -> Result<()> {
    check_f(
        p.alpha > 0.0 && p.alpha < 1.0,
        "ipiv.alpha",
        p.alpha,
        "must be in (0, 1)",
    )?;
    check_f(
        (0.0..=1.0).contains(&p.beta),
        "ipiv.beta",
        p.beta,
        "must be in [0, 1]",
    )?;
    // CartPole's Q values lie in [0, 100]: 1e6 leaves any sensible setting room and keeps
    // f32 far from overflow.
    check_f(
        (0.0..=1e6).contains(&p.lambda),
        "ipiv.lambda",
        p.lambda,
        "must be in [0, 1e6]",
    )?;
    check_f(
        p.soften > 0.0 && p.soften <= 1e6,
        "ipiv.soften",
        p.soften,
        "must be in (0, 1e6]",
    )?;
    check_f(p.u0.abs() <= 1e6, "ipiv.u0", p.u0, "must be in [−1e6, 1e6]")?;
    check_f(p.l0.abs() <= 1e6, "ipiv.l0", p.l0, "must be in [−1e6, 1e6]")?;
    check(
        p.u0 > p.l0,
        "ipiv.u0",
        crate::error::shown(p.u0),
        "must be greater than ipiv.l0",
    )?;
    Ok(())
}

fn check_sa_dqn(s: &SaDqnConfig) -> Result<()> {
    check_f(
        (0.0..=1e6).contains(&s.kappa),
        "sa_dqn.kappa",
        s.kappa,
        "must be in [0, 1e6]",
    )?;
    check_f(
        (0.0..=10.0).contains(&s.epsilon),
        "sa_dqn.epsilon",
        s.epsilon,
        "must be in [0, 10] (raw observation units)",
    )?;
    check(
        s.pgd_steps <= 1000,
        "sa_dqn.pgd_steps",
        s.pgd_steps,
        "must be ≤ 1000",
    )?;
    check_f(
        (0.0..=1e6).contains(&s.margin_c),
        "sa_dqn.margin_c",
        s.margin_c,
        "must be in [0, 1e6]",
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_round_trip_through_toml() {
        for algo in [Algo::Vanilla, Algo::Ipiv, Algo::SaDqn] {
            let cfg = Config::for_algo(algo);
            cfg.validate().unwrap();
            assert_eq!(Config::from_toml(&cfg.to_toml()).unwrap(), cfg);
        }
    }

    #[test]
    fn unknown_key_is_named() {
        let e = Config::from_toml("[train]\nlearning_rate = 0.1\n").unwrap_err();
        assert!(e.to_string().contains("learning_rate"), "{e}");
    }

    #[test]
    fn absurd_sizes_counts_and_non_finite_weights_are_refused_by_name() {
        for (toml, says) in [
            (
                "[train]\nbuffer_size = 18446744073709551615",
                "train.buffer_size",
            ),
            ("[train]\nbuffer_size = 1000000000000", "train.buffer_size"),
            ("[net]\nhidden = [100000, 100000]", "net.hidden[0]: 100000"),
            (
                "[train]\ngradient_steps = 18446744073709551615",
                "train.gradient_steps",
            ),
            ("[train]\ngradient_steps = 0", "train.gradient_steps"),
            ("[train]\neval_episodes = 4294967295", "train.eval_episodes"),
            ("[train]\ntotal_steps = 0", "train.total_steps"),
            ("[train]\ntotal_steps = 500", "train.learning_starts: 1000"),
            (
                "[train]\ntrain_freq = 18446744073709551615",
                "train.train_freq",
            ),
            (
                "[train]\ntarget_update_interval = 18446744073709551615",
                "train.target_update_interval",
            ),
            ("[train]\nlr = 1e308", "train.lr: 1e308"),
            ("[train]\ngrad_clip_norm = inf", "train.grad_clip_norm: inf"),
            ("[train]\nstop_return = nan", "train.stop_return"),
            ("[train]\nstop_return = -1e308", "train.stop_return: -1e308"),
            ("[ipiv]\nu0 = inf", "ipiv.u0: inf"),
            ("[ipiv]\nu0 = 1e39", "ipiv.u0: 1e39"),
            ("[ipiv]\nl0 = nan", "ipiv.l0: NaN"),
            ("[ipiv]\nlambda = inf", "ipiv.lambda"),
            ("[ipiv]\nsoften = inf", "ipiv.soften"),
            ("[sa_dqn]\nkappa = inf", "sa_dqn.kappa"),
            ("[sa_dqn]\nepsilon = inf", "sa_dqn.epsilon"),
            ("[sa_dqn]\nepsilon = 1e308", "sa_dqn.epsilon: 1e308"),
            ("[sa_dqn]\npgd_steps = 4294967295", "sa_dqn.pgd_steps"),
        ] {
            let e = Config::from_toml(toml).unwrap_err().to_string();
            assert!(e.contains(says), "{toml}: {e}");
        }
    }

    #[test]
    fn alpha_outside_the_open_unit_interval_is_named() {
        for bad in ["0.0", "1.0", "-0.5", "1.5"] {
            let e = Config::from_toml(&format!("[ipiv]\nalpha = {bad}\n")).unwrap_err();
            assert!(e.to_string().contains("ipiv.alpha"), "{e}");
        }
    }

    #[test]
    fn a_partial_file_keeps_the_other_defaults() {
        let cfg = Config::from_toml("algo = \"ipiv\"\nseed = 7\n").unwrap();
        assert_eq!(cfg.algo, Algo::Ipiv);
        assert_eq!(cfg.seed, 7);
        assert_eq!(cfg.train, TrainConfig::default());
    }
}
