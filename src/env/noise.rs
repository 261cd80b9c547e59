//! Seeded observation-noise models: the thesis's uniform noise (Eq. 5.1) and Gaussian noise,
//! with a noise-free warm-up at the start of every episode.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::error::{Error, Result};

/// The thesis's warm-up: the first 50 observations of an episode are noise-free.
pub const DEFAULT_WARMUP: u32 = 50;

/// The largest σ any noise model takes (the CLI, the noise node's parameter, a policy told σ):
/// twenty times the thesis's largest, and far past where any controller balances.
pub const MAX_SIGMA: f64 = 10.0;

/// Whether `sigma` is a noise scale: a number in [0, [`MAX_SIGMA`]] (NaN is not). Every σ —
/// the noise's, a filter's told one, a training noise's maximum, the ROS parameters' — is
/// checked here.
pub fn is_sigma(sigma: f64) -> bool {
    (0.0..=MAX_SIGMA).contains(&sigma)
}

/// Why `name` = `sigma` is refused as a noise scale ("sigma = -1 is out of range [0, 10]"),
/// or None if it is one.
pub fn sigma_refusal(name: &str, sigma: f64) -> Option<String> {
    (!is_sigma(sigma)).then(|| {
        format!(
            "{name} = {} is out of range {}",
            crate::error::shown(sigma),
            sigma_range()
        )
    })
}

/// The noise scale's range as the messages and help texts write it: "[0, 10]".
pub fn sigma_range() -> String {
    format!("[0, {}]", crate::error::shown(MAX_SIGMA))
}

/// Which distribution perturbs each state dimension.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, strum::IntoStaticStr, strum::VariantArray)]
#[strum(serialize_all = "kebab-case")]
pub enum NoiseKind {
    /// s' ~ U(s − σ, s + σ), independently per dimension and step (thesis Eq. 5.1).
    #[default]
    Uniform,
    /// s' ~ N(s, σ²), independently per dimension and step.
    Gaussian,
}

crate::names::named_enum!(NoiseKind, "noise", "noise model");

/// A validated noise model: kind, scale σ (raw state units) and warm-up length. The fields are
/// private so that every model went through [`NoiseModel::new`] (a file's too: it deserialises
/// through it).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(into = "NoiseSpec", try_from = "NoiseSpec")]
pub struct NoiseModel {
    kind: NoiseKind,
    sigma: f64,
    /// Observations with step index `t < warmup` are noise-free; `t = warmup` is the first noisy
    /// one. The step index of an observation is the number of environment steps taken in the
    /// episode before it (the reset observation has t = 0), so with the default of 50 the agent's
    /// first 50 decisions see the true state.
    warmup: u32,
    /// The sensor's own noise σ₀, from power-on: every reading that is not one of the noise
    /// event's (the warm-up, an episode at σ = 0) has noise of the same kind at this scale —
    /// a real encoder or IMU is never noiseless. 0: the thesis's ideal sensor.
    baseline: f64,
}

/// A [`NoiseModel`] as a file writes it.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct NoiseSpec {
    kind: NoiseKind,
    sigma: f64,
    warmup: u32,
    #[serde(default, skip_serializing_if = "is_zero")]
    baseline: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

impl From<NoiseModel> for NoiseSpec {
    fn from(m: NoiseModel) -> Self {
        Self {
            kind: m.kind,
            sigma: m.sigma,
            warmup: m.warmup,
            baseline: m.baseline,
        }
    }
}

impl TryFrom<NoiseSpec> for NoiseModel {
    type Error = Error;
    fn try_from(s: NoiseSpec) -> Result<Self> {
        Self::new(s.kind, s.sigma, s.warmup)?.with_baseline(s.baseline)
    }
}

impl NoiseModel {
    /// Checks σ (finite, in [0, [`MAX_SIGMA`]]) and builds the model.
    pub fn new(kind: NoiseKind, sigma: f64, warmup: u32) -> Result<Self> {
        if !is_sigma(sigma) {
            return Err(Error::invalid(
                "sigma",
                format!(
                    "{} (the noise scale must be a number in {})",
                    crate::error::shown(sigma),
                    sigma_range()
                ),
            ));
        }
        Ok(Self {
            kind,
            sigma,
            warmup,
            baseline: 0.0,
        })
    }

