//! Dense SiLU MLPs on flat buffers: forward and backward passes with one GEMM per product,
//! every buffer in a [`Tape`] reused across minibatches (after the first, no pass allocates).
//!
//! Why by hand: through candle's autograd one 2 048-sample minibatch step of PPO's 2 × 512
//! actor and critic spent ≈ 57 % of its CPU time outside the GEMMs (`perf`: the bias-gradient
//! `ReduceSum`, gradient-store accumulation adds and zero fills, a second `exp` per SiLU in the
//! backward pass, page faults of fresh `[M, 512]` buffers). Here the SiLU keeps `σ(z)` from its
//! forward pass and the bias gradient is a row sum. PPO's candle formulation is the test
//! oracle of these passes (resdock-ppo's `fused.rs` tests); the law below checks them against
//! finite differences.

use rayon::prelude::*;

use resdock_gemm::{matmul, Op};

/// Elements per rayon task in the element-wise passes (≈ 64 KiB of f32).
const PAR_CHUNK: usize = 16 * 1024;

/// One dense layer: `y = x Wᵀ + b`, `W` row-major `[out, in]` (PyTorch layout).
#[derive(Debug, Clone, PartialEq)]
pub struct DenseLayer {
    /// Weights, `[out_dim, in_dim]` row-major.
    pub w: Vec<f32>,
    /// Bias, `[out_dim]`.
    pub b: Vec<f32>,
    /// Input width.
    pub in_dim: usize,
    /// Output width.
    pub out_dim: usize,
}

/// An MLP `x ↦ W_L(… silu(W_1 x + b_1) …) + b_L` as flat parameters (PPO keeps a copy of
/// its candle networks' variables in one; the off-policy learners own theirs).
#[derive(Debug, Clone, PartialEq)]
pub struct DenseMlp {
    /// The layers, input first; SiLU between them, none after the last.
    pub layers: Vec<DenseLayer>,
    /// LayerNorm without a learned affine map (`(z − mean) / sqrt(var + 1e-5)` over each row)
    /// on every hidden pre-activation, before its SiLU (the off-policy critics' and actors'
    /// normalisation, ResFiT); `false` for PPO's networks.
    pub layer_norm: bool,
}

/// The gradient of one dense layer (same shapes as its parameters).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LayerGrad {
    /// `∂L/∂W`, `[out_dim, in_dim]`.
    pub w: Vec<f32>,
    /// `∂L/∂b`, `[out_dim]`.
    pub b: Vec<f32>,
}

/// The activations of one forward pass, kept for its backward pass, and the backward scratch.
/// Reused across minibatches: after the first, no pass allocates.
#[derive(Debug, Default)]
pub struct Tape {
    /// `inputs[l]`: the input of layer `l`, `[M, in_l]` (`inputs[0]` is the MLP's input).
    inputs: Vec<Vec<f32>>,
    /// `sig[l]`: `σ(z_l)` of hidden layer `l`, `[M, out_l]`.
    sig: Vec<Vec<f32>>,
    /// `z[l]`: the pre-activation of hidden layer `l` (after the LayerNorm when there is one).
    z: Vec<Vec<f32>>,
    /// `inv_std[l]`: `1 / sqrt(var + ε)` of each row of hidden layer `l` (LayerNorm only).
    inv_std: Vec<Vec<f32>>,
    /// The output, `[M, out_L]`.
    out: Vec<f32>,
    /// Backward scratch: the gradient w.r.t. the current layer's pre-activation / input.
    dz: Vec<f32>,
    dh: Vec<f32>,
    rows: usize,
}

impl Tape {
    /// The output of the last forward pass, `[M, out_L]`.
    pub fn output(&self) -> &[f32] {
        &self.out
    }
}

