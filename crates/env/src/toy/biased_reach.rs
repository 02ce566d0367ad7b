//! `BiasedReach`: `PointReach` with a scripted chunk expert that carries a systematic bias.

use crate::toy::{PointReach, PointReachConfig, PointReachMetrics};
use crate::{derive_seed, BoxSpace, ChunkPolicy, ChunkSpec, Env, EnvError, Info, Result, Step};

/// Parameters of [`BiasedReach`] and its [`BiasedReachExpert`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct BiasedReachConfig {
    /// The point-mass task. Default: [`PointReachConfig::default`] with a tighter
    /// `goal_radius = 0.025` m (so the biased expert misses it).
    pub reach: PointReachConfig,
    /// `b`: magnitude of the expert's goal-estimate error per dimension, m. Default 0.04
    /// (`‖δ‖ = b·√d = 0.057` m in 2-D, more than twice the goal radius).
    pub bias: f64,
    /// `λ`: fraction of the remaining (estimated) distance the expert plans to cover per step.
    /// Default 0.2.
    pub expert_gain: f64,
    /// `T_o` of the expert's [`ChunkSpec`] (it uses only the last observation). Default 2.
    pub obs_horizon: usize,
    /// `T_a` of the expert's [`ChunkSpec`]. Default 16.
    pub action_horizon: usize,
    /// Keys the hash that picks the bias pattern from the goal. Default 0.
    pub bias_seed: u64,
}

impl Default for BiasedReachConfig {
    fn default() -> Self {
        Self {
            reach: PointReachConfig {
                goal_radius: 0.025,
                ..PointReachConfig::default()
            },
            bias: 0.04,
            expert_gain: 0.2,
            obs_horizon: 2,
            action_horizon: 16,
            bias_seed: 0,
        }
    }
}

impl BiasedReachConfig {
    /// Checks every field's range.
    ///
    /// Errors: [`EnvError::InvalidConfig`] naming the field.
    pub fn validate(&self) -> Result<()> {
        self.reach.validate()?;
        let bad = |key: &'static str, reason: String| Err(EnvError::InvalidConfig { key, reason });
        if !(self.bias.is_finite() && self.bias >= 0.0 && self.bias <= 0.2) {
            return bad("bias", format!("must be in [0, 0.2] m, got {}", self.bias));
        }
        if !(self.expert_gain.is_finite() && self.expert_gain > 0.0 && self.expert_gain <= 1.0) {
            return bad(
                "expert_gain",
                format!("must be in (0, 1], got {}", self.expert_gain),
            );
        }
        if self.obs_horizon == 0 {
            return bad("obs_horizon", "must be ≥ 1, got 0".into());
        }
        if self.action_horizon == 0 {
            return bad("action_horizon", "must be ≥ 1, got 0".into());
        }
        Ok(())
    }

    /// The smallest per-dimension residual contribution `|α·r|` that holds the point on the true
    /// goal against the expert when `T_exec` actions of each chunk are executed:
    /// `c · λ · b / step_size` with `c = (1 − (1 − λ)^T_exec) / (λ·T_exec) ∈ (0, 1]`.
    ///
    /// With the defaults: 0.042 for `T_exec = 8`, 0.080 for `T_exec = 1` — below `α = 0.1`.
    pub fn required_correction(&self, exec_horizon: usize) -> f64 {
        let (l, t) = (self.expert_gain, exec_horizon.max(1) as f64);
        let c = (1.0 - (1.0 - l).powf(t)) / (l * t);
        c * l * self.bias / self.reach.step_size
    }
}

/// [`PointReach`] dynamics, observation and hold reward (with the tighter default goal
/// radius of [`BiasedReachConfig`]), paired with a scripted, systematically biased chunk
/// expert ([`BiasedReach::expert`]).
///
/// The expert's error is an offset in its goal estimate, `ĝ = g + δ` with
/// `δ_i = ±b` (sign pattern = bits of a keyed hash of the goal's `f32` bits): constant
/// within an episode, pseudo-random across episodes, and not recoverable from any simple
/// feature of the observation. Alone the expert converges to `ĝ`, `‖δ‖ = b√d` away from the
/// goal, so it succeeds only when its approach path happens to cross the goal region (≈ 1 %
/// with the defaults). The observation holds the true position and goal, so a per-step
/// residual that pushes towards the goal removes the bias: see
/// [`BiasedReachConfig::required_correction`] for how large it must be (≤ 0.08 per
/// dimension with the defaults, i.e. achievable with `α = 0.1`, `|r| ≤ 1`).
#[derive(Debug, Clone)]
pub struct BiasedReach {
    inner: PointReach,
    cfg: BiasedReachConfig,
}

