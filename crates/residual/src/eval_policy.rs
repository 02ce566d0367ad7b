//! The batched, episode-aware policy interface the evaluation drives.

use crate::error::Result;

/// A batched policy over the `N` slots of a vector env that knows where episodes start, so it
/// can keep per-env state (observation histories, chunks, held residuals).
///
/// Call order: `reset` once; then per step `act`, the vector env's step, `observe`; between
/// steps `reset_env` for a slot the caller restarted itself.
///
/// `active` (`[N]`) marks the slots that run an episode on this step: an idle slot is not
/// stepped by the caller ([`VecEnv::step_masked`](resdock_env::VecEnv::step_masked)), so the
/// policy must not advance its state (no replanning, no history push) and may leave its row of
/// `actions` as it is.
pub trait EvalPolicy {
    /// Every slot starts an episode; `obs` is `[N, D_o]`.
    fn reset(&mut self, obs: &[f32]) -> Result<()>;
    /// The actions `[N, D_a]` for the current observations `[N, D_o]` of the active slots.
    fn act(&mut self, obs: &[f32], active: &[bool], actions: &mut [f32]) -> Result<()>;
    /// The observations after a step (`[N, D_o]`) and which slots were auto-reset (`[N]`);
    /// `active` as given to the `act` before.
    fn observe(&mut self, obs: &[f32], active: &[bool], reset: &[bool]) -> Result<()>;
    /// Slot `env` was restarted by the caller with first observation `obs` (`[D_o]`).
    fn reset_env(&mut self, env: usize, obs: &[f32]) -> Result<()>;
}
