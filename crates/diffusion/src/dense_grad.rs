//! The dense U-Net's backward pass: the gradient of the denoising loss with respect to every
//! weight, on flat buffers, for training without an autograd graph.
//!
//! `forward_taped` (`dense.rs`) saves each layer's activations on a [`Tape`]; the backward pass
//! here walks the layers in reverse and pops them. Per layer, with `Y = X·Wᵀ + b` the GEMM of a
//! convolution (`X` its im2col matrix) or a linear layer:
//! `∂W += ∂Yᵀ·X`, `∂b += Σ_rows ∂Y`, `∂X = ∂Y·W`, then col2im folds `∂X` back onto the input.
//! The block tail (bias, group norm, Mish, FiLM) has one fused backward kernel
//! (`tail_grad.rs`). The gradients come back in a [`DenseUnet`] of the same shapes
//! ([`DenseUnet::zeros_like`]) and leave by name in the candle model's layout
//! ([`DenseUnet::named_params`], `param_map.rs`). Tested equal to candle's autograd of the candle oracle
//! (`dense_vs_oracle.rs`).

use rayon::prelude::*;
use resdock_gemm::{matmul, Op};

use crate::dense::{taps_in_range, DenseBlock, DenseConv, DenseLinear, DenseRes, DenseUnet, Tape};
use crate::tail_grad::{block_tail_backward, mish_grad};
use crate::unet_config::GN_EPS;

/// The backward pass of `Y = X·Wᵀ + b` (`X` `[m, k]`, `W` `[n, k]`, upstream `∂Y` `[m, n]`):
/// accumulates `∂W += ∂Yᵀ·X` into `gw` and `∂b += Σ_rows ∂Y` into `gb`, and returns
/// `∂X = ∂Y·W` when `want_dx`.
#[allow(clippy::too_many_arguments)]
fn gemm_backward(
    w: &[f32],
    (k, n): (usize, usize),
    x: &[f32],
    dy: &[f32],
    m: usize,
    gw: &mut [f32],
    gb: &mut [f32],
    want_dx: bool,
) -> Option<Vec<f32>> {
    matmul(gw, dy, Op::T, x, Op::N, n, k, m, true);
    for row in dy.chunks_exact(n) {
        gb.iter_mut().zip(row).for_each(|(a, &v)| *a += v);
    }
    want_dx.then(|| {
        let mut dx = vec![0f32; m * k];
        matmul(&mut dx, dy, Op::N, w, Op::N, m, k, n, false);
        dx
    })
}

impl DenseLinear {
    /// [`gemm_backward`] for input `x` `[m, d_in]`, gradients into `g`.
    fn backward(
        &self,
        x: &[f32],
        dy: &[f32],
        m: usize,
        g: &mut DenseLinear,
        want_dx: bool,
    ) -> Option<Vec<f32>> {
        gemm_backward(
            &self.w,
            (self.d_in, self.d_out),
            x,
            dy,
            m,
            &mut g.w,
            &mut g.b,
            want_dx,
        )
    }
}

impl DenseConv {
    /// The backward pass of `forward(x, (b, t), _)`: pops the saved left factor, accumulates
    /// the weight and bias gradients into `g` and returns `∂x` `[B, T, C_in]`.
    fn backward(
        &self,
        dy: &[f32],
        (b, t): (usize, usize),
        tape: &mut Tape,
        g: &mut DenseConv,
    ) -> Vec<f32> {
        let m = b * t.div_ceil(self.stride);
        let cols = tape.pop();
        let dcols = gemm_backward(
            &self.w,
            (self.kernel * self.c_in, self.c_out),
            &cols,
            dy,
            m,
            &mut g.w,
            &mut g.b,
            true,
        )
        .expect("asked for ∂x");
        if self.kernel == 1 && self.stride == 1 {
            return dcols;
        }
        col2im_tap_major(&dcols, (b, t, self.c_in), self.kernel, self.stride)
    }
}

/// The adjoint of `dense::im2col_tap_major`: each row of `dcols` `[B·T_out, K·C]` is added back
/// onto the input rows it was copied from.
fn col2im_tap_major(
    dcols: &[f32],
    (b, t, c): (usize, usize, usize),
    k: usize,
    stride: usize,
) -> Vec<f32> {
    let (p, to) = (k / 2, t.div_ceil(stride));
    assert_eq!(dcols.len(), b * to * k * c, "col2im input");
    let mut dx = vec![0f32; b * t * c];
    for (dxb, db) in dx
        .chunks_exact_mut(t * c)
        .zip(dcols.chunks_exact(to * k * c))
    {
        for (i, row) in db.chunks_exact(k * c).enumerate() {
            let centre = stride * i;
            let (j0, j1) = taps_in_range(centre, k, t);
            let dst = &mut dxb[(centre + j0 - p) * c..(centre + j1 - p) * c];
            dst.iter_mut()
                .zip(&row[j0 * c..j1 * c])
                .for_each(|(a, &v)| *a += v);
        }
    }
    dx
}

