//! n-step returns for the replay buffer: per env, a window of the last `n` steps.

use std::collections::VecDeque;

use crate::error::{check_len, invalid, Result};
use crate::replay::Transition;

/// How a step ended, as the accumulator needs it.
#[derive(Debug, Clone, Copy)]
pub enum StepEnd<'a> {
    /// The episode goes on in state `(next_obs, next_base)`.
    Continue {
        /// `o_{t+1}`, `[D_o]`.
        next_obs: &'a [f32],
        /// `a_base_{t+1}`, `[D_a]`.
        next_base: &'a [f32],
    },
    /// The episode terminated (success): no bootstrap.
    Terminated {
        /// The final observation (kept for the record; it is never bootstrapped from).
        final_obs: &'a [f32],
    },
    /// The episode was cut by its time limit: bootstrap from `(final_obs, final_base)`.
    Truncated {
        /// The final observation, `[D_o]`.
        final_obs: &'a [f32],
        /// The base action taken as the final state's: the base policy is reset with the
        /// env, so it proposes none for a state after the cut; the residual learners use
        /// the last step's (documented in [`Td3Config`](crate::Td3Config)).
        final_base: &'a [f32],
    },
}

#[derive(Debug, Clone)]
struct Pending {
    obs: Vec<f32>,
    base: Vec<f32>,
    residual: Vec<f32>,
    reward: f32,
}

/// Turns each env's stream of steps into n-step transitions:
/// `(o_t, a_t) → (Σ_{k<m} γ^k r_{t+k}, γ^m, o_{t+m})` with `m = n` inside an episode, and
/// `m < n` for the last steps of an episode, which are flushed when it ends; `γ^m` becomes 0
/// when the episode terminated (no bootstrap after a success) and stays `γ^m` when it was
/// truncated (bootstrapped from the state at the cut).
///
/// A step whose episode goes on is only complete once the base policy has proposed its action
/// in the next state: [`hold`](Self::hold) keeps it, [`resume`](Self::resume) completes it
/// with that state.
#[derive(Debug, Clone)]
pub struct NStep {
    n: usize,
    gamma: f32,
    windows: Vec<VecDeque<Pending>>,
    held: Vec<Option<Pending>>,
}

impl NStep {
    /// An accumulator for `num_envs` envs, `n ≥ 1` steps, discount `γ ∈ (0, 1]`.
    ///
    /// Errors: `n = 0` or `γ` outside `(0, 1]`.
    pub fn new(num_envs: usize, n: usize, gamma: f32) -> Result<Self> {
        if n == 0 {
            return Err(invalid("n_step", "must be ≥ 1"));
        }
        if !(gamma > 0.0 && gamma <= 1.0) {
            return Err(invalid("gamma", format!("must lie in (0, 1], got {gamma}")));
        }
        Ok(Self {
            n,
            gamma,
            windows: vec![VecDeque::new(); num_envs],
            held: vec![None; num_envs],
        })
    }

    /// Env `env` took `residual` in state `(obs, base)` and got `reward`, and its episode goes
    /// on: the step waits for [`resume`](Self::resume) with the next state.
    ///
    /// Errors: an env index out of range, a step already held for it.
    pub fn hold(
        &mut self,
        env: usize,
        obs: &[f32],
        base: &[f32],
        residual: &[f32],
        reward: f32,
    ) -> Result<()> {
        let num_envs = self.held.len();
        let Some(h) = self.held.get_mut(env) else {
            return Err(invalid("env", format!("env {env} of {num_envs}")));
        };
        if h.is_some() {
            return Err(invalid(
                "env",
                format!("env {env} already holds a step waiting for its next state"),
            ));
        }
        *h = Some(Pending {
            obs: obs.to_vec(),
            base: base.to_vec(),
            residual: residual.to_vec(),
            reward,
        });
        Ok(())
    }

    /// Env `env` is in state `(obs, base)`: the step it holds, if any, continues into it.
    ///
    /// Errors: an env index out of range, fields of mismatched lengths.
    pub fn resume(
        &mut self,
        env: usize,
        obs: &[f32],
        base: &[f32],
        out: &mut Vec<Transition>,
    ) -> Result<()> {
        let Some(p) = self.held.get_mut(env).and_then(Option::take) else {
            return Ok(());
        };
        self.push(
            env,
            &p.obs,
            &p.base,
            &p.residual,
            p.reward,
            StepEnd::Continue {
                next_obs: obs,
                next_base: base,
            },
            out,
        )
    }

