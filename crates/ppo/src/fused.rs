//! The PPO update's loss of eq. (4) + (5) with its closed-form gradient, for the dense SiLU
//! MLP passes of [`resdock_residual::dense`] (one GEMM per product on flat buffers).
//!
//! Why: through candle's autograd one 2 048-sample minibatch step of the default 2 × 512 actor
//! and critic spent ≈ 57 % of its CPU time outside the GEMMs (`perf`: the bias-gradient
//! `ReduceSum`, gradient-store accumulation adds and zero fills, a second `exp` per SiLU in the
//! backward pass, page faults of fresh `[M, 512]` buffers). Here every buffer lives in a
//! [`Tape`] reused across minibatches, the SiLU keeps `σ(z)` from its forward pass, and the
//! bias gradient is a row sum. The candle formulation (`loss.rs`) stays as the test oracle:
//! both give the same loss and gradients (tests below), and these gradients match finite
//! differences.

use resdock_env::LN_2PI;
pub(crate) use resdock_residual::dense::{DenseLayer, DenseMlp, LayerGrad, Tape};

/// The inputs of the PPO loss for one minibatch of `m` samples (flat, row-major).
#[derive(Debug, Clone, Copy)]
pub(crate) struct LossInputs<'a> {
    /// Actor means `μ`, `[m, D_a]`.
    pub mean: &'a [f32],
    /// `log σ`, `[D_a]`.
    pub log_std: &'a [f32],
    /// Pre-clip residual samples, `[m, D_a]`.
    pub u: &'a [f32],
    /// `log π_old(u)`, `[m]`.
    pub old_log_probs: &'a [f32],
    /// (Normalised) advantages, `[m]`.
    pub advantages: &'a [f32],
    /// GAE returns, `[m]`.
    pub returns: &'a [f32],
    /// `V_old`, `[m]`.
    pub old_values: &'a [f32],
}

/// The loss coefficients (from [`PpoConfig`](crate::PpoConfig)).
#[derive(Debug, Clone, Copy)]
pub(crate) struct LossCoefs {
    pub clip: f32,
    pub clip_value_loss: bool,
    pub vf: f32,
    pub ent: f32,
    pub l1: f32,
    pub l2: f32,
}

impl LossCoefs {
    pub fn from_config(cfg: &crate::PpoConfig) -> Self {
        Self {
            clip: cfg.clip_coef,
            clip_value_loss: cfg.clip_value_loss,
            vf: cfg.vf_coef,
            ent: cfg.ent_coef,
            l1: cfg.l1_coef,
            l2: cfg.l2_coef,
        }
    }
}

/// The loss parts of one minibatch (the same quantities as the candle formulation's).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct LossValues {
    pub total: f32,
    pub policy: f32,
    pub value: f32,
    pub entropy: f32,
    pub regulariser: f32,
    pub approx_kl: f32,
    pub clip_fraction: f32,
}

/// `log π(u | μ) − log π_old(u)` per sample into `log_ratio` (`[m]`), and CleanRL's
/// approximate KL `E[(r − 1) − log r]`, the early-stopping statistic (computed before the
/// critic runs, so a stopped minibatch costs only the actor's forward pass).
pub(crate) fn log_ratios(x: &LossInputs, log_ratio: &mut Vec<f32>) -> f32 {
    let da = x.log_std.len();
    let m = x.old_log_probs.len();
    let inv_var: Vec<f64> = x.log_std.iter().map(|&s| (-2.0 * s as f64).exp()).collect();
    let norm = x.log_std.iter().map(|&s| s as f64).sum::<f64>() + 0.5 * da as f64 * LN_2PI;
    log_ratio.clear();
    let mut kl = 0f64;
    for i in 0..m {
        let (mu, u) = (&x.mean[i * da..(i + 1) * da], &x.u[i * da..(i + 1) * da]);
        let quad: f64 = (0..da)
            .map(|j| (u[j] as f64 - mu[j] as f64).powi(2) * inv_var[j])
            .sum();
        let lr = ((-0.5 * quad - norm) as f32 - x.old_log_probs[i]) as f64;
        kl += lr.exp() - 1.0 - lr;
        log_ratio.push(lr as f32);
    }
    (kl / m.max(1) as f64) as f32
}

