//! Fidelity tests of the docking scene. Each states the law it checks.

use nalgebra::{Isometry3, Translation3, Vector3};

use crate::testutil::*;
use crate::*;

fn pre_dock(scene: &mut DockingScene, height: f64) -> [f64; 6] {
    scene
        .reset(&ResetSpec {
            q: DOWN_SEED,
            base_offset: Isometry3::identity(),
        })
        .unwrap();
    let s = scene.state();
    ik(
        scene.chain(),
        &DOWN_SEED,
        &approach_pose(&s, height, Vector3::zeros()),
    )
}

/// Hold: with targets = the initial pose and no contact, the PD drives keep the segment
/// within 0.5 mm of where it started for 2 s (static sag under 150 kg included).
#[test]
fn hold_drifts_less_than_half_a_millimetre() {
    let mut sc = scene(SceneConfig::default());
    let q = pre_dock(&mut sc, 0.2);
    sc.reset(&ResetSpec {
        q,
        base_offset: Isometry3::identity(),
    })
    .unwrap();
    let p0 = sc.state().segment_pose.translation.vector;
    let mut worst: f64 = 0.0;
    for _ in 0..240 {
        sc.step().unwrap();
        let s = sc.state();
        worst = worst.max((s.segment_pose.translation.vector - p0).norm());
        assert_eq!(s.contact_count, 0, "no contact 200 mm above the seat");
    }
    assert!(worst < 0.5e-3, "drift {worst} m");
    assert!(
        worst > 0.0,
        "the segment's weight must sag the drives a little"
    );
}

/// Tracking: a 0.05 rad target step on each of joints 1, 2, 3 and 5 settles to within 2 % of
/// the step in ≤ 0.5 s and overshoots by less than 10 % (a well-damped second-order drive).
#[test]
fn joint_step_settles_without_overshoot() {
    let mut sc = scene(SceneConfig::default());
    let q0 = pre_dock(&mut sc, 0.25);
    for joint in [0, 1, 2, 4] {
        sc.reset(&ResetSpec {
            q: q0,
            base_offset: Isometry3::identity(),
        })
        .unwrap();
        let start = sc.state().q[joint];
        let step = 0.05;
        let mut target = q0;
        target[joint] += step;
        sc.set_joint_targets(&target).unwrap();
        let mut overshoot: f64 = 0.0;
        let mut settled_at = None;
        for k in 1..=120 {
            sc.step().unwrap();
            let s = sc.state();
            let frac = (s.q[joint] - start) / step;
            overshoot = overshoot.max(frac - 1.0);
            if (frac - 1.0).abs() <= 0.02 {
                settled_at.get_or_insert(k);
            } else {
                settled_at = None;
            }
        }
        let k = settled_at.unwrap_or_else(|| panic!("joint {} never settled", joint + 1));
        assert!(
            k as f64 * SUBSTEP_DT <= 0.5,
            "joint {} settled after {} s",
            joint + 1,
            k as f64 * SUBSTEP_DT
        );
        assert!(
            overshoot < 0.10,
            "joint {} overshoot {overshoot}",
            joint + 1
        );
    }
}

/// Aligned insertion: a straight IK trajectory along the insertion axis seats the segment
/// within 1 mm of the goal with less than 0.5 mm penetration, and the seat pushes back
/// (contact force along −z_B, i.e. up) once seated.
#[test]
fn aligned_insertion_seats_the_segment() {
    let mut sc = scene(SceneConfig::default());
    let r = insert(
        &mut sc,
        Isometry3::identity(),
        Vector3::zeros(),
        0.1,
        0.001,
        0.05,
        0.3,
    );
    let s = r.last;
    let err = s.segment_in_base().translation.vector.norm();
    assert!(err < 1e-3, "seat error {err} m");
    assert!(
        r.max_penetration < 0.5e-3,
        "penetration {}",
        r.max_penetration
    );
    assert!(s.contact_count > 0);
    let up = s.base_pose.rotation * -Vector3::z();
    assert!(
        s.contact_force.dot(&up) > 100.0,
        "seat reaction {:?}",
        s.contact_force
    );
}