impl DenseMlp {
    /// The forward pass on `x` (`[m, in_0]`), recorded in `tape`; returns the output `[m, out_L]`.
    pub fn forward<'t>(&self, x: &[f32], m: usize, tape: &'t mut Tape) -> &'t [f32] {
        let n = self.layers.len();
        tape.rows = m;
        tape.inputs.resize_with(n, Vec::new);
        tape.sig.resize_with(n.saturating_sub(1), Vec::new);
        tape.z.resize_with(n.saturating_sub(1), Vec::new);
        tape.inputs[0].clear();
        tape.inputs[0].extend_from_slice(x);
        for (l, layer) in self.layers.iter().enumerate() {
            let (i, o) = (layer.in_dim, layer.out_dim);
            let last = l + 1 == n;
            let mut z = if last {
                std::mem::take(&mut tape.out)
            } else {
                std::mem::take(&mut tape.z[l])
            };
            z.resize(m * o, 0.0);
            for row in z.chunks_exact_mut(o) {
                row.copy_from_slice(&layer.b);
            }
            matmul(
                &mut z,
                &tape.inputs[l],
                Op::N,
                &layer.w,
                Op::T,
                m,
                o,
                i,
                true,
            );
            if last {
                tape.out = z;
            } else {
                if self.layer_norm {
                    tape.inv_std.resize_with(n - 1, Vec::new);
                    layer_norm_rows(&mut z, o, &mut tape.inv_std[l]);
                }
                let (sig, next) = (&mut tape.sig[l], &mut tape.inputs[l + 1]);
                sig.resize(m * o, 0.0);
                next.resize(m * o, 0.0);
                next.par_chunks_mut(PAR_CHUNK)
                    .zip(sig.par_chunks_mut(PAR_CHUNK))
                    .zip(z.par_chunks(PAR_CHUNK))
                    .for_each(|((hc, sc), zc)| {
                        for ((h, s), &v) in hc.iter_mut().zip(sc.iter_mut()).zip(zc) {
                            *s = 1.0 / (1.0 + (-v).exp());
                            *h = v * *s;
                        }
                    });
                tape.z[l] = z;
            }
        }
        &tape.out
    }

    /// The backward pass of the last forward pass in `tape` for the output gradient `d_out`
    /// (`[m, out_L]`): writes each layer's parameter gradient into `grads` (resized to match).
    pub fn backward(&self, tape: &mut Tape, d_out: &[f32], grads: &mut Vec<LayerGrad>) {
        self.backward_to_input(tape, d_out, grads, None)
    }

    /// [`backward`](Self::backward) that also writes the gradient w.r.t. the MLP's input
    /// (`[m, in_0]`) into `d_input` when given (an actor's gradient through a critic).
    pub fn backward_to_input(
        &self,
        tape: &mut Tape,
        d_out: &[f32],
        grads: &mut Vec<LayerGrad>,
        d_input: Option<&mut Vec<f32>>,
    ) {
        let m = tape.rows;
        let n = self.layers.len();
        grads.resize_with(n, LayerGrad::default);
        tape.dz.clear();
        tape.dz.extend_from_slice(d_out);
        for l in (0..n).rev() {
            let layer = &self.layers[l];
            let (i, o) = (layer.in_dim, layer.out_dim);
            let g = &mut grads[l];
            g.b.clear();
            g.b.resize(o, 0.0);
            for row in tape.dz.chunks_exact(o) {
                g.b.iter_mut().zip(row).for_each(|(s, &d)| *s += d);
            }
            g.w.resize(o * i, 0.0);
            matmul(
                &mut g.w,
                &tape.dz,
                Op::T,
                &tape.inputs[l],
                Op::N,
                o,
                i,
                m,
                false,
            );
            if l == 0 {
                if let Some(d_in) = d_input {
                    d_in.resize(m * i, 0.0);
                    matmul(d_in, &tape.dz, Op::N, &layer.w, Op::N, m, i, o, false);
                }
                break;
            }
            tape.dh.resize(m * i, 0.0);
            matmul(
                &mut tape.dh,
                &tape.dz,
                Op::N,
                &layer.w,
                Op::N,
                m,
                i,
                o,
                false,
            );
            // dz_{l−1} = dh ⊙ silu'(z_{l−1}),  silu'(z) = σ(z)(1 + z(1 − σ(z))).
            let (z, sig) = (&tape.z[l - 1], &tape.sig[l - 1]);
            tape.dz.resize(m * i, 0.0);
            tape.dz
                .par_chunks_mut(PAR_CHUNK)
                .zip(tape.dh.par_chunks(PAR_CHUNK))
                .zip(z.par_chunks(PAR_CHUNK).zip(sig.par_chunks(PAR_CHUNK)))
                .for_each(|((dc, hc), (zc, sc))| {
                    for (((d, &h), &v), &s) in dc.iter_mut().zip(hc).zip(zc).zip(sc) {
                        *d = h * s * (1.0 + v * (1.0 - s));
                    }
                });
            if self.layer_norm {
                layer_norm_backward_rows(&mut tape.dz, z, &tape.inv_std[l - 1], i);
            }
        }
    }
}

/// LayerNorm's ε (PyTorch's default).
const LN_EPS: f32 = 1e-5;

