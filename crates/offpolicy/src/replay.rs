//! A fixed-capacity ring buffer of (n-step) transitions of the residual MDP.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::error::{check_len, invalid, OffPolicyError, Result};

/// One transition of the residual MDP, `(o, a_base, u) → (R, d, o', a_base')`, as the
/// n-step accumulator ([`NStep`](crate::NStep)) emits it.
///
/// The residual MDP's state is the env's observation together with the base action the base
/// policy proposes in it (a frozen chunk policy's plan is part of what the residual sees), so
/// both the state and the next state carry one. Observations are raw (normalised when a
/// minibatch is drawn, with the statistics of that moment); `u` is the residual in its own
/// range `[−1, 1]`, before the scale α.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// Observation `o_t`, `[D_o]`.
    pub obs: Vec<f32>,
    /// Base action `a_base_t`, `[D_a]`.
    pub base: Vec<f32>,
    /// Residual `u_t` (what was executed, exploration noise included), `[D_a]`.
    pub residual: Vec<f32>,
    /// `R = Σ_{k<m} γ^k r_{t+k}` over the `m ≤ n` steps the transition spans.
    pub reward: f32,
    /// The bootstrap factor of the target: `γ^m`, or 0 when the episode terminated within it.
    pub discount: f32,
    /// Observation `o_{t+m}` to bootstrap from, `[D_o]`.
    pub next_obs: Vec<f32>,
    /// Base action `a_base_{t+m}` in it, `[D_a]`.
    pub next_base: Vec<f32>,
}

/// A minibatch gathered from a [`ReplayBuffer`], every field flat row-major `[B, …]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// Rows.
    pub len: usize,
    /// `[B, D_o]`.
    pub obs: Vec<f32>,
    /// `[B, D_a]`.
    pub base: Vec<f32>,
    /// `[B, D_a]`.
    pub residual: Vec<f32>,
    /// `[B]`.
    pub reward: Vec<f32>,
    /// `[B]`.
    pub discount: Vec<f32>,
    /// `[B, D_o]`.
    pub next_obs: Vec<f32>,
    /// `[B, D_a]`.
    pub next_base: Vec<f32>,
}

impl Batch {
    fn clear(&mut self) {
        self.len = 0;
        self.obs.clear();
        self.base.clear();
        self.residual.clear();
        self.reward.clear();
        self.discount.clear();
        self.next_obs.clear();
        self.next_base.clear();
    }
}

/// A ring buffer of [`Transition`]s: once full, a push overwrites the oldest.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayBuffer {
    obs_dim: usize,
    action_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    obs: Vec<f32>,
    base: Vec<f32>,
    residual: Vec<f32>,
    reward: Vec<f32>,
    discount: Vec<f32>,
    next_obs: Vec<f32>,
    next_base: Vec<f32>,
}

