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
//!
//! All quantities are SI (m, rad) and `f64`; poses are `nalgebra::Isometry3<f64>` in the chain's
//! base frame. Errors are [`KinematicsError`], never panics.
//!
//! ```
//! use resdock_kinematics::{kr210, KR210_HOME};
//! let chain = kr210()?; // base_link → tool0
//! let tool = chain.tip_pose(&KR210_HOME)?;
//! assert!((tool.translation.vector - nalgebra::Vector3::new(1.765, 0.0, 1.910)).norm() < 1e-9);
//! # Ok::<(), resdock_kinematics::KinematicsError>(())
//! ```
#![warn(missing_docs)]

mod chain;
mod error;
mod kr210;
mod model;

pub use chain::SerialChain;
pub use error::{KinematicsError, Result};
pub use kr210::{
    kr210, kr210_flange, kr210_model, KR210_BASE, KR210_FLANGE, KR210_HOME, KR210_TOOL0, KR210_URDF,
};
pub use model::{
    Collision, CollisionShape, Inertial, Joint, JointLimits, JointType, Link, RobotModel,
};
