//! The docking geometry: frames, the segment's and the base's colliders and mass properties.
//!
//! Frames (all right-handed, metres):
//! - **W** (world) = the robot's `base_link`, z up, gravity along −z.
//! - **B** (base): origin at the centre of the base's mating face, midway between the bores;
//!   z_B = the insertion direction (into the base: world −z at the nominal pose); the bores are
//!   at x_B = ±`pin_offset`. Nominal `B = T(base_position) · Rz(base_yaw) · Ry(π)`; a reset's
//!   offset `Δ` gives `B = B_nominal · Δ` (Δ in the nominal base frame).
//! - **S** (segment): origin at the centre of the segment's mating face, z_S = insertion
//!   direction (along the pins, out of the face), pins at x_S = ±`pin_offset`;
//!   `S = tool0 · T(0, 0, grasp_offset + segment_length)`.
//! - Seated ⇔ S = B, so the goal tool pose is `B · T(0, 0, −(grasp_offset + segment_length))`.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use rapier3d_f64::math::{Pose, Vector};
use rapier3d_f64::prelude::{MassProperties, SharedShape};

use crate::config::SceneConfig;

/// Converts a nalgebra isometry to rapier's glam pose.
pub(crate) fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion().coords; // (i, j, k, w)
    Pose::from_parts(
        Vector::new(t.x, t.y, t.z),
        rapier3d_f64::glamx::DQuat::from_xyzw(q.x, q.y, q.z, q.w),
    )
}

/// Converts rapier's glam pose to a nalgebra isometry.
pub(crate) fn from_pose(p: &Pose) -> Isometry3<f64> {
    let t = p.translation;
    let r = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x, t.y, t.z),
        UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(r.w, r.x, r.y, r.z)),
    )
}

/// glam vector → nalgebra vector.
pub(crate) fn to_na(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

/// nalgebra vector → glam vector.
pub(crate) fn to_glam(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x, v.y, v.z)
}

/// Nominal pose of the base frame B in the world (see the module docs).
pub fn nominal_base_pose(config: &SceneConfig) -> Isometry3<f64> {
    let [x, y, z] = config.base_position;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), config.base_yaw)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI),
    )
}

/// Pose of the segment frame S in the tool0 frame (the grasp).
pub fn tool_to_segment(config: &SceneConfig) -> Isometry3<f64> {
    Isometry3::translation(0.0, 0.0, config.tool_to_face())
}

/// Half extents of the landing pads on the segment's face (m).
pub(crate) const SEGMENT_PAD_HALF: [f64; 3] = [0.03, 0.03, 0.005];
/// Half extents of the landing pads on the base's face (m).
pub(crate) const BASE_PAD_HALF: [f64; 3] = [0.06, 0.06, 0.01];
/// Distance of the landing pads from the axis, along y (m).
pub(crate) const PAD_OFFSET: f64 = 0.35;
/// Radial wall thickness of each bore bushing (m).
pub(crate) const BORE_WALL: f64 = 0.025;
/// Extra bore depth beyond the insertion depth, so pins never bottom out (m).
pub(crate) const BORE_RELIEF: f64 = 0.010;

/// The segment's centre of mass in S: the barrel's middle, `(0, 0, −L/2)` (m).
pub fn segment_com_in_s(config: &SceneConfig) -> Vector3<f64> {
    Vector3::new(0.0, 0.0, -config.segment_length / 2.0)
}

/// The segment's principal moments of inertia about its centre of mass, along S's axes: a
/// thin-walled barrel of radius R and length L, `I_zz = m R²`, `I_xx = I_yy = m (R²/2 + L²/12)`
/// (kg·m²).
pub(crate) fn segment_principal_inertia(config: &SceneConfig) -> Vector3<f64> {
    let m = config.segment_mass;
    let r = config.segment_radius;
    let l = config.segment_length;
    let ixx = m * (r * r / 2.0 + l * l / 12.0);
    Vector3::new(ixx, ixx, m * r * r)
}

/// Mass properties of the segment in S: the barrel occupying z_S ∈ [−L, 0], centre of mass
/// [`segment_com_in_s`], moments [`segment_principal_inertia`].
pub(crate) fn segment_mass_properties(config: &SceneConfig) -> MassProperties {
    let com = segment_com_in_s(config);
    let i = segment_principal_inertia(config);
    MassProperties::new(
        Vector::new(com.x, com.y, com.z),
        config.segment_mass,
        Vector::new(i.x, i.y, i.z),
    )
}

