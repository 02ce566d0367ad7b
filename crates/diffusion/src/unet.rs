//! The conditional 1-D temporal U-Net denoiser `ε_θ(x_t, t, c)` (Chi et al., Diffusion Policy),
//! as a candle model of candle's stock operators: the holder of the trainable weights (their
//! keys are the checkpoint's), the test oracle of the dense engine (`dense.rs` forward and
//! `dense_grad.rs` backward, which do all sampling and training, tested equal to this model's
//! forward pass and to candle's autograd of it), and the path to another candle device.
//!
//! ```text
//! t ─ sinusoidal(dsed) ─ Linear(dsed, 4·dsed) ─ Mish ─ Linear(4·dsed, dsed) ─┐
//! c = flattened normalised observation history [B, T_o·D_o] ────────────────┴─ cat → g [B, dsed + T_o·D_o]
//!
//! x [B, D_a, T] ─ down[0]: Res(D_a→w0) Res(w0→w0) ↓2 ─ down[1]: Res(w0→w1) Res ↓2 … down[L−1]: Res Res (no ↓)
//!               ─ mid: Res(w_{L−1}) Res(w_{L−1})
//!               ─ up[0]: cat(skip of down[L−1]) Res(2w_{L−1}→w_{L−2}) Res ↑2 … ─ up[L−2]: … Res(2w1→w0) Res ↑2
//!               ─ final_block: Conv1dBlock(w0→w0) ─ final_conv: Conv1d 1×1 (w0→D_a) → ε̂ [B, D_a, T]
//! Res(a→b)(x, g) = Block(b→b)(FiLM_g(Block(a→b)(x))) + residual_conv(x),  FiLM_g(h) = s(g)⊙h + b(g),
//!                  [s, b] = Linear(Mish(g)), residual_conv = 1×1 conv if a ≠ b else identity.
//! ```
//!
//! `↓2` is a stride-2 convolution with kernel 3, `↑2` nearest 2× up-sampling followed by a
//! kernel-3 convolution (candle 0.11's `conv_transpose1d` has no backward pass). As in Chi et
//! al., the skip of `down[0]` is not used. `T` must be divisible by `2^(L−1)`.
//!
//! [`ConditionalUnet1d::to_dense`] copies the weights into the dense engine's flat layout; it
//! is the one place where the two forms meet.

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;

use crate::dense::{DenseBlock, DenseConv, DenseLevel, DenseLinear, DenseRes, DenseUnet};
use crate::error::{DiffusionError, Result};
use crate::layers::{linear, mish, sinusoidal_embedding, upsample_nearest2, Conv1d, Conv1dBlock};
use crate::unet_config::UnetConfig;

/// A residual block with FiLM conditioning (Chi et al.'s `ConditionalResidualBlock1D`);
/// keys `block0.*`, `block1.*`, `cond_encoder.*`, `residual_conv.*` (only when channels change).
#[derive(Debug, Clone)]
struct ResBlock {
    block0: Conv1dBlock,
    block1: Conv1dBlock,
    cond_encoder: candle_nn::Linear,
    residual_conv: Option<Conv1d>,
}

impl ResBlock {
    fn new(
        c_in: usize,
        c_out: usize,
        cond_dim: usize,
        cfg: &UnetConfig,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        let (k, g) = (cfg.kernel_size, cfg.n_groups);
        Ok(Self {
            block0: Conv1dBlock::new(c_in, c_out, k, g, vb.pp("block0"))?,
            block1: Conv1dBlock::new(c_out, c_out, k, g, vb.pp("block1"))?,
            cond_encoder: linear(cond_dim, 2 * c_out, vb.pp("cond_encoder"))?,
            residual_conv: if c_in != c_out {
                Some(Conv1d::new(c_in, c_out, 1, 1, vb.pp("residual_conv"))?)
            } else {
                None
            },
        })
    }

    /// `x` `[B, C_in, T]`, `mish_g` = Mish of the global conditioning `[B, cond_dim]`.
    fn forward(&self, x: &Tensor, mish_g: &Tensor) -> candle_core::Result<Tensor> {
        let film = self.cond_encoder.forward(mish_g)?; // [B, 2C] = (scale | bias)
        let h = self.block0.forward_film(x, Some(&film))?;
        let h = self.block1.forward(&h)?;
        match &self.residual_conv {
            Some(r) => h + r.forward(x)?,
            None => h + x,
        }
    }
}

#[derive(Debug, Clone)]
struct Level {
    res1: ResBlock,
    res2: ResBlock,
    /// `downsample` (down path) or `upsample` (up path); `None` on the last down level.
    resample: Option<Conv1d>,
}

