//! Trains the diffusion base policy on a demonstration file and writes a self-contained
//! checkpoint, the resolved config and the per-epoch loss CSV into a run directory.
//!
//! ```text
//! cargo run --release --example train_dp -- --demos runs/demos.safetensors --epochs 100
//! cargo run --release --example train_dp -- --synthetic --epochs 2 --widths 16,32 --horizon 8   # smoke test
//! ```
//! Output: `runs/<YYYY-MM-DD>_train-dp_<seed>/{config.json, loss.csv, policy.safetensors}`
//! (plus `demos.safetensors` with `--synthetic`).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use resdock::diffusion::{
    self, Device, FitOptions, PolicyConfig, SequenceDataset, TrainConfig, Trainer, UnetConfig,
};
use resdock::env::EpisodeDataset;

#[derive(Parser, Debug)]
#[command(about = "Train the diffusion action-chunking base policy on demonstrations")]
struct Args {
    /// Demonstration file (`EpisodeDataset` safetensors).
    #[arg(long, required_unless_present = "synthetic")]
    demos: Option<PathBuf>,
    /// Train on a generated two-mode toy dataset instead (20-D obs, 6-D actions; smoke tests).
    #[arg(long)]
    synthetic: bool,
    /// Hold out the last N episodes (not trained on; evaluate them with `eval_dp_loss`).
    #[arg(long, default_value_t = 0)]
    holdout: usize,
    /// Run directory (default `runs/<date>_train-dp_<seed>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Seed of init, shuffling and noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Epochs.
    #[arg(long, default_value_t = diffusion::DEFAULT_EPOCHS)]
    epochs: usize,
    /// Batch size.
    #[arg(long, default_value_t = diffusion::DEFAULT_BATCH_SIZE)]
    batch_size: usize,
    /// Peak learning rate.
    #[arg(long, default_value_t = 1e-4)]
    lr: f64,
    /// Warm-up steps.
    #[arg(long, default_value_t = 500)]
    warmup: usize,
    /// U-Net widths, comma-separated.
    #[arg(long, value_delimiter = ',')]
    widths: Option<Vec<usize>>,
    /// T_o.
    #[arg(long, default_value_t = 2)]
    obs_horizon: usize,
    /// T_a.
    #[arg(long, default_value_t = 32)]
    horizon: usize,
    /// Also keep a snapshot every N epochs in `snapshots/epoch_XXXX.safetensors` (0 = none;
    /// `policy.safetensors` is written once, at the end).
    #[arg(long, default_value_t = 0)]
    checkpoint_every: usize,
}

/// A two-mode toy demonstration set: the sign of obs[0] picks one of two action trajectories.
fn synthetic() -> Result<EpisodeDataset> {
    let (len, mut obs, mut act, mut ends) = (64usize, vec![], vec![], vec![]);
    for e in 0..8 {
        let mode = if e % 2 == 0 { 1.0f32 } else { -1.0 };
        for t in 0..len {
            let s = t as f32 / len as f32;
            obs.extend((0..20).map(|i| {
                if i == 0 {
                    mode
                } else {
                    s * (i as f32 * 0.1).sin()
                }
            }));
            act.extend((0..6).map(|i| 0.01 * mode * (std::f32::consts::PI * s + i as f32).sin()));
        }
        ends.push((e + 1) * len);
    }
    Ok(EpisodeDataset::new(
        20,
        6,
        obs,
        act,
        ends,
        Default::default(),
    )?)
}

fn main() -> Result<()> {
    diffusion::init_cpu_threads();
    let args = Args::parse();
    let demos = match &args.demos {
        Some(p) if !args.synthetic => {
            EpisodeDataset::load(p).with_context(|| format!("loading {}", p.display()))?
        }
        _ => synthetic()?,
    };
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "runs/{}_train-dp_{}",
            resdock_experiments::utc_date(),
            args.seed
        ))
    });
    std::fs::create_dir_all(&out)?;
    if args.synthetic {
        // Saved so that `eval_dp_loss` can be run on the same toy data.
        demos.save(&out.join("demos.safetensors"))?;
    }
    let n_ep = demos.num_episodes();
    anyhow::ensure!(
        args.holdout < n_ep,
        "--holdout {} leaves no training episodes (of {n_ep})",
        args.holdout
    );
    let train_eps: Vec<usize> = (0..n_ep - args.holdout).collect();
    let train = demos.select_episodes(&train_eps)?;
    let mut unet = UnetConfig::default();
    if let Some(w) = &args.widths {
        unet.down_dims = w.clone();
    }
    let cfg = PolicyConfig::new(
        args.obs_horizon,
        args.horizon,
        demos.obs_dim(),
        demos.action_dim(),
        unet,
        Default::default(),
    );
    let tc = TrainConfig {
        seed: args.seed,
        epochs: args.epochs,
        batch_size: args.batch_size,
        lr: args.lr,
        warmup_steps: args.warmup,
        checkpoint_every: args.checkpoint_every,
        ..TrainConfig::default()
    };
    let data =
        SequenceDataset::from_episode_dataset(&train, cfg.obs_horizon, cfg.action_horizon, None)?;
    let resolved = serde_json::json!({ "policy": cfg, "train": tc, "demos": args.demos, "synthetic": args.synthetic,
                                       "train_episodes": train_eps.len(), "holdout_episodes": args.holdout });
    let tmp = out.join(".config.json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(&resolved)?)?;
    std::fs::rename(&tmp, out.join("config.json"))?;

    let dev = Device::Cpu;
    let mut trainer = Trainer::new(cfg, tc, &dev)?;
    eprintln!(
        "{} samples from {} episodes, {} parameters, {:.1} MFLOP/sample; writing {}",
        data.len(),
        train_eps.len(),
        trainer.num_parameters(),
        trainer
            .policy_config()
            .unet
            .flops_per_sample(trainer.policy_config().action_horizon) as f64
            / 1e6,
        out.display()
    );
    let opts = FitOptions {
        loss_csv: Some(out.join("loss.csv")),
        checkpoint: Some(out.join("policy.safetensors")),
        snapshot_dir: (args.checkpoint_every > 0).then(|| out.join("snapshots")),
        ..FitOptions::default()
    };
    let start = Instant::now();
    let mut last_epoch = usize::MAX;
    let report = trainer.fit(&data, &opts, |p| {
        if p.epoch != last_epoch || p.step == p.total_steps {
            last_epoch = p.epoch;
            eprintln!(
                "epoch {:>4}  step {:>6}/{}  loss {:.5}  lr {:.2e}  {:.0} s",
                p.epoch,
                p.step,
                p.total_steps,
                p.loss,
                p.lr,
                start.elapsed().as_secs_f64()
            );
        }
    })?;
    println!(
        "{}",
        serde_json::json!({ "checkpoint": out.join("policy.safetensors"), "steps": report.steps,
                            "final_epoch_loss": report.epoch_losses.last(), "seconds": start.elapsed().as_secs_f64() })
    );
    Ok(())
}
