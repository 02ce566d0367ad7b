//! The candle oracle's building blocks, in PyTorch's channels-first layout `[B, C, T]` and
//! made only of candle's stock operators (so candle's autograd differentiates them, and they
//! run on any candle device): 1-D convolution (pad, narrow, stack, matmul), group norm with affine part
//! (`candle_nn::GroupNorm`), Mish (`candle_nn::ops::mish`), and the Conv1d → GroupNorm → Mish
//! block with optional FiLM.
//!
//! Weights keep PyTorch's layout (`conv.weight` `[C_out, C_in, K]`, `conv.bias` `[C_out]`), so
//! checkpoints map one-to-one onto Diffusion Policy's. The production forward and backward
//! passes are the dense engine's (`dense.rs`, `dense_grad.rs`), tested equal to these.

use candle_core::{Module, Tensor, D};
use candle_nn::{Init, VarBuilder};

use crate::unet_config::GN_EPS;

/// A 1-D convolution over `[B, C_in, T]`, odd kernel `K`, "same" zero padding `K/2`, stride
/// 1 or 2 (`T_out = T/stride`, `T` even for stride 2).
#[derive(Debug, Clone)]
pub(crate) struct Conv1d {
    pub(crate) weight: Tensor,
    pub(crate) bias: Tensor,
    pub(crate) c_in: usize,
    pub(crate) c_out: usize,
    pub(crate) kernel: usize,
    pub(crate) stride: usize,
}

impl Conv1d {
    pub(crate) fn new(
        c_in: usize,
        c_out: usize,
        kernel: usize,
        stride: usize,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        if kernel.is_multiple_of(2) || !(stride == 1 || stride == 2) {
            candle_core::bail!(
                "conv1d: kernel must be odd and stride 1 or 2, got {kernel}, {stride}"
            );
        }
        // PyTorch's default: U(−1/√fan_in, 1/√fan_in) for weights and biases.
        let bound = 1.0 / ((c_in * kernel) as f64).sqrt();
        let init = Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let weight = vb.get_with_hints((c_out, c_in, kernel), "weight", init)?;
        let bias = vb.get_with_hints(c_out, "bias", init)?;
        Ok(Self {
            weight,
            bias,
            c_in,
            c_out,
            kernel,
            stride,
        })
    }
}

impl Module for Conv1d {
    /// `y[b, o, i] = bias[o] + Σ_{c, j} weight[o, c, j]·x[b, c, s·i + j − K/2]` (zero outside
    /// `0 … T−1`), as zero padding, one `narrow` per tap, a `stack` into the im2col matrix
    /// `[B·T_out, C_in·K]` (column `c·K + j`, the order of the weight flattened to
    /// `[C_out, C_in·K]`) and one `matmul`.
    ///
    /// Not candle's `conv1d`: its forward pass is right, but its weight gradient is not (candle
    /// 0.11.1's CPU `conv1d` copies a non-contiguous kernel and then multiplies by the original,
    /// and the backward pass hands it the transposed upstream gradient as the kernel).
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, c, t) = x.dims3()?;
        if c != self.c_in {
            candle_core::bail!("conv1d: expected {} input channels, got {c}", self.c_in);
        }
        if self.stride == 2 && t % 2 != 0 {
            candle_core::bail!("conv1d stride 2: sequence length must be even, got {t}");
        }
        let (k, p) = (self.kernel, self.kernel / 2);
        let xp = x.pad_with_zeros(2, p, p)?;
        let taps = (0..k)
            .map(|j| xp.narrow(2, j, t))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let mut cols = Tensor::stack(&taps, 3)?; // [B, C_in, T, K]
        if self.stride == 2 {
            // Output step i is centred at input step 2i.
            cols = cols
                .reshape((b, c, t / 2, 2, k))?
                .narrow(3, 0, 1)?
                .squeeze(3)?;
        }
        let to = t / self.stride;
        let cols = cols
            .permute((0, 2, 1, 3))?
            .contiguous()?
            .reshape((b * to, c * k))?;
        let w = self.weight.reshape((self.c_out, c * k))?;
        cols.matmul(&w.t()?)?
            .broadcast_add(&self.bias)?
            .reshape((b, to, self.c_out))?
            .transpose(1, 2)?
            .contiguous()
    }
}

/// Group norm with per-channel affine `γ` (`weight`, init 1) and `β` (`bias`, init 0),
/// ε = [`GN_EPS`]: candle-nn's `GroupNorm` over `[B, C, T]`.
#[derive(Debug, Clone)]
pub(crate) struct GroupNorm {
    pub(crate) weight: Tensor,
    pub(crate) bias: Tensor,
    pub(crate) groups: usize,
    norm: candle_nn::GroupNorm,
}

