//! The PPO loss, eq. (4) + (5), in candle with autograd: the test oracle of the hand-written
//! loss and gradients the update uses (`fused.rs`), itself checked against finite differences.

use candle_core::{Tensor, D};

use crate::agent::ActorCritic;
use crate::config::PpoConfig;
use crate::error::Result;

/// One minibatch of PPO samples as tensors.
#[derive(Debug, Clone)]
pub(crate) struct Minibatch {
    /// Actor inputs `[M, in]`.
    pub actor_in: Tensor,
    /// Critic inputs `[M, D_o]`.
    pub critic_in: Tensor,
    /// Pre-clip residual samples `[M, D_a]`.
    pub u: Tensor,
    /// `log π_old(u)`, `[M]`.
    pub old_log_probs: Tensor,
    /// (Normalised) advantages `[M]`.
    pub advantages: Tensor,
    /// GAE returns `[M]`.
    pub returns: Tensor,
    /// `V_old`, `[M]`.
    pub old_values: Tensor,
}

/// The loss and its parts (scalar tensors).
#[derive(Debug, Clone)]
pub(crate) struct LossParts {
    /// `L_total` of eq. (5), differentiable.
    pub total: Tensor,
    /// `−L^CLIP`.
    pub policy: Tensor,
    /// `½ E[(V − V̂)²]` (clipped variant if configured), before `c_v`.
    pub value: Tensor,
    /// `H(π)`.
    pub entropy: Tensor,
    /// `λ1 E‖μ‖₁ + λ2 E‖μ‖₂²`.
    pub regulariser: Tensor,
    /// CleanRL's `E[(r − 1) − log r]` estimator of `KL(π_old ‖ π)` (detached).
    pub approx_kl: Tensor,
    /// Fraction of samples with `|r − 1| > ε` (detached).
    pub clip_fraction: Tensor,
}

