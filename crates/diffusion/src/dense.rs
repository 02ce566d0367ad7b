//! The frozen U-Net's forward pass on flat buffers, for inference.
//!
//! The candle model (`unet.rs`) is what trains: it needs autograd. The frozen policy only needs
//! forward passes — 8 per chunk with DDIM-8, at the small batches a receding-horizon rollout
//! replans (≈ 8 envs per step of a 64-env rollout). There candle's per-operator cost (a tensor
//! allocation, a dispatch and a pool hand-off for every conv, linear, concatenation and
//! addition: ≈ 100 operators per forward) is a large part of the time. This module runs the
//! same network on `Vec<f32>`s with the same kernels (`ops::im2col_into`, the fused block tail
//! `ops::bias_norm_mish_film_forward`) and one `gemm` call per convolution or linear layer.
//! Tested equal to the candle forward.

use crate::layers::GN_EPS;
use crate::ops::{bias_norm_mish_film_forward, im2col_into, mish_parts};
use crate::unet::UnetConfig;

/// A 1-D convolution (channels last), weight `[C_out, C_in·K]` (PyTorch's `[C_out, C_in, K]`).
#[derive(Debug, Clone)]
pub(crate) struct DenseConv {
    pub w: Vec<f32>,
    pub b: Vec<f32>,
    pub c_in: usize,
    pub c_out: usize,
    pub kernel: usize,
    pub stride: usize,
}

/// Conv1d → GroupNorm → Mish (→ FiLM): `params` `[3, C]` = rows (conv bias, γ, β).
#[derive(Debug, Clone)]
pub(crate) struct DenseBlock {
    pub conv: DenseConv,
    pub params: Vec<f32>,
    pub groups: usize,
}

/// `y = x Wᵀ + b`, `W` `[d_out, d_in]`.
#[derive(Debug, Clone)]
pub(crate) struct DenseLinear {
    pub w: Vec<f32>,
    pub b: Vec<f32>,
    pub d_in: usize,
    pub d_out: usize,
}

/// The FiLM-conditioned residual block.
#[derive(Debug, Clone)]
pub(crate) struct DenseRes {
    pub block0: DenseBlock,
    pub block1: DenseBlock,
    pub cond: DenseLinear,
    pub residual: Option<DenseConv>,
}

/// One resolution level: two residual blocks and the down- or up-sampling convolution.
#[derive(Debug, Clone)]
pub(crate) struct DenseLevel {
    pub res1: DenseRes,
    pub res2: DenseRes,
    pub resample: Option<DenseConv>,
}

/// The whole U-Net (see `unet.rs` for the diagram); built by `ConditionalUnet1d::to_dense`.
#[derive(Debug, Clone)]
pub(crate) struct DenseUnet {
    pub cfg: UnetConfig,
    pub step1: DenseLinear,
    pub step2: DenseLinear,
    pub down: Vec<DenseLevel>,
    pub mid: Vec<DenseRes>,
    pub up: Vec<DenseLevel>,
    pub final_block: DenseBlock,
    pub final_conv: DenseConv,
}

/// Products below this many multiply-adds run on the calling thread.
const PAR_MIN_MACS: usize = 1 << 20;

