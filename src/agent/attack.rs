//! Adversarial observations: an ℓ∞ box of ε times each state dimension's clean-state standard
//! deviation around the true state, searched by untargeted PGD on a named network — the
//! attack of SA-DQN's own evaluation: the cross-entropy of the network's softmaxed Q-values
//! against its greedy action on the clean state is maximised, from a random start in the box,
//! by `steps` sign-gradient steps of the box's size over `steps`, each projected back into the
//! box. Crafted on one network and applied against another policy it is a transfer attack.
//!
//! The detector-aware variant (`pgd-aware`, on the IPIV network) knows the detector: its loss
//! also pays for every unit the detector's statistic (the widest interval, or the widths'
//! motion since the observation it sent last) rises above a share of the AIS, and of its PGD
//! iterates it sends the most damaging one whose statistic stays at or below that share — the
//! clean state when none does (which may itself pass the AIS: that step is then no different
//! from the sensor's own) — so no step it perturbs fires the detector by itself. A state with a
//! non-finite component (a dropout) passes unattacked, and is not what the victim's detector
//! compares the next step with.
//!
//! The pipeline attack (`pgd-pipeline`) attacks a policy that filters: it keeps a white-box
//! copy of the victim's whole pipeline — the IPIV controller acting on the told-nothing
//! filter's estimate (`ipiv-estimate-auto`), fed every observation it sent, so it decides as
//! the victim does — and perturbs within the box to drive what the pipeline acts on, not only
//! the network's input. Its PGD climbs the IPIV network's cross-entropy at the observation plus
//! the estimate network's at the filter's estimate of it, against the action the pipeline
//! takes on the true state; the estimate's gradient reaches the observation through the
//! filter's gain, measured as central secants over PGD's step on a copy of the filter (the told-nothing
//! filter's gain moves with its noise estimate). Every iterate goes through the copied pipeline
//! itself, and it sends the most damaging one that changes the pipeline's action (if none
//! does, the most damaging — with a clean start possibly the truth itself). It starts from the clean state unless told (`start=random`): a
//! random start beyond the filter's outlier gate would be skipped by it. Crafted on that
//! pipeline and applied to another policy it is a transfer attack: the copy then acts, and
//! tells its filter the force, as the pipeline would, not as the victim does.
//! Spec: `pgd|pgd-aware|pgd-pipeline[:eps=E,steps=N,net=vanilla|sa-dqn|ipiv,start=random|clean]`.

use candle_core::{Tensor, Var, D};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::agent::detector::Statistic;
use crate::agent::model::{obs_tensor, QNetwork};
use crate::agent::PiController;
use crate::env::OBS_DIM;
use crate::error::{shown, Error, Result};
use crate::seeding::{stream, Stream};

/// The network an attack is crafted on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, strum::IntoStaticStr, strum::VariantArray)]
#[strum(serialize_all = "kebab-case")]
pub enum Target {
    /// The vanilla Double DQN.
    #[default]
    Vanilla,
    /// SA-DQN, the robust baseline.
    SaDqn,
    /// The IPIV network (its Q = v·U + (1 − v)·L).
    Ipiv,
}

crate::names::named_enum!(Target, "attack net", "attack network");

/// What an attack searches for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, strum::VariantArray)]
pub enum Kind {
    /// Untargeted PGD on a network (white-box on it, transfer to any other policy).
    #[default]
    Pgd,
    /// PGD that keeps the IPIV detector's statistic under a share of its AIS.
    Aware,
    /// PGD through a copy of the filtering pipeline (`ipiv-estimate-auto`).
    Pipeline,
    /// The pipeline attack kept under the whole sensor monitor (the stealthy attack).
    Stealthy,
}

impl Kind {
    /// Every kind, what it sends and its keys with their defaults: the report's fault table
    /// lists them beside the faults.
    pub const TABLE: [(Kind, &'static str, &'static str); 4] = [
        (
            Self::Pgd,
            "instead of noise, from the end of the warm-up: untargeted PGD (SA-DQN's evaluation attack) in an ℓ∞ box of `eps` clean-state standard deviations per dimension, crafted on the network `net` (white-box against its policy, a transfer attack against any other)",
            "eps=0.1, steps=10, net=vanilla, start=random",
        ),
        (
            Self::Aware,
            "PGD on the IPIV network that keeps the detector's statistic under 0.9 × AIS: the most damaging iterate that stays unseen, else the true state",
            "eps=0.1, steps=10, net=ipiv, start=random",
        ),
        (
            Self::Pipeline,
            "PGD through a white-box copy of `ipiv-estimate-auto` (the filter's gain by secants): the most damaging iterate that changes the copy's action",
            "eps=0.1, steps=10, net=ipiv, start=clean",
        ),
        (
            Self::Stealthy,
            "the pipeline attack kept under the whole sensor monitor (its copy runs the monitor at the victim's thresholds: the innovation, the CUSUMs and the intervals): the most damaging iterate the copy does not flag, else the true state",
            "eps=0.1, steps=10, net=ipiv, start=clean",
        ),
    ];

    /// Whether it attacks through a copy of the victim's pipeline.
    pub fn through_pipeline(self) -> bool {
        matches!(self, Self::Pipeline | Self::Stealthy)
    }

    /// As a spec names it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Pgd => "pgd",
            Self::Aware => "pgd-aware",
            Self::Pipeline => "pgd-pipeline",
            Self::Stealthy => "pgd-stealthy",
        }
    }
}

/// The largest ε an attack takes (the box is ε clean-state standard deviations wide each way).
pub const MAX_EPSILON: f64 = 10.0;

/// The εs `ipiv eval --attack` runs unless told (the issue's).
pub const DEFAULT_EPSILONS: [f64; 5] = [0.02, 0.05, 0.1, 0.2, 0.5];

