//! The wrist wrench: what a force/torque sensor between the flange and the segment reads.
//!
//! The segment is welded into link_6, so the load it puts on the flange is the reaction of that
//! weld, found from the segment's own Newton–Euler equations (the simulation's joint reaction,
//! not a second model): with `m`, `I` (world), centre of mass `c`, its acceleration `a` and
//! angular velocity / acceleration `ω`, `α`, gravity `g` and the net contact wrench `(F_c, τ_c)`
//! on the segment (τ_c about `c`), the flange pushes on the segment with
//!
//! ```text
//! F_f = m·a − m·g − F_c,        τ_f(c) = I·α + ω × (I·ω) − τ_c
//! ```
//!
//! and the sensor reads the opposite, the segment's load on the flange, about the tool0 origin
//! `p`: `F_s = −F_f`, `τ_s(p) = −(τ_f(c) + (c − p) × F_f)`. Hanging at rest this is the weight
//! `m·g` and its lever-arm torque `(c − p) × m·g`; the real gravity acts in it whatever the
//! scene's gravity modelling ([`RobotGravity`](crate::RobotGravity), the payload feed-forward),
//! since a real sensor weighs the tool whether or not the drives feed its weight forward.
//!
//! The accelerations are the substep's velocity change over its length, `Δv/Δt`: exactly the
//! acceleration the integrator applied (semi-implicit Euler), so the reading obeys the impulse
//! law over any window: `Σ (F_s − m·g + …) Δt` balances the momentum the segment gained.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

/// A force and a torque (N, N·m) in one frame, the torque about that frame's origin.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Wrench {
    /// Force (N).
    pub force: Vector3<f64>,
    /// Torque about the frame's origin (N·m).
    pub torque: Vector3<f64>,
}

impl Wrench {
    /// The same wrench expressed in the axes of `frame` (a pose in the wrench's current frame,
    /// sharing its origin): both vectors rotated by `frame⁻¹`. The torque's reference point is
    /// unchanged (the frames share it).
    pub fn rotated_into(&self, frame: &Isometry3<f64>) -> Self {
        let r = frame.rotation.inverse();
        Self {
            force: r * self.force,
            torque: r * self.torque,
        }
    }

    /// The wrench as `[F_x, F_y, F_z, τ_x, τ_y, τ_z]`.
    pub fn to_array(&self) -> [f64; 6] {
        [
            self.force.x,
            self.force.y,
            self.force.z,
            self.torque.x,
            self.torque.y,
            self.torque.z,
        ]
    }
}

/// The segment's rigid-body motion at one instant, at its centre of mass (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SegmentMotion {
    /// Centre of mass (m).
    pub com: Point3<f64>,
    /// Velocity of the centre of mass (m/s).
    pub linvel: Vector3<f64>,
    /// Angular velocity (rad/s).
    pub angvel: Vector3<f64>,
}

impl SegmentMotion {
    /// A placeholder before the first measurement (origin, at rest).
    pub(crate) fn at_rest() -> Self {
        Self {
            com: Point3::origin(),
            linvel: Vector3::zeros(),
            angvel: Vector3::zeros(),
        }
    }
}

/// The segment's inertial data for the sensor equations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SegmentInertia {
    /// Mass (kg).
    pub mass: f64,
    /// Inertia tensor about the centre of mass, world axes (kg·m²).
    pub inertia: Matrix3<f64>,
}