/// Blocked: with a lateral offset of 3 × clearance (along y_B, normal to the arm's plane) the
/// pin lands on the bore's rim: the segment stops above the seat (no tunnelling) and feels a
/// non-zero contact force. (Along x_B the saturated vertical push deflects the arm in its own
/// plane by ≈2 mm and the pins slide in: a real effect of joint-space compliance.)
#[test]
fn offset_of_three_clearances_is_blocked() {
    let cfg = SceneConfig::default();
    let e = 3.0 * cfg.clearance;
    let mut sc = scene(cfg);
    let r = insert(
        &mut sc,
        Isometry3::identity(),
        Vector3::new(0.0, e, 0.0),
        0.1,
        0.001,
        0.05,
        0.3,
    );
    let s = r.last;
    assert!(
        s.seat_gap() > 0.5 * sc.config().insertion_depth,
        "gap {} m: the pin went in",
        s.seat_gap()
    );
    assert!(
        s.contact_force.norm() > 100.0,
        "contact force {:?}",
        s.contact_force
    );
    assert!(
        r.max_penetration < 1e-3,
        "penetration {}",
        r.max_penetration
    );
}

/// Clearance sweep: aligned seating works at 0.5, 1 and 2 mm radial clearance.
#[test]
fn aligned_seating_across_clearances() {
    for clearance in [0.5e-3, 1.0e-3, 2.0e-3] {
        let mut sc = scene(SceneConfig {
            clearance,
            ..Default::default()
        });
        let r = insert(
            &mut sc,
            Isometry3::identity(),
            Vector3::zeros(),
            0.08,
            0.001,
            0.06,
            0.2,
        );
        let err = r.last.segment_in_base().translation.vector.norm();
        assert!(err < 1e-3, "clearance {clearance}: seat error {err}");
        assert!(
            r.max_penetration < 0.5e-3,
            "clearance {clearance}: penetration {}",
            r.max_penetration
        );
    }
}

/// The base offset moves the goal with it: seating works against a base shifted by 20 mm and
/// turned by 2° (goal_ee_pose · grasp = base pose).
#[test]
fn offset_base_moves_the_goal() {
    let mut sc = scene(SceneConfig::default());
    let off = Isometry3::from_parts(
        Translation3::new(0.02, -0.015, 0.0),
        nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, 2f64.to_radians()),
    );
    let r = insert(&mut sc, off, Vector3::zeros(), 0.1, 0.001, 0.05, 0.2);
    let s = r.last;
    let law = (s.goal_ee_pose * tool_to_segment(sc.config())).inverse() * s.base_pose;
    assert!(law.translation.vector.norm() < 1e-12 && law.rotation.angle() < 1e-12);
    assert!(s.segment_in_base().translation.vector.norm() < 1e-3);
}

/// Determinism: two runs of the same reset and target script give bit-identical states.
#[test]
fn same_script_same_states() {
    let run = || {
        let mut sc = scene(SceneConfig::default());
        let r = insert(
            &mut sc,
            Isometry3::identity(),
            Vector3::new(0.4e-3, 0.0, 0.0),
            0.03,
            0.001,
            0.05,
            0.1,
        );
        r.last
    };
    let a = run();
    let b = run();
    assert_eq!(a, b);
    assert!(
        a.contact_count > 0,
        "the script must reach contact to be a meaningful check"
    );
}

/// The patched rapier's fixed-size six-DoF path (`vendor/rapier3d-f64/PATCH.md`) is the
/// generic path to the bit: the same scripted insertions, aligned, sliding in from 0.4 mm off
/// and blocked on the rim at three clearances off, on a rotated and shifted base, end in the
/// same state, penetration and force whichever path builds the Jacobians and mass matrices
/// and solves the contact and joint rows. Any difference in one number would grow over the
/// thousands of contact substeps.
#[test]
fn six_dof_path_matches_the_generic_path_to_the_bit() {
    let cfg = SceneConfig::default();
    let offset = Isometry3::from_parts(
        Translation3::new(0.004, -0.003, 0.002),
        nalgebra::UnitQuaternion::from_euler_angles(0.01, -0.008, 0.02),
    );
    let scripts = [
        (Isometry3::identity(), Vector3::zeros(), 0.1),
        (Isometry3::identity(), Vector3::new(0.4e-3, 0.0, 0.0), 0.03),
        (offset, Vector3::new(0.0, 3.0 * cfg.clearance, 0.0), 0.05),
    ];
    for (base_offset, lateral, start) in scripts {
        let run = |generic: bool| {
            rapier3d_f64::dynamics::set_generic_six_dof_path(generic);
            let mut sc = scene(cfg.clone());
            let r = insert(&mut sc, base_offset, lateral, start, 0.001, 0.05, 0.2);
            rapier3d_f64::dynamics::set_generic_six_dof_path(false);
            r
        };
        let (fast, generic) = (run(false), run(true));
        assert!(fast.last.contact_count > 0, "the script must reach contact");
        assert_eq!(fast.last, generic.last, "lateral {lateral:?}");
        assert_eq!(fast.max_penetration, generic.max_penetration);
        assert_eq!(fast.max_force, generic.max_force);
    }
}