/// The segment's colliders, each with its pose in S: two rounded pins (axis z_S, protruding
/// `insertion_depth` beyond the face) and two landing pads on the face.
pub(crate) fn segment_shapes(config: &SceneConfig) -> Vec<(Isometry3<f64>, SharedShape)> {
    let h = config.insertion_depth / 2.0;
    let b = config.pin_edge_radius;
    // parry cylinders run along their local y axis; Rx(π/2) turns y into z.
    let to_z = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
    let mut shapes = Vec::with_capacity(4);
    for sx in [-1.0, 1.0] {
        shapes.push((
            Isometry3::from_parts(Translation3::new(sx * config.pin_offset, 0.0, h), to_z),
            SharedShape::round_cylinder(h - b, config.pin_radius - b, b),
        ));
    }
    let [px, py, pz] = SEGMENT_PAD_HALF;
    for sy in [-1.0, 1.0] {
        shapes.push((
            Isometry3::translation(0.0, sy * PAD_OFFSET, -pz),
            SharedShape::cuboid(px, py, pz),
        ));
    }
    shapes
}

/// One bore as a compound of `bore_wedges` convex wedges around the z_B axis (pose of the
/// compound: the bore centre on the face). The wall's flat facets are at exactly
/// `bore_radius` from the axis; the top `chamfer` of the wall is cut at 45°.
pub(crate) fn bore_shape(config: &SceneConfig) -> SharedShape {
    let n = config.bore_wedges;
    let half = std::f64::consts::PI / n as f64;
    // Vertices at r / cos(π/n) put the facet mid-lines at r.
    let k = 1.0 / half.cos();
    let rb = config.bore_radius();
    let c = config.chamfer;
    let depth = config.insertion_depth + BORE_RELIEF;
    let mut profile: Vec<(f64, f64)> = vec![(rb * k, depth)];
    if c > 1e-6 {
        profile.push((rb * k, c));
        profile.push(((rb + c) * k, 0.0));
    } else {
        profile.push((rb * k, 0.0));
    }
    profile.push(((rb + c + BORE_WALL) * k, 0.0));
    profile.push(((rb + c + BORE_WALL) * k, depth));
    let mut parts = Vec::with_capacity(n);
    for i in 0..n {
        let mut pts = Vec::with_capacity(profile.len() * 2);
        for theta in [2.0 * half * i as f64, 2.0 * half * (i + 1) as f64] {
            let (s, co) = theta.sin_cos();
            for &(r, z) in &profile {
                pts.push(Vector::new(r * co, r * s, z));
            }
        }
        if let Some(w) = SharedShape::convex_hull(&pts) {
            parts.push((Pose::IDENTITY, w));
        }
    }
    SharedShape::compound(parts)
}

/// The base's colliders with their poses in B: the two bores and two landing pads whose top
/// faces are the mating face z_B = 0.
pub(crate) fn base_shapes(config: &SceneConfig) -> Vec<(Isometry3<f64>, SharedShape)> {
    let bore = bore_shape(config);
    let mut shapes = Vec::with_capacity(4);
    for sx in [-1.0, 1.0] {
        shapes.push((
            Isometry3::translation(sx * config.pin_offset, 0.0, 0.0),
            bore.clone(),
        ));
    }
    let [px, py, pz] = BASE_PAD_HALF;
    for sy in [-1.0, 1.0] {
        shapes.push((
            Isometry3::translation(0.0, sy * PAD_OFFSET, pz),
            SharedShape::cuboid(px, py, pz),
        ));
    }
    shapes
}

/// URDF inertial (mass, COM frame, inertia in that frame) → rapier mass properties in the
/// link frame, further moved by `link_to_body` (the pose of the link in the rapier body frame).
pub(crate) fn inertial_mass_properties(
    mass: f64,
    origin: &Isometry3<f64>,
    inertia: &Matrix3<f64>,
    link_to_body: &Isometry3<f64>,
) -> MassProperties {
    let pose = link_to_body * origin;
    let r = pose.rotation.to_rotation_matrix().into_inner();
    let i = r * inertia * r.transpose();
    let m = rapier3d_f64::math::Matrix::from_cols_array(&[
        i[(0, 0)],
        i[(1, 0)],
        i[(2, 0)],
        i[(0, 1)],
        i[(1, 1)],
        i[(2, 1)],
        i[(0, 2)],
        i[(1, 2)],
        i[(2, 2)],
    ]);
    MassProperties::with_inertia_matrix(to_glam(&pose.translation.vector), mass, m)
}
