//! The immutable robot model: links (inertials, collision primitives) and joints, loaded from
//! URDF with `urdf-rs` and validated once.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::error::{KinematicsError, Result};

/// Kind of a joint, as in URDF.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum JointType {
    /// Rotation about the axis, limited to `[lower, upper]` (rad).
    Revolute,
    /// Rotation about the axis without position limits (rad).
    Continuous,
    /// Translation along the axis, limited to `[lower, upper]` (m).
    Prismatic,
    /// Rigid connection.
    Fixed,
    /// Six free degrees of freedom (not supported in a serial chain).
    Floating,
    /// Planar motion (not supported in a serial chain).
    Planar,
    /// Ball joint (not supported in a serial chain).
    Spherical,
}

impl JointType {
    /// `true` for the one-degree-of-freedom types a [`SerialChain`](crate::SerialChain) moves:
    /// revolute, continuous and prismatic.
    pub fn is_movable(self) -> bool {
        matches!(self, Self::Revolute | Self::Continuous | Self::Prismatic)
    }

    /// The URDF spelling (`"revolute"`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Revolute => "revolute",
            Self::Continuous => "continuous",
            Self::Prismatic => "prismatic",
            Self::Fixed => "fixed",
            Self::Floating => "floating",
            Self::Planar => "planar",
            Self::Spherical => "spherical",
        }
    }
}

/// Position, effort and velocity limits of a joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lowest position (rad for revolute, m for prismatic; `-∞` for continuous and fixed).
    pub lower: f64,
    /// Highest position (rad or m; `+∞` for continuous and fixed).
    pub upper: f64,
    /// Largest torque (N·m) or force (N) the drive may apply.
    pub effort: f64,
    /// Largest speed (rad/s or m/s).
    pub velocity: f64,
}

impl JointLimits {
    /// `true` when `lower ≤ value ≤ upper`.
    pub fn contains(&self, value: f64) -> bool {
        value >= self.lower && value <= self.upper
    }
}

/// A joint of the model.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    /// Joint name from the URDF.
    pub name: String,
    /// Joint type.
    pub joint_type: JointType,
    /// Parent link name.
    pub parent: String,
    /// Child link name.
    pub child: String,
    /// Pose of the joint frame in the parent link frame (parent → joint, metres); at zero joint
    /// position the child link frame coincides with the joint frame.
    pub origin: Isometry3<f64>,
    /// Unit axis of motion in the joint frame (for fixed joints: the URDF value, normalised, or
    /// x when it was zero).
    pub axis: Unit<Vector3<f64>>,
    /// Limits (see [`JointLimits`]).
    pub limits: JointLimits,
}

/// Mass properties of a link.
#[derive(Debug, Clone, PartialEq)]
pub struct Inertial {
    /// Mass (kg); 0 for a massless frame link.
    pub mass: f64,
    /// Pose of the inertial frame (centre of mass, principal or not) in the link frame (m).
    pub origin: Isometry3<f64>,
    /// Symmetric inertia tensor about the centre of mass, expressed in the inertial frame (kg·m²).
    pub inertia: Matrix3<f64>,
}

/// A collision primitive's shape, in its own frame.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum CollisionShape {
    /// Box centred on its frame.
    Box {
        /// Half side lengths along x, y, z (m).
        half_extents: Vector3<f64>,
    },
    /// Cylinder centred on its frame, axis along z.
    Cylinder {
        /// Radius (m).
        radius: f64,
        /// Full length along z (m).
        length: f64,
    },
    /// Sphere centred on its frame.
    Sphere {
        /// Radius (m).
        radius: f64,
    },
    /// Capsule centred on its frame, axis along z (URDF 1.2).
    Capsule {
        /// Radius (m).
        radius: f64,
        /// Length of the cylindrical part along z (m).
        length: f64,
    },
    /// A mesh file reference (kept for completeness; the project's KR210 uses primitives only).
    Mesh {
        /// The file name as written in the URDF.
        filename: String,
        /// Scale per axis.
        scale: Vector3<f64>,
    },
}

