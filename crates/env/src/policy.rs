//! Policy traits: per-step policies and action-chunking policies.

use crate::Result;

/// A policy that maps a batch of observations to a batch of actions.
pub trait Policy {
    /// Writes actions `[batch, action_dim]` for observations `[batch, obs_dim]` (row-major).
    fn act(&mut self, obs: &[f32], batch: usize, actions: &mut [f32]) -> Result<()>;
}

/// The shapes of an action-chunking policy's contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ChunkSpec {
    /// `T_o`: the number of past observations the policy conditions on (the current one last).
    pub obs_horizon: usize,
    /// `T_a`: the number of actions in a predicted chunk (the first is for the current step).
    pub action_horizon: usize,
    /// `D_o`: the observation dimension.
    pub obs_dim: usize,
    /// `D_a`: the action dimension.
    pub action_dim: usize,
}

/// An action-chunking policy (Diffusion Policy's contract):
/// `[B, T_o, D_o]` observation histories → `[B, T_a, D_a]` action chunks.
///
/// The history of env `b` is `obs_history[b, 0..T_o, :]`, oldest first; its last row is the
/// observation at the current step `t`. The chunk's row `k` is the action for step `t + k`.
pub trait ChunkPolicy {
    /// The shapes this policy works with.
    fn chunk_spec(&self) -> ChunkSpec;

    /// Predicts one chunk per history. `obs_history` has length `batch·T_o·D_o`, `chunk` has
    /// length `batch·T_a·D_a`.
    fn predict_chunk(&mut self, obs_history: &[f32], batch: usize, chunk: &mut [f32])
        -> Result<()>;

    /// The position of the policy's random stream (a diffusion sampler's noise), as opaque
    /// bytes that [`set_rng_state`](Self::set_rng_state) takes back: a training checkpoint
    /// carries it, so a run resumed from the checkpoint draws the same noise as the run that
    /// was not interrupted. `None` (the default): the policy draws no random numbers.
    fn rng_state(&self) -> Option<Vec<u8>> {
        None
    }

    /// Puts the random stream where [`rng_state`](Self::rng_state) found it. The default
    /// refuses: a policy without a stream cannot take one.
    fn set_rng_state(&mut self, state: &[u8]) -> Result<()> {
        Err(crate::EnvError::InvalidConfig {
            key: "rng_state",
            reason: format!(
                "this chunk policy has no random stream to restore ({} bytes given)",
                state.len()
            ),
        })
    }
}

/// A chunk policy whose only randomness is one initial noise per chunk, which a caller may
/// choose instead of the policy's own draw: a diffusion policy sampled with DDIM. DSRL
/// (Wagenmaker et al. 2025) learns a policy in this noise space and leaves the weights alone.
pub trait NoiseSteerable: ChunkPolicy {
    /// Predicts one chunk per history from the given initial noises `noise`
    /// (`[batch, T_a, D_a]`, the sampler's `x_T`) instead of drawing them; the policy's own
    /// random stream is left where it was. Given the noise the policy would draw, the chunks
    /// are its own.
    fn predict_from_noise(
        &mut self,
        obs_history: &[f32],
        batch: usize,
        noise: &[f32],
        chunk: &mut [f32],
    ) -> Result<()>;
}

impl<P: NoiseSteerable + ?Sized> NoiseSteerable for &mut P {
    fn predict_from_noise(
        &mut self,
        obs_history: &[f32],
        batch: usize,
        noise: &[f32],
        chunk: &mut [f32],
    ) -> Result<()> {
        (**self).predict_from_noise(obs_history, batch, noise, chunk)
    }
}

impl<P: Policy + ?Sized> Policy for &mut P {
    fn act(&mut self, obs: &[f32], batch: usize, actions: &mut [f32]) -> Result<()> {
        (**self).act(obs, batch, actions)
    }
}

impl<P: Policy + ?Sized> Policy for Box<P> {
    fn act(&mut self, obs: &[f32], batch: usize, actions: &mut [f32]) -> Result<()> {
        (**self).act(obs, batch, actions)
    }
}

impl<P: ChunkPolicy + ?Sized> ChunkPolicy for &mut P {
    fn chunk_spec(&self) -> ChunkSpec {
        (**self).chunk_spec()
    }
    fn predict_chunk(
        &mut self,
        obs_history: &[f32],
        batch: usize,
        chunk: &mut [f32],
    ) -> Result<()> {
        (**self).predict_chunk(obs_history, batch, chunk)
    }
    fn rng_state(&self) -> Option<Vec<u8>> {
        (**self).rng_state()
    }
    fn set_rng_state(&mut self, state: &[u8]) -> Result<()> {
        (**self).set_rng_state(state)
    }
}

impl<P: ChunkPolicy + ?Sized> ChunkPolicy for Box<P> {
    fn chunk_spec(&self) -> ChunkSpec {
        (**self).chunk_spec()
    }
    fn predict_chunk(
        &mut self,
        obs_history: &[f32],
        batch: usize,
        chunk: &mut [f32],
    ) -> Result<()> {
        (**self).predict_chunk(obs_history, batch, chunk)
    }
    fn rng_state(&self) -> Option<Vec<u8>> {
        (**self).rng_state()
    }
    fn set_rng_state(&mut self, state: &[u8]) -> Result<()> {
        (**self).set_rng_state(state)
    }
}
