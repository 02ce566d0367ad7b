//! Wall time of one sampled chunk (default DDIM sampler, default architecture, random weights)
//! at a chosen batch size: the per-call cost the receding-horizon rollout pays when `batch` envs
//! replan on the same step. Prints the minimum and the median over `calls` calls, and the
//! median's throughput against the machine's f32 GEMM rate (a 1024³ `gemm` on all of rayon's
//! threads, median of 10, measured in the same process right after).
//!
//! `cargo run --release -p resdock-diffusion --example chunk_cost -- [batch] [calls]`
//! (defaults 8 and 50; in a 64-env rollout ≈ 64 / T_exec = 8 envs replan per step).

use std::time::Instant;

use candle_core::Device;
use resdock_diffusion::{
    DiffusionPolicy, MinMaxNormalizer, PolicyConfig, Sampler, TrainConfig, Trainer, UnetConfig,
};

fn main() -> anyhow::Result<()> {
    resdock_diffusion::init_cpu_threads();
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse())
        .collect::<Result<_, _>>()?;
    let batch = args.first().copied().unwrap_or(8);
    let calls = args.get(1).copied().unwrap_or(50).max(1);
    let dev = Device::Cpu;
    let cfg = PolicyConfig::new(2, 32, 20, 6, UnetConfig::default(), Default::default());
    let tr = Trainer::new(cfg.clone(), TrainConfig::default(), &dev)?;
    let on = MinMaxNormalizer::from_min_max(vec![-1.0; 20], vec![1.0; 20])?;
    let an = MinMaxNormalizer::from_min_max(vec![-1.0; 6], vec![1.0; 6])?;
    let ck = tr.checkpoint(on, an, 0)?;
    let mut pol = DiffusionPolicy::from_checkpoint(&ck, Sampler::default(), 0, &dev)?;
    let hist = vec![0.1f32; batch * 2 * 20];
    let mut chunk = vec![0f32; batch * 32 * 6];
    pol.predict(&hist, batch, &mut chunk)?;
    let mut ms: Vec<f64> = (0..calls)
        .map(|_| {
            let t = Instant::now();
            pol.predict(&hist, batch, &mut chunk)
                .map(|_| t.elapsed().as_secs_f64() * 1e3)
        })
        .collect::<Result<_, _>>()?;
    ms.sort_by(f64::total_cmp);
    let flops = cfg.unet.flops_per_sample(cfg.action_horizon) as f64
        * batch as f64
        * resdock_diffusion::DEFAULT_DDIM_STEPS as f64;
    let rate = flops / (ms[calls / 2] * 1e6);
    let peak = gemm_rate(1024);
    println!(
        "batch {batch}: chunk min {:.2} ms, median {:.2} ms over {calls} calls ({:.2} ms per sample; {rate:.1} GFLOP/s at the median, {:.0} % of the {peak:.1} GFLOP/s 1024³ GEMM)",
        ms[0],
        ms[calls / 2],
        ms[calls / 2] / batch as f64,
        100.0 * rate / peak
    );
    Ok(())
}

/// GFLOP/s of an `n³` f32 GEMM (`resdock_gemm::matmul`, on all of rayon's threads; median of
/// 10 after a warm-up).
fn gemm_rate(n: usize) -> f64 {
    let a: Vec<f32> = (0..n * n).map(|i| (i % 7) as f32 * 0.1).collect();
    let b: Vec<f32> = (0..n * n).map(|i| (i % 5) as f32 * 0.1).collect();
    let mut c = vec![0f32; n * n];
    let mut run = || {
        let t = Instant::now();
        resdock_gemm::matmul(
            &mut c,
            &a,
            resdock_gemm::Op::N,
            &b,
            resdock_gemm::Op::N,
            n,
            n,
            n,
            false,
        );
        t.elapsed().as_secs_f64()
    };
    run();
    let mut s: Vec<f64> = (0..10).map(|_| run()).collect();
    s.sort_by(f64::total_cmp);
    2.0 * (n * n * n) as f64 / s[5] / 1e9
}