/// The loss `L = −E[min(r A, clip(r, 1−ε, 1+ε) A)] + c_v · ½ E[(V − V̂)²] − c_e H + λ1 E‖μ‖₁ +
/// λ2 E‖μ‖₂²` (clipped value loss if configured, as in `loss.rs`) for the log-ratios from
/// [`log_ratios`] and the critic's values `v` (`[m]`), with its gradients w.r.t. `μ`
/// (`d_mean`, `[m, D_a]`), `log σ` (`d_log_std`, `[D_a]`) and `v` (`d_v`, `[m]`).
///
/// At the kinks (a set of measure zero) a sub-gradient is used: on a tie of the two surrogate
/// branches the unclipped one (both have the same slope there), `clamp` passes the gradient
/// strictly inside its range, `|x|` has slope 0 at 0.
pub(crate) fn loss_and_grads(
    x: &LossInputs,
    log_ratio: &[f32],
    v: &[f32],
    c: LossCoefs,
    d_mean: &mut Vec<f32>,
    d_log_std: &mut Vec<f32>,
    d_v: &mut Vec<f32>,
) -> LossValues {
    let da = x.log_std.len();
    let m = log_ratio.len();
    let mf = m.max(1) as f64;
    let eps = c.clip as f64;
    let inv_var: Vec<f64> = x.log_std.iter().map(|&s| (-2.0 * s as f64).exp()).collect();
    d_mean.clear();
    d_mean.resize(m * da, 0.0);
    let mut dls = vec![0f64; da];
    d_v.clear();
    d_v.resize(m, 0.0);
    let (mut policy, mut value, mut l1, mut l2, mut kl, mut clipped) =
        (0f64, 0f64, 0f64, 0f64, 0f64, 0usize);
    for i in 0..m {
        let (lr, a) = (log_ratio[i] as f64, x.advantages[i] as f64);
        let r = (lr as f32).exp() as f64;
        kl += r - 1.0 - lr;
        clipped += ((r - 1.0).abs() > eps) as usize;
        let pg1 = -r * a;
        let rc = r.clamp(1.0 - eps, 1.0 + eps);
        let pg2 = -rc * a;
        policy += pg1.max(pg2);
        // dpg/dr: the unclipped branch on ties (candle's `maximum`), else the clipped branch,
        // whose slope is −A strictly inside the clip range and 0 outside.
        let dpg_dr = if pg1 >= pg2 || (r > 1.0 - eps && r < 1.0 + eps) {
            -a
        } else {
            0.0
        };
        // d log π / dμ_j = (u_j − μ_j)/σ_j²;  d log π / d log σ_j = ((u_j − μ_j)/σ_j)² − 1.
        let g = dpg_dr * r / mf;
        let (mu, u, dm) = (
            &x.mean[i * da..(i + 1) * da],
            &x.u[i * da..(i + 1) * da],
            &mut d_mean[i * da..(i + 1) * da],
        );
        for j in 0..da {
            let diff = u[j] as f64 - mu[j] as f64;
            let mu_j = mu[j] as f64;
            l1 += mu_j.abs();
            l2 += mu_j * mu_j;
            let sign = if mu_j > 0.0 {
                1.0
            } else if mu_j < 0.0 {
                -1.0
            } else {
                0.0
            };
            dm[j] = (g * diff * inv_var[j] + (c.l1 as f64 * sign + 2.0 * c.l2 as f64 * mu_j) / mf)
                as f32;
            dls[j] += g * (diff * diff * inv_var[j] - 1.0);
        }
        // Value: ½ (V − V̂)², or ½ max((V − V̂)², (V_old + clip(V − V_old, ±ε) − V̂)²).
        let (vi, ret) = (v[i] as f64, x.returns[i] as f64);
        let e1 = vi - ret;
        let dv = if c.clip_value_loss {
            let old = x.old_values[i] as f64;
            let delta = vi - old;
            let vc = old + delta.clamp(-eps, eps);
            let e2 = vc - ret;
            if e1 * e1 >= e2 * e2 {
                value += 0.5 * e1 * e1;
                e1
            } else {
                value += 0.5 * e2 * e2;
                if delta > -eps && delta < eps {
                    e2
                } else {
                    0.0
                }
            }
        } else {
            value += 0.5 * e1 * e1;
            e1
        };
        d_v[i] = (c.vf as f64 * dv / mf) as f32;
    }
    let entropy =
        x.log_std.iter().map(|&s| s as f64).sum::<f64>() + 0.5 * da as f64 * (1.0 + LN_2PI);
    d_log_std.clear();
    d_log_std.extend(dls.iter().map(|&d| (d - c.ent as f64) as f32));
    let (policy, value) = (policy / mf, value / mf);
    let regulariser = c.l1 as f64 * l1 / mf + c.l2 as f64 * l2 / mf;
    let total = policy + c.vf as f64 * value - c.ent as f64 * entropy + regulariser;
    LossValues {
        total: total as f32,
        policy: policy as f32,
        value: value as f32,
        entropy: entropy as f32,
        regulariser: regulariser as f32,
        approx_kl: (kl / mf) as f32,
        clip_fraction: (clipped as f64 / mf) as f32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::{ppo_loss, tests::tiny};
    use candle_core::Tensor;

    fn v1(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    fn close(a: &[f32], b: &[f32], what: &str) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        for (k, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-5 + 1e-4 * y.abs(),
                "{what}[{k}]: fused {x} vs candle {y}"
            );
        }
    }

    /// Law: the hand-written passes give the candle formulation's loss parts and, parameter by
    /// parameter, its autograd gradients (which `loss.rs` checks against finite differences),
    /// with the plain and the clipped value loss and every loss term switched on.
    #[test]
    fn fused_loss_and_gradients_equal_candle_autograd() {
        for clip_v in [false, true] {
            let (ac, mb, cfg) = tiny(clip_v);
            let want = ppo_loss(&ac, &mb, &cfg).unwrap();
            let grads = want.total.backward().unwrap();

            let (m, da) = mb.u.dims2().unwrap();
            let (actor, critic) = (
                ac.actor().dense_mean().unwrap(),
                ac.critic().dense().unwrap(),
            );
            let (mut at, mut ct) = (Tape::default(), Tape::default());
            let log_std = v1(ac.actor().log_std());
            let (u, lp, adv, ret, old_v) = (
                v1(&mb.u),
                v1(&mb.old_log_probs),
                v1(&mb.advantages),
                v1(&mb.returns),
                v1(&mb.old_values),
            );
            let mean = actor.forward(&v1(&mb.actor_in), m, &mut at);
            close(
                mean,
                &v1(&ac.actor().mean(&mb.actor_in).unwrap()),
                "actor forward",
            );
            let x = LossInputs {
                mean,
                log_std: &log_std,
                u: &u,
                old_log_probs: &lp,
                advantages: &adv,
                returns: &ret,
                old_values: &old_v,
            };
            let mut lr = Vec::new();
            let kl = log_ratios(&x, &mut lr);
            let v = critic.forward(&v1(&mb.critic_in), m, &mut ct).to_vec();
            close(
                &v,
                &v1(&ac.critic().value(&mb.critic_in).unwrap()),
                "critic forward",
            );
            let (mut dm, mut dls, mut dv) = (Vec::new(), Vec::new(), Vec::new());
            let got = loss_and_grads(
                &x,
                &lr,
                &v,
                LossCoefs::from_config(&cfg),
                &mut dm,
                &mut dls,
                &mut dv,
            );
            assert_eq!(dm.len(), m * da);
            let s = |t: &Tensor| t.to_scalar::<f32>().unwrap();
            for (name, a, b) in [
                ("total", got.total, s(&want.total)),
                ("policy", got.policy, s(&want.policy)),
                ("value", got.value, s(&want.value)),
                ("entropy", got.entropy, s(&want.entropy)),
                ("regulariser", got.regulariser, s(&want.regulariser)),
                ("approx_kl", got.approx_kl, s(&want.approx_kl)),
                ("approx_kl (early-stop pass)", kl, s(&want.approx_kl)),
                ("clip_fraction", got.clip_fraction, s(&want.clip_fraction)),
            ] {
                close(&[a], &[b], name);
            }
            assert!(
                got.clip_fraction > 0.0 && got.clip_fraction < 1.0,
                "both surrogate branches are exercised"
            );

            let (mut ag, mut cg) = (Vec::new(), Vec::new());
            actor.backward(&mut at, &dm, &mut ag);
            critic.backward(&mut ct, &dv, &mut cg);
            let mut ours: Vec<Vec<f32>> =
                ag.iter().flat_map(|g| [g.w.clone(), g.b.clone()]).collect();
            ours.push(dls.clone());
            ours.extend(cg.iter().flat_map(|g| [g.w.clone(), g.b.clone()]));
            let vars = ac.named_vars();
            assert_eq!(
                ours.len(),
                vars.len(),
                "one gradient per parameter, in the optimisers' order"
            );
            for ((name, var), g) in vars.iter().zip(&ours) {
                let want = grads
                    .get(var.as_tensor())
                    .map(v1)
                    .unwrap_or_else(|| vec![0.0; g.len()]);
                close(g, &want, &format!("{name} (clip_v={clip_v})"));
            }
        }
    }

    /// Law: a tape reused across minibatches of different sizes gives what a fresh tape gives.
    #[test]
    fn reused_tapes_forget_the_previous_minibatch() {
        let (ac, _, _) = tiny(false);
        let net = ac.critic().dense().unwrap();
        let (i, o) = (net.layers[0].in_dim, net.layers.last().unwrap().out_dim);
        let x = |m: usize| -> Vec<f32> { (0..m * i).map(|k| (k as f32 * 0.21).cos()).collect() };
        let mut reused = Tape::default();
        let mut g_reused = Vec::new();
        for m in [7usize, 3, 9] {
            net.forward(&x(m), m, &mut reused);
            let d: Vec<f32> = (0..m * o).map(|k| 1.0 + k as f32).collect();
            net.backward(&mut reused, &d, &mut g_reused);
            let mut fresh = Tape::default();
            let mut g_fresh = Vec::new();
            let out = net.forward(&x(m), m, &mut fresh).to_vec();
            net.backward(&mut fresh, &d, &mut g_fresh);
            assert_eq!(out, reused.output());
            assert_eq!(g_fresh, g_reused, "m = {m}");
        }
    }
}
