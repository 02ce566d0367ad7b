//! Forward kinematics of the project's KR 210 R2700-2.
//!
//! ```text
//! cargo run --release --example kr210_fk -- 0 -1.5707963267948966 1.5707963267948966 0 0 0
//! {"frame":"tool0","position":[1.765,0.0,1.91],"rotation_matrix":[[..],[..],[..]]}
//! ```
//! Joint angles in radians; the pose is of `tool0` (or `--frame flange`) in `base_link`, metres.

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use resdock::kinematics::{kr210, kr210_flange};

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Frame {
    /// Tool frame: z along the flange normal.
    Tool0,
    /// Flange frame: identity orientation at home.
    Flange,
}

/// Prints the pose of a KR210 frame for six joint angles as one JSON line.
#[derive(Parser, Debug)]
#[command(allow_negative_numbers = true)]
struct Args {
    /// Joint angles q1..q6 (rad).
    #[arg(num_args = 6, required = true)]
    q: Vec<f64>,
    /// Which frame to report.
    #[arg(long, value_enum, default_value = "tool0")]
    frame: Frame,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let (name, chain) = match args.frame {
        Frame::Tool0 => ("tool0", kr210()?),
        Frame::Flange => ("flange", kr210_flange()?),
    };
    let pose = chain.tip_pose(&args.q).context("forward kinematics")?;
    let p = pose.translation.vector;
    let r = pose.rotation.to_rotation_matrix().into_inner();
    let rows: Vec<[f64; 3]> = (0..3).map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]).collect();
    let out = serde_json::json!({
        "frame": name,
        "position": [p.x, p.y, p.z],
        "rotation_matrix": rows,
    });
    println!("{out}");
    Ok(())
}
