//! Action composition, eq. (3): `a_t = clip(a_base_t + α·u_t)`.

use resdock_env::BoxSpace;

use crate::error::{check_finite, check_len, Result};

/// Composes a batch `[n, D_a]`: `out = clip_A(base + α·u)` row by row, and returns the number of
/// clipped elements.
///
/// `u` is the residual (a sample, or the mean for a deterministic policy) *before* the clip;
/// learners keep the log-probability of `u`, not of the clipped action. In the scratch mode
/// pass `base = 0` and `α = 1`. Non-finite inputs are an error (never clipped into range).
pub fn compose(
    base: &[f32],
    u: &[f32],
    alpha: f32,
    space: &BoxSpace,
    out: &mut [f32],
) -> Result<usize> {
    check_len("residual batch", base.len(), u.len())?;
    check_len("composed action buffer", base.len(), out.len())?;
    let d = space.dim();
    check_len(
        "action batch (multiple of action_dim)",
        base.len().div_ceil(d.max(1)) * d,
        base.len(),
    )?;
    check_finite("base action", base)?;
    check_finite("residual action", u)?;
    for ((o, b), r) in out.iter_mut().zip(base).zip(u) {
        *o = b + alpha * r;
    }
    Ok(out.chunks_exact_mut(d).map(|row| space.clip(row)).sum())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Law: the composed action lies in the action space, equals `base + α·u` wherever that is
        /// inside, and the clip count is the number of elements outside.
        #[test]
        fn composition_is_clipped_and_counted(base in proptest::collection::vec(-1.0f32..1.0, 6), u in proptest::collection::vec(-20.0f32..20.0, 6), alpha in 0.01f32..1.0) {
            let space = BoxSpace::uniform(3, -1.0, 1.0).unwrap();
            let mut out = vec![0.0; 6];
            let n = compose(&base, &u, alpha, &space, &mut out).unwrap();
            let raw: Vec<f32> = base.iter().zip(&u).map(|(b, r)| b + alpha * r).collect();
            prop_assert_eq!(n, raw.iter().filter(|v| v.abs() > 1.0).count());
            for (o, r) in out.iter().zip(&raw) {
                prop_assert!(o.abs() <= 1.0);
                if r.abs() <= 1.0 { prop_assert_eq!(o, r); }
            }
        }
    }

    /// Law: a NaN residual is an error, not a clipped action.
    #[test]
    fn nan_is_an_error() {
        let space = BoxSpace::uniform(2, -1.0, 1.0).unwrap();
        let mut out = [0.0; 2];
        assert!(matches!(
            compose(&[0.0; 2], &[f32::NAN, 0.0], 0.1, &space, &mut out),
            Err(crate::ResidualError::NonFinite { .. })
        ));
    }
}
