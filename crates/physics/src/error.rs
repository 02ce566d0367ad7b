//! The physics layer's typed errors.

use std::fmt;

/// Why a running simulation was declared diverged or unsafe (see [`PhysicsError::Fault`]).
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum FaultKind {
    /// A joint position or velocity, or the segment pose, became NaN or infinite.
    NonFinite {
        /// What became non-finite (`"q"`, `"qd"`, `"segment_pose"`).
        quantity: &'static str,
    },
    /// The deepest contact penetration exceeded the configured bound.
    Penetration {
        /// Penetration depth (m).
        depth: f64,
        /// The bound, [`SceneConfig::fault_penetration`](crate::SceneConfig::fault_penetration) (m).
        bound: f64,
    },
    /// A joint went further past one of its position limits than the configured margin.
    JointLimit {
        /// Joint index (0-based, base → tip).
        joint: usize,
        /// Joint position (rad).
        value: f64,
        /// Lower limit (rad).
        lower: f64,
        /// Upper limit (rad).
        upper: f64,
        /// Allowed excursion, [`SceneConfig::fault_joint_margin`](crate::SceneConfig::fault_joint_margin) (rad).
        margin: f64,
    },
}

impl fmt::Display for FaultKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NonFinite { quantity } => write!(f, "{quantity} is not finite"),
            Self::Penetration { depth, bound } => {
                write!(f, "penetration {:.3} mm exceeds {:.3} mm", depth * 1e3, bound * 1e3)
            }
            Self::JointLimit { joint, value, lower, upper, margin } => write!(
                f,
                "joint {} at {value:.4} rad is more than {margin} rad outside [{lower:.4}, {upper:.4}]",
                joint + 1
            ),
        }
    }
}

/// Errors of the physics layer.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum PhysicsError {
    /// A [`SceneConfig`](crate::SceneConfig) field is out of its valid range.
    #[error("config field `{field}` = {value} is invalid: {reason}")]
    InvalidConfig {
        /// Field name.
        field: &'static str,
        /// The offending value.
        value: f64,
        /// The valid range or rule.
        reason: &'static str,
    },
    /// The robot model lacks something the scene needs, or could not be used.
    #[error("robot model: {message}")]
    Model {
        /// What was wrong.
        message: String,
    },
    /// A joint target or reset configuration entry is NaN or infinite.
    #[error("{what}[{joint}] = {value} is not finite")]
    NonFinite {
        /// `"target"`, `"reset q"`, `"base_offset"`.
        what: &'static str,
        /// Index of the entry.
        joint: usize,
        /// The value.
        value: f64,
    },
    /// A joint target or reset configuration entry lies outside the joint's position limits.
    #[error("{what}[{joint}] = {value} rad is outside the joint limits [{lower}, {upper}]")]
    OutOfLimits {
        /// `"target"` or `"reset q"`.
        what: &'static str,
        /// Joint index (0-based).
        joint: usize,
        /// The value (rad).
        value: f64,
        /// Lower limit (rad).
        lower: f64,
        /// Upper limit (rad).
        upper: f64,
    },
    /// The base pose offset of a reset is larger than [`SceneConfig::max_base_offset`](crate::SceneConfig::max_base_offset) allows.
    #[error("base offset {what} = {value} exceeds {bound}")]
    BaseOffsetTooLarge {
        /// `"translation (m)"` or `"rotation (rad)"`.
        what: &'static str,
        /// Its size.
        value: f64,
        /// The bound.
        bound: f64,
    },
    /// The simulation diverged or became unsafe at `time`; reset the scene to continue.
    #[error("physics fault at t = {time:.4} s: {kind}")]
    Fault {
        /// Simulated time of the step that faulted (s).
        time: f64,
        /// What went wrong.
        kind: FaultKind,
    },
    /// The scene is in a faulted state; [`DockingScene::reset`](crate::DockingScene::reset) it first.
    #[error("the scene faulted earlier and must be reset before stepping")]
    NeedsReset,
}

/// Result type of the physics layer.
pub type Result<T> = std::result::Result<T, PhysicsError>;
