//! # resdock-ppo — the PPO residual learner
#![warn(missing_docs)]

mod actor;
mod adam;
mod agent;
mod compose;
mod config;
mod critic;
mod error;
mod gae;
mod loss;
mod mlp;
mod normalizer;
mod storage;
mod update;

pub use actor::GaussianActor;
pub use agent::ActorCritic;
pub use compose::compose;
pub use config::{LrSchedule, NetConfig, ObsNormConfig, PpoConfig, ResidualMode};
pub use critic::Critic;
pub use error::{PpoError, Result};
pub use gae::{compute_gae, GaeInput};
pub use normalizer::ObsNormalizer;
pub use storage::RolloutStorage;
pub use update::UpdateStats;
