//! The Gaussian of the workspace: one standard-normal sampler (Box–Muller, keeping the crates
//! free of `rand_distr`) and the constant of every Gaussian log-density.

use rand::Rng;

/// ln(2π): a `D`-dimensional diagonal Gaussian's log-density is
/// `−½ Σ ((x−μ)/σ)² − Σ ln σ − ½ D ln(2π)`, its entropy `Σ ln σ + ½ D (1 + ln(2π))`.
pub const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// One standard normal draw by Box–Muller's cosine branch, from two uniforms drawn in order
/// (`u1` in (0, 1), then `u2` in [0, 1)): a seeded generator gives the same sequence on every
/// platform.
pub fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn ln_2pi_is_ln_of_2pi() {
        assert_eq!(LN_2PI, (2.0 * std::f64::consts::PI).ln());
        // Half of it is exact in binary: the constant halves to the nearest f64 of ln(2π)/2.
        assert_eq!(0.5 * LN_2PI, 0.918_938_533_204_672_7);
    }

    /// The sample's first four moments are the standard normal's (0, 1, 0, 3) within their
    /// standard errors at n = 200k (×5): a wrong branch, scale or uniform would break one.
    #[test]
    fn draws_have_standard_normal_moments() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng)).collect();
        let m = |k: i32| xs.iter().map(|x| x.powi(k)).sum::<f64>() / n as f64;
        let se = |var: f64| 5.0 * (var / n as f64).sqrt();
        assert!(m(1).abs() < se(1.0), "mean {}", m(1));
        assert!((m(2) - 1.0).abs() < se(2.0), "second moment {}", m(2));
        assert!(m(3).abs() < se(15.0), "third moment {}", m(3));
        assert!((m(4) - 3.0).abs() < se(96.0), "fourth moment {}", m(4));
    }
}
