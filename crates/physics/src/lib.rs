//! # resdock-physics
//!
//! The contact-physics layer of resdock (paper §3.1): a KUKA KR210, driven by joint-space PD
//! position drives at 120 Hz, holds a large structural segment and docks it onto a fixed base
//! under millimetre clearance. Built on rapier's `f64` build (the `f32` build produced false
//! contacts of millimetres to centimetres at this clearance while the project was planned),
//! patched in the workspace's `vendor/rapier3d-f64/` with a fixed-size path for six-DoF
//! multibodies, in their mass matrices and in the solver's rows, that gives the published
//! crate's numbers to the bit (its `PATCH.md`).
//!
//! ## Contract
//!
//! [`DockingScene::new`] builds the scene from the kinematics layer's [`RobotModel`]
//! (`resdock_kinematics::kr210_model()`) and a [`SceneConfig`];
//! [`reset`](DockingScene::reset) takes a [`ResetSpec`] (joint configuration, base pose offset)
//! and rebuilds the world, [`set_joint_targets`](DockingScene::set_joint_targets) sets the drive
//! targets (checked, never clamped silently), [`step`](DockingScene::step) advances one
//! [`SUBSTEP_DT`] = 1/120 s substep, [`state`](DockingScene::state) reports a [`SceneState`].
//! The same reset and the same targets give bit-identical states.
//!
//! ## The model
//!
//! - **Robot**: a rapier multibody (reduced coordinates): fixed `base_link` root, six revolute
//!   joints with the URDF origins, axes and limits, each link a rigid body with the URDF mass,
//!   COM and inertia (massive links behind fixed joints are folded in). Each joint has an
//!   acceleration-based PD drive, `q̈_cmd = k (q_ref − q) + d (q̇_ref − q̇)`, scaled by the
//!   joint's apparent inertia and bounded by the URDF effort; with
//!   [`SceneConfig::setpoint_filter`] (default) the reference `q_ref` moves to the target
//!   time-optimally under an acceleration bound and the URDF velocity limit, like an industrial
//!   interpolator. The arm's links carry no colliders of their own: the only contacts are
//!   segment ↔ base (collision groups). By default the links feel no gravity ([`RobotGravity::Compensated`]
//!   = an exact feed-forward of the arm's own weight); the segment's weight is carried by
//!   the drives (≈0.2 mm static sag at the default gains).
//! - **Segment**: a thin-walled barrel (Ø1.0 m × 0.6 m, 150 kg; `I_zz = mR²`,
//!   `I_xx = m(R²/2 + L²/12)`) welded into link_6: its colliders ride on link_6 and its mass
//!   properties join link_6's at the grasp (one rigid body, no extra multibody link; with
//!   compensated arm gravity the segment's weight is applied to link_6 at the segment's centre
//!   of mass each substep). The grasp puts its upper end 0.1 m beyond the flange along the
//!   tool axis; `S = link_6 · tool0_offset · T(0, 0, 0.7 m)` exactly. On its mating face: two rounded
//!   locating pins (Ø40 mm, 0.75 mm edge radius, protruding the insertion depth, 60 mm) at
//!   x_S = ±0.4 m, and two landing pads at y_S = ±0.35 m.
//! - **Base**: fixed, with two bores (radius = pin radius + clearance, default clearance 1 mm),
//!   each a compound of 16 convex wedges with a 45° lead-in chamfer (1 mm), 10 mm deeper than
//!   the insertion depth, and two landing pads whose top is the mating face. The segment is
//!   seated when its pads rest on the base's pads with the pins in the bores.
//! - **Contacts**: friction 0.15, restitution 0, 4 solver iterations; a pair that moved less
//!   than 0.02 mm since its last full update keeps its contact points (rapier's 5 cm default
//!   recycling stopped pins on the rim). Speculative distance per substep:
//!   `0.3 mm + 2 · dt · v_max`, with `v_max` the speed bound of the segment's colliders (so
//!   a pin never travels past a surface it has not yet seen, and centred pins at rest in their
//!   bores put no wall contact in the solver).
//!
//! ## Frames (all right-handed, SI units)
//!
//! - **W** = the robot's `base_link`: z up, gravity −z. The home pose
//!   `q = (0, −π/2, π/2, 0, 0, 0)` puts the flange at (1.765, 0, 1.910) m.
//! - **B** (base): origin at the centre of the base's mating face, z_B = insertion direction
//!   (into the base), bores at x_B = ±0.4 m. Nominal `B = T(1.6, 0, 0.6) · Ry(π)` (z_B = −z_W,
//!   x_B = −x_W); a reset's offset Δ gives `B = B_nominal · Δ`.
//! - **S** (segment): origin at the mating-face centre, z_S along the pins;
//!   `S = tool0 · T(0, 0, 0.7 m)`. Seated ⇔ S = B, so
//!   `goal_ee_pose = B · T(0, 0, −0.7 m)`: nominally tool0 at (1.6, 0, 1.3) m pointing down.
//! - Insertion is straight down (−z_W) along z_B. A pre-docking pose 150–300 mm back along
//!   −z_B is reached with q ≈ (0, −1.53, 1.69, 0, 1.41, 0) (200 mm up); IK seeded with
//!   q = (0, −1.2, 1.0, 0, 1.7, 0) stays on this elbow-up, wrist-down branch, far from the
//!   wrist singularity (q5 ≈ 1.2–1.5 rad) and the joint limits.
//!
//! ## Example
//!
//! ```
//! use resdock_physics::{DockingScene, ResetSpec, SceneConfig};
//! let robot = resdock_kinematics::kr210_model()?;
//! let mut scene = DockingScene::new(&robot, SceneConfig::default())?;
//! let q = [0.0, -1.53, 1.69, 0.0, 1.41, 0.0];
//! scene.reset(&ResetSpec { q, ..Default::default() })?;
//! scene.set_joint_targets(&q)?;
//! for _ in 0..12 {
//!     scene.step()?; // one 10 Hz control period
//! }
//! let s = scene.state();
//! assert!(s.seat_gap() > 0.1 && s.contact_count == 0); // well above the seat, no contact
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! [`RobotModel`]: resdock_kinematics::RobotModel
#![warn(missing_docs)]
#![forbid(unsafe_code)]

mod config;
mod error;
mod geometry;
mod scene;
mod state;
mod visual;
mod wrench;

pub use config::{RobotGravity, SceneConfig, SUBSTEP_DT};
pub use error::{FaultKind, PhysicsError, Result};
pub use geometry::{nominal_base_pose, segment_com_in_s, tool_to_segment};
pub use scene::{DockingScene, TOUCH_DISTANCE};
pub use state::{ResetSpec, SceneState};
pub use visual::{visual_meshes, VisualBody, VisualMesh};
pub use wrench::Wrench;

#[cfg(test)]
mod testutil;
