//! A scripted, aligned docking run: the KR210 lowers the 150 kg segment from 200 mm above the
//! base along the insertion axis (straight down) through the kinematics layer's DLS IK, one new
//! joint target per 10 Hz control period, and prints a trace every 0.1 s (each control period) of simulated time
//! (gap to seat, lateral error, contact force, penetration, contact count).
//!
//! `cargo run --release --example dock_scripted -- --clearance-mm 1.0 --offset-mm 0`

use anyhow::Context;
use clap::Parser;
use nalgebra::{Isometry3, Vector3};
use resdock::kinematics::{kr210_model, DlsOptions, DlsSolver, IkSolver};
use resdock::physics::{DockingScene, ResetSpec, SceneConfig};

#[derive(Parser, Debug)]
#[command(about = "Scripted docking of the segment onto the base, with a per-0.1 s trace")]
struct Args {
    /// Radial pin/bore clearance (mm).
    #[arg(long, default_value_t = 1.0)]
    clearance_mm: f64,
    /// Lateral offset of the script from the bore axis, along y of the base frame (mm).
    #[arg(long, default_value_t = 0.0)]
    offset_mm: f64,
    /// Start height above the seat (mm).
    #[arg(long, default_value_t = 200.0)]
    start_mm: f64,
    /// Descent speed (mm/s).
    #[arg(long, default_value_t = 80.0)]
    speed_mm_s: f64,
    /// Print a JSON line per sample instead of a table.
    #[arg(long)]
    json: bool,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let config = SceneConfig {
        clearance: args.clearance_mm * 1e-3,
        ..Default::default()
    };
    let mut scene = DockingScene::new(&kr210_model()?, config)?;
    // Any configuration on the wrist-down branch: the goal pose does not depend on q.
    let seed = [0.0, -1.2, 1.0, 0.0, 1.7, 0.0];
    scene.reset(&ResetSpec {
        q: seed,
        base_offset: Isometry3::identity(),
    })?;
    let s0 = scene.state();
    let chain = scene.chain().clone();
    let mut ik = DlsSolver::new(DlsOptions::default());
    let pose_at = |height: f64| {
        let shift = s0.base_pose.rotation * Vector3::new(0.0, args.offset_mm * 1e-3, -height);
        Isometry3::from_parts(
            (s0.goal_ee_pose.translation.vector + shift).into(),
            s0.goal_ee_pose.rotation,
        )
    };
    let mut q = seed;
    ik.solve_in_place(&chain, &pose_at(args.start_mm * 1e-3), &mut q)
        .context("IK of the start pose")?;
    scene.reset(&ResetSpec {
        q,
        base_offset: Isometry3::identity(),
    })?;
    println!(
        "base at {:?} m, goal tool0 at {:?} m, start q = {:?}",
        s0.base_pose.translation.vector.as_slice(),
        s0.goal_ee_pose.translation.vector.as_slice(),
        q
    );
    if !args.json {
        println!(
            "{:>6} {:>10} {:>10} {:>10} {:>10} {:>6}",
            "t s", "gap mm", "lat mm", "|F| N", "pen mm", "n"
        );
    }
    let start = args.start_mm * 1e-3;
    let end = -0.5e-3; // command 0.5 mm past the seat so the pads are pressed together
    let travel_s = (start - end) / (args.speed_mm_s * 1e-3);
    let periods = (travel_s * 10.0).ceil() as usize + 10; // plus 1 s of hold
    for period in 0..periods {
        let h = (start - args.speed_mm_s * 1e-3 * (period + 1) as f64 / 10.0).max(end);
        ik.solve_in_place(&chain, &pose_at(h), &mut q)
            .context("IK along the insertion axis")?;
        scene.set_joint_targets(&q)?;
        for _ in 0..12 {
            scene.step()?;
        }
        let s = scene.state();
        if args.json {
            println!(
                "{}",
                serde_json::json!({
                    "t": s.time, "gap_m": s.seat_gap(), "lateral_m": s.lateral_error(),
                    "force_n": s.contact_force.as_slice(), "penetration_m": s.max_penetration,
                    "contacts": s.contact_count,
                })
            );
        } else {
            println!(
                "{:>6.2} {:>10.3} {:>10.3} {:>10.1} {:>10.3} {:>6}",
                s.time,
                s.seat_gap() * 1e3,
                s.lateral_error() * 1e3,
                s.contact_force.norm(),
                s.max_penetration * 1e3,
                s.contact_count
            );
        }
    }
    let s = scene.state();
    let seated = s.segment_in_base().translation.vector.norm() < 1e-3;
    println!(
        "final gap {:.3} mm, lateral {:.3} mm: {}",
        s.seat_gap() * 1e3,
        s.lateral_error() * 1e3,
        if seated { "SEATED" } else { "not seated" }
    );
    Ok(())
}
