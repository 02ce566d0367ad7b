//! Exponential moving average of the weights, with Diffusion Policy's warm-up:
//! `decay(k) = clamp(1 − (1 + k)^(−power), 0, max_decay)` for optimisation step `k ≥ 1`
//! (`decay(0) = 0`: the first update copies the weights), `ema ← decay·ema + (1 − decay)·θ`.

use candle_core::{Device, Shape, Tensor, Var};
use rayon::prelude::*;

/// The EMA copy of a model's weights (flat buffers, never trained directly).
#[derive(Debug, Clone)]
pub struct Ema {
    power: f64,
    max_decay: f64,
    updates: usize,
    /// One buffer per variable, row-major in its shape.
    weights: Vec<Vec<f32>>,
    shapes: Vec<Shape>,
    device: Device,
}

impl Ema {
    /// Starts the average at the current weights.
    pub fn new(vars: &[Var], power: f64, max_decay: f64) -> candle_core::Result<Self> {
        Ok(Self {
            power,
            max_decay,
            updates: 0,
            weights: flat_values(vars)?,
            shapes: vars.iter().map(|v| v.shape().clone()).collect(),
            device: vars.first().map_or(Device::Cpu, |v| v.device().clone()),
        })
    }

    /// The decay used for update number `k` (0-based).
    pub fn decay(&self, k: usize) -> f64 {
        if k == 0 {
            return 0.0;
        }
        (1.0 - (1.0 + k as f64).powf(-self.power)).clamp(0.0, self.max_decay)
    }

    /// Folds the current weights into the average, from the weights' values, one flat buffer
    /// per variable in the order of
    /// the `vars` given to [`Ema::new`]. Each element takes candle's operations for
    /// `ema·d + θ·(1 − d)` on f32 tensors (`affine(d, 0)`, `affine(1 − d, 0)`, then the sum),
    /// so the average is the one the tensor form gave, to the bit; variables run in parallel.
    pub(crate) fn update_flat(&mut self, thetas: &[Vec<f32>]) -> candle_core::Result<()> {
        if thetas.len() != self.weights.len() {
            candle_core::bail!(
                "ema: {} weights for {} variables",
                thetas.len(),
                self.weights.len()
            );
        }
        if let Some((i, (th, e))) = thetas
            .iter()
            .zip(&self.weights)
            .enumerate()
            .find(|(_, (th, e))| th.len() != e.len())
        {
            candle_core::bail!(
                "ema: variable {i} has {} values, its average {}",
                th.len(),
                e.len()
            );
        }
        let d = self.decay(self.updates);
        let (keep, take) = (d as f32, (1.0 - d) as f32);
        self.weights
            .par_iter_mut()
            .zip(thetas.par_iter())
            .for_each(|(e, th)| {
                e.iter_mut()
                    .zip(th)
                    .for_each(|(e, &t)| *e = (*e * keep + 0.0) + (t * take + 0.0));
            });
        self.updates += 1;
        Ok(())
    }

    /// Number of updates so far.
    pub fn updates(&self) -> usize {
        self.updates
    }

    /// Puts the average where a training run left it: `weights` (in the order of the `vars`
    /// given to [`Ema::new`], each of its variable's shape) after `updates` updates.
    pub(crate) fn set_state(
        &mut self,
        weights: Vec<Tensor>,
        updates: usize,
    ) -> candle_core::Result<()> {
        if weights.len() != self.weights.len() {
            candle_core::bail!(
                "ema: {} weights for {} variables",
                weights.len(),
                self.weights.len()
            );
        }
        for (w, shape) in weights.iter().zip(&self.shapes) {
            if w.shape() != shape {
                candle_core::bail!(
                    "ema: weight of shape {:?} for a variable of shape {:?}",
                    w.dims(),
                    shape.dims()
                );
            }
        }
        self.weights = weights
            .iter()
            .map(|w| w.flatten_all()?.to_vec1())
            .collect::<candle_core::Result<_>>()?;
        self.updates = updates;
        Ok(())
    }