/// Normalises each row of `z` (`[m, w]`) in place to zero mean and unit variance, keeping
/// each row's `1 / sqrt(var + ε)` in `inv_std`.
fn layer_norm_rows(z: &mut [f32], w: usize, inv_std: &mut Vec<f32>) {
    inv_std.resize(z.len() / w, 0.0);
    for (row, is) in z.chunks_exact_mut(w).zip(inv_std.iter_mut()) {
        let mean = row.iter().map(|&x| x as f64).sum::<f64>() / w as f64;
        let var = row.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / w as f64;
        let r = 1.0 / (var + LN_EPS as f64).sqrt();
        *is = r as f32;
        row.iter_mut()
            .for_each(|x| *x = ((*x as f64 - mean) * r) as f32);
    }
}

/// The LayerNorm's backward pass in place: `dy` (w.r.t. the normalised `y`, `[m, w]`) becomes
/// the gradient w.r.t. the raw pre-activation, `r·(dy − mean(dy) − y·mean(dy ⊙ y))`.
fn layer_norm_backward_rows(dy: &mut [f32], y: &[f32], inv_std: &[f32], w: usize) {
    for ((d, yr), &r) in dy.chunks_exact_mut(w).zip(y.chunks_exact(w)).zip(inv_std) {
        let md = d.iter().map(|&x| x as f64).sum::<f64>() / w as f64;
        let mdy = d
            .iter()
            .zip(yr)
            .map(|(&a, &b)| a as f64 * b as f64)
            .sum::<f64>()
            / w as f64;
        d.iter_mut()
            .zip(yr)
            .for_each(|(x, &yv)| *x = (r as f64 * (*x as f64 - md - yv as f64 * mdy)) as f32);
    }
}

