//! Cost of the docking scene: one 120 Hz substep in free motion, with the pins 30 mm inside the
//! bores (centred, and with the target 2 mm to the side so that a pin is pressed on the wall),
//! and one 10 Hz control period (12 substeps). The cases are those of the `substep_cost`
//! example, which checks them.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nalgebra::{Isometry3, Vector3};
use resdock_kinematics::{kr210_model, DlsOptions, DlsSolver, IkSolver};
use resdock_physics::{DockingScene, ResetSpec, SceneConfig};

const SEED: [f64; 6] = [0.0, -1.2, 1.0, 0.0, 1.7, 0.0];

/// Joint configuration with the segment `height` above the seat (pins inside the bores for
/// `0 < height <` the insertion depth) and a lateral offset `y` (m, base frame).
fn config_at(scene: &mut DockingScene, height: f64, y: f64) -> [f64; 6] {
    scene
        .reset(&ResetSpec {
            q: SEED,
            base_offset: Isometry3::identity(),
        })
        .unwrap();
    let s = scene.state();
    let shift = s.base_pose.rotation * Vector3::new(0.0, y, -height);
    let target = Isometry3::from_parts(
        (s.goal_ee_pose.translation.vector + shift).into(),
        s.goal_ee_pose.rotation,
    );
    let mut q = SEED;
    DlsSolver::new(DlsOptions::default())
        .solve_in_place(scene.chain(), &target, &mut q)
        .unwrap();
    q
}

fn scene_with(cfg: SceneConfig, height: f64, y: f64) -> DockingScene {
    let mut sc = DockingScene::new(&kr210_model().unwrap(), cfg).unwrap();
    let q = config_at(&mut sc, height, y);
    sc.reset(&ResetSpec {
        q,
        base_offset: Isometry3::identity(),
    })
    .unwrap();
    for _ in 0..60 {
        sc.step().unwrap(); // settle the sag and the contacts
    }
    sc
}

fn variants() -> Vec<(&'static str, SceneConfig)> {
    vec![
        ("default", SceneConfig::default()),
        (
            "planning_baseline_32w_8it_20mm",
            SceneConfig {
                bore_wedges: 32,
                solver_iterations: 8,
                prediction_distance: 20e-3,
                prediction_lookahead: 0.0,
                ..Default::default()
            },
        ),
        (
            "8_iterations",
            SceneConfig {
                solver_iterations: 8,
                ..Default::default()
            },
        ),
        (
            "fixed_prediction_20mm",
            SceneConfig {
                prediction_distance: 20e-3,
                prediction_lookahead: 0.0,
                ..Default::default()
            },
        ),
        (
            "no_contact_recycling",
            SceneConfig {
                contact_recycle_distance: 0.0,
                ..Default::default()
            },
        ),
        (
            "fixed_prediction_1mm",
            SceneConfig {
                prediction_distance: 1e-3,
                prediction_lookahead: 0.0,
                ..Default::default()
            },
        ),
        (
            "32_wedges",
            SceneConfig {
                bore_wedges: 32,
                ..Default::default()
            },
        ),
        (
            "8_wedges",
            SceneConfig {
                bore_wedges: 8,
                ..Default::default()
            },
        ),
    ]
}

fn substeps(c: &mut Criterion) {
    let mut g = c.benchmark_group("substep");
    g.sample_size(30);
    g.measurement_time(std::time::Duration::from_secs(2));
    g.warm_up_time(std::time::Duration::from_millis(500));
    for (name, cfg) in variants() {
        for (case, height, y) in [
            ("free", 0.2, 0.0),
            ("pins_in_bores", 0.03, 0.0),
            ("pin_on_wall", 0.03, 2.0e-3),
        ] {
            if name != "default" && case == "free" {
                continue;
            }
            let mut sc = scene_with(cfg.clone(), height, y);
            g.bench_function(BenchmarkId::new(case, name), |b| {
                b.iter(|| sc.step().unwrap())
            });
        }
    }
    g.finish();
}

fn control_period(c: &mut Criterion) {
    let mut g = c.benchmark_group("control_period_12_substeps");
    g.sample_size(20);
    g.measurement_time(std::time::Duration::from_secs(2));
    g.warm_up_time(std::time::Duration::from_millis(500));
    let mut sc = scene_with(SceneConfig::default(), 0.03, 0.0);
    g.bench_function("pins_in_bores/default", |b| {
        b.iter(|| {
            for _ in 0..12 {
                sc.step().unwrap();
            }
            sc.state()
        })
    });
    g.finish();
}

criterion_group!(benches, substeps, control_period);
criterion_main!(benches);
