//! Fused CPU operators with hand-written backward passes: Mish and channels-last group norm.
//!
//! candle's composed versions of these build many intermediate tensors (Mish = 5 ops, group
//! norm ≈ 10), and their backward passes dominate a training step. Each operator here is one
//! pass over the data forward and one (Mish) or two (group norm) passes backward, parallel over
//! the batch with rayon.
//!
//! - Mish: `y = x·tanh(softplus(x))`, `dy/dx = tanh(sp) + x·sigmoid(x)·(1 − tanh²(sp))`, both
//!   evaluated with a single `exp` (see `mish_parts`).
//! - im2col for the channels-last convolution, and its adjoint col2im as the backward pass.
//! - Group norm over `[B, T, C]` (channels last) with `G` groups, no affine part: for each
//!   `(b, g)`, `y = (x − μ)·r` with `μ`, `σ²` over the `T·C/G` entries and `r = 1/√(σ² + ε)`;
//!   backward `dx = r·(dy − mean(dy) − y·mean(dy·y))` over the same entries.
//! - The U-Net block's whole tail after the convolution's GEMM, as one operator
//!   ([`bias_norm_mish_film`]): `y = s ⊙ Mish(γ ⊙ GN(z + b) + β) + f` (conv bias `b`, group-norm
//!   affine `γ, β`, optional FiLM scale `s` and shift `f` per sample and channel): one pass forward
//!   (after the group statistics) instead of six candle ops, two passes backward.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Shape, Tensor};
use rayon::prelude::*;

/// Below this many elements the elementwise kernels run on the calling thread.
const PAR_CHUNK: usize = 1 << 14;

/// Runs `f` on a worker of rayon's global pool (inline when already on one).
///
/// A whole forward (or training step) runs there, so the many small rayon calls inside it
/// (this module's kernels at batch 1, GEMMs below gemm's threading threshold) run inline on
/// that worker instead of each handing off to the pool and blocking the calling thread on a
/// latch: one hand-off per forward instead of one per operator.
pub(crate) fn on_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    rayon::scope(|_| f())
}

fn f32_slice<'a>(
    s: &'a CpuStorage,
    l: &Layout,
    op: &'static str,
) -> candle_core::Result<&'a [f32]> {
    let data = match s {
        CpuStorage::F32(v) => v.as_slice(),
        _ => candle_core::bail!("{op}: only f32 is supported"),
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("{op}: input must be contiguous"),
    }
}

/// `(tanh(softplus(x)), d tanh(softplus(x))/dx)` with one `exp`: with `e = eˣ` and
/// `n = e(e + 2)`, `tanh(ln(1 + e)) = n/(n + 2)` and its derivative is `4e(e + 1)/(n + 2)²`.
/// Above `x = 20` the tangent is 1 to f32 precision (and `e²` would overflow near 44).
#[inline]
pub(crate) fn mish_parts(x: f32) -> (f32, f32) {
    if x > 20.0 {
        return (1.0, 0.0);
    }
    let e = x.exp();
    let n = e * (e + 2.0);
    let d = n + 2.0;
    (n / d, 4.0 * e * (e + 1.0) / (d * d))
}

struct Mish;
struct MishBwd;

impl CustomOp1 for Mish {
    fn name(&self) -> &'static str {
        "resdock-mish"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, "mish")?;
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(PAR_CHUNK)
            .zip(x.par_chunks(PAR_CHUNK))
            .for_each(|(yc, xc)| {
                for (o, &v) in yc.iter_mut().zip(xc) {
                    *o = v * mish_parts(v).0;
                }
            });
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }
    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let g = grad.contiguous()?;
        Ok(Some(arg.apply_op2_no_bwd(&g, &MishBwd)?))
    }
}

impl CustomOp2 for MishBwd {
    fn name(&self) -> &'static str {
        "resdock-mish-bwd"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, "mish-bwd x")?;
        let g = f32_slice(s2, l2, "mish-bwd grad")?;
        let mut dx = vec![0f32; x.len()];
        dx.par_chunks_mut(PAR_CHUNK)
            .zip(x.par_chunks(PAR_CHUNK).zip(g.par_chunks(PAR_CHUNK)))
            .for_each(|(dc, (xc, gc))| {
                for ((o, &v), &gv) in dc.iter_mut().zip(xc).zip(gc) {
                    let (tsp, dtsp) = mish_parts(v);
                    *o = gv * (tsp + v * dtsp);
                }
            });
        Ok((CpuStorage::F32(dx), l1.shape().clone()))
    }
}

