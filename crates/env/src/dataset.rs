//! The demonstration file format: episodes of `(obs, action)` steps, concatenated.

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::Path;

use safetensors::{tensor::TensorView, Dtype, SafeTensors};

use crate::{EnvError, Result};

/// Tensor name of the observations, F32 `[N, D_o]`.
const OBS_KEY: &str = "obs";
/// Tensor name of the actions, F32 `[N, D_a]`.
const ACTION_KEY: &str = "action";
/// Tensor name of the cumulative episode ends, I64 `[E]`.
const ENDS_KEY: &str = "episode_ends";

/// Episodes of `(observation, action)` steps, laid out like Diffusion Policy's replay buffer:
/// all episodes' steps concatenated (`obs [N, D_o]`, `actions [N, D_a]`, row-major `f32`),
/// plus the cumulative, exclusive `episode_ends [E]` (episode `e` is the rows
/// `ends[e-1]..ends[e]`, with `ends[-1] = 0`), plus a free string map of metadata.
///
/// Invariants (checked by [`EpisodeDataset::new`] and [`EpisodeDataset::load`]): `D_o, D_a ≥ 1`;
/// every value finite; `episode_ends` strictly increasing, positive, last `== N` (no empty
/// episodes; `E = 0` only for `N = 0`).
///
/// File format (`save`/`load`): safetensors with tensors `obs` (F32 `[N, D_o]`), `action`
/// (F32 `[N, D_a]`), `episode_ends` (I64 `[E]`) and the metadata as the safetensors string map;
/// `safetensors.numpy.load_file` reads it.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeDataset {
    obs_dim: usize,
    action_dim: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    episode_ends: Vec<usize>,
    metadata: BTreeMap<String, String>,
}

impl EpisodeDataset {
    /// Builds a dataset from concatenated steps and validates it (see the type's invariants).
    ///
    /// Errors: a zero dimension or inconsistent episode ends ([`EnvError::InvalidDataset`]),
    /// array lengths that are not `N·D` ([`EnvError::ShapeMismatch`]), a NaN or infinity
    /// ([`EnvError::NonFinite`]).
    pub fn new(
        obs_dim: usize,
        action_dim: usize,
        obs: Vec<f32>,
        actions: Vec<f32>,
        episode_ends: Vec<usize>,
        metadata: BTreeMap<String, String>,
    ) -> Result<Self> {
        if obs_dim == 0 || action_dim == 0 {
            return Err(EnvError::InvalidDataset {
                reason: format!(
                    "dimensions must be ≥ 1 (obs_dim = {obs_dim}, action_dim = {action_dim})"
                ),
            });
        }
        if !obs.len().is_multiple_of(obs_dim) {
            return Err(EnvError::InvalidDataset {
                reason: format!(
                    "obs length {} is not a multiple of obs_dim {obs_dim}",
                    obs.len()
                ),
            });
        }
        let n = obs.len() / obs_dim;
        crate::check_len("dataset actions", n * action_dim, actions.len())?;
        crate::check_finite("dataset obs", &obs)?;
        crate::check_finite("dataset actions", &actions)?;
        let mut prev = 0usize;
        for (e, &end) in episode_ends.iter().enumerate() {
            if end <= prev {
                return Err(EnvError::InvalidDataset {
                    reason: format!(
                        "episode_ends must be strictly increasing and positive: ends[{e}] = {end} after {prev}"
                    ),
                });
            }
            prev = end;
        }
        if prev != n {
            return Err(EnvError::InvalidDataset {
                reason: format!("the last episode end is {prev} but the dataset has {n} steps"),
            });
        }
        Ok(Self {
            obs_dim,
            action_dim,
            obs,
            actions,
            episode_ends,
            metadata,
        })
    }

    /// `D_o`, the observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// `D_a`, the action dimension.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// `N`, the total number of steps over all episodes.
    pub fn num_steps(&self) -> usize {
        self.obs.len() / self.obs_dim
    }

