//! The DDPM noise schedule (squared-cosine betas, ε-prediction) with DDPM and DDIM steps.
//!
//! Notation (Ho et al. 2020; Song et al. 2021): `β_t` for `t = 0 … N−1`, `α_t = 1 − β_t`,
//! `ᾱ_t = ∏_{s ≤ t} α_s`. Forward process: `x_t = √ᾱ_t·x₀ + √(1 − ᾱ_t)·ε`, `ε ~ N(0, I)`.
//! The squared-cosine schedule (Nichol & Dhariwal 2021, diffusers' `squaredcos_cap_v2`):
//! `f(s) = cos²((s + 0.008)/1.008 · π/2)`, `β_t = min(1 − f((t+1)/N)/f(t/N), β_max)`.
//!
//! All coefficient arithmetic is in `f64`; the data are `f32` slices.

use serde::{Deserialize, Serialize};

use crate::error::{check_len, DiffusionError, Result};

/// Parameters of the noise schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ScheduleConfig {
    /// `N`: the number of diffusion steps used in training (Diffusion Policy: 100), 1 to
    /// [`ScheduleConfig::MAX_TRAIN_TIMESTEPS`] (the schedule's tables are built up front).
    pub num_train_timesteps: usize,
    /// Upper clip of every `β_t` (0.999, as in the improved-DDPM cosine schedule).
    pub beta_max: f64,
    /// Clip the predicted `x₀` to `[-clip_range, clip_range]` in every sampler step.
    pub clip_sample: bool,
    /// The clip range of `x₀` (the normalised data live in `[-1, 1]`).
    pub clip_range: f64,
}

impl ScheduleConfig {
    /// The most diffusion steps a schedule may have (100 000; Diffusion Policy uses 100, DDPM
    /// 1000): its tables are allocated when it is built, so a corrupted count must be refused
    /// first.
    pub const MAX_TRAIN_TIMESTEPS: usize = 100_000;
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self {
            num_train_timesteps: 100,
            beta_max: 0.999,
            clip_sample: true,
            clip_range: 1.0,
        }
    }
}

/// How to sample: DDIM (deterministic, η = 0) with a number of steps, or full ancestral DDPM.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Sampler {
    /// DDIM with `steps` denoiser evaluations on a "trailing" timestep grid
    /// (`t_k = round(N − k·N/steps) − 1`, so the first step starts at `t = N − 1`).
    Ddim {
        /// The number of denoising steps, `1 ..= N`.
        steps: usize,
    },
    /// Ancestral DDPM sampling through all `N` steps, posterior variance `β̃_t` ("fixed small").
    Ddpm,
}

impl Default for Sampler {
    fn default() -> Self {
        Sampler::Ddim {
            steps: crate::DEFAULT_DDIM_STEPS,
        }
    }
}

/// A discrete DDPM noise schedule. Immutable after construction.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseSchedule {
    cfg: ScheduleConfig,
    betas: Vec<f64>,
    alphas_cumprod: Vec<f64>,
}

