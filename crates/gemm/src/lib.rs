//! # resdock-gemm — a safe row-major f32 matrix product
//!
//! One function, [`matmul`]: `dst = (accumulate ? dst : 0) + op(a) · op(b)` on row-major slices,
//! each operand used as stored ([`Op::N`]) or transposed ([`Op::T`]) without a copy. It wraps
//! the `gemm` crate (the kernel candle itself uses on CPU), checks every length, and uses
//! rayon's current pool for products of at least 2²⁰ multiply-adds. gemm's threads split the
//! result, never the depth, so the thread count does not change a bit of it (tested). The
//! hand-written passes of the PPO update (`resdock-ppo`) and of the diffusion U-Net
//! (`resdock-diffusion`) run on it. [`fma_peak`] measures the cores' fused multiply-add peak
//! at this moment (the host's speed), and `examples/gemm_rate.rs` the products against it.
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

mod peak;

pub use peak::fma_peak;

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

    /// `matmul` of the given shape and ops inside a pool of `threads` threads.
    #[allow(clippy::too_many_arguments)]
    fn on_pool(
        threads: usize,
        a: &[f32],
        op_a: Op,
        b: &[f32],
        op_b: Op,
        init: &[f32],
        m: usize,
        n: usize,
        k: usize,
        acc: bool,
    ) -> Vec<u32> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut dst = init.to_vec();
        pool.install(|| matmul(&mut dst, a, op_a, b, op_b, m, n, k, acc));
        dst.iter().map(|v| v.to_bits()).collect()
    }

    /// Operands with many distinct mantissas, so that a different summation order shows.
    fn operands(m: usize, n: usize, k: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let a = (0..m * k)
            .map(|i| ((i * 7919 % 1013) as f32 - 506.0) * 1.37e-3)
            .collect();
        let b = (0..k * n)
            .map(|i| ((i * 104_729 % 997) as f32 - 498.0) * 1.91e-3)
            .collect();
        let init = (0..m * n).map(|i| (i * 31 % 17) as f32 * 0.3).collect();
        (a, b, init)
    }

    /// Law: the thread count does not change a bit of the result, on the PPO update's
    /// products (actor 26→512→512→6 and critic 20→512→512→1 on a minibatch of 2,048, and the
    /// rollout's 64 rows) and on narrow, deep products.
    #[test]
    fn the_thread_count_does_not_change_a_bit() {
        use Op::{N, T};
        let shapes = [
            // (m, n, k, op_a, op_b): forward x·wᵀ, weight gradient dzᵀ·x, input gradient dz·w.
            (2048, 512, 512, N, T),
            (512, 512, 2048, T, N),
            (2048, 512, 512, N, N),
            (2048, 512, 26, N, T),
            (512, 26, 2048, T, N),
            (2048, 6, 512, N, T),
            (6, 512, 2048, T, N),
            (2048, 512, 6, N, N),
            (2048, 1, 512, N, T),
            (1, 512, 2048, T, N),
            (64, 512, 512, N, T),
            // narrow and deep products, where gemm's own paths change with the block sizes
            (8, 128, 640, N, N),
            (8, 130, 640, N, N),
            (6, 160, 1093, T, N),
            (131, 4, 2100, T, N),
            (131, 5, 2100, T, N),
            (700, 300, 1030, T, T),
        ];
        for (m, n, k, op_a, op_b) in shapes {
            let (a, b, init) = operands(m, n, k);
            for acc in [false, true] {
                let one = on_pool(1, &a, op_a, &b, op_b, &init, m, n, k, acc);
                for threads in [2, 3] {
                    let many = on_pool(threads, &a, op_a, &b, op_b, &init, m, n, k, acc);
                    assert!(
                        one == many,
                        "{m}×{n}×{k} {op_a:?}{op_b:?} acc {acc}: {threads} threads differ"
                    );
                }
            }
        }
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

        /// Law: on random shapes around the threading threshold, two and
        /// three threads give the one-thread result bit for bit.
        #[test]
        fn no_thread_count_changes_a_bit(m in 1usize..400, n in 1usize..400, k in 1usize..1100, ta in any::<bool>(), tb in any::<bool>(), acc in any::<bool>()) {
            let op_a = if ta { Op::T } else { Op::N };
            let op_b = if tb { Op::T } else { Op::N };
            let (a, b, init) = operands(m, n, k);
            let one = on_pool(1, &a, op_a, &b, op_b, &init, m, n, k, acc);
            for threads in [2, 3] {
                let many = on_pool(threads, &a, op_a, &b, op_b, &init, m, n, k, acc);
                prop_assert!(one == many, "{}×{}×{} {:?}{:?} acc {}: {} threads differ", m, n, k, op_a, op_b, acc, threads);
            }
        }
    }
}
