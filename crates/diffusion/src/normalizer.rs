//! Per-dimension min-max normalisation to `[-1, 1]`, fitted on the demonstrations.
//!
//! `x̃ = (x − c)·s` with centre `c = (min + max)/2` and scale `s = 2/(max − min)`, so `min ↦ −1`
//! and `max ↦ 1`. A dimension whose range is below [`MinMaxNormalizer::RANGE_EPS`] (a constant
//! dimension, e.g. a fixed target pose) gets `s = 1`: it is only centred, never blown up.

use serde::{Deserialize, Serialize};

use crate::error::{check_finite, DiffusionError, Result};

/// Min-max statistics of one group of dimensions (observations or actions). Immutable once fitted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MinMaxNormalizer {
    min: Vec<f32>,
    max: Vec<f32>,
}

impl MinMaxNormalizer {
    /// Ranges below this are treated as constant dimensions.
    pub const RANGE_EPS: f32 = 1e-4;

    /// Fits the statistics on `data` `[N, dim]` (row-major, `N ≥ 1`, all finite).
    pub fn fit(data: &[f32], dim: usize) -> Result<Self> {
        if dim == 0 || data.is_empty() || !data.len().is_multiple_of(dim) {
            return Err(DiffusionError::InvalidDataset {
                reason: format!(
                    "cannot fit a normaliser on {} values of dimension {dim}",
                    data.len()
                ),
            });
        }
        check_finite("normaliser data", data)?;
        let mut min = vec![f32::INFINITY; dim];
        let mut max = vec![f32::NEG_INFINITY; dim];
        for row in data.chunks_exact(dim) {
            for (i, &v) in row.iter().enumerate() {
                min[i] = min[i].min(v);
                max[i] = max[i].max(v);
            }
        }
        Ok(Self { min, max })
    }

    /// Builds a normaliser from stored statistics (checked: same length, finite, `min ≤ max`).
    pub fn from_min_max(min: Vec<f32>, max: Vec<f32>) -> Result<Self> {
        if min.len() != max.len() || min.is_empty() {
            return Err(DiffusionError::ShapeMismatch {
                what: "normaliser max",
                expected: vec![min.len()],
                got: vec![max.len()],
            });
        }
        check_finite("normaliser min", &min)?;
        check_finite("normaliser max", &max)?;
        if let Some(i) = (0..min.len()).find(|&i| min[i] > max[i]) {
            return Err(DiffusionError::InvalidConfig {
                key: "normaliser",
                reason: format!("min[{i}] = {} > max[{i}] = {}", min[i], max[i]),
            });
        }
        Ok(Self { min, max })
    }

    /// The dimension.
    pub fn dim(&self) -> usize {
        self.min.len()
    }

    /// Per-dimension minimum seen in the fit.
    pub fn min(&self) -> &[f32] {
        &self.min
    }

    /// Per-dimension maximum seen in the fit.
    pub fn max(&self) -> &[f32] {
        &self.max
    }

    /// Centre and scale in f64 (a narrow range far from 0 would lose digits in f32).
    fn centre_scale(&self, i: usize) -> (f64, f64) {
        let (lo, hi) = (self.min[i] as f64, self.max[i] as f64);
        let r = hi - lo;
        (
            0.5 * (hi + lo),
            if r < Self::RANGE_EPS as f64 {
                1.0
            } else {
                2.0 / r
            },
        )
    }

    /// Normalises `x` `[N, dim]` in place.
    pub fn normalize(&self, x: &mut [f32]) -> Result<()> {
        self.map_rows(x, "normalise input", |v, c, s| (v - c) * s)
    }

    /// Inverts [`normalize`](Self::normalize) in place.
    pub fn denormalize(&self, x: &mut [f32]) -> Result<()> {
        self.map_rows(x, "denormalise input", |v, c, s| v / s + c)
    }

    /// `x[n, i] ← f(x[n, i], centre_i, scale_i)` in f64 over the rows of `x` `[N, dim]`.
    fn map_rows(
        &self,
        x: &mut [f32],
        what: &'static str,
        f: impl Fn(f64, f64, f64) -> f64,
    ) -> Result<()> {
        let d = self.dim();
        if !x.len().is_multiple_of(d) {
            return Err(DiffusionError::ShapeMismatch {
                what,
                expected: vec![usize::MAX, d],
                got: vec![x.len()],
            });
        }
        for row in x.chunks_exact_mut(d) {
            for (i, v) in row.iter_mut().enumerate() {
                let (c, s) = self.centre_scale(i);
                *v = f(*v as f64, c, s) as f32;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Fitted data land in [-1, 1] (min ↦ −1, max ↦ 1 on non-constant dims) and
        /// denormalise(normalise(x)) = x.
        #[test]
        fn maps_into_unit_box_and_round_trips(
            rows in proptest::collection::vec(proptest::collection::vec(-50.0f32..50.0, 3), 1..20),
        ) {
            let data: Vec<f32> = rows.concat();
            let n = MinMaxNormalizer::fit(&data, 3).unwrap();
            let mut x = data.clone();
            n.normalize(&mut x).unwrap();
            prop_assert!(x.iter().all(|v| (-1.0 - 1e-5..=1.0 + 1e-5).contains(v)));
            for i in 0..3 {
                if n.max()[i] - n.min()[i] >= MinMaxNormalizer::RANGE_EPS {
                    let col: Vec<f32> = x.iter().skip(i).step_by(3).copied().collect();
                    let lo = col.iter().cloned().fold(f32::INFINITY, f32::min);
                    let hi = col.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
                    prop_assert!((lo + 1.0).abs() < 1e-4 && (hi - 1.0).abs() < 1e-4);
                }
            }
            n.denormalize(&mut x).unwrap();
            for (a, b) in x.iter().zip(&data) {
                prop_assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()));
            }
        }
    }

    /// A constant dimension is centred with unit scale, not divided by ~0.
    #[test]
    fn constant_dim_is_centred() {
        let n = MinMaxNormalizer::fit(&[2.0, 1.0, 2.0, 3.0], 2).unwrap();
        let mut x = vec![2.5, 3.0];
        n.normalize(&mut x).unwrap();
        assert!((x[0] - 0.5).abs() < 1e-6 && (x[1] - 1.0).abs() < 1e-6);
    }

    /// Bad input is a typed error.
    #[test]
    fn bad_input_errors() {
        assert!(MinMaxNormalizer::fit(&[], 2).is_err());
        assert!(MinMaxNormalizer::fit(&[1.0, f32::NAN], 2).is_err());
        assert!(MinMaxNormalizer::from_min_max(vec![1.0], vec![0.0]).is_err());
        let n = MinMaxNormalizer::fit(&[0.0, 1.0], 2).unwrap();
        assert!(n.normalize(&mut [0.0; 3]).is_err());
    }
}
