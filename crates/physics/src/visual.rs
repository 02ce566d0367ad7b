//! Triangle meshes of the scene's segment and base, for viewers: what the colliders are, in the
//! frame of the body that carries them.

use nalgebra::{Isometry3, Point3};
use rapier3d_f64::prelude::{Cylinder, SharedShape};

use crate::config::SceneConfig;
use crate::geometry::{base_shapes, segment_shapes};

/// The body a [`VisualMesh`] rides on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum VisualBody {
    /// The segment: vertices in the segment frame S ([`SceneState::segment_pose`](crate::SceneState)).
    Segment,
    /// The fixed base: vertices in the base frame B ([`SceneState::base_pose`](crate::SceneState)).
    Base,
}

/// One part of the segment or the base as a triangle mesh (metres, in the frame of
/// [`body`](Self::body)).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct VisualMesh {
    /// What the part is: `segment_body`, `pin_0`/`pin_1`, `segment_pad_0`/`_1`, `bore_0`/`_1`,
    /// `base_pad_0`/`_1` (index 0 at −x, 1 at +x of the body frame, pads at −y / +y).
    pub name: String,
    /// The body whose frame the vertices are in.
    pub body: VisualBody,
    /// Vertex positions (m).
    pub vertices: Vec<[f64; 3]>,
    /// Triangles as indices into `vertices`, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

/// Segments of the circle of a drawn cylinder.
const CYLINDER_SUBDIV: u32 = 48;

/// The meshes of the scene's colliders (pins, pads, the bores' convex wedges, exactly the
/// shapes rapier collides) plus the segment's barrel (`segment_body`: a cylinder of
/// `segment_radius` × `segment_length` behind the mating face, which carries the segment's mass
/// but no collider). A pin's rounded edge (`pin_edge_radius`) is drawn as a plain cylinder of
/// the pin's full radius and length.
pub fn visual_meshes(config: &SceneConfig) -> Vec<VisualMesh> {
    let mut out = Vec::new();
    let body = Cylinder::new(config.segment_length / 2.0, config.segment_radius);
    let to_z = nalgebra::UnitQuaternion::from_axis_angle(
        &nalgebra::Vector3::x_axis(),
        std::f64::consts::FRAC_PI_2,
    );
    let barrel = Isometry3::from_parts(
        nalgebra::Translation3::new(0.0, 0.0, -config.segment_length / 2.0),
        to_z,
    );
    let (v, t) = body.to_trimesh(CYLINDER_SUBDIV);
    out.push(mesh("segment_body", VisualBody::Segment, &barrel, v, t));
    let named = |body: VisualBody, i: usize| match (body, i) {
        (VisualBody::Segment, 0 | 1) => format!("pin_{i}"),
        (VisualBody::Segment, _) => format!("segment_pad_{}", i - 2),
        (VisualBody::Base, 0 | 1) => format!("bore_{i}"),
        (VisualBody::Base, _) => format!("base_pad_{}", i - 2),
    };
    for (b, shapes) in [
        (VisualBody::Segment, segment_shapes(config)),
        (VisualBody::Base, base_shapes(config)),
    ] {
        for (i, (pose, shape)) in shapes.iter().enumerate() {
            shape_meshes(&named(b, i), b, pose, shape, &mut out);
        }
    }
    out
}

fn shape_meshes(
    name: &str,
    body: VisualBody,
    pose: &Isometry3<f64>,
    shape: &SharedShape,
    out: &mut Vec<VisualMesh>,
) {
    if let Some(c) = shape.as_cuboid() {
        let (v, t) = c.to_trimesh();
        out.push(mesh(name, body, pose, v, t));
    } else if let Some(rc) = shape.as_round_cylinder() {
        let c = &rc.inner_shape;
        let full = Cylinder::new(
            c.half_height + rc.border_radius,
            c.radius + rc.border_radius,
        );
        let (v, t) = full.to_trimesh(CYLINDER_SUBDIV);
        out.push(mesh(name, body, pose, v, t));
    } else if let Some(p) = shape.as_convex_polyhedron() {
        let (v, t) = p.to_trimesh();
        out.push(mesh(name, body, pose, v, t));
    } else if let Some(c) = shape.as_compound() {
        // One mesh for the whole compound (the bore's wedges), in the compound's frame.
        let mut all = VisualMesh {
            name: name.to_string(),
            body,
            vertices: Vec::new(),
            triangles: Vec::new(),
        };
        for (part_pose, part) in c.shapes() {
            let mut parts = Vec::new();
            shape_meshes(name, body, &(pose * from_glam(part_pose)), part, &mut parts);
            for m in parts {
                let base = all.vertices.len() as u32;
                all.vertices.extend(m.vertices);
                all.triangles
                    .extend(m.triangles.iter().map(|t| t.map(|i| i + base)));
            }
        }
        out.push(all);
    }
}

fn from_glam(p: &rapier3d_f64::math::Pose) -> Isometry3<f64> {
    crate::geometry::from_pose(p)
}

fn mesh(
    name: &str,
    body: VisualBody,
    pose: &Isometry3<f64>,
    vertices: Vec<rapier3d_f64::math::Vector>,
    triangles: Vec<[u32; 3]>,
) -> VisualMesh {
    VisualMesh {
        name: name.to_string(),
        body,
        vertices: vertices
            .iter()
            .map(|v| {
                let p = pose * Point3::new(v.x, v.y, v.z);
                [p.x, p.y, p.z]
            })
            .collect(),
        triangles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Law: every collider of the scene has a mesh (2 pins, 2 segment pads, 2 bores, 2 base
    /// pads, plus the barrel), every triangle indexes a vertex, and each mesh spans its shape's
    /// extent (a pin reaches `insertion_depth` beyond the face; a bore's wall is `insertion_depth
    /// + relief` deep).
    #[test]
    fn meshes_cover_the_colliders() {
        let cfg = SceneConfig::default();
        let ms = visual_meshes(&cfg);
        let names: Vec<&str> = ms.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "segment_body",
                "pin_0",
                "pin_1",
                "segment_pad_0",
                "segment_pad_1",
                "bore_0",
                "bore_1",
                "base_pad_0",
                "base_pad_1"
            ]
        );
        for m in &ms {
            assert!(!m.triangles.is_empty(), "{}", m.name);
            let n = m.vertices.len() as u32;
            assert!(m.triangles.iter().flatten().all(|&i| i < n), "{}", m.name);
        }
        let zmax = |m: &VisualMesh| m.vertices.iter().map(|v| v[2]).fold(f64::MIN, f64::max);
        let zmin = |m: &VisualMesh| m.vertices.iter().map(|v| v[2]).fold(f64::MAX, f64::min);
        let pin = &ms[1];
        assert!((zmax(pin) - cfg.insertion_depth).abs() < 1e-9);
        assert!(zmin(pin).abs() < 1e-9);
        let x: f64 = pin.vertices.iter().map(|v| v[0]).sum::<f64>() / pin.vertices.len() as f64;
        assert!((x + cfg.pin_offset).abs() < 1e-6, "pin_0 at −x: {x}");
        let bore = &ms[5];
        assert!((zmax(bore) - (cfg.insertion_depth + crate::geometry::BORE_RELIEF)).abs() < 1e-9);
        let body = &ms[0];
        assert!((zmin(body) + cfg.segment_length).abs() < 1e-9 && zmax(body).abs() < 1e-9);
    }
}