impl DenseMlp {
    /// A freshly initialised MLP `in_dim → hidden… → out_dim`: orthogonal weights
    /// ([`orthogonal`](crate::orthogonal)) with gain `hidden_gain` on the hidden layers and
    /// `output_gain` on the last (0 gives an output layer of zeros, a residual that starts at
    /// nothing), zero biases; drawn in layer order from `rng`.
    pub fn new(
        in_dim: usize,
        hidden: &[usize],
        out_dim: usize,
        hidden_gain: f64,
        output_gain: f64,
        layer_norm: bool,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Self {
        let mut dims = vec![in_dim];
        dims.extend_from_slice(hidden);
        dims.push(out_dim);
        let layers = (0..dims.len() - 1)
            .map(|i| {
                let gain = if i + 2 == dims.len() {
                    output_gain
                } else {
                    hidden_gain
                };
                DenseLayer {
                    w: crate::orthogonal(dims[i + 1], dims[i], gain, rng),
                    b: vec![0.0; dims[i + 1]],
                    in_dim: dims[i],
                    out_dim: dims[i + 1],
                }
            })
            .collect();
        Self { layers, layer_norm }
    }

    /// The input width.
    pub fn in_dim(&self) -> usize {
        self.layers.first().map_or(0, |l| l.in_dim)
    }

    /// The output width.
    pub fn out_dim(&self) -> usize {
        self.layers.last().map_or(0, |l| l.out_dim)
    }

    /// The number of parameters.
    pub fn num_params(&self) -> usize {
        self.layers.iter().map(|l| l.w.len() + l.b.len()).sum()
    }

    /// Every parameter buffer, mutable, in the order `w₀, b₀, w₁, b₁, …` (an optimiser's).
    pub fn params_mut(&mut self) -> Vec<&mut [f32]> {
        self.layers
            .iter_mut()
            .flat_map(|l| [l.w.as_mut_slice(), l.b.as_mut_slice()])
            .collect()
    }

    /// The lengths of [`params_mut`](Self::params_mut)'s buffers.
    pub fn param_lens(&self) -> Vec<usize> {
        self.layers
            .iter()
            .flat_map(|l| [l.w.len(), l.b.len()])
            .collect()
    }

    /// Polyak averaging toward `source`: `θ ← (1 − τ)·θ + τ·θ_source` (a target network).
    ///
    /// `source` must have this net's shapes (a target network is a clone of its source).
    pub fn soft_update(&mut self, source: &DenseMlp, tau: f32) {
        debug_assert_eq!(self.param_lens(), source.param_lens());
        for (t, s) in self.layers.iter_mut().zip(&source.layers) {
            for (a, &b) in t.w.iter_mut().zip(&s.w).chain(t.b.iter_mut().zip(&s.b)) {
                *a += tau * (b - *a);
            }
        }
    }
}

/// Flattens layer gradients into the order of [`DenseMlp::params_mut`].
pub fn grad_slices(grads: &[LayerGrad]) -> Vec<&[f32]> {
    grads
        .iter()
        .flat_map(|g| [g.w.as_slice(), g.b.as_slice()])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;

    /// `Σ_ij c_ij · out_ij` for fixed pseudo-random weights `c`, a scalar loss of the output.
    fn loss(net: &DenseMlp, x: &[f32], m: usize) -> (f64, Vec<f32>) {
        let mut tape = Tape::default();
        let out = net.forward(x, m, &mut tape).to_vec();
        let c: Vec<f32> = (0..out.len())
            .map(|k| ((k * 7 % 5) as f32 - 2.0) * 0.3)
            .collect();
        (out.iter().zip(&c).map(|(a, b)| (*a * *b) as f64).sum(), c)
    }

    /// The derivative at 0 of `f` by Richardson's extrapolation of two central differences
    /// (steps `h` and `h/2`), exact to O(h⁴): a LayerNorm row of small variance makes the
    /// loss curved enough that one central difference at an f32-safe step misses by percents.
    fn richardson(h: f32, f: impl Fn(f32) -> f64) -> f64 {
        let central = |d: f32| (f(d) - f(-d)) / (2.0 * d as f64);
        (4.0 * central(h / 2.0) - central(h)) / 3.0
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// Law: the backward pass's parameter and input gradients equal central finite
        /// differences of the forward pass, with and without the LayerNorm.
        #[test]
        fn gradients_match_finite_differences(seed in any::<u64>(), ln in any::<bool>(), m in 1usize..4) {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let net = DenseMlp::new(3, &[5, 4], 2, 1.0, 0.7, ln, &mut rng);
            let x: Vec<f32> = (0..3 * m).map(|k| ((k as f32) * 0.37).sin()).collect();
            let (_, c) = loss(&net, &x, m);
            let mut tape = Tape::default();
            net.forward(&x, m, &mut tape);
            let (mut grads, mut dx) = (Vec::new(), Vec::new());
            net.backward_to_input(&mut tape, &c, &mut grads, Some(&mut dx));
            let h = 2e-3f32;
            for (l, k) in [(0usize, 0usize), (0, 7), (1, 3), (2, 5)] {
                let fd = richardson(h, |d| {
                    let mut p = net.clone();
                    p.layers[l].w[k] += d;
                    loss(&p, &x, m).0
                });
                prop_assert!((fd - grads[l].w[k] as f64).abs() < 2e-3 * (1.0 + fd.abs()), "w[{l}][{k}]: fd {fd} vs {}", grads[l].w[k]);
            }
            for k in 0..x.len() {
                let fd = richardson(h, |d| {
                    let mut xp = x.clone();
                    xp[k] += d;
                    loss(&net, &xp, m).0
                });
                prop_assert!((fd - dx[k] as f64).abs() < 2e-3 * (1.0 + fd.abs()), "x[{k}]: fd {fd} vs {}", dx[k]);
            }
        }
    }

    /// Law: a LayerNorm'd hidden row has zero mean and unit variance; a zero output gain gives
    /// a zero output; a soft update with τ = 0 changes nothing and with τ = 1 copies the source.
    #[test]
    fn layer_norm_zero_init_and_soft_update() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let net = DenseMlp::new(4, &[16], 3, 1.0, 0.0, true, &mut rng);
        let mut tape = Tape::default();
        let out = net.forward(&[0.3, -1.0, 2.0, 0.5], 1, &mut tape).to_vec();
        assert_eq!(out, vec![0.0; 3]);
        let z = &tape.z[0];
        let mean: f32 = z.iter().sum::<f32>() / 16.0;
        let var: f32 = z.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 16.0;
        assert!(
            mean.abs() < 1e-5 && (var - 1.0).abs() < 1e-3,
            "{mean} {var}"
        );
        let other = DenseMlp::new(4, &[16], 3, 1.0, 1.0, true, &mut rng);
        let mut t = net.clone();
        t.soft_update(&other, 0.0);
        assert_eq!(t, net);
        t.soft_update(&other, 1.0);
        for (a, b) in t.layers.iter().zip(&other.layers) {
            for (x, y) in a.w.iter().zip(&b.w) {
                assert!((x - y).abs() <= 1e-6 * (1.0 + y.abs()), "{x} vs {y}");
            }
        }
    }
}