    /// The model on a sensor whose own noise is σ₀ = `baseline` from power-on (checked as σ
    /// is, and refused by the name `baseline_sigma`). The noise event σ then counts only where
    /// it exceeds σ₀: at σ ≤ σ₀ the sensor stays at its normal.
    pub fn with_baseline(self, baseline: f64) -> Result<Self> {
        if let Some(why) = sigma_refusal("baseline_sigma", baseline) {
            return Err(Error::invalid("baseline_sigma", why));
        }
        Ok(Self { baseline, ..self })
    }

    /// The sensor's own noise σ₀.
    pub fn baseline(&self) -> f64 {
        self.baseline
    }

    /// The identity model (σ = 0).
    pub fn none() -> Self {
        Self {
            kind: NoiseKind::Uniform,
            sigma: 0.0,
            warmup: DEFAULT_WARMUP,
            baseline: 0.0,
        }
    }

    /// The distribution.
    pub fn kind(&self) -> NoiseKind {
        self.kind
    }

    /// The scale σ.
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// Noise-free observations at the start of an episode.
    pub fn warmup(&self) -> u32 {
        self.warmup
    }

    /// Whether the observation with step index `t` is one of the noise event's (the ground
    /// truth a detector is scored against: worse than the sensor's normal).
    pub fn is_noisy_step(&self, t: u32) -> bool {
        self.sigma > self.baseline && t >= self.warmup
    }

    /// The first noisy step of an episode, if it has any.
    pub fn onset(&self) -> Option<u32> {
        (self.sigma > self.baseline).then_some(self.warmup)
    }

    /// The sensor's normal reading of `state`: its own noise σ₀ (drawing from `rng` only when
    /// σ₀ > 0).
    pub fn baseline_reading(&self, state: [f64; 4], rng: &mut ChaCha8Rng) -> [f64; 4] {
        draw(self.kind, self.baseline, state, rng)
    }

    /// What the sensor reads at step `t`: the noise event's reading on its steps, the
    /// sensor's normal one on the others.
    pub fn reading(&self, t: u32, state: [f64; 4], rng: &mut ChaCha8Rng) -> [f64; 4] {
        if self.is_noisy_step(t) {
            self.apply(t, state, rng)
        } else {
            self.baseline_reading(state, rng)
        }
    }

    /// Perturbs the true `state` observed at step index `t`, drawing from `rng` only when the
    /// step is noisy (so σ = 0 and the warm-up consume no randomness and change nothing).
    pub fn apply(&self, t: u32, state: [f64; 4], rng: &mut ChaCha8Rng) -> [f64; 4] {
        if !self.is_noisy_step(t) {
            return state;
        }
        draw(self.kind, self.sigma, state, rng)
    }
}

