//! The critic: a separate MLP value function `V(ô_t)`.

use candle_core::{Device, Tensor, Var, D};
use rand_chacha::ChaCha8Rng;

use crate::config::NetConfig;
use crate::error::Result;
use crate::mlp::Mlp;

/// `V(ô)`: an MLP of the normalised observation (eq. (4) writes `V_θ(o_t)`; the base action is
/// not an input, so truncated episodes can be bootstrapped from `V(final_obs)` alone).
///
/// Checkpoint keys: `critic.{i}.weight`, `critic.{i}.bias`.
#[derive(Debug, Clone)]
pub struct Critic {
    mlp: Mlp,
}

impl Critic {
    /// A new critic `obs_dim → 1`, weights from `rng`.
    pub fn new(
        cfg: &NetConfig,
        obs_dim: usize,
        rng: &mut ChaCha8Rng,
        dev: &Device,
    ) -> Result<Self> {
        Ok(Self {
            mlp: Mlp::new(cfg, obs_dim, 1, "critic", rng, dev)?,
        })
    }

    /// Values `[B, D_o] → [B]`.
    pub fn value(&self, obs: &Tensor) -> Result<Tensor> {
        Ok(self.mlp.forward(obs)?.squeeze(D::Minus1)?)
    }

    /// A flat copy of the MLP's parameters (layer order of `named_vars`).
    pub(crate) fn dense(&self) -> Result<crate::fused::DenseMlp> {
        self.mlp.to_dense()
    }

    /// `(checkpoint key, variable)` for every parameter.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        self.mlp.named_vars()
    }
}
