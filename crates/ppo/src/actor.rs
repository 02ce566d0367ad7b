//! The Gaussian actor: an MLP mean and a learnable state-independent log-std.

use candle_core::{Device, Tensor, Var, D};
use rand_chacha::ChaCha8Rng;

use crate::config::NetConfig;
use crate::error::Result;
use crate::mlp::Mlp;

use resdock_env::LN_2PI;

/// `π(u | x) = N(u; μ(x), diag(exp(2·log_std)))` with `μ` an MLP of the actor input `x`
/// (the normalised observation, plus the base action in the residual modes).
///
/// Checkpoint keys: `actor.{i}.weight`, `actor.{i}.bias`, `actor.log_std`.
#[derive(Debug, Clone)]
pub struct GaussianActor {
    mlp: Mlp,
    log_std: Var,
    action_dim: usize,
    in_dim: usize,
}

impl GaussianActor {
    /// A new actor `in_dim → action_dim`, weights from `rng`, `log_std = log_std_init`.
    pub fn new(
        cfg: &NetConfig,
        in_dim: usize,
        action_dim: usize,
        log_std_init: f32,
        rng: &mut ChaCha8Rng,
        dev: &Device,
    ) -> Result<Self> {
        let mlp = Mlp::new(cfg, in_dim, action_dim, "actor", rng, dev)?;
        let log_std = Var::from_tensor(&Tensor::full(log_std_init, action_dim, dev)?)?;
        Ok(Self {
            mlp,
            log_std,
            action_dim,
            in_dim,
        })
    }

    /// The input dimension.
    pub fn in_dim(&self) -> usize {
        self.in_dim
    }

    /// The action dimension `D_a`.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// The mean `μ(x)`, `[B, in] → [B, D_a]`.
    pub fn mean(&self, x: &Tensor) -> Result<Tensor> {
        self.mlp.forward(x)
    }

    /// The log standard deviation, `[D_a]`.
    pub fn log_std(&self) -> &Tensor {
        self.log_std.as_tensor()
    }

    /// `log π(u | μ)` per row: `−½ Σ ((u−μ)/σ)² − Σ log σ − ½ D ln 2π`, `[B, D_a] → [B]`.
    pub fn log_prob(&self, mean: &Tensor, u: &Tensor) -> Result<Tensor> {
        let ls = self.log_std.as_tensor();
        let z = u.sub(mean)?.broadcast_div(&ls.exp()?)?;
        let quad = (z.sqr()?.sum(D::Minus1)? * -0.5)?;
        let norm = ls
            .sum_all()?
            .affine(1.0, 0.5 * self.action_dim as f64 * LN_2PI)?;
        Ok(quad.broadcast_sub(&norm)?)
    }

    /// The entropy of the (state-independent) Gaussian: `Σ log σ + ½ D (1 + ln 2π)`, a scalar.
    pub fn entropy(&self) -> Result<Tensor> {
        Ok(self
            .log_std
            .as_tensor()
            .sum_all()?
            .affine(1.0, 0.5 * self.action_dim as f64 * (1.0 + LN_2PI))?)
    }

    /// A flat copy of the mean MLP's parameters (layer order of [`named_vars`](Self::named_vars)).
    pub(crate) fn dense_mean(&self) -> Result<crate::fused::DenseMlp> {
        self.mlp.to_dense()
    }

    /// `(checkpoint key, variable)` for every parameter.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let mut v = self.mlp.named_vars();
        v.push(("actor.log_std".into(), self.log_std.clone()));
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Law: the log-density integrates the closed form of a 1-D normal, and the entropy equals
    /// `−E[log π]` (checked by Monte-Carlo-free closed forms at known points).
    #[test]
    fn log_prob_and_entropy_match_closed_forms() {
        let dev = Device::Cpu;
        let cfg = NetConfig {
            hidden: vec![4],
            ..NetConfig::default()
        };
        let a =
            GaussianActor::new(&cfg, 2, 2, -1.0, &mut ChaCha8Rng::seed_from_u64(0), &dev).unwrap();
        let mean = Tensor::new(&[[0.5f32, -0.5]], &dev).unwrap();
        let u = Tensor::new(&[[0.5f32 + 0.3, -0.5]], &dev).unwrap();
        let lp: Vec<f32> = a.log_prob(&mean, &u).unwrap().to_vec1().unwrap();
        let s = (-1.0f64).exp();
        let want = -0.5 * (0.3 / s).powi(2) - 2.0 * s.ln() - LN_2PI;
        assert!((lp[0] as f64 - want).abs() < 1e-5, "{lp:?} vs {want}");
        let h: f32 = a.entropy().unwrap().to_scalar().unwrap();
        let want_h = 2.0 * (0.5 * (1.0 + LN_2PI) + s.ln());
        assert!((h as f64 - want_h).abs() < 1e-5);
    }
}
