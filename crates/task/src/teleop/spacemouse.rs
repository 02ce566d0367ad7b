//! The 3Dconnexion SpaceMouse as the driver sees it: raw axis counts in, a normalised action
//! out.
//!
//! The device reports each of its six axes (x, y, z translation, then rotation about x, y, z)
//! as a signed count, about ±350 at full deflection of the puck (Diffusion Policy's spnav code
//! uses 300 wired / 500 wireless; robosuite divides by 350). The driver maps a reading to the
//! normalised action exactly as robosuite's and LeRobot's SpaceMouse teleoperators do:
//!
//! 1. scale: `x = count / full_scale`, saturated to `[-1, 1]` (robosuite clips the same way:
//!    a puck pressed past its nominal full scale still commands full speed);
//! 2. deadband (LeRobot's `deadzone`, then rescaled so the output stays continuous):
//!    `a = 0` if `|x| < d`, else `a = sign(x)·(|x| − d)/(1 − d)`.
//!
//! The result, multiplied by the task's action scale (10 mm / 0.01 rad per control step at
//! `|a| = 1`), is the pose increment; it is also the label a demonstration records.

use serde::{Deserialize, Serialize};

use crate::action::ACTION_DIM;
use crate::{Result, TaskError};

/// One reading of the six axes, in raw device counts (translation x, y, z; rotation x, y, z,
/// in the world frame the operator's view is registered to).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SpaceMouseReading {
    /// Axis counts, as the device reports them (int16).
    pub counts: [i16; ACTION_DIM],
}

/// The driver's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SpaceMouseConfig {
    /// Counts at full deflection (robosuite: 350). Valid 1–32767.
    pub full_scale: f64,
    /// Deadband on the scaled axis value, in `[0, 1)`. Default 0.05, the value of the Diffusion
    /// Policy forks' SpaceMouse code (LeRobot's teleoperator uses 0.08; the literature range of
    /// the model is 0.05–0.08). The paper's pipeline is a Diffusion Policy one, hence 0.05.
    pub deadband: f64,
}

impl Default for SpaceMouseConfig {
    fn default() -> Self {
        Self {
            full_scale: 350.0,
            deadband: 0.05,
        }
    }
}

impl SpaceMouseConfig {
    /// Checks the ranges stated on the fields.
    pub fn validate(&self) -> Result<()> {
        if !(self.full_scale.is_finite() && (1.0..=32767.0).contains(&self.full_scale)) {
            return Err(TaskError::ConfigRange {
                key: "demos.human.device.full_scale",
                value: self.full_scale.to_string(),
                reason: "must be in 1–32767 counts".into(),
            });
        }
        if !(self.deadband.is_finite() && (0.0..1.0).contains(&self.deadband)) {
            return Err(TaskError::ConfigRange {
                key: "demos.human.device.deadband",
                value: self.deadband.to_string(),
                reason: "must be in [0, 1)".into(),
            });
        }
        Ok(())
    }
}

/// The SpaceMouse driver (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpaceMouse {
    cfg: SpaceMouseConfig,
}

impl SpaceMouse {
    /// A driver with checked parameters.
    pub fn new(cfg: SpaceMouseConfig) -> Result<Self> {
        cfg.validate()?;
        Ok(Self { cfg })
    }

    /// The parameters.
    pub fn config(&self) -> &SpaceMouseConfig {
        &self.cfg
    }

    /// The normalised action of one reading (scale, saturate, deadband with rescaling).
    pub fn to_action(&self, r: &SpaceMouseReading) -> [f32; ACTION_DIM] {
        std::array::from_fn(|k| self.axis(r.counts[k] as f64 / self.cfg.full_scale) as f32)
    }

    /// The deadband on one scaled axis value.
    fn axis(&self, x: f64) -> f64 {
        let x = x.clamp(-1.0, 1.0);
        let d = self.cfg.deadband;
        if x.abs() < d {
            0.0
        } else {
            x.signum() * (x.abs() - d) / (1.0 - d)
        }
    }

    /// The scaled deflection (`count / full_scale`) whose output is `a`, for `|a| ≤ 1`: the
    /// inverse of the deadband map outside the band, `sign(a)·(d + (1 − d)|a|)`; 0 for `a = 0`.
    /// A practised operator pushes the puck this far to get output `a` (see `HumanOperator`).
    pub fn deflection_for(&self, a: f64) -> f64 {
        if a == 0.0 {
            0.0
        } else {
            let d = self.cfg.deadband;
            a.signum() * (d + (1.0 - d) * a.abs().min(1.0))
        }
    }

    /// The reading of a scaled deflection per axis: rounded to whole counts and limited to the
    /// puck's travel (`±full_scale`: the puck cannot be pushed further).
    pub fn reading_of(&self, deflection: &[f64; ACTION_DIM]) -> SpaceMouseReading {
        let fs = self.cfg.full_scale;
        SpaceMouseReading {
            counts: std::array::from_fn(|k| (deflection[k].clamp(-1.0, 1.0) * fs).round() as i16),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Law: counts inside the deadband give exactly zero; just outside, the output is small and
    /// has the count's sign; full scale gives ±1 and beyond it saturates.
    #[test]
    fn the_deadband_zeroes_small_commands() {
        let m = SpaceMouse::new(SpaceMouseConfig {
            full_scale: 350.0,
            deadband: 0.05,
        })
        .unwrap();
        // 0.05 · 350 = 17.5 counts: 17 is inside, 18 outside.
        for c in [-17i16, -5, 0, 1, 17] {
            assert_eq!(
                m.to_action(&SpaceMouseReading { counts: [c; 6] }),
                [0.0; 6],
                "{c} counts"
            );
        }
        let a = m.to_action(&SpaceMouseReading {
            counts: [18, -18, 350, -350, 500, -500],
        });
        let small = (18.0 / 350.0 - 0.05) / 0.95;
        assert!(
            (a[0] as f64 - small).abs() < 1e-6 && (a[1] as f64 + small).abs() < 1e-6,
            "{a:?}"
        );
        assert_eq!(&a[2..], &[1.0, -1.0, 1.0, -1.0]);
    }

    #[test]
    fn bad_parameters_are_refused() {
        assert!(SpaceMouse::new(SpaceMouseConfig {
            deadband: 1.0,
            ..Default::default()
        })
        .is_err());
        assert!(SpaceMouse::new(SpaceMouseConfig {
            deadband: f64::NAN,
            ..Default::default()
        })
        .is_err());
        assert!(SpaceMouse::new(SpaceMouseConfig {
            full_scale: 0.0,
            ..Default::default()
        })
        .is_err());
    }

    proptest! {
        /// Law: `deflection_for` inverts the deadband map (up to the count quantisation), and the
        /// map is odd and monotone.
        #[test]
        fn deflection_inverts_the_driver(a in -1.0f64..1.0, d in 0.0f64..0.2, b in -1.0f64..1.0) {
            let m = SpaceMouse::new(SpaceMouseConfig { full_scale: 350.0, deadband: d }).unwrap();
            let x = m.deflection_for(a);
            prop_assert!((m.axis(x) - a).abs() < 1e-9);
            prop_assert!((m.axis(-x) + m.axis(x)).abs() < 1e-12);
            let (lo, hi) = if a < b { (a, b) } else { (b, a) };
            prop_assert!(m.axis(lo) <= m.axis(hi));
            let r = m.reading_of(&[x; 6]);
            let out = m.to_action(&r)[0] as f64;
            prop_assert!((out - a).abs() <= 1.0 / 350.0 / (1.0 - d) + 1e-6);
        }
    }
}
