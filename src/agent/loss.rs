//! Training losses: the IPIV-DQN loss (thesis Eq. 4.4–4.8 in PIVEN's form) and the TD losses.
//!
//! The IPIV loss mirrors amirloe/IPIV-DQN `src/losses.py::ipiv_dqn_loss`, pinned by
//! `tests/fixtures/ipiv_loss_reference.json`. Per action a over the batch of B rows:
//!
//! - soft coverage `PICP_a = mean_b σ(s·(U−y))·σ(s·(y−L))`;
//! - captured width `MPIW_a = Σ_b |U−L|·[L<y<U] / (Σ_b [L<y<U] + 0.001)` (hard k, no gradient
//!   through the indicator);
//! - `PI_a = MPIW_a + λ·√B·max(0, 1−α−PICP_a)²`;
//! - total `L = (1/(A·B)) Σ_a Σ_b m_ba·[β·PI_a + (1−β)·(y_ba − Q_ba)²]`, where m_ba = 1 only
//!   for the action row b took (Keras's mean over the concatenated A·B per-sample losses).
//!
//! PICP and MPIW run over all B rows of a column, as in the authors' code, where the targets of
//! the actions not taken equal the (detached) prediction.

use candle_core::{Tensor, D};

use crate::config::IpivConfig;
use crate::error::Result;

/// Per-action intermediate values of one IPIV loss evaluation, each `[A]` (read lazily: the
/// training loop only reads them when it logs).
#[derive(Debug, Clone)]
pub struct IpivLossStats {
    picp_soft: Tensor,
    k_hard: Tensor,
    mpiw_capt: Tensor,
    pi_loss: Tensor,
}

impl IpivLossStats {
    /// Soft coverage per action.
    pub fn picp_soft(&self) -> Result<Vec<f32>> {
        Ok(self.picp_soft.to_vec1()?)
    }
    /// Hard coverage per action.
    pub fn picp_hard(&self) -> Result<Vec<f32>> {
        Ok(self.k_hard.mean(0)?.to_vec1()?)
    }
    /// Mean captured width per action.
    pub fn mpiw_capt(&self) -> Result<Vec<f32>> {
        Ok(self.mpiw_capt.to_vec1()?)
    }
    /// PI loss per action.
    pub fn pi_loss(&self) -> Result<Vec<f32>> {
        Ok(self.pi_loss.to_vec1()?)
    }
}

/// The IPIV loss of `upper`, `lower`, `q` (all `[B, A]`) against targets `y` `[B, A]` with the
/// taken-action mask `mask` `[B, A]` (1 where row b took action a). Returns the scalar loss.
pub fn ipiv_loss(
    upper: &Tensor,
    lower: &Tensor,
    q: &Tensor,
    y: &Tensor,
    mask: &Tensor,
    p: &IpivConfig,
) -> Result<(Tensor, IpivLossStats)> {
    let (b, a) = upper.dims2()?;
    let s = p.soften;
    let soft_upper = stable_sigmoid(&((upper - y)? * s)?)?;
    let soft_lower = stable_sigmoid(&((y - lower)? * s)?)?;
    let picp = (soft_upper * soft_lower)?.mean(0)?; // [A]
    let k_hard = (y.gt(lower)?.to_dtype(y.dtype())? * y.lt(upper)?.to_dtype(y.dtype())?)?;
    let width = (upper - lower)?.abs()?;
    let mpiw = ((width * &k_hard)?.sum(0)? / (k_hard.sum(0)? + 0.001)?)?; // [A]
    let shortfall = ((1.0 - p.alpha) - &picp)?.relu()?;
    let pi = (&mpiw + (shortfall.sqr()? * (p.lambda * (b as f64).sqrt()))?)?; // [A]
    let taken = mask.sum(0)?; // [A]: rows per action
    let pi_term = ((&pi * &taken)?.sum_all()? * p.beta)?;
    let mse_term = ((y - q)?.sqr()? * mask)?.sum_all()? * (1.0 - p.beta);
    let loss = ((pi_term + mse_term?)? / ((a * b) as f64))?;
    let stats = IpivLossStats {
        picp_soft: picp,
        k_hard,
        mpiw_capt: mpiw,
        pi_loss: pi,
    };
    Ok((loss, stats))
}