impl DenseBlock {
    /// Pops (pre-norm `z`, the convolution's left factor); returns `(∂x, ∂film)` (`∂film`
    /// `[B, 2C]`, zeros without FiLM).
    pub(crate) fn backward(
        &self,
        dy: &[f32],
        (b, t): (usize, usize),
        film: Option<&[f32]>,
        tape: &mut Tape,
        g: &mut DenseBlock,
    ) -> (Vec<f32>, Vec<f32>) {
        let c = self.conv.c_out;
        let z = tape.pop();
        let packed =
            block_tail_backward(&z, dy, &self.params, film, (b, t, c), self.groups, GN_EPS);
        let n = b * t * c;
        let (dz, rest) = packed.split_at(n);
        g.params
            .iter_mut()
            .zip(&rest[5 * b * c..])
            .for_each(|(a, &v)| *a += v);
        let dfilm = rest[..2 * b * c].to_vec();
        (self.conv.backward(dz, (b, t), tape, &mut g.conv), dfilm)
    }
}

impl DenseRes {
    /// The backward pass of `forward`; adds the FiLM encoder's `∂(Mish g)` into `dmg`.
    fn backward(
        &self,
        dy: &[f32],
        (b, t): (usize, usize),
        mg: &[f32],
        dmg: &mut [f32],
        tape: &mut Tape,
        g: &mut DenseRes,
    ) -> Vec<f32> {
        let mut dx = match (&self.residual, &mut g.residual) {
            (Some(r), Some(gr)) => r.backward(dy, (b, t), tape, gr),
            _ => dy.to_vec(),
        };
        let (dh, _) = self.block1.backward(dy, (b, t), None, tape, &mut g.block1);
        let film = tape.pop();
        let (dx0, dfilm) = self
            .block0
            .backward(&dh, (b, t), Some(&film), tape, &mut g.block0);
        dx.iter_mut().zip(&dx0).for_each(|(a, &v)| *a += v);
        let dm = self
            .cond
            .backward(mg, &dfilm, b, &mut g.cond, true)
            .expect("asked for ∂x");
        dmg.iter_mut().zip(&dm).for_each(|(a, &v)| *a += v);
        dx
    }
}

impl DenseUnet {
    /// A copy with every weight zeroed: the gradient accumulator of [`DenseUnet::backward`].
    pub(crate) fn zeros_like(&self) -> DenseUnet {
        let mut g = self.clone();
        for b in g.weight_buffers_mut() {
            b.data.fill(0.0);
        }
        g
    }

    /// The backward pass of `forward_taped(x, b, t, cond, tape)` for upstream `dy` `[B, T, D_a]`
    /// (`∂loss/∂ε̂`): accumulates every weight's gradient into `g` and empties the tape.
    pub(crate) fn backward(&self, dy: &[f32], b: usize, tape: &mut Tape, g: &mut DenseUnet) {
        let cfg = &self.cfg;
        let da = cfg.input_dim;
        let horizon = dy.len() / (b * da);
        let levels = self.down.len();
        let mg = std::mem::take(&mut tape.mg);
        let mut dmg = vec![0f32; mg.len()];
        let dims = &cfg.down_dims;

        let d = self
            .final_conv
            .backward(dy, (b, horizon), tape, &mut g.final_conv);
        let (mut d, _) =
            self.final_block
                .backward(&d, (b, horizon), None, tape, &mut g.final_block);
        // Up levels, last first; level j runs at horizon / 2^(levels − 1 − j) before its ↑2.
        let mut dskips: Vec<Option<Vec<f32>>> = vec![None; levels];
        for (j, (lvl, gl)) in self.up.iter().zip(g.up.iter_mut()).enumerate().rev() {
            let i = levels - 1 - j;
            let tt = horizon >> i;
            let c = dims[i - 1];
            if let (Some(u), Some(gu)) = (&lvl.resample, &mut gl.resample) {
                let dup = u.backward(&d, (b, 2 * tt), tape, gu);
                d = dup
                    .chunks_exact(2 * c)
                    .flat_map(|p| p[..c].iter().zip(&p[c..]).map(|(x, y)| x + y))
                    .collect();
            }
            d = lvl
                .res2
                .backward(&d, (b, tt), &mg, &mut dmg, tape, &mut gl.res2);
            let dcat = lvl
                .res1
                .backward(&d, (b, tt), &mg, &mut dmg, tape, &mut gl.res1);
            let cs = dims[i];
            let (mut dh, mut ds) = (
                Vec::with_capacity(dcat.len() / 2),
                Vec::with_capacity(dcat.len() / 2),
            );
            for row in dcat.chunks_exact(2 * cs) {
                dh.extend_from_slice(&row[..cs]);
                ds.extend_from_slice(&row[cs..]);
            }
            d = dh;
            dskips[i] = Some(ds);
        }
        let tt_mid = horizon >> (levels - 1);
        for (r, gr) in self.mid.iter().zip(g.mid.iter_mut()).rev() {
            d = r.backward(&d, (b, tt_mid), &mg, &mut dmg, tape, gr);
        }
        for (i, (lvl, gl)) in self.down.iter().zip(g.down.iter_mut()).enumerate().rev() {
            let tt = horizon >> i;
            if let (Some(dn), Some(gd)) = (&lvl.resample, &mut gl.resample) {
                d = dn.backward(&d, (b, tt), tape, gd);
            }
            if let Some(ds) = &dskips[i] {
                d.iter_mut().zip(ds).for_each(|(a, &v)| *a += v);
            }
            d = lvl
                .res2
                .backward(&d, (b, tt), &mg, &mut dmg, tape, &mut gl.res2);
            d = lvl
                .res1
                .backward(&d, (b, tt), &mg, &mut dmg, tape, &mut gl.res1);
        }
        // The step encoder: mg = Mish(cat(step2(Mish(step1(emb))), cond)).
        let mg_pre = tape.pop();
        let dsed = cfg.diffusion_step_embed_dim;
        let cd = mg.len() / b;
        let de2: Vec<f32> = dmg
            .chunks_exact(cd)
            .zip(mg_pre.chunks_exact(cd))
            .flat_map(|(dr, xr)| {
                dr[..dsed]
                    .iter()
                    .zip(&xr[..dsed])
                    .map(|(&dv, &x)| dv * mish_grad(x))
            })
            .collect();
        let e1 = tape.pop();
        let mut de1 = self
            .step2
            .backward(&e1, &de2, b, &mut g.step2, true)
            .expect("asked for ∂x");
        let e1_pre = tape.pop();
        de1.iter_mut()
            .zip(&e1_pre)
            .for_each(|(dv, &x)| *dv *= mish_grad(x));
        let emb = tape.pop();
        self.step1.backward(&emb, &de1, b, &mut g.step1, false);
        debug_assert!(
            tape.is_empty(),
            "dense tape: forward saved more than the backward popped"
        );
    }