/// The conditional 1-D U-Net. Built with [`ConditionalUnet1d::new`] from a config and a
/// `VarBuilder`; keys mirror the struct tree (`down.0.res1.block0.conv.weight`, …).
#[derive(Debug, Clone)]
pub struct ConditionalUnet1d {
    cfg: UnetConfig,
    step_lin1: candle_nn::Linear,
    step_lin2: candle_nn::Linear,
    down: Vec<Level>,
    mid: Vec<ResBlock>,
    up: Vec<Level>,
    final_block: Conv1dBlock,
    final_conv: Conv1d,
}

impl ConditionalUnet1d {
    /// Builds the network; every variable is fetched (or created) through `vb`.
    pub fn new(cfg: &UnetConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let dsed = cfg.diffusion_step_embed_dim;
        let cond_dim = dsed + cfg.global_cond_dim;
        let k = cfg.kernel_size;
        let step_lin1 = linear(dsed, 4 * dsed, vb.pp("step_encoder.lin1"))?;
        let step_lin2 = linear(4 * dsed, dsed, vb.pp("step_encoder.lin2"))?;
        let mut dims = vec![cfg.input_dim];
        dims.extend(&cfg.down_dims);
        let levels = cfg.down_dims.len();
        let mut down = Vec::with_capacity(levels);
        for i in 0..levels {
            let vbl = vb.pp(format!("down.{i}"));
            let (a, b) = (dims[i], dims[i + 1]);
            down.push(Level {
                res1: ResBlock::new(a, b, cond_dim, cfg, vbl.pp("res1"))?,
                res2: ResBlock::new(b, b, cond_dim, cfg, vbl.pp("res2"))?,
                resample: if i + 1 < levels {
                    Some(Conv1d::new(b, b, 3, 2, vbl.pp("downsample"))?)
                } else {
                    None
                },
            });
        }
        let m = cfg.down_dims[levels - 1];
        let mid = vec![
            ResBlock::new(m, m, cond_dim, cfg, vb.pp("mid.0"))?,
            ResBlock::new(m, m, cond_dim, cfg, vb.pp("mid.1"))?,
        ];
        let mut up = Vec::with_capacity(levels - 1);
        for (j, i) in (1..levels).rev().enumerate() {
            let vbl = vb.pp(format!("up.{j}"));
            let (din, dout) = (cfg.down_dims[i - 1], cfg.down_dims[i]);
            up.push(Level {
                res1: ResBlock::new(2 * dout, din, cond_dim, cfg, vbl.pp("res1"))?,
                res2: ResBlock::new(din, din, cond_dim, cfg, vbl.pp("res2"))?,
                resample: Some(Conv1d::new(din, din, 3, 1, vbl.pp("upsample"))?),
            });
        }
        let w0 = cfg.down_dims[0];
        let final_block = Conv1dBlock::new(w0, w0, k, cfg.n_groups, vb.pp("final_block"))?;
        let final_conv = Conv1d::new(w0, cfg.input_dim, 1, 1, vb.pp("final_conv"))?;
        Ok(Self {
            cfg: cfg.clone(),
            step_lin1,
            step_lin2,
            down,
            mid,
            up,
            final_block,
            final_conv,
        })
    }

    /// The architecture.
    pub fn config(&self) -> &UnetConfig {
        &self.cfg
    }

    /// A flat copy of the weights for the dense engine (sampling and training).
    pub(crate) fn to_dense(&self) -> Result<DenseUnet> {
        let res = |r: &ResBlock| -> candle_core::Result<DenseRes> {
            Ok(DenseRes {
                block0: block_to_dense(&r.block0)?,
                block1: block_to_dense(&r.block1)?,
                cond: linear_to_dense(&r.cond_encoder)?,
                residual: r.residual_conv.as_ref().map(conv_to_dense).transpose()?,
            })
        };
        let level = |l: &Level| -> candle_core::Result<DenseLevel> {
            Ok(DenseLevel {
                res1: res(&l.res1)?,
                res2: res(&l.res2)?,
                resample: l.resample.as_ref().map(conv_to_dense).transpose()?,
            })
        };
        Ok(DenseUnet {
            cfg: self.cfg.clone(),
            step1: linear_to_dense(&self.step_lin1)?,
            step2: linear_to_dense(&self.step_lin2)?,
            down: self
                .down
                .iter()
                .map(level)
                .collect::<candle_core::Result<_>>()?,
            mid: self
                .mid
                .iter()
                .map(res)
                .collect::<candle_core::Result<_>>()?,
            up: self
                .up
                .iter()
                .map(level)
                .collect::<candle_core::Result<_>>()?,
            final_block: block_to_dense(&self.final_block)?,
            final_conv: conv_to_dense(&self.final_conv)?,
        })
    }