/// One collision element of a link.
#[derive(Debug, Clone, PartialEq)]
pub struct Collision {
    /// Optional name from the URDF.
    pub name: Option<String>,
    /// Pose of the primitive's frame in the link frame (m).
    pub origin: Isometry3<f64>,
    /// The primitive.
    pub shape: CollisionShape,
}

/// A link of the model.
#[derive(Debug, Clone, PartialEq)]
pub struct Link {
    /// Link name from the URDF.
    pub name: String,
    /// Mass properties.
    pub inertial: Inertial,
    /// Collision primitives in the link frame.
    pub collisions: Vec<Collision>,
}

/// An immutable, validated robot description: a tree of links connected by joints.
///
/// Invariants established by [`RobotModel::from_urdf_str`]: names are unique, every joint's
/// links exist, every link has at most one parent joint, there is no loop, all numbers are
/// finite, movable joints have a non-zero axis and `lower ≤ upper`.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    name: String,
    links: Vec<Link>,
    joints: Vec<Joint>,
    link_index: HashMap<String, usize>,
    joint_index: HashMap<String, usize>,
    /// For each link, the index of its parent joint.
    parent_joint: Vec<Option<usize>>,
}

fn check_finite(element: &str, field: &'static str, values: &[f64]) -> Result<()> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(&value) => Err(KinematicsError::NonFinite {
            element: element.to_owned(),
            field,
            value,
        }),
        None => Ok(()),
    }
}

fn pose_to_isometry(element: &str, pose: &urdf_rs::Pose) -> Result<Isometry3<f64>> {
    check_finite(element, "origin.xyz", &pose.xyz.0)?;
    check_finite(element, "origin.rpy", &pose.rpy.0)?;
    let [x, y, z] = pose.xyz.0;
    let [r, p, yaw] = pose.rpy.0;
    // URDF rpy: fixed axes X, then Y, then Z: R = Rz(yaw)·Ry(p)·Rx(r).
    Ok(Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, p, yaw),
    ))
}

fn convert_joint(j: &urdf_rs::Joint) -> Result<Joint> {
    let element = format!("joint {}", j.name);
    let joint_type = match j.joint_type {
        urdf_rs::JointType::Revolute => JointType::Revolute,
        urdf_rs::JointType::Continuous => JointType::Continuous,
        urdf_rs::JointType::Prismatic => JointType::Prismatic,
        urdf_rs::JointType::Fixed => JointType::Fixed,
        urdf_rs::JointType::Floating => JointType::Floating,
        urdf_rs::JointType::Planar => JointType::Planar,
        urdf_rs::JointType::Spherical => JointType::Spherical,
    };
    let origin = pose_to_isometry(&element, &j.origin)?;
    let [ax, ay, az] = j.axis.xyz.0;
    check_finite(&element, "axis", &[ax, ay, az])?;
    let raw_axis = Vector3::new(ax, ay, az);
    // Normalised after scaling by the largest component: the square of a huge one (1e308)
    // overflows, and `v / ‖v‖` would then be the zero vector.
    let amax = raw_axis.amax();
    let norm = if amax > 0.0 {
        amax * (raw_axis / amax).norm()
    } else {
        0.0
    };
    let axis = if norm > 1e-9 {
        Unit::new_normalize(raw_axis / amax)
    } else if joint_type.is_movable() {
        return Err(KinematicsError::ZeroAxis {
            joint: j.name.clone(),
            x: ax,
            y: ay,
            z: az,
        });
    } else {
        Vector3::x_axis()
    };
    let l = &j.limit;
    let limits = match joint_type {
        JointType::Revolute | JointType::Prismatic => {
            // NaN is rejected by the parser; ±∞ (URDF 1.2 "no limit") is allowed for positions.
            if l.lower.is_nan() || l.upper.is_nan() {
                return Err(KinematicsError::NonFinite {
                    element,
                    field: "limit",
                    value: f64::NAN,
                });
            }
            if l.lower > l.upper {
                return Err(KinematicsError::InvertedLimits {
                    joint: j.name.clone(),
                    lower: l.lower,
                    upper: l.upper,
                });
            }
            JointLimits {
                lower: l.lower,
                upper: l.upper,
                effort: l.effort,
                velocity: l.velocity,
            }
        }
        _ => JointLimits {
            lower: f64::NEG_INFINITY,
            upper: f64::INFINITY,
            effort: l.effort,
            velocity: l.velocity,
        },
    };
    for (field, value) in [("effort", limits.effort), ("velocity", limits.velocity)] {
        if value.is_nan() {
            return Err(KinematicsError::NonFinite {
                element: element.clone(),
                field,
                value,
            });
        }
        if value < 0.0 {
            return Err(KinematicsError::NegativeValue {
                element: element.clone(),
                field,
                value,
            });
        }
    }
    Ok(Joint {
        name: j.name.clone(),
        joint_type,
        parent: j.parent.link.clone(),
        child: j.child.link.clone(),
        origin,
        axis,
        limits,
    })
}

