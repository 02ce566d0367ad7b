//! # resdock-diffusion — the diffusion action-chunking base policy
//!
//! A conditional 1-D temporal U-Net (Chi et al., *Diffusion Policy*) trained by DDPM
//! ε-prediction on demonstrations, sampled with DDIM (or full DDPM), and frozen behind the MDP
//! layer's [`ChunkPolicy`](resdock_env::ChunkPolicy) trait.
//!
//! ## Policy contract
//!
//! `predict_chunk(obs_history [B, T_o, D_o]) → chunk [B, T_a, D_a]` (flat row-major `f32`, raw
//! units in and out; the docking task: `T_o = 2`, `D_o = 20`, `T_a = 32`, `D_a = 6`). Row `T_o − 1`
//! of a history is the observation at the current step `t`; row `k` of the chunk is the action
//! for step `t + k`. Only the first `T_exec = 8` are executed before replanning:
//!
//! ```text
//! step:          t-1   t    t+1  …  t+7   t+8  …  t+31
//! history:      [o    o ]                                   T_o = 2 (first obs repeated at reset)
//! chunk:              a_t  a_t+1 … a_t+7 a_t+8 … a_t+31     T_a = 32 predicted
//! executed:           ████████████████                      T_exec = 8, then replan at t+8
//!                                        ░░░░░░░░░░░░░░     discarded
//! ```
//!
//! Inside: `c = vec(normalise(o))` `[B, T_o·D_o]`; `x_N ~ N(0, I)` `[B, T_a, D_a]` from the
//! policy's seeded RNG; for each sampler step `x_{t'} = step(x_t, ε_θ(x_t, t, c))` with the
//! predicted `x̂₀` clipped to `[-1, 1]`; the result is de-normalised with the action statistics.
//! Inference never changes weights or statistics; the same seed gives the same chunks.
//!
//! ## Training
//!
//! `L = E‖ε − ε_θ(√ᾱ_t·a₀ + √(1−ᾱ_t)·ε, t, c)‖²`, `t ~ U{0…99}`, squared-cosine `ᾱ_t`
//! ([`NoiseSchedule`]); AdamW (lr 1e-4, wd 1e-6), warm-up + cosine, global-norm clipping, EMA
//! (power 0.75, max 0.9999) whose weights are saved and used ([`Trainer`]). Windows of `T_o`
//! observations and `T_a` actions with edge padding make every demo step a sample
//! ([`SequenceDataset`]); min-max normalisation to `[-1, 1]` ([`MinMaxNormalizer`]).
//! [`Checkpoint`]: one safetensors file with weights, config and normalisers. A training run
//! can be killed at any instant: [`Trainer::fit`] writes its whole state after every epoch
//! ([`FitOptions::state`]: weights, EMA, AdamW moments, the RNG and the sample order, the loss
//! log) and [`Trainer::restore_state`] continues from it to the uninterrupted run's weights, bit
//! for bit; the final checkpoint is written only once training is complete.
//!
//! ## One production form, one oracle
//!
//! The network has one production form: a tensor-free dense engine that does all sampling and
//! training (`dense.rs`: one GEMM per layer, a tap-major im2col and a vectorised block tail;
//! `dense_grad.rs`: its hand-written backward pass). The candle model [`ConditionalUnet1d`],
//! built only from candle's stock operators, holds the trainable weights under the checkpoint's
//! keys, is the test oracle (the dense forward equals its forward, and the dense gradients equal
//! candle's autograd of it), and is the path to another candle device. The batch is split
//! across one-thread workers, one per core. Call [`init_cpu_threads`] at the start of `main`
//! (see its docs: candle's spinning element-wise pool oversubscribes small machines).
//!
//! ```
//! use resdock_diffusion::{Device, MinMaxNormalizer, PolicyConfig, Sampler, TrainConfig, Trainer, UnetConfig, DiffusionPolicy};
//! use resdock_env::ChunkPolicy;
//! // A tiny untrained policy: T_o = 2, T_a = 8, D_o = 3, D_a = 2.
//! let unet = UnetConfig { down_dims: vec![8, 16], diffusion_step_embed_dim: 8, ..UnetConfig::default() };
//! let cfg = PolicyConfig::new(2, 8, 3, 2, unet, Default::default());
//! let trainer = Trainer::new(cfg, TrainConfig::default(), &Device::Cpu)?;
//! let norm = |d| MinMaxNormalizer::from_min_max(vec![-1.0; d], vec![1.0; d]);
//! let ck = trainer.checkpoint(norm(3)?, norm(2)?, 0)?;
//! let mut policy = DiffusionPolicy::from_checkpoint(&ck, Sampler::Ddim { steps: 4 }, 0, &Device::Cpu)?;
//! let mut chunk = vec![0.0; 5 * 8 * 2];
//! policy.predict_chunk(&vec![0.0; 5 * 2 * 3], 5, &mut chunk)?;   // B = 5
//! assert!(chunk.iter().all(|a| (-1.0..=1.0).contains(a)));      // clipped, de-normalised to [-1, 1]
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]