    /// `E`, the number of episodes.
    pub fn num_episodes(&self) -> usize {
        self.episode_ends.len()
    }

    /// All observations, `[N, D_o]` row-major.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// All actions, `[N, D_a]` row-major; row `i` is the action taken at observation row `i`.
    pub fn actions(&self) -> &[f32] {
        &self.actions
    }

    /// The cumulative episode ends: exclusive, strictly increasing, last `== num_steps()`.
    pub fn episode_ends(&self) -> &[usize] {
        &self.episode_ends
    }

    /// The step rows of episode `e`.
    ///
    /// Errors: `e ≥ num_episodes()` ([`EnvError::IndexOutOfRange`]).
    pub fn episode_range(&self, e: usize) -> Result<Range<usize>> {
        let len = self.num_episodes();
        if e >= len {
            return Err(EnvError::IndexOutOfRange {
                what: "episode",
                index: e,
                len,
            });
        }
        let start = if e == 0 { 0 } else { self.episode_ends[e - 1] };
        Ok(start..self.episode_ends[e])
    }

    /// Episode `e`'s observations `[len, D_o]` and actions `[len, D_a]`.
    ///
    /// Errors: `e ≥ num_episodes()` ([`EnvError::IndexOutOfRange`]).
    pub fn episode(&self, e: usize) -> Result<(&[f32], &[f32])> {
        let r = self.episode_range(e)?;
        Ok((
            &self.obs[r.start * self.obs_dim..r.end * self.obs_dim],
            &self.actions[r.start * self.action_dim..r.end * self.action_dim],
        ))
    }

    /// The free-form metadata (e.g. the generating task's config, the seed).
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// Mutable access to the metadata (the arrays stay immutable, so the invariants hold).
    pub fn metadata_mut(&mut self) -> &mut BTreeMap<String, String> {
        &mut self.metadata
    }

    /// A new dataset of the given episodes, in the given order (repeats allowed, e.g. for a
    /// bootstrap resample); metadata is copied.
    ///
    /// Errors: an episode index out of range ([`EnvError::IndexOutOfRange`]).
    pub fn select_episodes(&self, episodes: &[usize]) -> Result<Self> {
        let mut obs = Vec::new();
        let mut actions = Vec::new();
        let mut ends = Vec::with_capacity(episodes.len());
        for &e in episodes {
            let (o, a) = self.episode(e)?;
            obs.extend_from_slice(o);
            actions.extend_from_slice(a);
            ends.push(ends.last().copied().unwrap_or(0) + a.len() / self.action_dim);
        }
        Ok(Self {
            obs_dim: self.obs_dim,
            action_dim: self.action_dim,
            obs,
            actions,
            episode_ends: ends,
            metadata: self.metadata.clone(),
        })
    }

    /// Writes the dataset as safetensors, atomically: to a temp file in the same directory
    /// (synced), then renamed over `path`.
    ///
    /// Errors: I/O failures ([`EnvError::Io`]), a serialisation failure ([`EnvError::Format`]).
    pub fn save(&self, path: &Path) -> Result<()> {
        let fmt_err = |reason: String| EnvError::Format {
            path: path.to_path_buf(),
            reason,
        };
        let n = self.num_steps();
        let obs_bytes = f32_bytes(&self.obs);
        let act_bytes = f32_bytes(&self.actions);
        let ends_bytes: Vec<u8> = self
            .episode_ends
            .iter()
            .flat_map(|&e| (e as i64).to_le_bytes())
            .collect();
        let views = [
            (
                OBS_KEY,
                TensorView::new(Dtype::F32, vec![n, self.obs_dim], &obs_bytes),
            ),
            (
                ACTION_KEY,
                TensorView::new(Dtype::F32, vec![n, self.action_dim], &act_bytes),
            ),
            (
                ENDS_KEY,
                TensorView::new(Dtype::I64, vec![self.episode_ends.len()], &ends_bytes),
            ),
        ];
        let mut tensors = Vec::with_capacity(views.len());
        for (k, v) in views {
            tensors.push((k, v.map_err(|e| fmt_err(e.to_string()))?));
        }
        let bytes = crate::serialize_safetensors(tensors, &self.metadata)
            .map_err(|e| fmt_err(e.to_string()))?;
        write_atomic(path, &bytes)
    }

