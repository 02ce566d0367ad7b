//! Observation normalisation: fixed statistics or a running mean/variance.

use serde::{Deserialize, Serialize};

use crate::error::{check_finite, check_len, invalid, Result};

/// Observation normalisation `ô = (o − mean) / sqrt(var + eps)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObsNormConfig {
    /// No normalisation (`ô = o`).
    None,
    /// Fixed statistics, e.g. computed from the demonstrations.
    Fixed {
        /// Per-dimension mean, `[D_o]`.
        mean: Vec<f32>,
        /// Per-dimension standard deviation, `[D_o]`, each `> 0`.
        std: Vec<f32>,
    },
    /// Running mean/variance over every observation seen in training rollouts; frozen during
    /// evaluation and saved in the checkpoint.
    Running,
}

/// `ô = (o − mean) / sqrt(var + 1e-8)` per dimension.
///
/// In `Running` mode the statistics are updated from training batches with Chan et al.'s
/// parallel mean/variance formula (in `f64`, as gym's `RunningMeanStd`, starting from
/// `mean = 0, var = 1, count = 1e-4`); [`ObsNormalizer::update`] is only called on training
/// rollouts, so evaluation sees frozen statistics. Saved in the checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct ObsNormalizer {
    running: bool,
    mean: Vec<f64>,
    var: Vec<f64>,
    count: f64,
}

const EPS: f64 = 1e-8;

impl ObsNormalizer {
    /// Builds the normaliser for `obs_dim`-dimensional observations.
    pub fn new(cfg: &ObsNormConfig, obs_dim: usize) -> Result<Self> {
        match cfg {
            ObsNormConfig::None => Ok(Self {
                running: false,
                mean: vec![0.0; obs_dim],
                var: vec![1.0 - EPS; obs_dim],
                count: 0.0,
            }),
            ObsNormConfig::Running => Ok(Self {
                running: true,
                mean: vec![0.0; obs_dim],
                var: vec![1.0; obs_dim],
                count: 1e-4,
            }),
            ObsNormConfig::Fixed { mean, std } => {
                if mean.len() != obs_dim || std.len() != obs_dim {
                    return Err(invalid(
                        "obs_norm",
                        format!(
                            "fixed statistics have {} dims, observations {obs_dim}",
                            mean.len()
                        ),
                    ));
                }
                Ok(Self {
                    running: false,
                    mean: mean.iter().map(|&m| m as f64).collect(),
                    var: std.iter().map(|&s| (s as f64).powi(2) - EPS).collect(),
                    count: 0.0,
                })
            }
        }
    }

    /// The observation dimension.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Whether the statistics are updated from training data.
    pub fn is_running(&self) -> bool {
        self.running
    }

    /// Per-dimension mean.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// Per-dimension variance (without the `1e-8` guard).
    pub fn var(&self) -> &[f64] {
        &self.var
    }

    /// The number of observations the running statistics are based on.
    pub fn count(&self) -> f64 {
        self.count
    }

    /// Merges a batch `[n, D_o]` into the running statistics (no-op unless `Running`).
    pub fn update(&mut self, obs: &[f32]) -> Result<()> {
        if !self.running || obs.is_empty() {
            return Ok(());
        }
        let d = self.dim();
        check_len(
            "normaliser batch (multiple of obs_dim)",
            obs.len().div_ceil(d) * d,
            obs.len(),
        )?;
        check_finite("observation batch", obs)?;
        let n = (obs.len() / d) as f64;
        for j in 0..d {
            let col = obs.iter().skip(j).step_by(d).map(|&v| v as f64);
            let bm = col.clone().sum::<f64>() / n;
            let bv = col.map(|v| (v - bm).powi(2)).sum::<f64>() / n;
            let tot = self.count + n;
            let delta = bm - self.mean[j];
            let m2 = self.var[j] * self.count + bv * n + delta * delta * self.count * n / tot;
            self.mean[j] += delta * n / tot;
            self.var[j] = m2 / tot;
        }
        self.count += n;
        Ok(())
    }

