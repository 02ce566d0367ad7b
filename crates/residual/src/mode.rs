//! How a residual is combined with its base policy, and what a learned residual actor offers
//! the shared composition.

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::normalizer::ObsNormalizer;

/// How the learned policy is combined with the base policy (paper §2.3, §3.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ResidualMode {
    /// The method (Resi): a residual at every control step,
    /// `a_t = clip(a_base_t + α·u_t)`, `u_t ~ π_res(·| o_t, a_base_t)`; base actions from the
    /// MDP layer's `RecedingHorizon`.
    PerStep,
    /// The C-Resi ablation: the residual is drawn only at chunk boundaries (every `T_exec`
    /// steps, and right after a reset) from `(o_t, a_base_t)` at the boundary, and the same
    /// correction is added to every action of that executed chunk. A PPO decision is one
    /// chunk: its reward is `Σ_k γ^k r_{t+k}` over the executed steps and its discount is
    /// `γ^{T_exec}` (`γ^k` when the episode or the rollout ends after `k` steps).
    ChunkLevel,
    /// The PPO-from-scratch baseline: no base policy, `a_t = clip(u_t)`, `u_t ~ π(·|o_t)`
    /// (α is ignored, i.e. 1), normal initialisation; same PPO otherwise.
    Scratch,
}

/// A learned residual policy as the shared composition ([`ComposedPolicy`](crate::ComposedPolicy))
/// sees it: its mode, its frozen observation normaliser and its deterministic output.
///
/// PPO's Gaussian actor-critic gives its mean; an off-policy learner its deterministic actor.
pub trait ResidualActor {
    /// The mode the actor was built for.
    fn mode(&self) -> ResidualMode;
    /// `D_a`.
    fn action_dim(&self) -> usize;
    /// The observation normaliser (used frozen by the composition).
    fn normalizer(&self) -> &ObsNormalizer;
    /// The deterministic residual `u(ô, a_base)` for a batch of `n`: normalised observations
    /// `[n, D_o]` and base actions `[n, D_a]` (ignored in the scratch mode) in, `[n, D_a]` out,
    /// before the scale α and the clip.
    fn residual_mean(&self, obs_norm: &[f32], base: &[f32], n: usize) -> Result<Vec<f32>>;

    /// How many consecutive control steps one output of [`residual_mean`](Self::residual_mean)
    /// covers. 1 (the default): one correction per output, at every step (Resi) or held for
    /// the executed chunk (C-Resi). `T_exec` for a chunk residual (Policy Decorator's
    /// chunk-level SAC, mode [`ResidualMode::ChunkLevel`]): one output is the executed chunk's
    /// sequence of corrections, `[n, T_exec·D_a]` (step `k` of the chunk gets row block `k`),
    /// and its `base` input is the executed part of the base chunk, `[n, T_exec·D_a]`.
    fn residual_steps(&self) -> usize {
        1
    }
}