impl ReplayBuffer {
    /// An empty buffer for `capacity` transitions of `obs_dim`-dimensional observations and
    /// `action_dim`-dimensional actions (the storage is allocated as it fills).
    ///
    /// Errors: a zero capacity or dimension ([`OffPolicyError::InvalidConfig`]).
    pub fn new(obs_dim: usize, action_dim: usize, capacity: usize) -> Result<Self> {
        if capacity == 0 || obs_dim == 0 || action_dim == 0 {
            return Err(invalid(
                "buffer_size",
                format!("capacity {capacity}, obs dim {obs_dim}, action dim {action_dim}: each must be ≥ 1"),
            ));
        }
        Ok(Self {
            obs_dim,
            action_dim,
            capacity,
            len: 0,
            next: 0,
            obs: Vec::new(),
            base: Vec::new(),
            residual: Vec::new(),
            reward: Vec::new(),
            discount: Vec::new(),
            next_obs: Vec::new(),
            next_base: Vec::new(),
        })
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The most it holds.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Adds `t`, overwriting the oldest transition when full.
    ///
    /// Errors: a field of the wrong length ([`OffPolicyError::ShapeMismatch`]) or a non-finite
    /// number ([`OffPolicyError::NonFinite`]); the buffer is unchanged then.
    pub fn push(&mut self, t: &Transition) -> Result<()> {
        let (d_o, d_a) = (self.obs_dim, self.action_dim);
        check_len("transition obs", d_o, t.obs.len())?;
        check_len("transition base action", d_a, t.base.len())?;
        check_len("transition residual", d_a, t.residual.len())?;
        check_len("transition next obs", d_o, t.next_obs.len())?;
        check_len("transition next base action", d_a, t.next_base.len())?;
        for (what, v) in [
            ("transition obs", &t.obs[..]),
            ("transition base action", &t.base[..]),
            ("transition residual", &t.residual[..]),
            ("transition next obs", &t.next_obs[..]),
            ("transition next base action", &t.next_base[..]),
            ("transition reward", std::slice::from_ref(&t.reward)),
            ("transition discount", std::slice::from_ref(&t.discount)),
        ] {
            resdock_residual::check_finite(what, v)?;
        }
        if !(0.0..=1.0).contains(&t.discount) {
            return Err(OffPolicyError::InvalidConfig {
                key: "discount",
                reason: format!(
                    "a transition's discount must lie in [0, 1], got {}",
                    t.discount
                ),
            });
        }
        let i = self.next;
        if self.len < self.capacity {
            self.obs.extend_from_slice(&t.obs);
            self.base.extend_from_slice(&t.base);
            self.residual.extend_from_slice(&t.residual);
            self.reward.push(t.reward);
            self.discount.push(t.discount);
            self.next_obs.extend_from_slice(&t.next_obs);
            self.next_base.extend_from_slice(&t.next_base);
            self.len += 1;
        } else {
            self.obs[i * d_o..(i + 1) * d_o].copy_from_slice(&t.obs);
            self.base[i * d_a..(i + 1) * d_a].copy_from_slice(&t.base);
            self.residual[i * d_a..(i + 1) * d_a].copy_from_slice(&t.residual);
            self.reward[i] = t.reward;
            self.discount[i] = t.discount;
            self.next_obs[i * d_o..(i + 1) * d_o].copy_from_slice(&t.next_obs);
            self.next_base[i * d_a..(i + 1) * d_a].copy_from_slice(&t.next_base);
        }
        self.next = (i + 1) % self.capacity;
        Ok(())
    }

    /// The transition at `index` (0 = the oldest held).
    pub fn get(&self, index: usize) -> Option<Transition> {
        if index >= self.len {
            return None;
        }
        let i = if self.len < self.capacity {
            index
        } else {
            (self.next + index) % self.capacity
        };
        let (d_o, d_a) = (self.obs_dim, self.action_dim);
        Some(Transition {
            obs: self.obs[i * d_o..(i + 1) * d_o].to_vec(),
            base: self.base[i * d_a..(i + 1) * d_a].to_vec(),
            residual: self.residual[i * d_a..(i + 1) * d_a].to_vec(),
            reward: self.reward[i],
            discount: self.discount[i],
            next_obs: self.next_obs[i * d_o..(i + 1) * d_o].to_vec(),
            next_base: self.next_base[i * d_a..(i + 1) * d_a].to_vec(),
        })
    }

    /// Appends `k` transitions drawn uniformly with replacement to `batch`.
    ///
    /// Errors: an empty buffer ([`OffPolicyError::InvalidConfig`]).
    pub fn sample_into(&self, k: usize, rng: &mut ChaCha8Rng, batch: &mut Batch) -> Result<()> {
        if self.len == 0 && k > 0 {
            return Err(invalid(
                "replay",
                "cannot sample from an empty replay buffer",
            ));
        }
        let (d_o, d_a) = (self.obs_dim, self.action_dim);
        for _ in 0..k {
            let i = rng.random_range(0..self.len);
            batch
                .obs
                .extend_from_slice(&self.obs[i * d_o..(i + 1) * d_o]);
            batch
                .base
                .extend_from_slice(&self.base[i * d_a..(i + 1) * d_a]);
            batch
                .residual
                .extend_from_slice(&self.residual[i * d_a..(i + 1) * d_a]);
            batch.reward.push(self.reward[i]);
            batch.discount.push(self.discount[i]);
            batch
                .next_obs
                .extend_from_slice(&self.next_obs[i * d_o..(i + 1) * d_o]);
            batch
                .next_base
                .extend_from_slice(&self.next_base[i * d_a..(i + 1) * d_a]);
        }
        batch.len += k;
        Ok(())
    }

    /// A minibatch of `online` transitions from `self` and `offline` from `demos` (the
    /// demonstrations' buffer), in that order, into `batch` (cleared first).
    ///
    /// Errors: sampling from an empty buffer.
    pub fn sample_mixed(
        &self,
        online: usize,
        demos: Option<(&ReplayBuffer, usize)>,
        rng: &mut ChaCha8Rng,
        batch: &mut Batch,
    ) -> Result<()> {
        batch.clear();
        self.sample_into(online, rng, batch)?;
        if let Some((d, k)) = demos {
            if (d.obs_dim, d.action_dim) != (self.obs_dim, self.action_dim) {
                return Err(OffPolicyError::ShapeMismatch {
                    what: "demo buffer dims vs replay buffer dims",
                    expected: self.obs_dim * 1000 + self.action_dim,
                    got: d.obs_dim * 1000 + d.action_dim,
                });
            }
            d.sample_into(k, rng, batch)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;

    fn t(k: f32) -> Transition {
        Transition {
            obs: vec![k, k + 0.5],
            base: vec![k],
            residual: vec![-k / 100.0],
            reward: k,
            discount: 0.5,
            next_obs: vec![k + 1.0, k + 1.5],
            next_base: vec![k + 1.0],
        }
    }

    /// A transition of the wrong shape, or with a NaN, is a typed error and changes nothing.
    #[test]
    fn wrong_shapes_are_refused() {
        let mut b = ReplayBuffer::new(2, 1, 4).unwrap();
        let mut bad = t(1.0);
        bad.obs.push(0.0);
        assert!(matches!(
            b.push(&bad),
            Err(OffPolicyError::ShapeMismatch {
                what: "transition obs",
                expected: 2,
                got: 3
            })
        ));
        let mut bad = t(1.0);
        bad.next_base = vec![];
        assert!(matches!(
            b.push(&bad),
            Err(OffPolicyError::ShapeMismatch { .. })
        ));
        let mut bad = t(1.0);
        bad.reward = f32::NAN;
        assert!(matches!(
            b.push(&bad),
            Err(OffPolicyError::NonFinite { .. })
        ));
        let mut bad = t(1.0);
        bad.discount = 1.5;
        assert!(b.push(&bad).is_err());
        assert!(b.is_empty());
        assert!(ReplayBuffer::new(2, 1, 0).is_err());
        let mut batch = Batch::default();
        assert!(b
            .sample_into(1, &mut ChaCha8Rng::seed_from_u64(0), &mut batch)
            .is_err());
    }

    proptest! {
        /// Law (ring): after `k` pushes into a buffer of capacity `c` it holds the last
        /// `min(k, c)` transitions, oldest first, bit for bit.
        #[test]
        fn holds_the_last_capacity_transitions(cap in 1usize..8, k in 0usize..20) {
            let mut b = ReplayBuffer::new(2, 1, cap).unwrap();
            for i in 0..k {
                b.push(&t(i as f32)).unwrap();
            }
            prop_assert_eq!(b.len(), k.min(cap));
            for j in 0..b.len() {
                let want = (k - b.len() + j) as f32;
                prop_assert_eq!(b.get(j).unwrap(), t(want));
            }
            prop_assert!(b.get(b.len()).is_none());
        }

        /// Law (sampling): every sampled row is a whole held transition (fields not mixed
        /// across rows), and the same seed draws the same minibatch.
        #[test]
        fn samples_whole_transitions(k in 1usize..12, seed in any::<u64>()) {
            let mut b = ReplayBuffer::new(2, 1, 5).unwrap();
            for i in 0..k {
                b.push(&t(i as f32)).unwrap();
            }
            let (mut x, mut y) = (Batch::default(), Batch::default());
            b.sample_mixed(9, None, &mut ChaCha8Rng::seed_from_u64(seed), &mut x).unwrap();
            b.sample_mixed(9, None, &mut ChaCha8Rng::seed_from_u64(seed), &mut y).unwrap();
            prop_assert_eq!(&x, &y);
            prop_assert_eq!(x.len, 9);
            for r in 0..9 {
                let key = x.reward[r];
                prop_assert!(key >= (k.saturating_sub(5)) as f32 && key < k as f32);
                prop_assert_eq!(&x.obs[2 * r..2 * r + 2], &[key, key + 0.5][..]);
                prop_assert_eq!(x.next_base[r], key + 1.0);
                prop_assert_eq!(x.residual[r], -key / 100.0);
            }
        }
    }
}
