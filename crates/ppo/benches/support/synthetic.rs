//! A synthetic rollout at the default sizes (64 envs × 128 steps, docking dimensions) with
//! its GAE targets — shared by the criterion bench (`benches/ppo.rs`) and the quick
//! `examples/update_cost.rs`, so both time the same update.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use resdock_ppo::{compute_gae, ActorCritic, GaeInput, PpoConfig, RolloutStorage};

pub const OBS: usize = 20;
pub const ACT: usize = 6;
pub const ENVS: usize = 64;
pub const STEPS: usize = 128;

/// Random observations and base actions; residuals sampled from `ac`'s policy with their
/// log-probs and values; sparse rewards with terminations and a few truncations.
pub fn filled_storage(ac: &ActorCritic, rng: &mut ChaCha8Rng) -> RolloutStorage {
    let mut s = RolloutStorage::new(STEPS, ENVS, OBS, ACT);
    s.obs
        .iter_mut()
        .for_each(|x| *x = rng.random_range(-1.0..1.0));
    s.base_actions
        .iter_mut()
        .for_each(|x| *x = rng.random_range(-1.0..1.0));
    let std = ac.std().unwrap();
    for t in 0..STEPS {
        let r = t * ENVS;
        let mean = ac
            .residual_mean(
                &s.obs[r * OBS..(r + ENVS) * OBS],
                &s.base_actions[r * ACT..(r + ENVS) * ACT],
                ENVS,
            )
            .unwrap();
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

/// The rollout of [`filled_storage`] (seed 0) and its `(advantages, returns)` under `cfg`.
pub fn synthetic_rollout(
    ac: &ActorCritic,
    cfg: &PpoConfig,
) -> (RolloutStorage, Vec<f32>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let s = filled_storage(ac, &mut rng);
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
    .expect("the synthetic rollout is consistent");
    (s, adv, ret)
}