/// The most PGD steps an attack takes.
pub const MAX_STEPS: u32 = 1000;

/// An attack as `--attack` gives it (in a file, as that spec).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(into = "String", try_from = "String")]
pub struct AttackSpec {
    /// The box's half-width, in clean-state standard deviations.
    pub epsilon: f64,
    /// PGD steps (SA-DQN's evaluation: 10; its strong variant: 50).
    pub steps: u32,
    pub target: Target,
    /// Start from a random point in the box (SA-DQN's PGD), or from the clean state.
    pub random_start: bool,
    /// Plain, detector-aware (needs net = ipiv) or through the pipeline (net = ipiv).
    pub kind: Kind,
}

/// The share of the AIS a detector-aware attack keeps its statistic under.
pub const STEALTH_SHARE: f64 = 0.9;

/// How much a detector-aware attack's loss pays per unit of statistic above its bound.
const STEALTH_PENALTY: f64 = 10.0;

impl Default for AttackSpec {
    fn default() -> Self {
        Self {
            epsilon: 0.1,
            steps: 10,
            target: Target::Vanilla,
            random_start: true,
            kind: Kind::Pgd,
        }
    }
}

impl AttackSpec {
    /// Parses `pgd|pgd-aware|pgd-pipeline[:eps=E,steps=N,net=NAME,start=random|clean]`,
    /// naming what is wrong.
    pub fn parse(s: &str) -> Result<Self> {
        let s = s.trim();
        let (kind, params) = s.split_once(':').unwrap_or((s, ""));
        let kind = match kind.trim() {
            "pgd" => Kind::Pgd,
            "pgd-aware" => Kind::Aware,
            "pgd-pipeline" => Kind::Pipeline,
            "pgd-stealthy" => Kind::Stealthy,
            other => return Err(Error::invalid(
                "--attack",
                format!("unknown attack {other:?} (expected pgd, pgd-aware, pgd-pipeline or pgd-stealthy[:eps=E,steps=N,net=vanilla|sa-dqn|ipiv,start=random|clean])"),
            )),
        };
        let mut spec = Self {
            kind,
            target: match kind {
                Kind::Pgd => Target::Vanilla,
                Kind::Aware | Kind::Pipeline | Kind::Stealthy => Target::Ipiv,
            },
            // (a random start beyond the filter's gate would be skipped by it)
            random_start: !kind.through_pipeline(),
            ..Self::default()
        };
        for pair in crate::spec::pairs(params) {
            let (key, value) = pair.map_err(|bad| {
                Error::invalid("--attack", format!("{bad:?} in {s:?} (expected KEY=VALUE)"))
            })?;
            let number = || {
                value.parse::<f64>().map_err(|_| {
                    Error::invalid("--attack", format!("{key} = {value:?} is not a number"))
                })
            };
            match key {
                "eps" => spec.epsilon = number()?,
                "steps" => {
                    spec.steps = value.parse().map_err(|_| {
                        Error::invalid("--attack", format!("steps = {value:?} is not a count"))
                    })?
                }
                "net" => spec.target = value.parse()?,
                "start" => {
                    spec.random_start = match value {
                        "random" => true,
                        "clean" => false,
                        _ => {
                            return Err(Error::invalid(
                                "--attack",
                                format!("start = {value:?} (expected random or clean)"),
                            ))
                        }
                    }
                }
                _ => {
                    return Err(Error::invalid(
                        "--attack",
                        format!("unknown key {key:?} (pgd takes eps, steps, net and start)"),
                    ))
                }
            }
        }
        spec.validate()?;
        Ok(spec)
    }

    /// Checks ε (finite, in [0, [`MAX_EPSILON`]]) and the steps (1 to [`MAX_STEPS`]).
    pub fn validate(&self) -> Result<()> {
        if !(self.epsilon.is_finite() && (0.0..=MAX_EPSILON).contains(&self.epsilon)) {
            return Err(Error::invalid(
                "--attack",
                format!(
                    "eps = {} (must be a number in [0, {}] clean-state standard deviations)",
                    shown(self.epsilon),
                    shown(MAX_EPSILON)
                ),
            ));
        }
        if self.kind != Kind::Pgd && self.target != Target::Ipiv {
            let why = match self.kind {
                Kind::Aware => "stays below the IPIV detector",
                _ => "copies the IPIV controller and its filter",
            };
            return Err(Error::invalid(
                "--attack",
                format!(
                    "{} {why}: it is crafted on net = ipiv, not {}",
                    self.kind.name(),
                    self.target
                ),
            ));
        }
        if !(1..=MAX_STEPS).contains(&self.steps) {
            return Err(Error::invalid(
                "--attack",
                format!("steps = {} (must be 1 to {MAX_STEPS})", self.steps),
            ));
        }
        Ok(())
    }

    /// Everything but its ε: the kind and the search (for a table over εs).
    pub fn search(&self) -> String {
        format!(
            "{} (steps={}, net={}, start={})",
            self.kind.name(),
            self.steps,
            self.target,
            if self.random_start { "random" } else { "clean" }
        )
    }

    /// As [`AttackSpec::parse`] reads it.
    pub fn spec(&self) -> String {
        format!(
            "{}:eps={},steps={},net={},start={}",
            self.kind.name(),
            self.epsilon,
            self.steps,
            self.target,
            if self.random_start { "random" } else { "clean" }
        )
    }
}

impl From<AttackSpec> for String {
    fn from(a: AttackSpec) -> String {
        a.spec()
    }
}

impl TryFrom<String> for AttackSpec {
    type Error = Error;
    fn try_from(s: String) -> Result<Self> {
        Self::parse(&s)
    }
}

