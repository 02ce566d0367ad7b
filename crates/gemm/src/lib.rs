//! # resdock-gemm — a safe row-major f32 matrix product
//!
//! One function, [`matmul`]: `dst = (accumulate ? dst : 0) + op(a) · op(b)` on row-major slices,
//! each operand used as stored ([`Op::N`]) or transposed ([`Op::T`]) without a copy. It wraps
//! the `gemm` crate (the kernel candle itself uses on CPU), checks every length, and uses
//! rayon's current pool for products of at least 2²⁰ multiply-adds. The hand-written passes of
//! the PPO update (`resdock-ppo`) and of the diffusion U-Net (`resdock-diffusion`) run on it.
//!
//! ```
//! use resdock_gemm::{matmul, Op};
//! let a = [1.0, 2.0, 3.0, 4.0]; // [[1, 2], [3, 4]]
//! let b = [1.0, 0.0, 1.0, 1.0]; // [[1, 0], [1, 1]]
//! let mut c = [0.0; 4];
//! matmul(&mut c, &a, Op::N, &b, Op::T, 2, 2, 2, false); // a · bᵀ
//! assert_eq!(c, [1.0, 3.0, 3.0, 7.0]);
//! ```
#![warn(missing_docs)]

/// Whether an operand is used as stored or transposed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    /// `A` as stored (row-major `[rows, cols]`).
    N,
    /// `Aᵀ` (the operand is stored row-major as `[cols, rows]` of the product's view).
    T,
}

/// Products below this many multiply-adds run on the calling thread: handing a small GEMM to
/// the pool costs more than it saves.
const PAR_MIN_MACS: usize = 1 << 20;

/// `dst[m, n] = (accumulate ? dst : 0) + op(a)[m, k] · op(b)[k, n]`, all row-major.
///
/// `a` holds `m × k` values (`[m, k]` for [`Op::N`], `[k, m]` for [`Op::T`]), `b` holds
/// `k × n` (`[k, n]` or `[n, k]`), `dst` holds `m × n`.
///
/// # Panics
/// If a slice length does not match its shape (an internal invariant of the callers).
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    dst: &mut [f32],
    a: &[f32],
    op_a: Op,
    b: &[f32],
    op_b: Op,
    m: usize,
    n: usize,
    k: usize,
    accumulate: bool,
) {
    assert_eq!(dst.len(), m * n, "gemm dst");
    assert_eq!(a.len(), m * k, "gemm lhs");
    assert_eq!(b.len(), k * n, "gemm rhs");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst.fill(0.0);
        }
        return;
    }
    // (column stride, row stride) of each operand in its product view.
    let (a_cs, a_rs) = match op_a {
        Op::N => (1, k as isize),
        Op::T => (m as isize, 1),
    };
    let (b_cs, b_rs) = match op_b {
        Op::N => (1, n as isize),
        Op::T => (k as isize, 1),
    };
    let threads = rayon::current_num_threads();
    let par = if threads > 1 && m * n * k >= PAR_MIN_MACS {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the asserts above bound every index the strides reach: row i < m, column j < n and
    // inner index p < k address `a[i·a_rs + p·a_cs] < m·k`, `b[p·b_rs + j·b_cs] < k·n` and
    // `dst[i·n + j] < m·n`; `dst` does not alias `a` or `b` (a `&mut` and two `&`).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn naive(a: &[f32], op_a: Op, b: &[f32], op_b: Op, m: usize, n: usize, k: usize) -> Vec<f32> {
        let at = |i: usize, p: usize| {
            if op_a == Op::N {
                a[i * k + p]
            } else {
                a[p * m + i]
            }
        };
        let bt = |p: usize, j: usize| {
            if op_b == Op::N {
                b[p * n + j]
            } else {
                b[j * k + p]
            }
        };
        (0..m * n)
            .map(|ij| {
                (0..k)
                    .map(|p| at(ij / n, p) as f64 * bt(p, ij % n) as f64)
                    .sum::<f64>() as f32
            })
            .collect()
    }

    proptest! {
        /// Law: every transpose combination equals the naive triple loop, with and without
        /// accumulation into the destination (also above the threading threshold).
        #[test]
        fn matmul_matches_the_definition(m in 1usize..40, n in 1usize..40, k in 0usize..40, ta in any::<bool>(), tb in any::<bool>(), acc in any::<bool>(), big in any::<bool>()) {
            let (m, k) = if big { (m * 30, k * 30 + 1) } else { (m, k) };
            let op_a = if ta { Op::T } else { Op::N };
            let op_b = if tb { Op::T } else { Op::N };
            let a: Vec<f32> = (0..m * k).map(|i| ((i * 7 % 13) as f32 - 6.0) * 0.1).collect();
            let b: Vec<f32> = (0..k * n).map(|i| ((i * 5 % 11) as f32 - 5.0) * 0.1).collect();
            let init: Vec<f32> = (0..m * n).map(|i| (i % 3) as f32).collect();
            let mut dst = init.clone();
            matmul(&mut dst, &a, op_a, &b, op_b, m, n, k, acc);
            let want = naive(&a, op_a, &b, op_b, m, n, k);
            for i in 0..m * n {
                let w = want[i] + if acc { init[i] } else { 0.0 };
                prop_assert!((dst[i] - w).abs() <= 1e-4 * (1.0 + w.abs()) * (1.0 + k as f32).sqrt(), "[{}] {} vs {}", i, dst[i], w);
            }
        }
    }
}