    /// `(Σ (ε̂ − ε)², gradients)` of this batch part, the gradients those of the mean squared
    /// error over `n_total` elements (the whole batch's), for noisy actions `x` `[B, T, D_a]`,
    /// steps `t` `[B]`, conditioning `cond` `[B, cond]` and the drawn noise `eps`.
    pub(crate) fn mse_grads(
        &self,
        x: &[f32],
        b: usize,
        t: &[f32],
        cond: &[f32],
        eps: &[f32],
        n_total: usize,
    ) -> (f64, DenseUnet) {
        let mut tape = Tape::recording();
        let pred = self.forward_taped(x, b, t, cond, &mut tape);
        let scale = 2.0 / n_total as f32;
        let mut sq = 0f64;
        let dy: Vec<f32> = pred
            .iter()
            .zip(eps)
            .map(|(&p, &e)| {
                let r = p - e;
                sq += (r as f64) * (r as f64);
                scale * r
            })
            .collect();
        let mut g = self.zeros_like();
        self.backward(&dy, b, &mut tape, &mut g);
        (sq, g)
    }

    /// Adds `other`'s weights into this one's, element by element (`self + other`): the sum of
    /// two batch parts' gradients. `other` must have this network's shapes (both from
    /// [`DenseUnet::zeros_like`] of one network).
    pub(crate) fn add_assign(&mut self, mut other: DenseUnet) {
        let (mut mine, theirs) = (self.weight_buffers_mut(), other.weight_buffers_mut());
        assert_eq!(
            mine.len(),
            theirs.len(),
            "the same network: as many weight buffers"
        );
        mine.par_iter_mut().zip(theirs).for_each(|(v, o)| {
            assert_eq!(
                v.data.len(),
                o.data.len(),
                "the same network: the same buffer sizes"
            );
            v.data
                .iter_mut()
                .zip(o.data.iter())
                .for_each(|(x, &y)| *x += y);
        });
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::col2im_tap_major;

    proptest! {
        /// Law: col2im is the adjoint of im2col, ⟨im2col(x), y⟩ = ⟨x, col2im(y)⟩, for any batch,
        /// length, channel count, odd kernel and stride (padding rows included).
        #[test]
        fn col2im_is_the_adjoint_of_im2col(b in 1usize..4, t in 1usize..12, c in 1usize..5, half in 0usize..3, stride in 1usize..3, seed in 0u64..1000) {
            let k = 2 * half + 1;
            let to = t.div_ceil(stride);
            let val = |i: usize, s: u64| (((i as u64 * 2654435761 + s * 97) % 1000) as f32 / 500.0) - 1.0;
            let x: Vec<f32> = (0..b * t * c).map(|i| val(i, seed)).collect();
            let y: Vec<f32> = (0..b * to * k * c).map(|i| val(i, seed + 1)).collect();
            let cols = crate::dense::im2col_tap_major(&x, (b, t, c), k, stride);
            prop_assert_eq!(cols.len(), y.len());
            let lhs: f64 = cols.iter().zip(&y).map(|(&a, &b)| a as f64 * b as f64).sum();
            let back = col2im_tap_major(&y, (b, t, c), k, stride);
            let rhs: f64 = x.iter().zip(&back).map(|(&a, &b)| a as f64 * b as f64).sum();
            prop_assert!((lhs - rhs).abs() <= 1e-4 * (1.0 + lhs.abs()), "{} vs {}", lhs, rhs);
        }
    }
}