    /// The averaged weights as tensors of their variables' shapes, in the order of the `vars`
    /// given to [`Ema::new`].
    pub fn weights(&self) -> candle_core::Result<Vec<Tensor>> {
        self.weights
            .iter()
            .zip(&self.shapes)
            .map(|(w, s)| Tensor::from_slice(w, s, &self.device))
            .collect()
    }

    /// The averaged weights, one flat buffer per variable (row-major in its shape).
    pub(crate) fn flat(&self) -> &[Vec<f32>] {
        &self.weights
    }
}

/// Each variable's values, flattened row-major.
fn flat_values(vars: &[Var]) -> candle_core::Result<Vec<Vec<f32>>> {
    vars.iter()
        .map(|v| v.as_tensor().flatten_all()?.to_vec1())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// decay follows 1 − (1+k)^−0.75 capped at max_decay; the average of constant weights is them,
    /// and after a jump the average moves by exactly (1 − decay) of the gap.
    #[test]
    fn warmup_decay_and_update_law() {
        let v = Var::new(&[1f32, 2.0], &Device::Cpu).unwrap();
        let mut ema = Ema::new(std::slice::from_ref(&v), 0.75, 0.9999).unwrap();
        assert_eq!(ema.decay(0), 0.0);
        assert!((ema.decay(1) - (1.0 - 2f64.powf(-0.75))).abs() < 1e-12);
        assert_eq!(ema.decay(1_000_000_000), 0.9999);
        ema.update_flat(&flat_values(std::slice::from_ref(&v)).unwrap())
            .unwrap();
        assert_eq!(
            ema.weights().unwrap()[0].to_vec1::<f32>().unwrap(),
            vec![1.0, 2.0]
        );
        v.set(&Tensor::new(&[3f32, 2.0], &Device::Cpu).unwrap())
            .unwrap();
        ema.update_flat(&flat_values(std::slice::from_ref(&v)).unwrap())
            .unwrap();
        let d = ema.decay(1) as f32;
        let w = ema.weights().unwrap()[0].to_vec1::<f32>().unwrap();
        assert!((w[0] - (1.0 + 2.0 * (1.0 - d))).abs() < 1e-6 && (w[1] - 2.0).abs() < 1e-6);
    }

    /// Law: the flat update is candle's tensor update `ema·d + θ·(1 − d)` to the bit, over
    /// a run of decays from the first update (a copy) to the warm-up's later ones, on values
    /// with signed zeros, subnormals and both signs.
    #[test]
    fn flat_update_is_the_tensor_update_to_the_bit() {
        let dev = Device::Cpu;
        let vals = |k: usize| -> Vec<f32> {
            (0..40)
                .map(|i| match i % 8 {
                    0 => -0.0,
                    1 => 0.0,
                    2 => 1e-40 * (k as f32 + 1.0),
                    _ => ((i * 7 + k * 13) % 17) as f32 * 0.37 - 3.1,
                })
                .collect()
        };
        let v = Var::new(vals(0).as_slice(), &dev).unwrap();
        let mut ema = Ema::new(std::slice::from_ref(&v), 0.75, 0.9999).unwrap();
        let mut tensor = v.as_tensor().detach().copy().unwrap();
        for k in 0..12 {
            let d = ema.decay(k);
            v.set(&Tensor::new(vals(k + 1).as_slice(), &dev).unwrap())
                .unwrap();
            tensor =
                ((&tensor * d).unwrap() + (v.as_tensor().detach() * (1.0 - d)).unwrap()).unwrap();
            ema.update_flat(&flat_values(std::slice::from_ref(&v)).unwrap())
                .unwrap();
            let ours = ema.weights().unwrap()[0].to_vec1::<f32>().unwrap();
            let theirs = tensor.to_vec1::<f32>().unwrap();
            for (i, (a, b)) in ours.iter().zip(&theirs).enumerate() {
                assert_eq!(
                    a.to_bits(),
                    b.to_bits(),
                    "update {k}, entry {i}: {a} vs {b}"
                );
            }
        }
    }
}
