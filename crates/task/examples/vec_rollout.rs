//! Steps `ParallelVecEnv<DockingEnv>` with actions read from a file and writes what it
//! returned: the Rust side of the Python binding's parity test and overhead measurement
//! (`crates/python/tests/`, `crates/python/bench/`).
//!
//! ```text
//! cargo run --release -p resdock-task --example vec_rollout -- NUM_ENVS THREADS SEED TASK.toml ACTIONS.f32 OUT.f32 [WARMUP]
//! ```
//! `WARMUP` (default 0) untimed passes of the whole action sequence run first, each from
//! `reset(SEED)`, so that the timed pass finds its memory and thread pool as a long-lived
//! process would (the overhead bench's Python side reuses one env across its rounds).
//! `TASK.toml` is a task file laid over the default (`-` for the default). `ACTIONS.f32` is
//! raw little-endian `f32`, `[steps, NUM_ENVS, 6]`. `OUT.f32` (raw little-endian `f32`) is
//! the reset observations `[NUM_ENVS, 20]`, then per step `obs [N, 20]`, `rewards [N]`,
//! `terminated [N]`, `truncated [N]`, `done [N]` (0/1) and `final_obs [N, 20]` (zeros where
//! not done). Prints `steps=<S> envs=<N> threads=<T> seconds=<wall time of the steps alone>`.

use std::path::Path;

use resdock_env::{EnvError, ParallelVecEnv, VecEnv};
use resdock_task::{DockingConfig, DockingEnv};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (args, warmup) = match args.as_slice() {
        [rest @ .., w] if rest.len() == 6 => (rest, w.parse::<usize>()?),
        rest => (rest, 0),
    };
    let [n, threads, seed, task, actions, out] = args else {
        anyhow::bail!(
            "usage: vec_rollout NUM_ENVS THREADS SEED TASK.toml|- ACTIONS.f32 OUT.f32 [WARMUP]"
        );
    };
    let (n, threads, seed): (usize, usize, u64) = (n.parse()?, threads.parse()?, seed.parse()?);
    let cfg = if task == "-" {
        DockingConfig::default()
    } else {
        DockingConfig::from_file(Path::new(task))?
    };
    let bytes = std::fs::read(actions)?;
    anyhow::ensure!(bytes.len() % 4 == 0, "{actions}: not a whole number of f32");
    let acts: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let mut venv = ParallelVecEnv::from_fn(n, threads, |_| {
        DockingEnv::new(cfg.clone()).map_err(EnvError::backend)
    })?;
    let (d_o, d_a) = (venv.observation_space().dim(), venv.action_space().dim());
    anyhow::ensure!(
        acts.len().is_multiple_of(n * d_a),
        "{actions}: {} values are not [steps, {n}, {d_a}]",
        acts.len()
    );
    let steps = acts.len() / (n * d_a);
    for _ in 0..warmup {
        venv.reset(seed)?;
        for a in acts.chunks_exact(n * d_a) {
            venv.step(a)?;
        }
    }
    let mut rec: Vec<f32> = venv.reset(seed)?;
    let mut results = Vec::with_capacity(steps);
    let t0 = std::time::Instant::now();
    for a in acts.chunks_exact(n * d_a) {
        results.push(venv.step(a)?);
    }
    let seconds = t0.elapsed().as_secs_f64();
    let flag = |b: bool| if b { 1.0f32 } else { 0.0 };
    for s in results {
        rec.extend_from_slice(&s.obs);
        rec.extend(s.rewards.iter().copied());
        rec.extend(s.terminated.iter().map(|&b| flag(b)));
        rec.extend(s.truncated.iter().map(|&b| flag(b)));
        rec.extend(s.episodes.iter().map(|e| flag(e.is_some())));
        for e in &s.episodes {
            match e {
                Some(e) => rec.extend_from_slice(&e.final_obs),
                None => rec.extend(std::iter::repeat_n(0.0f32, d_o)),
            }
        }
    }
    let bytes: Vec<u8> = rec.iter().flat_map(|v| v.to_le_bytes()).collect();
    resdock_env::write_atomic(Path::new(out), &bytes)?;
    println!("steps={steps} envs={n} threads={threads} seconds={seconds:.6}");
    Ok(())
}
