//! Compliant docking: an admittance layer between the policy's commanded pose and the IK
//! target, so the target yields to the measured contact wrench as an industrial controller's
//! force/torque option does (`[control] compliance = "admittance"`).
//!
//! Per control step, with `w` the external wrench the wrist sensor measures at the end of the
//! previous step, compensated for the payload's static weight as a controller does from its
//! load data (`w = w_sensor − [m·g, (c − p) × m·g]`), expressed in the tool frame, and per
//! tool-frame axis `k` a stiffness `K_k` and a damping `D_k`, the offset `x` follows the
//! first-order admittance `D ẋ + K x = w`, integrated implicitly (stable for every gain):
//!
//! ```text
//! x_k ← (D_k·x_k + Δt·w_k) / (D_k + Δt·K_k)
//! ```
//!
//! and the IK tracks the command moved by `x` (translation and rotation vector, tool frame).
//! The command itself is not moved: when the contact ends the offset decays back to zero with
//! the time constant `D/K`. A rigid group (`translation = false` or `rotation = false`: the
//! limit of infinite stiffness) never moves (`x = 0` exactly), so both rigid is the same
//! controller as `"none"`, bit for bit.

use nalgebra::{Isometry3, Point3, Vector3, Vector6};
use resdock_physics::{SceneConfig, SceneState};
use serde::{Deserialize, Serialize};

use crate::{Result, TaskError};

/// Which controller sits between the command and the IK target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Compliance {
    /// Position control: the IK tracks the command (the paper's set-up). Default.
    #[default]
    None,
    /// The admittance layer of [`AdmittanceConfig`].
    Admittance,
}

/// The admittance's gains per tool-frame axis (`[control.admittance]`).
///
/// No source gives gains for this arm and payload; the defaults are a controller design, stated
/// with the measurement that decided them (`cargo run --release -p resdock-task --example
/// admittance_sweep`: the scripted expert on 20 seeds per stiffness, RESULTS "Force"). The
/// translational stiffness, 1e6 N/m, is the softest of the sweep (1e5, 3e5, 1e6, 2e6) at which
/// the expert docks on every seed: the push left through the 3 mm command-drift bound, `K·drift`,
/// must still slide the pins down their bores (1e5 stalls the insertion, 3e5 docks 19 of 20 and
/// 50 % slower); the seated arm's own stiffness is ≈ 3e6 N/m (8–9 kN on the pads at the bound).
/// The damping gives a time constant `D/K` of one control step (0.1 s). Rotations stay stiff
/// (`rotation = false`): a rotational yield under the seating torque would tilt the segment
/// beyond ε_q.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdmittanceConfig {
    /// Whether the translation yields (false: rigid, the limit of infinite stiffness).
    pub translation: bool,
    /// Whether the rotation yields (false: rigid).
    pub rotation: bool,
    /// Translational stiffness along the tool's x, y, z (N/m).
    pub stiffness_n_per_m: [f64; 3],
    /// Translational damping (N·s/m).
    pub damping_ns_per_m: [f64; 3],
    /// Rotational stiffness about the tool's x, y, z (N·m/rad).
    pub stiffness_nm_per_rad: [f64; 3],
    /// Rotational damping (N·m·s/rad).
    pub damping_nms_per_rad: [f64; 3],
}

impl Default for AdmittanceConfig {
    fn default() -> Self {
        Self {
            translation: true,
            rotation: false,
            stiffness_n_per_m: [1.0e6; 3],
            damping_ns_per_m: [1.0e5; 3],
            stiffness_nm_per_rad: [1.0e5; 3],
            damping_nms_per_rad: [1.0e4; 3],
        }
    }
}