    fn check_inputs(
        &self,
        x_dims: &[usize],
        t: &Tensor,
        cond: &Tensor,
        channels_last: bool,
    ) -> Result<(usize, usize)> {
        let c = self.cfg.input_dim;
        let m = self.cfg.horizon_multiple();
        let shape_err = |what, expected: Vec<usize>, got: &[usize]| DiffusionError::ShapeMismatch {
            what,
            expected,
            got: got.to_vec(),
        };
        if x_dims.len() != 3 {
            return Err(shape_err(
                "unet input x",
                if channels_last {
                    vec![usize::MAX, usize::MAX, c]
                } else {
                    vec![usize::MAX, c, usize::MAX]
                },
                x_dims,
            ));
        }
        let (b, ch, h) = if channels_last {
            (x_dims[0], x_dims[2], x_dims[1])
        } else {
            (x_dims[0], x_dims[1], x_dims[2])
        };
        if ch != c || b == 0 || h == 0 || h % m != 0 {
            let e = if channels_last {
                vec![b, m * h.div_ceil(m).max(1), c]
            } else {
                vec![b, c, m * h.div_ceil(m).max(1)]
            };
            return Err(shape_err(
                "unet input x (channels, horizon divisible by 2^(levels-1))",
                e,
                x_dims,
            ));
        }
        if t.dims() != [b] {
            return Err(shape_err("unet timesteps", vec![b], t.dims()));
        }
        if cond.dims() != [b, self.cfg.global_cond_dim] {
            return Err(shape_err(
                "unet global conditioning",
                vec![b, self.cfg.global_cond_dim],
                cond.dims(),
            ));
        }
        Ok((b, h))
    }

    /// Predicts the noise: `x` `[B, D_a, T]` (channels first, like PyTorch), `t` `[B]` (f32
    /// diffusion steps), `cond` `[B, global_cond_dim]` → `ε̂` `[B, D_a, T]`.
    pub fn forward(&self, x: &Tensor, t: &Tensor, cond: &Tensor) -> Result<Tensor> {
        self.check_inputs(x.dims(), t, cond, false)?;
        Ok(self.forward_unchecked(&x.contiguous()?, t, cond)?)
    }

    /// As [`forward`](Self::forward) in channels-last layout: `x` `[B, T, D_a]` → `[B, T, D_a]`
    /// (the layout of action chunks and of the dense engine).
    pub fn forward_channels_last(&self, x: &Tensor, t: &Tensor, cond: &Tensor) -> Result<Tensor> {
        self.check_inputs(x.dims(), t, cond, true)?;
        let xc = x.transpose(1, 2)?.contiguous()?;
        Ok(self
            .forward_unchecked(&xc, t, cond)?
            .transpose(1, 2)?
            .contiguous()?)
    }

    /// The network on channels-first `x` `[B, D_a, T]`.
    fn forward_unchecked(
        &self,
        x: &Tensor,
        t: &Tensor,
        cond: &Tensor,
    ) -> candle_core::Result<Tensor> {
        let emb = sinusoidal_embedding(t, self.cfg.diffusion_step_embed_dim)?;
        let emb = self
            .step_lin2
            .forward(&mish(&self.step_lin1.forward(&emb)?)?)?;
        let g = Tensor::cat(&[emb, cond.clone()], 1)?;
        let mg = mish(&g)?;
        let mut h = x.clone();
        let mut skips = Vec::with_capacity(self.down.len());
        for lvl in &self.down {
            h = lvl.res1.forward(&h, &mg)?;
            h = lvl.res2.forward(&h, &mg)?;
            skips.push(h.clone());
            if let Some(d) = &lvl.resample {
                h = d.forward(&h)?;
            }
        }
        for r in &self.mid {
            h = r.forward(&h, &mg)?;
        }
        for lvl in &self.up {
            let skip = skips
                .pop()
                .ok_or_else(|| candle_core::Error::Msg("unet: skip stack empty".into()))?;
            h = Tensor::cat(&[h, skip], 1)?;
            h = lvl.res1.forward(&h, &mg)?;
            h = lvl.res2.forward(&h, &mg)?;
            if let Some(u) = &lvl.resample {
                h = u.forward(&upsample_nearest2(&h)?)?;
            }
        }
        self.final_conv.forward(&self.final_block.forward(&h)?)
    }
}

