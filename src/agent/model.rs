//! The Q-networks in candle: an MLP backbone with either a plain Q head or the IPIV
//! prediction-interval head (U, L, v per action), with seeded weight initialisation.

use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::{Linear, Module, VarMap};
use rand::Rng;

use crate::config::{Algo, Config};
use crate::env::{N_ACTIONS, OBS_DIM};
use crate::error::Result;

/// What the network's last layer means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeadKind {
    /// One Q-value per action: output `[B, A]`.
    Q,
    /// PIVEN-style: output `[B, 3A]` laid out `[U_1..U_A, L_1..L_A, v-logit_1..v-logit_A]`.
    Interval,
}

impl HeadKind {
    /// The head the agent `algo` uses.
    pub fn for_algo(algo: Algo) -> Self {
        match algo {
            Algo::Ipiv => Self::Interval,
            Algo::Vanilla | Algo::SaDqn => Self::Q,
        }
    }

    fn width(self) -> usize {
        match self {
            Self::Q => N_ACTIONS,
            Self::Interval => 3 * N_ACTIONS,
        }
    }
}

/// The network's outputs for a batch; every tensor is `[B, A]`.
#[derive(Debug, Clone)]
pub struct Heads {
    /// Q-values (for the interval head: v·U + (1 − v)·L).
    pub q: Tensor,
    /// U, L and v, present for the interval head only.
    pub interval: Option<Interval>,
}

/// The prediction-interval part of [`Heads`]; every tensor is `[B, A]`.
#[derive(Debug, Clone)]
pub struct Interval {
    pub upper: Tensor,
    pub lower: Tensor,
    /// The weight v ∈ (0, 1) after the sigmoid.
    pub v: Tensor,
}

/// An MLP `4 → hidden… (ReLU) → head`.
#[derive(Debug, Clone)]
pub struct QNetwork {
    layers: Vec<Linear>,
    head: Linear,
    kind: HeadKind,
}

/// One variable to create: its name, shape and uniform bound (or fixed bias values).
struct VarSpec {
    name: String,
    shape: Vec<usize>,
    init: Init,
}

enum Init {
    Uniform(f64),
    /// Explicit values (the PI head's [U0…, L0…, 0…] bias); draws nothing.
    Fixed(Vec<f64>),
}