impl AdmittanceConfig {
    /// Checks the gains: every stiffness and damping finite and > 0 (a rigid group is
    /// `translation` / `rotation = false`, not an infinite gain).
    pub fn validate(&self) -> Result<()> {
        let check = |key: &'static str, v: &[f64; 3]| -> Result<()> {
            for &x in v {
                if !(x.is_finite() && x > 0.0) {
                    return Err(TaskError::ConfigRange {
                        key,
                        value: x.to_string(),
                        reason: "must be finite and > 0 (a rigid group is translation / rotation = false)".into(),
                    });
                }
            }
            Ok(())
        };
        check(
            "control.admittance.stiffness_n_per_m",
            &self.stiffness_n_per_m,
        )?;
        check(
            "control.admittance.damping_ns_per_m",
            &self.damping_ns_per_m,
        )?;
        check(
            "control.admittance.stiffness_nm_per_rad",
            &self.stiffness_nm_per_rad,
        )?;
        check(
            "control.admittance.damping_nms_per_rad",
            &self.damping_nms_per_rad,
        )
    }
}

/// The external wrench a controller takes from the wrist sensor: the reading minus the payload's
/// static weight and its lever-arm torque (from the load data: mass, centre of mass), in the tool
/// frame about tool0 `[F; τ]` (N, N·m). The segment's inertial loads stay in it, as they do in a
/// real controller's estimate.
pub fn external_wrench_tool(s: &SceneState, scene: &SceneConfig) -> [f64; 6] {
    let weight = Vector3::new(0.0, 0.0, -scene.gravity * scene.segment_mass);
    let com = s.segment_pose * Point3::from(resdock_physics::segment_com_in_s(scene));
    let lever = com - Point3::from(s.ee_pose.translation.vector);
    let r = s.ee_pose.rotation.inverse();
    let f = r * (s.wrist_wrench.force - weight);
    let t = r * (s.wrist_wrench.torque - lever.cross(&weight));
    [f.x, f.y, f.z, t.x, t.y, t.z]
}

/// The admittance's state: the tool-frame offset `[x_p; x_r]` (m, rad).
#[derive(Debug, Clone, PartialEq)]
pub struct Admittance {
    cfg: AdmittanceConfig,
    offset: Vector6<f64>,
}

impl Admittance {
    /// At rest (zero offset).
    pub fn new(cfg: AdmittanceConfig) -> Self {
        Self {
            cfg,
            offset: Vector6::zeros(),
        }
    }

    /// Back to zero offset (call on reset).
    pub fn reset(&mut self) {
        self.offset = Vector6::zeros();
    }

    /// The current offset `[x_p; x_r]` in the tool frame.
    pub fn offset(&self) -> &Vector6<f64> {
        &self.offset
    }

    /// One control step of `dt` seconds under the external wrench `[F; τ]` in the tool frame
    /// (N, N·m), the implicit update of the module docs.
    pub fn update(&mut self, wrench_tool: &[f64; 6], dt: f64) {
        let c = &self.cfg;
        for (k, &w) in wrench_tool.iter().enumerate() {
            let (kk, dd) = if k < 3 {
                (c.stiffness_n_per_m[k], c.damping_ns_per_m[k])
            } else {
                (c.stiffness_nm_per_rad[k - 3], c.damping_nms_per_rad[k - 3])
            };
            let rigid = if k < 3 { !c.translation } else { !c.rotation };
            self.offset[k] = if rigid {
                0.0
            } else {
                (dd * self.offset[k] + dt * w) / (dd + dt * kk)
            };
        }
    }

