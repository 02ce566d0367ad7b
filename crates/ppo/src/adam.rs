//! Adam with gradient-norm clipping and an inspectable state (so checkpoints can resume it).

#[cfg(test)]
use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

use crate::error::Result;
use resdock_residual::adam;

/// Adam (Kingma & Ba), no weight decay:
/// `m ← β1 m + (1−β1) g`, `v ← β2 v + (1−β2) g²`,
/// `θ ← θ − lr · m̂ / (sqrt(v̂) + ε)` with bias-corrected `m̂, v̂`.
///
/// Gradients are first scaled by `min(1, max_norm / ‖g‖₂)` (global norm over this optimiser's
/// parameters). The moments are saved in checkpoints under `{prefix}.{param}.m` / `.v`.
#[derive(Debug)]
pub(crate) struct Adam {
    params: Vec<(String, Var)>,
    /// First and second moments, flat (row-major, the parameter's shape).
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    step: u64,
    eps: f64,
}

impl Adam {
    pub fn new(params: Vec<(String, Var)>, eps: f64) -> Result<Self> {
        let m: Vec<Vec<f32>> = params
            .iter()
            .map(|(_, p)| vec![0f32; p.as_tensor().elem_count()])
            .collect();
        let v = m.clone();
        Ok(Self {
            params,
            m,
            v,
            step: 0,
            eps,
        })
    }

    /// Each parameter's gradient as a flat vector (`None` where the loss does not reach it).
    #[cfg(test)]
    fn flat_grads(&self, grads: &GradStore) -> Result<Vec<Option<Vec<f32>>>> {
        self.params
            .iter()
            .map(|(_, p)| {
                grads
                    .get(p.as_tensor())
                    .map(|g| g.flatten_all()?.to_vec1::<f32>())
                    .transpose()
                    .map_err(Into::into)
            })
            .collect()
    }

    /// One clipped Adam step; returns the pre-clip gradient norm.
    ///
    /// Works on flat copies of the gradients and parameters in one fused pass per parameter
    /// (the composed candle version took ≈ 10 tensor ops, each allocating, per parameter).
    #[cfg(test)]
    pub fn step(&mut self, grads: &GradStore, lr: f64, max_norm: f32) -> Result<f32> {
        let gs = self.flat_grads(grads)?;
        self.step_flat(&gs, lr, max_norm)
    }

    /// [`step`](Self::step) with flat gradients, one per parameter in the order the optimiser
    /// was built with (`None`: the loss does not reach that parameter).
    ///
    /// Errors: a gradient whose length differs from its parameter's (`ShapeMismatch`), a
    /// non-finite gradient norm.
    pub fn step_flat(&mut self, gs: &[Option<Vec<f32>>], lr: f64, max_norm: f32) -> Result<f32> {
        crate::error::check_len("optimiser gradients", self.params.len(), gs.len())?;
        for ((_, p), g) in self.params.iter().zip(gs) {
            if let Some(g) = g {
                crate::error::check_len("parameter gradient", p.as_tensor().elem_count(), g.len())?;
            }
        }
        let refs: Vec<Option<&[f32]>> = gs.iter().map(|g| g.as_deref()).collect();
        let norm = adam::grad_norm(&refs)?;
        self.step += 1;
        let f = adam::step_factors(self.step, lr, norm, max_norm);
        for (i, (_, p)) in self.params.iter().enumerate() {
            let Some(g) = &gs[i] else { continue };
            let t = p.as_tensor();
            let mut theta = t.flatten_all()?.to_vec1::<f32>()?;
            adam::update_param(
                &mut theta,
                g,
                &mut self.m[i],
                &mut self.v[i],
                f,
                self.eps as f32,
            );
            p.set(&Tensor::from_vec(theta, t.shape(), t.device())?)?;
        }
        Ok(norm)
    }

    /// The number of steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// `(key, tensor)` of the state to save: the moments, keyed `{prefix}.{param}.m|v`.
    pub fn state_tensors(&self, prefix: &str) -> Result<Vec<(String, Tensor)>> {
        let mut out = Vec::new();
        for (i, (name, p)) in self.params.iter().enumerate() {
            let t = p.as_tensor();
            out.push((
                format!("{prefix}.{name}.m"),
                Tensor::from_slice(&self.m[i], t.shape(), t.device())?,
            ));
            out.push((
                format!("{prefix}.{name}.v"),
                Tensor::from_slice(&self.v[i], t.shape(), t.device())?,
            ));
        }
        Ok(out)
    }

    /// Restores the moments and step count; `get` looks a key up in the checkpoint.
    pub fn load_state(
        &mut self,
        prefix: &str,
        step: u64,
        get: &mut dyn FnMut(&str, &[usize]) -> Result<Tensor>,
    ) -> Result<()> {
        for (i, (name, p)) in self.params.iter().enumerate() {
            let dims = p.as_tensor().dims().to_vec();
            self.m[i] = get(&format!("{prefix}.{name}.m"), &dims)?
                .flatten_all()?
                .to_vec1()?;
            self.v[i] = get(&format!("{prefix}.{name}.v"), &dims)?
                .flatten_all()?
                .to_vec1()?;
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
        let loss = theta
            .as_tensor()
            .sub(&c)
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap();
        opt.step(&loss.backward().unwrap(), 0.1, 1e9).unwrap();
        let t: Vec<f32> = theta.as_tensor().to_vec1().unwrap();
        assert!(
            (t[0] - 2.9).abs() < 1e-5 && (t[1] + 1.9).abs() < 1e-5,
            "{t:?}"
        );
        for _ in 0..2000 {
            let loss = theta
                .as_tensor()
                .sub(&c)
                .unwrap()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap();
            opt.step(&loss.backward().unwrap(), 0.01, 1e9).unwrap();
        }
        let t: Vec<f32> = theta.as_tensor().to_vec1().unwrap();
        assert!(
            (t[0] - 1.0).abs() < 1e-2 && (t[1] - 0.5).abs() < 1e-2,
            "{t:?}"
        );
    }
}
