//! Load-robust cost of one substep: the minimum over blocks of 120 substeps of this thread's CPU
//! time (µs/substep; wall time where the thread CPU clock is missing), for a few configurations,
//! in three cases: the free arm 200 mm above the seat; the pins 30 mm inside the bores, centred,
//! holding; and the same with the target 2 mm to the side (1 mm past the wall), so that one pin
//! is pressed on the bore wall by the drives. Each case is checked before it is timed (the seat
//! gap, and a wall force above 100 N only when pressed) and printed with its state.
//! `cargo run --release -p resdock-physics --example substep_cost [filter] [case]`: `filter`
//! picks the configurations whose name contains it, `case` the cases whose name contains it
//! (`wall` for the pressed pin alone, as a profiler wants it); a case left out prints as `-`.

use nalgebra::{Isometry3, Vector3};
use resdock_env::thread_cpu_ns;
use resdock_kinematics::{kr210_model, DlsOptions, DlsSolver, IkSolver};
use resdock_physics::{DockingScene, ResetSpec, SceneConfig};

const SEED: [f64; 6] = [0.0, -1.2, 1.0, 0.0, 1.7, 0.0];

/// The three timed cases: name, height of the segment above the seat (m), lateral target
/// offset along y_B (m).
const CASES: [(&str, f64, f64); 3] = [
    ("free", 0.2, 0.0),
    ("pins in bores", 0.03, 0.0),
    ("pin on wall", 0.03, 2.0e-3),
];

/// The scene settled for 60 substeps with its drives aimed at the segment `height` above the
/// seat (pins inside the bores for `0 < height <` the insertion depth) and `y` to the side.
fn scene_at(cfg: SceneConfig, height: f64, y: f64) -> anyhow::Result<DockingScene> {
    let mut sc = DockingScene::new(&kr210_model()?, cfg)?;
    sc.reset(&ResetSpec {
        q: SEED,
        base_offset: Isometry3::identity(),
    })?;
    let s = sc.state();
    let shift = s.base_pose.rotation * Vector3::new(0.0, y, -height);
    let target = Isometry3::from_parts(
        (s.goal_ee_pose.translation.vector + shift).into(),
        s.goal_ee_pose.rotation,
    );
    let mut q = SEED;
    DlsSolver::new(DlsOptions::default()).solve_in_place(sc.chain(), &target, &mut q)?;
    sc.reset(&ResetSpec {
        q,
        base_offset: Isometry3::identity(),
    })?;
    for _ in 0..60 {
        sc.step()?;
    }
    Ok(sc)
}

fn cost(sc: &mut DockingScene) -> anyhow::Result<f64> {
    let mut best = f64::INFINITY;
    for _ in 0..15 {
        let c0 = thread_cpu_ns();
        let t = std::time::Instant::now();
        for _ in 0..120 {
            sc.step()?;
        }
        let wall = t.elapsed().as_secs_f64() * 1e9;
        let ns = match (c0, thread_cpu_ns()) {
            (Some(a), Some(b)) => b - a,
            _ => wall,
        };
        best = best.min(ns / 120.0 / 1e3);
    }
    Ok(best)
}

