//! Wall time of PPO updates at the default sizes (actor 26→512→512→6, critic 20→512→512→1,
//! 64 envs × 128 steps, 10 epochs × 4 minibatches, KL stop off) — a quick companion to the
//! criterion bench (`cargo bench -p resdock-ppo`), which needs ≥ 10 samples of a whole update.
//!
//! `cargo run --release -p resdock-ppo --example update_cost [updates]`

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use resdock_ppo::{compute_gae, ppo_update, ActorCritic, GaeInput, Optimisers, PpoConfig, RolloutStorage};

const OBS: usize = 20;
const ACT: usize = 6;
const ENVS: usize = 64;
const STEPS: usize = 128;

/// User + system CPU seconds of this process (all threads), from `/proc/self/stat` (Linux):
/// less sensitive than wall time to other processes sharing the cores.
fn process_cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn main() -> anyhow::Result<()> {
    // candle 0.11's element-wise pool spins next to rayon's (GEMM) pool; on 2 cores the
    // spin-waits dominated the profile. One candle thread, as the `resdock` binary sets it.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    let n: usize = std::env::args().nth(1).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let cfg = PpoConfig { target_kl: None, ..PpoConfig::default() };
    let ac = ActorCritic::new(&cfg, OBS, ACT)?;
    let mut opt = Optimisers::new(&ac, cfg.adam_eps)?;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut s = RolloutStorage::new(STEPS, ENVS, OBS, ACT);
    s.obs.iter_mut().for_each(|x| *x = rng.random_range(-1.0..1.0));
    s.base_actions.iter_mut().for_each(|x| *x = rng.random_range(-1.0..1.0));
    s.residuals.iter_mut().for_each(|x| *x = rng.random_range(-0.05..0.05));
    s.log_probs.iter_mut().for_each(|x| *x = rng.random_range(5.0..6.0));
    s.rewards.iter_mut().for_each(|x| *x = if rng.random_bool(0.01) { 1.0 } else { 0.0 });
    s.decisions.iter_mut().for_each(|d| *d = true);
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
    })?;
    for i in 0..n {
        let (t, c) = (Instant::now(), process_cpu_s());
        let st = ppo_update(&ac, &mut opt, &s, &adv, &ret, &cfg, 1.0, &mut rng)?;
        let dt = t.elapsed().as_secs_f64();
        let cpu = process_cpu_s().zip(c).map(|(b, a)| format!(", {:.3} s CPU (all threads)", b - a)).unwrap_or_default();
        println!(
            "update {i}: {dt:.3} s wall{cpu}, {} minibatch steps, {:.0} samples/s",
            st.minibatch_steps,
            (STEPS * ENVS) as f64 / dt
        );
    }
    Ok(())
}