/// Mish activation `x·tanh(softplus(x))`, elementwise, with a fused backward pass.
pub(crate) fn mish(x: &Tensor) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1(Mish)
}

struct GroupNormCl {
    groups: usize,
    eps: f64,
}
struct GroupNormClBwd {
    groups: usize,
    eps: f64,
}

/// Per-(b, g) mean and reciprocal std of a `[T, C]` slab.
fn group_stats(x: &[f32], t: usize, c: usize, groups: usize, eps: f64) -> Vec<(f32, f32)> {
    let cg = c / groups;
    let mut s = vec![0f64; groups];
    let mut s2 = vec![0f64; groups];
    for row in x.chunks_exact(c).take(t) {
        for (g, seg) in row.chunks_exact(cg).enumerate() {
            let (mut a, mut b) = (0f64, 0f64);
            for &v in seg {
                a += v as f64;
                b += (v as f64) * (v as f64);
            }
            s[g] += a;
            s2[g] += b;
        }
    }
    let n = (t * cg) as f64;
    (0..groups)
        .map(|g| {
            let mean = s[g] / n;
            let var = (s2[g] / n - mean * mean).max(0.0);
            (mean as f32, (1.0 / (var + eps).sqrt()) as f32)
        })
        .collect()
}

fn gn_dims(
    shape: &Shape,
    groups: usize,
    op: &'static str,
) -> candle_core::Result<(usize, usize, usize)> {
    let d = shape.dims();
    if d.len() != 3 || d[2] % groups != 0 || d[1] == 0 {
        candle_core::bail!("{op}: expected [B, T, C] with C divisible by {groups}, got {d:?}");
    }
    Ok((d[0], d[1], d[2]))
}

impl CustomOp1 for GroupNormCl {
    fn name(&self) -> &'static str {
        "resdock-group-norm-cl"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, "group_norm")?;
        let (_b, t, c) = gn_dims(l.shape(), self.groups, "group_norm")?;
        let cg = c / self.groups;
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(t * c)
            .zip(x.par_chunks(t * c))
            .for_each(|(yb, xb)| {
                let st = group_stats(xb, t, c, self.groups, self.eps);
                for (yr, xr) in yb.chunks_exact_mut(c).zip(xb.chunks_exact(c)) {
                    for (g, (ys, xs)) in
                        yr.chunks_exact_mut(cg).zip(xr.chunks_exact(cg)).enumerate()
                    {
                        let (m, r) = st[g];
                        for (o, &v) in ys.iter_mut().zip(xs) {
                            *o = (v - m) * r;
                        }
                    }
                }
            });
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }
    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let g = grad.contiguous()?;
        Ok(Some(arg.apply_op2_no_bwd(
            &g,
            &GroupNormClBwd {
                groups: self.groups,
                eps: self.eps,
            },
        )?))
    }
}

