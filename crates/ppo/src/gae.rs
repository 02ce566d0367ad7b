//! Generalised advantage estimation with correct truncation bootstrapping and (for the
//! chunk-level mode) decisions that span several env steps.

use crate::error::{check_len, Result};

/// One env-major view of a rollout for [`compute_gae`]; every slice is `[steps, envs]`
/// row-major except `next_values` (`[envs]`).
#[derive(Debug, Clone, Copy)]
pub struct GaeInput<'a> {
    /// Steps per env in the rollout.
    pub num_steps: usize,
    /// Number of envs.
    pub num_envs: usize,
    /// Reward of each env step.
    pub rewards: &'a [f32],
    /// `V(o_t)` of each step (only read at decision steps).
    pub values: &'a [f32],
    /// The step ended its episode by termination: no bootstrap.
    pub terminated: &'a [bool],
    /// The step ended its episode by truncation: bootstrap from `final_values`.
    pub truncated: &'a [bool],
    /// `V(final_obs)` of truncated steps (ignored elsewhere).
    pub final_values: &'a [f32],
    /// Whether a PPO decision was taken at this step (every step except inside chunks in the
    /// chunk-level mode).
    pub decisions: &'a [bool],
    /// `V(o_T)` of the observation after the rollout's last step, per env.
    pub next_values: &'a [f32],
    /// Discount γ per env step.
    pub gamma: f32,
    /// GAE λ per decision.
    pub lambda: f32,
    /// Bootstrap truncations from `V(final_obs)`; `false` treats them as terminations (wrong;
    /// kept only to show the difference in a test).
    pub bootstrap_truncated: bool,
}

