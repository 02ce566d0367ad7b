//! A fused SiLU with a one-pass backward, for the actor and critic MLPs.
//!
//! candle's built-in `silu` backward composes ≈ 8 element-wise tensor ops (neg, exp, +1, recip,
//! …), each allocating a `[M, 512]` buffer; in a PPO update on 2 048-sample minibatches those
//! passes cost as much as a third of the update (`perf`: `expf`, `Map1`, `binary_map`, page
//! faults). This op computes `y = x σ(x)` in one pass and `dx = g · σ(x)(1 + x(1 − σ(x)))` in
//! one pass with a single `exp` per element. Tested against candle's composed version.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Shape, Tensor};
use rayon::prelude::*;

/// Elements per rayon task (≈ 64 KiB of f32): small tensors stay on one thread.
const PAR_CHUNK: usize = 16 * 1024;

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

/// `σ(x) = 1 / (1 + e^{−x})`, safe for every finite `x` (e^{−x} may overflow to ∞ → σ = 0).
#[inline]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

struct Silu;
struct SiluBwd;

impl CustomOp1 for Silu {
    fn name(&self) -> &'static str {
        "resdock-ppo-silu"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, "silu")?;
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(PAR_CHUNK)
            .zip(x.par_chunks(PAR_CHUNK))
            .for_each(|(yc, xc)| {
                for (o, &v) in yc.iter_mut().zip(xc) {
                    *o = v * sigmoid(v);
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
        Ok(Some(arg.apply_op2_no_bwd(&g, &SiluBwd)?))
    }
}

impl CustomOp2 for SiluBwd {
    fn name(&self) -> &'static str {
        "resdock-ppo-silu-bwd"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, "silu-bwd x")?;
        let g = f32_slice(s2, l2, "silu-bwd grad")?;
        if x.len() != g.len() {
            candle_core::bail!("silu-bwd: {} inputs but {} gradients", x.len(), g.len());
        }
        let mut dx = vec![0f32; x.len()];
        dx.par_chunks_mut(PAR_CHUNK)
            .zip(x.par_chunks(PAR_CHUNK).zip(g.par_chunks(PAR_CHUNK)))
            .for_each(|(dc, (xc, gc))| {
                for ((o, &v), &gv) in dc.iter_mut().zip(xc).zip(gc) {
                    let s = sigmoid(v);
                    *o = gv * s * (1.0 + v * (1.0 - s));
                }
            });
        Ok((CpuStorage::F32(dx), l1.shape().clone()))
    }
}

/// `x σ(x)` element-wise (f32, CPU), differentiable, equal to candle's `silu` up to rounding.
pub(crate) fn silu(x: &Tensor) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1(Silu)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use proptest::prelude::*;

    proptest! {
        /// Law: the fused op and candle's composed `silu` agree in value and in gradient
        /// (through a non-trivial downstream loss), including large |x| where σ saturates.
        #[test]
        fn fused_silu_matches_candle(xs in proptest::collection::vec(-30f32..30.0, 1..64), w in -2f32..2.0) {
            let dev = Device::Cpu;
            let n = xs.len();
            let x = Var::from_tensor(&Tensor::from_vec(xs, n, &dev).unwrap()).unwrap();
            let wt = Tensor::arange(0f32, n as f32, &dev).unwrap().affine(w as f64 / n as f64, 0.5).unwrap();
            let ours = silu(x.as_tensor()).unwrap();
            let theirs = x.as_tensor().silu().unwrap();
            let (a, b): (Vec<f32>, Vec<f32>) = (ours.to_vec1().unwrap(), theirs.to_vec1().unwrap());
            for (p, q) in a.iter().zip(&b) {
                prop_assert!((p - q).abs() <= 1e-5 * (1.0 + q.abs()), "{p} vs {q}");
            }
            let ga = ours.mul(&wt).unwrap().sqr().unwrap().sum_all().unwrap().backward().unwrap();
            let gb = theirs.mul(&wt).unwrap().sqr().unwrap().sum_all().unwrap().backward().unwrap();
            let ga: Vec<f32> = ga.get(x.as_tensor()).unwrap().to_vec1().unwrap();
            let gb: Vec<f32> = gb.get(x.as_tensor()).unwrap().to_vec1().unwrap();
            for (p, q) in ga.iter().zip(&gb) {
                prop_assert!((p - q).abs() <= 1e-4 * (1.0 + q.abs()), "grad {p} vs {q}");
            }
        }
    }

    /// Law: a non-contiguous input (a transposed view) gives the same values as its copy.
    #[test]
    fn strided_input_is_made_contiguous() {
        let dev = Device::Cpu;
        let x = Tensor::arange(-6f32, 6.0, &dev)
            .unwrap()
            .reshape((3, 4))
            .unwrap();
        let a: Vec<Vec<f32>> = silu(&x.t().unwrap()).unwrap().to_vec2().unwrap();
        let b: Vec<Vec<f32>> = silu(&x.t().unwrap().contiguous().unwrap())
            .unwrap()
            .to_vec2()
            .unwrap();
        assert_eq!(a, b);
        assert_eq!((a.len(), a[0].len()), (4, 3));
        // Column 0 of the transposed view is row 0 of x: -6, -5, -4, -3.
        for (r, want) in a.iter().zip([-6f32, -5.0, -4.0, -3.0]) {
            assert!(
                (r[0] - want / (1.0 + (-want).exp())).abs() < 1e-6,
                "{} vs silu({want})",
                r[0]
            );
        }
    }
}
