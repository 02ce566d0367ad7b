//! Evaluates a diffusion-policy checkpoint's denoising loss (ε-MSE, fixed seed for `t` and `ε`)
//! on held-out demonstration episodes, normalised with the checkpoint's own statistics.
//!
//! ```text
//! cargo run --release --example eval_dp_loss -- --checkpoint runs/…/policy.safetensors --demos runs/demos.safetensors --episodes 72..80
//! ```

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use resdock::diffusion::{self, eval_denoising_loss, Checkpoint, Device, SequenceDataset};
use resdock::env::EpisodeDataset;

#[derive(Parser, Debug)]
#[command(about = "Denoising loss of a diffusion-policy checkpoint on held-out demos")]
struct Args {
    /// Checkpoint written by `train_dp`.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Demonstration file.
    #[arg(long)]
    demos: PathBuf,
    /// Episode range `a..b` to evaluate (default: all).
    #[arg(long)]
    episodes: Option<String>,
    /// Seed of the evaluation draws.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Batch size of the evaluation.
    #[arg(long, default_value_t = 256)]
    batch_size: usize,
}

fn main() -> Result<()> {
    diffusion::init_cpu_threads();
    let args = Args::parse();
    let ck = Checkpoint::load(&args.checkpoint)?;
    let demos = EpisodeDataset::load(&args.demos)
        .with_context(|| format!("loading {}", args.demos.display()))?;
    let eps: Vec<usize> = match &args.episodes {
        None => (0..demos.num_episodes()).collect(),
        Some(r) => {
            let (a, b) = r
                .split_once("..")
                .context("--episodes must look like a..b")?;
            (a.parse()?..b.parse()?).collect()
        }
    };
    let held = demos.select_episodes(&eps)?;
    let cfg = ck.config();
    let norms = Some((ck.obs_normalizer().clone(), ck.action_normalizer().clone()));
    let data =
        SequenceDataset::from_episode_dataset(&held, cfg.obs_horizon, cfg.action_horizon, norms)?;
    let dev = Device::Cpu;
    let model = ck.build_model(&dev)?;
    let loss = eval_denoising_loss(&model, cfg, &data, args.batch_size, args.seed, &dev)?;
    println!(
        "{}",
        serde_json::json!({ "checkpoint": args.checkpoint, "episodes": eps.len(), "samples": data.len(),
                                       "trained_epochs": ck.epochs(), "denoising_loss": loss })
    );
    Ok(())
}