fn positive(link: &str, shape: &'static str, values: &[f64]) -> Result<()> {
    match values.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
        Some(&value) => Err(KinematicsError::InvalidGeometry {
            link: link.to_owned(),
            shape,
            value,
        }),
        None => Ok(()),
    }
}

fn convert_link(l: &urdf_rs::Link) -> Result<Link> {
    let element = format!("link {}", l.name);
    let i = &l.inertial;
    let mass = i.mass.value;
    check_finite(&element, "mass", &[mass])?;
    if mass < 0.0 {
        return Err(KinematicsError::NegativeValue {
            element,
            field: "mass",
            value: mass,
        });
    }
    let t = &i.inertia;
    check_finite(
        &element,
        "inertia",
        &[t.ixx, t.ixy, t.ixz, t.iyy, t.iyz, t.izz],
    )?;
    let inertia = Matrix3::new(
        t.ixx, t.ixy, t.ixz, //
        t.ixy, t.iyy, t.iyz, //
        t.ixz, t.iyz, t.izz,
    );
    let inertial = Inertial {
        mass,
        origin: pose_to_isometry(&element, &i.origin)?,
        inertia,
    };
    let mut collisions = Vec::with_capacity(l.collision.len());
    for c in &l.collision {
        let shape = match &c.geometry {
            urdf_rs::Geometry::Box { size } => {
                positive(&l.name, "box", &size.0)?;
                CollisionShape::Box {
                    half_extents: Vector3::from(size.0) * 0.5,
                }
            }
            urdf_rs::Geometry::Cylinder { radius, length } => {
                positive(&l.name, "cylinder", &[*radius, *length])?;
                CollisionShape::Cylinder {
                    radius: *radius,
                    length: *length,
                }
            }
            urdf_rs::Geometry::Sphere { radius } => {
                positive(&l.name, "sphere", &[*radius])?;
                CollisionShape::Sphere { radius: *radius }
            }
            urdf_rs::Geometry::Capsule { radius, length } => {
                positive(&l.name, "capsule", &[*radius, *length])?;
                CollisionShape::Capsule {
                    radius: *radius,
                    length: *length,
                }
            }
            urdf_rs::Geometry::Mesh { filename, scale } => {
                let s = scale.map(|s| s.0).unwrap_or([1.0; 3]);
                check_finite(&element, "mesh.scale", &s)?;
                CollisionShape::Mesh {
                    filename: filename.clone(),
                    scale: Vector3::from(s),
                }
            }
        };
        collisions.push(Collision {
            name: c.name.clone(),
            origin: pose_to_isometry(&element, &c.origin)?,
            shape,
        });
    }
    Ok(Link {
        name: l.name.clone(),
        inertial,
        collisions,
    })
}

