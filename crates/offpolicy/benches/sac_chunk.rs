//! The cost of one chunk-SAC gradient step at the docking task's dimensions (`D_o` = 20,
//! `D_a` = 6, `T_exec` = 8: a 48-D chunk residual) with Policy Decorator's defaults (twin
//! critics and an actor of 3 × 256, batch 1024, the entropy coefficient tuned).

use criterion::{criterion_group, criterion_main, Criterion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use resdock_offpolicy::{SacChunkConfig, SacChunkLearner, Transition};

fn gradient_step(c: &mut Criterion) {
    let cfg = SacChunkConfig::default();
    let (d_o, d_a) = (20, 6);
    let w = cfg.exec_horizon * d_a;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut l = SacChunkLearner::new(&cfg, d_o, d_a, &mut rng).unwrap();
    let v = |n: usize, r: &mut ChaCha8Rng| {
        (0..n)
            .map(|_| r.random_range(-1.0f32..1.0))
            .collect::<Vec<_>>()
    };
    for _ in 0..4096 {
        let t = Transition {
            obs: v(d_o, &mut rng),
            base: v(w, &mut rng),
            residual: v(w, &mut rng),
            reward: -1.0,
            discount: cfg.gamma,
            next_obs: v(d_o, &mut rng),
            next_base: v(w, &mut rng),
        };
        l.replay_mut().push(&t).unwrap();
    }
    let mut g = c.benchmark_group("sac_chunk");
    g.sample_size(10);
    g.bench_function("gradient_step_3x256_batch1024", |b| {
        b.iter(|| l.gradient_step(&mut rng).unwrap())
    });
    g.finish();
}

criterion_group!(benches, gradient_step);
criterion_main!(benches);
