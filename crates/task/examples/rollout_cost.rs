//! CPU cost of a physics substep inside real docking episodes, to set beside `substep_cost`'s
//! three fixed cases (`cargo run --release -p resdock-physics --example substep_cost`).
//!
//! The episodes are the default human operator model's, from the default reset distribution:
//! approach, alignment, insertion, jams and holds in the proportions the demonstrations have.
//! Two modes:
//!
//! - `rollout_cost serial [EPISODES]`: one `DockingEnv` on this thread. Each control step's
//!   own thread CPU time (`CLOCK_THREAD_CPUTIME_ID`, the operator excluded) is charged to the
//!   contact state the step ends in: *free* (no contact, pins above the bores), *in bores*
//!   (no contact, pins inside) and *contact*. Prints µs per substep per state (mean and
//!   median over steps), each state's share of the substeps, and the overall mean.
//! - `rollout_cost vec THREADS [STEPS]`: 64 envs in a `ParallelVecEnv` with `THREADS` threads,
//!   as in a PPO rollout. The workers' CPU time is the process's (`CLOCK_PROCESS_CPUTIME_ID`)
//!   less this thread's, where the operators run; with one thread the envs step on this
//!   thread and the step's own thread CPU time is used. Prints CPU µs per substep and wall µs
//!   per substep × THREADS (what `time/env` in a run's `metrics.csv` amounts to, if every
//!   thread were busy for the whole step).
//!
//! A step is a control step of `task.control.substeps` (12) substeps, the IK and the task's
//! bookkeeping included (measured at ≈ 0.3 % of it, BENCHMARKS "Physics").

use resdock_env::{derive_seed, EnvError, ParallelVecEnv, VecEnv};
use resdock_task::teleop::{HumanConfig, Operator};
use resdock_task::{make_operator, DockingConfig, DockingEnv, OperatorKind};

/// A CPU clock's reading in ns: this thread's (`thread = true`) or the whole process's.
fn cpu_ns(thread: bool) -> anyhow::Result<f64> {
    let ns = if thread {
        resdock_env::thread_cpu_ns()
    } else {
        resdock_env::process_cpu_ns()
    };
    ns.ok_or_else(|| anyhow::anyhow!("no CPU-time clock on this system"))
}

const SEED: u64 = 7;
const NUM_ENVS: usize = 64;

fn operator(env: &DockingEnv) -> anyhow::Result<Box<dyn Operator>> {
    Ok(make_operator(
        OperatorKind::Human,
        &HumanConfig::default(),
        env,
    )?)
}

fn serial(episodes: usize) -> anyhow::Result<()> {
    use resdock_env::Env;
    let cfg = DockingConfig::default();
    let (substeps, depth) = (cfg.control.substeps as f64, cfg.scene.insertion_depth);
    let mut env = DockingEnv::new(cfg)?;
    let mut op = operator(&env)?;
    // Per state: each step's µs per substep.
    let names = ["free", "in bores", "contact"];
    let mut per: [Vec<f64>; 3] = Default::default();
    let mut successes = 0;
    for e in 0..episodes {
        let seed = derive_seed(SEED, e as u64);
        let (mut obs, _) = env.reset(Some(seed))?;
        op.reset(derive_seed(seed, 0xE));
        loop {
            let a = op.act(&obs);
            let c0 = cpu_ns(true)?;
            let step = env.step(&a)?;
            let us = (cpu_ns(true)? - c0) / 1e3 / substeps;
            let s = env.scene_state();
            let state = if s.contact_count > 0 {
                2
            } else if s.seat_gap() < depth {
                1
            } else {
                0
            };
            per[state].push(us);
            obs = step.obs;
            if step.terminated || step.truncated {
                successes += usize::from(step.terminated);
                break;
            }
        }
    }
    let total: usize = per.iter().map(Vec::len).sum();
    let all: f64 = per.iter().flatten().sum();
    println!(
        "# serial: {episodes} episodes ({successes} succeeded), {total} steps, 1 thread; µs of thread CPU per substep"
    );
    println!("state        share   mean  median");
    for (name, v) in names.iter().zip(per.iter_mut()) {
        if v.is_empty() {
            println!("{name:<10} {:>6.1} %      –       –", 0.0);
            continue;
        }
        v.sort_by(f64::total_cmp);
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        println!(
            "{name:<10} {:>6.1} % {mean:>6.1} {:>7.1}",
            100.0 * v.len() as f64 / total as f64,
            v[v.len() / 2]
        );
    }
    println!("overall             {:>6.1}", all / total as f64);
    Ok(())
}

fn vec(threads: usize, steps: usize) -> anyhow::Result<()> {
    let cfg = DockingConfig::default();
    let substeps = cfg.control.substeps as f64;
    let mut venv = ParallelVecEnv::from_fn(NUM_ENVS, threads, |_| {
        DockingEnv::new(cfg.clone()).map_err(EnvError::backend)
    })?;
    let mut ops = (0..NUM_ENVS)
        .map(|i| operator(venv.env(i)?))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut obs = venv.reset(SEED)?;
    let mut episodes = vec![0u64; NUM_ENVS];
    for (i, op) in ops.iter_mut().enumerate() {
        op.reset(derive_seed(derive_seed(SEED, i as u64), 0xE));
    }
    let (d_o, d_a) = (venv.observation_space().dim(), venv.action_space().dim());
    let (mut cpu, mut wall) = (0.0, 0.0);
    let mut actions = vec![0f32; NUM_ENVS * d_a];
    for _ in 0..steps {
        for (i, op) in ops.iter_mut().enumerate() {
            actions[i * d_a..(i + 1) * d_a].copy_from_slice(&op.act(&obs[i * d_o..(i + 1) * d_o]));
        }
        let (p0, t0) = (cpu_ns(false)?, cpu_ns(true)?);
        let w = std::time::Instant::now();
        let step = venv.step(&actions)?;
        wall += w.elapsed().as_secs_f64() * 1e9;
        let (p1, t1) = (cpu_ns(false)?, cpu_ns(true)?);
        // One thread: the envs step on this thread. More: on the workers only.
        cpu += if threads == 1 {
            t1 - t0
        } else {
            (p1 - p0) - (t1 - t0)
        };
        for i in 0..NUM_ENVS {
            if step.done(i) {
                episodes[i] += 1;
                // The slot was reset with its next seed; a fresh operator episode goes with it.
                ops[i].reset(derive_seed(derive_seed(SEED, i as u64), 0xE + episodes[i]));
            }
        }
        obs = step.obs;
    }
    let n = (steps * NUM_ENVS) as f64 * substeps;
    println!(
        "# vec: {NUM_ENVS} envs, {threads} threads, {steps} steps, {} episodes ended",
        episodes.iter().sum::<u64>()
    );
    println!(
        "cpu µs/substep {:.1}   wall µs/substep × threads {:.1}   wall ms per vec step {:.2}",
        cpu / 1e3 / n,
        wall / 1e3 / n * threads as f64,
        wall / 1e6 / steps as f64
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, default: usize| -> anyhow::Result<usize> {
        Ok(args
            .get(i)
            .map(|s| s.parse())
            .transpose()?
            .unwrap_or(default))
    };
    match args.first().map(String::as_str) {
        Some("serial") => serial(arg(1, 64)?),
        Some("vec") => vec(arg(1, 2)?, arg(2, 300)?),
        _ => anyhow::bail!("usage: rollout_cost serial [EPISODES] | vec THREADS [STEPS]"),
    }
}
