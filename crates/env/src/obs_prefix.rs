//! A chunk policy that sees only the first components of a wider observation.

use crate::{check_len, ChunkPolicy, ChunkSpec, EnvError, Result};

/// Runs `inner`, a chunk policy of observation width `D_inner`, on histories of a wider
/// observation `D_o ≥ D_inner` whose first `D_inner` components are the ones it learned:
/// each history row is cut to its prefix before `inner` sees it.
///
/// What lets a residual see more than its base: a diffusion policy trained on the paper's
/// 20-D demonstrations keeps running unchanged when the env appends a wrist wrench (26-D),
/// while the composition hands the residual the whole observation. With `D_o = D_inner` the
/// histories pass through unchanged (the same chunks, bit for bit).
#[derive(Debug, Clone)]
pub struct ObsPrefix<P> {
    inner: P,
    obs_dim: usize,
    /// Scratch: `[B, T_o, D_inner]` histories handed to `inner`.
    cut: Vec<f32>,
}

impl<P: ChunkPolicy> ObsPrefix<P> {
    /// `inner` run on observations of width `obs_dim`.
    ///
    /// Errors ([`EnvError::InvalidConfig`]): `obs_dim` narrower than `inner`'s observation.
    pub fn new(inner: P, obs_dim: usize) -> Result<Self> {
        let d = inner.chunk_spec().obs_dim;
        if obs_dim < d {
            return Err(EnvError::InvalidConfig {
                key: "obs_dim",
                reason: format!(
                    "the env's observation ({obs_dim}-D) is narrower than the base policy's \
                     ({d}-D): a base policy can only be given a prefix of what it learned on"
                ),
            });
        }
        Ok(Self {
            inner,
            obs_dim,
            cut: Vec::new(),
        })
    }

    /// The wrapped policy.
    pub fn inner(&self) -> &P {
        &self.inner
    }

    /// The wrapped policy, mutable.
    pub fn inner_mut(&mut self) -> &mut P {
        &mut self.inner
    }

    /// Unwraps the policy.
    pub fn into_inner(self) -> P {
        self.inner
    }
}

impl<P: ChunkPolicy> ObsPrefix<P> {
    /// Cuts the histories to the inner policy's width into `self.cut`; `false` when there is
    /// nothing to cut (the histories pass through).
    fn cut(&mut self, obs_history: &[f32], batch: usize) -> Result<bool> {
        let d = self.inner.chunk_spec().obs_dim;
        if d == self.obs_dim {
            return Ok(false);
        }
        let rows = batch * self.inner.chunk_spec().obs_horizon;
        check_len(
            "observation histories",
            rows * self.obs_dim,
            obs_history.len(),
        )?;
        self.cut.clear();
        for row in obs_history.chunks_exact(self.obs_dim) {
            self.cut.extend_from_slice(&row[..d]);
        }
        Ok(true)
    }
}

impl<P: crate::NoiseSteerable> crate::NoiseSteerable for ObsPrefix<P> {
    fn predict_from_noise(
        &mut self,
        obs_history: &[f32],
        batch: usize,
        noise: &[f32],
        chunk: &mut [f32],
    ) -> Result<()> {
        if !self.cut(obs_history, batch)? {
            return self
                .inner
                .predict_from_noise(obs_history, batch, noise, chunk);
        }
        self.inner
            .predict_from_noise(&self.cut, batch, noise, chunk)
    }
}

impl<P: ChunkPolicy> ChunkPolicy for ObsPrefix<P> {
    fn chunk_spec(&self) -> ChunkSpec {
        ChunkSpec {
            obs_dim: self.obs_dim,
            ..self.inner.chunk_spec()
        }
    }

    fn predict_chunk(
        &mut self,
        obs_history: &[f32],
        batch: usize,
        chunk: &mut [f32],
    ) -> Result<()> {
        if !self.cut(obs_history, batch)? {
            return self.inner.predict_chunk(obs_history, batch, chunk);
        }
        self.inner.predict_chunk(&self.cut, batch, chunk)
    }

    fn rng_state(&self) -> Option<Vec<u8>> {
        self.inner.rng_state()
    }

    fn set_rng_state(&mut self, state: &[u8]) -> Result<()> {
        self.inner.set_rng_state(state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A chunk policy whose chunk is a fixed mix of every history entry it is given (so any
    /// component it should not see, or a shifted row, changes its output).
    struct Mix(ChunkSpec);

    impl ChunkPolicy for Mix {
        fn chunk_spec(&self) -> ChunkSpec {
            self.0
        }
        fn predict_chunk(&mut self, h: &[f32], batch: usize, chunk: &mut [f32]) -> Result<()> {
            let s = self.0;
            check_len("h", batch * s.obs_horizon * s.obs_dim, h.len())?;
            let per = s.action_horizon * s.action_dim;
            for (b, out) in chunk.chunks_exact_mut(per).enumerate() {
                let hist = &h[b * s.obs_horizon * s.obs_dim..(b + 1) * s.obs_horizon * s.obs_dim];
                for (k, o) in out.iter_mut().enumerate() {
                    *o = hist
                        .iter()
                        .enumerate()
                        .map(|(i, v)| v * (((i * 31 + k * 7) % 11) as f32 - 5.0))
                        .sum();
                }
            }
            Ok(())
        }
    }

    fn spec(d: usize) -> ChunkSpec {
        ChunkSpec {
            obs_horizon: 2,
            action_horizon: 3,
            obs_dim: d,
            action_dim: 2,
        }
    }

    proptest! {
        /// Law: on a wide history the wrapped policy gives exactly the chunk the bare policy
        /// gives on the history's prefix, whatever the extra components hold; with no extra
        /// width it is the bare policy.
        #[test]
        fn the_inner_policy_sees_the_prefix_only(d in 1usize..5, extra in 0usize..7, batch in 1usize..4, seed in any::<u32>()) {
            let wide = d + extra;
            let hist: Vec<f32> = (0..batch * 2 * wide)
                .map(|i| ((i as u32).wrapping_mul(2654435761).wrapping_add(seed) % 1000) as f32 / 100.0)
                .collect();
            let prefix: Vec<f32> = hist.chunks_exact(wide).flat_map(|r| r[..d].to_vec()).collect();
            let mut bare = Mix(spec(d));
            let mut want = vec![0.0; batch * 6];
            bare.predict_chunk(&prefix, batch, &mut want).unwrap();
            let mut p = ObsPrefix::new(Mix(spec(d)), wide).unwrap();
            prop_assert_eq!(p.chunk_spec(), ChunkSpec { obs_dim: wide, ..spec(d) });
            let mut got = vec![0.0; batch * 6];
            p.predict_chunk(&hist, batch, &mut got).unwrap();
            prop_assert_eq!(&got, &want);
            // Changing what only the extra components hold changes nothing.
            let mut other = hist.clone();
            for row in other.chunks_exact_mut(wide) {
                row[d..].iter_mut().for_each(|v| *v = -*v - 3.0);
            }
            p.predict_chunk(&other, batch, &mut got).unwrap();
            prop_assert_eq!(&got, &want);
        }
    }

    /// A narrower env than the base policy, or a history of the wrong length, is an error.
    #[test]
    fn narrower_or_short_is_an_error() {
        assert!(matches!(
            ObsPrefix::new(Mix(spec(4)), 3),
            Err(EnvError::InvalidConfig { key: "obs_dim", .. })
        ));
        let mut p = ObsPrefix::new(Mix(spec(2)), 5).unwrap();
        let mut chunk = vec![0.0; 6];
        assert!(p.predict_chunk(&[0.0; 8], 1, &mut chunk).is_err());
    }
}