impl GroupNorm {
    pub(crate) fn new(channels: usize, groups: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        if groups == 0 || !channels.is_multiple_of(groups) {
            candle_core::bail!(
                "group norm: {channels} channels do not divide into {groups} groups"
            );
        }
        let weight = vb.get_with_hints(channels, "weight", Init::Const(1.0))?;
        let bias = vb.get_with_hints(channels, "bias", Init::Const(0.0))?;
        let norm =
            candle_nn::GroupNorm::new(weight.clone(), bias.clone(), channels, groups, GN_EPS)?;
        Ok(Self {
            weight,
            bias,
            groups,
            norm,
        })
    }
}

impl Module for GroupNorm {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.norm.forward(x)
    }
}

/// Mish `x·tanh(softplus(x))`, elementwise (candle-nn's composed version).
pub(crate) fn mish(x: &Tensor) -> candle_core::Result<Tensor> {
    candle_nn::ops::mish(x)
}

/// `Conv1d → GroupNorm → Mish` (Diffusion Policy's `Conv1dBlock`); keys `conv.*`, `norm.*`.
#[derive(Debug, Clone)]
pub(crate) struct Conv1dBlock {
    pub(crate) conv: Conv1d,
    pub(crate) norm: GroupNorm,
}

impl Conv1dBlock {
    pub(crate) fn new(
        c_in: usize,
        c_out: usize,
        kernel: usize,
        groups: usize,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        Ok(Self {
            conv: Conv1d::new(c_in, c_out, kernel, 1, vb.pp("conv"))?,
            norm: GroupNorm::new(c_out, groups, vb.pp("norm"))?,
        })
    }

    /// `s ⊙ Mish(GroupNorm(conv(x))) + f` with `film` = `None` (plain block) or the FiLM
    /// linear's output `[B, 2·C_out]` = `(s | f)` per sample.
    pub(crate) fn forward_film(
        &self,
        x: &Tensor,
        film: Option<&Tensor>,
    ) -> candle_core::Result<Tensor> {
        let h = mish(&self.norm.forward(&self.conv.forward(x)?)?)?;
        match film {
            Some(f) => {
                let c = self.conv.c_out;
                let f = f.unsqueeze(2)?; // [B, 2C, 1]
                h.broadcast_mul(&f.narrow(1, 0, c)?)?
                    .broadcast_add(&f.narrow(1, c, c)?)
            }
            None => Ok(h),
        }
    }
}

impl Module for Conv1dBlock {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.forward_film(x, None)
    }
}

/// Nearest-neighbour 2× up-sampling along time of `[B, C, T]` (→ `[B, C, 2T]`).
pub(crate) fn upsample_nearest2(x: &Tensor) -> candle_core::Result<Tensor> {
    let (b, c, t) = x.dims3()?;
    x.unsqueeze(3)?
        .broadcast_as((b, c, t, 2))?
        .contiguous()?
        .reshape((b, c, 2 * t))
}

/// A linear layer `y = x·Wᵀ + b` with PyTorch's default init; keys `weight` `[out, in]`, `bias`.
pub(crate) fn linear(
    d_in: usize,
    d_out: usize,
    vb: VarBuilder,
) -> candle_core::Result<candle_nn::Linear> {
    let bound = 1.0 / (d_in as f64).sqrt();
    let init = Init::Uniform {
        lo: -bound,
        up: bound,
    };
    let w = vb.get_with_hints((d_out, d_in), "weight", init)?;
    let b = vb.get_with_hints(d_out, "bias", init)?;
    Ok(candle_nn::Linear::new(w, Some(b)))
}

