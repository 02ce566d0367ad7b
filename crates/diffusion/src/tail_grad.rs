//! The backward pass of the dense U-Net's block tail `y = s ⊙ Mish(γ ⊙ GN(z + b) + β) + f`
//! (`dense.rs`'s `block_tail`), fused into one kernel, and Mish's derivative.
//!
//! Per sample, two passes over its `[T, C]` rows: (1) `dn = γ·Mish'(a)·s·dy` with the parameter
//! and FiLM sums, (2) the group-norm adjoint `dz = r·(dn − mean(dn) − n·mean(dn·n))`. Each
//! pass runs its row as loops over the channels: the `exp`s first (libm's, one at a time), then
//! the arithmetic, which the compiler vectorises (for AVX2 where the CPU has it, checked at run
//! time). Every sum runs over the rows in order for each channel, as the scalar loop summed
//! it, so the gradients are that loop's to the bit (tested against it below).

use rayon::prelude::*;

/// `(tanh(softplus(x)), d tanh(softplus(x))/dx)` from `e = eˣ`: with `n = e(e + 2)`,
/// `tanh(ln(1 + e)) = n/(n + 2)` and its derivative is `4e(e + 1)/(n + 2)²`. Above `x = 20` the
/// tangent is 1 to f32 precision (and `e²` would overflow near 44), so `e` is not used there.
/// Branch-free: both values are computed and one is selected.
#[inline(always)]
fn mish_parts_from_exp(x: f32, e: f32) -> (f32, f32) {
    let n = e * (e + 2.0);
    let d = n + 2.0;
    let (tsp, dtsp) = (n / d, 4.0 * e * (e + 1.0) / (d * d));
    if x > 20.0 {
        (1.0, 0.0)
    } else {
        (tsp, dtsp)
    }
}

/// `Mish'(x) = tanh(softplus(x)) + x·d tanh(softplus(x))/dx`.
pub(crate) fn mish_grad(x: f32) -> f32 {
    let (tsp, dtsp) = mish_parts_from_exp(x, x.exp());
    tsp + x * dtsp
}

/// Per-channel `(A_c, B_c, μ_g(c), r_g(c))` of one sample with `GN(z + b)·γ + β = z·A + B`.
fn block_tail_coefficients(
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

/// The backward pass of the block tail `y = s ⊙ Mish(γ ⊙ GN(z + b) + β) + f` (`params`
/// `[3, C]` = rows `(b, γ, β)`, `film` `[B, 2C]` = `(s | f)` or none), for `z` `[B, T, C]` and
/// upstream `dy` `[B, T, C]`: one flat vector `[dz (B·T·C) | dfilm (B·2C, zeros without FiLM) |
/// per-sample partial sums (B·3C) | dparams (3C)]`. Samples run in parallel on the current rayon
/// pool (one thread inside a worker).
pub(crate) fn block_tail_backward(
    z: &[f32],
    dy: &[f32],
    p: &[f32],
    film: Option<&[f32]>,
    (b, t, c): (usize, usize, usize),
    groups: usize,
    eps: f64,
) -> Vec<f32> {
    let mut out = output_vector((b, t, c));
    let (dz, dfilm, partial, dparams) = split_output(&mut out, (b, t, c));
    dz.par_chunks_mut(t * c)
        .zip(dfilm.par_chunks_mut(2 * c))
        .zip(partial.par_chunks_mut(3 * c))
        .zip(z.par_chunks(t * c).zip(dy.par_chunks(t * c)))
        .enumerate()
        .for_each(|(bi, (((dzb, dfb), pb), (zb, gb)))| {
            let sc = film.map(|f| &f[bi * 2 * c..bi * 2 * c + c]);
            let sample = Sample {
                z: zb,
                dy: gb,
                scale: sc,
                params: p,
                t,
                c,
                groups,
                eps,
            };
            sample.backward(dzb, dfb, pb);
        });
    sum_partials(partial, dparams, c);
    out
}

/// The zeroed output vector of [`block_tail_backward`] for `(B, T, C)`.
fn output_vector((b, t, c): (usize, usize, usize)) -> Vec<f32> {
    vec![0f32; b * t * c + 5 * b * c + 3 * c]
}

/// `(dz, dfilm, partial sums, dparams)`: the parts of [`block_tail_backward`]'s output.
fn split_output(
    out: &mut [f32],
    (b, t, c): (usize, usize, usize),
) -> (&mut [f32], &mut [f32], &mut [f32], &mut [f32]) {
    let (dz, rest) = out.split_at_mut(b * t * c);
    let (dfilm, rest) = rest.split_at_mut(2 * b * c);
    let (partial, dparams) = rest.split_at_mut(3 * b * c);
    (dz, dfilm, partial, dparams)
}

/// `dparams = Σ_samples partial` (each sample's `[3C]` sums), in f64 in sample order.
fn sum_partials(partial: &[f32], dparams: &mut [f32], c: usize) {
    let mut acc = vec![0f64; 3 * c];
    for pb in partial.chunks_exact(3 * c) {
        for (a, &v) in acc.iter_mut().zip(pb) {
            *a += v as f64;
        }
    }
    for (o, a) in dparams.iter_mut().zip(acc) {
        *o = a as f32;
    }
}

/// One sample's inputs to the block tail's backward pass.
struct Sample<'a> {
    /// Pre-norm `z` `[T, C]`.
    z: &'a [f32],
    /// Upstream `dy` `[T, C]`.
    dy: &'a [f32],
    /// The FiLM scale `s` `[C]`, or none.
    scale: Option<&'a [f32]>,
    /// `(b, γ, β)` `[3, C]`.
    params: &'a [f32],
    t: usize,
    c: usize,
    groups: usize,
    eps: f64,
}

