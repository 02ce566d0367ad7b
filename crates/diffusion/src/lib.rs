//! resdock-diffusion (being written).
#![warn(missing_docs)]

mod checkpoint;
mod config;
mod dataset;
mod ema;
mod error;
mod init;
mod layers;
mod normalizer;
mod ops;
mod policy;
mod schedule;
mod train;
mod unet;

pub use checkpoint::{Checkpoint, CHECKPOINT_FORMAT};
pub use config::PolicyConfig;
pub use dataset::SequenceDataset;
pub use ema::Ema;
pub use error::{DiffusionError, Result};
pub use normalizer::MinMaxNormalizer;
pub use policy::DiffusionPolicy;
pub use schedule::{NoiseSchedule, Sampler, ScheduleConfig};
pub use train::{eval_denoising_loss, FitOptions, FitReport, Progress, TrainConfig, Trainer};
pub use unet::{ConditionalUnet1d, UnetConfig};

/// Default U-Net widths per level.
pub const DEFAULT_DOWN_DIMS: [usize; 3] = [32, 64, 128];
/// Default number of DDIM steps at inference.
pub const DEFAULT_DDIM_STEPS: usize = 8;
/// Default training epochs.
pub const DEFAULT_EPOCHS: usize = 100;
/// Default batch size.
pub const DEFAULT_BATCH_SIZE: usize = 256;