/// A convolution's flat copy, its weight in the dense engine's tap-major column order
/// (`[C_out, K·C_in]`, column `j·C_in + c` = PyTorch's `weight[o, c, j]`; see `dense.rs`).
pub(crate) fn conv_to_dense(c: &Conv1d) -> candle_core::Result<DenseConv> {
    let w: Vec<f32> = c.weight.flatten_all()?.to_vec1()?;
    let (ci, k) = (c.c_in, c.kernel);
    let mut tap_major = vec![0f32; w.len()];
    for (dst, src) in tap_major
        .chunks_exact_mut(ci * k)
        .zip(w.chunks_exact(ci * k))
    {
        for ch in 0..ci {
            for j in 0..k {
                dst[j * ci + ch] = src[ch * k + j];
            }
        }
    }
    Ok(DenseConv {
        w: tap_major,
        wt: Vec::new(),
        b: c.bias.to_vec1()?,
        c_in: c.c_in,
        c_out: c.c_out,
        kernel: c.kernel,
        stride: c.stride,
    })
}

/// A block's flat copy: the convolution (without its bias) and the `[3, C]` rows (conv bias,
/// norm γ, norm β).
pub(crate) fn block_to_dense(bl: &Conv1dBlock) -> candle_core::Result<DenseBlock> {
    let mut params: Vec<f32> = bl.conv.bias.to_vec1()?;
    params.extend(bl.norm.weight.to_vec1::<f32>()?);
    params.extend(bl.norm.bias.to_vec1::<f32>()?);
    // The convolution's bias lives in `params` only (the block adds it in its tail).
    let conv = DenseConv {
        b: Vec::new(),
        ..conv_to_dense(&bl.conv)?
    };
    Ok(DenseBlock {
        conv,
        params,
        groups: bl.norm.groups,
    })
}