    /// Reads a dataset written by [`EpisodeDataset::save`] (or by numpy with the same layout)
    /// and validates it.
    ///
    /// Errors: I/O failures ([`EnvError::Io`]); a missing tensor, wrong dtype or rank,
    /// inconsistent shapes, or contents that [`EpisodeDataset::new`] rejects (a NaN, episode
    /// ends that do not add up), all [`EnvError::Format`] naming the file.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| EnvError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let fmt_err = |reason: String| EnvError::Format {
            path: path.to_path_buf(),
            reason,
        };
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| fmt_err(e.to_string()))?;
        let st = SafeTensors::deserialize(&bytes).map_err(|e| fmt_err(e.to_string()))?;
        let get = |key: &str, dtype: Dtype, rank: usize| -> Result<(Vec<usize>, &[u8])> {
            let t = st
                .tensor(key)
                .map_err(|e| fmt_err(format!("tensor `{key}`: {e}")))?;
            if t.dtype() != dtype {
                return Err(fmt_err(format!(
                    "tensor `{key}` has dtype {}, expected {dtype}",
                    t.dtype()
                )));
            }
            if t.shape().len() != rank {
                return Err(fmt_err(format!(
                    "tensor `{key}` has shape {:?}, expected rank {rank}",
                    t.shape()
                )));
            }
            Ok((t.shape().to_vec(), t.data()))
        };
        let (obs_shape, obs_bytes) = get(OBS_KEY, Dtype::F32, 2)?;
        let (act_shape, act_bytes) = get(ACTION_KEY, Dtype::F32, 2)?;
        let (_, ends_bytes) = get(ENDS_KEY, Dtype::I64, 1)?;
        if obs_shape[0] != act_shape[0] {
            return Err(fmt_err(format!(
                "`obs` has {} rows but `action` has {}",
                obs_shape[0], act_shape[0]
            )));
        }
        let mut ends = Vec::with_capacity(ends_bytes.len() / 8);
        for (i, c) in ends_bytes.chunks_exact(8).enumerate() {
            let v = i64::from_le_bytes(c.try_into().expect("chunks_exact(8) yields 8 bytes"));
            let v = usize::try_from(v)
                .map_err(|_| fmt_err(format!("episode_ends[{i}] = {v} is negative")))?;
            ends.push(v);
        }
        let metadata: BTreeMap<String, String> = header
            .metadata()
            .clone()
            .unwrap_or_default()
            .into_iter()
            .collect();
        // Contents that break the invariants are a bad file, named with its path.
        Self::new(
            obs_shape[1],
            act_shape[1],
            le_f32(obs_bytes),
            le_f32(act_bytes),
            ends,
            metadata,
        )
        .map_err(|e| fmt_err(e.to_string()))
    }
}

/// Little-endian bytes of an `f32` slice.
fn f32_bytes(x: &[f32]) -> Vec<u8> {
    x.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// `f32`s from little-endian bytes (length a multiple of 4, guaranteed by safetensors' checks).
fn le_f32(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("chunks_exact(4) yields 4 bytes")))
        .collect()
}

