//! A plain MLP with SiLU activations and seeded orthogonal initialisation.

use candle_core::{DType, Device, Tensor, Var};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::config::NetConfig;
use crate::error::Result;

/// `x ↦ W_L(… silu(W_1 x + b_1) …) + b_L`, weights `[out, in]` (PyTorch layout), orthogonal
/// initialisation with the configured gains and zero biases.
///
/// Checkpoint keys: `{prefix}.{i}.weight`, `{prefix}.{i}.bias`, `i` = layer index.
#[derive(Debug, Clone)]
pub(crate) struct Mlp {
    layers: Vec<(Var, Var)>,
    names: Vec<(String, String)>,
}

impl Mlp {
    /// Builds `in_dim → hidden… → out_dim` with weights drawn from `rng`.
    pub fn new(
        cfg: &NetConfig,
        in_dim: usize,
        out_dim: usize,
        prefix: &str,
        rng: &mut ChaCha8Rng,
        dev: &Device,
    ) -> Result<Self> {
        let mut dims = vec![in_dim];
        dims.extend(&cfg.hidden);
        dims.push(out_dim);
        let n = dims.len() - 1;
        let mut layers = Vec::with_capacity(n);
        let mut names = Vec::with_capacity(n);
        for i in 0..n {
            let gain = if i + 1 == n {
                cfg.output_gain
            } else {
                cfg.hidden_gain
            };
            let w = orthogonal(dims[i + 1], dims[i], gain, rng);
            let w = Var::from_tensor(&Tensor::from_vec(w, (dims[i + 1], dims[i]), dev)?)?;
            let b = Var::zeros(dims[i + 1], DType::F32, dev)?;
            layers.push((w, b));
            names.push((format!("{prefix}.{i}.weight"), format!("{prefix}.{i}.bias")));
        }
        Ok(Self { layers, names })
    }

    /// `(checkpoint key, shape)` of every parameter [`Mlp::new`] builds, in its order, computed
    /// without building anything.
    pub fn shapes(
        cfg: &NetConfig,
        in_dim: usize,
        out_dim: usize,
        prefix: &str,
    ) -> Vec<(String, Vec<usize>)> {
        let mut dims = vec![in_dim];
        dims.extend(&cfg.hidden);
        dims.push(out_dim);
        dims.windows(2)
            .enumerate()
            .flat_map(|(i, w)| {
                [
                    (format!("{prefix}.{i}.weight"), vec![w[1], w[0]]),
                    (format!("{prefix}.{i}.bias"), vec![w[1]]),
                ]
            })
            .collect()
    }

    /// `[B, in] → [B, out]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        let n = self.layers.len();
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = h
                .matmul(&w.as_tensor().t()?)?
                .broadcast_add(b.as_tensor())?;
            if i + 1 < n {
                h = crate::ops::silu(&h)?;
            }
        }
        Ok(h)
    }

    /// A flat copy of the parameters for the hand-written passes of the update.
    pub fn to_dense(&self) -> Result<crate::fused::DenseMlp> {
        let mut layers = Vec::with_capacity(self.layers.len());
        for (w, b) in &self.layers {
            let (out_dim, in_dim) = w.as_tensor().dims2()?;
            layers.push(crate::fused::DenseLayer {
                w: w.as_tensor().flatten_all()?.to_vec1()?,
                b: b.as_tensor().to_vec1()?,
                in_dim,
                out_dim,
            });
        }
        Ok(crate::fused::DenseMlp { layers })
    }

    /// `(checkpoint key, variable)` for every parameter, in layer order.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        self.layers
            .iter()
            .zip(&self.names)
            .flat_map(|((w, b), (nw, nb))| [(nw.clone(), w.clone()), (nb.clone(), b.clone())])
            .collect()
    }
}

/// A `rows × cols` matrix (row-major) with orthonormal rows (if `rows ≤ cols`) or columns,
/// times `gain`: modified Gram–Schmidt on a standard-normal matrix, in `f64`.
pub(crate) fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut ChaCha8Rng) -> Vec<f32> {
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

    /// Law: the same seed gives the same network; the output has the configured shape.
    #[test]
    fn seeded_and_shaped() {
        let dev = Device::Cpu;
        let cfg = NetConfig {
            hidden: vec![8, 8],
            ..NetConfig::default()
        };
        let a = Mlp::new(&cfg, 3, 2, "m", &mut ChaCha8Rng::seed_from_u64(1), &dev).unwrap();
        let b = Mlp::new(&cfg, 3, 2, "m", &mut ChaCha8Rng::seed_from_u64(1), &dev).unwrap();
        let x = Tensor::new(&[[0.1f32, -0.2, 0.3], [1.0, 2.0, 3.0]], &dev).unwrap();
        let ya: Vec<Vec<f32>> = a.forward(&x).unwrap().to_vec2().unwrap();
        let yb: Vec<Vec<f32>> = b.forward(&x).unwrap().to_vec2().unwrap();
        assert_eq!(ya, yb);
        assert_eq!(ya.len(), 2);
        assert_eq!(ya[0].len(), 2);
        assert_eq!(a.named_vars().len(), 6);
        assert_eq!(a.named_vars()[0].0, "m.0.weight");
    }
}
