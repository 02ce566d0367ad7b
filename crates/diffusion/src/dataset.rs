//! The sequence dataset: training windows of `T_o` observations and `T_a` actions over
//! concatenated demonstration episodes, edge-padded so every control step of every episode is
//! one training sample (as in Diffusion Policy's `SequenceSampler`).
//!
//! For a sample at step `t` of an episode covering steps `[s, e)`:
//! observations `o[clamp(t − T_o + 1 + i, s, e − 1)]`, `i = 0 … T_o − 1` (oldest first; the last
//! is `o[t]`), actions `a[clamp(t + k, s, e − 1)]`, `k = 0 … T_a − 1` (the first is the action
//! taken at `t`). This matches the `ChunkPolicy` contract.

use crate::error::{check_finite, DiffusionError, Result};
use crate::normalizer::MinMaxNormalizer;

/// Windows over demonstration episodes, normalised to `[-1, 1]` with statistics fitted on all
/// steps. Immutable once built.
#[derive(Debug, Clone)]
pub struct SequenceDataset {
    obs: Vec<f32>,
    actions: Vec<f32>,
    /// `(episode start, episode end)` of every step.
    bounds: Vec<(usize, usize)>,
    obs_dim: usize,
    action_dim: usize,
    obs_horizon: usize,
    action_horizon: usize,
    obs_norm: MinMaxNormalizer,
    action_norm: MinMaxNormalizer,
}

/// Checks `episode_ends` (exclusive, strictly increasing, last = `n`).
fn check_ends(ends: &[usize], n: usize) -> Result<()> {
    if ends.is_empty() {
        return Err(DiffusionError::InvalidDataset {
            reason: format!("no episodes ({n} steps): nothing to train on"),
        });
    }
    if *ends.last().unwrap_or(&0) != n {
        return Err(DiffusionError::InvalidDataset {
            reason: format!(
                "episode_ends must end at the number of steps {n}, got {:?}",
                ends.last()
            ),
        });
    }
    let mut prev = 0;
    for (i, &e) in ends.iter().enumerate() {
        if e <= prev && !(i == 0 && e > 0) {
            return Err(DiffusionError::InvalidDataset {
                reason: format!("episode_ends not strictly increasing at index {i} ({e})"),
            });
        }
        prev = e;
    }
    Ok(())
}

