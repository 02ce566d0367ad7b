//! # resdock-kinematics
//!
//! Kinematics of serial robot arms for resdock, with the project's KUKA KR 210 R2700-2 built in:
//!
//! - [`RobotModel`]: an immutable, validated URDF model (loaded with `urdf-rs`): per link the
//!   inertial (mass, COM frame, inertia tensor) and collision primitives; per joint the type,
//!   parent/child links, origin, axis and limits.
//! - [`SerialChain`]: the movable joints from a base link to a tip link. Forward kinematics of
//!   every frame, `T(q) = Π_i O_i·M_i(q_i)·T_tip`, and the geometric Jacobian `J(q)` (6 × n,
//!   base frame, rows linear then angular: `[v; ω] = J q̇`), with no heap allocation per call.
//! - [`IkSolver`] (one required method) and the damped-least-squares [`DlsSolver`]:
//!   `Δq = Jᵀ(JJᵀ + λ²I)⁻¹ e`, `e = [p* − p; log(R*·Rᵀ)]` ([`pose_error`]), with damping that
//!   grows as the smallest singular value of `J` falls, step limits and joint-limit projection;
//!   [`DlsSolver::dls_step`] is one such step for per-control-step tracking.
//!
//! All quantities are SI (m, rad) and `f64`; poses are `nalgebra::Isometry3<f64>` in the chain's
//! base frame. Errors are [`KinematicsError`], never panics.
//!
//! ```
//! use resdock_kinematics::{kr210, KR210_HOME};
//! let chain = kr210()?; // base_link → tool0
//! let tool = chain.tip_pose(&KR210_HOME)?;
//! assert!((tool.translation.vector - nalgebra::Vector3::new(1.765, 0.0, 1.910)).norm() < 1e-9);
//!
//! // Inverse kinematics back to the home pose from a nearby seed.
//! use resdock_kinematics::{DlsSolver, IkSolver};
//! let seed = [0.05, -1.5, 1.6, 0.05, -0.05, 0.05];
//! let sol = DlsSolver::default().solve(&chain, &seed, &tool)?;
//! assert!(sol.position_error <= 1e-6 && sol.rotation_error <= 1e-6);
//! # Ok::<(), resdock_kinematics::KinematicsError>(())
//! ```
#![warn(missing_docs)]
#![forbid(unsafe_code)]

mod chain;
mod error;
mod ik;
mod kr210;
mod model;
mod pose;

pub use chain::SerialChain;
pub use error::{KinematicsError, Result};
pub use ik::{DlsOptions, DlsSolver, DlsStep, IkSolution, IkSolver, IkStats};
pub use kr210::{
    kr210, kr210_flange, kr210_model, KR210_BASE, KR210_FLANGE, KR210_HOME, KR210_TOOL0, KR210_URDF,
};
pub use model::{
    Collision, CollisionShape, Inertial, Joint, JointLimits, JointType, Link, RobotModel,
};
pub use pose::{apply_increment, pose_error, rotation_vector};
