//! Rollout storage shaped `[steps, envs, …]`.

/// One iteration's transitions, every buffer flat row-major `[num_steps, num_envs, …]`.
#[derive(Debug, Clone)]
pub struct RolloutStorage {
    /// Steps per env.
    pub num_steps: usize,
    /// Number of envs.
    pub num_envs: usize,
    /// Observation dimension `D_o`.
    pub obs_dim: usize,
    /// Action dimension `D_a`.
    pub action_dim: usize,
    /// Normalised observations `ô_t` (statistics of collection time), `[S, N, D_o]`.
    pub obs: Vec<f32>,
    /// Base actions `a_base_t` (0 in scratch mode), `[S, N, D_a]`.
    pub base_actions: Vec<f32>,
    /// Pre-clip residual samples `u_t`, `[S, N, D_a]`.
    pub residuals: Vec<f32>,
    /// `log π_old(u_t | ·)`, `[S, N]`.
    pub log_probs: Vec<f32>,
    /// `V_old(ô_t)`, `[S, N]`.
    pub values: Vec<f32>,
    /// Rewards, `[S, N]`.
    pub rewards: Vec<f32>,
    /// Termination flags, `[S, N]`.
    pub terminated: Vec<bool>,
    /// Truncation flags, `[S, N]`.
    pub truncated: Vec<bool>,
    /// `V(final_obs)` for truncated steps, `[S, N]`.
    pub final_values: Vec<f32>,
    /// Whether a PPO decision was taken at the step, `[S, N]`.
    pub decisions: Vec<bool>,
}

impl RolloutStorage {
    /// Zeroed storage.
    pub fn new(num_steps: usize, num_envs: usize, obs_dim: usize, action_dim: usize) -> Self {
        let sn = num_steps * num_envs;
        Self {
            num_steps,
            num_envs,
            obs_dim,
            action_dim,
            obs: vec![0.0; sn * obs_dim],
            base_actions: vec![0.0; sn * action_dim],
            residuals: vec![0.0; sn * action_dim],
            log_probs: vec![0.0; sn],
            values: vec![0.0; sn],
            rewards: vec![0.0; sn],
            terminated: vec![false; sn],
            truncated: vec![false; sn],
            final_values: vec![0.0; sn],
            decisions: vec![false; sn],
        }
    }

    /// The flat indices `t·N + e` of the decision steps (the PPO samples).
    pub fn decision_indices(&self) -> Vec<u32> {
        (0..self.decisions.len() as u32)
            .filter(|&i| self.decisions[i as usize])
            .collect()
    }
}