impl RobotModel {
    /// Parses and validates URDF text.
    ///
    /// # Errors
    /// [`KinematicsError::InvalidUrdf`] for malformed XML/URDF, and the structural and numeric
    /// variants listed on [`RobotModel`]'s invariants.
    pub fn from_urdf_str(urdf: &str) -> Result<Self> {
        let robot = urdf_rs::read_from_string(urdf).map_err(|e| KinematicsError::InvalidUrdf {
            message: e.to_string(),
        })?;
        Self::from_urdf_robot(&robot)
    }

    /// Reads, parses and validates a URDF file.
    ///
    /// # Errors
    /// [`KinematicsError::Io`] when the file cannot be read, otherwise as [`Self::from_urdf_str`].
    pub fn from_urdf_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| KinematicsError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_urdf_str(&text)
    }

    /// Validates an already parsed `urdf-rs` robot.
    ///
    /// # Errors
    /// As [`Self::from_urdf_str`], except for parse errors.
    pub fn from_urdf_robot(robot: &urdf_rs::Robot) -> Result<Self> {
        // urdf-rs reads any root element; a document without links describes no robot.
        if robot.links.is_empty() {
            return Err(KinematicsError::InvalidUrdf {
                message: "no <link> elements (not a robot description)".to_owned(),
            });
        }
        let mut links = Vec::with_capacity(robot.links.len());
        let mut link_index = HashMap::with_capacity(robot.links.len());
        for l in &robot.links {
            if link_index.insert(l.name.clone(), links.len()).is_some() {
                return Err(KinematicsError::DuplicateName {
                    kind: "link",
                    name: l.name.clone(),
                });
            }
            links.push(convert_link(l)?);
        }
        let mut joints = Vec::with_capacity(robot.joints.len());
        let mut joint_index = HashMap::with_capacity(robot.joints.len());
        let mut parent_joint: Vec<Option<usize>> = vec![None; links.len()];
        for j in &robot.joints {
            if joint_index.insert(j.name.clone(), joints.len()).is_some() {
                return Err(KinematicsError::DuplicateName {
                    kind: "joint",
                    name: j.name.clone(),
                });
            }
            let joint = convert_joint(j)?;
            for link in [&joint.parent, &joint.child] {
                if !link_index.contains_key(link) {
                    return Err(KinematicsError::UnknownLink {
                        link: link.clone(),
                        referenced_by: format!("joint {}", joint.name),
                    });
                }
            }
            let child = link_index[&joint.child];
            if let Some(first) = parent_joint[child] {
                return Err(KinematicsError::MultipleParents {
                    link: joint.child.clone(),
                    first: joints_name(&joints, first),
                    second: joint.name.clone(),
                });
            }
            parent_joint[child] = Some(joints.len());
            joints.push(joint);
        }
        // With at most one parent per link, a loop is a parent walk that never reaches a root.
        for start in 0..links.len() {
            let mut link = start;
            let mut steps = 0;
            while let Some(j) = parent_joint[link] {
                link = link_index[&joints[j].parent];
                steps += 1;
                if steps > links.len() {
                    return Err(KinematicsError::KinematicLoop {
                        link: links[start].name.clone(),
                    });
                }
            }
        }
        Ok(Self {
            name: robot.name.clone(),
            links,
            joints,
            link_index,
            joint_index,
            parent_joint,
        })
    }

    /// Robot name from the URDF.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// All links, in URDF order.
    pub fn links(&self) -> &[Link] {
        &self.links
    }

    /// All joints, in URDF order.
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// The link called `name`, if any.
    pub fn link(&self, name: &str) -> Option<&Link> {
        self.link_index.get(name).map(|&i| &self.links[i])
    }

    /// The joint called `name`, if any.
    pub fn joint(&self, name: &str) -> Option<&Joint> {
        self.joint_index.get(name).map(|&i| &self.joints[i])
    }

    /// The joint whose child is `link` (`None` for a root link or an unknown name).
    pub fn parent_joint(&self, link: &str) -> Option<&Joint> {
        let i = *self.link_index.get(link)?;
        self.parent_joint[i].map(|j| &self.joints[j])
    }

    /// The links without a parent joint (a well-formed robot has exactly one).
    pub fn roots(&self) -> impl Iterator<Item = &Link> {
        self.links
            .iter()
            .zip(&self.parent_joint)
            .filter(|(_, p)| p.is_none())
            .map(|(l, _)| l)
    }

    /// Joints from `base` down to `tip`, in order base → tip (all types).
    ///
    /// # Errors
    /// [`KinematicsError::UnknownLink`] for an unknown name, [`KinematicsError::NoPath`] when
    /// `tip` is not `base` or one of its descendants.
    pub fn path(&self, base: &str, tip: &str) -> Result<Vec<&Joint>> {
        for name in [base, tip] {
            if !self.link_index.contains_key(name) {
                return Err(KinematicsError::UnknownLink {
                    link: name.to_owned(),
                    referenced_by: "chain request".to_owned(),
                });
            }
        }
        let mut path = Vec::new();
        let mut link = tip;
        while link != base {
            match self.parent_joint(link) {
                Some(j) => {
                    path.push(j);
                    link = &j.parent;
                }
                None => {
                    return Err(KinematicsError::NoPath {
                        base: base.to_owned(),
                        tip: tip.to_owned(),
                    })
                }
            }
        }
        path.reverse();
        Ok(path)
    }
}

