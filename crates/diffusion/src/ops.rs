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

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Shape, Tensor};
use rayon::prelude::*;

/// Below this many elements the elementwise kernels run on the calling thread.
const PAR_CHUNK: usize = 1 << 14;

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
fn mish_parts(x: f32) -> (f32, f32) {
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
/// stride `s`: `[B·T_out, k·C]`, row `(b, t)` column `j·C + c` = `x[b, s·t + j − k/2, c]`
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

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "resdock-im2col"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, "im2col")?;
        let (b, t, c) = l.shape().dims3()?;
        let (k, st) = (self.kernel, self.stride);
        let p = (k / 2) as isize;
        let to = t.div_ceil(st);
        let mut out = vec![0f32; b * to * k * c];
        out.par_chunks_mut(to * k * c)
            .zip(x.par_chunks(t * c))
            .for_each(|(ob, xb)| {
                for (i, row) in ob.chunks_exact_mut(k * c).enumerate() {
                    for j in 0..k {
                        let src = (st * i) as isize + j as isize - p;
                        if src >= 0 && (src as usize) < t {
                            let src = src as usize;
                            row[j * c..(j + 1) * c].copy_from_slice(&xb[src * c..(src + 1) * c]);
                        }
                    }
                }
            });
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
        let p = (k / 2) as isize;
        let mut out = vec![0f32; b * t * c];
        out.par_chunks_mut(t * c)
            .zip(g.par_chunks(to * kc))
            .for_each(|(xb, gb)| {
                for (i, row) in gb.chunks_exact(kc).enumerate() {
                    for j in 0..k {
                        let dst = (st * i) as isize + j as isize - p;
                        if dst >= 0 && (dst as usize) < t {
                            let dst = dst as usize;
                            for (o, &v) in xb[dst * c..(dst + 1) * c]
                                .iter_mut()
                                .zip(&row[j * c..(j + 1) * c])
                            {
                                *o += v;
                            }
                        }
                    }
                }
            });
        Ok((CpuStorage::F32(out), Shape::from((b, t, c))))
    }
}

/// The im2col matrix `[B·T_out, K·C]` of channels-last `x` `[B, T, C]` (odd `kernel`, "same"
/// zero padding, `stride` ≥ 1), with its adjoint (col2im) as the backward pass.
pub(crate) fn im2col(x: &Tensor, kernel: usize, stride: usize) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1(Im2Col { kernel, stride })
}

/// Group norm without affine part over channels-last `[B, T, C]`, `groups` groups of
/// `C/groups` adjacent channels, variance `ε` = `eps`.
pub(crate) fn group_norm_cl(x: &Tensor, groups: usize, eps: f64) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1(GroupNormCl { groups, eps })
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

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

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
                rows.push(Tensor::cat(&taps, 2).unwrap());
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
