//! The cost of one TD3 gradient step at the docking task's dimensions (`D_o` = 20, `D_a` = 6):
//! the default config (10 critic heads and an actor of 2 × 256 with LayerNorm, batch 256, the
//! actor moving) and, for the cost of ResFiT's width, 2 × 1024.

use criterion::{criterion_group, criterion_main, Criterion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use resdock_offpolicy::{Td3Config, Td3Learner, Transition};

fn filled(cfg: &Td3Config) -> Td3Learner {
    let (d_o, d_a) = (20, 6);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut l = Td3Learner::new(cfg, d_o, d_a, &mut rng).unwrap();
    let v = |n: usize, r: &mut ChaCha8Rng| {
        (0..n)
            .map(|_| r.random_range(-1.0f32..1.0))
            .collect::<Vec<_>>()
    };
    for _ in 0..4096 {
        let t = Transition {
            obs: v(d_o, &mut rng),
            base: v(d_a, &mut rng),
            residual: v(d_a, &mut rng),
            reward: 0.0,
            discount: 0.97,
            next_obs: v(d_o, &mut rng),
            next_base: v(d_a, &mut rng),
        };
        l.replay_mut().push(&t).unwrap();
    }
    l
}

fn gradient_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("td3");
    g.sample_size(20);
    for (name, hidden) in [
        ("gradient_step_2x256", vec![256, 256]),
        ("gradient_step_2x1024", vec![1024, 1024]),
    ] {
        let cfg = Td3Config {
            actor_hidden: hidden.clone(),
            critic_hidden: hidden,
            ..Td3Config::default()
        };
        let mut l = filled(&cfg);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        g.bench_function(name, |b| {
            b.iter(|| l.gradient_step(None, true, &mut rng).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, gradient_step);
criterion_main!(benches);