/// Faults: NaN targets, targets beyond the limits, a bad reset and a config out of range are
/// typed errors that leave the scene usable.
#[test]
fn bad_inputs_are_typed_errors() {
    let mut sc = scene(SceneConfig::default());
    let before = sc.joint_targets();
    let mut t = before;
    t[2] = f64::NAN;
    assert!(matches!(
        sc.set_joint_targets(&t),
        Err(PhysicsError::NonFinite { joint: 2, .. })
    ));
    let mut t = before;
    t[1] = 3.0;
    assert!(matches!(
        sc.set_joint_targets(&t),
        Err(PhysicsError::OutOfLimits { joint: 1, .. })
    ));
    assert_eq!(
        sc.joint_targets(),
        before,
        "a rejected target leaves the old one"
    );
    assert!(sc.set_joint_targets_clamped(&t).unwrap());
    assert_eq!(sc.joint_targets()[1], sc.joint_limits()[1].1);
    let bad = ResetSpec {
        q: [0.0; 6],
        base_offset: Isometry3::identity(),
    }; // joint_2 = 0 is outside its range
    assert!(matches!(
        sc.reset(&bad),
        Err(PhysicsError::OutOfLimits { joint: 1, .. })
    ));
    let far = ResetSpec {
        base_offset: Isometry3::translation(0.5, 0.0, 0.0),
        ..Default::default()
    };
    assert!(matches!(
        sc.reset(&far),
        Err(PhysicsError::BaseOffsetTooLarge { .. })
    ));
    for cfg in [
        SceneConfig {
            clearance: 0.1e-3,
            ..Default::default()
        },
        SceneConfig {
            clearance: 6e-3,
            ..Default::default()
        },
        SceneConfig {
            segment_mass: 300.0,
            ..Default::default()
        },
        SceneConfig {
            solver_iterations: 0,
            ..Default::default()
        },
        SceneConfig {
            friction: f64::NAN,
            ..Default::default()
        },
    ] {
        let e = DockingScene::new(&resdock_kinematics::kr210_model().unwrap(), cfg).unwrap_err();
        assert!(matches!(e, PhysicsError::InvalidConfig { .. }), "{e}");
    }
    sc.step().unwrap();
}

/// A runtime fault (here: the segment rammed 40 mm into the base by drives ten times stronger
/// than the KR210's, against a 0.5 mm penetration bound) is reported as `Fault`, after which stepping needs a reset.
#[test]
fn deep_penetration_is_a_fault() {
    let mut sc = scene(SceneConfig {
        fault_penetration: 0.5e-3,
        effort_scale: 10.0,
        ..Default::default()
    });
    let q = pre_dock(&mut sc, 0.003);
    sc.reset(&ResetSpec {
        q,
        base_offset: Isometry3::identity(),
    })
    .unwrap();
    let s = sc.state();
    let deep = ik(sc.chain(), &q, &approach_pose(&s, -0.04, Vector3::zeros()));
    sc.set_joint_targets(&deep).unwrap();
    let mut fault = None;
    for _ in 0..120 {
        if let Err(e) = sc.step() {
            fault = Some(e);
            break;
        }
    }
    match fault {
        Some(PhysicsError::Fault {
            kind: FaultKind::Penetration { depth, bound },
            ..
        }) => assert!(depth > bound),
        other => panic!("expected a penetration fault, got {other:?}"),
    }
    assert!(sc.is_faulted());
    assert!(matches!(sc.step(), Err(PhysicsError::NeedsReset)));
    sc.reset(&ResetSpec {
        q,
        base_offset: Isometry3::identity(),
    })
    .unwrap();
    sc.step().unwrap();
}

