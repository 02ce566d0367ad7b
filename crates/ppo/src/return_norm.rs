//! Reward scaling by a running standard deviation of the discounted return.
//!
//! ResiP (Ankile et al. 2024) divides its sparse reward by a running std of the returns and
//! clips it at 5; stable-baselines3's `VecNormalize(norm_reward=True)` and CleanRL's
//! `NormalizeReward` wrapper do the same. Per env the discounted return `R ← γ·R + r` is
//! accumulated, a running mean / variance (count 1e-4, mean 0, variance 1 at the start, the
//! parallel update of Chan et al.) is updated with the batch of `R` after every step, the reward
//! given to GAE is `clip(r / √(var + 1e-8), ±clip)`, and `R` restarts at 0 when the env's
//! episode ends. The rollout's metrics keep the raw reward.
//!
//! Only the running statistics outlive an iteration: the per-env returns restart with the
//! envs, which the trainer resets after every checkpoint, so a run resumed from a checkpoint
//! (the statistics are in it) continues exactly as the uninterrupted one.

use crate::error::{invalid, Result};

const EPS: f64 = 1e-8;

/// The running return statistics and the per-env discounted returns.
#[derive(Debug, Clone, PartialEq)]
pub struct ReturnNormalizer {
    gamma: f64,
    clip: f64,
    count: f64,
    mean: f64,
    var: f64,
    returns: Vec<f64>,
}

impl ReturnNormalizer {
    /// Fresh statistics for `num_envs` envs with discount `gamma`, clipping the scaled
    /// reward to `±clip`.
    pub fn new(num_envs: usize, gamma: f32, clip: f32) -> Result<Self> {
        if !(gamma > 0.0 && gamma <= 1.0) {
            return Err(invalid("gamma", format!("{gamma} is outside (0, 1]")));
        }
        if !(clip.is_finite() && clip > 0.0) {
            return Err(invalid(
                "reward_clip",
                format!("{clip} must be finite and > 0"),
            ));
        }
        Ok(Self {
            gamma: gamma as f64,
            clip: clip as f64,
            count: 1e-4,
            mean: 0.0,
            var: 1.0,
            returns: vec![0.0; num_envs],
        })
    }

    /// `(count, mean, var)` of the running statistics.
    pub fn stats(&self) -> [f64; 3] {
        [self.count, self.mean, self.var]
    }

    /// Restores the running statistics (from a checkpoint); see [`Self::check_stats`].
    pub fn set_stats(&mut self, stats: [f64; 3]) -> Result<()> {
        Self::check_stats(stats)?;
        [self.count, self.mean, self.var] = stats;
        Ok(())
    }

    /// Errors unless `[count, mean, var]` are statistics this normaliser can hold: all finite,
    /// `count > 0`, `var ≥ 0`.
    pub fn check_stats([count, mean, var]: [f64; 3]) -> Result<()> {
        if !(count.is_finite() && count > 0.0 && mean.is_finite() && var.is_finite() && var >= 0.0)
        {
            return Err(invalid("reward_norm.stats", format!("count {count}, mean {mean}, var {var}: count must be > 0 and var ≥ 0, all finite")));
        }
        Ok(())
    }

    /// Zeroes every env's running return (the envs were reset).
    pub fn reset_returns(&mut self) {
        self.returns.iter_mut().for_each(|r| *r = 0.0);
    }

    /// The current divisor `√(var + 1e-8)`.
    pub fn scale(&self) -> f64 {
        (self.var + EPS).sqrt()
    }

