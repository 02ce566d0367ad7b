//! Per-feature statistics of `meta/stats.json`.

use serde_json::{json, Value};

/// The statistics of one feature over all frames, per dimension: what LeRobot's
/// `compute_stats` stores (`min`, `max`, `mean`, `std` — the population standard deviation —,
/// `count`, and the quantiles `q01`, `q10`, `q50`, `q90`, `q99`).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    /// Per-dimension minimum.
    pub min: Vec<f64>,
    /// Per-dimension maximum.
    pub max: Vec<f64>,
    /// Per-dimension mean.
    pub mean: Vec<f64>,
    /// Per-dimension population standard deviation.
    pub std: Vec<f64>,
    /// Number of frames.
    pub count: usize,
    /// Per-dimension quantiles at 1, 10, 50, 90 and 99 % (linear interpolation between order
    /// statistics, numpy's default).
    pub quantiles: [Vec<f64>; 5],
}

/// The quantile levels of [`FeatureStats::quantiles`] and their JSON names.
pub(crate) const QUANTILES: [(f64, &str); 5] = [
    (0.01, "q01"),
    (0.10, "q10"),
    (0.50, "q50"),
    (0.90, "q90"),
    (0.99, "q99"),
];

impl FeatureStats {
    /// The statistics of `rows` (`[count, dim]` row-major, `count ≥ 1`).
    pub fn of(rows: &[f64], dim: usize) -> Self {
        let count = rows.len() / dim;
        let mut min = vec![f64::INFINITY; dim];
        let mut max = vec![f64::NEG_INFINITY; dim];
        let mut mean = vec![0.0; dim];
        let mut std = vec![0.0; dim];
        let mut quantiles: [Vec<f64>; 5] = Default::default();
        let mut col = Vec::with_capacity(count);
        for d in 0..dim {
            col.clear();
            col.extend((0..count).map(|i| rows[i * dim + d]));
            let m = col.iter().sum::<f64>() / count as f64;
            let var = col.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / count as f64;
            col.sort_by(f64::total_cmp);
            min[d] = col[0];
            max[d] = col[count - 1];
            mean[d] = m;
            std[d] = var.sqrt();
            for (q, (level, _)) in quantiles.iter_mut().zip(QUANTILES) {
                let pos = level * (count - 1) as f64;
                let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
                q.push(col[lo] + (col[hi] - col[lo]) * (pos - lo as f64));
            }
        }
        Self {
            min,
            max,
            mean,
            std,
            count,
            quantiles,
        }
    }

    /// The JSON object of `stats.json` for this feature.
    pub(crate) fn to_json(&self) -> Value {
        let mut o = json!({
            "min": self.min,
            "max": self.max,
            "mean": self.mean,
            "std": self.std,
            "count": [self.count],
        });
        for (q, (_, name)) in self.quantiles.iter().zip(QUANTILES) {
            o[name] = json!(q);
        }
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Law: on 1…101 the statistics are the closed-form ones (mean 51, population std
    /// √850, quantiles at 1 % … 99 % are 2, 11, 51, 91, 100).
    #[test]
    fn stats_of_an_arithmetic_sequence_are_closed_form() {
        let rows: Vec<f64> = (1..=101).rev().map(f64::from).collect();
        let s = FeatureStats::of(&rows, 1);
        assert_eq!(
            (s.min[0], s.max[0], s.mean[0], s.count),
            (1.0, 101.0, 51.0, 101)
        );
        assert!((s.std[0] - 850f64.sqrt()).abs() < 1e-12);
        let q: Vec<f64> = s.quantiles.iter().map(|q| q[0]).collect();
        assert_eq!(q, vec![2.0, 11.0, 51.0, 91.0, 100.0]);
    }
}