/// The sensor's reading ([module docs](self)): the segment's load on the flange about
/// `sensor_origin`, in world axes.
///
/// `linacc`, `angacc` are the centre of mass's acceleration and the angular acceleration,
/// `gravity` the gravitational acceleration vector, `contact` the net contact wrench on the
/// segment with its torque about `contact_origin`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn sensor_wrench(
    body: &SegmentInertia,
    motion: &SegmentMotion,
    linacc: &Vector3<f64>,
    angacc: &Vector3<f64>,
    gravity: &Vector3<f64>,
    contact: &Wrench,
    contact_origin: &Point3<f64>,
    sensor_origin: &Point3<f64>,
) -> Wrench {
    let c = motion.com;
    let m = body.mass;
    let w = motion.angvel;
    let tau_c_com = contact.torque + (contact_origin - c).cross(&contact.force);
    let f_flange = m * linacc - m * gravity - contact.force;
    let tau_flange_com = body.inertia * angacc + w.cross(&(body.inertia * w)) - tau_c_com;
    Wrench {
        force: -f_flange,
        torque: -(tau_flange_com + (c - sensor_origin).cross(&f_flange)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn body() -> SegmentInertia {
        SegmentInertia {
            mass: 150.0,
            inertia: Matrix3::from_diagonal(&Vector3::new(40.0, 40.0, 30.0)),
        }
    }

    fn at_rest(com: Point3<f64>) -> SegmentMotion {
        SegmentMotion {
            com,
            linvel: Vector3::zeros(),
            angvel: Vector3::zeros(),
        }
    }

    /// At rest without contact the sensor reads the weight and its lever-arm torque.
    #[test]
    fn static_reading_is_weight_and_lever_torque() {
        let g = Vector3::new(0.0, 0.0, -9.81);
        let com = Point3::new(0.3, -0.2, 1.0);
        let p = Point3::new(0.0, 0.0, 1.5);
        let w = sensor_wrench(
            &body(),
            &at_rest(com),
            &Vector3::zeros(),
            &Vector3::zeros(),
            &g,
            &Wrench::default(),
            &p,
            &p,
        );
        assert!((w.force - 150.0 * g).norm() < 1e-9);
        assert!((w.torque - (com - p).cross(&(150.0 * g))).norm() < 1e-9);
    }

    proptest! {
        /// The reading is a wrench: moving the sensor origin by `d` changes only the torque,
        /// by `−d × F` (the law of the moment's transport).
        #[test]
        fn torque_transports_with_the_origin(
            ax in -5.0..5.0f64, ay in -5.0..5.0f64, az in -5.0..5.0f64,
            wx in -1.0..1.0f64, wz in -1.0..1.0f64,
            fx in -1e3..1e3f64, fz in -1e3..1e3f64,
            dx in -1.0..1.0f64, dy in -1.0..1.0f64,
        ) {
            let motion = SegmentMotion {
                com: Point3::new(0.1, 0.2, 0.3),
                linvel: Vector3::zeros(),
                angvel: Vector3::new(wx, 0.2, wz),
            };
            let contact = Wrench { force: Vector3::new(fx, 10.0, fz), torque: Vector3::new(1.0, -2.0, 3.0) };
            let origin = Point3::new(0.0, 0.0, 0.5);
            let read = |p: &Point3<f64>| sensor_wrench(
                &body(), &motion, &Vector3::new(ax, ay, az), &Vector3::new(0.3, -0.1, 0.2),
                &Vector3::new(0.0, 0.0, -9.81), &contact, &origin, p,
            );
            let p0 = Point3::new(0.0, 0.0, 1.0);
            let d = Vector3::new(dx, dy, 0.25);
            let (a, b) = (read(&p0), read(&(p0 + d)));
            prop_assert!((a.force - b.force).norm() < 1e-9);
            prop_assert!((b.torque - (a.torque - d.cross(&a.force))).norm() < 1e-6);
        }

        /// The segment's equations balance: sensor load + its reaction's absence — the flange
        /// force `−F_s`, gravity and contact — accelerate the mass: `−F_s + m g + F_c = m a`.
        #[test]
        fn newton_balances(ax in -5.0..5.0f64, az in -5.0..5.0f64, fx in -1e3..1e3f64) {
            let g = Vector3::new(0.0, 0.0, -9.81);
            let a = Vector3::new(ax, 0.5, az);
            let contact = Wrench { force: Vector3::new(fx, 0.0, 200.0), torque: Vector3::zeros() };
            let c = Point3::new(0.0, 0.0, 1.0);
            let w = sensor_wrench(&body(), &at_rest(c), &a, &Vector3::zeros(), &g, &contact, &c, &c);
            prop_assert!(((-w.force + 150.0 * g + contact.force) - 150.0 * a).norm() < 1e-8);
        }
    }

    /// Rotating into a frame keeps the norms and undoes the frame's rotation.
    #[test]
    fn rotated_into_undoes_the_frame() {
        let frame = Isometry3::new(Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.3, -0.5, 1.1));
        let local = Wrench {
            force: Vector3::new(1.0, 2.0, 3.0),
            torque: Vector3::new(-4.0, 5.0, 0.5),
        };
        let world = Wrench {
            force: frame.rotation * local.force,
            torque: frame.rotation * local.torque,
        };
        let back = world.rotated_into(&frame);
        assert!((back.force - local.force).norm() < 1e-12);
        assert!((back.torque - local.torque).norm() < 1e-12);
    }
}