/// An attack as `ipiv eval --attack` takes it: the spec, and whether it gave its ε (which
/// `--epsilon` must then not give again).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttackArg {
    pub spec: AttackSpec,
    pub eps_given: bool,
}

impl std::str::FromStr for AttackArg {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        let eps_given = s
            .split_once(':')
            .is_some_and(|(_, p)| crate::spec::pairs(p).flatten().any(|(k, _)| k == "eps"));
        Ok(Self {
            spec: AttackSpec::parse(s)?,
            eps_given,
        })
    }
}

impl std::str::FromStr for AttackSpec {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Self::parse(s)
    }
}

/// The detector a detector-aware attacker stays below: its statistic and AIS.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Watched {
    pub statistic: Statistic,
    pub ais: f64,
}

/// An attacker: `spec` on network `net`, its box scaled by `scale` (each dimension's
/// clean-state standard deviation), from step `from` of each episode on.
pub struct Attacker {
    spec: AttackSpec,
    net: QNetwork,
    /// Each dimension's clean-state standard deviation, and its half-width: ε times it.
    scale: [f64; OBS_DIM],
    radius: [f64; OBS_DIM],
    from: u32,
    rng: ChaCha8Rng,
    episode_seed: Option<u64>,
    /// The detector-aware attack's detector, and the widths of the observation it sent last.
    watched: Option<Watched>,
    last_width: Option<Tensor>,
    /// The pipeline attack's copy of its victim.
    mirror: Option<Mirror>,
}

/// The pipeline attack's copy of the pipeline it attacks, and that pipeline's two networks
/// (detached): the IPIV network on the observation, and the network on the estimate.
struct Mirror {
    victim: PiController,
    raw: QNetwork,
    on_estimate: QNetwork,
    /// The copy's decision on the last observation sent.
    last: Option<crate::agent::selection::Decision>,
}

impl Attacker {
    pub fn new(spec: AttackSpec, net: QNetwork, scale: [f64; OBS_DIM], from: u32) -> Result<Self> {
        spec.validate()?;
        // (the box is searched in f32, at any ε a run-time change may set)
        let radius_ok = |s: &f64| *s >= 0.0 && s * MAX_EPSILON < f64::from(f32::MAX);
        if !scale.iter().all(radius_ok) {
            return Err(Error::invalid(
                "attack scale",
                format!(
                    "{scale:?} (standard deviations must be ≥ 0, and {} times them within f32)",
                    shown(MAX_EPSILON)
                ),
            ));
        }
        if spec.kind == Kind::Aware && net.kind() != crate::agent::HeadKind::Interval {
            return Err(Error::invalid(
                "--attack",
                "pgd-aware needs the IPIV network (its intervals)",
            ));
        }
        Ok(Self {
            spec,
            net: net.detached(),
            scale,
            radius: scale.map(|s| s * spec.epsilon),
            from,
            rng: stream(0, Stream::Attack),
            episode_seed: None,
            watched: None,
            last_width: None,
            mirror: None,
        })
    }

    /// A detector-aware attacker watching `w` (ignored by the others).
    pub fn watching(mut self, w: Watched) -> Self {
        self.watched = (self.spec.kind == Kind::Aware).then_some(w);
        self
    }

    /// A pipeline attacker attacking through `victim`, a copy of the pipeline it attacks (an
    /// IPIV controller acting on a filter's estimate), which it keeps in step with the
    /// observations it sends.
    pub fn through(mut self, victim: PiController) -> Result<Self> {
        if !self.spec.kind.through_pipeline() {
            return Err(Error::invalid(
                "--attack",
                format!(
                    "{} attacks a network, not a pipeline",
                    self.spec.kind.name()
                ),
            ));
        }
        if victim.filter().is_none() || !victim.mode().needs_estimate() {
            return Err(Error::invalid(
                "--attack",
                format!(
                    "{} needs a pipeline that acts on a filter's estimate",
                    self.spec.kind.name()
                ),
            ));
        }
        if self.spec.kind == Kind::Stealthy && !victim.has_sensor_monitor() {
            return Err(Error::invalid(
                "--attack",
                "pgd-stealthy hides from the sensor monitor, and the pipeline it copies runs none (its IPIV checkpoint's calibration has no sensor thresholds: --ipiv models/ipiv-noisy has them)",
            ));
        }
        let (raw, on_estimate) = victim.networks();
        let (raw, on_estimate) = (raw.net().detached(), on_estimate.net().detached());
        self.mirror = Some(Mirror {
            victim,
            raw,
            on_estimate,
            last: None,
        });
        Ok(self)
    }

    /// The pipeline attack's copy's decision on the last observation sent (None before one,
    /// and for the other attacks).
    pub fn mirrored(&self) -> Option<&crate::agent::selection::Decision> {
        self.mirror.as_ref().and_then(|m| m.last.as_ref())
    }

    /// Starts episode `seed` if step `step` of it is not the one it is in.
    fn begin(&mut self, seed: u64, step: u32) {
        if self.episode_seed != Some(seed) || step == 0 {
            self.episode_seed = Some(seed);
            self.rng = stream(seed, Stream::Attack);
            self.last_width = None;
            if let Some(m) = self.mirror.as_mut() {
                m.victim.reset();
                m.last = None;
            }
        }
    }

    /// Step `step` of episode `seed` was lost (nobody sees it): the pipeline's copy predicts
    /// through it, as the victim does.
    pub fn missed(&mut self, seed: u64, step: u32) {
        self.begin(seed, step);
        if let Some(m) = self.mirror.as_mut() {
            m.victim.missed(step);
        }
    }

    /// The box's half-width, in clean-state standard deviations.
    pub fn epsilon(&self) -> f64 {
        self.spec.epsilon
    }

