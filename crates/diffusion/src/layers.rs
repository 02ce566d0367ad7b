//! The U-Net's building blocks in channels-last layout `[B, T, C]`: 1-D convolution as one
//! im2col + GEMM, group norm with affine part, and the Conv1d → GroupNorm → Mish block.
//!
//! Weights keep PyTorch's layout (`conv.weight` `[C_out, C_in, K]`, `conv.bias` `[C_out]`)
//! so checkpoints map one-to-one onto Diffusion Policy's; only the activations are
//! channels-last, which turns every convolution into a single `[B·T_out, C_in·K] × [C_in·K, C_out]`
//! matrix product whose right factor is the stored weight read transposed (no permute copy).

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

    /// The im2col matrix `[B·T_out, C_in·K]` (column `c·K + k` = input channel `c` at tap `k`).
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

impl Conv1d {
    /// The convolution without its bias, `[B, T_out, C_out]` (the bias is added by the caller:
    /// [`Conv1dBlock`] folds it into its fused norm operator).
    fn forward_no_bias(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (cols, b, to) = self.im2col(x)?;
        // [C_out, C_in, K] is [C_out, C_in·K] in memory (no copy); the GEMM reads its
        // transpose through strides, and the gradient flows to the stored layout.
        let w = self
            .weight
            .reshape((self.c_out, self.c_in * self.kernel))?
            .t()?;
        cols.matmul(&w)?.reshape((b, to, self.c_out))
    }
}

impl Conv1d {
    /// A flat copy for the tensor-free forward pass, its weight in tap-major column order
    /// (`[C_out, K·C_in]`, column `j·C_in + c`; see `dense.rs`).
    pub(crate) fn to_dense(&self) -> candle_core::Result<crate::dense::DenseConv> {
        let w: Vec<f32> = self.weight.flatten_all()?.to_vec1()?;
        let (ci, k) = (self.c_in, self.kernel);
        let mut tap_major = vec![0f32; w.len()];
        for (dst, src) in tap_major
            .chunks_exact_mut(ci * k)
            .zip(w.chunks_exact(ci * k))
        {
            for c in 0..ci {
                for j in 0..k {
                    dst[j * ci + c] = src[c * k + j];
                }
            }
        }
        Ok(crate::dense::DenseConv {
            w: tap_major,
            b: self.bias.to_vec1()?,
            c_in: self.c_in,
            c_out: self.c_out,
            kernel: self.kernel,
            stride: self.stride,
        })
    }
}

impl Module for Conv1d {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.forward_no_bias(x)?.broadcast_add(&self.bias)
    }
}

/// GroupNorm's variance ε (PyTorch's default).
pub(crate) const GN_EPS: f64 = 1e-5;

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
        ops::group_norm_cl(x, self.groups, GN_EPS)?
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

impl Conv1dBlock {
    /// `s ⊙ Mish(GroupNorm(conv(x))) + f` with `film` = `None` (plain block) or the FiLM
    /// linear's output `[B, 2·C_out]` = `(s | f)`: the GEMM, then one fused operator for
    /// conv bias, group norm, affine, Mish and FiLM ([`ops::bias_norm_mish_film`]).
    pub(crate) fn forward_film(
        &self,
        x: &Tensor,
        film: Option<&Tensor>,
    ) -> candle_core::Result<Tensor> {
        let z = self.conv.forward_no_bias(x)?;
        let params = Tensor::stack(&[&self.conv.bias, &self.norm.weight, &self.norm.bias], 0)?;
        ops::bias_norm_mish_film(&z, &params, film, self.norm.groups, GN_EPS)
    }

    /// The composed reference (`conv`, `GroupNorm`, Mish and FiLM as separate operators).
    #[cfg(test)]
    fn forward_composed(&self, x: &Tensor, film: Option<&Tensor>) -> candle_core::Result<Tensor> {
        let h = ops::mish(&self.norm.forward(&self.conv.forward(x)?)?)?;
        match film {
            Some(f) => {
                let c = self.conv.c_out;
                let f = f.unsqueeze(1)?;
                h.broadcast_mul(&f.narrow(2, 0, c)?)?
                    .broadcast_add(&f.narrow(2, c, c)?)
            }
            None => Ok(h),
        }
    }
}