    /// Scales one step's rewards of all envs in place; `done[e]` ends env `e`'s return after
    /// this step.
    pub fn apply(&mut self, rewards: &mut [f32], done: &[bool]) -> Result<()> {
        let n = self.returns.len();
        if rewards.len() != n || done.len() != n {
            return Err(invalid(
                "rewards",
                format!(
                    "{} rewards and {} done flags for {n} envs",
                    rewards.len(),
                    done.len()
                ),
            ));
        }
        for (r, &x) in self.returns.iter_mut().zip(rewards.iter()) {
            *r = *r * self.gamma + x as f64;
        }
        let bm = self.returns.iter().sum::<f64>() / n as f64;
        let bv = self.returns.iter().map(|r| (r - bm).powi(2)).sum::<f64>() / n as f64;
        let (bc, tot) = (n as f64, self.count + n as f64);
        let delta = bm - self.mean;
        let m2 = self.var * self.count + bv * bc + delta * delta * self.count * bc / tot;
        self.mean += delta * bc / tot;
        self.var = m2 / tot;
        self.count = tot;
        let s = self.scale();
        for ((x, ret), &d) in rewards.iter_mut().zip(self.returns.iter_mut()).zip(done) {
            *x = (*x as f64 / s).clamp(-self.clip, self.clip) as f32;
            if d {
                *ret = 0.0;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn statistics_equal_the_two_pass_moments_of_every_return_seen() {
        // 3 envs, 40 steps of arbitrary rewards and episode ends: the running mean and
        // variance equal the plain moments of all returns seen (plus the 1e-4 prior).
        let mut rn = ReturnNormalizer::new(3, 0.9, 1e9).unwrap();
        let mut seen = Vec::new();
        let mut ret = [0f64; 3];
        for t in 0..40 {
            let mut r: Vec<f32> = (0..3)
                .map(|e| ((t * 7 + e * 3) % 5) as f32 * 0.5 - 0.5)
                .collect();
            let done: Vec<bool> = (0..3).map(|e| (t + e) % 9 == 0).collect();
            for e in 0..3 {
                ret[e] = ret[e] * (0.9f32 as f64) + r[e] as f64;
                seen.push(ret[e]);
            }
            let raw = r.clone();
            rn.apply(&mut r, &done).unwrap();
            let s = rn.scale();
            for e in 0..3 {
                assert!((r[e] as f64 - raw[e] as f64 / s).abs() < 1e-6);
                if done[e] {
                    ret[e] = 0.0;
                }
            }
        }
        let n = seen.len() as f64;
        let m = seen.iter().sum::<f64>() / n;
        let v = seen.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
        let [c, rm, rv] = rn.stats();
        // prior: count 1e-4 at mean 0, var 1
        let tot = n + 1e-4;
        let pm = m * n / tot;
        let pv = (v * n + 1e-4 + (m * m) * n * 1e-4 / tot) / tot;
        assert!(
            (c - tot).abs() < 1e-9 && (rm - pm).abs() < 1e-9 && (rv - pv).abs() < 1e-9,
            "{rm} {pm} {rv} {pv}"
        );
    }

    #[test]
    fn clip_bounds_the_scaled_reward_and_bad_settings_are_errors() {
        let mut rn = ReturnNormalizer::new(2, 0.995, 5.0).unwrap();
        // many zero returns shrink the variance, so a sparse reward of 1 is scaled far past 5
        for _ in 0..100 {
            rn.apply(&mut [0.0, 0.0], &[false, false]).unwrap();
        }
        let mut r = [1.0f32, -1.0];
        rn.apply(&mut r, &[false, false]).unwrap();
        assert_eq!(r, [5.0, -5.0]);
        assert!(ReturnNormalizer::new(2, 0.0, 5.0).is_err());
        assert!(ReturnNormalizer::new(2, 1.5, 5.0).is_err());
        assert!(ReturnNormalizer::new(2, 0.9, 0.0).is_err());
        assert!(ReturnNormalizer::new(2, 0.9, f32::NAN).is_err());
        assert!(rn.apply(&mut [0.0], &[false, false]).is_err());
        assert!(rn.set_stats([0.0, 0.0, 1.0]).is_err());
        assert!(rn.set_stats([1.0, 0.0, -1.0]).is_err());
        assert!(rn.set_stats([1.0, f64::NAN, 1.0]).is_err());
    }

    proptest! {
        /// Scaling is linear: the same rewards times k give, after the statistics have seen
        /// the same stream times k, the same scaled rewards (the std scales by |k| too).
        #[test]
        fn scaled_rewards_do_not_depend_on_the_reward_unit(k in 0.01f32..100.0, rs in prop::collection::vec(-1.0f32..1.0, 30)) {
            let mut a = ReturnNormalizer::new(1, 0.99, 1e9).unwrap();
            let mut b = ReturnNormalizer::new(1, 0.99, 1e9).unwrap();
            // the same prior, in each one's unit
            a.set_stats([1.0, 0.0, 1.0]).unwrap();
            b.set_stats([1.0, 0.0, (k as f64).powi(2)]).unwrap();
            for (t, &r) in rs.iter().enumerate() {
                let (mut x, mut y) = ([r], [r * k]);
                let done = [t % 7 == 6];
                a.apply(&mut x, &done).unwrap();
                b.apply(&mut y, &done).unwrap();
                prop_assert!((x[0] - y[0]).abs() <= 1e-3 * (1.0 + x[0].abs()), "{} vs {}", x[0], y[0]);
            }
        }
    }
}