/// `L = −E[min(r A, clip(r, 1−ε, 1+ε) A)] + c_v · ½ E[(V − V̂)²] − c_e H + λ1 E‖μ‖₁ + λ2 E‖μ‖₂²`,
/// `r = exp(log π(u) − log π_old(u))`; with `clip_value_loss` the value term is
/// `½ E[max((V − V̂)², (V_old + clip(V − V_old, −ε, ε) − V̂)²)]`.
pub(crate) fn ppo_loss(ac: &ActorCritic, mb: &Minibatch, cfg: &PpoConfig) -> Result<LossParts> {
    let eps = cfg.clip_coef as f64;
    let mean = ac.actor().mean(&mb.actor_in)?;
    let log_ratio = ac.actor().log_prob(&mean, &mb.u)?.sub(&mb.old_log_probs)?;
    let ratio = log_ratio.exp()?;
    let pg1 = ratio.mul(&mb.advantages)?.neg()?;
    let pg2 = ratio
        .clamp(1.0 - eps, 1.0 + eps)?
        .mul(&mb.advantages)?
        .neg()?;
    let policy = pg1.maximum(&pg2)?.mean_all()?;

    let v = ac.critic().value(&mb.critic_in)?;
    let v_err = v.sub(&mb.returns)?.sqr()?;
    let value = if cfg.clip_value_loss {
        let vc = mb
            .old_values
            .add(&v.sub(&mb.old_values)?.clamp(-eps, eps)?)?;
        let vc_err = vc.sub(&mb.returns)?.sqr()?;
        (v_err.maximum(&vc_err)?.mean_all()? * 0.5)?
    } else {
        (v_err.mean_all()? * 0.5)?
    };
    let entropy = ac.actor().entropy()?;
    let l1 = mean.abs()?.sum(D::Minus1)?.mean_all()?;
    let l2 = mean.sqr()?.sum(D::Minus1)?.mean_all()?;
    let regulariser = ((l1 * cfg.l1_coef as f64)? + (l2 * cfg.l2_coef as f64)?)?;
    let total = (((&policy + (&value * cfg.vf_coef as f64)?)?
        - (&entropy * cfg.ent_coef as f64)?)?
        + &regulariser)?;

    let lr = log_ratio.detach();
    let r = ratio.detach();
    let approx_kl = r.affine(1.0, -1.0)?.sub(&lr)?.mean_all()?;
    let clip_fraction = r
        .affine(1.0, -1.0)?
        .abs()?
        .gt(eps)?
        .to_dtype(candle_core::DType::F32)?
        .mean_all()?;
    Ok(LossParts {
        total,
        policy,
        value,
        entropy,
        regulariser,
        approx_kl,
        clip_fraction,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::{NetConfig, ObsNormConfig, ResidualMode};
    use candle_core::{Device, Var};

    /// A tiny actor-critic and a minibatch whose samples sit away from every kink of the loss.
    pub(crate) fn tiny(clip_value_loss: bool) -> (ActorCritic, Minibatch, PpoConfig) {
        let cfg = PpoConfig {
            mode: ResidualMode::PerStep,
            actor: NetConfig {
                hidden: vec![5],
                output_gain: 1.0,
                ..NetConfig::default()
            },
            critic: NetConfig {
                hidden: vec![4],
                ..NetConfig::default()
            },
            log_std_init: -0.5,
            obs_norm: ObsNormConfig::None,
            clip_value_loss,
            vf_coef: 0.7,
            ent_coef: 0.05,
            l1_coef: 0.3,
            l2_coef: 0.2,
            seed: 3,
            ..PpoConfig::default()
        };
        let ac = ActorCritic::new(&cfg, 3, 2).unwrap();
        let dev = Device::Cpu;
        // Shift the mean away from 0, where ‖μ‖₁ has its kink (finite differences across a kink
        // do not measure the derivative).
        let (_, bias) = ac
            .named_vars()
            .into_iter()
            .find(|(k, _)| k == "actor.1.bias")
            .unwrap();
        bias.set(&Tensor::new(&[1.5f32, -1.5], &dev).unwrap())
            .unwrap();
        let m = 6;
        let f = |k: usize, s: f32| -> Vec<f32> {
            (0..k).map(|i| (i as f32 * 0.37 + s).sin()).collect()
        };
        let actor_in = Tensor::from_vec(f(m * 5, 0.1), (m, 5), &dev).unwrap();
        let critic_in = actor_in.narrow(1, 0, 3).unwrap().contiguous().unwrap();
        let u = Tensor::from_vec(f(m * 2, 1.3), (m, 2), &dev).unwrap();
        // Old log-probs: the current ones shifted by ±0.03 (ratio inside the clip range) or by
        // ±0.6 (clipped), so every sample is well away from the clip kink.
        let mean = ac.actor().mean(&actor_in).unwrap();
        let lp: Vec<f32> = ac.actor().log_prob(&mean, &u).unwrap().to_vec1().unwrap();
        let shifts = [0.03f32, -0.03, 0.6, -0.6, 0.02, -0.6];
        let old: Vec<f32> = lp.iter().zip(shifts).map(|(l, s)| l + s).collect();
        let old_log_probs = Tensor::from_vec(old, m, &dev).unwrap();
        let advantages = Tensor::new(&[1.0f32, -0.5, 0.8, -1.2, 0.3, 0.9], &dev).unwrap();
        let v: Vec<f32> = ac.critic().value(&critic_in).unwrap().to_vec1().unwrap();
        let returns = Tensor::from_vec(
            v.iter()
                .enumerate()
                .map(|(i, x)| x + 0.5 - 0.2 * i as f32)
                .collect::<Vec<_>>(),
            m,
            &dev,
        )
        .unwrap();
        // Old values chosen so the clipped value branch is active for some samples.
        let old_values = Tensor::from_vec(
            v.iter()
                .enumerate()
                .map(|(i, x)| x + if i % 2 == 0 { 0.5 } else { -0.05 })
                .collect::<Vec<_>>(),
            m,
            &dev,
        )
        .unwrap();
        (
            ac,
            Minibatch {
                actor_in,
                critic_in,
                u,
                old_log_probs,
                advantages,
                returns,
                old_values,
            },
            cfg,
        )
    }

    fn loss_value(ac: &ActorCritic, mb: &Minibatch, cfg: &PpoConfig) -> f64 {
        ppo_loss(ac, mb, cfg)
            .unwrap()
            .total
            .to_scalar::<f32>()
            .unwrap() as f64
    }

    /// Law: the autodiff gradient of `L_total` equals central finite differences
    /// `(L(θ+h) − L(θ−h)) / 2h` for every parameter of a tiny actor-critic (plain and
    /// clipped value loss).
    #[test]
    fn loss_gradients_match_finite_differences() {
        for clip_v in [false, true] {
            let (ac, mb, cfg) = tiny(clip_v);
            let grads = ppo_loss(&ac, &mb, &cfg).unwrap().total.backward().unwrap();
            let h = 3e-3f32;
            let mut checked = 0;
            for (name, var) in ac.named_vars() {
                let g: Vec<f32> = grads
                    .get(var.as_tensor())
                    .map(|g| g.flatten_all().unwrap().to_vec1().unwrap())
                    .unwrap_or_default();
                let theta: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
                let dims = var.as_tensor().dims().to_vec();
                for k in (0..theta.len()).step_by(3) {
                    let set = |v: &Var, x: f32| {
                        let mut t = theta.clone();
                        t[k] = x;
                        v.set(&Tensor::from_vec(t, dims.as_slice(), &Device::Cpu).unwrap())
                            .unwrap();
                    };
                    set(&var, theta[k] + h);
                    let lp = loss_value(&ac, &mb, &cfg);
                    set(&var, theta[k] - h);
                    let lm = loss_value(&ac, &mb, &cfg);
                    set(&var, theta[k]);
                    let fd = (lp - lm) / (2.0 * h as f64);
                    let an = g.get(k).copied().unwrap_or(0.0) as f64;
                    assert!(
                        (fd - an).abs() < 2e-3 + 2e-2 * an.abs(),
                        "{name}[{k}] (clip_v={clip_v}): autodiff {an} vs fd {fd}"
                    );
                    checked += 1;
                }
            }
            assert!(checked > 20);
        }
    }

    /// Law: at `π = π_old` the ratio is 1, so the approximate KL and the clip fraction are 0 and
    /// the surrogate equals `−E[A]`.
    #[test]
    fn ratio_one_at_old_policy() {
        let (ac, mut mb, cfg) = tiny(false);
        let mean = ac.actor().mean(&mb.actor_in).unwrap();
        mb.old_log_probs = ac.actor().log_prob(&mean, &mb.u).unwrap();
        let p = ppo_loss(&ac, &mb, &cfg).unwrap();
        assert!(p.approx_kl.to_scalar::<f32>().unwrap().abs() < 1e-6);
        assert_eq!(p.clip_fraction.to_scalar::<f32>().unwrap(), 0.0);
        let mean_adv = mb
            .advantages
            .mean_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!((p.policy.to_scalar::<f32>().unwrap() + mean_adv).abs() < 1e-6);
    }
}
