//! Spread over training seeds: mean, sample standard deviation and range of a few values, and
//! one stage's Fig. 4 curves from several seeds combined point by point.

use crate::runfiles::curve::CurvePoint;

/// Mean, sample standard deviation (`n − 1` in the denominator; 0 for one value) and range of
/// a few values: one column of the table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    /// How many values.
    pub n: usize,
    /// Their mean.
    pub mean: f64,
    /// Their sample standard deviation.
    pub sd: f64,
    /// The smallest.
    pub min: f64,
    /// The largest.
    pub max: f64,
}

impl Spread {
    /// The spread of `xs`; `None` when it is empty.
    pub fn of(xs: &[f64]) -> Option<Self> {
        if xs.is_empty() {
            return None;
        }
        let n = xs.len();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let sd = if n < 2 {
            0.0
        } else {
            (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        };
        let (min, max) = xs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        Some(Self {
            n,
            mean,
            sd,
            min,
            max,
        })
    }
}

/// How many leading evaluation points every curve has in common (the same `env_steps`, in
/// order): the points at which curves of several training seeds can be compared.
pub(crate) fn common_points(curves: &[Vec<CurvePoint>]) -> usize {
    let n = curves.iter().map(Vec::len).min().unwrap_or(0);
    (0..n)
        .take_while(|&i| {
            curves
                .iter()
                .all(|c| c[i].env_steps == curves[0][i].env_steps)
        })
        .count()
}

/// Combines one stage's curves from several training seeds: at every evaluation point that
/// all of them reached ([`common_points`]), the mean success rate with the min–max over the
/// seeds as its band. One curve is returned unchanged (its Wilson band kept).
pub fn aggregate_seeds(curves: &[Vec<CurvePoint>]) -> Vec<CurvePoint> {
    match curves {
        [] => Vec::new(),
        [one] => one.clone(),
        all => (0..common_points(all))
            .filter_map(|i| {
                let v: Vec<f64> = all.iter().map(|c| c[i].success).collect();
                Spread::of(&v).map(|s| CurvePoint {
                    env_steps: all[0][i].env_steps,
                    success: s.mean,
                    ci: (s.min, s.max),
                })
            })
            .collect(),
    }
}