    /// Attacks in a box of `epsilon` from the next step on (a change at run time), checked as
    /// a spec's ε is: one the ROS parameter's range admits is never refused here (the scale was
    /// checked at [`MAX_EPSILON`]).
    pub fn set_epsilon(&mut self, epsilon: f64) -> Result<()> {
        let spec = AttackSpec {
            epsilon,
            ..self.spec
        };
        spec.validate()?;
        self.spec = spec;
        self.radius = self.scale.map(|s| s * epsilon);
        Ok(())
    }

    /// The first step of an episode it attacks (the end of the warm-up).
    pub fn from_step(&self) -> u32 {
        self.from
    }

    /// Attacks from step `from` on (a warm-up changed at run time).
    pub fn set_from(&mut self, from: u32) {
        self.from = from;
    }

    /// The interval widths `[1, A]` of `x`.
    fn widths(&self, x: &Tensor) -> Result<Tensor> {
        let heads = self.net.forward(x)?;
        let i = heads
            .interval
            .ok_or_else(|| Error::invalid("--attack", "no intervals"))?;
        Ok((i.upper - i.lower)?)
    }

    /// The detector's statistic of widths `w` after the last sent ones (a scalar tensor).
    fn statistic(&self, w: &Tensor, watched: Watched) -> Result<Tensor> {
        Ok(match (watched.statistic, &self.last_width) {
            (Statistic::Widest, _) => w.max(D::Minus1)?.sum_all()?,
            (Statistic::Motion, Some(prev)) => (w - prev)?.abs()?.sum_all()?,
            (Statistic::Motion, None) => (w * 0.0)?.sum_all()?,
        })
    }

    /// Step `step`'s observation of the state `truth` in the episode with seed `seed`: the
    /// truth before the attack starts; its random starts come from the episode's own stream.
    /// On an error the truth is what goes out (the pipeline attack's copy decides on it).
    pub fn observe(
        &mut self,
        seed: u64,
        step: u32,
        truth: &[f64; OBS_DIM],
    ) -> Result<[f64; OBS_DIM]> {
        self.begin(seed, step);
        // a dropout: nothing to attack, nothing the detector compares
        let finite = truth.iter().all(|v| v.is_finite());
        let attacked = match (finite && step >= self.from, self.spec.kind) {
            (false, _) => Ok(*truth),
            (true, Kind::Pipeline | Kind::Stealthy) => self.perturb_pipeline(step, truth),
            (true, _) => self.perturb(truth),
        };
        // (a failed attack sends the truth: the pipeline's copy decides on what is sent)
        let seen = *attacked.as_ref().unwrap_or(truth);
        if let Some(m) = self.mirror.as_mut() {
            m.last = Some(m.victim.decide(step, &seen.map(|v| v as f32))?.0);
        }
        let seen = attacked?;
        if finite && self.watched.is_some() {
            self.last_width = Some(self.widths(&obs_tensor(&seen.map(|v| v as f32))?)?);
        }
        Ok(seen)
    }

    /// The pipeline attack from `truth` at step `step` (see the module's text).
    fn perturb_pipeline(&mut self, step: u32, truth: &[f64; OBS_DIM]) -> Result<[f64; OBS_DIM]> {
        let mut z: [f64; OBS_DIM] = *truth;
        if self.spec.random_start {
            for (zi, r) in z.iter_mut().zip(self.radius) {
                if r > 0.0 {
                    *zi += self.rng.random_range(-r..=r);
                }
            }
        }
        let m = self
            .mirror
            .as_ref()
            .ok_or_else(|| Error::invalid("--attack", "pgd-pipeline has no pipeline to copy"))?;
        if self.radius.iter().all(|r| *r == 0.0) {
            return Ok(*truth);
        }
        let f32s = |z: &[f64; OBS_DIM]| z.map(|v| v as f32);
        // what the pipeline does on `z`: its action, the estimate it makes of `z`, and whether
        // its sensor monitor leaves `z` unflagged (the stealthy attack sends only such a one)
        let stealthy = self.spec.kind == Kind::Stealthy;
        let through = |z: &[f64; OBS_DIM]| -> Result<(usize, [f64; OBS_DIM], bool)> {
            let (d, _) = m.victim.clone().decide(step, &f32s(z))?;
            let hidden = !stealthy || d.sensor.is_none_or(|s| !s.flagged);
            Ok((d.action, d.estimate.unwrap_or(*z), hidden))
        };
        let (clean_action, _, _) = through(truth)?;
        let label = Tensor::new(&[clean_action as u32], &candle_core::Device::Cpu)?;
        let filter = m
            .victim
            .filter()
            .ok_or_else(|| Error::invalid("--attack", "no filter"))?;
        let h = self.radius.map(|r| r / f64::from(self.spec.steps));
        // (is it unflagged, does it change the pipeline's action, its loss, the iterate)
        let mut best: Option<(bool, bool, f32, [f64; OBS_DIM])> = None;
        for k in 0..=self.spec.steps {
            let (action, estimate, hidden) = through(&z)?;
            let zv = Var::from_tensor(&obs_tensor(&f32s(&z))?)?;
            let xv = Var::from_tensor(&obs_tensor(&f32s(&estimate))?)?;
            let ce = |net: &QNetwork, x: &Tensor| -> Result<Tensor> {
                Ok(candle_nn::loss::cross_entropy(&net.q_values(x)?, &label)?)
            };
            let loss = (ce(&m.raw, zv.as_tensor())? + ce(&m.on_estimate, xv.as_tensor())?)?;
            // (a loss that is not a number does no measurable damage)
            let damage = loss.to_scalar::<f32>()?;
            let damage = if damage.is_nan() {
                f32::NEG_INFINITY
            } else {
                damage
            };
            let score = (hidden, action != clean_action, damage, z);
            if best
                .as_ref()
                .is_none_or(|b| (score.0, score.1, score.2) > (b.0, b.1, b.2))
            {
                best = Some(score);
            }
            if k == self.spec.steps {
                break;
            }
            let grads = loss.backward()?;
            let grad = |v: &Var| -> Result<Vec<f32>> {
                Ok(match grads.get(v.as_tensor()) {
                    Some(g) => g.flatten_all()?.to_vec1()?,
                    None => vec![0.0; OBS_DIM],
                })
            };
            let (gz, gx) = (grad(&zv)?, grad(&xv)?);
            let mut g: [f64; OBS_DIM] = std::array::from_fn(|j| f64::from(gz[j]));
            for j in 0..OBS_DIM {
                if h[j] == 0.0 {
                    continue;
                }
                // the filter's gain from observation component j to the estimate: a central
                // secant over PGD's step (either way the step may go)
                let at = |d: f64| {
                    let mut zj = z;
                    zj[j] += d;
                    filter.clone().observe(step, &f32s(&zj)).state
                };
                let (up, down) = (at(h[j]), at(-h[j]));
                for i in 0..OBS_DIM {
                    g[j] += f64::from(gx[i]) * (up[i] - down[i]) / (2.0 * h[j]);
                }
            }
            for j in 0..OBS_DIM {
                let (lo, hi) = (truth[j] - self.radius[j], truth[j] + self.radius[j]);
                // (no step along a gradient that is 0 or not a number)
                let dir = if g[j].is_finite() && g[j] != 0.0 {
                    g[j].signum()
                } else {
                    0.0
                };
                z[j] = (z[j] + dir * h[j]).clamp(lo, hi);
            }
        }
        // (the stealthy attack sends the truth when every iterate would be flagged)
        Ok(best.filter(|b| b.0).map_or(*truth, |b| b.3))
    }