    /// Normalises a batch `[n, D_o]` into `out` (same length).
    pub fn normalize(&self, obs: &[f32], out: &mut [f32]) -> Result<()> {
        check_len("normalised observation buffer", obs.len(), out.len())?;
        let d = self.dim();
        check_len(
            "observation batch (multiple of obs_dim)",
            obs.len().div_ceil(d) * d,
            obs.len(),
        )?;
        for (row_in, row_out) in obs.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            for j in 0..d {
                row_out[j] =
                    ((row_in[j] as f64 - self.mean[j]) / (self.var[j] + EPS).sqrt()) as f32;
            }
        }
        Ok(())
    }

    /// Restores saved statistics (from a checkpoint).
    pub fn set_stats(&mut self, mean: Vec<f64>, var: Vec<f64>, count: f64) -> Result<()> {
        check_len("normaliser mean", self.dim(), mean.len())?;
        check_len("normaliser var", self.dim(), var.len())?;
        // (A fixed normaliser stores `std² − EPS`, so a variance down to −EPS is valid.)
        if let Some(i) = var.iter().position(|&v| v < -EPS) {
            return Err(invalid(
                "obs_norm",
                format!(
                    "obs_norm.var[{i}] = {} is negative (a variance is ≥ 0)",
                    var[i]
                ),
            ));
        }
        if !(count.is_finite() && count >= 0.0) {
            return Err(invalid(
                "obs_norm",
                format!("obs_norm.count = {count} must be finite and ≥ 0"),
            ));
        }
        if mean.iter().chain(&var).any(|v| !v.is_finite()) {
            return Err(invalid("obs_norm", "the statistics are not finite"));
        }
        self.mean = mean;
        self.var = var;
        self.count = count;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Law: merging two batches one after the other gives the same statistics as merging
        /// their concatenation at once (Chan's formula is exact), and with many samples the
        /// statistics approach the batch mean and (population) variance.
        #[test]
        fn running_stats_are_associative_and_consistent(data in proptest::collection::vec(-50.0f32..50.0, 6..60), split in 1usize..10) {
            let d = 3;
            let n = data.len() / d * d;
            let data = &data[..n];
            let mut two = ObsNormalizer::new(&ObsNormConfig::Running, d).unwrap();
            let k = (split * d).min(n);
            two.update(&data[..k]).unwrap();
            two.update(&data[k..]).unwrap();
            let mut one = ObsNormalizer::new(&ObsNormConfig::Running, d).unwrap();
            one.update(data).unwrap();
            // Repeating the data 1000 times: the statistics are those of the data merged with
            // the prior (mean 0, var 1, count c0 = 1e-4), in closed form; for data far from 0
            // the prior's share (≈ c0·m²/N) is not negligible, so it is computed, not ignored.
            let mut many = ObsNormalizer::new(&ObsNormConfig::Running, d).unwrap();
            for _ in 0..1000 { many.update(data).unwrap(); }
            let rows = (n / d) as f64;
            let (c0, big_n) = (1e-4, 1000.0 * rows);
            for j in 0..d {
                prop_assert!((two.mean()[j] - one.mean()[j]).abs() < 1e-9 * (1.0 + one.mean()[j].abs()));
                prop_assert!((two.var()[j] - one.var()[j]).abs() < 1e-9 * (1.0 + one.var()[j]));
                let col: Vec<f64> = data.iter().skip(j).step_by(d).map(|&v| v as f64).collect();
                let m = col.iter().sum::<f64>() / rows;
                let v = col.iter().map(|x| (x - m).powi(2)).sum::<f64>() / rows;
                let tot = c0 + big_n;
                let want_m = big_n * m / tot;
                let want_v = (c0 + big_n * v + m * m * c0 * big_n / tot) / tot;
                prop_assert!((many.mean()[j] - want_m).abs() < 1e-7 * (1.0 + m.abs()), "mean {} vs {want_m}", many.mean()[j]);
                prop_assert!((many.var()[j] - want_v).abs() < 1e-7 * (1.0 + v), "var {} vs {want_v}", many.var()[j]);
            }
        }
    }

    /// Law: fixed statistics map `mean ↦ 0` and `mean + std ↦ 1`; `None` is the identity.
    #[test]
    fn fixed_and_identity() {
        let n = ObsNormalizer::new(
            &ObsNormConfig::Fixed {
                mean: vec![1.0, -2.0],
                std: vec![2.0, 0.5],
            },
            2,
        )
        .unwrap();
        let mut out = [0.0; 4];
        n.normalize(&[1.0, -2.0, 3.0, -1.5], &mut out).unwrap();
        for (o, want) in out.iter().zip([0.0, 0.0, 1.0, 1.0]) {
            assert!((o - want).abs() < 1e-5, "{out:?}");
        }
        let id = ObsNormalizer::new(&ObsNormConfig::None, 2).unwrap();
        id.normalize(&[3.5, -7.0], &mut out[..2]).unwrap();
        assert!((out[0] - 3.5).abs() < 1e-6 && (out[1] + 7.0).abs() < 1e-6);
        assert!(ObsNormalizer::new(
            &ObsNormConfig::Fixed {
                mean: vec![0.0],
                std: vec![1.0]
            },
            2
        )
        .is_err());
        let mut r = ObsNormalizer::new(&ObsNormConfig::Running, 2).unwrap();
        assert!(matches!(
            r.update(&[0.0, f32::NAN]),
            Err(crate::ResidualError::NonFinite { index: 1, .. })
        ));
    }
}