/// Lead-in: lateral offsets larger than the clearance but inside the mouth's capture range
/// (clearance + chamfer + pin edge radius = 2.75 mm) are guided in by the 45° chamfer: the
/// segment seats, and while it slides in the wall pushes it back toward the axis (−y_B).
#[test]
fn chamfer_guides_offsets_inside_the_capture_range() {
    for e in [1.5e-3, 2.5e-3] {
        let mut sc = scene(SceneConfig::default());
        let r = insert(
            &mut sc,
            Isometry3::identity(),
            Vector3::new(0.0, e, 0.0),
            0.07,
            0.001,
            0.05,
            0.3,
        );
        let s = r.last;
        assert!(
            s.seat_gap().abs() < 1e-3,
            "offset {e}: gap {}",
            s.seat_gap()
        );
        let y_b = s.base_pose.rotation * Vector3::y();
        assert!(
            s.contact_force.dot(&y_b) < -100.0,
            "offset {e}: wall force {:?}",
            s.contact_force
        );
        assert!(
            r.max_penetration < 0.5e-3,
            "offset {e}: penetration {}",
            r.max_penetration
        );
    }
}

mod laws {
    use super::*;
    use crate::geometry::{from_pose, to_pose};
    use proptest::prelude::*;

    fn limits() -> [(f64, f64); 6] {
        scene(SceneConfig::default()).joint_limits()
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

        /// nalgebra ↔ glam pose conversion is an exact round trip.
        #[test]
        fn pose_conversion_round_trips(x in -3.0..3.0f64, y in -3.0..3.0f64, z in -3.0..3.0f64,
                                       r in -3.0..3.0f64, p in -1.5..1.5f64, w in -3.0..3.0f64) {
            let iso = Isometry3::from_parts(Translation3::new(x, y, z),
                nalgebra::UnitQuaternion::from_euler_angles(r, p, w));
            let back = from_pose(&to_pose(&iso));
            prop_assert!((back.translation.vector - iso.translation.vector).norm() < 1e-15);
            prop_assert!(back.rotation.angle_to(&iso.rotation) < 1e-12);
        }

        /// After a reset at any in-limit q the multibody's tool0 equals the kinematics FK, the
        /// reported q equals the requested one, and the segment sits at tool0 · grasp.
        #[test]
        fn reset_pose_matches_forward_kinematics(u in proptest::array::uniform6(0.05..0.95f64)) {
            let lim = limits();
            let q: [f64; 6] = std::array::from_fn(|i| lim[i].0 + u[i] * (lim[i].1 - lim[i].0));
            let mut sc = scene(SceneConfig::default());
            sc.reset(&ResetSpec { q, base_offset: Isometry3::identity() }).unwrap();
            let s = sc.state();
            let fk = sc.chain().tip_pose(&q).unwrap();
            prop_assert!((s.ee_pose.translation.vector - fk.translation.vector).norm() < 1e-9);
            prop_assert!(s.ee_pose.rotation.angle_to(&fk.rotation) < 1e-9);
            for (a, b) in s.q.iter().zip(&q) { prop_assert!((a - b).abs() < 1e-12); }
            let seg = s.ee_pose * tool_to_segment(sc.config());
            prop_assert!((seg.translation.vector - s.segment_pose.translation.vector).norm() < 1e-9);
        }

        /// Out-of-range clearances are rejected, in-range ones accepted.
        #[test]
        fn clearance_range_is_enforced(c in 0.0..8e-3f64) {
            let ok = SceneConfig { clearance: c, ..Default::default() }.validate().is_ok();
            prop_assert_eq!(ok, (0.2e-3..=5e-3).contains(&c));
        }
    }
}

/// Speculative distance: at rest it is the floor `prediction_distance`; while the segment
/// moves it is the floor plus `prediction_lookahead` substeps of travel at the colliders'
/// speed bound `|v| + |ω| r`, so it covers at least two substeps of the pins' motion.
#[test]
fn speculative_distance_grows_with_the_segment_speed() {
    let cfg = SceneConfig::default();
    let mut sc = scene(cfg.clone());
    let q = pre_dock(&mut sc, 0.2);
    sc.reset(&ResetSpec {
        q,
        base_offset: Isometry3::identity(),
    })
    .unwrap();
    sc.step().unwrap();
    let floor = sc
        .world
        .integration_parameters
        .normalized_prediction_distance;
    assert!(
        (floor - cfg.prediction_distance).abs() < 1e-6,
        "at rest: {floor}"
    );
    // A joint-1 target step swings the segment sideways at a few cm/s.
    let mut t = q;
    t[0] += 0.05;
    sc.set_joint_targets(&t).unwrap();
    let mut grown = false;
    for _ in 0..60 {
        let before = sc.state().ee_pose;
        sc.step().unwrap();
        let after = sc.state().ee_pose;
        let travel = (after.translation.vector - before.translation.vector).norm();
        let d = sc
            .world
            .integration_parameters
            .normalized_prediction_distance;
        assert!(d >= cfg.prediction_distance);
        grown |= d > cfg.prediction_distance + travel;
    }
    assert!(
        grown,
        "the look-ahead never exceeded one substep of tool travel"
    );
}

