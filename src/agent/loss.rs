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
//! Which rows enter PICP_a and MPIW_a is a config choice ([`PiRows`]): all B rows of column a,
//! as in the authors' code (where the targets of the actions not taken equal the detached
//! prediction, and N = B), or only the rows that took a (N = their count). The second is the
//! default: with all rows, a row's own prediction sits inside its interval as a target, and once
//! v saturates that target sits on a bound, which the coverage term then pushes outward step
//! after step — Q drifted to ~2 500 (a return bound of 100) in the runs measured here.

use candle_core::{Tensor, D};

use crate::config::{IpivConfig, PiRows};
use crate::error::Result;

/// Per-action intermediate values of one IPIV loss evaluation, each `[A]` (read lazily: the
/// training loop only reads them when it logs).
#[derive(Debug, Clone)]
pub struct IpivLossStats {
    picp_soft: Tensor,
    picp_hard: Tensor,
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
        Ok(self.picp_hard.to_vec1()?)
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
    // Which rows of column a enter PICP_a and MPIW_a: all B (authors) or those that took a.
    let rows = match p.pi_rows {
        PiRows::All => mask.ones_like()?,
        PiRows::Taken => mask.clone(),
    };
    let n = rows.sum(0)?; // [A]
    let n_safe = n.clamp(1f32, f32::MAX)?;
    let s = p.soften;
    let soft_upper = stable_sigmoid(&((upper - y)? * s)?)?;
    let soft_lower = stable_sigmoid(&((y - lower)? * s)?)?;
    let picp = ((soft_upper * soft_lower)? * &rows)?.sum(0)?.div(&n_safe)?; // [A]
    let inside = (y.gt(lower)?.to_dtype(y.dtype())? * y.lt(upper)?.to_dtype(y.dtype())?)?;
    let k_hard = (inside * &rows)?;
    let width = (upper - lower)?.abs()?;
    let mpiw = ((width * &k_hard)?.sum(0)? / (k_hard.sum(0)? + 0.001)?)?; // [A]
    let shortfall = ((1.0 - p.alpha) - &picp)?.relu()?;
    let pi = (&mpiw + (shortfall.sqr()? * (n.sqrt()? * p.lambda)?)?)?; // [A]
    let taken = mask.sum(0)?; // [A]: rows per action
    let pi_term = ((&pi * &taken)?.sum_all()? * p.beta)?;
    let mse_term = ((y - q)?.sqr()? * mask)?.sum_all()? * (1.0 - p.beta);
    let loss = ((pi_term + mse_term?)? / ((a * b) as f64))?;
    let stats = IpivLossStats {
        picp_soft: picp,
        picp_hard: k_hard.sum(0)?.div(&n_safe)?,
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
        let p = IpivConfig {
            pi_rows: PiRows::All,
            soften: 160.0,
            ..IpivConfig::default()
        };
        let (u, l) = (t(&[11.0, 11.0], 1, 2), t(&[9.0, 9.0], 1, 2));
        let q = t(&[10.0, 10.0], 1, 2);
        let mask = t(&[1.0, 0.0], 1, 2);
        let (loss, st) = ipiv_loss(&u, &l, &q, &q, &mask, &p).unwrap();
        assert_eq!(st.picp_hard().unwrap(), vec![1.0, 1.0]);
        // one taken row: β·MPIW / (A·B) = 0.9·2/2 (MPIW slightly under 2 because of the +0.001)
        let want = 0.9 * 2.0 / 1.001 / 2.0;
        assert!((loss.to_scalar::<f32>().unwrap() - want as f32).abs() < 1e-5);
    }

    fn random(b: usize, seed: u64) -> Vec<f32> {
        use rand::{Rng, SeedableRng};
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..b * 2).map(|_| r.random_range(0.0..100.0f32)).collect()
    }

    /// A 16-row batch where rows 0, 3, 6, … took action 1 and the others action 0; column 1 of
    /// the rows that took action 0 (not-taken entries) comes from `noise_seed`.
    fn case(rows: PiRows, noise_seed: u64) -> f32 {
        let b = 16;
        let (mut u, mut l, mut y) = (random(b, 1), random(b, 2), random(b, 3));
        let mut m = vec![0f32; b * 2];
        for i in 0..b {
            let act = usize::from(i % 3 == 0);
            m[2 * i + act] = 1.0;
            if act == 0 {
                let c = random(1, noise_seed + i as u64);
                (u[2 * i + 1], l[2 * i + 1], y[2 * i + 1]) = (c[0] + 5.0, c[0] - 5.0, c[1]);
            }
            for j in 0..2 {
                if u[2 * i + j] < l[2 * i + j] {
                    std::mem::swap(&mut u[2 * i + j], &mut l[2 * i + j]);
                }
            }
        }
        let (u, l, y, m) = (t(&u, b, 2), t(&l, b, 2), t(&y, b, 2), t(&m, b, 2));
        let q = ((&u + &l).unwrap() * 0.5).unwrap();
        let p = IpivConfig {
            pi_rows: rows,
            ..IpivConfig::default()
        };
        ipiv_loss(&u, &l, &q, &y, &m, &p)
            .unwrap()
            .0
            .to_scalar()
            .unwrap()
    }

    #[test]
    fn taken_rows_mode_ignores_entries_of_actions_not_taken() {
        assert_eq!(case(PiRows::Taken, 10), case(PiRows::Taken, 99));
        assert_ne!(case(PiRows::All, 10), case(PiRows::All, 99));
    }
}
