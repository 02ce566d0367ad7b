//! Benchmarks of the MDP layer: raw toy-env throughput (target ≥ 1 M steps/s on one core),
//! `ParallelVecEnv` overhead per env step with 64 `PointReach` envs (target ≤ 5 µs), and the
//! receding-horizon executor's per-step cost.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use resdock_env::toy::{BiasedReach, BiasedReachConfig, PointReach, PointReachConfig};
use resdock_env::{ChunkPolicy, Env, ParallelVecEnv, RecedingHorizon, SyncVecEnv, VecEnv};

/// A fixed cycle of actions in `[-1, 1]^2` (incl. saturating ones), so no RNG is timed.
fn action_cycle(n: usize) -> Vec<f32> {
    (0..n * 2)
        .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
        .collect()
}

fn single_env(c: &mut Criterion) {
    let mut g = c.benchmark_group("env_step");
    g.throughput(Throughput::Elements(1));
    let acts = action_cycle(64);
    let mut pr = PointReach::new(PointReachConfig::default()).unwrap();
    pr.reset(Some(0)).unwrap();
    let mut k = 0;
    g.bench_function("point_reach", |b| {
        b.iter(|| {
            k = (k + 1) % 64;
            let s = pr.step(black_box(&acts[k * 2..k * 2 + 2])).unwrap();
            if s.terminated || s.truncated {
                pr.reset(None).unwrap();
            }
            black_box(s.obs);
        })
    });
    let mut br = BiasedReach::new(BiasedReachConfig::default()).unwrap();
    br.reset(Some(0)).unwrap();
    g.bench_function("biased_reach", |b| {
        b.iter(|| {
            k = (k + 1) % 64;
            let s = br.step(black_box(&acts[k * 2..k * 2 + 2])).unwrap();
            if s.terminated || s.truncated {
                br.reset(None).unwrap();
            }
            black_box(s.obs);
        })
    });
    g.finish();
}

fn vec_envs(c: &mut Criterion) {
    let n = 64;
    let acts = action_cycle(n);
    let make = || {
        (0..n)
            .map(|_| PointReach::new(PointReachConfig::default()).unwrap())
            .collect::<Vec<_>>()
    };
    let mut g = c.benchmark_group("vec_env_64_point_reach");
    // One iteration = one VecEnv::step of 64 envs; throughput in env steps.
    g.throughput(Throughput::Elements(n as u64));
    let mut sync = SyncVecEnv::new(make()).unwrap();
    sync.reset(0).unwrap();
    g.bench_function("sync", |b| {
        b.iter(|| black_box(sync.step(black_box(&acts)).unwrap()))
    });
    for threads in [1, 2] {
        let mut par = ParallelVecEnv::with_threads(make(), threads).unwrap();
        par.reset(0).unwrap();
        g.bench_function(format!("parallel_{threads}_threads"), |b| {
            b.iter(|| black_box(par.step(black_box(&acts)).unwrap()))
        });
    }
    g.finish();
}

fn receding_horizon(c: &mut Criterion) {
    let n = 64;
    let envs: Vec<_> = (0..n)
        .map(|_| BiasedReach::new(BiasedReachConfig::default()).unwrap())
        .collect();
    let mut expert = envs[0].expert();
    let mut venv = SyncVecEnv::new(envs).unwrap();
    let mut rh = RecedingHorizon::new(expert.chunk_spec(), 8, n).unwrap();
    let obs = venv.reset(0).unwrap();
    rh.reset(&obs).unwrap();
    let mut actions = vec![0.0f32; n * 2];
    let resets = vec![false; n];
    let mut g = c.benchmark_group("receding_horizon_64_envs");
    g.throughput(Throughput::Elements(n as u64));
    // Executor bookkeeping plus the scripted expert's planning (1 in 8 steps per env).
    g.bench_function("next_actions_observe_biased_expert", |b| {
        b.iter(|| {
            rh.next_actions(&mut expert, &mut actions).unwrap();
            rh.observe(black_box(&obs), &resets).unwrap();
        })
    });
    g.finish();
}

fn config() -> Criterion {
    Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .sample_size(30)
}

criterion_group! { name = benches; config = config(); targets = single_env, vec_envs, receding_horizon }
criterion_main!(benches);
