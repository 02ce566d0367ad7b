//! One episode of a run's diffusion policy, traced: every 10 control steps the pose errors, the
//! seat gap, the contact force — and how far the DP's action is from what the scripted expert
//! (a clean reference controller; the default demonstrator is the human operator model) would
//! do from the same observation. The first tool to reach
//! for when the DP does not dock: it tells a DP that never gets near the seat from one that
//! arrives and fails the final millimetres.
//!
//! `cargo run --release -p resdock-experiments --example dp_trace -- <run-dir> [seed] [checkpoint]`
//! (default seed: the first Table 1 seed; default checkpoint: `<run-dir>/dp/policy.safetensors`).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use candle_core::Device;
use resdock_diffusion::DiffusionPolicy;
use resdock_env::{derive_seed, ChunkPolicy, Env};
use resdock_experiments::RunDir;
use resdock_task::{expert_geometry, DockingEnv, ExpertParams, TeleopExpert};

fn main() -> Result<()> {
    resdock_diffusion::init_cpu_threads();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(dir) = args.first() else {
        bail!("usage: dp_trace <run-dir> [seed] [checkpoint]")
    };
    let run = RunDir::new(dir);
    let cfg = run.load_config()?;
    let seed: u64 = match args.get(1) {
        Some(s) => s.parse().with_context(|| format!("seed `{s}`"))?,
        None => cfg.eval.seed_base,
    };
    let ck = args
        .get(2)
        .map(PathBuf::from)
        .unwrap_or_else(|| run.dp_policy());
    let mut env = DockingEnv::new(cfg.task.clone())?;
    let spec = cfg.dp.chunk_spec();
    let mut dp = DiffusionPolicy::load(&ck, cfg.dp.sampler(), 0, Some(&spec), &Device::Cpu)
        .with_context(|| format!("loading {}", ck.display()))?;
    let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
    expert.reset(derive_seed(seed, 0xE));
    let (t_o, t_a, d_o, d_a) = (
        spec.obs_horizon,
        spec.action_horizon,
        spec.obs_dim,
        spec.action_dim,
    );
    let t_exec = cfg.dp.exec_horizon;
    let (mut obs, _) = env.reset(Some(seed))?;
    let mut hist: Vec<f32> = obs.iter().copied().cycle().take(t_o * d_o).collect();
    let mut chunk = vec![0f32; t_a * d_a];
    let mut k = t_exec;
    let mut gap_sum = 0.0f64;
    println!(
        "seed {seed}, {} (T_o {t_o}, T_a {t_a}, T_exec {t_exec})",
        ck.display()
    );
    println!(" step  pos_err_mm  ang_err_mrad  seat_gap_mm  lateral_mm  force_N  |a_dp - a_expert|  |a_dp|");
    for step in 1..=cfg.task.episode.time_limit {
        if k == t_exec {
            dp.predict_chunk(&hist, 1, &mut chunk)?;
            k = 0;
        }
        let a = &chunk[k * d_a..(k + 1) * d_a];
        k += 1;
        let ae = expert.act(&obs);
        let diff = a
            .iter()
            .zip(&ae)
            .map(|(x, y)| (x - y).powi(2))
            .sum::<f32>()
            .sqrt();
        let norm = a.iter().map(|x| x * x).sum::<f32>().sqrt();
        gap_sum += diff as f64;
        let st = env.step(a)?;
        let m = &st.info.metrics;
        if step % 10 == 0 || st.terminated || st.truncated {
            println!(
                "{step:>5}  {:>10.2}  {:>12.2}  {:>11.2}  {:>10.2}  {:>7.0}  {diff:>17.3}  {norm:>6.3}",
                1e3 * m.position_error_m,
                1e3 * m.angle_error_rad,
                1e3 * m.seat_gap_m,
                1e3 * m.lateral_error_m,
                m.contact_force_n
            );
        }
        if st.terminated || st.truncated {
            println!(
                "end after {step} steps: success {}, fault {}, mean |a_dp - a_expert| {:.3}",
                st.info.success,
                m.fault,
                gap_sum / step as f64
            );
            break;
        }
        obs = st.obs;
        hist.drain(..d_o);
        hist.extend_from_slice(&obs);
    }
    Ok(())
}