/// Law: `link_poses` are the URDF link frames of rapier's bodies: `base_link` at the world
/// origin and `link_i` at the chain's forward kinematics of the scene's joint positions (a
/// reduced-coordinate multibody places its links by exactly that FK), mid-motion too.
#[test]
fn link_poses_are_the_chains_link_frames() {
    let mut sc = scene(SceneConfig::default());
    let q = pre_dock(&mut sc, 0.2);
    sc.reset(&ResetSpec {
        q,
        base_offset: Isometry3::identity(),
    })
    .unwrap();
    let mut target = q;
    target[0] += 0.05;
    sc.set_joint_targets(&target).unwrap();
    for _ in 0..30 {
        sc.step().unwrap();
    }
    let s = sc.state();
    let poses = sc.link_poses();
    assert!((poses[0].to_homogeneous() - Isometry3::identity().to_homogeneous()).amax() < 1e-12);
    let mut frames = [Isometry3::identity(); 6];
    sc.chain().frames(&s.q, &mut frames).unwrap();
    for (i, f) in frames.iter().enumerate() {
        let d = (poses[i + 1].to_homogeneous() - f.to_homogeneous()).amax();
        assert!(d < 1e-6, "link_{}: {d}", i + 1);
    }
}

/// Bandwidth: with stiffness k = (2π·f)² and damping 2·√k (critically damped) and no setpoint
/// interpolator, a small target step on each of joints 1, 2, 3 and 5 rises from 10 % to 90 %
/// in the critically damped second-order system's time, 3.3579 / ω (ω = 2π·f), within 10 % at
/// the benchmark's 5 and 2.5 Hz and within 12 % at 10 Hz (measured: 0.7–7.6 % slower at 5 and
/// 2.5 Hz, 5.7–10.2 % at 10 Hz, joint 3 the slowest: the solver's implicit motor integration
/// lags the continuous system more as ω·Δt grows); and with the payload fed forward the
/// slowest loop holds the segment as still as the default's 50 Hz loop does (its PD carries
/// no weight).
#[test]
fn a_slow_servo_has_the_stated_bandwidth_and_no_sag() {
    // y(t) = 1 − (1 + ωt)·e^(−ωt) crosses 0.1 at ωt = 0.531812 and 0.9 at ωt = 3.889720.
    let rise = |w: f64| (3.889_720 - 0.531_812) / w;
    for (f, tolerance) in [(10.0, 0.12), (5.0, 0.10), (2.5, 0.10)] {
        let w = 2.0 * std::f64::consts::PI * f;
        let cfg = SceneConfig {
            drive_stiffness: [w * w; 6],
            drive_damping: [2.0 * w; 6],
            setpoint_filter: false,
            payload_feedforward: true,
            ..Default::default()
        };
        let mut sc = scene(cfg);
        let q0 = pre_dock(&mut sc, 0.25);
        for joint in [0, 1, 2, 4] {
            sc.reset(&ResetSpec {
                q: q0,
                base_offset: Isometry3::identity(),
            })
            .unwrap();
            let start = sc.state().q[joint];
            let step = 0.005;
            let mut target = q0;
            target[joint] += step;
            sc.set_joint_targets(&target).unwrap();
            // Crossing times, interpolated linearly within the substep.
            let (mut t10, mut t90) = (None, None);
            let mut prev = 0.0;
            for k in 1..=((4.0 * rise(w) / SUBSTEP_DT) as usize) {
                sc.step().unwrap();
                let frac = (sc.state().q[joint] - start) / step;
                for (level, slot) in [(0.1, &mut t10), (0.9, &mut t90)] {
                    if slot.is_none() && frac >= level {
                        let a = (level - prev) / (frac - prev);
                        *slot = Some((k as f64 - 1.0 + a) * SUBSTEP_DT);
                    }
                }
                prev = frac;
            }
            let (t10, t90) = (t10.unwrap(), t90.expect("reaches 90 %"));
            let r = (t90 - t10) / rise(w);
            assert!(
                (r - 1.0).abs() < tolerance,
                "{f} Hz, joint {}: rise {:.4} s, second-order {:.4} s",
                joint + 1,
                t90 - t10,
                rise(w)
            );
        }
    }
    // Static accuracy: 2 s of hold at 2.5 Hz with the payload fed forward.
    let w = 2.0 * std::f64::consts::PI * 2.5;
    let mut sc = scene(SceneConfig {
        drive_stiffness: [w * w; 6],
        drive_damping: [2.0 * w; 6],
        payload_feedforward: true,
        ..Default::default()
    });
    let q = pre_dock(&mut sc, 0.2);
    sc.reset(&ResetSpec {
        q,
        base_offset: Isometry3::identity(),
    })
    .unwrap();
    let p0 = sc.state().segment_pose.translation.vector;
    let mut worst: f64 = 0.0;
    for _ in 0..240 {
        sc.step().unwrap();
        worst = worst.max((sc.state().segment_pose.translation.vector - p0).norm());
    }
    assert!(
        worst < 0.5e-3,
        "drift {worst} m at 2.5 Hz with the payload fed forward"
    );
}