impl CustomOp2 for GroupNormClBwd {
    fn name(&self) -> &'static str {
        "resdock-group-norm-cl-bwd"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, "group_norm-bwd x")?;
        let dy = f32_slice(s2, l2, "group_norm-bwd grad")?;
        let (_b, t, c) = gn_dims(l1.shape(), self.groups, "group_norm-bwd")?;
        let groups = self.groups;
        let cg = c / groups;
        let n = (t * cg) as f64;
        let mut dx = vec![0f32; x.len()];
        dx.par_chunks_mut(t * c)
            .zip(x.par_chunks(t * c).zip(dy.par_chunks(t * c)))
            .for_each(|(db, (xb, gb))| {
                let st = group_stats(xb, t, c, groups, self.eps);
                let mut mg = vec![0f64; groups];
                let mut mgy = vec![0f64; groups];
                for (xr, gr) in xb.chunks_exact(c).zip(gb.chunks_exact(c)) {
                    for g in 0..groups {
                        let (m, r) = st[g];
                        let (mut a, mut b) = (0f64, 0f64);
                        for i in g * cg..(g + 1) * cg {
                            let y = (xr[i] - m) * r;
                            a += gr[i] as f64;
                            b += (gr[i] * y) as f64;
                        }
                        mg[g] += a;
                        mgy[g] += b;
                    }
                }
                let mg: Vec<f32> = mg.iter().map(|v| (v / n) as f32).collect();
                let mgy: Vec<f32> = mgy.iter().map(|v| (v / n) as f32).collect();
                for ((dr, xr), gr) in db
                    .chunks_exact_mut(c)
                    .zip(xb.chunks_exact(c))
                    .zip(gb.chunks_exact(c))
                {
                    for g in 0..groups {
                        let (m, r) = st[g];
                        for i in g * cg..(g + 1) * cg {
                            let y = (xr[i] - m) * r;
                            dr[i] = r * (gr[i] - mg[g] - y * mgy[g]);
                        }
                    }
                }
            });
        Ok((CpuStorage::F32(dx), l1.shape().clone()))
    }
}

/// im2col of channels-last `[B, T, C]` for an odd kernel `k` with zero padding `k/2` and
/// stride `s`: `[B·T_out, C·k]`, row `(b, t)` column `c·k + j` = `x[b, s·t + j − k/2, c]`
/// (zero outside `0 … T−1`), `T_out = ⌈T/s⌉`.
struct Im2Col {
    kernel: usize,
    stride: usize,
}
struct Col2Im {
    kernel: usize,
    stride: usize,
    t_in: usize,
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

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "resdock-im2col"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, "im2col")?;
        let (b, t, c) = l.shape().dims3()?;
        let (k, st) = (self.kernel, self.stride);
        let to = t.div_ceil(st);
        let mut out = vec![0f32; b * to * k * c];
        im2col_into(x, (b, t, c), k, st, &mut out);
        Ok((CpuStorage::F32(out), Shape::from((b * to, k * c))))
    }
    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let (b, t, c) = arg.dims3()?;
        let g = grad
            .contiguous()?
            .reshape((b, t.div_ceil(self.stride), self.kernel * c))?;
        Ok(Some(g.apply_op1_no_bwd(&Col2Im {
            kernel: self.kernel,
            stride: self.stride,
            t_in: t,
        })?))
    }
}

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "resdock-col2im"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let g = f32_slice(s, l, "col2im")?;
        let (b, to, kc) = l.shape().dims3()?;
        let (k, st, t) = (self.kernel, self.stride, self.t_in);
        let c = kc / k;
        let p = k / 2;
        let mut out = vec![0f32; b * t * c];
        out.par_chunks_mut(t * c)
            .zip(g.par_chunks(to * kc))
            .for_each(|(xb, gb)| {
                for (i, row) in gb.chunks_exact(kc).enumerate() {
                    let (j0, j1) = taps_in_range(st * i, k, t);
                    for j in j0..j1 {
                        let src = st * i + j - p;
                        let xr = &mut xb[src * c..(src + 1) * c];
                        for (o, d) in xr.iter_mut().zip(row.chunks_exact(k)) {
                            *o += d[j];
                        }
                    }
                }
            });
        Ok((CpuStorage::F32(out), Shape::from((b, t, c))))
    }
}

/// The im2col kernel on slices: `x` `[B, T, C]` → `out` `[B·T_out, C·K]` (every entry
/// written, padding included), `T_out = ⌈T/stride⌉`.
///
/// # Panics
/// If `x` or `out` has the wrong length (callers size them from the same dimensions).
pub(crate) fn im2col_into(
    x: &[f32],
    (b, t, c): (usize, usize, usize),
    k: usize,
    st: usize,
    out: &mut [f32],
) {
    let p = k / 2;
    let to = t.div_ceil(st);
    assert_eq!(x.len(), b * t * c, "im2col input");
    assert_eq!(out.len(), b * to * k * c, "im2col output");
    out.par_chunks_mut(to * k * c)
        .zip(x.par_chunks(t * c))
        .for_each(|(ob, xb)| {
            for (i, row) in ob.chunks_exact_mut(k * c).enumerate() {
                let (j0, j1) = taps_in_range(st * i, k, t);
                if j0 > 0 || j1 < k {
                    row.fill(0.0);
                }
                for j in j0..j1 {
                    let src = st * i + j - p;
                    // One contiguous input row scattered to column c·k + j.
                    for (d, &v) in row.chunks_exact_mut(k).zip(&xb[src * c..(src + 1) * c]) {
                        d[j] = v;
                    }
                }
            }
        });
}