/// Sinusoidal embedding of diffusion steps `t` `[B]` → `[B, dim]`: `[sin(t·ω_i), cos(t·ω_i)]`,
/// `ω_i = exp(−ln(10⁴)·i/(dim/2 − 1))`, `i = 0 … dim/2 − 1`.
pub(crate) fn sinusoidal_embedding(t: &Tensor, dim: usize) -> candle_core::Result<Tensor> {
    let half = dim / 2;
    let scale = (10_000f64).ln() / (half.max(2) - 1) as f64;
    let freqs: Vec<f32> = (0..half)
        .map(|i| (-(i as f64) * scale).exp() as f32)
        .collect();
    let freqs = Tensor::from_vec(freqs, (1, half), t.device())?;
    let arg = t.unsqueeze(1)?.broadcast_mul(&freqs)?;
    Tensor::cat(&[arg.sin()?, arg.cos()?], D::Minus1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// The convolution equals candle's `conv1d` forward pass (stride 1 and 2, K = 1, 3, 5, an
    /// odd length at stride 1), and candle's autograd of it equals finite differences of the
    /// weight (the gradient that candle's own `conv1d` gets wrong).
    #[test]
    fn conv_matches_candle_conv1d_and_its_gradient_is_right() {
        let dev = Device::Cpu;
        let (vb, _vars) = crate::init::seeded_var_builder(7, &dev);
        for &(cin, cout, k, s, t) in &[
            (6usize, 16usize, 5usize, 1usize, 16usize),
            (8, 8, 3, 2, 16),
            (8, 4, 1, 1, 7),
            (3, 5, 5, 2, 10),
        ] {
            let conv =
                Conv1d::new(cin, cout, k, s, vb.pp(format!("c{cin}_{cout}_{k}_{s}"))).unwrap();
            let x = Tensor::randn(0f32, 1.0, (3, cin, t), &dev).unwrap();
            let y = conv.forward(&x).unwrap();
            let yr = x
                .conv1d(&conv.weight, k / 2, s, 1, 1)
                .unwrap()
                .broadcast_add(&conv.bias.reshape((cout, 1)).unwrap())
                .unwrap();
            assert_eq!(y.dims(), yr.dims(), "shape for {cin} {cout} {k} {s} {t}");
            let d = crate::max_abs_diff(&y, &yr);
            assert!(d < 1e-5, "conv {cin} {cout} {k} {s} {t}: diff {d}");
        }
        // Central differences (f32, step 1e-2; L is linear in the weight) at a few entries.
        let conv = Conv1d::new(3, 4, 3, 2, vb.pp("fd")).unwrap();
        let x = Tensor::randn(0f32, 1.0, (2, 3, 8), &dev).unwrap();
        let wts = Tensor::randn(0f32, 1.0, (2, 4, 4), &dev).unwrap();
        let loss = |c: &Conv1d| (c.forward(&x).unwrap() * &wts).unwrap().sum_all().unwrap();
        let grads = loss(&conv).backward().unwrap();
        let g: Vec<f32> = grads
            .get(&conv.weight)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let w0: Vec<f32> = conv.weight.flatten_all().unwrap().to_vec1().unwrap();
        for i in [0usize, 5, 17, 35] {
            let at = |h: f32| {
                let mut w = w0.clone();
                w[i] += h;
                let c = Conv1d {
                    weight: Tensor::from_vec(w, (4, 3, 3), &dev).unwrap(),
                    ..conv.clone()
                };
                loss(&c).to_scalar::<f32>().unwrap()
            };
            let fd = (at(1e-2) - at(-1e-2)) / 2e-2;
            assert!(
                (fd - g[i]).abs() < 1e-2 * (1.0 + fd.abs()),
                "∂w[{i}]: autograd {} vs finite difference {fd}",
                g[i]
            );
        }
    }

    /// Nearest up-sampling repeats every time step twice, per channel.
    #[test]
    fn upsample_repeats() {
        let x = Tensor::arange(0f32, 6.0, &Device::Cpu)
            .unwrap()
            .reshape((1, 2, 3))
            .unwrap();
        let y = upsample_nearest2(&x)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(y, vec![0., 0., 1., 1., 2., 2., 3., 3., 4., 4., 5., 5.]);
    }

    /// An even kernel, a stride other than 1 or 2, a width that does not divide into the
    /// groups, the wrong channel count and an odd length under stride 2 are errors.
    #[test]
    fn bad_layer_shapes_error() {
        let dev = Device::Cpu;
        let (vb, _vars) = crate::init::seeded_var_builder(7, &dev);
        assert!(Conv1d::new(4, 4, 2, 1, vb.pp("even")).is_err());
        assert!(Conv1d::new(4, 4, 3, 3, vb.pp("stride3")).is_err());
        assert!(GroupNorm::new(10, 4, vb.pp("gn")).is_err());
        let conv = Conv1d::new(4, 4, 3, 2, vb.pp("down")).unwrap();
        assert!(conv
            .forward(&Tensor::zeros((1, 3, 8), candle_core::DType::F32, &dev).unwrap())
            .is_err());
        assert!(conv
            .forward(&Tensor::zeros((1, 4, 7), candle_core::DType::F32, &dev).unwrap())
            .is_err());
        assert_eq!(
            conv.forward(&Tensor::zeros((1, 4, 8), candle_core::DType::F32, &dev).unwrap())
                .unwrap()
                .dims(),
            &[1, 4, 4]
        );
    }
}
