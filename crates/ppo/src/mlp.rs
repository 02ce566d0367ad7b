//! A plain MLP with SiLU activations and seeded orthogonal initialisation.

use candle_core::{DType, Device, Tensor, Var};
use rand_chacha::ChaCha8Rng;

use crate::config::NetConfig;
use crate::error::Result;
use resdock_residual::orthogonal;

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
        Ok(crate::fused::DenseMlp {
            layers,
            layer_norm: false,
        })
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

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
