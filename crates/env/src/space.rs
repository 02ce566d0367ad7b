//! Box-shaped observation and action spaces.

use rand::Rng;

use crate::{EnvError, Result};

/// A box `[low_i, high_i]` per dimension of a flat `f32` vector.
///
/// Bounds may be infinite (an unbounded observation dimension) but never NaN, and
/// `low_i <= high_i` always holds.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BoxSpace {
    low: Vec<f32>,
    high: Vec<f32>,
}

impl BoxSpace {
    /// Builds a space from per-dimension bounds.
    ///
    /// Errors: lengths differ ([`EnvError::ShapeMismatch`]), a bound is NaN or `low > high`
    /// ([`EnvError::InvalidBounds`]).
    pub fn new(low: Vec<f32>, high: Vec<f32>) -> Result<Self> {
        crate::error::check_len("space upper bounds", low.len(), high.len())?;
        for (dim, (&l, &h)) in low.iter().zip(&high).enumerate() {
            if l.is_nan() || h.is_nan() || l > h {
                return Err(EnvError::InvalidBounds {
                    dim,
                    low: l as f64,
                    high: h as f64,
                });
            }
        }
        Ok(Self { low, high })
    }

    /// The same bounds `[low, high]` in each of `dim` dimensions.
    pub fn uniform(dim: usize, low: f32, high: f32) -> Result<Self> {
        Self::new(vec![low; dim], vec![high; dim])
    }

    /// The number of dimensions.
    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// Per-dimension lower bounds.
    pub fn low(&self) -> &[f32] {
        &self.low
    }

    /// Per-dimension upper bounds.
    pub fn high(&self) -> &[f32] {
        &self.high
    }

    /// Whether `x` has the right length, is finite, and lies inside the box (bounds included).
    pub fn contains(&self, x: &[f32]) -> bool {
        x.len() == self.dim()
            && x.iter()
                .zip(self.low.iter().zip(&self.high))
                .all(|(&v, (&l, &h))| v.is_finite() && v >= l && v <= h)
    }

    /// Checks length and finiteness of `x` (not the bounds), with a typed error.
    pub fn check(&self, what: &'static str, x: &[f32]) -> Result<()> {
        crate::error::check_len(what, self.dim(), x.len())?;
        crate::error::check_finite(what, x)
    }

    /// Draws a point: uniform in bounded dimensions; in a dimension with an infinite bound, a
    /// standard normal shifted to the finite bound (or centred at 0 when both are infinite).
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> Vec<f32> {
        self.low
            .iter()
            .zip(&self.high)
            .map(|(&l, &h)| match (l.is_finite(), h.is_finite()) {
                (true, true) => {
                    if l == h {
                        l
                    } else {
                        rng.random_range(l..=h)
                    }
                }
                (true, false) => l + standard_normal(rng).abs(),
                (false, true) => h - standard_normal(rng).abs(),
                (false, false) => standard_normal(rng),
            })
            .collect()
    }

    /// Clips `x` into the box in place and returns how many elements were changed.
    ///
    /// This is for *valid* data that overshoots a bound (a policy's action); it does not check
    /// finiteness — call [`BoxSpace::check`] first.
    pub fn clip(&self, x: &mut [f32]) -> usize {
        let mut n = 0;
        for (v, (&l, &h)) in x.iter_mut().zip(self.low.iter().zip(&self.high)) {
            let c = v.clamp(l, h);
            if c != *v {
                *v = c;
                n += 1;
            }
        }
        n
    }
}

/// A standard normal sample in f32.
fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f32 {
    crate::normal::standard_normal(rng) as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;

    #[test]
    fn rejects_inverted_and_nan_bounds_and_length_mismatch() {
        assert!(matches!(
            BoxSpace::new(vec![1.0], vec![0.0]),
            Err(EnvError::InvalidBounds { dim: 0, .. })
        ));
        assert!(matches!(
            BoxSpace::new(vec![f32::NAN], vec![0.0]),
            Err(EnvError::InvalidBounds { .. })
        ));
        assert!(matches!(
            BoxSpace::new(vec![0.0; 2], vec![1.0; 3]),
            Err(EnvError::ShapeMismatch {
                expected: 2,
                got: 3,
                ..
            })
        ));
    }

    #[test]
    fn contains_rejects_wrong_length_and_non_finite() {
        let s = BoxSpace::uniform(2, -1.0, 1.0).unwrap();
        assert!(s.contains(&[0.0, 1.0]));
        assert!(!s.contains(&[0.0]));
        assert!(!s.contains(&[0.0, f32::NAN]));
        assert!(!s.contains(&[0.0, 1.5]));
        assert!(matches!(
            s.check("a", &[0.0, f32::INFINITY]),
            Err(EnvError::NonFinite { index: 1, .. })
        ));
    }

    proptest! {
        /// Law: every sample of a space lies in that space (bounded or not).
        #[test]
        fn samples_are_contained(seed in any::<u64>(), lo in -10.0f32..10.0, w in 0.0f32..5.0, unb in any::<bool>()) {
            let hi = if unb { f32::INFINITY } else { lo + w };
            let s = BoxSpace::new(vec![lo, f32::NEG_INFINITY, -1.0], vec![hi, f32::INFINITY, 1.0]).unwrap();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            for _ in 0..16 {
                let x = s.sample(&mut rng);
                prop_assert!(s.contains(&x), "{x:?} not in {s:?}");
            }
        }

        /// Law: clipping is idempotent, lands inside the box, and counts exactly the changed elements.
        #[test]
        fn clip_is_idempotent_and_counted(x in proptest::collection::vec(-3.0f32..3.0, 4)) {
            let s = BoxSpace::uniform(4, -1.0, 1.0).unwrap();
            let mut y = x.clone();
            let n = s.clip(&mut y);
            prop_assert!(s.contains(&y));
            prop_assert_eq!(n, x.iter().filter(|v| v.abs() > 1.0).count());
            let mut z = y.clone();
            prop_assert_eq!(s.clip(&mut z), 0);
            prop_assert_eq!(z, y);
        }
    }
}