/// The wrist sensor of the segment hanging at rest reads its weight `m·g` (down) and the
/// weight's lever-arm torque about the flange `(c − p) × m·g`, to 1 % — also when the drives
/// feed the payload forward (the sensor weighs the tool whatever the drives do), and in the
/// tool frame with the same norms. The tool is tilted 0.4 rad off the vertical so the weight has
/// a lever arm about the flange.
#[test]
fn wrist_wrench_at_rest_is_weight_and_lever_torque() {
    for feedforward in [false, true] {
        let cfg = SceneConfig {
            payload_feedforward: feedforward,
            ..SceneConfig::default()
        };
        let mut sc = scene(cfg.clone());
        pre_dock(&mut sc, 0.2);
        let up = approach_pose(&sc.state(), 0.3, Vector3::zeros());
        let tilted = Isometry3::from_parts(
            up.translation,
            up.rotation * nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.4),
        );
        let q = ik(sc.chain(), &DOWN_SEED, &tilted);
        sc.reset(&ResetSpec {
            q,
            base_offset: Isometry3::identity(),
        })
        .unwrap();
        for _ in 0..240 {
            sc.step().unwrap();
        }
        let s = sc.state();
        assert_eq!(s.contact_count, 0);
        let weight = Vector3::new(0.0, 0.0, -cfg.gravity * cfg.segment_mass);
        let com = s.segment_pose * nalgebra::Point3::from(segment_com_in_s(&cfg));
        let lever = (com - nalgebra::Point3::from(s.ee_pose.translation.vector)).cross(&weight);
        let w = s.wrist_wrench;
        let f_err = (w.force - weight).norm() / weight.norm();
        let t_err = (w.torque - lever).norm() / lever.norm();
        assert!(
            f_err < 0.01,
            "feedforward {feedforward}: force {:?} vs weight {weight:?}",
            w.force
        );
        assert!(
            t_err < 0.01,
            "feedforward {feedforward}: torque {:?} vs {lever:?}",
            w.torque
        );
        assert!(
            lever.norm() > 100.0,
            "the test needs a real lever arm: {lever:?}"
        );
        let local = s.wrist_wrench_tool();
        assert!((local.force.norm() - w.force.norm()).abs() < 1e-9);
        assert!((s.ee_pose.rotation * local.torque - w.torque).norm() < 1e-9);
    }
}

/// Pressing the seated segment onto the base's pads, at rest: the wrist reads the weight plus
/// the contact force (to 1 % of the contact force), and that force is the pads' normal
/// reaction, along the base's outward normal (friction at rest carries < 10 % of it).
#[test]
fn wrist_wrench_pressing_on_the_pads_is_weight_plus_normal_force() {
    let cfg = SceneConfig::default();
    let mut sc = scene(cfg.clone());
    let r = insert(
        &mut sc,
        Isometry3::identity(),
        Vector3::zeros(),
        0.1,
        0.001,
        0.05,
        1.0,
    );
    let s = r.last;
    let weight = Vector3::new(0.0, 0.0, -cfg.gravity * cfg.segment_mass);
    let fc = s.contact_force;
    let up = s.base_pose.rotation * -Vector3::z();
    assert!(fc.dot(&up) > 500.0, "pressing reaction {fc:?}");
    assert!(
        fc.cross(&up).norm() < 0.1 * fc.norm(),
        "contact force {fc:?} is not along the normal {up:?}"
    );
    let err = (s.wrist_wrench.force - weight - fc).norm();
    assert!(
        err < 0.01 * fc.norm(),
        "wrist {:?} − weight {weight:?} vs contact {fc:?}",
        s.wrist_wrench.force
    );
}