/// The im2col matrix `[B·T_out, C·K]` (column `c·K + j`: channel-major, tap-minor, the order of
/// a PyTorch conv weight `[C_out, C_in, K]` flattened to `[C_out, C_in·K]`) of channels-last `x` `[B, T, C]` (odd `kernel`, "same"
/// zero padding, `stride` ≥ 1), with its adjoint (col2im) as the backward pass.
pub(crate) fn im2col(x: &Tensor, kernel: usize, stride: usize) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1(Im2Col { kernel, stride })
}

/// Group norm without affine part over channels-last `[B, T, C]`, `groups` groups of
/// `C/groups` adjacent channels, variance `ε` = `eps`.
pub(crate) fn group_norm_cl(x: &Tensor, groups: usize, eps: f64) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1(GroupNormCl { groups, eps })
}

/// Fused `y = s ⊙ Mish(γ ⊙ GN(z + b) + β) + f` over channels-last `[B, T, C]`.
/// Inputs: `z` `[B, T, C]`, `params` `[3, C]` = rows `(b, γ, β)`, and (FiLM only) `film`
/// `[B, 2C]` = `(s | f)` per sample (the layout of the FiLM linear's output).
struct BiasNormMishFilm {
    groups: usize,
    eps: f64,
}
/// Backward of [`BiasNormMishFilm`]; packs `[dz (B·T·C) | dfilm (B·2C) | per-sample dparams
/// (B·3C) | dparams (3C)]` into one flat output.
struct BiasNormMishFilmBwd {
    groups: usize,
    eps: f64,
}

/// Per-channel `(A_c, B_c, μ_g(c), r_g(c))` of one sample with `GN(z + b)·γ + β = z·A + B`.
fn bnmf_coefficients(
    z: &[f32],
    t: usize,
    c: usize,
    groups: usize,
    eps: f64,
    p: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let cg = c / groups;
    let (bias, gamma, beta) = (&p[..c], &p[c..2 * c], &p[2 * c..3 * c]);
    let mut s = vec![0f64; groups];
    let mut s2 = vec![0f64; groups];
    for row in z.chunks_exact(c).take(t) {
        for g in 0..groups {
            // f32 within one row's segment (C/G values), f64 across rows.
            let (mut a, mut q) = (0f32, 0f32);
            for (&v, &bv) in row[g * cg..(g + 1) * cg]
                .iter()
                .zip(&bias[g * cg..(g + 1) * cg])
            {
                let u = v + bv;
                a += u;
                q += u * u;
            }
            s[g] += a as f64;
            s2[g] += q as f64;
        }
    }
    let n = (t * cg) as f64;
    let (mut ca, mut cb, mut mu, mut rr) =
        (vec![0f32; c], vec![0f32; c], vec![0f32; c], vec![0f32; c]);
    for g in 0..groups {
        let mean = s[g] / n;
        let var = (s2[g] / n - mean * mean).max(0.0);
        let (m, r) = (mean as f32, (1.0 / (var + eps).sqrt()) as f32);
        for ch in g * cg..(g + 1) * cg {
            mu[ch] = m;
            rr[ch] = r;
            ca[ch] = r * gamma[ch];
            cb[ch] = (bias[ch] - m) * r * gamma[ch] + beta[ch];
        }
    }
    (ca, cb, mu, rr)
}

fn bnmf_dims(
    z: &Layout,
    p: &Layout,
    film: Option<&Layout>,
    groups: usize,
) -> candle_core::Result<(usize, usize, usize)> {
    let (b, t, c) = gn_dims(z.shape(), groups, "bias_norm_mish_film")?;
    if p.shape().dims() != [3, c] {
        candle_core::bail!(
            "bias_norm_mish_film: params must be [3, {c}], got {:?}",
            p.shape()
        );
    }
    if let Some(f) = film {
        if f.shape().dims() != [b, 2 * c] {
            candle_core::bail!(
                "bias_norm_mish_film: film must be [{b}, {}], got {:?}",
                2 * c,
                f.shape()
            );
        }
    }
    Ok((b, t, c))
}