/// `state` with noise of `kind` at scale `sigma` on every component (nothing drawn at 0).
fn draw(kind: NoiseKind, sigma: f64, state: [f64; 4], rng: &mut ChaCha8Rng) -> [f64; 4] {
    if sigma <= 0.0 {
        return state;
    }
    match kind {
        NoiseKind::Uniform => state.map(|s| s + rng.random_range(-sigma..=sigma)),
        NoiseKind::Gaussian => match Normal::new(0.0, sigma) {
            Ok(normal) => state.map(|s| s + normal.sample(rng)),
            Err(_) => state, // unreachable: σ > 0 and finite was checked in `new`
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn sigma_zero_is_the_identity_and_draws_nothing() {
        let m = NoiseModel::none();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let before = rng.clone();
        let s = [0.1, -0.2, 0.03, 1.5];
        for t in 0..200 {
            assert_eq!(m.apply(t, s, &mut rng), s);
        }
        assert_eq!(rng, before);
    }

    #[test]
    fn warmup_steps_are_clean_and_the_first_noisy_index_is_warmup() {
        let m = NoiseModel::new(NoiseKind::Uniform, 0.3, 50).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let s = [0.0; 4];
        for t in 0..50 {
            assert_eq!(m.apply(t, s, &mut rng), s, "t = {t}");
        }
        assert_ne!(m.apply(50, s, &mut rng), s);
    }

    #[test]
    fn uniform_noise_stays_in_the_box_and_covers_it() {
        let m = NoiseModel::new(NoiseKind::Uniform, 0.5, 0).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for _ in 0..5000 {
            for d in m.apply(0, [1.0; 4], &mut rng) {
                assert!((0.5..=1.5).contains(&d));
                lo = lo.min(d);
                hi = hi.max(d);
            }
        }
        assert!(lo < 0.51 && hi > 1.49, "{lo} {hi}");
    }

    #[test]
    fn gaussian_noise_has_the_requested_spread() {
        let m = NoiseModel::new(NoiseKind::Gaussian, 0.2, 0).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let xs: Vec<f64> = (0..20000)
            .map(|_| m.apply(0, [0.0; 4], &mut rng)[0])
            .collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
        assert!(mean.abs() < 0.01 && (sd - 0.2).abs() < 0.01, "{mean} {sd}");
    }

    /// A sensor with its own noise σ₀: its normal readings (the warm-up, a σ = 0 episode) are
    /// within σ₀ and never exact, the event's steps at σ; with σ₀ = 0 the draws are the ideal
    /// sensor's, bit for bit; a bad σ₀ is refused by name; σ ≤ σ₀ is no event.
    #[test]
    fn a_baseline_perturbs_every_normal_reading_and_leaves_the_ideal_sensor_alone() {
        let m = NoiseModel::new(NoiseKind::Uniform, 0.3, 50)
            .unwrap()
            .with_baseline(0.02)
            .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for t in 0..50 {
            let r = m.reading(t, [1.0; 4], &mut rng);
            assert!(
                r.iter().all(|v| (v - 1.0).abs() <= 0.02 && *v != 1.0),
                "t = {t}: {r:?}"
            );
        }
        let far = (0..100)
            .map(|t| m.reading(50 + t, [1.0; 4], &mut rng))
            .any(|r| r.iter().any(|v| (v - 1.0).abs() > 0.02));
        assert!(far, "the event's noise reaches past σ₀");
        assert_eq!(
            (m.onset(), m.is_noisy_step(49), m.is_noisy_step(50)),
            (Some(50), false, true)
        );
        // σ₀ = 0: the same draws as a model without one
        let plain = NoiseModel::new(NoiseKind::Gaussian, 0.2, 3).unwrap();
        let zero = plain.with_baseline(0.0).unwrap();
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(6), ChaCha8Rng::seed_from_u64(6));
        for t in 0..20 {
            assert_eq!(
                plain.apply(t, [0.5; 4], &mut a),
                zero.reading(t, [0.5; 4], &mut b)
            );
        }
        assert_eq!(a, b);
        for bad in [-0.01, f64::NAN, f64::INFINITY] {
            let e = plain.with_baseline(bad).unwrap_err().to_string();
            assert!(e.contains("baseline_sigma"), "{e}");
        }
        let quiet = NoiseModel::new(NoiseKind::Uniform, 0.01, 0)
            .unwrap()
            .with_baseline(0.02)
            .unwrap();
        assert_eq!(quiet.onset(), None);
        // a file keeps σ₀, and one without it reads as the ideal sensor
        let text = serde_json::to_string(&m).unwrap();
        assert_eq!(serde_json::from_str::<NoiseModel>(&text).unwrap(), m);
        assert!(!serde_json::to_string(&plain).unwrap().contains("baseline"));
    }

    #[test]
    fn negative_nan_or_absurd_sigma_is_rejected_by_name() {
        for bad in [-0.1, f64::NAN, f64::INFINITY, MAX_SIGMA * 1.01, 1e308] {
            let e = NoiseModel::new(NoiseKind::Uniform, bad, 50).unwrap_err();
            assert!(e.to_string().contains("sigma"), "{e}");
        }
        assert!(NoiseModel::new(NoiseKind::Uniform, 1e308, 50)
            .unwrap_err()
            .to_string()
            .contains("1e308"));
        assert!(NoiseModel::new(NoiseKind::Uniform, MAX_SIGMA, 0).is_ok());
    }
}
