//! Speed of the learner side: one PPO update on a 64 × 128 rollout with the default 2 × 512
//! networks and default epochs/minibatches, and rollout-side inference per env step.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use resdock_ppo::{compute_gae, ppo_update, ActorCritic, GaeInput, Optimisers, PpoConfig, RolloutStorage};

const OBS: usize = 20;
const ACT: usize = 6;
const ENVS: usize = 64;
const STEPS: usize = 128;

fn filled_storage(ac: &ActorCritic, rng: &mut ChaCha8Rng) -> RolloutStorage {
    let mut s = RolloutStorage::new(STEPS, ENVS, OBS, ACT);
    s.obs.iter_mut().for_each(|x| *x = rng.random_range(-1.0..1.0));
    s.base_actions.iter_mut().for_each(|x| *x = rng.random_range(-1.0..1.0));
    let std = ac.std().unwrap();
    for t in 0..STEPS {
        let r = t * ENVS;
        let mean = ac.residual_mean(&s.obs[r * OBS..(r + ENVS) * OBS], &s.base_actions[r * ACT..(r + ENVS) * ACT], ENVS).unwrap();
        let vals = ac.values(&s.obs[r * OBS..(r + ENVS) * OBS], ENVS).unwrap();
        for e in 0..ENVS {
            let i = r + e;
            let mut lp = 0.0f64;
            for j in 0..ACT {
                let z: f32 = rng.sample(rand_distr::StandardNormal);
                s.residuals[i * ACT + j] = mean[e * ACT + j] + std[j] * z;
                lp += -0.5 * (z as f64).powi(2) - (std[j] as f64).ln() - 0.918_938_533;
            }
            s.log_probs[i] = lp as f32;
            s.values[i] = vals[e];
            s.rewards[i] = if rng.random_bool(0.01) { 1.0 } else { 0.0 };
            s.terminated[i] = s.rewards[i] > 0.0;
            s.truncated[i] = !s.terminated[i] && rng.random_bool(0.005);
            s.decisions[i] = true;
        }
    }
    s
}

fn bench_update(c: &mut Criterion) {
    // The default config, without the KL early stop so every one of the
    // update_epochs × num_minibatches gradient steps is timed.
    let cfg = PpoConfig { target_kl: None, ..PpoConfig::default() };
    let ac = ActorCritic::new(&cfg, OBS, ACT).unwrap();
    let mut opt = Optimisers::new(&ac, cfg.adam_eps).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let s = filled_storage(&ac, &mut rng);
    let (adv, ret) = compute_gae(&GaeInput {
        num_steps: STEPS,
        num_envs: ENVS,
        rewards: &s.rewards,
        values: &s.values,
        terminated: &s.terminated,
        truncated: &s.truncated,
        final_values: &s.final_values,
        decisions: &s.decisions,
        next_values: &[0.0; ENVS],
        gamma: cfg.gamma,
        lambda: cfg.gae_lambda,
        bootstrap_truncated: true,
    })
    .unwrap();
    let mut g = c.benchmark_group("ppo_update");
    g.sample_size(10);
    g.throughput(Throughput::Elements((STEPS * ENVS) as u64));
    g.bench_function("64x128_2x512_10epochs_4minibatches", |b| {
        b.iter(|| ppo_update(&ac, &mut opt, &s, &adv, &ret, &cfg, 1.0, &mut rng).unwrap())
    });
    g.finish();
}

fn bench_inference(c: &mut Criterion) {
    let cfg = PpoConfig::default();
    let ac = ActorCritic::new(&cfg, OBS, ACT).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let obs: Vec<f32> = (0..ENVS * OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
    let base: Vec<f32> = (0..ENVS * ACT).map(|_| rng.random_range(-1.0..1.0)).collect();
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