/// Writes `bytes` to `path` atomically and durably ([`crate::write_atomic`]).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::write_atomic(path, bytes).map_err(|e| EnvError::Io {
        path: e.path,
        source: e.source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::path::PathBuf;

    fn tmpdir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("resdock-env-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn sample() -> EpisodeDataset {
        // Two episodes of 2 and 3 steps; obs_dim 2, action_dim 1.
        let obs = (0..10).map(|i| i as f32 * 0.5).collect();
        let actions = vec![0.1, 0.2, 0.3, 0.4, 0.5];
        let meta = BTreeMap::from([("task".to_string(), "toy".to_string())]);
        EpisodeDataset::new(2, 1, obs, actions, vec![2, 5], meta).unwrap()
    }

    #[test]
    fn new_rejects_bad_ends_lengths_and_nan() {
        let ok = |ends: Vec<usize>| {
            EpisodeDataset::new(1, 1, vec![0.0; 3], vec![0.0; 3], ends, BTreeMap::new())
        };
        assert!(ok(vec![1, 3]).is_ok());
        assert!(
            matches!(ok(vec![2]), Err(EnvError::InvalidDataset { .. })),
            "last end != N"
        );
        assert!(
            matches!(ok(vec![2, 2, 3]), Err(EnvError::InvalidDataset { .. })),
            "empty episode"
        );
        assert!(
            matches!(ok(vec![0, 3]), Err(EnvError::InvalidDataset { .. })),
            "empty first episode"
        );
        assert!(
            matches!(ok(vec![]), Err(EnvError::InvalidDataset { .. })),
            "steps without episodes"
        );
        assert!(matches!(
            EpisodeDataset::new(1, 2, vec![0.0; 3], vec![0.0; 5], vec![3], BTreeMap::new()),
            Err(EnvError::ShapeMismatch {
                expected: 6,
                got: 5,
                ..
            })
        ));
        assert!(matches!(
            EpisodeDataset::new(2, 1, vec![0.0; 3], vec![0.0; 1], vec![1], BTreeMap::new()),
            Err(EnvError::InvalidDataset { .. })
        ));
        assert!(matches!(
            EpisodeDataset::new(
                1,
                1,
                vec![0.0, f32::NAN],
                vec![0.0; 2],
                vec![2],
                BTreeMap::new()
            ),
            Err(EnvError::NonFinite { index: 1, .. })
        ));
        assert!(matches!(
            EpisodeDataset::new(0, 1, vec![], vec![], vec![], BTreeMap::new()),
            Err(EnvError::InvalidDataset { .. })
        ));
    }

    /// Law: episode ranges tile `0..N` in order, and selection concatenates exactly the chosen rows.
    #[test]
    fn ranges_and_selection() {
        let d = sample();
        assert_eq!(d.num_steps(), 5);
        assert_eq!(d.episode_range(0).unwrap(), 0..2);
        assert_eq!(d.episode_range(1).unwrap(), 2..5);
        assert!(matches!(
            d.episode_range(2),
            Err(EnvError::IndexOutOfRange {
                index: 2,
                len: 2,
                ..
            })
        ));
        assert_eq!(d.episode(1).unwrap(), (&d.obs()[4..10], &d.actions()[2..5]));
        assert!(d.episode(2).is_err());
        let s = d.select_episodes(&[1, 0, 1]).unwrap();
        assert_eq!(s.episode_ends(), &[3, 5, 8]);
        assert_eq!(&s.actions()[..3], &d.actions()[2..5]);
        assert_eq!(&s.actions()[3..5], &d.actions()[0..2]);
        assert_eq!(&s.obs()[..6], &d.obs()[4..10]);
        assert_eq!(s.metadata(), d.metadata());
        assert!(matches!(
            d.select_episodes(&[0, 7]),
            Err(EnvError::IndexOutOfRange { index: 7, .. })
        ));
    }

    #[test]
    fn load_reports_missing_file_and_garbage() {
        let dir = tmpdir("garbage");
        let missing = dir.join("nope.safetensors");
        assert!(matches!(
            EpisodeDataset::load(&missing),
            Err(EnvError::Io { .. })
        ));
        let junk = dir.join("junk.safetensors");
        std::fs::write(&junk, b"definitely not safetensors").unwrap();
        assert!(matches!(
            EpisodeDataset::load(&junk),
            Err(EnvError::Format { .. })
        ));
    }

    /// Law: a file whose tensors violate the invariants (NaN, wrong dtype, bad ends) is rejected
    /// on load with a typed error, not accepted.
    #[test]
    fn load_validates_contents() {
        let dir = tmpdir("validate");
        let write = |name: &str, obs: &[f32], ends: &[i64], ends_dtype: Dtype| {
            let ob = f32_bytes(obs);
            let ab = f32_bytes(&vec![0.0; obs.len()]);
            let eb: Vec<u8> = match ends_dtype {
                Dtype::I64 => ends.iter().flat_map(|v| v.to_le_bytes()).collect(),
                _ => ends
                    .iter()
                    .flat_map(|&v| (v as i32).to_le_bytes())
                    .collect(),
            };
            let t = vec![
                (
                    OBS_KEY,
                    TensorView::new(Dtype::F32, vec![obs.len(), 1], &ob).unwrap(),
                ),
                (
                    ACTION_KEY,
                    TensorView::new(Dtype::F32, vec![obs.len(), 1], &ab).unwrap(),
                ),
                (
                    ENDS_KEY,
                    TensorView::new(ends_dtype, vec![ends.len()], &eb).unwrap(),
                ),
            ];
            let p = dir.join(name);
            std::fs::write(&p, safetensors::serialize(t, None).unwrap()).unwrap();
            p
        };
        assert!(EpisodeDataset::load(&write("ok", &[1.0, 2.0], &[2], Dtype::I64)).is_ok());
        assert!(matches!(
            EpisodeDataset::load(&write("nan", &[1.0, f32::NAN], &[2], Dtype::I64)),
            Err(EnvError::Format { reason, .. }) if reason.contains("dataset obs[1] is not finite")
        ));
        assert!(matches!(
            EpisodeDataset::load(&write("ends", &[1.0, 2.0], &[1], Dtype::I64)),
            Err(EnvError::Format { reason, .. }) if reason.contains("last episode end is 1")
        ));
        assert!(matches!(
            EpisodeDataset::load(&write("neg", &[1.0, 2.0], &[-1, 2], Dtype::I64)),
            Err(EnvError::Format { .. })
        ));
        assert!(matches!(
            EpisodeDataset::load(&write("dtype", &[1.0, 2.0], &[2], Dtype::I32)),
            Err(EnvError::Format { .. })
        ));
    }

    #[test]
    fn save_is_atomic_and_leaves_no_temp_file() {
        let dir = tmpdir("atomic");
        let p = dir.join("demo.safetensors");
        sample().save(&p).unwrap();
        sample().save(&p).unwrap(); // overwrite
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("demo.safetensors")]);
        assert!(matches!(
            sample().save(&dir.join("no/such/dir/x")),
            Err(EnvError::Io { .. })
        ));
    }

    proptest! {
        /// Law: save ∘ load is the identity (arrays bit-exact, ends, metadata), for any valid dataset.
        #[test]
        fn save_load_round_trip(
            lens in proptest::collection::vec(1usize..6, 0..5),
            od in 1usize..4, ad in 1usize..3, seed in any::<u32>(),
            key in "[a-z]{1,6}", val in ".{0,12}",
        ) {
            let n: usize = lens.iter().sum();
            let f = |i: usize| ((i as u32).wrapping_mul(2_654_435_761) ^ seed) as f32 * 1e-7 - 100.0;
            let obs: Vec<f32> = (0..n * od).map(f).collect();
            let actions: Vec<f32> = (0..n * ad).map(|i| f(i + 7)).collect();
            let ends: Vec<usize> = lens.iter().scan(0, |s, &l| { *s += l; Some(*s) }).collect();
            let d = EpisodeDataset::new(od, ad, obs, actions, ends, BTreeMap::from([(key, val)])).unwrap();
            let dir = tmpdir("prop");
            let p = dir.join(format!("rt{seed}.safetensors"));
            d.save(&p).unwrap();
            let back = EpisodeDataset::load(&p).unwrap();
            std::fs::remove_file(&p).unwrap();
            prop_assert_eq!(back, d);
        }
    }
}