/// Refuses a case that is not what its name says, and prints its state once.
fn check_case(sc: &DockingScene, case: &str, height: f64, y: f64) -> anyhow::Result<()> {
    let s = sc.state();
    let (gap, force) = (s.seat_gap(), s.contact_force.norm());
    let ok = if height > 0.1 {
        gap > 0.1 && s.contact_count == 0
    } else {
        let inside = gap > 0.0 && gap < height + 1e-3;
        inside
            && if y > 1.0e-3 {
                force > 100.0
            } else {
                force < 1.0
            }
    };
    anyhow::ensure!(
        ok,
        "case {case:?} is not what it claims: seat gap {:.2} mm, {} contacts, force {force:.1} N",
        gap * 1e3,
        s.contact_count
    );
    static ONCE: std::sync::Once = std::sync::Once::new();
    if case == "pin on wall" {
        ONCE.call_once(|| {
            println!(
                "# {case}: seat gap {:.2} mm, lateral error {:.2} mm, {} contacts, force {force:.0} N",
                gap * 1e3,
                s.lateral_error() * 1e3,
                s.contact_count
            )
        });
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let filter = std::env::args().nth(1).unwrap_or_default();
    let case_filter = std::env::args().nth(2).unwrap_or_default();
    let d = SceneConfig::default;
    let variants: Vec<(&str, SceneConfig)> = vec![
        ("default", d()),
        (
            "32 wedges, 8 it, 20 mm",
            SceneConfig {
                bore_wedges: 32,
                solver_iterations: 8,
                prediction_distance: 20e-3,
                prediction_lookahead: 0.0,
                ..d()
            },
        ),
        (
            "8 iterations",
            SceneConfig {
                solver_iterations: 8,
                ..d()
            },
        ),
        (
            "2 iterations",
            SceneConfig {
                solver_iterations: 2,
                ..d()
            },
        ),
        (
            "no contact recycling",
            SceneConfig {
                contact_recycle_distance: 0.0,
                ..d()
            },
        ),
        (
            "before: no recycling, fixed 1 mm",
            SceneConfig {
                contact_recycle_distance: 0.0,
                prediction_distance: 1e-3,
                prediction_lookahead: 0.0,
                ..d()
            },
        ),
        (
            "fixed prediction 1 mm",
            SceneConfig {
                prediction_distance: 1e-3,
                prediction_lookahead: 0.0,
                ..d()
            },
        ),
        (
            "fixed prediction 20 mm",
            SceneConfig {
                prediction_distance: 20e-3,
                prediction_lookahead: 0.0,
                ..d()
            },
        ),
        (
            "prediction 0.1 mm + look-ahead",
            SceneConfig {
                prediction_distance: 0.1e-3,
                ..d()
            },
        ),
        (
            "prediction 0.5 mm + look-ahead",
            SceneConfig {
                prediction_distance: 0.5e-3,
                ..d()
            },
        ),
        (
            "32 wedges",
            SceneConfig {
                bore_wedges: 32,
                ..d()
            },
        ),
        (
            "8 wedges",
            SceneConfig {
                bore_wedges: 8,
                ..d()
            },
        ),
    ];
    println!(
        "{:<28} {:>10} {:>14} {:>12}",
        "config", "free µs", "in bores µs", "on wall µs"
    );
    for (name, cfg) in variants {
        if !name.contains(filter.as_str()) {
            continue;
        }
        let mut us = [None; 3];
        for (k, &(case, height, y)) in CASES.iter().enumerate() {
            if !case.contains(case_filter.as_str()) {
                continue;
            }
            let mut sc = scene_at(cfg.clone(), height, y)?;
            check_case(&sc, case, height, y)?;
            us[k] = Some(cost(&mut sc)?);
        }
        let [free, bores, wall] = us.map(|u| u.map_or("-".to_string(), |u| format!("{u:.1}")));
        println!("{name:<28} {free:>10} {bores:>14} {wall:>12}");
    }
    if filter.is_empty() || "reset".contains(filter.as_str()) {
        // One reset rebuilds the world (once per episode of ~1,200–3,600 substeps).
        let mut sc = DockingScene::new(&kr210_model()?, SceneConfig::default())?;
        let spec = ResetSpec {
            q: SEED,
            base_offset: Isometry3::identity(),
        };
        let mut best = f64::INFINITY;
        for _ in 0..30 {
            let c0 = thread_cpu_ns();
            let t = std::time::Instant::now();
            sc.reset(&spec)?;
            let wall = t.elapsed().as_secs_f64() * 1e9;
            let ns = match (c0, thread_cpu_ns()) {
                (Some(a), Some(b)) => b - a,
                _ => wall,
            };
            best = best.min(ns / 1e3);
        }
        println!("reset (default config): {best:.1} µs");
    }
    Ok(())
}