impl BiasNormMishFilm {
    fn fwd(
        &self,
        z: &[f32],
        p: &[f32],
        film: Option<&[f32]>,
        (b, t, c): (usize, usize, usize),
    ) -> Vec<f32> {
        let mut y = vec![0f32; b * t * c];
        y.par_chunks_mut(t * c)
            .zip(z.par_chunks(t * c))
            .enumerate()
            .for_each(|(bi, (yb, zb))| {
                let (ca, cb, _, _) = bnmf_coefficients(zb, t, c, self.groups, self.eps, p);
                let sf = film.map(|f| f[bi * 2 * c..(bi + 1) * 2 * c].split_at(c));
                for (yr, zr) in yb.chunks_exact_mut(c).zip(zb.chunks_exact(c)) {
                    for ch in 0..c {
                        let a = zr[ch] * ca[ch] + cb[ch];
                        yr[ch] = a * mish_parts(a).0;
                    }
                    if let Some((sc, sh)) = sf {
                        for ((o, &s), &f) in yr.iter_mut().zip(sc).zip(sh) {
                            *o = *o * s + f;
                        }
                    }
                }
            });
        y
    }
}

impl CustomOp2 for BiasNormMishFilm {
    fn name(&self) -> &'static str {
        "resdock-bias-norm-mish"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let dims = bnmf_dims(l1, l2, None, self.groups)?;
        let z = f32_slice(s1, l1, "bias_norm_mish z")?;
        let p = f32_slice(s2, l2, "bias_norm_mish params")?;
        Ok((
            CpuStorage::F32(self.fwd(z, p, None, dims)),
            l1.shape().clone(),
        ))
    }
    fn bwd(
        &self,
        z: &Tensor,
        p: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (dz, dp, _) = self.backward(z, p, None, grad)?;
        Ok((Some(dz), Some(dp)))
    }
}

impl CustomOp3 for BiasNormMishFilm {
    fn name(&self) -> &'static str {
        "resdock-bias-norm-mish-film"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let dims = bnmf_dims(l1, l2, Some(l3), self.groups)?;
        let z = f32_slice(s1, l1, "bias_norm_mish_film z")?;
        let p = f32_slice(s2, l2, "bias_norm_mish_film params")?;
        let f = f32_slice(s3, l3, "bias_norm_mish_film film")?;
        Ok((
            CpuStorage::F32(self.fwd(z, p, Some(f), dims)),
            l1.shape().clone(),
        ))
    }
    fn bwd(
        &self,
        z: &Tensor,
        p: &Tensor,
        film: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dz, dp, df) = self.backward(z, p, Some(film), grad)?;
        Ok((Some(dz), Some(dp), df))
    }
}

impl BiasNormMishFilm {
    /// `(dz, dparams, dfilm)` from one packed backward kernel.
    fn backward(
        &self,
        z: &Tensor,
        p: &Tensor,
        film: Option<&Tensor>,
        grad: &Tensor,
    ) -> candle_core::Result<(Tensor, Tensor, Option<Tensor>)> {
        let (b, t, c) = z.dims3()?;
        let g = grad.contiguous()?;
        let bwd = BiasNormMishFilmBwd {
            groups: self.groups,
            eps: self.eps,
        };
        let packed = match film {
            Some(f) => z.apply_op3_no_bwd(
                &g,
                &Tensor::cat(&[p.flatten_all()?, f.flatten_all()?], 0)?,
                &bwd,
            )?,
            None => z.apply_op3_no_bwd(&g, p, &bwd)?,
        };
        let n = b * t * c;
        let dz = packed.narrow(0, 0, n)?.reshape((b, t, c))?;
        let dp = packed.narrow(0, n + 5 * b * c, 3 * c)?.reshape((3, c))?;
        let df = match film {
            Some(_) => Some(packed.narrow(0, n, 2 * b * c)?.reshape((b, 2 * c))?),
            None => None,
        };
        Ok((dz, dp, df))
    }
}