impl QNetwork {
    /// Creates the variables in `vars` (named `l{i}.weight`, `l{i}.bias`, `head.weight`,
    /// `head.bias`), initialised from `rng` in sorted-name order, and builds the network.
    pub fn new(cfg: &Config, vars: &VarMap, rng: &mut impl Rng) -> Result<Self> {
        let kind = HeadKind::for_algo(cfg.algo);
        let mut specs = Vec::new();
        let mut fan_in = OBS_DIM;
        for (i, &width) in cfg.net.hidden.iter().enumerate() {
            let bound = 1.0 / (fan_in as f64).sqrt();
            specs.push(VarSpec::uniform(
                format!("l{i}.weight"),
                vec![width, fan_in],
                bound,
            ));
            specs.push(VarSpec::uniform(format!("l{i}.bias"), vec![width], bound));
            fan_in = width;
        }
        let bound = 1.0 / (fan_in as f64).sqrt();
        match kind {
            HeadKind::Q => {
                specs.push(VarSpec::uniform(
                    "head.weight".into(),
                    vec![N_ACTIONS, fan_in],
                    bound,
                ));
                specs.push(VarSpec::uniform("head.bias".into(), vec![N_ACTIONS], bound));
            }
            HeadKind::Interval => {
                // PIVEN: small random weights, bias [U0…, L0…] so intervals start wide and
                // ordered; the v logits start at 0 (v = 0.5).
                let a = N_ACTIONS;
                let mut bias = vec![cfg.ipiv.u0; a];
                bias.extend(vec![cfg.ipiv.l0; a]);
                bias.extend(vec![0.0; a]);
                specs.push(VarSpec::uniform(
                    "head.weight".into(),
                    vec![3 * a, fan_in],
                    0.1 * bound,
                ));
                specs.push(VarSpec {
                    name: "head.bias".into(),
                    shape: vec![3 * a],
                    init: Init::Fixed(bias),
                });
            }
        }
        specs.sort_by(|a, b| a.name.cmp(&b.name));
        let mut data = vars.data().lock().unwrap_or_else(|p| p.into_inner());
        for spec in &specs {
            let n: usize = spec.shape.iter().product();
            let values: Vec<f32> = match &spec.init {
                Init::Uniform(b) => (0..n).map(|_| rng.random_range(-b..=*b) as f32).collect(),
                Init::Fixed(values) => values.iter().map(|&v| v as f32).collect(),
            };
            let t = Tensor::from_vec(values, spec.shape.as_slice(), &Device::Cpu)?;
            data.insert(spec.name.clone(), Var::from_tensor(&t)?);
        }
        let get = |name: &str| -> Result<Tensor> {
            Ok(data
                .get(name)
                .map(|v| v.as_tensor().clone())
                .ok_or_else(|| candle_core::Error::Msg(format!("variable {name} missing")))?)
        };
        let layers = (0..cfg.net.hidden.len())
            .map(|i| {
                Ok(Linear::new(
                    get(&format!("l{i}.weight"))?,
                    Some(get(&format!("l{i}.bias"))?),
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let head = Linear::new(get("head.weight")?, Some(get("head.bias")?));
        debug_assert_eq!(head.weight().dims()[0], kind.width());
        Ok(Self { layers, head, kind })
    }

    /// The head this network carries.
    pub fn kind(&self) -> HeadKind {
        self.kind
    }

    /// The raw last-layer output for `obs` `[B, 4]`: `[B, A]` or `[B, 3A]`.
    pub fn forward_raw(&self, obs: &Tensor) -> Result<Tensor> {
        let mut x = obs.clone();
        for layer in &self.layers {
            x = layer.forward(&x)?.relu()?;
        }
        Ok(self.head.forward(&x)?)
    }

    /// Q-values and, for the interval head, U, L and v.
    pub fn forward(&self, obs: &Tensor) -> Result<Heads> {
        let out = self.forward_raw(obs)?;
        Self::split(self.kind, &out)
    }

    /// Interprets a raw output `[B, width]` of a head of `kind`.
    pub fn split(kind: HeadKind, out: &Tensor) -> Result<Heads> {
        match kind {
            HeadKind::Q => Ok(Heads {
                q: out.clone(),
                interval: None,
            }),
            HeadKind::Interval => {
                let a = N_ACTIONS;
                let upper = out.narrow(D::Minus1, 0, a)?;
                let lower = out.narrow(D::Minus1, a, a)?;
                let v = candle_nn::ops::sigmoid(&out.narrow(D::Minus1, 2 * a, a)?)?;
                // Q = v·U + (1 − v)·L = L + v·(U − L)
                let q = (&lower + (&v * (&upper - &lower)?)?)?;
                Ok(Heads {
                    q,
                    interval: Some(Interval { upper, lower, v }),
                })
            }
        }
    }

    /// Q-values only, `[B, A]`.
    pub fn q_values(&self, obs: &Tensor) -> Result<Tensor> {
        Ok(self.forward(obs)?.q)
    }

    /// The same network with its weights detached from their variables: a gradient through
    /// it reaches its input only (what an attack needs), not every weight.
    pub fn detached(&self) -> Self {
        let detach = |l: &Linear| Linear::new(l.weight().detach(), l.bias().map(Tensor::detach));
        Self {
            layers: self.layers.iter().map(detach).collect(),
            head: detach(&self.head),
            kind: self.kind,
        }
    }
}

impl VarSpec {
    fn uniform(name: String, shape: Vec<usize>, bound: f64) -> Self {
        Self {
            name,
            shape,
            init: Init::Uniform(bound),
        }
    }
}

/// A batch of observations as a `[B, 4]` f32 tensor.
pub fn obs_tensor(obs: &[f32]) -> Result<Tensor> {
    let b = obs.len() / OBS_DIM;
    Ok(Tensor::from_slice(obs, (b, OBS_DIM), &Device::Cpu)?)
}

/// Copies every variable of `from` into the same-named variable of `to` (hard target update).
pub fn copy_vars(from: &VarMap, to: &VarMap) -> Result<()> {
    let src = from.data().lock().unwrap_or_else(|p| p.into_inner());
    let dst = to.data().lock().unwrap_or_else(|p| p.into_inner());
    for (name, var) in src.iter() {
        if let Some(target) = dst.get(name) {
            target.set(&var.as_tensor().copy()?)?;
        }
    }
    Ok(())
}

/// The variables of `vars` in name order. A VarMap is a HashMap, so `all_vars()` comes in a
/// different order in every process, and anything summed across variables (the gradient norm)
/// would differ in its last bits from run to run.
pub fn sorted_vars(vars: &VarMap) -> Vec<Var> {
    let data = vars.data().lock().unwrap_or_else(|p| p.into_inner());
    let mut named: Vec<(&String, &Var)> = data.iter().collect();
    named.sort_by(|a, b| a.0.cmp(b.0));
    named.into_iter().map(|(_, v)| v.clone()).collect()
}

/// The dtype every network uses.
pub const DTYPE: DType = DType::F32;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seeding::{stream, Stream};

    fn net(algo: Algo, seed: u64) -> (QNetwork, VarMap) {
        let cfg = Config::for_algo(algo);
        let vars = VarMap::new();
        let n = QNetwork::new(&cfg, &vars, &mut stream(seed, Stream::Init)).unwrap();
        (n, vars)
    }

    #[test]
    fn same_seed_gives_the_same_weights() {
        let x = obs_tensor(&[0.01, -0.02, 0.03, 0.04]).unwrap();
        let a = net(Algo::Vanilla, 1)
            .0
            .q_values(&x)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        let b = net(Algo::Vanilla, 1)
            .0
            .q_values(&x)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        let c = net(Algo::Vanilla, 2)
            .0
            .q_values(&x)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn interval_head_starts_near_u0_l0_and_q_is_the_v_blend() {
        let (n, _) = net(Algo::Ipiv, 0);
        let x = obs_tensor(&[0.0, 0.1, 0.0, -0.1, 0.02, 0.0, 0.01, 0.0]).unwrap();
        let h = n.forward(&x).unwrap();
        let iv = h.interval.unwrap();
        let (u, l, v, q) = (
            iv.upper.to_vec2::<f32>().unwrap(),
            iv.lower.to_vec2::<f32>().unwrap(),
            iv.v.to_vec2::<f32>().unwrap(),
            h.q.to_vec2::<f32>().unwrap(),
        );
        for b in 0..2 {
            for a in 0..N_ACTIONS {
                assert!((u[b][a] - 80.0).abs() < 1.0 && (l[b][a] - 30.0).abs() < 1.0);
                let want = v[b][a] * u[b][a] + (1.0 - v[b][a]) * l[b][a];
                assert!((q[b][a] - want).abs() < 1e-4);
            }
        }
    }
}
