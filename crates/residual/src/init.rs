//! Orthogonal initialisation (Saxe et al. 2014), the initialiser of every residual network.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// A `rows × cols` matrix (row-major) with orthonormal rows (if `rows ≤ cols`) or columns,
/// times `gain`: modified Gram–Schmidt on a standard-normal matrix, in `f64`.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut ChaCha8Rng) -> Vec<f32> {
    // Orthonormalise `k` vectors of length `len`, stored as rows of `v`.
    let (k, len) = if rows <= cols {
        (rows, cols)
    } else {
        (cols, rows)
    };
    let mut v: Vec<f64> = (0..k * len)
        .map(|_| rng.sample::<f64, _>(StandardNormal))
        .collect();
    for i in 0..k {
        for j in 0..i {
            let (done, rest) = v.split_at_mut(i * len);
            let vj = &done[j * len..(j + 1) * len];
            let vi = &mut rest[..len];
            let d: f64 = vi.iter().zip(vj).map(|(a, b)| a * b).sum();
            vi.iter_mut().zip(vj).for_each(|(a, b)| *a -= d * b);
        }
        let vi = &mut v[i * len..(i + 1) * len];
        let norm = vi.iter().map(|a| a * a).sum::<f64>().sqrt().max(1e-12);
        vi.iter_mut().for_each(|a| *a /= norm);
    }
    let mut out = vec![0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let x = if rows <= cols {
                v[r * len + c]
            } else {
                v[c * len + r]
            };
            out[r * cols + c] = (gain * x) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;

    proptest! {
        /// Law: the orthogonal init satisfies `W Wᵀ = g² I` (rows ≤ cols) or `Wᵀ W = g² I`.
        #[test]
        fn orthogonal_init_is_orthogonal(rows in 1usize..12, cols in 1usize..12, seed in any::<u64>()) {
            let g = 1.7;
            let w = orthogonal(rows, cols, g, &mut ChaCha8Rng::seed_from_u64(seed));
            let (k, by_rows) = if rows <= cols { (rows, true) } else { (cols, false) };
            for a in 0..k {
                for b in 0..k {
                    let d: f64 = if by_rows {
                        (0..cols).map(|c| w[a * cols + c] as f64 * w[b * cols + c] as f64).sum()
                    } else {
                        (0..rows).map(|r| w[r * cols + a] as f64 * w[r * cols + b] as f64).sum()
                    };
                    let want = if a == b { g * g } else { 0.0 };
                    prop_assert!((d - want).abs() < 1e-4, "({a},{b}): {d} vs {want}");
                }
            }
        }
    }
}