impl SequenceDataset {
    /// Builds the dataset from concatenated episodes: `obs` `[N, obs_dim]`, `actions`
    /// `[N, action_dim]`, `episode_ends` (exclusive cumulative ends, last = `N`). The normalisers
    /// are fitted on these data unless given (`Some((obs, actions))`, e.g. a held-out split that
    /// must use the training statistics).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        obs: &[f32],
        actions: &[f32],
        episode_ends: &[usize],
        obs_dim: usize,
        action_dim: usize,
        obs_horizon: usize,
        action_horizon: usize,
        normalizers: Option<(MinMaxNormalizer, MinMaxNormalizer)>,
    ) -> Result<Self> {
        if obs_dim == 0 || action_dim == 0 || obs_horizon == 0 || action_horizon == 0 {
            return Err(DiffusionError::InvalidConfig {
                key: "dataset",
                reason: "dimensions and horizons must be positive".into(),
            });
        }
        if !obs.len().is_multiple_of(obs_dim) {
            return Err(DiffusionError::InvalidDataset {
                reason: format!(
                    "obs length {} is not a multiple of obs_dim {obs_dim}",
                    obs.len()
                ),
            });
        }
        let n = obs.len() / obs_dim;
        if actions.len() != n * action_dim {
            return Err(DiffusionError::ShapeMismatch {
                what: "dataset actions",
                expected: vec![n, action_dim],
                got: vec![actions.len()],
            });
        }
        check_ends(episode_ends, n)?;
        check_finite("dataset obs", obs)?;
        check_finite("dataset actions", actions)?;
        let (obs_norm, action_norm) = match normalizers {
            Some((o, a)) => {
                if o.dim() != obs_dim || a.dim() != action_dim {
                    return Err(DiffusionError::ShapeMismatch {
                        what: "dataset normalisers",
                        expected: vec![obs_dim, action_dim],
                        got: vec![o.dim(), a.dim()],
                    });
                }
                (o, a)
            }
            None => (
                MinMaxNormalizer::fit(obs, obs_dim)?,
                MinMaxNormalizer::fit(actions, action_dim)?,
            ),
        };
        let mut obs = obs.to_vec();
        let mut actions = actions.to_vec();
        obs_norm.normalize(&mut obs)?;
        action_norm.normalize(&mut actions)?;
        let mut bounds = Vec::with_capacity(n);
        let mut s = 0;
        for &e in episode_ends {
            bounds.extend(std::iter::repeat_n((s, e), e - s));
            s = e;
        }
        Ok(Self {
            obs,
            actions,
            bounds,
            obs_dim,
            action_dim,
            obs_horizon,
            action_horizon,
            obs_norm,
            action_norm,
        })
    }

    /// Builds the dataset from the MDP layer's demonstration file type.
    pub fn from_episode_dataset(
        data: &resdock_env::EpisodeDataset,
        obs_horizon: usize,
        action_horizon: usize,
        normalizers: Option<(MinMaxNormalizer, MinMaxNormalizer)>,
    ) -> Result<Self> {
        Self::new(
            data.obs(),
            data.actions(),
            data.episode_ends(),
            data.obs_dim(),
            data.action_dim(),
            obs_horizon,
            action_horizon,
            normalizers,
        )
    }

    /// Number of samples (= control steps over all episodes).
    pub fn len(&self) -> usize {
        self.bounds.len()
    }

    /// Whether there are no samples (never true for a built dataset).
    pub fn is_empty(&self) -> bool {
        self.bounds.is_empty()
    }

    /// `D_o`.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// `D_a`.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// `T_o`.
    pub fn obs_horizon(&self) -> usize {
        self.obs_horizon
    }

    /// `T_a`.
    pub fn action_horizon(&self) -> usize {
        self.action_horizon
    }

    /// The observation normaliser.
    pub fn obs_normalizer(&self) -> &MinMaxNormalizer {
        &self.obs_norm
    }

    /// The action normaliser.
    pub fn action_normalizer(&self) -> &MinMaxNormalizer {
        &self.action_norm
    }

    /// Appends sample `i`'s normalised observation window `[T_o, D_o]` to `obs_out` and action
    /// window `[T_a, D_a]` to `act_out`.
    pub fn push_sample(
        &self,
        i: usize,
        obs_out: &mut Vec<f32>,
        act_out: &mut Vec<f32>,
    ) -> Result<()> {
        let &(s, e) = self
            .bounds
            .get(i)
            .ok_or_else(|| DiffusionError::InvalidConfig {
                key: "sample index",
                reason: format!("{i} ≥ {}", self.len()),
            })?;
        let (d_o, d_a) = (self.obs_dim, self.action_dim);
        for k in 0..self.obs_horizon {
            let j = (i + k + 1).saturating_sub(self.obs_horizon).max(s);
            obs_out.extend_from_slice(&self.obs[j * d_o..(j + 1) * d_o]);
        }
        for k in 0..self.action_horizon {
            let j = (i + k).min(e - 1);
            act_out.extend_from_slice(&self.actions[j * d_a..(j + 1) * d_a]);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Windows repeat the first observation before an episode's start and the last action after
    /// its end, and never cross into a neighbouring episode.
    #[test]
    fn edge_padding_stays_in_episode() {
        // Two episodes of 3 and 2 steps; obs = step index, action = 10 + step index.
        let obs: Vec<f32> = (0..5).map(|i| i as f32).collect();
        let act: Vec<f32> = (0..5).map(|i| 10.0 + i as f32).collect();
        let norms = (
            MinMaxNormalizer::from_min_max(vec![-1.0], vec![1.0]).unwrap(),
            MinMaxNormalizer::from_min_max(vec![-1.0], vec![1.0]).unwrap(),
        );
        let ds = SequenceDataset::new(&obs, &act, &[3, 5], 1, 1, 2, 3, Some(norms)).unwrap();
        assert_eq!(ds.len(), 5);
        let get = |i| {
            let (mut o, mut a) = (vec![], vec![]);
            ds.push_sample(i, &mut o, &mut a).unwrap();
            (o, a)
        };
        assert_eq!(get(0), (vec![0.0, 0.0], vec![10.0, 11.0, 12.0]));
        assert_eq!(get(2), (vec![1.0, 2.0], vec![12.0, 12.0, 12.0]));
        assert_eq!(get(3), (vec![3.0, 3.0], vec![13.0, 14.0, 14.0]));
        assert_eq!(get(4), (vec![3.0, 4.0], vec![14.0, 14.0, 14.0]));
        assert!(ds.push_sample(5, &mut vec![], &mut vec![]).is_err());
    }

    /// The adapter over the MDP layer's demonstration type yields the same windows as the slices.
    #[test]
    fn from_episode_dataset_matches_slices() {
        let obs: Vec<f32> = (0..10).map(|i| i as f32).collect();
        let act: Vec<f32> = (0..5).map(|i| -(i as f32)).collect();
        let ep = resdock_env::EpisodeDataset::new(
            2,
            1,
            obs.clone(),
            act.clone(),
            vec![2, 5],
            Default::default(),
        )
        .unwrap();
        let a = SequenceDataset::from_episode_dataset(&ep, 2, 4, None).unwrap();
        let b = SequenceDataset::new(&obs, &act, &[2, 5], 2, 1, 2, 4, None).unwrap();
        for i in 0..5 {
            let (mut oa, mut aa, mut ob, mut ab) = (vec![], vec![], vec![], vec![]);
            a.push_sample(i, &mut oa, &mut aa).unwrap();
            b.push_sample(i, &mut ob, &mut ab).unwrap();
            assert_eq!((oa, aa), (ob, ab));
        }
    }

    /// Inconsistent inputs are typed errors.
    #[test]
    fn bad_inputs_error() {
        let o = [0.0f32; 4];
        let a = [0.0f32; 4];
        assert!(SequenceDataset::new(&o, &a, &[3], 1, 1, 2, 2, None).is_err());
        assert!(SequenceDataset::new(&o, &a, &[2, 2, 4], 1, 1, 2, 2, None).is_err());
        assert!(SequenceDataset::new(&o, &a[..3], &[4], 1, 1, 2, 2, None).is_err());
        assert!(SequenceDataset::new(&o, &a, &[4], 1, 1, 0, 2, None).is_err());
        assert!(
            SequenceDataset::new(&[f32::NAN, 0.0, 0.0, 0.0], &a, &[4], 1, 1, 2, 2, None).is_err()
        );
    }
}