/// σ(x) that neither overflows nor loses its gradient for |x| ≫ 1: σ(x) = ½·(1 + tanh(x/2)).
pub fn stable_sigmoid(x: &Tensor) -> Result<Tensor> {
    Ok((((x * 0.5)?.tanh()? + 1.0)? * 0.5)?)
}

/// Mean squared error over the elements of `pred` and `target`.
pub fn mse(pred: &Tensor, target: &Tensor) -> Result<Tensor> {
    Ok((pred - target)?.sqr()?.mean_all()?)
}

/// Mean Huber (smooth L1, δ = 1) loss: ½d² for |d| ≤ 1, |d| − ½ beyond.
pub fn huber(pred: &Tensor, target: &Tensor) -> Result<Tensor> {
    let d = (pred - target)?.abs()?;
    let m = d.clamp(0f32, 1f32)?;
    Ok(((m.sqr()? * 0.5)? + (d - m)?)?.mean_all()?)
}

/// Picks `values[b, actions[b]]` from `[B, A]` values with a `[B]` u32 action tensor: `[B]`.
pub fn gather_actions(values: &Tensor, actions: &Tensor) -> Result<Tensor> {
    Ok(values
        .gather(&actions.unsqueeze(D::Minus1)?, D::Minus1)?
        .squeeze(D::Minus1)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn t(v: &[f32], b: usize, a: usize) -> Tensor {
        Tensor::from_slice(v, (b, a), &Device::Cpu).unwrap()
    }

    #[test]
    fn huber_is_quadratic_inside_and_linear_outside() {
        let p = Tensor::new(&[0.5f32, 3.0], &Device::Cpu).unwrap();
        let z = Tensor::new(&[0.0f32, 0.0], &Device::Cpu).unwrap();
        let l = huber(&p, &z).unwrap().to_scalar::<f32>().unwrap();
        assert!((l - (0.125 + 2.5) / 2.0).abs() < 1e-6);
    }

    #[test]
    fn stable_sigmoid_saturates_without_nan_and_keeps_a_gradient() {
        let x = candle_core::Var::new(&[-1e4f32, 0.0, 1e4], &Device::Cpu).unwrap();
        let s = stable_sigmoid(x.as_tensor()).unwrap();
        assert_eq!(s.to_vec1::<f32>().unwrap(), vec![0.0, 0.5, 1.0]);
        let g = s.sum_all().unwrap().backward().unwrap();
        let g = g.get(&x).unwrap().to_vec1::<f32>().unwrap();
        assert!(g.iter().all(|v| v.is_finite()) && (g[1] - 0.25).abs() < 1e-6);
    }

    #[test]
    fn a_perfect_narrow_interval_costs_only_its_width() {
        let p = IpivConfig::default();
        let (u, l) = (t(&[11.0, 11.0], 1, 2), t(&[9.0, 9.0], 1, 2));
        let q = t(&[10.0, 10.0], 1, 2);
        let mask = t(&[1.0, 0.0], 1, 2);
        let (loss, st) = ipiv_loss(&u, &l, &q, &q, &mask, &p).unwrap();
        assert_eq!(st.picp_hard().unwrap(), vec![1.0, 1.0]);
        // one taken row: β·MPIW / (A·B) = 0.9·2/2 (MPIW slightly under 2 because of the +0.001)
        let want = 0.9 * 2.0 / 1.001 / 2.0;
        assert!((loss.to_scalar::<f32>().unwrap() - want as f32).abs() < 1e-5);
    }
}
