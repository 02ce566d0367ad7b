//! The architecture of the conditional U-Net ([`UnetConfig`]) and the constants of its layers,
//! shared by the dense engine (`dense.rs`, `dense_grad.rs`) and the candle oracle (`unet.rs`,
//! `layers.rs`).

use serde::{Deserialize, Serialize};

use crate::error::{DiffusionError, Result};

/// GroupNorm's variance ε (PyTorch's default).
pub(crate) const GN_EPS: f64 = 1e-5;

/// Architecture of the conditional U-Net.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct UnetConfig {
    /// `D_a`: channels of the denoised signal (the action dimension).
    pub input_dim: usize,
    /// Dimension of the global conditioning vector (`T_o·D_o` for the policy).
    pub global_cond_dim: usize,
    /// Channel widths per resolution level, e.g. `[64, 128, 256]` (Chi et al.: `[256, 512, 1024]`).
    pub down_dims: Vec<usize>,
    /// Convolution kernel size (odd).
    pub kernel_size: usize,
    /// GroupNorm groups (every width must be divisible by it).
    pub n_groups: usize,
    /// Size of the diffusion-step embedding (even, ≥ 4).
    pub diffusion_step_embed_dim: usize,
}

impl Default for UnetConfig {
    fn default() -> Self {
        Self {
            input_dim: 6,
            global_cond_dim: 40,
            down_dims: crate::DEFAULT_DOWN_DIMS.to_vec(),
            kernel_size: 5,
            n_groups: 8,
            diffusion_step_embed_dim: 64,
        }
    }
}

impl UnetConfig {
    /// Checks every field and their consistency.
    pub fn validate(&self) -> Result<()> {
        let bad = |key, reason: String| Err(DiffusionError::InvalidConfig { key, reason });
        if self.input_dim == 0 {
            return bad("unet.input_dim", "must be positive".into());
        }
        if self.down_dims.is_empty() {
            return bad("unet.down_dims", "needs at least one level".into());
        }
        // The horizon must be a multiple of 2^(levels − 1), which must fit in `usize`.
        if self.down_dims.len() > usize::BITS as usize {
            return bad(
                "unet.down_dims",
                format!(
                    "at most {} levels, got {}",
                    usize::BITS,
                    self.down_dims.len()
                ),
            );
        }
        if self.n_groups == 0 {
            return bad("unet.n_groups", "must be positive".into());
        }
        if let Some(w) = self
            .down_dims
            .iter()
            .find(|&&w| w == 0 || w % self.n_groups != 0)
        {
            return bad(
                "unet.down_dims",
                format!(
                    "width {w} is not a positive multiple of n_groups = {}",
                    self.n_groups
                ),
            );
        }
        if self.kernel_size.is_multiple_of(2) {
            return bad(
                "unet.kernel_size",
                format!("must be odd, got {}", self.kernel_size),
            );
        }
        if self.diffusion_step_embed_dim < 4 || !self.diffusion_step_embed_dim.is_multiple_of(2) {
            return bad(
                "unet.diffusion_step_embed_dim",
                format!(
                    "must be even and ≥ 4, got {}",
                    self.diffusion_step_embed_dim
                ),
            );
        }
        Ok(())
    }

    /// The factor the horizon must be divisible by: `2^(levels − 1)`.
    pub fn horizon_multiple(&self) -> usize {
        1 << (self.down_dims.len() - 1)
    }

    /// Multiply-accumulates ×2 (FLOPs) of one forward pass for one sample of horizon `t`
    /// (convolutions, FiLM and MLP layers; norms and activations excluded).
    pub fn flops_per_sample(&self, t: usize) -> u64 {
        let k = self.kernel_size as u64;
        let cond = (self.diffusion_step_embed_dim + self.global_cond_dim) as u64;
        let mut f = 0u64;
        let res = |a: usize, b: usize, t: usize| -> u64 {
            let (a, b, t) = (a as u64, b as u64, t as u64);
            let mut x = t * k * a * b + t * k * b * b + cond * 2 * b;
            if a != b {
                x += t * a * b;
            }
            x
        };
        let d = self.diffusion_step_embed_dim as u64;
        f += d * 4 * d * 2;
        let mut tt = t;
        let mut dims = vec![self.input_dim];
        dims.extend(&self.down_dims);
        let levels = self.down_dims.len();
        for i in 0..levels {
            f += res(dims[i], dims[i + 1], tt) + res(dims[i + 1], dims[i + 1], tt);
            if i + 1 < levels {
                f += (tt as u64 / 2) * 3 * (dims[i + 1] as u64).pow(2);
                tt /= 2;
            }
        }
        let mid = *self.down_dims.last().unwrap_or(&0);
        f += 2 * res(mid, mid, tt);
        for i in (1..levels).rev() {
            let (din, dout) = (self.down_dims[i - 1], self.down_dims[i]);
            f += res(2 * dout, din, tt) + res(din, din, tt);
            tt *= 2;
            f += tt as u64 * k * (din as u64).pow(2);
        }
        let w0 = self.down_dims[0] as u64;
        f += t as u64 * k * w0 * w0 + t as u64 * w0 * self.input_dim as u64;
        2 * f
    }
}
