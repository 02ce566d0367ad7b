//! # resdock-physics
//!
//! The contact-physics layer of resdock (paper §3.1): a KUKA KR210, driven by joint-space PD
//! position drives at 120 Hz, holds a large structural segment and docks it onto a fixed base
//! under millimetre clearance. Built on rapier's `f64` build.
#![warn(missing_docs)]

mod config;
mod error;
mod geometry;
mod scene;
mod state;

pub use config::{RobotGravity, SceneConfig, SUBSTEP_DT};
pub use error::{FaultKind, PhysicsError, Result};
pub use geometry::{nominal_base_pose, tool_to_segment};
pub use scene::{DockingScene, TOUCH_DISTANCE};
pub use state::{ResetSpec, SceneState};

#[cfg(test)]
mod testutil;