    /// The IK target: `command` moved by the offset, rotated from the tool frame (orientation
    /// `tool`) into the world. A zero offset returns `command` itself.
    pub fn target(&self, command: &Isometry3<f64>, tool: &Isometry3<f64>) -> Isometry3<f64> {
        if self.offset == Vector6::zeros() {
            return *command;
        }
        let r = tool.rotation;
        let dp = r * Vector3::new(self.offset[0], self.offset[1], self.offset[2]);
        let dr = r * Vector3::new(self.offset[3], self.offset[4], self.offset[5]);
        resdock_kinematics::apply_increment(
            command,
            &Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Under a constant wrench the offset converges to `w / K` from below, with the implicit
    /// update's geometric rate `D / (D + Δt K)` per step.
    #[test]
    fn a_constant_wrench_settles_at_w_over_k() {
        let cfg = AdmittanceConfig {
            rotation: true,
            stiffness_nm_per_rad: [2.0e4; 3],
            damping_nms_per_rad: [2.0e3; 3],
            ..AdmittanceConfig::default()
        };
        let mut a = Admittance::new(cfg.clone());
        let w = [1000.0, -500.0, 8000.0, 100.0, 0.0, -50.0];
        let dt = 0.1;
        let rate =
            cfg.damping_ns_per_m[0] / (cfg.damping_ns_per_m[0] + dt * cfg.stiffness_n_per_m[0]);
        for t in 1..=60 {
            a.update(&w, dt);
            let want = w[2] / cfg.stiffness_n_per_m[2] * (1.0 - rate.powi(t));
            assert!((a.offset()[2] - want).abs() < 1e-12, "t {t}");
        }
        for k in 0..3 {
            assert!((a.offset()[k] - w[k] / cfg.stiffness_n_per_m[k]).abs() < 1e-9);
            assert!((a.offset()[k + 3] - w[k + 3] / 2e4).abs() < 1e-9);
        }
        a.reset();
        assert_eq!(a.offset(), &Vector6::zeros());
    }

    proptest! {
        /// Rigid groups (infinite stiffness) never move the target: the command comes back bit
        /// for bit.
        #[test]
        fn rigid_groups_never_move(w in proptest::array::uniform6(-1e5..1e5f64), x in -2.0..2.0f64) {
            let cfg = AdmittanceConfig {
                translation: false,
                rotation: false,
                ..AdmittanceConfig::default()
            };
            let mut a = Admittance::new(cfg);
            let cmd = Isometry3::new(Vector3::new(x, 0.3, 1.2), Vector3::new(0.1, -x / 4.0, 0.2));
            let tool = Isometry3::new(Vector3::new(x, 0.3, 1.1), Vector3::new(0.0, 3.0, 0.0));
            for _ in 0..5 {
                a.update(&w, 0.1);
                prop_assert_eq!(a.target(&cmd, &tool), cmd);
            }
        }

        /// The target moves along the wrench, in the world: the translation offset is the
        /// tool-frame offset rotated by the tool's orientation, its length `|F| Δt / (D + Δt K)`
        /// after one step from rest.
        #[test]
        fn the_target_yields_along_the_force(f in proptest::array::uniform3(-1e4..1e4f64), yaw in -3.0..3.0f64) {
            let cfg = AdmittanceConfig::default();
            let mut a = Admittance::new(cfg.clone());
            a.update(&[f[0], f[1], f[2], 0.0, 0.0, 0.0], 0.1);
            let cmd = Isometry3::translation(1.0, 0.0, 1.0);
            let tool = Isometry3::rotation(Vector3::new(0.0, 0.0, yaw));
            let t = a.target(&cmd, &tool);
            let moved = t.translation.vector - cmd.translation.vector;
            let g = 0.1 / (cfg.damping_ns_per_m[0] + 0.1 * cfg.stiffness_n_per_m[0]);
            let want = tool.rotation * Vector3::from(f) * g;
            prop_assert!((moved - want).norm() < 1e-12);
            prop_assert!(t.rotation.angle_to(&cmd.rotation) < 1e-12);
        }
    }

    /// Bad gains are typed errors that name the key.
    #[test]
    fn bad_gains_are_errors() {
        let bad = AdmittanceConfig {
            damping_ns_per_m: [1.0, f64::INFINITY, 1.0],
            ..AdmittanceConfig::default()
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("control.admittance.damping_ns_per_m"), "{e}");
        let neg = AdmittanceConfig {
            stiffness_n_per_m: [-1.0, 1.0, 1.0],
            ..AdmittanceConfig::default()
        };
        assert!(neg.validate().is_err());
        let inf = AdmittanceConfig {
            stiffness_nm_per_rad: [f64::INFINITY; 3],
            ..AdmittanceConfig::default()
        };
        assert!(inf.validate().is_err(), "an infinite gain is refused");
        assert!(AdmittanceConfig::default().validate().is_ok());
    }
}
