//! The scene's parameters: geometry of the segment and the base, drive gains, solver settings
//! and fault bounds, each with a documented default and a checked valid range.

use serde::{Deserialize, Serialize};

use crate::error::{PhysicsError, Result};

/// Physics substep length: the paper's 120 Hz simulation rate (s).
pub const SUBSTEP_DT: f64 = 1.0 / 120.0;

/// Whether gravity acts on the robot's own links.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[non_exhaustive]
pub enum RobotGravity {
    /// The links feel no gravity: equivalent to an exact gravity feed-forward of the arm's own
    /// weight, which industrial controllers (KUKA's included) compute from their dynamic
    /// model. The PD drives then only carry the segment and the contact forces. Default.
    #[default]
    Compensated,
    /// The links feel gravity and the PD drives alone hold the arm up (large static sag
    /// unless the gains are very stiff).
    Uncompensated,
}

/// Parameters of a [`DockingScene`](crate::DockingScene). All lengths in metres, masses in kg,
/// angles in radians. Use `SceneConfig { clearance: 0.5e-3, ..Default::default() }`;
/// [`SceneConfig::validate`] states each valid range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// Radial clearance between a pin and its bore (m). Default 1.0 mm (the paper's
    /// "millimetre-level clearance"); valid 0.2–5 mm.
    pub clearance: f64,
    /// Insertion depth: how far the pins enter the bores when the segment is seated (m).
    /// Default 60 mm; valid 10–200 mm. The bores are 10 mm deeper so the pins never bottom out.
    pub insertion_depth: f64,
    /// Size of the 45° lead-in chamfer at each bore mouth, radial = axial (m). Default 1.0 mm:
    /// with the 0.75 mm rounded pin edge the mouth captures lateral errors up to clearance +
    /// chamfer + edge radius = 2.75 mm; a 3 × clearance offset lands on the flat rim. Valid 0–10 mm.
    pub chamfer: f64,
    /// Pin radius (m), including the rounded edge. Default 20 mm (Ø40 mm locating pins);
    /// valid 5–60 mm.
    pub pin_radius: f64,
    /// Radius of the rounded pin edges (m). Default 0.75 mm (rounded pins avoid the rim snags of
    /// sharp cylinders; kept small so the capture range stays below 3 × clearance); valid
    /// 0.5 mm – pin_radius/2.
    pub pin_edge_radius: f64,
    /// Distance of each pin from the segment axis, along the segment's x axis (m): pins sit at
    /// x = ±pin_offset. Default 0.40 m (on the Ø1 m segment's end frame); valid 0.05–0.45 m.
    pub pin_offset: f64,
    /// Number of convex wedges forming each bore's wall (a compound, not a trimesh). Default 16
    /// (the cost of the bores scales with it); valid 8–128.
    pub bore_wedges: usize,
    /// Segment mass (kg). Default 150 kg (KR210 payload 210 kg); valid 1–210 kg.
    pub segment_mass: f64,
    /// Segment outer radius (m): a thin-walled barrel section. Default 0.5 m; valid 0.1–1.0 m.
    pub segment_radius: f64,
    /// Segment length along its axis (m). Default 0.6 m; valid 0.1–2.0 m.
    pub segment_length: f64,
    /// Distance from the flange face (tool0) to the segment's upper end along the tool axis:
    /// the gripper/adapter (m). Default 0.1 m; valid 0–0.5 m.
    pub grasp_offset: f64,
    /// Nominal pose of the base frame B in the world frame: translation (m). Default
    /// (1.6, 0, 0.6): in front of the robot, so that the seated tool0 sits at (1.6, 0, 1.3) m
    /// with the tool axis pointing down, well inside the workspace.
    pub base_position: [f64; 3],
    /// Rotation of the nominal base frame about the world z axis (rad). Default 0
    /// (x_B = world +x, z_B = world −z); valid |yaw| ≤ π/2.
    pub base_yaw: f64,
    /// PD drive stiffness per joint, acceleration-based (1/s²): commanded joint acceleration
    /// `k·(q_target − q) − d·q̇`, scaled by the joint's apparent inertia. Default 1e5 (≈ 50 Hz
    /// bandwidth; ≈0.2 mm static sag under a 150 kg segment); valid 1e2–1e7.
    pub drive_stiffness: [f64; 6],
    /// PD drive damping per joint (1/s). Default 2·√k (critical damping); valid 0–1e5.
    pub drive_damping: [f64; 6],
    /// Whether the drives follow a setpoint interpolator: the reference each drive tracks moves
    /// toward the commanded target time-optimally under [`Self::max_joint_acceleration`] and
    /// the URDF velocity limit (with velocity feed-forward), as an industrial controller's
    /// interpolator does. Without it a large target step saturates the torques and overshoots.
    /// Default true.
    pub setpoint_filter: bool,
    /// Acceleration bound of the setpoint interpolator per joint (rad/s²). Default
    /// (2, 2, 3, 6, 6, 6): about a third of what the effort limits give with the 150 kg
    /// segment, so the drives stay out of saturation; valid 0.1–100.
    pub max_joint_acceleration: [f64; 6],
    /// Scale on the URDF effort limits used as the drives' maximum torque. Default 1.0; valid
    /// 0.1–10.
    pub effort_scale: f64,
    /// Gravity on the robot's links (see [`RobotGravity`]). Default [`RobotGravity::Compensated`].
    pub robot_gravity: RobotGravity,
    /// Whether the drives feed the segment's weight forward (joint torques `Jᵀ·m·g` at its centre
    /// of mass), as an industrial controller does from the payload data it is given (KUKA's
    /// load data): the PD loop then carries only the dynamic and contact loads, so a slow
    /// position loop lags in motion without sagging at rest. With an exact model this equals
    /// removing the segment's weight from the multibody's equations. Default false (the drives'
    /// PD holds the segment: ≈ 0.2 mm static sag at the default stiffness); the benchmark's
    /// slow-servo regimes set it.
    pub payload_feedforward: bool,
    /// Gravitational acceleration (m/s², along world −z). Default 9.81; valid 0–20.
    pub gravity: f64,
    /// Coulomb friction coefficient of the segment–base contacts. Default 0.15 (lubricated
    /// steel); valid 0–1.5.
    pub friction: f64,
    /// Constraint-solver iterations per substep (rapier's internal substeps). Default 4: half
    /// the cost of 8 with every fidelity test green; at 2 a pin jammed on the rim with a
    /// 3 × clearance offset is pushed in. Valid 1–64.
    pub solver_iterations: usize,
    /// Floor of the speculative-contact distance (m): pairs closer than the substep's
    /// speculative distance create (predictive) contacts, and that distance is this floor plus
    /// [`Self::prediction_lookahead`] substeps of travel at the segment's fastest point. Default
    /// 0.3 mm: below the default clearance, so centred pins in their bores hold without any wall
    /// contact in the solver (a fixed 1 mm put all 16 wedges of each bore in the solver, ≈ 2×
    /// the cost). A fixed 0.3 or 0.6 mm without the look-ahead let a pin jammed on the chamfer
    /// under the saturated drives sink 8–11 mm into the rim (a penetration fault); the look-ahead
    /// covers exactly that motion. Valid 0.05–20 mm.
    pub prediction_distance: f64,
    /// Look-ahead of the speculative-contact distance, in substeps of travel: before each
    /// substep the distance is set to `prediction_distance + prediction_lookahead · dt · v_max`,
    /// with `v_max = |v| + |ω| · r` the speed bound of the segment's colliders (`v`, `ω` the
    /// carrying body's velocity at its centre of mass, `r` the colliders' farthest reach from
    /// it). Default 2 (twice the travel of the last substep's speed, for the acceleration within
    /// the substep); valid 0–10. With 0 the distance is the fixed floor.
    pub prediction_lookahead: f64,
    /// Contact recycling distance (m): a segment–base pair whose relative pose (translation
    /// plus rotation arc) moved less than this since its last full narrow-phase update keeps
    /// its contact points, stale by at most this distance, instead of recomputing them.
    /// Default 0.02 mm (2 % of the default clearance, 7 % of the speculative floor): a holding,
    /// seated or jammed segment skips most of the narrow phase (≈ 50 µs of a substep with the
    /// pins in the bores), a moving one (0.4 mm per substep at 50 mm/s) is recomputed every
    /// substep as before. 0 turns recycling off; rapier's own default, 5 cm, kept pins stopped
    /// on the rim while the project was planned. Valid 0–0.1 mm.
    pub contact_recycle_distance: f64,
    /// Fault when the deepest penetration exceeds this (m). Default 5 mm; valid 0.5–100 mm.
    pub fault_penetration: f64,
    /// Fault when a joint goes further than this past a position limit (rad). Default 0.05;
    /// valid 0–0.5.
    pub fault_joint_margin: f64,
    /// Largest base offset accepted by a reset: translation (m). Default 0.2 m.
    pub max_base_offset: f64,
    /// Largest base offset accepted by a reset: rotation angle (rad). Default 0.2 rad (≈11°).
    pub max_base_rotation: f64,
}

