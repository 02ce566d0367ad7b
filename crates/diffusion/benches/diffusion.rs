//! Criterion benchmarks of the diffusion policy at the default architecture:
//! one forward of the candle oracle (stock candle operators; batch 1, 8 and 64: 8 is what a
//! 64-env rollout replans per step on average), one sampled chunk with the default DDIM sampler
//! (same batches) and one training step at the default batch size (both on the dense engine,
//! the production form).
//! Parameters and FLOPs per sample are printed first so GFLOP/s can be derived.

use candle_core::{Device, Tensor};
use criterion::{criterion_group, criterion_main, Criterion};
use resdock_diffusion::{
    Checkpoint, DiffusionPolicy, MinMaxNormalizer, PolicyConfig, Sampler, TrainConfig, Trainer,
    UnetConfig,
};

fn config() -> PolicyConfig {
    let unet = match std::env::var("RESDOCK_BENCH_DIMS") {
        Ok(s) => UnetConfig {
            down_dims: s
                .split(',')
                .map(|x| {
                    x.trim()
                        .parse()
                        .expect("RESDOCK_BENCH_DIMS: comma-separated widths")
                })
                .collect(),
            ..UnetConfig::default()
        },
        Err(_) => UnetConfig::default(),
    };
    PolicyConfig::new(2, 32, 20, 6, unet, Default::default())
}

fn bench(c: &mut Criterion) {
    resdock_diffusion::init_cpu_threads();
    let dev = Device::Cpu;
    let cfg = config();
    let tc = TrainConfig::default();
    let mut tr = Trainer::new(cfg.clone(), tc.clone(), &dev).unwrap();
    let flops = cfg.unet.flops_per_sample(cfg.action_horizon);
    eprintln!(
        "widths {:?}: {} parameters, {:.1} MFLOP per sample forward (horizon {})",
        cfg.unet.down_dims,
        tr.num_parameters(),
        flops as f64 / 1e6,
        cfg.action_horizon
    );
    let on = MinMaxNormalizer::from_min_max(vec![-1.0; 20], vec![1.0; 20]).unwrap();
    let an = MinMaxNormalizer::from_min_max(vec![-1.0; 6], vec![1.0; 6]).unwrap();
    let ck: Checkpoint = tr.checkpoint(on, an, 0).unwrap();
    let model = ck.build_model(&dev).unwrap();

    let mut g = c.benchmark_group("diffusion");
    g.sample_size(10);
    for b in [1usize, 8, 64] {
        let x = Tensor::randn(0f32, 1.0, (b, 32, 6), &dev).unwrap();
        let t = Tensor::new(vec![50f32; b], &dev).unwrap();
        let cond = Tensor::randn(0f32, 1.0, (b, 40), &dev).unwrap();
        g.bench_function(format!("unet_forward_b{b}"), |bn| {
            bn.iter(|| model.forward_channels_last(&x, &t, &cond).unwrap())
        });
        let mut pol = DiffusionPolicy::from_checkpoint(&ck, Sampler::default(), 0, &dev).unwrap();
        let hist = vec![0.1f32; b * 2 * 20];
        let mut chunk = vec![0f32; b * 32 * 6];
        g.bench_function(format!("chunk_default_sampler_b{b}"), |bn| {
            bn.iter(|| pol.predict(&hist, b, &mut chunk).unwrap())
        });
    }
    let bs = tc.batch_size;
    let obs = vec![0.1f32; bs * 40];
    let act = vec![0.2f32; bs * 32 * 6];
    g.bench_function(format!("train_step_b{bs}"), |bn| {
        bn.iter(|| tr.train_step(&obs, &act, bs, 1e-4).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
