//! The static scene a replay draws: the KR210's links as the URDF's primitives, and the
//! segment's and the base's collider meshes.

use resdock_kinematics::{CollisionShape, RobotModel};
use resdock_physics::{visual_meshes, SceneConfig, VisualMesh};
use serde::Serialize;

use super::episode::pose7;
use crate::error::{ExperimentError, Result};

/// One collision primitive of a URDF link, in the link frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScenePrimitive {
    /// The URDF element's name.
    pub name: String,
    /// `box` (size = half extents), `cylinder` / `capsule` (size = radius, length along z, 0),
    /// `sphere` (size = radius, 0, 0).
    pub kind: &'static str,
    /// See `kind` (m).
    pub size: [f64; 3],
    /// Pose of the primitive in the link frame, `[x, y, z, qx, qy, qz, qw]`.
    pub origin: [f64; 7],
}

/// A link of the arm and its primitives.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneLink {
    /// The URDF link name (`base_link`, `link_1` … `link_6`).
    pub name: String,
    /// Its collision primitives (the URDF has no visual meshes: the primitives are the robot).
    pub parts: Vec<ScenePrimitive>,
}

/// Everything static a replay draws.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayScene {
    /// The arm's links in the order of [`ReplayFrame::links`](super::ReplayFrame).
    pub links: Vec<SceneLink>,
    /// The segment's and the base's parts ([`visual_meshes`]).
    pub meshes: Vec<VisualMesh>,
    /// The pins' offset from the body frame's origin along x (m).
    pub pin_offset_m: f64,
    /// The pin radius (m).
    pub pin_radius_m: f64,
    /// The bore radius (m).
    pub bore_radius_m: f64,
    /// The pins' length beyond the face (m).
    pub insertion_depth_m: f64,
    /// The segment's radius (m).
    pub segment_radius_m: f64,
}

impl ReplayScene {
    /// The scene of a robot model (its chain `base_link → link_6`) and a physics configuration.
    pub fn new(robot: &RobotModel, link_names: &[String], scene: &SceneConfig) -> Result<Self> {
        let mut links = Vec::with_capacity(link_names.len());
        for name in link_names {
            let link = robot.link(name).ok_or_else(|| ExperimentError::Replay {
                reason: format!("the robot model has no link `{name}`"),
            })?;
            let mut parts = Vec::new();
            for (k, c) in link.collisions.iter().enumerate() {
                let (kind, size) = match &c.shape {
                    CollisionShape::Box { half_extents: h } => ("box", [h.x, h.y, h.z]),
                    CollisionShape::Cylinder { radius, length } => {
                        ("cylinder", [*radius, *length, 0.0])
                    }
                    CollisionShape::Sphere { radius } => ("sphere", [*radius, 0.0, 0.0]),
                    CollisionShape::Capsule { radius, length } => {
                        ("capsule", [*radius, *length, 0.0])
                    }
                    other => {
                        return Err(ExperimentError::Replay {
                            reason: format!(
                            "link `{name}` has a collision shape a replay cannot draw: {other:?}"
                        ),
                        })
                    }
                };
                parts.push(ScenePrimitive {
                    name: c.name.clone().unwrap_or_else(|| format!("{name}_{k}")),
                    kind,
                    size,
                    origin: pose7(&c.origin),
                });
            }
            links.push(SceneLink {
                name: name.clone(),
                parts,
            });
        }
        Ok(Self {
            links,
            meshes: visual_meshes(scene),
            pin_offset_m: scene.pin_offset,
            pin_radius_m: scene.pin_radius,
            bore_radius_m: scene.bore_radius(),
            insertion_depth_m: scene.insertion_depth,
            segment_radius_m: scene.segment_radius,
        })
    }

    /// The KR210's scene (the project's URDF, `assets/kr210/kr210_r2700_2.urdf`).
    pub fn kr210(scene: &SceneConfig) -> Result<Self> {
        let robot = resdock_kinematics::kr210_model().map_err(kin)?;
        let chain = resdock_kinematics::kr210().map_err(kin)?;
        let mut names = vec![resdock_kinematics::KR210_BASE.to_string()];
        names.extend(chain.link_names().iter().take(6).cloned());
        Self::new(&robot, &names, scene)
    }
}

fn kin(e: resdock_kinematics::KinematicsError) -> ExperimentError {
    ExperimentError::Replay {
        reason: format!("the KR210 model: {e}"),
    }
}
