//! resdock-diffusion (being written).
#![warn(missing_docs)]

mod error;
mod init;
mod dataset;
mod layers;
mod normalizer;
mod ops;
mod schedule;
mod unet;

pub use dataset::SequenceDataset;
pub use error::{DiffusionError, Result};
pub use normalizer::MinMaxNormalizer;
pub use schedule::{NoiseSchedule, Sampler, ScheduleConfig};
pub use unet::{ConditionalUnet1d, UnetConfig};

/// Default U-Net widths per level.
pub const DEFAULT_DOWN_DIMS: [usize; 3] = [32, 64, 128];
/// Default number of DDIM steps at inference.
pub const DEFAULT_DDIM_STEPS: usize = 8;
