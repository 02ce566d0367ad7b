//! Wall time of one DP training step (default architecture, random weights and data) at a
//! chosen batch size: the per-step cost `train-dp` pays (the pipeline trains at batch 64).
//! Prints the minimum and the median over `steps` steps and the median's throughput, counting a
//! training step as three forwards' FLOPs (the forward, and the backward's two products per
//! layer).
//!
//! `cargo run --release -p resdock-diffusion --example train_cost -- [batch] [steps]`
//! (defaults 64 and 40).

use std::time::Instant;

use candle_core::Device;
use resdock_diffusion::{PolicyConfig, TrainConfig, Trainer, UnetConfig};

fn main() -> anyhow::Result<()> {
    resdock_diffusion::init_cpu_threads();
    // As the `resdock` binary does, so that the step costs what `train-dp` pays.
    resdock_diffusion::keep_freed_memory();
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse())
        .collect::<Result<_, _>>()?;
    let batch = args.first().copied().unwrap_or(64).max(1);
    let steps = args.get(1).copied().unwrap_or(40).max(1);
    let dev = Device::Cpu;
    let cfg = PolicyConfig::new(2, 32, 20, 6, UnetConfig::default(), Default::default());
    let mut tr = Trainer::new(cfg.clone(), TrainConfig::default(), &dev)?;
    let obs: Vec<f32> = (0..batch * 40)
        .map(|i| ((i % 13) as f32 - 6.0) / 6.0)
        .collect();
    let act: Vec<f32> = (0..batch * 32 * 6)
        .map(|i| ((i % 11) as f32 - 5.0) / 5.0)
        .collect();
    tr.train_step(&obs, &act, batch, 1e-4)?;
    let mut ms: Vec<f64> = (0..steps)
        .map(|_| {
            let t = Instant::now();
            tr.train_step(&obs, &act, batch, 1e-4)
                .map(|_| t.elapsed().as_secs_f64() * 1e3)
        })
        .collect::<Result<_, _>>()?;
    ms.sort_by(f64::total_cmp);
    let flops = 3.0 * cfg.unet.flops_per_sample(cfg.action_horizon) as f64 * batch as f64;
    println!(
        "batch {batch}: train step min {:.2} ms, median {:.2} ms over {steps} steps ({:.1} GFLOP/s at the median)",
        ms[0],
        ms[steps / 2],
        flops / (ms[steps / 2] * 1e6)
    );
    Ok(())
}
