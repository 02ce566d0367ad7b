//! The U-Net's forward pass on flat buffers: the production form of the network, for sampling
//! and (with `dense_grad.rs`) training.
//!
//! The candle model (`unet.rs`) defines the network from candle's stock operators, holds its
//! trainable weights and is the test oracle. Run through candle, each forward pays a tensor
//! allocation and a dispatch for every conv, norm, activation, concatenation and addition; at
//! the small batches a receding-horizon rollout replans (≈ 8 envs per step of a 64-env
//! rollout), that overhead is a large part of the time. This module runs the same network on
//! `Vec<f32>`s, single-threaded (callers split a batch across workers, `workers.rs`), with one
//! `gemm` call per convolution or linear layer:
//! - the im2col matrix is in tap-major column order (column `j·C_in + c`, the weight permuted
//!   to match when the copy is made), so each of its rows is one contiguous run of input rows,
//!   copied with one `memcpy` and zero-padded only at the sequence ends;
//! - the block tail (bias, group norm, Mish, FiLM) runs as plain loops that the compiler
//!   vectorises, Mish with a polynomial `exp` ([`exp_poly`]) instead of libm's scalar one;
//! - for sampling, each convolution's weight is also held transposed
//!   ([`DenseUnet::with_sampling_layout`]), so its GEMM reads the weight as it lies instead of
//!   packing it at every call: the same bits, and a chunk at batch 1–8 costs 14–40 % less.
//!
//! Tested equal to the candle oracle's forward to float rounding (`dense_vs_oracle.rs`).

use resdock_gemm::{matmul, Op};

use crate::unet_config::{UnetConfig, GN_EPS};

/// A 1-D convolution (channels last), weight `[C_out, K·C_in]` in tap-major order: entry
/// `[o, j·C_in + c]` is PyTorch's `weight[o, c, j]`.
#[derive(Debug, Clone)]
pub(crate) struct DenseConv {
    pub w: Vec<f32>,
    /// `wᵀ` `[K·C_in, C_out]` for sampling, or empty (see [`DenseUnet::with_sampling_layout`]).
    pub wt: Vec<f32>,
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

/// `out[m, n] = bias (per column, or 0) + a[m, k] · wᵀ`, `w` row-major `[n, k]`; `wt` is
/// `wᵀ` row-major `[k, n]` or empty. The two give the same bits (the kernel runs the same
/// multiply-adds in the same order); with `wt` the kernel reads the weight as it lies instead
/// of packing it first.
fn linear_rows(
    a: &[f32],
    m: usize,
    k: usize,
    (w, wt): (&[f32], &[f32]),
    n: usize,
    bias: Option<&[f32]>,
) -> Vec<f32> {
    let mut out = vec![0f32; m * n];
    if let Some(b) = bias {
        assert_eq!(b.len(), n, "dense bias");
        for row in out.chunks_exact_mut(n) {
            row.copy_from_slice(b);
        }
    }
    // At most 16·16 outputs, the kernel computes each as a dot product along the stored rows of
    // `w` (its "horizontal" path, in another summation order); those stay on `w`.
    if wt.is_empty() || m * n <= HORIZONTAL_MAX_OUTPUTS {
        matmul(&mut out, a, Op::N, w, Op::T, m, n, k, bias.is_some());
    } else {
        matmul(&mut out, a, Op::N, wt, Op::N, m, n, k, bias.is_some());
    }
    out
}

/// The `gemm` crate's limit (`m·n ≤ 16·16`) for the dot-product path it takes when both
/// operands are contiguous along `k`, as `a` and a stored `w` are.
const HORIZONTAL_MAX_OUTPUTS: usize = 16 * 16;

/// `w` `[rows, cols]` row-major → `wᵀ` `[cols, rows]` row-major.
fn transposed(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    assert_eq!(w.len(), rows * cols, "dense transpose");
    let mut t = vec![0f32; w.len()];
    for (r, row) in w.chunks_exact(cols).enumerate() {
        for (c, &v) in row.iter().enumerate() {
            t[c * rows + r] = v;
        }
    }
    t
}

/// Activations a forward pass saves for its backward pass (`dense_grad.rs`), pushed in
/// forward order and popped in reverse; [`Tape::off`] saves nothing (inference).
#[derive(Debug, Default)]
pub(crate) struct Tape {
    on: bool,
    saved: Vec<Vec<f32>>,
    /// `Mish(cat(step embedding, conditioning))` `[B, cond_dim]`, read by every FiLM encoder.
    pub mg: Vec<f32>,
}

impl Tape {
    /// A tape that records nothing.
    pub(crate) fn off() -> Self {
        Self::default()
    }

