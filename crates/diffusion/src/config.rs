//! The resolved configuration of a diffusion policy (stored in every checkpoint).

use std::collections::BTreeMap;

use resdock_env::ChunkSpec;
use serde::{Deserialize, Serialize};

use crate::error::{DiffusionError, Result};
use crate::schedule::ScheduleConfig;
use crate::unet_config::UnetConfig;

/// Everything that fixes a trained policy's shapes and numerics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// `T_o`: observations in the conditioning history (default 2).
    pub obs_horizon: usize,
    /// `T_a`: actions per predicted chunk (the paper: 32).
    pub action_horizon: usize,
    /// `D_o`: observation dimension (the docking task: 20).
    pub obs_dim: usize,
    /// `D_a`: action dimension (the docking task: 6).
    pub action_dim: usize,
    /// The denoiser (`input_dim = D_a`, `global_cond_dim = T_o·D_o`).
    pub unet: UnetConfig,
    /// The noise schedule.
    pub schedule: ScheduleConfig,
    /// Facts about the training data that the inputs depend on but the shapes do not show
    /// (e.g. `observation.frame = "goal-relative"`). Stored in the checkpoint, so that an
    /// application can refuse a policy trained on differently encoded observations. Empty by
    /// default, and absent from older checkpoints.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub data_tags: BTreeMap<String, String>,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self::new(
            2,
            32,
            20,
            6,
            UnetConfig::default(),
            ScheduleConfig::default(),
        )
    }
}

impl PolicyConfig {
    /// A config whose U-Net input and conditioning sizes are derived from the shapes.
    pub fn new(
        obs_horizon: usize,
        action_horizon: usize,
        obs_dim: usize,
        action_dim: usize,
        unet: UnetConfig,
        schedule: ScheduleConfig,
    ) -> Self {
        let unet = UnetConfig {
            input_dim: action_dim,
            // Saturating: an overflowing `T_o·D_o` is refused by `validate`.
            global_cond_dim: obs_horizon.saturating_mul(obs_dim),
            ..unet
        };
        Self {
            obs_horizon,
            action_horizon,
            obs_dim,
            action_dim,
            unet,
            schedule,
            data_tags: BTreeMap::new(),
        }
    }

    /// The policy's shape contract.
    pub fn chunk_spec(&self) -> ChunkSpec {
        ChunkSpec {
            obs_horizon: self.obs_horizon,
            action_horizon: self.action_horizon,
            obs_dim: self.obs_dim,
            action_dim: self.action_dim,
        }
    }

    /// Checks every field and their consistency.
    pub fn validate(&self) -> Result<()> {
        let bad = |key, reason: String| Err(DiffusionError::InvalidConfig { key, reason });
        if self.obs_horizon == 0 || self.obs_dim == 0 || self.action_dim == 0 {
            return bad(
                "policy",
                "obs_horizon, obs_dim and action_dim must be positive".into(),
            );
        }
        self.unet.validate()?;
        let m = self.unet.horizon_multiple();
        if self.action_horizon == 0 || !self.action_horizon.is_multiple_of(m) {
            return bad(
                "policy.action_horizon",
                format!(
                    "must be a positive multiple of {m} for {} U-Net levels, got {}",
                    self.unet.down_dims.len(),
                    self.action_horizon
                ),
            );
        }
        if self.unet.input_dim != self.action_dim {
            return bad(
                "unet.input_dim",
                format!("{} ≠ action_dim {}", self.unet.input_dim, self.action_dim),
            );
        }
        let Some(cond) = self.obs_horizon.checked_mul(self.obs_dim) else {
            return bad(
                "policy",
                format!(
                    "obs_horizon·obs_dim = {}·{} overflows",
                    self.obs_horizon, self.obs_dim
                ),
            );
        };
        if self.unet.global_cond_dim != cond {
            return bad(
                "unet.global_cond_dim",
                format!(
                    "{} ≠ obs_horizon·obs_dim = {cond}",
                    self.unet.global_cond_dim
                ),
            );
        }
        crate::schedule::NoiseSchedule::new(self.schedule)?;
        Ok(())
    }
}