impl Default for SceneConfig {
    fn default() -> Self {
        let k = 1.0e5_f64;
        Self {
            clearance: 1.0e-3,
            insertion_depth: 0.060,
            chamfer: 1.0e-3,
            pin_radius: 0.020,
            pin_edge_radius: 0.75e-3,
            pin_offset: 0.40,
            bore_wedges: 16,
            segment_mass: 150.0,
            segment_radius: 0.5,
            segment_length: 0.6,
            grasp_offset: 0.1,
            base_position: [1.6, 0.0, 0.6],
            base_yaw: 0.0,
            drive_stiffness: [k; 6],
            drive_damping: [2.0 * k.sqrt(); 6],
            setpoint_filter: true,
            max_joint_acceleration: [2.0, 2.0, 3.0, 6.0, 6.0, 6.0],
            effort_scale: 1.0,
            robot_gravity: RobotGravity::Compensated,
            payload_feedforward: false,
            gravity: 9.81,
            friction: 0.15,
            solver_iterations: 4,
            prediction_distance: 0.3e-3,
            prediction_lookahead: 2.0,
            contact_recycle_distance: 2.0e-5,
            fault_penetration: 5.0e-3,
            fault_joint_margin: 0.05,
            max_base_offset: 0.2,
            max_base_rotation: 0.2,
        }
    }
}