    /// A tape that records what the backward pass needs.
    pub(crate) fn recording() -> Self {
        Self {
            on: true,
            ..Self::default()
        }
    }

    fn keep(&mut self, v: Vec<f32>) {
        if self.on {
            self.saved.push(v);
        }
    }

    fn keep_copy(&mut self, v: &[f32]) {
        if self.on {
            self.saved.push(v.to_vec());
        }
    }

    /// The most recently saved activation.
    ///
    /// # Panics
    /// If the tape is empty: the backward pass does not mirror the forward pass.
    pub(crate) fn pop(&mut self) -> Vec<f32> {
        self.saved
            .pop()
            .expect("dense tape: the backward pass pops more than the forward pass saved")
    }

    /// Whether everything saved has been popped.
    pub(crate) fn is_empty(&self) -> bool {
        self.saved.is_empty()
    }
}

/// `eˣ` to ≈ 2 ulp for `x ≤ 88` (below −87.3 it returns ≈ 2⁻¹²⁶ instead of a subnormal or
/// zero): `x = n·ln 2 + r` with `|r| ≤ ln 2 / 2`, a degree-6 Taylor polynomial of `eʳ`, and
/// `2ⁿ` built in the exponent bits. Branch-free, so loops over it vectorise.
#[inline(always)]
fn exp_poly(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // 1.5·2²³: adding it rounds to an integer held in the low mantissa bits.
    const SHIFTER: f32 = 12_582_912.0;
    let x = x.clamp(-87.3, 88.0);
    let t = x * std::f32::consts::LOG2_E + SHIFTER;
    let n = t - SHIFTER;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let ni = t.to_bits() as i32 - SHIFTER.to_bits() as i32;
    p * f32::from_bits(((ni + 127) << 23) as u32)
}

/// `x ← Mish(x) = x·tanh(softplus(x))`, with `tanh(ln(1 + e)) = n/(n + 2)`, `n = e(e + 2)`,
/// `e = eˣ` (the identity of `tail_grad::mish_parts_from_exp`); `x` is capped at 20 inside `e`, where the
/// tangent is 1 to f32 precision.
#[inline(always)]
fn mish_in_place(x: &mut [f32]) {
    for v in x {
        let e = exp_poly(v.min(20.0));
        let n = e * (e + 2.0);
        *v *= n / (n + 2.0);
    }
}

/// The taps `j0 … j1 − 1` of an odd kernel `k` centred at input step `centre` whose input
/// step `centre + j − k/2` falls inside `0 … t − 1` (so `centre + j ≥ k/2` for them).
#[inline]
pub(crate) fn taps_in_range(centre: usize, k: usize, t: usize) -> (usize, usize) {
    let p = k / 2;
    let j0 = p.saturating_sub(centre);
    let j1 = k.min((t + p).saturating_sub(centre));
    (j0, j1.max(j0))
}

/// The im2col matrix `[B·T_out, K·C]` of `x` `[B, T, C]` in tap-major column order (column
/// `j·C + c`), "same" zero padding, `T_out = ⌈T/stride⌉`: row `i` is the input rows
/// `stride·i − K/2 …= stride·i + K/2`, one contiguous slice, zeros where it leaves the sequence.
pub(crate) fn im2col_tap_major(
    x: &[f32],
    (b, t, c): (usize, usize, usize),
    k: usize,
    stride: usize,
) -> Vec<f32> {
    let (p, to) = (k / 2, t.div_ceil(stride));
    assert_eq!(x.len(), b * t * c, "im2col input");
    let mut out = Vec::with_capacity(b * to * k * c);
    for xb in x.chunks_exact(t * c) {
        for i in 0..to {
            let centre = stride * i;
            let (j0, j1) = taps_in_range(centre, k, t);
            out.resize(out.len() + j0 * c, 0.0);
            out.extend_from_slice(&xb[(centre + j0 - p) * c..(centre + j1 - p) * c]);
            out.resize(out.len() + (k - j1) * c, 0.0);
        }
    }
    out
}

/// The block tail `y = s ⊙ Mish(γ ⊙ GN(z + b) + β) + f` (its backward pass is
/// `tail_grad::block_tail_backward`), on one thread: `z` `[B, T, C]`, `params` `[3, C]` = (b, γ, β), `film` `[B, 2C]` = (s | f) or none.
/// The group statistics come from per-channel sums over time (f32, at most a few hundred
/// terms), combined per group in f64. Compiled twice: for AVX2 where the CPU has it (checked at
/// run time; the same IEEE operations, so the same bits) and for the baseline target.
fn block_tail(
    mut z: Vec<f32>,
    params: &[f32],
    film: Option<&[f32]>,
    (t, c): (usize, usize),
    groups: usize,
) -> Vec<f32> {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked on the line above.
        unsafe { block_tail_avx2(&mut z, params, film, (t, c), groups) };
        return z;
    }
    block_tail_body(&mut z, params, film, (t, c), groups);
    z
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn block_tail_avx2(
    z: &mut [f32],
    params: &[f32],
    film: Option<&[f32]>,
    dims: (usize, usize),
    groups: usize,
) {
    block_tail_body(z, params, film, dims, groups)
}

#[inline(always)]
fn block_tail_body(
    z: &mut [f32],
    params: &[f32],
    film: Option<&[f32]>,
    (t, c): (usize, usize),
    groups: usize,
) {
    let (bias, gamma, beta) = (&params[..c], &params[c..2 * c], &params[2 * c..3 * c]);
    let cg = c / groups;
    let n = (t * cg) as f64;
    let (mut s, mut q) = (vec![0f32; c], vec![0f32; c]);
    let (mut ca, mut cb) = (vec![0f32; c], vec![0f32; c]);
    for (bi, zb) in z.chunks_exact_mut(t * c).enumerate() {
        s.fill(0.0);
        q.fill(0.0);
        for row in zb.chunks_exact(c) {
            for (((sc, qc), &v), &b) in s.iter_mut().zip(q.iter_mut()).zip(row).zip(bias) {
                let u = v + b;
                *sc += u;
                *qc += u * u;
            }
        }
        for g in 0..groups {
            let r = g * cg..(g + 1) * cg;
            let mean = s[r.clone()].iter().map(|&v| v as f64).sum::<f64>() / n;
            let var =
                (q[r.clone()].iter().map(|&v| v as f64).sum::<f64>() / n - mean * mean).max(0.0);
            let inv = (1.0 / (var + GN_EPS).sqrt()) as f32;
            let mean = mean as f32;
            for ch in r {
                ca[ch] = inv * gamma[ch];
                cb[ch] = (bias[ch] - mean) * inv * gamma[ch] + beta[ch];
            }
        }
        for row in zb.chunks_exact_mut(c) {
            for ((v, &a), &b) in row.iter_mut().zip(&ca).zip(&cb) {
                *v = *v * a + b;
            }
        }
        mish_in_place(zb);
        if let Some(f) = film {
            let (sc, sh) = f[bi * 2 * c..(bi + 1) * 2 * c].split_at(c);
            for row in zb.chunks_exact_mut(c) {
                for ((v, &s), &f) in row.iter_mut().zip(sc).zip(sh) {
                    *v = *v * s + f;
                }
            }
        }
    }
}

impl DenseLinear {
    pub(crate) fn forward(&self, x: &[f32], rows: usize) -> Vec<f32> {
        linear_rows(
            x,
            rows,
            self.d_in,
            (&self.w, &[]),
            self.d_out,
            Some(&self.b),
        )
    }
}

impl DenseConv {
    /// `x` `[B, T, C_in]` → `[B, ⌈T/stride⌉, C_out]`, with or without the bias; saves the
    /// GEMM's left factor (the im2col matrix, or `x` for a 1×1 convolution).
    pub(crate) fn forward(
        &self,
        x: &[f32],
        (b, t): (usize, usize),
        with_bias: bool,
        tape: &mut Tape,
    ) -> Vec<f32> {
        let bias = with_bias.then_some(self.b.as_slice());
        let to = t.div_ceil(self.stride);
        if self.kernel == 1 && self.stride == 1 {
            tape.keep_copy(x);
            return linear_rows(x, b * t, self.c_in, (&self.w, &self.wt), self.c_out, bias);
        }
        let cols = im2col_tap_major(x, (b, t, self.c_in), self.kernel, self.stride);
        let y = linear_rows(
            &cols,
            b * to,
            self.kernel * self.c_in,
            (&self.w, &self.wt),
            self.c_out,
            bias,
        );
        tape.keep(cols);
        y
    }

