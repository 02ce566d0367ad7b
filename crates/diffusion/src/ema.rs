//! Exponential moving average of the weights, with Diffusion Policy's warm-up:
//! `decay(k) = clamp(1 − (1 + k)^(−power), 0, max_decay)` for optimisation step `k ≥ 1`
//! (`decay(0) = 0`: the first update copies the weights), `ema ← decay·ema + (1 − decay)·θ`.

use candle_core::{Tensor, Var};

/// The EMA copy of a model's weights (plain tensors, never trained directly).
#[derive(Debug, Clone)]
pub struct Ema {
    power: f64,
    max_decay: f64,
    updates: usize,
    weights: Vec<Tensor>,
}

impl Ema {
    /// Starts the average at the current weights.
    pub fn new(vars: &[Var], power: f64, max_decay: f64) -> candle_core::Result<Self> {
        // `detach` first: candle's `copy` of a variable records a Copy op, and every update
        // would then chain onto the previous average, keeping all of them alive (a leak of
        // one weight copy per step: 10 GB after 700 steps of the default U-Net).
        let weights = vars
            .iter()
            .map(|v| v.as_tensor().detach().copy())
            .collect::<candle_core::Result<_>>()?;
        Ok(Self {
            power,
            max_decay,
            updates: 0,
            weights,
        })
    }

    /// The decay used for update number `k` (0-based).
    pub fn decay(&self, k: usize) -> f64 {
        if k == 0 {
            return 0.0;
        }
        (1.0 - (1.0 + k as f64).powf(-self.power)).clamp(0.0, self.max_decay)
    }

    /// Folds the current weights into the average.
    pub fn update(&mut self, vars: &[Var]) -> candle_core::Result<()> {
        let d = self.decay(self.updates);
        for (e, v) in self.weights.iter_mut().zip(vars) {
            *e = ((&*e * d)? + (v.as_tensor().detach() * (1.0 - d))?)?.detach();
        }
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
        for (w, e) in weights.iter().zip(&self.weights) {
            if w.dims() != e.dims() {
                candle_core::bail!(
                    "ema: weight of shape {:?} for a variable of shape {:?}",
                    w.dims(),
                    e.dims()
                );
            }
        }
        self.weights = weights.into_iter().map(|w| w.detach()).collect();
        self.updates = updates;
        Ok(())
    }

    /// The averaged weights, in the order of the `vars` given to [`Ema::new`].
    pub fn weights(&self) -> &[Tensor] {
        &self.weights
    }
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
        ema.update(std::slice::from_ref(&v)).unwrap();
        assert_eq!(ema.weights()[0].to_vec1::<f32>().unwrap(), vec![1.0, 2.0]);
        v.set(&Tensor::new(&[3f32, 2.0], &Device::Cpu).unwrap())
            .unwrap();
        ema.update(std::slice::from_ref(&v)).unwrap();
        let d = ema.decay(1) as f32;
        let w = ema.weights()[0].to_vec1::<f32>().unwrap();
        assert!((w[0] - (1.0 + 2.0 * (1.0 - d))).abs() < 1e-6 && (w[1] - 2.0).abs() < 1e-6);
    }

    /// Law (no graph growth): the averaged weights are plain tensors, not nodes of a backprop
    /// graph, before and after updates — otherwise each update would keep the previous
    /// average alive through the graph and memory would grow by one model per step.
    #[test]
    fn averages_do_not_record_a_graph() {
        let v = Var::new(&[1f32, 2.0], &Device::Cpu).unwrap();
        let mut ema = Ema::new(std::slice::from_ref(&v), 0.75, 0.9999).unwrap();
        assert!(!ema.weights()[0].track_op());
        for _ in 0..3 {
            ema.update(std::slice::from_ref(&v)).unwrap();
            assert!(!ema.weights()[0].track_op());
        }
    }
}