    /// Steps of env `env` not yet emitted.
    pub fn pending(&self, env: usize) -> usize {
        self.windows.get(env).map_or(0, VecDeque::len)
    }

    /// Forgets env `env`'s window and held step (its episode was abandoned without an end,
    /// e.g. a reset of every env after an evaluation).
    pub fn clear(&mut self, env: usize) {
        if let Some(w) = self.windows.get_mut(env) {
            w.clear();
        }
        if let Some(h) = self.held.get_mut(env) {
            *h = None;
        }
    }

    /// Env `env` took residual `residual` in state `(obs, base)`, got `reward`, and the step
    /// ended as `end`; the transitions that are complete now are appended to `out`.
    ///
    /// Errors: an env index out of range, fields of mismatched lengths.
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        env: usize,
        obs: &[f32],
        base: &[f32],
        residual: &[f32],
        reward: f32,
        end: StepEnd<'_>,
        out: &mut Vec<Transition>,
    ) -> Result<()> {
        let num_envs = self.windows.len();
        let Some(w) = self.windows.get_mut(env) else {
            return Err(invalid("env", format!("env {env} of {num_envs}")));
        };
        check_len("residual vs base action", base.len(), residual.len())?;
        w.push_back(Pending {
            obs: obs.to_vec(),
            base: base.to_vec(),
            residual: residual.to_vec(),
            reward,
        });
        let emit = |w: &VecDeque<Pending>,
                    from: usize,
                    disc_if_full: bool,
                    next_obs: &[f32],
                    next_base: &[f32]| {
            let p = &w[from];
            let (mut ret, mut g) = (0f64, 1f64);
            for q in w.iter().skip(from) {
                ret += g * q.reward as f64;
                g *= self.gamma as f64;
            }
            Transition {
                obs: p.obs.clone(),
                base: p.base.clone(),
                residual: p.residual.clone(),
                reward: ret as f32,
                discount: if disc_if_full { g as f32 } else { 0.0 },
                next_obs: next_obs.to_vec(),
                next_base: next_base.to_vec(),
            }
        };
        match end {
            StepEnd::Continue {
                next_obs,
                next_base,
            } => {
                check_len("next obs vs obs", obs.len(), next_obs.len())?;
                check_len("next base vs base", base.len(), next_base.len())?;
                if w.len() == self.n {
                    out.push(emit(w, 0, true, next_obs, next_base));
                    w.pop_front();
                }
            }
            StepEnd::Terminated { final_obs } => {
                check_len("final obs vs obs", obs.len(), final_obs.len())?;
                for i in 0..w.len() {
                    out.push(emit(w, i, false, final_obs, base));
                }
                w.clear();
            }
            StepEnd::Truncated {
                final_obs,
                final_base,
            } => {
                check_len("final obs vs obs", obs.len(), final_obs.len())?;
                check_len("final base vs base", base.len(), final_base.len())?;
                for i in 0..w.len() {
                    out.push(emit(w, i, true, final_obs, final_base));
                }
                w.clear();
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The hand-computed case: n = 3, γ = 0.5, one env; an episode of 4 steps with rewards
    /// 1, 2, 3, 4 that is truncated, then one of 2 steps with rewards 5, 6 that terminates.
    #[test]
    fn n_step_returns_with_a_truncation_and_a_termination() {
        let mut ns = NStep::new(1, 3, 0.5).unwrap();
        let mut out = Vec::new();
        let o = |k: f32| vec![k];
        // Episode 1: states 0, 1, 2, 3, cut after step 3 in state 4.
        for (k, r) in [(0.0, 1.0), (1.0, 2.0), (2.0, 3.0)] {
            ns.push(
                0,
                &o(k),
                &o(10.0 + k),
                &o(-k),
                r,
                StepEnd::Continue {
                    next_obs: &o(k + 1.0),
                    next_base: &o(11.0 + k),
                },
                &mut out,
            )
            .unwrap();
        }
        // After 3 steps the first 3-step transition is complete: 1 + 0.5·2 + 0.25·3 = 2.75, γ³.
        assert_eq!(out.len(), 1);
        assert_eq!(
            (
                out[0].obs[0],
                out[0].reward,
                out[0].discount,
                out[0].next_obs[0],
                out[0].next_base[0]
            ),
            (0.0, 2.75, 0.125, 3.0, 13.0)
        );
        ns.push(
            0,
            &o(3.0),
            &o(13.0),
            &o(-3.0),
            4.0,
            StepEnd::Truncated {
                final_obs: &o(4.0),
                final_base: &o(13.0),
            },
            &mut out,
        )
        .unwrap();
        // State 1: 2 + 1.5 + 1 = 4.5 over 3 steps (γ³); then the flush of states 2 and 3:
        // 3 + 0.5·4 = 5 over 2 steps (γ²) and 4 over 1 step (γ), all bootstrapped from state 4.
        let got: Vec<(f32, f32, f32, f32)> = out[1..]
            .iter()
            .map(|t| (t.obs[0], t.reward, t.discount, t.next_obs[0]))
            .collect();
        assert_eq!(
            got,
            vec![
                (1.0, 4.5, 0.125, 4.0),
                (2.0, 5.0, 0.25, 4.0),
                (3.0, 4.0, 0.5, 4.0)
            ]
        );
        assert_eq!(out[3].next_base, vec![13.0]);
        assert_eq!(out[3].residual, vec![-3.0]);
        assert_eq!(ns.pending(0), 0);
        // Episode 2: states 20, 21; terminates after step 21.
        out.clear();
        ns.push(
            0,
            &o(20.0),
            &o(30.0),
            &o(0.0),
            5.0,
            StepEnd::Continue {
                next_obs: &o(21.0),
                next_base: &o(31.0),
            },
            &mut out,
        )
        .unwrap();
        assert!(out.is_empty());
        ns.push(
            0,
            &o(21.0),
            &o(31.0),
            &o(0.0),
            6.0,
            StepEnd::Terminated {
                final_obs: &o(22.0),
            },
            &mut out,
        )
        .unwrap();
        // 5 + 0.5·6 = 8 and 6, neither bootstrapped.
        let got: Vec<(f32, f32, f32)> = out
            .iter()
            .map(|t| (t.obs[0], t.reward, t.discount))
            .collect();
        assert_eq!(got, vec![(20.0, 8.0, 0.0), (21.0, 6.0, 0.0)]);
    }

    /// Law: holding each step and resuming it with the next state gives the transitions of
    /// pushing it with that state directly.
    #[test]
    fn hold_and_resume_equal_push() {
        let (mut a, mut b) = (
            NStep::new(1, 2, 0.9).unwrap(),
            NStep::new(1, 2, 0.9).unwrap(),
        );
        let (mut oa, mut ob) = (Vec::new(), Vec::new());
        for k in 0..5 {
            let (o, nx) = ([k as f32], [k as f32 + 1.0]);
            a.push(
                0,
                &o,
                &[0.5],
                &[0.1],
                1.0,
                StepEnd::Continue {
                    next_obs: &nx,
                    next_base: &[0.5],
                },
                &mut oa,
            )
            .unwrap();
            b.resume(0, &o, &[0.5], &mut ob).unwrap();
            b.hold(0, &o, &[0.5], &[0.1], 1.0).unwrap();
            assert!(
                b.hold(0, &o, &[0.5], &[0.1], 1.0).is_err(),
                "one held step per env"
            );
        }
        b.resume(0, &[5.0], &[0.5], &mut ob).unwrap();
        assert_eq!(oa, ob);
        b.clear(0);
        b.resume(0, &[9.0], &[0.5], &mut ob).unwrap();
        assert_eq!(oa, ob, "a cleared env holds nothing");
    }

    /// With n = 1 every step is its own transition with discount γ (0 at a termination).
    #[test]
    fn one_step_is_plain_td() {
        let mut ns = NStep::new(2, 1, 0.9).unwrap();
        let mut out = Vec::new();
        ns.push(
            1,
            &[1.0],
            &[0.0],
            &[0.0],
            0.0,
            StepEnd::Continue {
                next_obs: &[2.0],
                next_base: &[0.0],
            },
            &mut out,
        )
        .unwrap();
        ns.push(
            1,
            &[2.0],
            &[0.0],
            &[0.0],
            1.0,
            StepEnd::Terminated { final_obs: &[3.0] },
            &mut out,
        )
        .unwrap();
        assert_eq!(
            out.iter()
                .map(|t| (t.reward, t.discount))
                .collect::<Vec<_>>(),
            vec![(0.0, 0.9), (1.0, 0.0)]
        );
        assert!(ns
            .push(
                2,
                &[1.0],
                &[0.0],
                &[0.0],
                0.0,
                StepEnd::Terminated { final_obs: &[1.0] },
                &mut out
            )
            .is_err());
        assert!(NStep::new(1, 0, 0.9).is_err());
        assert!(NStep::new(1, 3, 1.5).is_err());
    }
}