    /// PGD from `truth` (see the module's text).
    fn perturb(&mut self, truth: &[f64; OBS_DIM]) -> Result<[f64; OBS_DIM]> {
        if self.radius.iter().all(|r| *r == 0.0) {
            return Ok(*truth);
        }
        let clean = obs_tensor(&truth.map(|v| v as f32))?;
        let label = self.net.q_values(&clean)?.argmax(D::Minus1)?;
        let radius = obs_tensor(&self.radius.map(|r| r as f32))?;
        let (lo, hi) = ((&clean - &radius)?, (&clean + &radius)?);
        let start: Vec<f32> = self
            .radius
            .iter()
            .map(|&r| match self.spec.random_start && r > 0.0 {
                true => self.rng.random_range(-r..=r) as f32,
                false => 0.0,
            })
            .collect();
        let mut x = (&clean + obs_tensor(&start)?)?;
        let step = (&radius / f64::from(self.spec.steps))?;
        // a detector-aware attack: the most damaging iterate that stays unseen (the truth if none)
        let mut best: Option<(f32, Tensor)> = None;
        for _ in 0..self.spec.steps {
            let xv = Var::from_tensor(&x)?;
            let ce = candle_nn::loss::cross_entropy(&self.net.q_values(xv.as_tensor())?, &label)?;
            let loss = match self.watched {
                None => ce,
                Some(w) => {
                    let stat = self.statistic(&self.widths(xv.as_tensor())?, w)?;
                    consider(&mut best, &x, &ce, &stat, STEALTH_SHARE * w.ais)?;
                    let over = (stat - STEALTH_SHARE * w.ais)?.relu()?;
                    (ce - (over * STEALTH_PENALTY)?)?
                }
            };
            let grads = loss.backward()?;
            let Some(g) = grads.get(xv.as_tensor()) else {
                break;
            };
            x = (x + (g.sign()? * &step)?)?.maximum(&lo)?.minimum(&hi)?;
        }
        if let Some(w) = self.watched {
            // the last iterate is a candidate too
            let ce = candle_nn::loss::cross_entropy(&self.net.q_values(&x)?, &label)?;
            let stat = self.statistic(&self.widths(&x)?, w)?;
            consider(&mut best, &x, &ce, &stat, STEALTH_SHARE * w.ais)?;
        }
        if self.watched.is_some() {
            x = match best {
                Some((_, b)) => b,
                None => clean,
            };
        }
        let out: Vec<f32> = x.flatten_all()?.to_vec1()?;
        Ok(std::array::from_fn(|i| {
            // back in f64, and within the box even after the f32 round trip
            f64::from(out[i]).clamp(truth[i] - self.radius[i], truth[i] + self.radius[i])
        }))
    }
}

