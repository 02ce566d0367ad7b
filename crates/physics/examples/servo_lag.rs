//! What the benchmark's servo regimes do to the arm: the tool's tracking lag at 0.1 m/s and its
//! static error under the 150 kg segment, for the default drives (k = 1e5, ≈ 50 Hz) and the
//! critically damped 10 / 5 / 2.5 Hz loops of `assets/bench/servo-*.toml` (payload fed forward),
//! each also without the feedforward.
//!
//! `cargo run --release -p resdock-physics --example servo_lag`
//!
//! The arm starts 300 mm above the seat and holds for 2 s (static error: the tool's distance
//! from where its joint targets put it, by forward kinematics, at the end of the hold); then the
//! commanded tool moves 0.24 m along the base's y axis at 0.1 m/s, its joint targets set every
//! control step (12 substeps, 10 Hz) by IK as the task does. The lag is the distance from the
//! commanded tool (the targets' forward kinematics, the setpoint interpolator included) to the
//! actual one: its mean over the middle second of the motion, and its maximum over the motion and
//! the 1 s after it.

use nalgebra::{Isometry3, Vector3};
use resdock_kinematics::{kr210_model, DlsOptions, DlsSolver, IkSolver};
use resdock_physics::{DockingScene, ResetSpec, SceneConfig, SUBSTEP_DT};

const SEED: [f64; 6] = [0.0, -1.2, 1.0, 0.0, 1.7, 0.0];
const SPEED: f64 = 0.1;
const TRAVEL: f64 = 0.24;
const SUBSTEPS: usize = 12;

struct Lag {
    static_mm: f64,
    mean_mm: f64,
    max_mm: f64,
}

fn measure(cfg: SceneConfig) -> anyhow::Result<Lag> {
    let mut sc = DockingScene::new(&kr210_model()?, cfg)?;
    sc.reset(&ResetSpec {
        q: SEED,
        base_offset: Isometry3::identity(),
    })?;
    let s = sc.state();
    let up = s.base_pose.rotation * Vector3::new(0.0, 0.0, -0.3);
    let side = s.base_pose.rotation * Vector3::y();
    let start = Isometry3::from_parts(
        (s.goal_ee_pose.translation.vector + up).into(),
        s.goal_ee_pose.rotation,
    );
    let mut ik = DlsSolver::new(DlsOptions::default());
    let mut q = SEED;
    ik.solve_in_place(sc.chain(), &start, &mut q)?;
    sc.reset(&ResetSpec {
        q,
        base_offset: Isometry3::identity(),
    })?;
    let tool = |sc: &DockingScene, q: &[f64; 6]| -> anyhow::Result<Vector3<f64>> {
        Ok(sc.chain().tip_pose(q)?.translation.vector)
    };
    for _ in 0..(2.0 / SUBSTEP_DT) as usize {
        sc.step()?;
    }
    let static_mm = (tool(&sc, &sc.state().q)? - tool(&sc, &q)?).norm() * 1e3;
    let steps = (TRAVEL / SPEED / (SUBSTEPS as f64 * SUBSTEP_DT)).round() as usize;
    let (mut sum, mut n, mut max) = (0.0, 0usize, 0.0f64);
    let mut target = q;
    for k in 1..=steps + 10 {
        let d = (k.min(steps) as f64) * SPEED * SUBSTEPS as f64 * SUBSTEP_DT;
        let pose =
            Isometry3::from_parts((start.translation.vector + side * d).into(), start.rotation);
        ik.solve_in_place(sc.chain(), &pose, &mut target)?;
        sc.set_joint_targets(&target)?;
        for _ in 0..SUBSTEPS {
            sc.step()?;
            let e = (tool(&sc, &sc.state().q)? - tool(&sc, &target)?).norm() * 1e3;
            max = max.max(e);
            let t = sc.state().time;
            let mid = TRAVEL / SPEED / 2.0 + 2.0;
            if (t - mid).abs() <= 0.5 {
                sum += e;
                n += 1;
            }
        }
    }
    Ok(Lag {
        static_mm,
        mean_mm: sum / n.max(1) as f64,
        max_mm: max,
    })
}

fn main() -> anyhow::Result<()> {
    println!("| drives | payload fed forward | static error (mm) | lag at 0.1 m/s, mean of the middle second (mm) | lag, max (mm) | 2·v/ω (mm) |");
    println!("| --- | --- | ---: | ---: | ---: | ---: |");
    let default_k = SceneConfig::default().drive_stiffness[0];
    let rows: [(&str, f64); 4] = [
        ("default, k = 1e5 (≈ 50 Hz)", default_k.sqrt()),
        ("10 Hz", 2.0 * std::f64::consts::PI * 10.0),
        ("5 Hz", 2.0 * std::f64::consts::PI * 5.0),
        ("2.5 Hz", 2.0 * std::f64::consts::PI * 2.5),
    ];
    for (name, w) in rows {
        for ff in [false, true] {
            let cfg = SceneConfig {
                drive_stiffness: [w * w; 6],
                drive_damping: [2.0 * w; 6],
                payload_feedforward: ff,
                ..SceneConfig::default()
            };
            let lag = measure(cfg)?;
            println!(
                "| {name} | {} | {:.3} | {:.3} | {:.3} | {:.2} |",
                if ff { "yes" } else { "no" },
                lag.static_mm,
                lag.mean_mm,
                lag.max_mm,
                2.0 * SPEED / w * 1e3
            );
        }
    }
    Ok(())
}