/// A linear layer's flat copy.
fn linear_to_dense(l: &candle_nn::Linear) -> candle_core::Result<DenseLinear> {
    let (d_out, d_in) = l.weight().dims2()?;
    let b = match l.bias() {
        Some(b) => b.to_vec1()?,
        None => vec![0.0; d_out],
    };
    Ok(DenseLinear {
        w: l.weight().flatten_all()?.to_vec1()?,
        b,
        d_in,
        d_out,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    fn small_cfg() -> UnetConfig {
        UnetConfig {
            input_dim: 6,
            global_cond_dim: 40,
            down_dims: vec![16, 32, 64],
            kernel_size: 5,
            n_groups: 8,
            diffusion_step_embed_dim: 16,
        }
    }

    fn inputs(b: usize, t: usize, cfg: &UnetConfig, dev: &Device) -> (Tensor, Tensor, Tensor) {
        (
            Tensor::randn(0f32, 1.0, (b, cfg.input_dim, t), dev).unwrap(),
            Tensor::new(&vec![17f32; b][..], dev).unwrap(),
            Tensor::randn(0f32, 1.0, (b, cfg.global_cond_dim), dev).unwrap(),
        )
    }

    /// The U-Net maps [B, 6, T] to [B, 6, T] for T ∈ {16, 32} and B ∈ {1, 7}; outputs are finite.
    #[test]
    fn shapes_round_trip() {
        let dev = Device::Cpu;
        let cfg = small_cfg();
        let (vb, _) = crate::init::seeded_var_builder(0, &dev);
        let net = ConditionalUnet1d::new(&cfg, vb).unwrap();
        for &t in &[16usize, 32] {
            for &b in &[1usize, 7] {
                let (x, ts, c) = inputs(b, t, &cfg, &dev);
                let y = net.forward(&x, &ts, &c).unwrap();
                assert_eq!(y.dims(), &[b, 6, t]);
                let v = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                assert!(v.iter().all(|x| x.is_finite()));
            }
        }
    }

    /// Channels-first and channels-last entry points agree, and each sample depends only on its
    /// own inputs (batch independence: GroupNorm normalises per sample).
    #[test]
    fn layouts_agree_and_batch_is_independent() {
        let dev = Device::Cpu;
        let cfg = small_cfg();
        let (vb, _) = crate::init::seeded_var_builder(1, &dev);
        let net = ConditionalUnet1d::new(&cfg, vb).unwrap();
        let (x, ts, c) = inputs(3, 16, &cfg, &dev);
        let y = net.forward(&x, &ts, &c).unwrap();
        let ycl = net
            .forward_channels_last(&x.transpose(1, 2).unwrap().contiguous().unwrap(), &ts, &c)
            .unwrap();
        let d = crate::max_abs_diff(&y.transpose(1, 2).unwrap(), &ycl);
        assert!(d < 1e-5);
        let y1 = net
            .forward(
                &x.narrow(0, 1, 1).unwrap(),
                &ts.narrow(0, 1, 1).unwrap(),
                &c.narrow(0, 1, 1).unwrap(),
            )
            .unwrap();
        let d = crate::max_abs_diff(&y.narrow(0, 1, 1).unwrap(), &y1);
        assert!(d < 1e-4, "batch dependence {d}");
    }

    /// Bad shapes (wrong channels, horizon not divisible by 4, mismatched t or cond) are typed errors.
    #[test]
    fn bad_shapes_error() {
        let dev = Device::Cpu;
        let cfg = small_cfg();
        let (vb, _) = crate::init::seeded_var_builder(0, &dev);
        let net = ConditionalUnet1d::new(&cfg, vb).unwrap();
        let (x, ts, c) = inputs(2, 16, &cfg, &dev);
        let bad_c = Tensor::zeros((2, 5, 16), DType::F32, &dev).unwrap();
        let bad_t = Tensor::zeros((2, 6, 18), DType::F32, &dev).unwrap();
        assert!(matches!(
            net.forward(&bad_c, &ts, &c),
            Err(DiffusionError::ShapeMismatch { .. })
        ));
        assert!(matches!(
            net.forward(&bad_t, &ts, &c),
            Err(DiffusionError::ShapeMismatch { .. })
        ));
        assert!(matches!(
            net.forward(&x, &ts.narrow(0, 0, 1).unwrap(), &c),
            Err(DiffusionError::ShapeMismatch { .. })
        ));
        assert!(matches!(
            net.forward(&x, &ts, &c.narrow(1, 0, 39).unwrap()),
            Err(DiffusionError::ShapeMismatch { .. })
        ));
        assert!(matches!(
            net.forward(&x.flatten_all().unwrap(), &ts, &c),
            Err(DiffusionError::ShapeMismatch { .. })
        ));
        let bad_cfg = UnetConfig {
            down_dims: vec![12, 24],
            ..small_cfg()
        };
        let (vb, _) = crate::init::seeded_var_builder(0, &dev);
        assert!(matches!(
            ConditionalUnet1d::new(&bad_cfg, vb),
            Err(DiffusionError::InvalidConfig { .. })
        ));
    }

    /// The same seed gives the same weights and outputs; a different seed different ones.
    #[test]
    fn seeded_init_is_deterministic() {
        let dev = Device::Cpu;
        let cfg = small_cfg();
        let out = |seed| {
            let (vb, _) = crate::init::seeded_var_builder(seed, &dev);
            let net = ConditionalUnet1d::new(&cfg, vb).unwrap();
            let x = Tensor::ones((1, 6, 16), DType::F32, &dev).unwrap();
            let ts = Tensor::new(&[3f32], &dev).unwrap();
            let c = Tensor::ones((1, 40), DType::F32, &dev).unwrap();
            net.forward(&x, &ts, &c)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        };
        assert_eq!(out(5), out(5));
        assert_ne!(out(5), out(6));
    }

    /// Law: the shape-only builder asks for the same keys and shapes as the seeded one, for a
    /// U-Net of several levels, and a width of 2^30 costs nothing to describe.
    #[test]
    fn shape_builder_records_what_the_seeded_builder_builds() {
        let cfg = UnetConfig {
            input_dim: 3,
            global_cond_dim: 10,
            down_dims: vec![8, 16, 32],
            kernel_size: 3,
            n_groups: 4,
            diffusion_step_embed_dim: 8,
        };
        let (vb, vars) = crate::init::seeded_var_builder(0, &Device::Cpu);
        ConditionalUnet1d::new(&cfg, vb).unwrap();
        let built: std::collections::BTreeMap<String, Vec<usize>> = vars
            .lock()
            .unwrap()
            .iter()
            .map(|(k, v)| (k.clone(), v.dims().to_vec()))
            .collect();
        let (vb, shapes) = crate::init::shape_var_builder(&Device::Cpu);
        ConditionalUnet1d::new(&cfg, vb).unwrap();
        assert_eq!(*shapes.lock().unwrap(), built);
        let huge = UnetConfig {
            down_dims: vec![8, 1 << 30],
            ..cfg
        };
        let (vb, shapes) = crate::init::shape_var_builder(&Device::Cpu);
        ConditionalUnet1d::new(&huge, vb).unwrap();
        assert!(shapes
            .lock()
            .unwrap()
            .values()
            .any(|s| s.contains(&(1 << 30))));
    }
}
