//! Wall and CPU time of PPO updates at the default sizes (actor 26→512→512→6, critic
//! 20→512→512→1, the bench's synthetic 64 envs × 128 steps rollout, 10 epochs × 4
//! minibatches, KL stop off) — a quick companion to the criterion bench
//! (`cargo bench -p resdock-ppo`), which needs ≥ 10 samples of a whole update.
//!
//! `cargo run --release -p resdock-ppo --example update_cost [updates]`

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use resdock_ppo::{ppo_update, ActorCritic, Optimisers, PpoConfig};

#[path = "../benches/support/synthetic.rs"]
mod synthetic;
use synthetic::{synthetic_rollout, ACT, ENVS, OBS, STEPS};

/// User + system CPU seconds of this process (all threads): less sensitive than wall time to
/// other processes sharing the cores.
fn process_cpu_s() -> Option<f64> {
    resdock_env::process_cpu_ns().map(|ns| ns / 1e9)
}

fn main() -> anyhow::Result<()> {
    // candle 0.11's element-wise pool spins next to rayon's (GEMM) pool; on 2 cores the
    // spin-waits dominated the profile. One candle thread, as the `resdock` binary sets it.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    let n: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(3);
    let cfg = PpoConfig {
        target_kl: None,
        ..PpoConfig::default()
    };
    let ac = ActorCritic::new(&cfg, OBS, ACT)?;
    let mut opt = Optimisers::new(&ac, cfg.adam_eps)?;
    let (s, adv, ret) = synthetic_rollout(&ac, &cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for i in 0..n {
        let (t, c) = (Instant::now(), process_cpu_s());
        let st = ppo_update(&ac, &mut opt, &s, &adv, &ret, &cfg, 1.0, false, &mut rng)?;
        let dt = t.elapsed().as_secs_f64();
        let cpu = process_cpu_s()
            .zip(c)
            .map(|(b, a)| format!(", {:.3} s CPU (all threads)", b - a))
            .unwrap_or_default();
        println!(
            "update {i}: {dt:.3} s wall{cpu}, {} minibatch steps, {:.0} samples/s",
            st.minibatch_steps,
            (STEPS * ENVS) as f64 / dt
        );
    }
    Ok(())
}
