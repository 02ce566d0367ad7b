//! Speed of the learner side: one PPO update on a 64 × 128 rollout with the default 2 × 512
//! networks and default epochs/minibatches, and rollout-side inference per env step.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use resdock_ppo::{ppo_update, ActorCritic, Optimisers, PpoConfig};

#[path = "support/synthetic.rs"]
mod synthetic;
use synthetic::{synthetic_rollout, ACT, ENVS, OBS, STEPS};

fn bench_update(c: &mut Criterion) {
    // The default config, without the KL early stop so every one of the
    // update_epochs × num_minibatches gradient steps is timed.
    let cfg = PpoConfig {
        target_kl: None,
        ..PpoConfig::default()
    };
    let ac = ActorCritic::new(&cfg, OBS, ACT).unwrap();
    let mut opt = Optimisers::new(&ac, cfg.adam_eps).unwrap();
    let (s, adv, ret) = synthetic_rollout(&ac, &cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut g = c.benchmark_group("ppo_update");
    g.sample_size(10);
    g.throughput(Throughput::Elements((STEPS * ENVS) as u64));
    g.bench_function("64x128_2x512_10epochs_4minibatches", |b| {
        b.iter(|| ppo_update(&ac, &mut opt, &s, &adv, &ret, &cfg, 1.0, false, &mut rng).unwrap())
    });
    g.finish();
}

fn bench_inference(c: &mut Criterion) {
    let cfg = PpoConfig::default();
    let ac = ActorCritic::new(&cfg, OBS, ACT).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let obs: Vec<f32> = (0..ENVS * OBS)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let base: Vec<f32> = (0..ENVS * ACT)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let mut norm = vec![0.0; obs.len()];
    let mut g = c.benchmark_group("rollout_inference");
    g.throughput(Throughput::Elements(ENVS as u64));
    g.bench_function("64_envs_actor_and_critic_2x512", |b| {
        b.iter(|| {
            ac.normalizer().normalize(&obs, &mut norm).unwrap();
            let m = ac.residual_mean(&norm, &base, ENVS).unwrap();
            let v = ac.values(&norm, ENVS).unwrap();
            (m, v)
        })
    });
    g.finish();
}

criterion_group!(benches, bench_update, bench_inference);
criterion_main!(benches);