/// Advantages and returns (`A + V`), `[steps, envs]`; zero at non-decision steps.
///
/// A decision at step `t` lasts until the step before the next decision, the end of its
/// episode, or the end of the rollout, whichever is first; with `k` env steps in it:
///
/// ```text
/// R_t = Σ_{j<k} γ^j r_{t+j},   Γ_t = γ^k,
/// δ_t = R_t + Γ_t · B_t − V(o_t),
///   B_t = 0 (terminated) | V(final_obs) (truncated) | V(o_{t+k}) (next decision / rollout end)
/// A_t = δ_t + λ Γ_t A_{t+k}   (A_{t+k} = 0 if the episode or the rollout ended)
/// ```
///
/// With a decision at every step this is the usual GAE(γ, λ) of CleanRL / SB3 (with SB3's
/// truncation bootstrap).
pub fn compute_gae(inp: &GaeInput<'_>) -> Result<(Vec<f32>, Vec<f32>)> {
    let (s, n) = (inp.num_steps, inp.num_envs);
    for (what, len) in [
        ("rewards", inp.rewards.len()),
        ("values", inp.values.len()),
        ("terminated", inp.terminated.len()),
        ("truncated", inp.truncated.len()),
        ("final_values", inp.final_values.len()),
        ("decisions", inp.decisions.len()),
    ] {
        check_len(what, s * n, len)?;
    }
    check_len("next_values", n, inp.next_values.len())?;
    let (g, lam) = (inp.gamma as f64, inp.lambda as f64);
    let mut adv = vec![0f32; s * n];
    let mut ret = vec![0f32; s * n];
    for e in 0..n {
        // The segment from step t+1 on: discounted reward, discount, bootstrap value, and the
        // advantage of the decision that follows it.
        let (mut seg_r, mut seg_g, mut seg_b, mut seg_a) = (0f64, 1f64, 0f64, 0f64);
        for t in (0..s).rev() {
            let i = t * n + e;
            let r = inp.rewards[i] as f64;
            if inp.terminated[i] || (inp.truncated[i] && !inp.bootstrap_truncated) {
                (seg_r, seg_g, seg_b, seg_a) = (r, g, 0.0, 0.0);
            } else if inp.truncated[i] {
                (seg_r, seg_g, seg_b, seg_a) = (r, g, inp.final_values[i] as f64, 0.0);
            } else if t + 1 == s {
                (seg_r, seg_g, seg_b, seg_a) = (r, g, inp.next_values[e] as f64, 0.0);
            } else if inp.decisions[i + n] {
                (seg_r, seg_g, seg_b, seg_a) = (r, g, inp.values[i + n] as f64, adv[i + n] as f64);
            } else {
                (seg_r, seg_g) = (r + g * seg_r, g * seg_g);
            }
            if inp.decisions[i] {
                let v = inp.values[i] as f64;
                let a = seg_r + seg_g * seg_b - v + lam * seg_g * seg_a;
                adv[i] = a as f32;
                ret[i] = (a + v) as f32;
            }
        }
    }
    Ok((adv, ret))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Hand-computed GAE on one env, 6 steps, γ = 0.9, λ = 0.8: a termination at t = 1 (no
    /// bootstrap), a truncation at t = 3 (bootstrap from V(final_obs) = 5), rollout end at t = 5
    /// (bootstrap from V(o_6) = 2).
    #[test]
    fn gae_matches_hand_computation_with_termination_and_truncation() {
        let rewards = [1.0, 2.0, 0.5, 1.0, 0.0, 3.0];
        let values = [0.4, 0.3, 0.2, 0.6, 0.1, 0.7];
        let terminated = [false, true, false, false, false, false];
        let truncated = [false, false, false, true, false, false];
        let final_values = [0.0, 99.0, 0.0, 5.0, 0.0, 0.0];
        let inp = GaeInput {
            num_steps: 6,
            num_envs: 1,
            rewards: &rewards,
            values: &values,
            terminated: &terminated,
            truncated: &truncated,
            final_values: &final_values,
            decisions: &[true; 6],
            next_values: &[2.0],
            gamma: 0.9,
            lambda: 0.8,
            bootstrap_truncated: true,
        };
        let (adv, ret) = compute_gae(&inp).unwrap();
        let (g, l) = (0.9f64, 0.8f64);
        // Episode 2 (t = 4, 5), cut by the rollout end.
        let a5 = 3.0 + g * 2.0 - 0.7;
        let a4 = 0.0 + g * 0.7 - 0.1 + g * l * a5;
        // Episode 1b (t = 2, 3), truncated at t = 3.
        let a3 = 1.0 + g * 5.0 - 0.6;
        let a2 = 0.5 + g * 0.6 - 0.2 + g * l * a3;
        // Episode 1a (t = 0, 1), terminated at t = 1.
        let a1 = 2.0 - 0.3;
        let a0 = 1.0 + g * 0.3 - 0.4 + g * l * a1;
        let want = [a0, a1, a2, a3, a4, a5];
        for t in 0..6 {
            assert!(
                (adv[t] as f64 - want[t]).abs() < 1e-5,
                "t={t}: {} vs {}",
                adv[t],
                want[t]
            );
            assert!((ret[t] as f64 - (want[t] + values[t] as f64)).abs() < 1e-5);
        }
        // Treating the truncation as a termination drops the bootstrap term γ·5 at t = 3.
        let wrong = compute_gae(&GaeInput {
            bootstrap_truncated: false,
            ..inp
        })
        .unwrap()
        .0;
        assert!((wrong[3] as f64 - (1.0 - 0.6)).abs() < 1e-5);
    }

    /// Chunk-level decisions at t = 0 and t = 2 of a 4-step rollout (no episode end):
    /// `A_2 = r2 + γ r3 + γ² V(o_4) − V2`, `A_0 = r0 + γ r1 + γ² V2 − V0 + λ γ² A_2`.
    #[test]
    fn chunk_level_decisions_use_discounted_chunk_rewards() {
        let rewards = [1.0, 0.5, 0.25, 2.0];
        let values = [0.3, 9.0, 0.7, 9.0]; // values inside chunks must not be read
        let inp = GaeInput {
            num_steps: 4,
            num_envs: 1,
            rewards: &rewards,
            values: &values,
            terminated: &[false; 4],
            truncated: &[false; 4],
            final_values: &[0.0; 4],
            decisions: &[true, false, true, false],
            next_values: &[1.5],
            gamma: 0.9,
            lambda: 0.5,
            bootstrap_truncated: true,
        };
        let (adv, _) = compute_gae(&inp).unwrap();
        let g = 0.9f64;
        let a2 = 0.25 + g * 2.0 + g * g * 1.5 - 0.7;
        let a0 = 1.0 + g * 0.5 + g * g * 0.7 - 0.3 + 0.5 * g * g * a2;
        assert!(
            (adv[2] as f64 - a2).abs() < 1e-5 && (adv[0] as f64 - a0).abs() < 1e-5,
            "{adv:?}"
        );
        assert_eq!(adv[1], 0.0);
        assert_eq!(adv[3], 0.0);
    }

    proptest! {
        /// Law: with λ = 1 and no episode ends, the return of step t is the discounted Monte-Carlo
        /// return bootstrapped at the rollout end, `Σ_{j≥t} γ^{j−t} r_j + γ^{T−t} V(o_T)`, for
        /// every env of a batch (envs are independent).
        #[test]
        fn lambda_one_returns_are_monte_carlo(rew in proptest::collection::vec(-1.0f32..1.0, 12), vals in proptest::collection::vec(-1.0f32..1.0, 12), boot in -1.0f32..1.0) {
            let (s, n) = (6, 2);
            let inp = GaeInput {
                num_steps: s, num_envs: n, rewards: &rew, values: &vals,
                terminated: &[false; 12], truncated: &[false; 12], final_values: &[0.0; 12],
                decisions: &[true; 12], next_values: &[boot, -boot], gamma: 0.95, lambda: 1.0,
                bootstrap_truncated: true,
            };
            let (_, ret) = compute_gae(&inp).unwrap();
            for e in 0..n {
                let b = if e == 0 { boot } else { -boot } as f64;
                for t in 0..s {
                    let mut mc = 0.95f64.powi((s - t) as i32) * b;
                    for j in t..s { mc += 0.95f64.powi((j - t) as i32) * (rew[j * n + e] as f64); }
                    prop_assert!((ret[t * n + e] as f64 - mc).abs() < 1e-4);
                }
            }
        }
    }
}