fn joints_name(joints: &[Joint], i: usize) -> String {
    joints[i].name.clone()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chain::SerialChain;
    use crate::kr210::KR210_URDF;
    use proptest::prelude::*;
    use proptest::test_runner::{Config, RngSeed};

    const LIMIT: &str = r#"<limit lower="-1" upper="1" effort="1" velocity="1"/>"#;

    /// A two-link robot with one revolute joint whose pieces the table below replaces.
    fn robot(joint_type: &str, origin: &str, axis: &str, limit: &str, extra: &str) -> String {
        format!(
            r#"<robot name="r"><link name="a"/><link name="b"/>{extra}
               <joint name="j" type="{joint_type}"><parent link="a"/><child link="b"/>
               {origin}{axis}{limit}</joint></robot>"#
        )
    }

    fn load_chain(urdf: &str, base: &str, tip: &str) -> Result<SerialChain> {
        SerialChain::new(&RobotModel::from_urdf_str(urdf)?, base, tip)
    }

    /// (what, URDF text, (base, tip), expected error).
    type Case = (
        &'static str,
        String,
        (&'static str, &'static str),
        fn(&KinematicsError) -> bool,
    );

    /// Each malformed description yields its own typed error naming the culprit.
    #[test]
    fn malformed_urdf_table() {
        let ok_origin = r#"<origin xyz="0 0 1" rpy="0 0 0"/>"#;
        let ok_axis = r#"<axis xyz="0 0 1"/>"#;
        let two_parents = r#"<robot name="r"><link name="a"/><link name="b"/><link name="c"/>
            <joint name="j1" type="fixed"><parent link="a"/><child link="c"/></joint>
            <joint name="j2" type="fixed"><parent link="b"/><child link="c"/></joint></robot>"#;
        let a_loop = r#"<robot name="r"><link name="a"/><link name="b"/>
            <joint name="j1" type="fixed"><parent link="a"/><child link="b"/></joint>
            <joint name="j2" type="fixed"><parent link="b"/><child link="a"/></joint></robot>"#;
        let siblings = r#"<robot name="r"><link name="a"/><link name="b"/><link name="c"/>
            <joint name="j1" type="fixed"><parent link="a"/><child link="b"/></joint>
            <joint name="j2" type="fixed"><parent link="a"/><child link="c"/></joint></robot>"#;
        let cases: Vec<Case> = vec![
            (
                "not xml",
                "<robot name=\"r\"><link name=".into(),
                ("a", "b"),
                |e| matches!(e, KinematicsError::InvalidUrdf { .. }),
            ),
            (
                "unknown parent link",
                robot("revolute", ok_origin, ok_axis, LIMIT, "")
                    .replace("<parent link=\"a\"/>", "<parent link=\"zz\"/>"),
                ("a", "b"),
                |e| matches!(e, KinematicsError::UnknownLink { link, .. } if link == "zz"),
            ),
            (
                "unknown chain link",
                robot("revolute", ok_origin, ok_axis, LIMIT, ""),
                ("a", "nope"),
                |e| matches!(e, KinematicsError::UnknownLink { link, .. } if link == "nope"),
            ),
            (
                "no path (tip above base)",
                robot("revolute", ok_origin, ok_axis, LIMIT, ""),
                ("b", "a"),
                |e| matches!(e, KinematicsError::NoPath { base, tip } if base == "b" && tip == "a"),
            ),
            ("no path (siblings)", siblings.into(), ("b", "c"), |e| {
                matches!(e, KinematicsError::NoPath { .. })
            }),
            ("two parents", two_parents.into(), ("a", "c"), |e| {
                matches!(e, KinematicsError::MultipleParents { link, first, second }
                    if link == "c" && first == "j1" && second == "j2")
            }),
            ("loop", a_loop.into(), ("a", "b"), |e| {
                matches!(e, KinematicsError::KinematicLoop { .. })
            }),
            (
                "floating joint in chain",
                robot("floating", ok_origin, ok_axis, "", ""),
                ("a", "b"),
                |e| {
                    matches!(e, KinematicsError::UnsupportedJoint { joint, joint_type }
                    if joint == "j" && joint_type == "floating")
                },
            ),
            (
                "planar joint in chain",
                robot("planar", ok_origin, ok_axis, "", ""),
                ("a", "b"),
                |e| matches!(e, KinematicsError::UnsupportedJoint { joint_type, .. } if joint_type == "planar"),
            ),
            (
                "lower > upper",
                robot(
                    "revolute",
                    ok_origin,
                    ok_axis,
                    r#"<limit lower="1" upper="-1" effort="1" velocity="1"/>"#,
                    "",
                ),
                ("a", "b"),
                |e| {
                    matches!(e, KinematicsError::InvertedLimits { joint, lower, upper }
                    if joint == "j" && *lower == 1.0 && *upper == -1.0)
                },
            ),
            (
                "nan origin",
                robot("revolute", r#"<origin xyz="nan 0 0"/>"#, ok_axis, LIMIT, ""),
                ("a", "b"),
                |e| matches!(e, KinematicsError::NonFinite { element, field: "origin.xyz", .. } if element == "joint j"),
            ),
            (
                "infinite rpy",
                robot("revolute", r#"<origin rpy="0 inf 0"/>"#, ok_axis, LIMIT, ""),
                ("a", "b"),
                |e| matches!(e, KinematicsError::NonFinite { field: "origin.rpy", value, .. } if value.is_infinite()),
            ),
            (
                "nan axis",
                robot("revolute", ok_origin, r#"<axis xyz="0 NaN 1"/>"#, LIMIT, ""),
                ("a", "b"),
                |e| matches!(e, KinematicsError::NonFinite { field: "axis", .. }),
            ),
            (
                "zero axis",
                robot("revolute", ok_origin, r#"<axis xyz="0 0 0"/>"#, LIMIT, ""),
                ("a", "b"),
                |e| matches!(e, KinematicsError::ZeroAxis { joint, .. } if joint == "j"),
            ),
            (
                "negative effort",
                robot(
                    "revolute",
                    ok_origin,
                    ok_axis,
                    r#"<limit lower="-1" upper="1" effort="-5" velocity="1"/>"#,
                    "",
                ),
                ("a", "b"),
                |e| matches!(e, KinematicsError::NegativeValue { field: "effort", value, .. } if *value == -5.0),
            ),
            (
                "duplicate link",
                robot("revolute", ok_origin, ok_axis, LIMIT, r#"<link name="a"/>"#),
                ("a", "b"),
                |e| matches!(e, KinematicsError::DuplicateName { kind: "link", name } if name == "a"),
            ),
            (
                "infinite mass",
                robot(
                    "revolute",
                    ok_origin,
                    ok_axis,
                    LIMIT,
                    r#"<link name="m"><inertial><mass value="inf"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>"#,
                ),
                ("a", "b"),
                |e| matches!(e, KinematicsError::NonFinite { field: "mass", element, .. } if element == "link m"),
            ),
            (
                "zero box side",
                robot(
                    "revolute",
                    ok_origin,
                    ok_axis,
                    LIMIT,
                    r#"<link name="g"><collision><geometry><box size="1 0 1"/></geometry></collision></link>"#,
                ),
                ("a", "b"),
                |e| matches!(e, KinematicsError::InvalidGeometry { shape: "box", value, .. } if *value == 0.0),
            ),
        ];
        for (what, urdf, (base, tip), expected) in cases {
            match load_chain(&urdf, base, tip) {
                Err(e) => assert!(expected(&e), "{what}: unexpected error {e:?}"),
                Ok(_) => panic!("{what}: loaded without error"),
            }
        }
        // The same template with good values loads (so the table tests the bad value only).
        let good = robot("revolute", ok_origin, ok_axis, LIMIT, "");
        assert_eq!(load_chain(&good, "a", "b").unwrap().dof(), 1);
    }

    /// Error messages name the offending item.
    #[test]
    fn error_messages_name_the_culprit() {
        let e = load_chain(
            &robot("revolute", "", r#"<axis xyz="0 0 0"/>"#, LIMIT, ""),
            "a",
            "b",
        )
        .unwrap_err();
        assert!(e.to_string().contains("joint `j`"), "{e}");
        let e = RobotModel::from_urdf_file("/nonexistent/robot.urdf").unwrap_err();
        assert!(
            matches!(&e, KinematicsError::Io { path, .. } if path == "/nonexistent/robot.urdf")
        );
    }

    /// Collision primitives keep their URDF dimensions (box sizes become half extents).
    #[test]
    fn collision_primitives_are_converted() {
        let m = RobotModel::from_urdf_str(KR210_URDF).unwrap();
        let base = m.link("base_link").unwrap();
        match &base.collisions[0].shape {
            CollisionShape::Box { half_extents } => {
                assert_eq!(*half_extents, Vector3::new(0.42, 0.38, 0.15));
            }
            other => panic!("unexpected {other:?}"),
        }
        assert!((base.collisions[0].origin.translation.vector.z - 0.15).abs() < 1e-15);
        let l6 = m.link("link_6").unwrap();
        assert!(
            matches!(l6.collisions[0].shape, CollisionShape::Cylinder { radius, length }
            if radius == 0.11 && length == 0.105)
        );
        assert_eq!(m.parent_joint("tool0").unwrap().name, "link6-tool0");
        assert!(m.parent_joint("base_link").is_none());
    }

    fn fuzz_config() -> Config {
        Config {
            cases: 64,
            rng_seed: RngSeed::Fixed(7),
            ..Config::default()
        }
    }

    proptest! {
        #![proptest_config(fuzz_config())]
        /// Never a panic: cutting an arbitrary span out of the KR210 URDF gives Ok or a typed error.
        #[test]
        fn truncated_urdf_never_panics(start in 0usize..KR210_URDF.len(), len in 1usize..200) {
            let mut s = KR210_URDF.to_owned();
            let start = (0..=start).rev().find(|&i| s.is_char_boundary(i)).unwrap_or(0);
            let end = ((start + len).min(s.len())..=s.len()).find(|&i| s.is_char_boundary(i)).unwrap();
            s.replace_range(start..end, "");
            let _ = RobotModel::from_urdf_str(&s).and_then(|m| SerialChain::new(&m, "base_link", "tool0"));
        }
    }
}