    fn fill_sampling_layout(&mut self) {
        self.wt = transposed(&self.w, self.c_out, self.kernel * self.c_in);
    }
}

impl DenseBlock {
    /// Saves (the convolution's left factor, the pre-norm `z`).
    pub(crate) fn forward(
        &self,
        x: &[f32],
        (b, t): (usize, usize),
        film: Option<&[f32]>,
        tape: &mut Tape,
    ) -> Vec<f32> {
        let z = self.conv.forward(x, (b, t), false, tape);
        tape.keep_copy(&z);
        block_tail(z, &self.params, film, (t, self.conv.c_out), self.groups)
    }
}

impl DenseRes {
    /// `x` `[B, T, C_in]`, `mish_g` `[B, cond_dim]` → `[B, T, C_out]`. Saves block0's
    /// activations, the FiLM rows, block1's, then the residual convolution's.
    fn forward(
        &self,
        x: &[f32],
        (b, t): (usize, usize),
        mish_g: &[f32],
        tape: &mut Tape,
    ) -> Vec<f32> {
        let film = self.cond.forward(mish_g, b);
        let h = self.block0.forward(x, (b, t), Some(&film), tape);
        tape.keep(film);
        let mut h = self.block1.forward(&h, (b, t), None, tape);
        match &self.residual {
            Some(r) => {
                let rx = r.forward(x, (b, t), true, tape);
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
    /// The same network with every convolution weight also held transposed, for sampling: each
    /// convolution's GEMM then reads its weight as it lies instead of packing it first
    /// (measured in BENCHMARKS, *Diffusion policy*), with the same bits out. The linear layers
    /// keep one form: their products have one row per sample, and at batch 1 the kernel's
    /// vector path sums in another order for the other layout. A weight changed afterwards
    /// through `weight_buffers_mut` (`param_map.rs`) drops its copy, so a stale one is never used.
    pub(crate) fn with_sampling_layout(mut self) -> Self {
        fn res(r: &mut DenseRes) {
            r.block0.conv.fill_sampling_layout();
            r.block1.conv.fill_sampling_layout();
            if let Some(c) = &mut r.residual {
                c.fill_sampling_layout();
            }
        }
        for l in self.down.iter_mut().chain(self.up.iter_mut()) {
            res(&mut l.res1);
            res(&mut l.res2);
            if let Some(c) = &mut l.resample {
                c.fill_sampling_layout();
            }
        }
        for r in &mut self.mid {
            res(r);
        }
        self.final_block.conv.fill_sampling_layout();
        self.final_conv.fill_sampling_layout();
        self
    }

    /// `ε̂` `[B, T, D_a]` for `x` `[B, T, D_a]` (channels last), diffusion steps `t` `[B]` and the
    /// global conditioning `cond` `[B, global_cond_dim]` — the candle model's
    /// `forward_channels_last`. Shapes are the caller's contract (the policy sizes them).
    ///
    /// # Panics
    /// If a length does not match the configuration.
    pub fn forward(&self, x: &[f32], b: usize, t: &[f32], cond: &[f32]) -> Vec<f32> {
        self.forward_taped(x, b, t, cond, &mut Tape::off())
    }

    /// [`DenseUnet::forward`], saving what the backward pass needs on `tape`: the step
    /// embedding, the first step layer's output before and after Mish, the conditioning
    /// before Mish (and after, as `tape.mg`), then every layer's activations in order.
    pub(crate) fn forward_taped(
        &self,
        x: &[f32],
        b: usize,
        t: &[f32],
        cond: &[f32],
        tape: &mut Tape,
    ) -> Vec<f32> {
        let cfg = &self.cfg;
        let (da, gc, dsed) = (
            cfg.input_dim,
            cfg.global_cond_dim,
            cfg.diffusion_step_embed_dim,
        );
        assert_eq!(t.len(), b, "dense unet timesteps");
        assert_eq!(cond.len(), b * gc, "dense unet conditioning");
        assert!(b > 0 && x.len().is_multiple_of(b * da), "dense unet input");
        let horizon = x.len() / (b * da);
        // Diffusion-step embedding → MLP, concatenated with the conditioning, then Mish.
        let half = dsed / 2;
        let scale = (10_000f64).ln() / (half.max(2) - 1) as f64;
        let freqs: Vec<f32> = (0..half)
            .map(|i| (-(i as f64) * scale).exp() as f32)
            .collect();
        let mut emb = Vec::with_capacity(b * dsed);
        for &ti in t {
            emb.extend(freqs.iter().map(|&f| (ti * f).sin()));
            emb.extend(freqs.iter().map(|&f| (ti * f).cos()));
        }
        let mut e1 = self.step1.forward(&emb, b);
        tape.keep(emb);
        tape.keep_copy(&e1);
        mish_in_place(&mut e1);
        let e2 = self.step2.forward(&e1, b);
        tape.keep(e1);
        let cd = dsed + gc;
        let mut mg = Vec::with_capacity(b * cd);
        for i in 0..b {
            mg.extend_from_slice(&e2[i * dsed..(i + 1) * dsed]);
            mg.extend_from_slice(&cond[i * gc..(i + 1) * gc]);
        }
        tape.keep_copy(&mg);
        mish_in_place(&mut mg);
        if tape.on {
            tape.mg = mg.clone();
        }

        let mut h = x.to_vec();
        let (mut tt, mut c) = (horizon, da);
        let mut skips: Vec<(Vec<f32>, usize)> = Vec::with_capacity(self.down.len());
        for lvl in &self.down {
            h = lvl.res1.forward(&h, (b, tt), &mg, tape);
            h = lvl.res2.forward(&h, (b, tt), &mg, tape);
            c = lvl.res2.c_out();
            let down = lvl
                .resample
                .as_ref()
                .map(|d| (d.forward(&h, (b, tt), true, tape), tt.div_ceil(d.stride)));
            skips.push((std::mem::take(&mut h), c));
            if let Some((hd, td)) = down {
                (h, tt) = (hd, td);
            } else {
                h = skips.last().expect("just pushed").0.clone();
            }
        }
        for r in &self.mid {
            h = r.forward(&h, (b, tt), &mg, tape);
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
            h = lvl.res1.forward(&cat, (b, tt), &mg, tape);
            h = lvl.res2.forward(&h, (b, tt), &mg, tape);
            c = lvl.res2.c_out();
            if let Some(u) = &lvl.resample {
                // Nearest 2× up-sampling, then the kernel-3 convolution.
                let mut up = Vec::with_capacity(2 * h.len());
                for row in h.chunks_exact(c) {
                    up.extend_from_slice(row);
                    up.extend_from_slice(row);
                }
                tt *= 2;
                h = u.forward(&up, (b, tt), true, tape);
            }
        }
        let h = self.final_block.forward(&h, (b, tt), None, tape);
        self.final_conv.forward(&h, (b, tt), true, tape)
    }
}

#[cfg(test)]
mod tests {
    use super::{exp_poly, mish_in_place};

    /// Law: the polynomial `exp` is within 4 ulp (relative 5e-7) of the f64 `exp` on
    /// [−87, 88], and Mish built on it matches `x·tanh(ln(1 + eˣ))` in f64 to 1e-6 relative
    /// (absolute near 0), including the capped tail above 20 and the far negative side.
    #[test]
    fn polynomial_exp_and_mish_match_f64() {
        let mut worst = 0f64;
        for i in 0..175_000 {
            let x = (-87.0 + i as f64 * 1e-3) as f32;
            let want = (x as f64).exp();
            worst = worst.max(((exp_poly(x) as f64) - want).abs() / want);
        }
        assert!(worst < 5e-7, "exp_poly relative error {worst:e}");
        let xs: Vec<f32> = (0..=4_000).map(|i| -100.0 + i as f32 * 0.05).collect();
        let mut ys = xs.clone();
        mish_in_place(&mut ys);
        for (&x, &y) in xs.iter().zip(&ys) {
            let x = x as f64;
            let want = x * (1.0 + x.exp()).ln().tanh();
            assert!(
                (y as f64 - want).abs() <= 1e-6 * want.abs().max(1e-3),
                "mish({x}) = {y}, want {want}"
            );
        }
    }
}
