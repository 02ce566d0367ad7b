//! The one error type of the kinematics layer.

/// `Result` with [`KinematicsError`].
pub type Result<T> = std::result::Result<T, KinematicsError>;

/// Everything that can go wrong while loading a robot description, extracting a chain,
/// evaluating kinematics or solving inverse kinematics.
///
/// Every variant names the offending element and value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum KinematicsError {
    /// The URDF file could not be read from disk.
    #[error("cannot read URDF file `{path}`: {message}")]
    Io {
        /// Path that was tried.
        path: String,
        /// The operating system's message.
        message: String,
    },
    /// The text is not well-formed XML or not a URDF document that `urdf-rs` can parse.
    #[error("invalid URDF: {message}")]
    InvalidUrdf {
        /// The parser's message.
        message: String,
    },
    /// Two links or two joints share one name.
    #[error("duplicate {kind} name `{name}`")]
    DuplicateName {
        /// `"link"` or `"joint"`.
        kind: &'static str,
        /// The repeated name.
        name: String,
    },
    /// A link name that the model does not contain (in a joint or in a chain request).
    #[error("unknown link `{link}` (referenced by {referenced_by})")]
    UnknownLink {
        /// The missing link name.
        link: String,
        /// Who referenced it: `joint <name>` or `chain request`.
        referenced_by: String,
    },
    /// A link is the child of two joints.
    #[error("link `{link}` has two parent joints: `{first}` and `{second}`")]
    MultipleParents {
        /// The link.
        link: String,
        /// The first parent joint found.
        first: String,
        /// The second parent joint found.
        second: String,
    },
    /// The joints form a closed loop (the kinematic graph is not a tree).
    #[error("kinematic loop through link `{link}`")]
    KinematicLoop {
        /// A link on the loop.
        link: String,
    },
    /// There is no serial path from `base` down to `tip` (tip is not a descendant of base).
    #[error("no serial path from `{base}` to `{tip}`")]
    NoPath {
        /// Requested base link.
        base: String,
        /// Requested tip link.
        tip: String,
    },
    /// The chain contains a joint type that serial-chain kinematics does not support.
    #[error("joint `{joint}` has unsupported type `{joint_type}` for a serial chain")]
    UnsupportedJoint {
        /// The joint.
        joint: String,
        /// Its type as written in the URDF (`floating`, `planar`, `spherical`).
        joint_type: String,
    },
    /// A joint's lower position limit exceeds its upper limit.
    #[error("joint `{joint}`: lower limit {lower} > upper limit {upper}")]
    InvertedLimits {
        /// The joint.
        joint: String,
        /// Lower limit (rad or m).
        lower: f64,
        /// Upper limit (rad or m).
        upper: f64,
    },
    /// A value that must be non-negative (effort, velocity limit, mass) is negative.
    #[error("{element}: {field} = {value} must not be negative")]
    NegativeValue {
        /// `joint <name>` or `link <name>`.
        element: String,
        /// Field name (`effort`, `velocity`, `mass`).
        field: &'static str,
        /// The value read.
        value: f64,
    },
    /// A number in the description is NaN or infinite where a finite number is required.
    #[error("{element}: {field} = {value} is not finite")]
    NonFinite {
        /// `joint <name>` or `link <name>`.
        element: String,
        /// Field name (`origin.xyz`, `axis`, `inertia`, ...).
        field: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A movable joint's axis has (near) zero length.
    #[error("joint `{joint}` has a zero-length axis [{x}, {y}, {z}]")]
    ZeroAxis {
        /// The joint.
        joint: String,
        /// Axis x component as written.
        x: f64,
        /// Axis y component as written.
        y: f64,
        /// Axis z component as written.
        z: f64,
    },
    /// A collision primitive has a non-positive dimension.
    #[error("link `{link}`: collision {shape} has invalid dimension {value}")]
    InvalidGeometry {
        /// The link.
        link: String,
        /// Primitive kind (`box`, `cylinder`, `sphere`, `capsule`).
        shape: &'static str,
        /// The offending dimension (m).
        value: f64,
    },
    /// A joint vector, Jacobian or frame buffer has the wrong length.
    #[error("{what}: expected length {expected}, found {found}")]
    DimensionMismatch {
        /// Which argument.
        what: &'static str,
        /// Length required by the chain.
        expected: usize,
        /// Length given.
        found: usize,
    },
    /// A joint value passed at run time is NaN or infinite.
    #[error("joint `{joint}` value {value} is not finite")]
    NonFiniteJoint {
        /// The joint.
        joint: String,
        /// The value.
        value: f64,
    },
    /// A target pose passed at run time contains NaN or infinity.
    #[error("target pose is not finite")]
    NonFiniteTarget,
    /// An IK seed lies outside its joint's limits.
    #[error("joint `{joint}` seed {value} outside limits [{lower}, {upper}]")]
    JointOutOfLimits {
        /// The joint.
        joint: String,
        /// The value given (rad or m).
        value: f64,
        /// Lower limit (rad or m).
        lower: f64,
        /// Upper limit (rad or m).
        upper: f64,
    },
    /// An IK option is out of its valid range.
    #[error("IK option `{option}` = {value} is invalid: {reason}")]
    InvalidOption {
        /// Option name.
        option: &'static str,
        /// The value given.
        value: f64,
        /// What is required.
        reason: &'static str,
    },
    /// The IK solver ran out of iterations; the caller's joint vector is unchanged.
    #[error(
        "IK did not converge after {iterations} iterations: position error {position_error:.3e} m, \
         rotation error {rotation_error:.3e} rad"
    )]
    NotConverged {
        /// Iterations performed.
        iterations: usize,
        /// Remaining position error ‖p_target − p‖ at the best iterate (m).
        position_error: f64,
        /// Remaining rotation error, angle of R_target·Rᵀ at the best iterate (rad).
        rotation_error: f64,
    },
}
