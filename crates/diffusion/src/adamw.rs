//! AdamW over raw `f32` slices: the maths of candle-nn's `AdamW` (decoupled weight decay,
//! bias-corrected moments), one pass per tensor instead of ~15 tensor operations, with the
//! global-norm clipping scale folded in.
//!
//! Per element, at step `t` with gradient `g ← s·g` (`s` the clipping scale):
//! `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
//! `θ ← θ(1 − lr·λ) − lr·(m/(1−β₁ᵗ)) / (√(v/(1−β₂ᵗ)) + ε)`.

use rayon::prelude::*;

/// The first and second moments `(m, v)` of one variable, flat.
pub(crate) type Moments = (Vec<f32>, Vec<f32>);

/// The optimiser state: hyper-parameters, the step count and both moments of every variable.
#[derive(Debug)]
pub(crate) struct FlatAdamW {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    weight_decay: f64,
    step_t: usize,
    /// `(m, v)` per variable, in the order of the `vars` given to `new`.
    moments: Vec<Moments>,
}

impl FlatAdamW {
    /// Zero moments for variables of `lens` elements; `β₁ = 0.9`, `β₂ = 0.999`, `ε = 1e-8`
    /// (candle-nn's defaults).
    pub(crate) fn new(lens: &[usize], lr: f64, weight_decay: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay,
            step_t: 0,
            moments: lens
                .iter()
                .map(|&n| (vec![0f32; n], vec![0f32; n]))
                .collect(),
        }
    }

    /// The step count and the `(m, v)` moments of every variable (the resumable state).
    pub(crate) fn state(&self) -> (usize, &[Moments]) {
        (self.step_t, &self.moments)
    }

    /// Restores a [`state`](Self::state): `moments` must have one `(m, v)` per variable, each
    /// of the variable's length.
    pub(crate) fn set_state(&mut self, step_t: usize, moments: Vec<Moments>) -> Result<(), String> {
        if moments.len() != self.moments.len() {
            return Err(format!(
                "{} moment pairs for {} variables",
                moments.len(),
                self.moments.len()
            ));
        }
        for (i, ((m, v), (m0, _))) in moments.iter().zip(&self.moments).enumerate() {
            if m.len() != m0.len() || v.len() != m0.len() {
                return Err(format!(
                    "moments of variable {i} have lengths {} and {}, expected {}",
                    m.len(),
                    v.len(),
                    m0.len()
                ));
            }
        }
        self.step_t = step_t;
        self.moments = moments;
        Ok(())
    }

    /// One update of every variable's weights `theta[i]` (flat) from its gradient `grads[i]`
    /// (flat, the same length), each gradient multiplied by `grad_scale` first. Variables are
    /// updated in parallel (each one's arithmetic is sequential, so results are deterministic).
    pub(crate) fn step(
        &mut self,
        theta: &mut [Vec<f32>],
        grads: &[Vec<f32>],
        grad_scale: f64,
        lr: f64,
    ) -> Result<(), String> {
        if theta.len() != self.moments.len() || grads.len() != theta.len() {
            return Err(format!(
                "{} weight buffers and {} gradients for {} variables",
                theta.len(),
                grads.len(),
                self.moments.len()
            ));
        }
        if let Some(i) = (0..theta.len()).find(|&i| {
            theta[i].len() != self.moments[i].0.len() || grads[i].len() != theta[i].len()
        }) {
            return Err(format!(
                "variable {i}: {} weights and {} gradient entries, expected {}",
                theta[i].len(),
                grads[i].len(),
                self.moments[i].0.len()
            ));
        }
        self.lr = lr;
        self.step_t += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let scale_m = (1.0 / (1.0 - b1.powi(self.step_t as i32))) as f32;
        let scale_v = (1.0 / (1.0 - b2.powi(self.step_t as i32))) as f32;
        let decay = (1.0 - self.lr * self.weight_decay) as f32;
        let (lr, eps, s) = (self.lr as f32, self.eps as f32, grad_scale as f32);
        let (b1, c1, b2, c2) = (b1 as f32, (1.0 - b1) as f32, b2 as f32, (1.0 - b2) as f32);
        theta
            .par_iter_mut()
            .zip(self.moments.par_iter_mut())
            .zip(grads.par_iter())
            .for_each(|((theta, (m, v)), g)| {
                for (((th, mi), vi), &gi) in
                    theta.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g)
                {
                    let gi = gi * s;
                    *mi = *mi * b1 + gi * c1;
                    *vi = *vi * b2 + gi * gi * c2;
                    let upd = (*mi * scale_m) / ((*vi * scale_v).sqrt() + eps);
                    *th = *th * decay - upd * lr;
                }
            });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor, Var};
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};

    /// Five steps on the same gradients (two tensors, clipping scale 0.5) give the same weights
    /// as candle-nn's `AdamW` fed the scaled gradients, to float rounding.
    #[test]
    fn matches_candle_adamw() {
        let dev = Device::Cpu;
        let init = |seed: f32, n: usize| {
            Tensor::arange(0f32, n as f32, &dev)
                .unwrap()
                .affine(0.1, seed as f64)
                .unwrap()
        };
        let a = [
            Var::from_tensor(&init(0.3, 7)).unwrap(),
            Var::from_tensor(&init(-1.0, 12).reshape((3, 4)).unwrap()).unwrap(),
        ];
        // Independent copies (a `Var` made from a `Var`'s tensor would share its storage).
        let b = [
            Var::from_tensor(&a[0].as_tensor().copy().unwrap()).unwrap(),
            Var::from_tensor(&a[1].as_tensor().copy().unwrap()).unwrap(),
        ];
        let flat =
            |v: &Var| -> Vec<f32> { v.as_tensor().flatten_all().unwrap().to_vec1().unwrap() };
        let mut theta: Vec<Vec<f32>> = a.iter().map(flat).collect();
        let mut ours = FlatAdamW::new(&[7, 12], 1e-2, 1e-2);
        let mut theirs = AdamW::new(
            b.to_vec(),
            ParamsAdamW {
                lr: 1e-2,
                weight_decay: 1e-2,
                ..ParamsAdamW::default()
            },
        )
        .unwrap();
        for k in 0..5 {
            let lr = 1e-2 / (k + 1) as f64;
            let loss = |vs: &[Var; 2]| {
                (vs[0].as_tensor().sqr().unwrap().sum_all().unwrap()
                    + vs[1].as_tensor().sin().unwrap().sum_all().unwrap())
                .unwrap()
            };
            let ga = loss(&a).backward().unwrap();
            let grads: Vec<Vec<f32>> = a
                .iter()
                .map(|v| {
                    ga.get(v.as_tensor())
                        .unwrap()
                        .flatten_all()
                        .unwrap()
                        .to_vec1()
                        .unwrap()
                })
                .collect();
            ours.step(&mut theta, &grads, 0.5, lr).unwrap();
            for (v, th) in a.iter().zip(&theta) {
                v.set(&Tensor::from_slice(th, v.shape(), &dev).unwrap())
                    .unwrap();
            }
            let mut gb = loss(&b).backward().unwrap();
            for v in &b {
                let g = gb.remove(v.as_tensor()).unwrap();
                gb.insert(v.as_tensor(), (g * 0.5).unwrap());
            }
            theirs.set_learning_rate(lr);
            theirs.step(&gb).unwrap();
        }
        for (x, y) in a.iter().zip(&b) {
            let d = (x.as_tensor() - y.as_tensor())
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(d < 1e-6, "adamw diff {d}");
        }
        // Another variable count, or a gradient of another length, is an error.
        assert!(ours
            .step(&mut theta[..1], &[vec![0.0; 7]], 1.0, 1e-3)
            .is_err());
        let short = [vec![0.0; 7], vec![0.0; 11]];
        assert!(ours.step(&mut theta, &short, 1.0, 1e-3).is_err());
    }
}
