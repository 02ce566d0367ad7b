//! Adam on flat parameters with global-norm gradient clipping.

use crate::error::{check_len, ResidualError, Result};

/// Adam's `β1`.
pub const BETA1: f64 = 0.9;
/// Adam's `β2`.
pub const BETA2: f64 = 0.999;

/// The global L2 norm of flat gradients (`None`: a parameter the loss does not reach, counted
/// as zero), in `f64`.
///
/// Errors: a non-finite norm ([`ResidualError::NonFinite`]), i.e. a diverged loss.
pub fn grad_norm(gs: &[Option<&[f32]>]) -> Result<f32> {
    let sq: f64 = gs
        .iter()
        .flatten()
        .flat_map(|g| g.iter())
        .map(|&x| (x as f64) * (x as f64))
        .sum();
    let n = sq.sqrt() as f32;
    if !n.is_finite() {
        return Err(ResidualError::NonFinite {
            what: "gradient norm",
            index: 0,
            value: n as f64,
        });
    }
    Ok(n)
}

/// The factors of Adam step `t` (1-based) at learning rate `lr` for a gradient of global norm
/// `norm` clipped to `max_norm`: `(clip scale, lr / (1 − β1ᵗ), 1 / (1 − β2ᵗ))`.
pub fn step_factors(t: u64, lr: f64, norm: f32, max_norm: f32) -> (f32, f32, f32) {
    let scale = if norm > max_norm {
        (max_norm / (norm + 1e-6)) as f64
    } else {
        1.0
    };
    let c1 = 1.0 / (1.0 - BETA1.powi(t as i32));
    let c2 = 1.0 / (1.0 - BETA2.powi(t as i32));
    (scale as f32, (c1 * lr) as f32, c2 as f32)
}

/// One Adam update of one parameter in place, with the factors of [`step_factors`]:
/// `g ← scale·g`, `m ← β1 m + (1−β1) g`, `v ← β2 v + (1−β2) g²`,
/// `θ ← θ − c1lr · m / (sqrt(c2·v) + ε)`.
pub fn update_param(
    theta: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    (scale, c1lr, c2): (f32, f32, f32),
    eps: f32,
) {
    let (b1, b2) = (BETA1 as f32, BETA2 as f32);
    for (((th, &gr), mi), vi) in theta.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        let gr = gr * scale;
        *mi = b1 * *mi + (1.0 - b1) * gr;
        *vi = b2 * *vi + (1.0 - b2) * gr * gr;
        *th -= c1lr * *mi / ((*vi * c2).sqrt() + eps);
    }
}

/// Adam (Kingma & Ba), no weight decay, for parameters held as flat `Vec<f32>`s by their
/// owner: the moments and the step count, saved and restored by the owner's checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct FlatAdam {
    /// First moments, one per parameter.
    pub m: Vec<Vec<f32>>,
    /// Second moments, one per parameter.
    pub v: Vec<Vec<f32>>,
    /// Steps taken.
    pub step: u64,
    /// `ε`.
    pub eps: f64,
}

impl FlatAdam {
    /// Zero moments for parameters of the given lengths.
    pub fn new(lens: &[usize], eps: f64) -> Self {
        let m: Vec<Vec<f32>> = lens.iter().map(|&n| vec![0.0; n]).collect();
        Self {
            v: m.clone(),
            m,
            step: 0,
            eps,
        }
    }

    /// One step on `params` (in the order of construction) with gradients `grads`; the
    /// gradient's global norm is clipped to `max_norm`. Returns the pre-clip norm.
    ///
    /// Errors: a parameter or gradient count or length that differs from the construction's
    /// ([`ResidualError::ShapeMismatch`]), a non-finite gradient norm.
    pub fn step(
        &mut self,
        params: &mut [&mut [f32]],
        grads: &[&[f32]],
        lr: f64,
        max_norm: f32,
    ) -> Result<f32> {
        check_len("optimiser parameters", self.m.len(), params.len())?;
        check_len("optimiser gradients", self.m.len(), grads.len())?;
        for ((p, g), m) in params.iter().zip(grads).zip(&self.m) {
            check_len("parameter", m.len(), p.len())?;
            check_len("parameter gradient", m.len(), g.len())?;
        }
        let gs: Vec<Option<&[f32]>> = grads.iter().map(|g| Some(*g)).collect();
        let norm = grad_norm(&gs)?;
        self.step += 1;
        let f = step_factors(self.step, lr, norm, max_norm);
        for (i, p) in params.iter_mut().enumerate() {
            update_param(
                p,
                grads[i],
                &mut self.m[i],
                &mut self.v[i],
                f,
                self.eps as f32,
            );
        }
        Ok(norm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Law: Adam's first step moves every parameter by `lr` against its gradient's sign (the
    /// bias-corrected `m̂ / sqrt(v̂)` is `±1` on step one), whatever the gradient's size.
    #[test]
    fn first_step_is_lr_times_sign() {
        let mut adam = FlatAdam::new(&[3], 1e-12);
        let mut p = vec![1.0f32, 2.0, 3.0];
        let g = [0.5f32, -3.0, 1e-3];
        adam.step(&mut [&mut p], &[&g], 0.01, f32::INFINITY)
            .unwrap();
        let want = [0.99f32, 2.01, 2.99];
        for (a, b) in p.iter().zip(want) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    /// Law: Adam minimises a convex quadratic.
    #[test]
    fn minimises_a_quadratic() {
        let mut adam = FlatAdam::new(&[2], 1e-8);
        let mut p = vec![3.0f32, -2.0];
        for _ in 0..2000 {
            let g: Vec<f32> = p
                .iter()
                .zip([1.0f32, -0.5])
                .map(|(x, c)| 2.0 * (x - c))
                .collect();
            adam.step(&mut [&mut p], &[&g], 0.01, 10.0).unwrap();
        }
        assert!(
            (p[0] - 1.0).abs() < 1e-2 && (p[1] + 0.5).abs() < 1e-2,
            "{p:?}"
        );
    }

    /// A gradient of the wrong length, or a NaN one, is a typed error, not a silent update.
    #[test]
    fn bad_gradients_are_refused() {
        let mut adam = FlatAdam::new(&[2], 1e-8);
        let mut p = vec![0.0f32; 2];
        assert!(matches!(
            adam.step(&mut [&mut p], &[&[1.0]], 0.1, 1.0),
            Err(ResidualError::ShapeMismatch { .. })
        ));
        assert!(matches!(
            adam.step(&mut [&mut p], &[&[f32::NAN, 0.0]], 0.1, 1.0),
            Err(ResidualError::NonFinite { .. })
        ));
        assert_eq!(p, [0.0, 0.0]);
        assert_eq!(adam.step, 0);
    }
}