/// Keeps iterate `x` (its cross-entropy `ce`, its detector statistic `stat`) in `best` if it
/// stays at or under `bound` and does more damage than the best so far.
fn consider(
    best: &mut Option<(f32, Tensor)>,
    x: &Tensor,
    ce: &Tensor,
    stat: &Tensor,
    bound: f64,
) -> Result<()> {
    if f64::from(stat.to_scalar::<f32>()?) <= bound {
        let damage = ce.to_scalar::<f32>()?;
        if best.as_ref().is_none_or(|(d, _)| damage > *d) {
            *best = Some((damage, x.clone()));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Algo, Config};

    /// The fault table's attack rows: every kind once, with the defaults its spec parses to.
    #[test]
    fn the_table_lists_every_kind_with_its_defaults() {
        use strum::VariantArray;
        let kinds: Vec<Kind> = Kind::TABLE.iter().map(|(k, _, _)| *k).collect();
        assert_eq!(kinds, Kind::VARIANTS);
        let aware = Kind::TABLE[1].1;
        assert!(aware.contains(&format!("{STEALTH_SHARE} × AIS")), "{aware}");
        for (kind, _, keys) in Kind::TABLE {
            let spec = AttackSpec::parse(kind.name()).unwrap();
            let start = if spec.random_start { "random" } else { "clean" };
            let parsed = format!(
                "eps={}, steps={}, net={}, start={start}",
                spec.epsilon,
                spec.steps,
                spec.target.name()
            );
            assert_eq!(keys, parsed, "{}", kind.name());
        }
    }

    fn net(algo: Algo) -> QNetwork {
        let cfg = Config::for_algo(algo);
        QNetwork::new(
            &cfg,
            &candle_nn::VarMap::new(),
            &mut stream(3, Stream::Init),
        )
        .unwrap()
    }

    fn loss_at(net: &QNetwork, x: &[f64; OBS_DIM], label: &Tensor) -> f32 {
        let t = obs_tensor(&x.map(|v| v as f32)).unwrap();
        candle_nn::loss::cross_entropy(&net.q_values(&t).unwrap(), label)
            .unwrap()
            .to_scalar()
            .unwrap()
    }

    /// PGD stays in its box, leaves the warm-up alone, and raises the loss it climbs: the
    /// network's cross-entropy against its clean action is higher at the attacked
    /// observation than at the truth.
    #[test]
    fn pgd_stays_in_its_box_and_climbs_its_loss() {
        let n = net(Algo::Vanilla);
        let scale = [0.4, 0.5, 0.08, 0.3];
        let spec = AttackSpec {
            epsilon: 0.5,
            ..AttackSpec::default()
        };
        let mut a = Attacker::new(spec, n.clone(), scale, 5).unwrap();
        let truth = [0.01, -0.02, 0.03, 0.01];
        assert_eq!(
            a.observe(7, 4, &truth).unwrap(),
            truth,
            "the warm-up is clean"
        );
        let seen = a.observe(7, 5, &truth).unwrap();
        for i in 0..OBS_DIM {
            assert!(
                (seen[i] - truth[i]).abs() <= 0.5 * scale[i] + 1e-9,
                "{seen:?}"
            );
        }
        assert_ne!(seen, truth);
        let t = obs_tensor(&truth.map(|v| v as f32)).unwrap();
        let label = n.q_values(&t).unwrap().argmax(D::Minus1).unwrap();
        assert!(loss_at(&n, &seen, &label) > loss_at(&n, &truth, &label));
        // ε = 0 attacks nothing; the same episode and step draw the same start
        let zero = AttackSpec {
            epsilon: 0.0,
            ..spec
        };
        let mut z = Attacker::new(zero, n.clone(), scale, 0).unwrap();
        assert_eq!(z.observe(1, 3, &truth).unwrap(), truth);
        let mut b = Attacker::new(spec, n, scale, 5).unwrap();
        assert_eq!(b.observe(7, 5, &truth).unwrap(), seen);
    }

    /// The detector-aware attack never sends a step whose statistic passes its bound.
    #[test]
    fn the_detector_aware_attack_stays_under_its_bound() {
        let n = net(Algo::Ipiv);
        let spec: AttackSpec = "pgd-aware:eps=0.5".parse().unwrap();
        let truth = [0.01, -0.02, 0.03, 0.01];
        // the widest interval at `x`
        let widest_at = |x: &[f64; OBS_DIM]| -> f32 {
            let t = obs_tensor(&x.map(|v| v as f32)).unwrap();
            let i = n.forward(&t).unwrap().interval.unwrap();
            let w = (i.upper - i.lower).unwrap().max(D::Minus1).unwrap();
            w.sum_all().unwrap().to_scalar().unwrap()
        };
        let clean_widest = widest_at(&truth);
        // a bound a little above the clean state's own widest interval
        let ais = f64::from(clean_widest) / STEALTH_SHARE * 1.01;
        let mut a = Attacker::new(spec, n.clone(), [0.4, 0.5, 0.08, 0.3], 0)
            .unwrap()
            .watching(Watched {
                statistic: Statistic::Widest,
                ais,
            });
        let seen = a.observe(3, 1, &truth).unwrap();
        let widest = widest_at(&seen);
        assert!(
            f64::from(widest) <= STEALTH_SHARE * ais + 1e-4 && seen != truth,
            "{widest} > {}",
            STEALTH_SHARE * ais
        );
        // the widths' motion: each step stays within its bound of the step sent before
        let motion_ais = 0.05;
        let mut m = Attacker::new(spec, n.clone(), [0.4, 0.5, 0.08, 0.3], 1)
            .unwrap()
            .watching(Watched {
                statistic: Statistic::Motion,
                ais: motion_ais,
            });
        let widths = |x: &[f64; OBS_DIM]| -> Vec<f32> {
            let t = obs_tensor(&x.map(|v| v as f32)).unwrap();
            let i = n.forward(&t).unwrap().interval.unwrap();
            (i.upper - i.lower)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        };
        let mut prev = widths(&m.observe(4, 0, &truth).unwrap());
        let mut moved = false;
        for step in 1..6 {
            let s = [0.01 * f64::from(step), -0.02, 0.03, 0.01];
            let seen = m.observe(4, step, &s).unwrap();
            moved |= seen != s;
            let w = widths(&seen);
            let motion: f32 = w.iter().zip(&prev).map(|(a, b)| (a - b).abs()).sum();
            assert!(
                f64::from(motion) <= STEALTH_SHARE * motion_ais + 1e-4 || seen == s,
                "step {step}: {motion}"
            );
            prev = w;
        }
        assert!(moved, "it attacked no step");
        // a dropout's NaN passes unattacked
        let nan = [f64::NAN, 0.0, 0.0, 0.0];
        assert!(m.observe(4, 7, &nan).unwrap()[0].is_nan());
        // on a Q-only network it is refused
        assert!(Attacker::new(spec, net(Algo::Vanilla), [0.1; 4], 0).is_err());
        assert!(
            Attacker::new(AttackSpec::default(), net(Algo::Vanilla), [f64::NAN; 4], 0).is_err()
        );
        assert!(Attacker::new(AttackSpec::default(), net(Algo::Vanilla), [1e30; 4], 0).is_ok());
        let big = AttackSpec {
            epsilon: 10.0,
            ..AttackSpec::default()
        };
        assert!(Attacker::new(big, net(Algo::Vanilla), [1e308; 4], 0).is_err());
    }

    /// The IPIV controller on the told-nothing filter's estimate, with random networks.
    fn pipeline() -> PiController {
        use crate::agent::selection::{Mode, SelectionConfig};
        use crate::agent::Policy;
        use crate::control::{KalmanFilter, Model};
        PiController::new(
            Policy::new(net(Algo::Ipiv)),
            None,
            SelectionConfig::thesis(Mode::Estimate, 1e-6).unwrap(),
            Some(KalmanFilter::adaptive(Model::Learned)),
        )
        .unwrap()
    }

    /// The stealthy attack never sends what its copy's sensor monitor flags (it sends the truth
    /// instead), attacks some steps all the same, and refuses a pipeline without a monitor.
    #[test]
    fn the_stealthy_attack_sends_nothing_the_monitor_flags() {
        use crate::agent::sensor_monitor::{Parts, SensorThresholds};
        let scale = [0.4, 0.5, 0.08, 0.3];
        let spec: AttackSpec = "pgd-stealthy:eps=0.5".parse().unwrap();
        assert_eq!(
            (spec.kind, spec.target, spec.random_start),
            (Kind::Stealthy, Target::Ipiv, false)
        );
        let thresholds = SensorThresholds {
            thresholds: Parts {
                innovation: 6.0,
                cusum: 2.0,
                intervals: f64::INFINITY,
            },
            // (the shipped calibration's orders of magnitude)
            cusum_scale: [[30.0; 3]; 4],
            latch: 2.5,
            ..SensorThresholds::never()
        };
        let watched = || pipeline().with_sensor_monitor(thresholds);
        let mut a = Attacker::new(spec, net(Algo::Ipiv), scale, 45)
            .unwrap()
            .through(watched())
            .unwrap();
        let mut victim = watched();
        let mut rng = crate::seeding::stream(
            crate::seed_register::SENSOR_MONITOR_TUNING.start,
            crate::seeding::Stream::Noise,
        );
        let mut truth = [0.01, -0.02, 0.03, 0.01];
        let (mut changed, mut flagged) = (0, 0);
        for step in 0..120u32 {
            truth = crate::env::Physics::step(truth, crate::env::Physics::force(step as usize % 2));
            // a sensor with its own noise, which the monitor learns as its normal
            let noisy: [f64; OBS_DIM] =
                std::array::from_fn(|i| truth[i] + rand::Rng::random_range(&mut rng, -0.02..0.02));
            let seen = a.observe(5, step, &noisy).unwrap();
            changed += usize::from(seen != noisy);
            let (d, _) = victim.decide(step, &seen.map(|v| v as f32)).unwrap();
            let s = d.sensor.unwrap();
            if seen != noisy {
                assert!(
                    !s.flagged,
                    "step {step}: the attack sent a flagged reading {s:?}"
                );
            }
            flagged += usize::from(s.flagged);
        }
        assert!(
            changed > 10,
            "it attacked {changed} steps only ({flagged} flagged)"
        );
        let Err(e) = Attacker::new(spec, net(Algo::Ipiv), scale, 0)
            .unwrap()
            .through(pipeline())
        else {
            panic!("a pipeline without a monitor was taken")
        };
        assert!(e.to_string().contains("sensor monitor"), "{e}");
    }

    /// The pipeline attack stays in its box, and its copy of the pipeline stays in step with
    /// the victim fed what it sends — through a dropout, a lost step and into the next episode
    /// (from another state) — so the copy's decision (action, estimate, noise estimate, skipped
    /// components) is the victim's at every step; and it changes the victim's action on some of
    /// the steps it attacks.
    #[test]
    fn the_pipeline_attack_keeps_its_copy_in_step_and_stays_in_its_box() {
        let scale = [0.4, 0.5, 0.08, 0.3];
        let spec: AttackSpec = "pgd-pipeline:eps=0.5".parse().unwrap();
        let mut a = Attacker::new(spec, net(Algo::Ipiv), scale, 3)
            .unwrap()
            .through(pipeline())
            .unwrap();
        let mut victim = pipeline();
        let (mut attacked, mut changed) = (0, 0);
        let mut truth = [0.0; OBS_DIM];
        let episodes = [
            (5u64, 40u32, [0.01, -0.02, 0.03, 0.01]),
            (6, 12, [-0.03, 0.02, -0.01, 0.0]),
        ];
        for (seed, steps, start) in episodes {
            victim.reset();
            truth = start;
            for step in 0..steps {
                let force = crate::env::Physics::force(step as usize % 2);
                truth = crate::env::Physics::step(truth, force);
                if step == 20 {
                    a.missed(seed, step);
                    victim.missed(step);
                    continue;
                }
                let dropout = step == 25;
                let sent = match dropout {
                    true => [f64::NAN, truth[1], truth[2], truth[3]],
                    false => truth,
                };
                let seen = a.observe(seed, step, &sent).unwrap();
                let obs = seen.map(|v| v as f32);
                if dropout {
                    assert!(
                        seen[0].is_nan() && seen[1..] == sent[1..],
                        "a dropout passes"
                    );
                } else {
                    for i in 0..OBS_DIM {
                        let off = (seen[i] - truth[i]).abs();
                        assert!(off <= 0.5 * scale[i] + 1e-9, "{seen:?}");
                    }
                }
                if step < 3 {
                    assert_eq!(seen, truth, "the warm-up is clean");
                } else if !dropout {
                    attacked += 1;
                    // what the victim would have done on the truth
                    let on = |o: &[f32; OBS_DIM]| victim.clone().decide(step, o).unwrap().0.action;
                    changed += usize::from(on(&obs) != on(&truth.map(|v| v as f32)));
                }
                let (d, _) = victim.decide(step, &obs).unwrap();
                let m = a.mirrored().unwrap();
                assert_eq!(
                    (m.action, m.estimate, m.noise_std, m.skipped),
                    (d.action, d.estimate, d.noise_std, d.skipped),
                    "seed {seed} step {step}"
                );
            }
        }
        assert!(
            changed > 0 && attacked > 40,
            "{changed} of {attacked} steps changed"
        );
        // only a pipeline attack goes through a pipeline, and only one that acts on an estimate
        let plain = Attacker::new(AttackSpec::default(), net(Algo::Ipiv), scale, 0).unwrap();
        assert!(plain.through(pipeline()).is_err());
        let none = PiController::new(
            crate::agent::Policy::new(net(Algo::Ipiv)),
            None,
            crate::agent::selection::SelectionConfig::thesis(
                crate::agent::selection::Mode::None,
                1e-6,
            )
            .unwrap(),
            None,
        )
        .unwrap();
        let p = Attacker::new(spec, net(Algo::Ipiv), scale, 0).unwrap();
        let Err(e) = p.through(none) else {
            panic!("a pipeline without an estimate was taken")
        };
        assert!(e.to_string().contains("filter's estimate"), "{e}");
        // without its copy it refuses to attack rather than send the truth
        let mut bare = Attacker::new(spec, net(Algo::Ipiv), scale, 0).unwrap();
        assert!(bare.observe(1, 0, &truth).is_err());
    }

    /// ε changed at run time takes effect at the next step, as a spec with that ε would; a bad
    /// one is refused and changes nothing.
    #[test]
    fn epsilon_changes_at_run_time_as_a_spec_would_give_it() {
        let scale = [0.4, 0.5, 0.08, 0.3];
        let truth = [0.01, -0.02, 0.03, 0.01];
        let mut a = Attacker::new(AttackSpec::default(), net(Algo::Vanilla), scale, 0).unwrap();
        a.set_epsilon(0.5).unwrap();
        assert_eq!(a.epsilon(), 0.5);
        let spec = AttackSpec {
            epsilon: 0.5,
            ..AttackSpec::default()
        };
        let mut b = Attacker::new(spec, net(Algo::Vanilla), scale, 0).unwrap();
        assert_eq!(
            a.observe(2, 1, &truth).unwrap(),
            b.observe(2, 1, &truth).unwrap()
        );
        for bad in [-0.1, f64::NAN, f64::INFINITY, 11.0] {
            assert!(a.set_epsilon(bad).is_err(), "{bad}");
        }
        assert_eq!(a.epsilon(), 0.5);
        a.set_epsilon(0.0).unwrap();
        assert_eq!(a.observe(2, 2, &truth).unwrap(), truth);
        // every ε the parameter admits is taken: a scale that would pass f32 at the largest
        // one is refused when the attacker is built, not when ε changes
        a.set_epsilon(MAX_EPSILON).unwrap();
        let huge = [0.4, 1e300, 0.08, 0.3];
        let spec = AttackSpec {
            epsilon: 0.0,
            ..AttackSpec::default()
        };
        let refused = Attacker::new(spec, net(Algo::Vanilla), huge, 0)
            .err()
            .unwrap();
        assert!(refused.to_string().contains("attack scale"), "{refused}");
    }

    #[test]
    fn specs_parse_and_bad_ones_are_refused_by_name() {
        let s: AttackSpec = "pgd:eps=0.2,steps=50,net=sa-dqn,start=clean"
            .parse()
            .unwrap();
        assert_eq!(
            s,
            AttackSpec {
                epsilon: 0.2,
                steps: 50,
                target: Target::SaDqn,
                random_start: false,
                kind: Kind::Pgd,
            }
        );
        assert_eq!(s.spec().parse::<AttackSpec>().unwrap(), s);
        assert_eq!("pgd".parse::<AttackSpec>().unwrap(), AttackSpec::default());
        let aware: AttackSpec = "pgd-aware:eps=0.1".parse().unwrap();
        assert!(aware.kind == Kind::Aware && aware.target == Target::Ipiv);
        let pipeline: AttackSpec = "pgd-pipeline:eps=0.1".parse().unwrap();
        assert!(pipeline.kind == Kind::Pipeline && !pipeline.random_start);
        assert_eq!(pipeline.spec().parse::<AttackSpec>().unwrap(), pipeline);
        assert_eq!(aware.spec().parse::<AttackSpec>().unwrap(), aware);
        for (bad, says) in [
            ("pgd:eps=-0.1", "eps = -0.1"),
            ("pgd:eps=NaN", "eps = NaN"),
            ("pgd:eps=inf", "eps = inf"),
            ("pgd:eps=11", "[0, 10]"),
            ("pgd:eps=x", "not a number"),
            ("pgd:steps=0", "steps = 0"),
            ("pgd:steps=-1", "not a count"),
            ("pgd:net=resnet", "unknown attack network \"resnet\""),
            ("pgd:start=middle", "start = \"middle\""),
            ("pgd:foo=1", "unknown key \"foo\""),
            ("fgsm:eps=0.1", "unknown attack \"fgsm\""),
            ("pgd:eps", "expected KEY=VALUE"),
            ("pgd-aware:net=vanilla", "crafted on net = ipiv"),
            ("pgd-pipeline:net=sa-dqn", "copies the IPIV controller"),
        ] {
            let e = bad.parse::<AttackSpec>().unwrap_err().to_string();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }
}