mod adamw;
mod checkpoint;
mod config;
mod dataset;
mod dense;
mod dense_grad;
#[cfg(test)]
mod dense_vs_oracle;
mod ema;
mod error;
mod init;
mod layers;
mod normalizer;
mod param_map;
mod policy;
mod rng_state;
mod schedule;
mod tail_grad;
mod train;
mod unet;
mod unet_config;
mod workers;

/// The candle device type the policy runs on (re-exported so callers need no candle dependency).
pub use candle_core::Device;
pub use checkpoint::{Checkpoint, CHECKPOINT_FORMAT};
pub use config::PolicyConfig;
pub use dataset::SequenceDataset;
pub use error::{DiffusionError, Result};
pub use normalizer::MinMaxNormalizer;
pub use policy::DiffusionPolicy;
pub use schedule::{NoiseSchedule, Sampler, ScheduleConfig};
pub use train::{
    eval_denoising_loss, FitOptions, FitReport, Progress, TrainConfig, Trainer, TRAIN_STATE_FORMAT,
};
pub use unet::ConditionalUnet1d;
pub use unet_config::UnetConfig;

/// Default U-Net widths per level: `[32, 64, 128]`, 1.18 M parameters, 19.3 MFLOP per sample
/// at `T_a = 32` (Chi et al.'s `[256, 512, 1024]` is ~66 M; `[64, 128, 256]` costs 4× more per
/// sample). Chosen as the largest of the measured sizes whose training run on 2 CPU cores stays
/// within hours; see `docs/BENCHMARKS.md`.
pub const DEFAULT_DOWN_DIMS: [usize; 3] = [32, 64, 128];
/// Default number of DDIM steps at inference (cost is linear in steps; the docking task's
/// value is its experiment config's `dp.ddim_steps`, chosen there with its reason).
pub const DEFAULT_DDIM_STEPS: usize = 8;
/// Default training epochs of the library (the docking task's budget is its experiment config's
/// `dp.epochs`, chosen there from the DP's success-vs-epochs curve).
pub const DEFAULT_EPOCHS: usize = 100;
/// Default batch size.
pub const DEFAULT_BATCH_SIZE: usize = 256;

/// Makes candle run its element-wise kernels on the calling thread (`CANDLE_NUM_THREADS=1`,
/// unless the variable is already set), leaving matrix products multi-threaded, and pins
/// `RAYON_NUM_THREADS` (unless set) to the number of CPUs the process may use. Call it at the
/// start of `main`, before any tensor exists.
///
/// Why: candle 0.11 runs element-wise ops on its own pinned, spinning thread pool, next to
/// rayon's pool (used by GEMM and by this crate's workers). On a 2-core machine the two
/// pools oversubscribe the cores and the spin-waits dominate: a batch-64 U-Net forward took
/// 315 ms with candle's pool and 83 ms without it (measured under the same load).
/// And candle asks for the GEMM thread count on *every* matrix product; without
/// `RAYON_NUM_THREADS` that means `num_cpus::get_physical()`, which parses `/proc/cpuinfo`
/// each time: 40 % of a batch-1 forward (9.3 → 5.3 ms, batch 64: 86 → 63 ms).
pub fn init_cpu_threads() {
    // Single-threaded at this point of `main`: no other thread reads the environment.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // rayon's own default for its global pool; candle's default is the physical core count.
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        std::env::set_var("RAYON_NUM_THREADS", n.to_string());
    }
}

/// Keeps freed memory in the process for reuse (glibc's `malloc` on Linux; elsewhere it does
/// nothing). Call it at the start of `main`, before any thread starts.
///
/// Why: glibc's `malloc` serves a large buffer with its own `mmap` and hands it back to the
/// kernel when it is freed, and trims its heaps when their free top grows, so the next
/// allocation faults in fresh zeroed pages. A DP training step allocates and frees its
/// activations, gradients and weight copies (tens of MB): with glibc's defaults, 6 epochs of
/// the default `train-dp` took ≈ 520 k page faults, and ≈ 36 k with this. Here the `mmap`
/// threshold is pinned at 32 MiB (glibc's largest dynamic value; a buffer below it comes from
/// the heap) and the heaps are trimmed only past 1 GiB of free top. The peak resident memory
/// rose by 5 % (141 → 148 MB for that training); no result depends on it.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: `mallopt` only sets two of glibc malloc's tuning parameters; both values are in
    // their documented ranges. A refused value (return 0) leaves glibc's default: a slower
    // process, not a wrong one.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

/// Test helper: `max |a − b|` over all elements (shapes must agree).
#[cfg(test)]
pub(crate) fn max_abs_diff(a: &candle_core::Tensor, b: &candle_core::Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}
