//! Randomised initial configurations (paper §3.2: "the initial assembly configuration is
//! randomised to improve generalisation").

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::RandomizationConfig;

/// One sampled initial configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitialState {
    /// The start tool pose relative to the **nominal** goal tool pose (goal frame). The start is
    /// drawn around the nominal goal, so a base offset is visible only in the observed target
    /// pose and a policy must read it to succeed.
    pub start_in_goal: Isometry3<f64>,
    /// The fixed base's offset from its nominal pose (applied in the base's own frame).
    pub base_offset: Isometry3<f64>,
}

/// Draws initial configurations. Small so that ablations can swap it.
pub trait InitialStateSampler: Send {
    /// Draws one initial configuration from `rng`.
    fn sample(&self, rng: &mut ChaCha8Rng) -> InitialState;
}

/// The default sampler: uniform ranges of [`RandomizationConfig`] around a pre-docking pose that
/// sits back along the insertion axis.
#[derive(Debug, Clone, PartialEq)]
pub struct UniformPreDocking {
    cfg: RandomizationConfig,
    axis: Unit<Vector3<f64>>,
    cross: [Unit<Vector3<f64>>; 2],
}

impl UniformPreDocking {
    /// A sampler for ranges `cfg` and the insertion direction `insertion_axis` (in the goal
    /// frame: the direction the tool moves to insert).
    pub fn new(cfg: RandomizationConfig, insertion_axis: Unit<Vector3<f64>>) -> Self {
        let helper = if insertion_axis.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let u = Unit::new_normalize(insertion_axis.cross(&helper));
        let v = Unit::new_normalize(insertion_axis.cross(&u));
        Self {
            cfg,
            axis: insertion_axis,
            cross: [u, v],
        }
    }
}

fn sym(rng: &mut ChaCha8Rng, half: f64) -> f64 {
    if half > 0.0 {
        rng.random_range(-half..=half)
    } else {
        0.0
    }
}

fn small_rotation(rng: &mut ChaCha8Rng, half_deg: f64) -> UnitQuaternion<f64> {
    let h = half_deg.to_radians();
    UnitQuaternion::from_euler_angles(sym(rng, h), sym(rng, h), sym(rng, h))
}

impl InitialStateSampler for UniformPreDocking {
    fn sample(&self, rng: &mut ChaCha8Rng) -> InitialState {
        let c = &self.cfg;
        let back = if c.back_max_m > c.back_min_m {
            rng.random_range(c.back_min_m..=c.back_max_m)
        } else {
            c.back_min_m
        };
        let p = -self.axis.into_inner() * back
            + self.cross[0].into_inner() * sym(rng, c.lateral_m)
            + self.cross[1].into_inner() * sym(rng, c.lateral_m);
        let start_in_goal =
            Isometry3::from_parts(Translation3::from(p), small_rotation(rng, c.rotation_deg));
        let b = Vector3::new(
            sym(rng, c.base_offset_m),
            sym(rng, c.base_offset_m),
            sym(rng, c.base_offset_m),
        );
        let base_offset = Isometry3::from_parts(
            Translation3::from(b),
            small_rotation(rng, c.base_rotation_deg),
        );
        InitialState {
            start_in_goal,
            base_offset,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;

    fn cfg() -> RandomizationConfig {
        crate::DockingConfig::default().randomization
    }

    proptest! {
        /// Law: every sample lies inside the configured ranges (back distance along the axis,
        /// lateral offsets across it, rotation angles, base offsets).
        #[test]
        fn samples_respect_the_ranges(seed in any::<u64>(), ax in 0usize..3) {
            let axis = Unit::new_normalize(Vector3::ith(ax, 1.0));
            let s = UniformPreDocking::new(cfg(), axis);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let c = cfg();
            let x = s.sample(&mut rng);
            let p = x.start_in_goal.translation.vector;
            let back = -p.dot(&axis);
            prop_assert!(back >= c.back_min_m - 1e-12 && back <= c.back_max_m + 1e-12);
            let lateral = p + axis.into_inner() * back;
            prop_assert!(lateral.amax() <= c.lateral_m * 2f64.sqrt() + 1e-12);
            // Euler angles each within ±r ⇒ total angle within √3·r.
            prop_assert!(x.start_in_goal.rotation.angle() <= 3f64.sqrt() * c.rotation_deg.to_radians() + 1e-9);
            prop_assert!(x.base_offset.translation.vector.amax() <= c.base_offset_m + 1e-12);
            prop_assert!(x.base_offset.rotation.angle() <= 3f64.sqrt() * c.base_rotation_deg.to_radians() + 1e-9);
        }
    }

    /// Law: the same seed gives the same sample.
    #[test]
    fn sampling_is_seeded() {
        let s = UniformPreDocking::new(cfg(), Vector3::z_axis());
        let a = s.sample(&mut ChaCha8Rng::seed_from_u64(5));
        let b = s.sample(&mut ChaCha8Rng::seed_from_u64(5));
        assert_eq!(a, b);
    }
}