/// `out[m, n] = bias (per column, or 0) + a[m, k] · wᵀ`, `w` row-major `[n, k]`.
fn linear_rows(a: &[f32], m: usize, k: usize, w: &[f32], n: usize, bias: Option<&[f32]>) -> Vec<f32> {
    assert_eq!(a.len(), m * k, "dense lhs");
    assert_eq!(w.len(), n * k, "dense weight");
    let mut out = vec![0f32; m * n];
    if let Some(b) = bias {
        assert_eq!(b.len(), n, "dense bias");
        for row in out.chunks_exact_mut(n) {
            row.copy_from_slice(b);
        }
    }
    if m == 0 || n == 0 || k == 0 {
        return out;
    }
    let threads = rayon::current_num_threads();
    let par = if threads > 1 && m * n * k >= PAR_MIN_MACS { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
    // SAFETY: `a` is [m, k] row-major (row stride k, column stride 1), `w` read as the [k, n]
    // matrix wᵀ (row stride 1, column stride k) and `out` is [m, n] row-major; the asserts above
    // bound every index these strides reach, and `out` aliases neither input.
    unsafe {
        gemm::gemm(m, n, k, out.as_mut_ptr(), 1, n as isize, true, a.as_ptr(), 1, k as isize, w.as_ptr(), k as isize, 1, 1.0, 1.0, false, false, false, par);
    }
    out
}

fn mish_in_place(x: &mut [f32]) {
    for v in x {
        *v *= mish_parts(*v).0;
    }
}

impl DenseLinear {
    fn forward(&self, x: &[f32], rows: usize) -> Vec<f32> {
        linear_rows(x, rows, self.d_in, &self.w, self.d_out, Some(&self.b))
    }
}

impl DenseConv {
    /// `x` `[B, T, C_in]` → `[B, ⌈T/stride⌉, C_out]`, with or without the bias.
    fn forward(&self, x: &[f32], (b, t): (usize, usize), with_bias: bool) -> Vec<f32> {
        let bias = with_bias.then_some(self.b.as_slice());
        let to = t.div_ceil(self.stride);
        if self.kernel == 1 && self.stride == 1 {
            return linear_rows(x, b * t, self.c_in, &self.w, self.c_out, bias);
        }
        let kc = self.kernel * self.c_in;
        let mut cols = vec![0f32; b * to * kc];
        im2col_into(x, (b, t, self.c_in), self.kernel, self.stride, &mut cols);
        linear_rows(&cols, b * to, kc, &self.w, self.c_out, bias)
    }
}

impl DenseBlock {
    fn forward(&self, x: &[f32], (b, t): (usize, usize), film: Option<&[f32]>) -> Vec<f32> {
        let z = self.conv.forward(x, (b, t), false);
        bias_norm_mish_film_forward(&z, &self.params, film, (b, t, self.conv.c_out), self.groups, GN_EPS)
    }
}

impl DenseRes {
    /// `x` `[B, T, C_in]`, `mish_g` `[B, cond_dim]` → `[B, T, C_out]`.
    fn forward(&self, x: &[f32], (b, t): (usize, usize), mish_g: &[f32]) -> Vec<f32> {
        let film = self.cond.forward(mish_g, b);
        let h = self.block0.forward(x, (b, t), Some(&film));
        let mut h = self.block1.forward(&h, (b, t), None);
        match &self.residual {
            Some(r) => {
                let rx = r.forward(x, (b, t), true);
                h.iter_mut().zip(&rx).for_each(|(a, &v)| *a += v);
            }
            None => h.iter_mut().zip(x).for_each(|(a, &v)| *a += v),
        }
        h
    }

    fn c_out(&self) -> usize {
        self.block1.conv.c_out
    }
}

impl DenseUnet {
    /// `ε̂` `[B, T, D_a]` for `x` `[B, T, D_a]` (channels last), diffusion steps `t` `[B]` and the
    /// global conditioning `cond` `[B, global_cond_dim]` — the candle model's
    /// `forward_channels_last`. Shapes are the caller's contract (the policy sizes them).
    ///
    /// # Panics
    /// If a length does not match the configuration.
    pub fn forward(&self, x: &[f32], b: usize, t: &[f32], cond: &[f32]) -> Vec<f32> {
        let cfg = &self.cfg;
        let (da, gc, dsed) = (cfg.input_dim, cfg.global_cond_dim, cfg.diffusion_step_embed_dim);
        assert_eq!(t.len(), b, "dense unet timesteps");
        assert_eq!(cond.len(), b * gc, "dense unet conditioning");
        assert!(b > 0 && x.len() % (b * da) == 0, "dense unet input");
        let horizon = x.len() / (b * da);
        // Diffusion-step embedding → MLP, concatenated with the conditioning, then Mish.
        let half = dsed / 2;
        let scale = (10_000f64).ln() / (half.max(2) - 1) as f64;
        let freqs: Vec<f32> = (0..half).map(|i| (-(i as f64) * scale).exp() as f32).collect();
        let mut emb = Vec::with_capacity(b * dsed);
        for &ti in t {
            emb.extend(freqs.iter().map(|&f| (ti * f).sin()));
            emb.extend(freqs.iter().map(|&f| (ti * f).cos()));
        }
        let mut e1 = self.step1.forward(&emb, b);
        mish_in_place(&mut e1);
        let e2 = self.step2.forward(&e1, b);
        let cd = dsed + gc;
        let mut mg = Vec::with_capacity(b * cd);
        for i in 0..b {
            mg.extend_from_slice(&e2[i * dsed..(i + 1) * dsed]);
            mg.extend_from_slice(&cond[i * gc..(i + 1) * gc]);
        }
        mish_in_place(&mut mg);

        let mut h = x.to_vec();
        let (mut tt, mut c) = (horizon, da);
        let mut skips: Vec<(Vec<f32>, usize)> = Vec::with_capacity(self.down.len());
        for lvl in &self.down {
            h = lvl.res1.forward(&h, (b, tt), &mg);
            h = lvl.res2.forward(&h, (b, tt), &mg);
            c = lvl.res2.c_out();
            skips.push((h.clone(), c));
            if let Some(d) = &lvl.resample {
                h = d.forward(&h, (b, tt), true);
                tt = tt.div_ceil(d.stride);
            }
        }
        for r in &self.mid {
            h = r.forward(&h, (b, tt), &mg);
            c = r.c_out();
        }
        for lvl in &self.up {
            let (skip, cs) = skips.pop().expect("one skip per down level");
            // Channel concatenation [h | skip] per (sample, step) row.
            let mut cat = Vec::with_capacity(h.len() + skip.len());
            for (hr, sr) in h.chunks_exact(c).zip(skip.chunks_exact(cs)) {
                cat.extend_from_slice(hr);
                cat.extend_from_slice(sr);
            }
            h = lvl.res1.forward(&cat, (b, tt), &mg);
            h = lvl.res2.forward(&h, (b, tt), &mg);
            c = lvl.res2.c_out();
            if let Some(u) = &lvl.resample {
                // Nearest 2× up-sampling, then the kernel-3 convolution.
                let mut up = Vec::with_capacity(2 * h.len());
                for row in h.chunks_exact(c) {
                    up.extend_from_slice(row);
                    up.extend_from_slice(row);
                }
                tt *= 2;
                h = u.forward(&up, (b, tt), true);
            }
        }
        let h = self.final_block.forward(&h, (b, tt), None);
        self.final_conv.forward(&h, (b, tt), true)
    }
}

#[cfg(test)]
mod tests {
    use crate::unet::{ConditionalUnet1d, UnetConfig};
    use candle_core::{Device, Tensor};

    /// Law: the tensor-free forward pass equals the candle model's channels-last forward pass
    /// (random weights; batch 1 and 5; horizons 16 and 32; per-sample diffusion steps; the
    /// default architecture and a small one with different widths and embedding size).
    #[test]
    fn dense_forward_equals_candle_forward() {
        let dev = Device::Cpu;
        let small = UnetConfig { down_dims: vec![16, 32, 64], diffusion_step_embed_dim: 16, ..UnetConfig::default() };
        for (seed, cfg) in [(3u64, UnetConfig::default()), (4, small)] {
            let (vb, _vars) = crate::init::seeded_var_builder(seed, &dev);
            let net = ConditionalUnet1d::new(&cfg, vb).unwrap();
            let dense = net.to_dense().unwrap();
            for (b, t) in [(1usize, 32usize), (5, 16), (5, 32)] {
                let x = Tensor::randn(0f32, 1.0, (b, t, cfg.input_dim), &dev).unwrap();
                let steps: Vec<f32> = (0..b).map(|i| (7 + 13 * i) as f32).collect();
                let ts = Tensor::new(steps.as_slice(), &dev).unwrap();
                let cond = Tensor::randn(0f32, 1.0, (b, cfg.global_cond_dim), &dev).unwrap();
                let want: Vec<f32> = net.forward_channels_last(&x, &ts, &cond).unwrap().flatten_all().unwrap().to_vec1().unwrap();
                let xs: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
                let cs: Vec<f32> = cond.flatten_all().unwrap().to_vec1().unwrap();
                let got = dense.forward(&xs, b, &steps, &cs);
                assert_eq!(got.len(), want.len());
                let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
                for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                    assert!((g - w).abs() <= 1e-5 * (1.0 + scale), "cfg {seed}, b {b}, t {t}, [{k}]: dense {g} vs candle {w}");
                }
            }
        }
    }
}