impl BiasedReach {
    /// A new env; call [`Env::reset`] before stepping.
    ///
    /// Errors: an out-of-range config field ([`EnvError::InvalidConfig`]).
    pub fn new(cfg: BiasedReachConfig) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            inner: PointReach::new(cfg.reach.clone())?,
            cfg,
        })
    }

    /// The parameters.
    pub fn config(&self) -> &BiasedReachConfig {
        &self.cfg
    }

    /// The scripted biased expert for this env's parameters.
    pub fn expert(&self) -> BiasedReachExpert {
        BiasedReachExpert {
            cfg: self.cfg.clone(),
        }
    }

    /// The underlying point-mass env (position, goal).
    pub fn point(&self) -> &PointReach {
        &self.inner
    }
}

impl Env for BiasedReach {
    type Metrics = PointReachMetrics;

    fn observation_space(&self) -> &BoxSpace {
        self.inner.observation_space()
    }

    fn action_space(&self) -> &BoxSpace {
        self.inner.action_space()
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info<PointReachMetrics>)> {
        self.inner.reset(seed)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step<PointReachMetrics>> {
        self.inner.step(action)
    }
}

/// The scripted base policy of [`BiasedReach`]: from the last observation `[x, g]` it plans a
/// chunk towards its biased goal estimate `ĝ = g + δ(g)` by proportional control,
/// `a_k = clamp(λ·(ĝ − x̂_k) / step_size, −1, 1)`, `x̂_{k+1} = clamp(x̂_k + step_size·a_k, −1, 1)`,
/// `x̂_0 = x` (open loop within the chunk).
#[derive(Debug, Clone)]
pub struct BiasedReachExpert {
    cfg: BiasedReachConfig,
}

impl BiasedReachExpert {
    /// The expert for the given parameters.
    ///
    /// Errors: an out-of-range config field ([`EnvError::InvalidConfig`]).
    pub fn new(cfg: BiasedReachConfig) -> Result<Self> {
        cfg.validate()?;
        Ok(Self { cfg })
    }

    /// The goal-estimate error `δ(g)` the expert makes for goal `g` (`d` components), m.
    pub fn bias_for_goal(&self, goal: &[f32]) -> Vec<f64> {
        let mut h = self.cfg.bias_seed;
        for (i, g) in goal.iter().enumerate() {
            h = derive_seed(h ^ g.to_bits() as u64, i as u64);
        }
        (0..goal.len())
            .map(|i| {
                if (h >> i) & 1 == 1 {
                    self.cfg.bias
                } else {
                    -self.cfg.bias
                }
            })
            .collect()
    }
}

impl ChunkPolicy for BiasedReachExpert {
    fn chunk_spec(&self) -> ChunkSpec {
        let d = self.cfg.reach.dim;
        ChunkSpec {
            obs_horizon: self.cfg.obs_horizon,
            action_horizon: self.cfg.action_horizon,
            obs_dim: 2 * d,
            action_dim: d,
        }
    }