impl Sample<'_> {
    /// Writes `dz` `[T, C]`, `(ds | df)` `[2C]` (left zero without FiLM) and the sample's
    /// `(db | dγ | dβ)` `[3C]`, all zero on entry.
    fn backward(&self, dz: &mut [f32], dfilm: &mut [f32], partial: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked on the line above.
            unsafe { self.backward_avx2(dz, dfilm, partial) };
            return;
        }
        self.backward_body(dz, dfilm, partial);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn backward_avx2(&self, dz: &mut [f32], dfilm: &mut [f32], partial: &mut [f32]) {
        self.backward_body(dz, dfilm, partial)
    }

    #[inline(always)]
    fn backward_body(&self, dz: &mut [f32], dfilm: &mut [f32], partial: &mut [f32]) {
        let (t, c) = (self.t, self.c);
        let p = self.params;
        let (ca, cb, mu, rr) = block_tail_coefficients(self.z, t, c, self.groups, self.eps, p);
        let (bias, gamma) = (&p[..c], &p[c..2 * c]);
        let (mu, rr) = (&mu[..c], &rr[..c]);
        let (ds, df) = dfilm.split_at_mut(c);
        let (dbias, rest) = partial.split_at_mut(c);
        let (dgamma, dbeta) = rest.split_at_mut(c);
        let (dbias, dgamma, dbeta) = (&mut dbias[..c], &mut dgamma[..c], &mut dbeta[..c]);
        let (mut s1, mut s2) = (vec![0f32; c], vec![0f32; c]);
        let (mut a, mut e) = (vec![0f32; c], vec![0f32; c]);
        let (mut tsp, mut dtsp, mut dm) = (vec![0f32; c], vec![0f32; c], vec![0f32; c]);
        // Pass 1: dn = γ·Mish'(a)·s·dy into dz; parameter and FiLM sums; group sums.
        for ((dzr, zr), gr) in dz
            .chunks_exact_mut(c)
            .zip(self.z.chunks_exact(c))
            .zip(self.dy.chunks_exact(c))
        {
            for ch in 0..c {
                a[ch] = zr[ch] * ca[ch] + cb[ch];
            }
            for (e, &a) in e.iter_mut().zip(&a) {
                *e = a.exp();
            }
            for ch in 0..c {
                (tsp[ch], dtsp[ch]) = mish_parts_from_exp(a[ch], e[ch]);
            }
            match self.scale {
                Some(s) => {
                    let s = &s[..c];
                    for ch in 0..c {
                        ds[ch] += gr[ch] * a[ch] * tsp[ch];
                        df[ch] += gr[ch];
                        dm[ch] = gr[ch] * s[ch];
                    }
                }
                None => dm.copy_from_slice(gr),
            }
            for ch in 0..c {
                let da = dm[ch] * (tsp[ch] + a[ch] * dtsp[ch]);
                let nv = (zr[ch] + bias[ch] - mu[ch]) * rr[ch];
                dgamma[ch] += da * nv;
                dbeta[ch] += da;
                let dn = da * gamma[ch];
                dzr[ch] = dn;
                s1[ch] += dn;
                s2[ch] += dn * nv;
            }
        }
        let cg = c / self.groups;
        let count = (t * cg) as f32;
        let mut m1 = vec![0f32; c];
        let mut m2 = vec![0f32; c];
        for g in 0..self.groups {
            let r = g * cg..(g + 1) * cg;
            let a: f64 = s1[r.clone()].iter().map(|&v| v as f64).sum();
            let q: f64 = s2[r.clone()].iter().map(|&v| v as f64).sum();
            m1[r.clone()].fill(a as f32 / count);
            m2[r].fill(q as f32 / count);
        }
        // Pass 2: dz = r·(dn − mean(dn) − n·mean(dn·n)); the bias gradient sums it.
        for (dzr, zr) in dz.chunks_exact_mut(c).zip(self.z.chunks_exact(c)) {
            for ch in 0..c {
                let nv = (zr[ch] + bias[ch] - mu[ch]) * rr[ch];
                let du = rr[ch] * (dzr[ch] - m1[ch] - nv * m2[ch]);
                dzr[ch] = du;
                dbias[ch] += du;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The kernel as one scalar loop per channel, `exp` and Mish's branch inline: the form the
    /// vectorised kernel must give to the bit.
    fn block_tail_backward_scalar(
        z: &[f32],
        dy: &[f32],
        p: &[f32],
        film: Option<&[f32]>,
        (b, t, c): (usize, usize, usize),
        groups: usize,
        eps: f64,
    ) -> Vec<f32> {
        fn mish_parts(x: f32) -> (f32, f32) {
            if x > 20.0 {
                return (1.0, 0.0);
            }
            let e = x.exp();
            let n = e * (e + 2.0);
            let d = n + 2.0;
            (n / d, 4.0 * e * (e + 1.0) / (d * d))
        }
        let cg = c / groups;
        let mut out = output_vector((b, t, c));
        let (dz, dfilm, partial, dparams) = split_output(&mut out, (b, t, c));
        let gamma = &p[c..2 * c];
        let count = (t * cg) as f32;
        for bi in 0..b {
            let dzb = &mut dz[bi * t * c..(bi + 1) * t * c];
            let (zb, gb) = (
                &z[bi * t * c..(bi + 1) * t * c],
                &dy[bi * t * c..(bi + 1) * t * c],
            );
            let (ds, df) = dfilm[bi * 2 * c..(bi + 1) * 2 * c].split_at_mut(c);
            let pb = &mut partial[bi * 3 * c..(bi + 1) * 3 * c];
            let (ca, cb, mu, rr) = block_tail_coefficients(zb, t, c, groups, eps, p);
            let bias = &p[..c];
            let sc = film.map(|f| &f[bi * 2 * c..bi * 2 * c + c]);
            let (dbias, rest) = pb.split_at_mut(c);
            let (dgamma, dbeta) = rest.split_at_mut(c);
            let mut s1 = vec![0f32; c];
            let mut s2 = vec![0f32; c];
            for i in 0..t {
                for ch in 0..c {
                    let (zv, gv) = (zb[i * c + ch], gb[i * c + ch]);
                    let a = zv * ca[ch] + cb[ch];
                    let (tsp, dtsp) = mish_parts(a);
                    let dm = match sc {
                        Some(s) => {
                            ds[ch] += gv * a * tsp;
                            df[ch] += gv;
                            gv * s[ch]
                        }
                        None => gv,
                    };
                    let da = dm * (tsp + a * dtsp);
                    let nv = (zv + bias[ch] - mu[ch]) * rr[ch];
                    dgamma[ch] += da * nv;
                    dbeta[ch] += da;
                    let dn = da * gamma[ch];
                    dzb[i * c + ch] = dn;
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
            for i in 0..t {
                for ch in 0..c {
                    let nv = (zb[i * c + ch] + bias[ch] - mu[ch]) * rr[ch];
                    let du = rr[ch] * (dzb[i * c + ch] - m1[ch] - nv * m2[ch]);
                    dzb[i * c + ch] = du;
                    dbias[ch] += du;
                }
            }
        }
        sum_partials(partial, dparams, c);
        out
    }

    /// A deterministic spread of values in `[-scale, scale]`, with a few far outside it (to
    /// reach Mish's `x > 20` branch and `exp`'s overflow).
    fn values(n: usize, seed: u64, scale: f32) -> Vec<f32> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..n)
            .map(|i| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let u = ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0;
                if i % 37 == 5 {
                    u * 120.0
                } else {
                    u * scale
                }
            })
            .collect()
    }

    /// Law: the vectorised kernel is the scalar loop to the bit, with FiLM and without, on
    /// tails whose pre-activations reach past Mish's `x > 20` cap, at the U-Net's widths and
    /// at widths that leave a vector remainder.
    #[test]
    fn vectorised_tail_backward_is_the_scalar_loop_to_the_bit() {
        let mut cases = 0;
        for (b, t, c, groups) in [
            (3, 32, 32, 8),
            (2, 16, 64, 8),
            (2, 8, 128, 8),
            (2, 5, 12, 3),
        ] {
            for with_film in [false, true] {
                for seed in 0..3u64 {
                    let z = values(b * t * c, seed, 3.0);
                    let dy = values(b * t * c, seed + 100, 1.0);
                    let mut p = values(3 * c, seed + 200, 1.0);
                    // γ well away from zero and large enough that γ·GN(z) passes 20 in places.
                    p[c..2 * c]
                        .iter_mut()
                        .for_each(|g| *g = 8.0 * (1.0 + g.abs()));
                    let film = values(b * 2 * c, seed + 300, 1.5);
                    let film = with_film.then_some(film.as_slice());
                    let dims = (b, t, c);
                    let ours = block_tail_backward(&z, &dy, &p, film, dims, groups, 1e-5);
                    let oracle = block_tail_backward_scalar(&z, &dy, &p, film, dims, groups, 1e-5);
                    assert_eq!(ours.len(), oracle.len());
                    for (i, (x, y)) in ours.iter().zip(&oracle).enumerate() {
                        assert_eq!(
                            x.to_bits(),
                            y.to_bits(),
                            "entry {i} of {dims:?}, film {with_film}, seed {seed}: {x} vs {y}"
                        );
                    }
                    assert!(ours.iter().all(|v| v.is_finite()));
                    cases += 1;
                }
            }
        }
        assert_eq!(cases, 24);
    }

    /// Law: `mish_grad` is the derivative of `Mish(x) = x·tanh(ln(1 + eˣ))` (central
    /// differences in f64), across its cap at `x = 20`.
    #[test]
    fn mish_grad_is_the_derivative_of_mish() {
        let mish = |x: f64| x * (x.exp().ln_1p()).tanh();
        for i in -60..=60 {
            let x = i as f64 * 0.4;
            let h = 1e-4;
            let fd = (mish(x + h) - mish(x - h)) / (2.0 * h);
            let g = mish_grad(x as f32) as f64;
            assert!(
                (g - fd).abs() <= 1e-5 * (1.0 + fd.abs()),
                "x = {x}: {g} vs {fd}"
            );
        }
    }
}
