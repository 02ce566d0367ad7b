//! Adam with gradient-norm clipping and an inspectable state (so checkpoints can resume it).

use candle_core::{backprop::GradStore, Tensor, Var};

use crate::error::{PpoError, Result};

/// Adam (Kingma & Ba), no weight decay:
/// `m ← β1 m + (1−β1) g`, `v ← β2 v + (1−β2) g²`,
/// `θ ← θ − lr · m̂ / (sqrt(v̂) + ε)` with bias-corrected `m̂, v̂`.
///
/// Gradients are first scaled by `min(1, max_norm / ‖g‖₂)` (global norm over this optimiser's
/// parameters). The moments are saved in checkpoints under `{prefix}.{param}.m` / `.v`.
#[derive(Debug)]
pub(crate) struct Adam {
    params: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: u64,
    eps: f64,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;

impl Adam {
    pub fn new(params: Vec<(String, Var)>, eps: f64) -> Result<Self> {
        let m = params.iter().map(|(_, p)| p.as_tensor().zeros_like()).collect::<candle_core::Result<Vec<_>>>()?;
        let v = m.clone();
        Ok(Self { params, m, v, step: 0, eps })
    }

    /// The global L2 norm of this optimiser's gradients (missing gradients count as zero).
    pub fn grad_norm(&self, grads: &GradStore) -> Result<f32> {
        let mut sq = 0f64;
        for (_, p) in &self.params {
            if let Some(g) = grads.get(p.as_tensor()) {
                sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
            }
        }
        let n = sq.sqrt() as f32;
        if !n.is_finite() {
            return Err(PpoError::NonFinite { what: "gradient norm", index: 0, value: n as f64 });
        }
        Ok(n)
    }

    /// One clipped Adam step; returns the pre-clip gradient norm.
    pub fn step(&mut self, grads: &GradStore, lr: f64, max_norm: f32) -> Result<f32> {
        let norm = self.grad_norm(grads)?;
        let scale = if norm > max_norm { (max_norm / (norm + 1e-6)) as f64 } else { 1.0 };
        self.step += 1;
        let c1 = 1.0 / (1.0 - BETA1.powi(self.step as i32));
        let c2 = 1.0 / (1.0 - BETA2.powi(self.step as i32));
        for (i, (_, p)) in self.params.iter().enumerate() {
            let Some(g) = grads.get(p.as_tensor()) else { continue };
            let g = (g * scale)?;
            self.m[i] = ((&self.m[i] * BETA1)? + (&g * (1.0 - BETA1))?)?;
            self.v[i] = ((&self.v[i] * BETA2)? + (g.sqr()? * (1.0 - BETA2))?)?;
            let denom = ((&self.v[i] * c2)?.sqrt()? + self.eps)?;
            let upd = ((&self.m[i] * (c1 * lr))? / denom)?;
            p.set(&(p.as_tensor() - upd)?)?;
        }
        Ok(norm)
    }

    /// The number of steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// `(key, tensor)` of the state to save: the moments, keyed `{prefix}.{param}.m|v`.
    pub fn state_tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (i, (name, _)) in self.params.iter().enumerate() {
            out.push((format!("{prefix}.{name}.m"), self.m[i].clone()));
            out.push((format!("{prefix}.{name}.v"), self.v[i].clone()));
        }
        out
    }

    /// Restores the moments and step count; `get` looks a key up in the checkpoint.
    pub fn load_state(&mut self, prefix: &str, step: u64, get: &mut dyn FnMut(&str, &[usize]) -> Result<Tensor>) -> Result<()> {
        for (i, (name, p)) in self.params.iter().enumerate() {
            let dims = p.as_tensor().dims().to_vec();
            self.m[i] = get(&format!("{prefix}.{name}.m"), &dims)?;
            self.v[i] = get(&format!("{prefix}.{name}.v"), &dims)?;
        }
        self.step = step;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// Law: Adam minimises a convex quadratic `Σ (θ − c)²` to its minimiser `c`, and the first
    /// step moves every coordinate by `lr` against the gradient sign (Adam's unit step).
    #[test]
    fn adam_minimises_a_quadratic() {
        let dev = Device::Cpu;
        let theta = Var::from_tensor(&Tensor::new(&[3.0f32, -2.0], &dev).unwrap()).unwrap();
        let c = Tensor::new(&[1.0f32, 0.5], &dev).unwrap();
        let mut opt = Adam::new(vec![("t".into(), theta.clone())], 1e-8).unwrap();
        let loss = theta.as_tensor().sub(&c).unwrap().sqr().unwrap().sum_all().unwrap();
        opt.step(&loss.backward().unwrap(), 0.1, 1e9).unwrap();
        let t: Vec<f32> = theta.as_tensor().to_vec1().unwrap();
        assert!((t[0] - 2.9).abs() < 1e-5 && (t[1] + 1.9).abs() < 1e-5, "{t:?}");
        for _ in 0..2000 {
            let loss = theta.as_tensor().sub(&c).unwrap().sqr().unwrap().sum_all().unwrap();
            opt.step(&loss.backward().unwrap(), 0.01, 1e9).unwrap();
        }
        let t: Vec<f32> = theta.as_tensor().to_vec1().unwrap();
        assert!((t[0] - 1.0).abs() < 1e-2 && (t[1] - 0.5).abs() < 1e-2, "{t:?}");
    }
}