    fn predict_chunk(
        &mut self,
        obs_history: &[f32],
        batch: usize,
        chunk: &mut [f32],
    ) -> Result<()> {
        let spec = self.chunk_spec();
        let (d, h, c) = (
            spec.action_dim,
            spec.obs_horizon * spec.obs_dim,
            spec.action_horizon * spec.action_dim,
        );
        crate::check_len(
            "BiasedReachExpert obs history",
            batch * h,
            obs_history.len(),
        )?;
        crate::check_len("BiasedReachExpert chunk", batch * c, chunk.len())?;
        crate::check_finite("BiasedReachExpert obs history", obs_history)?;
        let (s, l) = (self.cfg.reach.step_size, self.cfg.expert_gain);
        for (hist, out) in obs_history.chunks_exact(h).zip(chunk.chunks_exact_mut(c)) {
            let last = &hist[h - 2 * d..];
            let (x, g) = last.split_at(d);
            let delta = self.bias_for_goal(g);
            let mut xh = [0.0f64; 3];
            let mut gh = [0.0f64; 3];
            for i in 0..d {
                xh[i] = x[i] as f64;
                gh[i] = g[i] as f64 + delta[i];
            }
            for row in out.chunks_exact_mut(d) {
                for i in 0..d {
                    let a = (l * (gh[i] - xh[i]) / s).clamp(-1.0, 1.0);
                    row[i] = a as f32;
                    xh[i] = (xh[i] + s * a).clamp(-1.0, 1.0);
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{RecedingHorizon, SyncVecEnv, VecEnv};

    /// Runs the expert with a receding horizon (`T_exec = 8`) on 16 envs until `episodes`
    /// episodes ended, adding `0.1·clamp(residual(obs, base), -1, 1)` per step; returns the success rate.
    fn success_rate(
        residual: impl Fn(&[f32], &[f32]) -> Vec<f32>,
        episodes: usize,
        dim: usize,
    ) -> f64 {
        let cfg = BiasedReachConfig {
            reach: PointReachConfig {
                dim,
                ..BiasedReachConfig::default().reach
            },
            ..Default::default()
        };
        let n = 16;
        let envs: Vec<_> = (0..n)
            .map(|_| BiasedReach::new(cfg.clone()).unwrap())
            .collect();
        let mut expert = envs[0].expert();
        let mut venv = SyncVecEnv::new(envs).unwrap();
        let mut rh = RecedingHorizon::new(expert.chunk_spec(), 8, n).unwrap();
        let mut obs = venv.reset(123).unwrap();
        rh.reset(&obs).unwrap();
        let mut base = vec![0.0; n * dim];
        let (mut ended, mut succeeded) = (0, 0);
        while ended < episodes {
            rh.next_actions(&mut expert, &mut base).unwrap();
            let mut act = base.clone();
            for i in 0..n {
                let r = residual(
                    &obs[i * 2 * dim..(i + 1) * 2 * dim],
                    &base[i * dim..(i + 1) * dim],
                );
                for j in 0..dim {
                    act[i * dim + j] += 0.1 * r[j].clamp(-1.0, 1.0);
                }
            }
            let s = venv.step(&act).unwrap();
            for e in s.episodes.iter().flatten() {
                ended += 1;
                succeeded += e.terminated as usize;
            }
            let resets: Vec<bool> = (0..n).map(|i| s.done(i)).collect();
            rh.observe(&s.obs, &resets).unwrap();
            obs = s.obs;
        }
        succeeded as f64 / ended as f64
    }

    /// Proportional residual towards the true goal, read from the observation `[x, g]`.
    fn towards_goal(gain: f32) -> impl Fn(&[f32], &[f32]) -> Vec<f32> {
        move |o: &[f32], _: &[f32]| {
            let d = o.len() / 2;
            (0..d).map(|i| gain * (o[d + i] - o[i])).collect()
        }
    }

    /// The contract: the biased expert alone succeeds < 20 %; with a per-step residual
    /// bounded by α = 0.1 that corrects towards the observed goal it succeeds ≈ 100 %.
    #[test]
    fn base_fails_and_closed_loop_residual_fixes_it() {
        for dim in [2, 3] {
            let base = success_rate(|_, b| vec![0.0; b.len()], 200, dim);
            assert!(base < 0.2, "dim {dim}: base success {base}");
            let fixed = success_rate(towards_goal(50.0), 200, dim);
            assert!(fixed >= 0.97, "dim {dim}: corrected success {fixed}");
            let bang = success_rate(towards_goal(1e4), 200, dim);
            assert!(
                bang >= 0.97,
                "dim {dim}: bang-bang corrected success {bang}"
            );
            eprintln!("BiasedReach dim {dim}: base {base:.3}, P-residual {fixed:.3}, bang-bang residual {bang:.3}");
        }
    }

    /// Law: the needed correction is below α = 0.1 for the defaults at every T_exec, and equals
    /// `λb/s` at T_exec = 1 (closed-loop P-control steady state).
    #[test]
    fn required_correction_is_achievable() {
        let c = BiasedReachConfig::default();
        assert!((c.required_correction(1) - 0.08).abs() < 1e-12);
        assert!((c.required_correction(8) - 0.0416).abs() < 1e-3);
        for t in 1..=c.action_horizon {
            assert!(c.required_correction(t) < 0.1);
            assert!(
                c.required_correction(t + 1) < c.required_correction(t),
                "monotone in T_exec"
            );
        }
    }

    /// Law: the bias is a function of the goal (constant within an episode), of magnitude `b`
    /// per dimension, and takes every sign pattern across goals.
    #[test]
    fn bias_depends_only_on_the_goal() {
        let ex = BiasedReachExpert::new(BiasedReachConfig::default()).unwrap();
        assert_eq!(
            ex.bias_for_goal(&[0.3, -0.2]),
            ex.bias_for_goal(&[0.3, -0.2])
        );
        let mut patterns = std::collections::HashSet::new();
        for k in 0..64 {
            let b = ex.bias_for_goal(&[k as f32 * 0.01, 0.5]);
            assert!(b.iter().all(|v| v.abs() == 0.04));
            patterns.insert((b[0] > 0.0, b[1] > 0.0));
        }
        assert_eq!(patterns.len(), 4);
        // The expert's plan converges to g + δ, not g.
        let mut ex = ex;
        let mut chunk = vec![0.0; 32];
        let (x, g) = ([0.1f32, 0.1], [0.3f32, -0.2]);
        let hist = [x[0], x[1], g[0], g[1], x[0], x[1], g[0], g[1]];
        ex.predict_chunk(&hist, 1, &mut chunk).unwrap();
        let delta = ex.bias_for_goal(&g);
        let mut p = [x[0] as f64, x[1] as f64];
        for row in chunk.chunks_exact(2) {
            for i in 0..2 {
                assert!(row[i].abs() <= 1.0);
                p[i] += 0.1 * row[i] as f64;
            }
        }
        for i in 0..2 {
            let target = g[i] as f64 + delta[i];
            assert!((p[i] - target).abs() < 0.02, "{p:?} vs {target}");
        }
        assert!(matches!(
            ex.predict_chunk(&hist[..4], 1, &mut chunk),
            Err(EnvError::ShapeMismatch { .. })
        ));
    }
}
