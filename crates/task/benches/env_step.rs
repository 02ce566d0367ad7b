//! Control steps per second of the docking MDP: one `DockingEnv` on one core (free motion and
//! with the pins in the bores), and 64 envs in a `ParallelVecEnv` on all cores.
//!
//! `cargo bench -p resdock-task`

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use nalgebra::{Isometry3, Translation3};
use resdock_env::{Env, ParallelVecEnv, VecEnv};
use resdock_task::{
    expert_geometry, DockingConfig, DockingEnv, ExpertParams, InitialState, TeleopExpert,
};

fn single_env(c: &mut Criterion) {
    let mut g = c.benchmark_group("docking_env");
    g.throughput(Throughput::Elements(1));
    // Free motion: the expert's approach from a randomised start (episodes restart as they end).
    let mut env = DockingEnv::new(DockingConfig::default()).unwrap();
    let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
    let mut seed = 0u64;
    let (mut obs, _) = env.reset(Some(seed)).unwrap();
    g.bench_function("control_step_expert_episode", |b| {
        b.iter(|| {
            let s = env.step(&expert.act(&obs)).unwrap();
            obs = s.obs;
            if s.terminated || s.truncated {
                seed += 1;
                obs = env.reset(Some(seed)).unwrap().0;
                expert.reset(seed);
            }
        })
    });
    // Pins 30 mm deep in the bores, holding still: contact in every substep.
    let inside = InitialState {
        start_in_goal: Isometry3::from_parts(
            Translation3::new(0.0, 0.0, -0.03),
            Default::default(),
        ),
        base_offset: Isometry3::identity(),
    };
    let mut env =
        DockingEnv::new(DockingConfig::with_overrides("[episode]\ntime_limit = 100000\n").unwrap())
            .unwrap();
    g.throughput(Throughput::Elements(20));
    g.bench_function("20_control_steps_pins_in_bores", |b| {
        b.iter(|| {
            env.reset_to(inside).unwrap();
            for _ in 0..20 {
                env.step(&[0.0; 6]).unwrap();
            }
        })
    });
    g.finish();
}

fn vec_env(c: &mut Criterion) {
    let mut g = c.benchmark_group("parallel_vec_env");
    let n = 64;
    g.throughput(Throughput::Elements(n as u64));
    g.sample_size(10);
    let threads = std::thread::available_parallelism()
        .map(|t| t.get())
        .unwrap_or(1);
    let mut venv = ParallelVecEnv::from_fn(n, threads, |_| {
        DockingEnv::new(DockingConfig::default()).map_err(resdock_env::EnvError::backend)
    })
    .unwrap();
    let mut obs = venv.reset(7).unwrap();
    let geom = {
        let probe = DockingEnv::new(DockingConfig::default()).unwrap();
        expert_geometry(&probe)
    };
    let mut experts: Vec<TeleopExpert> = (0..n)
        .map(|i| {
            let mut e = TeleopExpert::new(ExpertParams::default(), geom);
            e.reset(i as u64);
            e
        })
        .collect();
    let mut actions = vec![0.0f32; n * 6];
    g.bench_function("64_envs_expert_step", |b| {
        b.iter(|| {
            for (i, e) in experts.iter_mut().enumerate() {
                actions[i * 6..(i + 1) * 6].copy_from_slice(&e.act(&obs[i * 20..(i + 1) * 20]));
            }
            let s = venv.step(&actions).unwrap();
            for (i, e) in experts.iter_mut().enumerate() {
                if s.done(i) {
                    e.reset(i as u64 + s.infos[i].episode_step as u64);
                }
            }
            obs = s.obs;
        })
    });
    g.finish();
}

criterion_group!(benches, single_env, vec_env);
criterion_main!(benches);