fn cos2(s: f64) -> f64 {
    let c = ((s + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos();
    c * c
}

impl NoiseSchedule {
    /// Builds the squared-cosine schedule for `cfg`.
    pub fn new(cfg: ScheduleConfig) -> Result<Self> {
        if cfg.num_train_timesteps == 0 {
            return Err(DiffusionError::InvalidConfig {
                key: "schedule.num_train_timesteps",
                reason: "must be at least 1".into(),
            });
        }
        if cfg.num_train_timesteps > ScheduleConfig::MAX_TRAIN_TIMESTEPS {
            return Err(DiffusionError::InvalidConfig {
                key: "schedule.num_train_timesteps",
                reason: format!(
                    "must be at most {}, got {}",
                    ScheduleConfig::MAX_TRAIN_TIMESTEPS,
                    cfg.num_train_timesteps
                ),
            });
        }
        if !(cfg.beta_max > 0.0 && cfg.beta_max < 1.0) {
            return Err(DiffusionError::InvalidConfig {
                key: "schedule.beta_max",
                reason: format!("must lie in (0, 1), got {}", cfg.beta_max),
            });
        }
        if !(cfg.clip_range.is_finite() && cfg.clip_range > 0.0) {
            return Err(DiffusionError::InvalidConfig {
                key: "schedule.clip_range",
                reason: format!("must be finite and positive, got {}", cfg.clip_range),
            });
        }
        let n = cfg.num_train_timesteps;
        let mut betas = Vec::with_capacity(n);
        let mut alphas_cumprod = Vec::with_capacity(n);
        let mut prod = 1.0;
        for i in 0..n {
            let t1 = i as f64 / n as f64;
            let t2 = (i + 1) as f64 / n as f64;
            let beta = (1.0 - cos2(t2) / cos2(t1)).min(cfg.beta_max);
            prod *= 1.0 - beta;
            betas.push(beta);
            alphas_cumprod.push(prod);
        }
        Ok(Self {
            cfg,
            betas,
            alphas_cumprod,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ScheduleConfig {
        &self.cfg
    }

    /// `N`, the number of training timesteps.
    pub fn num_train_timesteps(&self) -> usize {
        self.cfg.num_train_timesteps
    }

    /// `β_t` for `t = 0 … N−1`.
    pub fn betas(&self) -> &[f64] {
        &self.betas
    }

    /// `ᾱ_t` for `t = 0 … N−1`.
    pub fn alphas_cumprod(&self) -> &[f64] {
        &self.alphas_cumprod
    }

    fn check_t(&self, t: usize) -> Result<()> {
        if t < self.cfg.num_train_timesteps {
            Ok(())
        } else {
            Err(DiffusionError::TimestepOutOfRange {
                t,
                num_train_timesteps: self.cfg.num_train_timesteps,
            })
        }
    }

    /// `ᾱ_t`, with `ᾱ_{-1} = 1` for `t = None` (the clean end of the chain).
    pub fn alpha_bar(&self, t: Option<usize>) -> Result<f64> {
        match t {
            None => Ok(1.0),
            Some(t) => {
                self.check_t(t)?;
                Ok(self.alphas_cumprod[t])
            }
        }
    }

    /// Forward process: `out = √ᾱ_t·x₀ + √(1 − ᾱ_t)·ε`.
    pub fn add_noise(&self, x0: &[f32], eps: &[f32], t: usize, out: &mut [f32]) -> Result<()> {
        check_len("add_noise eps", x0.len(), eps.len())?;
        check_len("add_noise out", x0.len(), out.len())?;
        let ab = self.alpha_bar(Some(t))?;
        let (a, b) = (ab.sqrt(), (1.0 - ab).sqrt());
        for ((o, &x), &e) in out.iter_mut().zip(x0).zip(eps) {
            *o = (a * x as f64 + b * e as f64) as f32;
        }
        Ok(())
    }

    /// The `x₀` implied by `x_t` and a predicted `ε`: `(x_t − √(1 − ᾱ_t)·ε)/√ᾱ_t`,
    /// clipped to `[-clip_range, clip_range]` when `clip_sample` is set.
    pub fn predict_x0(&self, x_t: &[f32], eps: &[f32], t: usize, out: &mut [f32]) -> Result<()> {
        check_len("predict_x0 eps", x_t.len(), eps.len())?;
        check_len("predict_x0 out", x_t.len(), out.len())?;
        let ab = self.alpha_bar(Some(t))?;
        let (sa, sb) = (ab.sqrt(), (1.0 - ab).sqrt());
        let c = self.cfg.clip_range;
        for ((o, &x), &e) in out.iter_mut().zip(x_t).zip(eps) {
            let x0 = (x as f64 - sb * e as f64) / sa;
            *o = if self.cfg.clip_sample {
                x0.clamp(-c, c)
            } else {
                x0
            } as f32;
        }
        Ok(())
    }

    /// One deterministic DDIM step (η = 0) from `t` to `t_prev` (`None` = the clean sample):
    /// `x̂₀ = clip((x_t − √(1−ᾱ_t)·ε)/√ᾱ_t)`, `out = √ᾱ_prev·x̂₀ + √(1 − ᾱ_prev)·ε`.
    pub fn ddim_step(
        &self,
        x_t: &[f32],
        eps: &[f32],
        t: usize,
        t_prev: Option<usize>,
        out: &mut [f32],
    ) -> Result<()> {
        if let Some(tp) = t_prev {
            if tp >= t {
                return Err(DiffusionError::InvalidConfig {
                    key: "ddim_step.t_prev",
                    reason: format!("t_prev = {tp} must be smaller than t = {t}"),
                });
            }
        }
        let ab_prev = self.alpha_bar(t_prev)?;
        self.predict_x0(x_t, eps, t, out)?;
        let (a, b) = (ab_prev.sqrt(), (1.0 - ab_prev).sqrt());
        for (o, &e) in out.iter_mut().zip(eps) {
            *o = (a * *o as f64 + b * e as f64) as f32;
        }
        Ok(())
    }

    /// One ancestral DDPM step from `t` to `t − 1` with fresh noise `z ~ N(0, I)`:
    /// `μ = √ᾱ_{t−1}·β_t/(1−ᾱ_t)·x̂₀ + √α_t·(1−ᾱ_{t−1})/(1−ᾱ_t)·x_t`,
    /// `out = μ + σ_t·z` with `σ_t² = β_t(1−ᾱ_{t−1})/(1−ᾱ_t)` (no noise at `t = 0`).
    pub fn ddpm_step(
        &self,
        x_t: &[f32],
        eps: &[f32],
        t: usize,
        z: &[f32],
        out: &mut [f32],
    ) -> Result<()> {
        check_len("ddpm_step z", x_t.len(), z.len())?;
        self.check_t(t)?;
        let ab = self.alphas_cumprod[t];
        let ab_prev = if t == 0 {
            1.0
        } else {
            self.alphas_cumprod[t - 1]
        };
        let beta = self.betas[t];
        let c0 = ab_prev.sqrt() * beta / (1.0 - ab);
        let ct = (1.0 - beta).sqrt() * (1.0 - ab_prev) / (1.0 - ab);
        let sigma = if t == 0 {
            0.0
        } else {
            (beta * (1.0 - ab_prev) / (1.0 - ab)).max(1e-20).sqrt()
        };
        self.predict_x0(x_t, eps, t, out)?;
        for ((o, &x), &zz) in out.iter_mut().zip(x_t).zip(z) {
            *o = (c0 * *o as f64 + ct * x as f64 + sigma * zz as f64) as f32;
        }
        Ok(())
    }

    /// The DDIM timestep grid for `steps` steps, from noisiest to cleanest ("trailing"
    /// spacing: `t_k = round(N − k·N/steps) − 1`, `k = 0 … steps−1`; the first is `N − 1`).
    pub fn ddim_timesteps(&self, steps: usize) -> Result<Vec<usize>> {
        let n = self.cfg.num_train_timesteps;
        if steps == 0 || steps > n {
            return Err(DiffusionError::InvalidConfig {
                key: "sampler.steps",
                reason: format!("DDIM steps must lie in 1..={n}, got {steps}"),
            });
        }
        let ratio = n as f64 / steps as f64;
        Ok((0..steps)
            .map(|k| ((n as f64 - k as f64 * ratio).round() as usize).saturating_sub(1))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sched() -> NoiseSchedule {
        NoiseSchedule::new(ScheduleConfig::default()).unwrap()
    }

    /// ᾱ_t is strictly decreasing and stays inside the open interval (0, 1).
    #[test]
    fn alpha_bar_strictly_decreasing_in_unit_interval() {
        let s = sched();
        let ab = s.alphas_cumprod();
        assert_eq!(ab.len(), 100);
        for w in ab.windows(2) {
            assert!(w[1] < w[0], "ᾱ not decreasing: {} then {}", w[0], w[1]);
        }
        assert!(ab.iter().all(|&a| a > 0.0 && a < 1.0));
        assert!(s.betas().iter().all(|&b| b > 0.0 && b <= 0.999));
        // The last beta is the clipped one (f(1) = cos²(π/2) ≈ 0).
        assert!((s.betas()[99] - 0.999).abs() < 1e-12);
    }

    /// ᾱ_t matches the closed form f((t+1)/N)/f(0) wherever no β was clipped.
    #[test]
    fn alpha_bar_matches_closed_form() {
        let s = sched();
        for t in 0..99 {
            let closed = cos2((t + 1) as f64 / 100.0) / cos2(0.0);
            assert!((s.alphas_cumprod()[t] - closed).abs() < 1e-12, "t = {t}");
        }
    }

    /// The trailing DDIM grid starts at N−1, is strictly decreasing, and the full grid is N−1…0.
    #[test]
    fn ddim_grid() {
        let s = sched();
        assert_eq!(
            s.ddim_timesteps(10).unwrap(),
            vec![99, 89, 79, 69, 59, 49, 39, 29, 19, 9]
        );
        assert_eq!(
            s.ddim_timesteps(100).unwrap(),
            (0..100).rev().collect::<Vec<_>>()
        );
        assert!(s.ddim_timesteps(0).is_err());
        assert!(s.ddim_timesteps(101).is_err());
    }

    /// Bad configs and timesteps are typed errors.
    #[test]
    fn bad_inputs_error() {
        assert!(NoiseSchedule::new(ScheduleConfig {
            num_train_timesteps: 0,
            ..Default::default()
        })
        .is_err());
        assert!(NoiseSchedule::new(ScheduleConfig {
            beta_max: 1.0,
            ..Default::default()
        })
        .is_err());
        let s = sched();
        let mut out = [0.0f32; 2];
        assert!(matches!(
            s.add_noise(&[0.0; 2], &[0.0; 2], 100, &mut out),
            Err(DiffusionError::TimestepOutOfRange { t: 100, .. })
        ));
        assert!(s.add_noise(&[0.0; 2], &[0.0; 3], 5, &mut out).is_err());
        assert!(s
            .ddim_step(&[0.0; 2], &[0.0; 2], 5, Some(5), &mut out)
            .is_err());
    }

    /// DDPM at t = 0 with the exact ε returns x₀ (ᾱ_{-1} = 1, no noise is added).
    #[test]
    fn ddpm_last_step_is_x0() {
        let s = sched();
        let x0 = [0.3f32, -0.7];
        let eps = [1.2f32, -0.4];
        let mut xt = [0.0f32; 2];
        s.add_noise(&x0, &eps, 0, &mut xt).unwrap();
        let mut out = [0.0f32; 2];
        s.ddpm_step(&xt, &eps, 0, &[5.0, 5.0], &mut out).unwrap();
        for i in 0..2 {
            assert!((out[i] - x0[i]).abs() < 1e-5);
        }
    }

    proptest! {
        /// add_noise followed by the exact ε recovers x₀ (for x₀ inside the clip range).
        #[test]
        fn add_noise_then_exact_eps_recovers_x0(
            t in 0usize..100,
            x0 in proptest::collection::vec(-1.0f32..1.0, 1..16),
            seed in any::<u64>(),
        ) {
            let s = sched();
            let eps: Vec<f32> = (0..x0.len()).map(|i| (((seed.wrapping_add(i as u64) % 1000) as f32) / 250.0) - 2.0).collect();
            let mut xt = vec![0.0; x0.len()];
            s.add_noise(&x0, &eps, t, &mut xt).unwrap();
            let mut rec = vec![0.0; x0.len()];
            s.predict_x0(&xt, &eps, t, &mut rec).unwrap();
            // Error grows like |ε|·√(1−ᾱ)/√ᾱ·f32 eps; at t = 99, 1/√ᾱ ≈ 1e3.
            let tol = 1e-5 / s.alphas_cumprod()[t].sqrt() as f32 + 1e-6;
            for (a, b) in rec.iter().zip(&x0) {
                prop_assert!((a - b).abs() <= tol * 4.0, "t={} rec={} x0={}", t, a, b);
            }
        }

        /// One DDIM step with the oracle ε lands on √ᾱ_prev·x₀ + √(1−ᾱ_prev)·ε exactly.
        #[test]
        fn ddim_step_with_oracle_eps_is_closed_form(
            t in 1usize..100,
            frac in 0.0f64..1.0,
            x0 in proptest::collection::vec(-1.0f32..1.0, 1..16),
            e in proptest::collection::vec(-3.0f32..3.0, 16),
        ) {
            let s = sched();
            let eps = &e[..x0.len()];
            let tp = (frac * t as f64) as usize; // 0 ≤ tp < t
            let mut xt = vec![0.0; x0.len()];
            s.add_noise(&x0, eps, t, &mut xt).unwrap();
            let mut out = vec![0.0; x0.len()];
            s.ddim_step(&xt, eps, t, Some(tp), &mut out).unwrap();
            let ab = s.alphas_cumprod()[tp];
            for i in 0..x0.len() {
                let expect = ab.sqrt() * x0[i] as f64 + (1.0 - ab).sqrt() * eps[i] as f64;
                let tol = 2e-5 / s.alphas_cumprod()[t].sqrt() + 1e-5;
                prop_assert!((out[i] as f64 - expect).abs() <= tol, "out={} expect={}", out[i], expect);
            }
            // To the clean end: the clipped x₀ itself.
            s.ddim_step(&xt, eps, t, None, &mut out).unwrap();
            for i in 0..x0.len() {
                let tol = 2e-5 / s.alphas_cumprod()[t].sqrt() + 1e-5;
                prop_assert!((out[i] as f64 - x0[i] as f64).abs() <= tol);
            }
        }

        /// The DDPM step's mean is the closed-form posterior mean μ̃_t(x_t, x₀) when given the oracle ε.
        #[test]
        fn ddpm_step_oracle_is_posterior_mean(
            t in 1usize..100,
            x0 in proptest::collection::vec(-1.0f32..1.0, 1..8),
            z in proptest::collection::vec(-2.0f32..2.0, 8),
        ) {
            let s = sched();
            let n = x0.len();
            let eps: Vec<f32> = z[..n].iter().map(|v| -v).collect();
            let mut xt = vec![0.0; n];
            s.add_noise(&x0, &eps, t, &mut xt).unwrap();
            let mut out = vec![0.0; n];
            s.ddpm_step(&xt, &eps, t, &z[..n], &mut out).unwrap();
            let (ab, abp, beta) = (s.alphas_cumprod()[t], s.alphas_cumprod()[t - 1], s.betas()[t]);
            let sigma = (beta * (1.0 - abp) / (1.0 - ab)).sqrt();
            for i in 0..n {
                // Posterior q(x_{t−1} | x_t, x₀) has mean ᾱ-weighted combination (Ho et al. eq. 7).
                let mu = abp.sqrt() * beta / (1.0 - ab) * x0[i] as f64
                    + (1.0 - beta).sqrt() * (1.0 - abp) / (1.0 - ab) * xt[i] as f64;
                let expect = mu + sigma * z[i] as f64;
                let tol = 3e-5 / ab.sqrt() + 1e-5;
                prop_assert!((out[i] as f64 - expect).abs() <= tol, "out={} expect={}", out[i], expect);
            }
        }
    }
}