impl CustomOp3 for BiasNormMishFilmBwd {
    fn name(&self) -> &'static str {
        "resdock-bias-norm-mish-film-bwd"
    }
    /// Inputs: `z` `[B, T, C]`, `dy` `[B, T, C]`, and `[3, C]` params, or `[3 + B, …]` =
    /// params then the FiLM rows flattened (`[3·C + B·2C]` elements), which selects FiLM.
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (b, t, c) = gn_dims(l1.shape(), self.groups, "bias_norm_mish_film-bwd")?;
        let z = f32_slice(s1, l1, "bias_norm_mish_film-bwd z")?;
        let dy = f32_slice(s2, l2, "bias_norm_mish_film-bwd grad")?;
        let pf = f32_slice(s3, l3, "bias_norm_mish_film-bwd params")?;
        if dy.len() != z.len() || !(pf.len() == 3 * c || pf.len() == 3 * c + 2 * b * c) {
            candle_core::bail!("bias_norm_mish_film-bwd: inconsistent input sizes");
        }
        let (p, film) = pf.split_at(3 * c);
        let film = (!film.is_empty()).then_some(film);
        let out = bias_norm_mish_film_backward(z, dy, p, film, (b, t, c), self.groups, self.eps);
        let n = b * t * c;
        Ok((CpuStorage::F32(out), Shape::from(n + 5 * b * c + 3 * c)))
    }
}

/// The backward pass of [`bias_norm_mish_film`] on slices: for `z` `[B, T, C]`, upstream `dy`
/// `[B, T, C]`, `params` `[3, C]` and `film` `[B, 2C]` (or none), one flat vector
/// `[dz (B·T·C) | dfilm (B·2C, zeros without FiLM) | per-sample partial sums (B·3C) |
/// dparams (3C)]`. Samples run in parallel on the current rayon pool.
pub(crate) fn bias_norm_mish_film_backward(
    z: &[f32],
    dy: &[f32],
    p: &[f32],
    film: Option<&[f32]>,
    (b, t, c): (usize, usize, usize),
    groups: usize,
    eps: f64,
) -> Vec<f32> {
    let cg = c / groups;
    let n = b * t * c;
    let mut out = vec![0f32; n + 5 * b * c + 3 * c];
    let (dz, rest) = out.split_at_mut(n);
    let (dfilm, rest) = rest.split_at_mut(2 * b * c);
    let (partial, dparams) = rest.split_at_mut(3 * b * c);
    let gamma = &p[c..2 * c];
    let count = (t * cg) as f32;
    dz.par_chunks_mut(t * c)
        .zip(dfilm.par_chunks_mut(2 * c))
        .zip(partial.par_chunks_mut(3 * c))
        .zip(z.par_chunks(t * c).zip(dy.par_chunks(t * c)))
        .enumerate()
        .for_each(|(bi, (((dzb, dfb), pb), (zb, gb)))| {
            let (ca, cb, mu, rr) = bnmf_coefficients(zb, t, c, groups, eps, p);
            let bias = &p[..c];
            let sc = film.map(|f| &f[bi * 2 * c..bi * 2 * c + c]);
            let (ds, df) = dfb.split_at_mut(c);
            let (dbias, rest) = pb.split_at_mut(c);
            let (dgamma, dbeta) = rest.split_at_mut(c);
            // Pass 1: dn = γ·Mish'(a)·s·dy into dz; parameter and FiLM sums; group sums.
            let mut s1 = vec![0f32; c];
            let mut s2 = vec![0f32; c];
            for ((dzr, zr), gr) in dzb
                .chunks_exact_mut(c)
                .zip(zb.chunks_exact(c))
                .zip(gb.chunks_exact(c))
            {
                for ch in 0..c {
                    let a = zr[ch] * ca[ch] + cb[ch];
                    let (tsp, dtsp) = mish_parts(a);
                    let dm = match sc {
                        Some(s) => {
                            ds[ch] += gr[ch] * a * tsp;
                            df[ch] += gr[ch];
                            gr[ch] * s[ch]
                        }
                        None => gr[ch],
                    };
                    let da = dm * (tsp + a * dtsp);
                    let nv = (zr[ch] + bias[ch] - mu[ch]) * rr[ch];
                    dgamma[ch] += da * nv;
                    dbeta[ch] += da;
                    let dn = da * gamma[ch];
                    dzr[ch] = dn;
                    s1[ch] += dn;
                    s2[ch] += dn * nv;
                }
            }
            let mut m1 = vec![0f32; c];
            let mut m2 = vec![0f32; c];
            for g in 0..groups {
                let r = g * cg..(g + 1) * cg;
                let a: f64 = s1[r.clone()].iter().map(|&v| v as f64).sum();
                let q: f64 = s2[r.clone()].iter().map(|&v| v as f64).sum();
                m1[r.clone()].fill(a as f32 / count);
                m2[r].fill(q as f32 / count);
            }
            // Pass 2: dz = r·(dn − mean(dn) − n·mean(dn·n)); the bias gradient sums it.
            for (dzr, zr) in dzb.chunks_exact_mut(c).zip(zb.chunks_exact(c)) {
                for ch in 0..c {
                    let nv = (zr[ch] + bias[ch] - mu[ch]) * rr[ch];
                    let du = rr[ch] * (dzr[ch] - m1[ch] - nv * m2[ch]);
                    dzr[ch] = du;
                    dbias[ch] += du;
                }
            }
        });
    let mut acc = vec![0f64; 3 * c];
    for pb in partial.chunks_exact(3 * c) {
        for (a, &v) in acc.iter_mut().zip(pb) {
            *a += v as f64;
        }
    }
    for (o, a) in dparams.iter_mut().zip(acc) {
        *o = a as f32;
    }
    out
}

