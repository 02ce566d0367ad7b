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
/// The candle device type the policy runs on (re-exported so callers need no candle dependency).
pub use candle_core::Device;

/// Default U-Net widths per level.
pub const DEFAULT_DOWN_DIMS: [usize; 3] = [32, 64, 128];
/// Default number of DDIM steps at inference.
pub const DEFAULT_DDIM_STEPS: usize = 8;
/// Default training epochs.
pub const DEFAULT_EPOCHS: usize = 100;
/// Default batch size.
pub const DEFAULT_BATCH_SIZE: usize = 256;

/// Makes candle run its element-wise kernels on the calling thread (`CANDLE_NUM_THREADS=1`,
/// unless the variable is already set), leaving matrix products multi-threaded (they follow
/// `RAYON_NUM_THREADS`). Call it at the start of `main`, before any tensor exists.
///
/// Why: candle 0.11 runs element-wise ops on its own pinned, spinning thread pool, next to
/// rayon's pool (used by GEMM and by this crate's fused operators). On a 2-core machine the two
/// pools oversubscribe the cores and the spin-waits dominate: a batch-64 U-Net forward took
/// 315 ms with candle's pool and 83 ms without it (measured under the same load).
pub fn init_cpu_threads() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // Single-threaded at this point of `main`: no other thread reads the environment.
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
}
