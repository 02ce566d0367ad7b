//! The U-Net's building blocks in channels-last layout `[B, T, C]`: 1-D convolution as one
//! im2col + GEMM, group norm with affine part, and the Conv1d → GroupNorm → Mish block.
//!
//! Weights keep PyTorch's layout (`conv.weight` `[C_out, C_in, K]`, `conv.bias` `[C_out]`)
//! so checkpoints map one-to-one onto Diffusion Policy's; only the activations are
//! channels-last, which turns every convolution into a single `[B·T_out, K·C_in] × [K·C_in, C_out]`
//! matrix product.

use candle_core::{Module, Tensor, D};
use candle_nn::{Init, VarBuilder};

use crate::ops;

/// A 1-D convolution over channels-last `[B, T, C_in]`, odd kernel `K`, "same" zero padding
/// `K/2`, stride 1 or 2 (`T_out = T/stride`, `T` even for stride 2).
#[derive(Debug, Clone)]
pub(crate) struct Conv1d {
    weight: Tensor,
    bias: Tensor,
    c_in: usize,
    c_out: usize,
    kernel: usize,
    stride: usize,
}

impl Conv1d {
    pub(crate) fn new(
        c_in: usize,
        c_out: usize,
        kernel: usize,
        stride: usize,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        if kernel % 2 == 0 || !(stride == 1 || stride == 2) {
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

    /// The im2col matrix `[B·T_out, K·C_in]` (column `k·C_in + c` = input channel `c` at tap `k`).
    fn im2col(&self, x: &Tensor) -> candle_core::Result<(Tensor, usize, usize)> {
        let (b, t, c) = x.dims3()?;
        if c != self.c_in {
            candle_core::bail!("conv1d: expected {} input channels, got {c}", self.c_in);
        }
        if self.kernel == 1 && self.stride == 1 {
            return Ok((x.reshape((b * t, c))?, b, t));
        }
        if self.stride == 2 && t % 2 != 0 {
            candle_core::bail!("conv1d stride 2: sequence length must be even, got {t}");
        }
        Ok((
            ops::im2col(x, self.kernel, self.stride)?,
            b,
            t / self.stride,
        ))
    }
}

impl Module for Conv1d {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (cols, b, to) = self.im2col(x)?;
        // [C_out, C_in, K] → [K, C_in, C_out] → [K·C_in, C_out]
        let w = self
            .weight
            .permute((2, 1, 0))?
            .reshape((self.kernel * self.c_in, self.c_out))?;
        let y = cols.matmul(&w)?.broadcast_add(&self.bias)?;
        y.reshape((b, to, self.c_out))
    }
}

/// Group norm with per-channel affine `γ` (`weight`, init 1) and `β` (`bias`, init 0), ε = 1e-5.
#[derive(Debug, Clone)]
pub(crate) struct GroupNorm {
    weight: Tensor,
    bias: Tensor,
    groups: usize,
}

impl GroupNorm {
    pub(crate) fn new(channels: usize, groups: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        if groups == 0 || channels % groups != 0 {
            candle_core::bail!(
                "group norm: {channels} channels do not divide into {groups} groups"
            );
        }
        let weight = vb.get_with_hints(channels, "weight", Init::Const(1.0))?;
        let bias = vb.get_with_hints(channels, "bias", Init::Const(0.0))?;
        Ok(Self {
            weight,
            bias,
            groups,
        })
    }
}

impl Module for GroupNorm {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        ops::group_norm_cl(x, self.groups, 1e-5)?
            .broadcast_mul(&self.weight)?
            .broadcast_add(&self.bias)
    }
}

/// `Conv1d → GroupNorm → Mish` (Diffusion Policy's `Conv1dBlock`); keys `conv.*`, `norm.*`.
#[derive(Debug, Clone)]
pub(crate) struct Conv1dBlock {
    conv: Conv1d,
    norm: GroupNorm,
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
}

impl Module for Conv1dBlock {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        ops::mish(&self.norm.forward(&self.conv.forward(x)?)?)
    }
}

/// Nearest-neighbour 2× up-sampling along time of `[B, T, C]` (→ `[B, 2T, C]`).
pub(crate) fn upsample_nearest2(x: &Tensor) -> candle_core::Result<Tensor> {
    let (b, t, c) = x.dims3()?;
    x.unsqueeze(2)?
        .broadcast_as((b, t, 2, c))?
        .contiguous()?
        .reshape((b, 2 * t, c))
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
    use candle_core::{DType, Device};

    /// The im2col + GEMM convolution equals candle's reference conv1d (stride 1 and 2, K = 1, 3, 5).
    #[test]
    fn conv_matches_candle_conv1d() {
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
            let x = Tensor::randn(0f32, 1.0, (3, t, cin), &dev).unwrap();
            let y = conv.forward(&x).unwrap();
            let xr = x.transpose(1, 2).unwrap().contiguous().unwrap();
            let yr = xr
                .conv1d(&conv.weight, k / 2, s, 1, 1)
                .unwrap()
                .broadcast_add(&conv.bias.reshape((cout, 1)).unwrap())
                .unwrap()
                .transpose(1, 2)
                .unwrap();
            assert_eq!(y.dims(), yr.dims(), "shape for {cin} {cout} {k} {s} {t}");
            let d = (y - yr)
                .unwrap()
                .abs()
                .unwrap()
                .flatten_all()
                .unwrap()
                .max(0)
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(d < 1e-4, "diff {d}");
        }
        assert!(Conv1d::new(4, 4, 2, 1, vb.pp("even")).is_err());
        let _ = DType::F32;
    }

    /// Nearest up-sampling repeats every time step twice.
    #[test]
    fn upsample_repeats() {
        let x = Tensor::arange(0f32, 6.0, &Device::Cpu)
            .unwrap()
            .reshape((1, 3, 2))
            .unwrap();
        let y = upsample_nearest2(&x)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(y, vec![0., 1., 0., 1., 2., 3., 2., 3., 4., 5., 4., 5.]);
    }
}