/// The U-Net block tail `y = s ⊙ Mish(γ ⊙ GN(z + b) + β) + f` as one operator with a fused
/// backward pass: `z` `[B, T, C]` (a convolution's GEMM output, without bias), `params`
/// `[3, C]` = rows `(conv bias b, norm weight γ, norm bias β)`, `film` `None` (`s = 1, f = 0`)
/// or `[B, 2C]` = `(s | f)` per sample; group norm over `groups` groups, variance `ε` = `eps`.
pub(crate) fn bias_norm_mish_film(
    z: &Tensor,
    params: &Tensor,
    film: Option<&Tensor>,
    groups: usize,
    eps: f64,
) -> candle_core::Result<Tensor> {
    let op = BiasNormMishFilm { groups, eps };
    let (z, params) = (z.contiguous()?, params.contiguous()?);
    match film {
        Some(f) => z.apply_op3(&params, &f.contiguous()?, op),
        None => z.apply_op2(&params, op),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn reference_mish(x: &Tensor) -> Tensor {
        candle_nn::ops::mish(x).unwrap()
    }

    fn reference_gn(x: &Tensor, groups: usize) -> Tensor {
        // [B, T, C] → [B, C, T] → candle-nn's group norm with unit affine.
        let (b, t, c) = x.dims3().unwrap();
        let xt = x.transpose(1, 2).unwrap().contiguous().unwrap();
        let w = Tensor::ones(c, candle_core::DType::F32, x.device()).unwrap();
        let z = Tensor::zeros(c, candle_core::DType::F32, x.device()).unwrap();
        let gn = candle_nn::GroupNorm::new(w, z, c, groups, 1e-5).unwrap();
        use candle_core::Module;
        gn.forward(&xt)
            .unwrap()
            .transpose(1, 2)
            .unwrap()
            .contiguous()
            .unwrap()
            .reshape((b, t, c))
            .unwrap()
    }

    use crate::max_abs_diff;

    /// Fused Mish equals candle-nn's composed Mish, forward and gradient (autograd of the formula).
    #[test]
    fn mish_matches_reference_forward_and_backward() {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&(Tensor::randn(0f32, 3.0, (5, 7, 16), &dev).unwrap())).unwrap();
        let w = Tensor::randn(0f32, 1.0, (5, 7, 16), &dev).unwrap();
        let y1 = mish(x.as_tensor()).unwrap();
        let y2 = reference_mish(x.as_tensor());
        assert!(max_abs_diff(&y1, &y2) < 1e-5);
        let g1 = (y1 * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let g2 = (y2 * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let d = max_abs_diff(
            g1.get(x.as_tensor()).unwrap(),
            g2.get(x.as_tensor()).unwrap(),
        );
        assert!(d < 1e-4, "mish grad diff {d}");
        // Large inputs stay finite (softplus is computed stably).
        let big = Tensor::new(&[-100f32, 100.0, 0.0], &dev).unwrap();
        let v = mish(&big).unwrap().to_vec1::<f32>().unwrap();
        assert!(v.iter().all(|x| x.is_finite()));
        assert!((v[1] - 100.0).abs() < 1e-4 && v[0].abs() < 1e-6);
    }

    /// Fused channels-last group norm equals candle-nn's GroupNorm, forward and gradient.
    #[test]
    fn group_norm_matches_reference_forward_and_backward() {
        let dev = Device::Cpu;
        for &(b, t, c, g) in &[
            (3usize, 8usize, 16usize, 8usize),
            (2, 5, 24, 4),
            (1, 1, 8, 8),
        ] {
            let x0 = (Tensor::randn(0f32, 2.0, (b, t, c), &dev).unwrap() + 0.5).unwrap();
            let x = Var::from_tensor(&x0).unwrap();
            let w = Tensor::randn(0f32, 1.0, (b, t, c), &dev).unwrap();
            let y1 = group_norm_cl(x.as_tensor(), g, 1e-5).unwrap();
            let y2 = reference_gn(x.as_tensor(), g);
            assert!(max_abs_diff(&y1, &y2) < 1e-4, "gn fwd {b} {t} {c} {g}");
            let g1 = (y1 * &w).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (y2 * &w).unwrap().sum_all().unwrap().backward().unwrap();
            let d = max_abs_diff(
                g1.get(x.as_tensor()).unwrap(),
                g2.get(x.as_tensor()).unwrap(),
            );
            assert!(d < 1e-3, "gn grad diff {d} for {b} {t} {c} {g}");
        }
    }

    /// im2col's backward is its adjoint: ⟨im2col(x), g⟩ = ⟨x, col2im(g)⟩ (checked via autograd
    /// of the inner product against candle's own pad/narrow/cat composition).
    #[test]
    fn im2col_backward_is_adjoint() {
        let dev = Device::Cpu;
        for &(k, s, t) in &[(5usize, 1usize, 8usize), (3, 2, 8), (3, 2, 7), (1, 1, 4)] {
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (2, t, 3), &dev).unwrap()).unwrap();
            let cols = im2col(x.as_tensor(), k, s).unwrap();
            let to = t.div_ceil(s);
            assert_eq!(cols.dims(), &[2 * to, k * 3]);
            // Reference: zero-pad, gather every tap with candle ops.
            let p = k / 2;
            let xp = x.as_tensor().pad_with_zeros(1, p, p + s).unwrap();
            let mut rows = vec![];
            for i in 0..to {
                let taps: Vec<Tensor> = (0..k)
                    .map(|j| xp.narrow(1, s * i + j, 1).unwrap())
                    .collect();
                // [2, 1, C, K] → column c·K + j.
                rows.push(
                    Tensor::stack(&taps, 3)
                        .unwrap()
                        .reshape((2, 1, 3 * k))
                        .unwrap(),
                );
            }
            let reference = Tensor::cat(&rows, 1)
                .unwrap()
                .reshape((2 * to, k * 3))
                .unwrap();
            let d = (&cols - &reference)
                .unwrap()
                .abs()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert_eq!(d, 0.0);
            let w = Tensor::randn(0f32, 1.0, (2 * to, k * 3), &dev).unwrap();
            let g1 = (cols * &w).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (reference * &w)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let d = max_abs_diff(
                g1.get(x.as_tensor()).unwrap(),
                g2.get(x.as_tensor()).unwrap(),
            );
            assert!(d < 1e-5, "col2im diff {d}");
        }
    }

    /// A shape that does not divide into groups is an error, not a panic.
    #[test]
    fn group_norm_bad_shape_errors() {
        let x = Tensor::zeros((2, 4, 10), candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(group_norm_cl(&x, 8, 1e-5).is_err());
    }
}