fn range(field: &'static str, value: f64, lo: f64, hi: f64, reason: &'static str) -> Result<()> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(PhysicsError::InvalidConfig {
            field,
            value,
            reason,
        })
    }
}

impl SceneConfig {
    /// Checks every field against its valid range (see the field docs).
    ///
    /// # Errors
    /// [`PhysicsError::InvalidConfig`] naming the first offending field.
    pub fn validate(&self) -> Result<()> {
        range(
            "clearance",
            self.clearance,
            0.2e-3,
            5.0e-3,
            "must be in [0.2, 5] mm",
        )?;
        range(
            "insertion_depth",
            self.insertion_depth,
            0.01,
            0.2,
            "must be in [10, 200] mm",
        )?;
        range("chamfer", self.chamfer, 0.0, 10e-3, "must be in [0, 10] mm")?;
        range(
            "pin_radius",
            self.pin_radius,
            5e-3,
            60e-3,
            "must be in [5, 60] mm",
        )?;
        range(
            "pin_edge_radius",
            self.pin_edge_radius,
            0.5e-3,
            self.pin_radius * 0.5,
            "must be in [0.5 mm, pin_radius/2]",
        )?;
        range(
            "pin_offset",
            self.pin_offset,
            0.05,
            0.45,
            "must be in [0.05, 0.45] m",
        )?;
        range(
            "bore_wedges",
            self.bore_wedges as f64,
            8.0,
            128.0,
            "must be in [8, 128]",
        )?;
        range(
            "segment_mass",
            self.segment_mass,
            1.0,
            210.0,
            "must be in [1, 210] kg (KR210 payload)",
        )?;
        range(
            "segment_radius",
            self.segment_radius,
            0.1,
            1.0,
            "must be in [0.1, 1] m",
        )?;
        if self.pin_offset + self.pin_radius > self.segment_radius {
            return Err(PhysicsError::InvalidConfig {
                field: "pin_offset",
                value: self.pin_offset,
                reason: "pins must lie on the segment's end face (pin_offset + pin_radius ≤ segment_radius)",
            });
        }
        range(
            "segment_length",
            self.segment_length,
            0.1,
            2.0,
            "must be in [0.1, 2] m",
        )?;
        range(
            "grasp_offset",
            self.grasp_offset,
            0.0,
            0.5,
            "must be in [0, 0.5] m",
        )?;
        for v in self.base_position {
            range(
                "base_position",
                v,
                -3.0,
                3.0,
                "each coordinate must be in [-3, 3] m",
            )?;
        }
        range(
            "base_yaw",
            self.base_yaw,
            -std::f64::consts::FRAC_PI_2,
            std::f64::consts::FRAC_PI_2,
            "must be in [-π/2, π/2]",
        )?;
        for k in self.drive_stiffness {
            range("drive_stiffness", k, 1e2, 1e7, "must be in [1e2, 1e7] 1/s²")?;
        }
        for d in self.drive_damping {
            range("drive_damping", d, 0.0, 1e5, "must be in [0, 1e5] 1/s")?;
        }
        for a in self.max_joint_acceleration {
            range(
                "max_joint_acceleration",
                a,
                0.1,
                100.0,
                "must be in [0.1, 100] rad/s²",
            )?;
        }
        range(
            "effort_scale",
            self.effort_scale,
            0.1,
            10.0,
            "must be in [0.1, 10]",
        )?;
        range(
            "gravity",
            self.gravity,
            0.0,
            20.0,
            "must be in [0, 20] m/s²",
        )?;
        range("friction", self.friction, 0.0, 1.5, "must be in [0, 1.5]")?;
        range(
            "solver_iterations",
            self.solver_iterations as f64,
            1.0,
            64.0,
            "must be in [1, 64]",
        )?;
        range(
            "prediction_distance",
            self.prediction_distance,
            0.05e-3,
            20e-3,
            "must be in [0.05, 20] mm",
        )?;
        range(
            "prediction_lookahead",
            self.prediction_lookahead,
            0.0,
            10.0,
            "must be in [0, 10] substeps",
        )?;
        range(
            "contact_recycle_distance",
            self.contact_recycle_distance,
            0.0,
            0.1e-3,
            "must be in [0, 0.1] mm",
        )?;
        range(
            "fault_penetration",
            self.fault_penetration,
            0.5e-3,
            0.1,
            "must be in [0.5, 100] mm",
        )?;
        range(
            "fault_joint_margin",
            self.fault_joint_margin,
            0.0,
            0.5,
            "must be in [0, 0.5] rad",
        )?;
        range(
            "max_base_offset",
            self.max_base_offset,
            0.0,
            1.0,
            "must be in [0, 1] m",
        )?;
        range(
            "max_base_rotation",
            self.max_base_rotation,
            0.0,
            1.0,
            "must be in [0, 1] rad",
        )?;
        Ok(())
    }

    /// Bore radius: pin radius + radial clearance (m).
    pub fn bore_radius(&self) -> f64 {
        self.pin_radius + self.clearance
    }

    /// Distance from tool0 to the segment frame S (the mating-face centre) along the tool
    /// axis: grasp offset + segment length (m).
    pub fn tool_to_face(&self) -> f64 {
        self.grasp_offset + self.segment_length
    }
}