impl Conv1dBlock {
    /// A flat copy for the tensor-free forward pass.
    pub(crate) fn to_dense(&self) -> candle_core::Result<crate::dense::DenseBlock> {
        let params = Tensor::stack(&[&self.conv.bias, &self.norm.weight, &self.norm.bias], 0)?;
        Ok(crate::dense::DenseBlock {
            conv: self.conv.to_dense()?,
            params: params.flatten_all()?.to_vec1()?,
            groups: self.norm.groups,
        })
    }
}

/// A flat copy of a linear layer for the tensor-free forward pass.
pub(crate) fn linear_to_dense(
    l: &candle_nn::Linear,
) -> candle_core::Result<crate::dense::DenseLinear> {
    let (d_out, d_in) = l.weight().dims2()?;
    let b = match l.bias() {
        Some(b) => b.to_vec1()?,
        None => vec![0.0; d_out],
    };
    Ok(crate::dense::DenseLinear {
        w: l.weight().flatten_all()?.to_vec1()?,
        b,
        d_in,
        d_out,
    })
}

impl Module for Conv1dBlock {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.forward_film(x, None)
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
            let d = crate::max_abs_diff(&y, &yr);
            assert!(d < 1e-4, "diff {d}");
        }
        assert!(Conv1d::new(4, 4, 2, 1, vb.pp("even")).is_err());
        let _ = DType::F32;
    }

    /// The fused block tail (conv bias + GroupNorm + affine + Mish + FiLM in one operator)
    /// equals the composed candle version, forward and every gradient (input, conv weight and
    /// bias, norm γ and β, FiLM scale and shift), with and without FiLM, at batch 1 and 3.
    #[test]
    fn fused_block_matches_composed_forward_and_backward() {
        let dev = Device::Cpu;
        for &(b, t, cin, cout, k, g, with_film) in &[
            (3usize, 8usize, 6usize, 16usize, 5usize, 8usize, true),
            (3, 8, 16, 16, 3, 4, false),
            (1, 4, 8, 24, 5, 8, true),
            (2, 2, 4, 8, 1, 4, true),
        ] {
            let (vb, store) = crate::init::seeded_var_builder(11, &dev);
            let blk = Conv1dBlock::new(cin, cout, k, g, vb.pp("blk")).unwrap();
            // Non-trivial affine parameters (init is γ = 1, β = 0).
            for (name, v) in store.lock().unwrap().iter() {
                if name.contains("norm") {
                    let r = (Tensor::randn(0f32, 0.5, cout, &dev).unwrap() + 1.0).unwrap();
                    v.set(&r).unwrap();
                }
            }
            let x = candle_core::Var::from_tensor(
                &Tensor::randn(0f32, 1.0, (b, t, cin), &dev).unwrap(),
            )
            .unwrap();
            let film = candle_core::Var::from_tensor(
                &Tensor::randn(0f32, 1.0, (b, 2 * cout), &dev).unwrap(),
            )
            .unwrap();
            let f = with_film.then_some(film.as_tensor());
            let y1 = blk.forward_film(x.as_tensor(), f).unwrap();
            let y2 = blk.forward_composed(x.as_tensor(), f).unwrap();
            let diff = crate::max_abs_diff;
            assert!(diff(&y1, &y2) < 1e-5, "forward {b} {t} {cin} {cout}");
            let w = Tensor::randn(0f32, 1.0, (b, t, cout), &dev).unwrap();
            let g1 = (y1 * &w).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (y2 * &w).unwrap().sum_all().unwrap().backward().unwrap();
            let mut checked: Vec<Tensor> = vec![x.as_tensor().clone()];
            if with_film {
                checked.push(film.as_tensor().clone());
            }
            checked.extend(
                store
                    .lock()
                    .unwrap()
                    .values()
                    .map(|v| v.as_tensor().clone()),
            );
            assert_eq!(checked.len(), 5 + with_film as usize);
            for v in &checked {
                let (a, r) = (g1.get(v).unwrap(), g2.get(v).unwrap());
                let scale = 1.0
                    + r.abs()
                        .unwrap()
                        .max_all()
                        .unwrap()
                        .to_scalar::<f32>()
                        .unwrap();
                let d = diff(a, r);
                assert!(
                    d < 1e-4 * scale,
                    "grad diff {d} (scale {scale}) for {:?}",
                    v.dims()
                );
            }
        }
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
