//! `replay --format rrd`: the episode as a rerun recording (feature `rerun`).
//!
//! What is logged, on the timelines `step` (control steps) and `sim_time` (simulated seconds):
//!
//! - **The arm, by the URDF's frame names.** Per frame, `Transform3D`s with `parent_frame` /
//!   `child_frame` set to the URDF's links (`base_link → link_1 → … → link_6`), each the
//!   relative pose of rapier's link bodies, on the entities `transforms/joint_1` …
//!   `transforms/joint_6`. Rerun's URDF loader names the links' frames after the links, so
//!   `rerun assets/kr210/kr210_r2700_2.urdf episode.rrd` shows the robot moving (rerun ≥ 0.28
//!   resolves joints by named frames). `base_link` is the world origin in this scene.
//! - **The segment and the base**: the collider meshes of the replay's scene (pins, pads, the
//!   bores' chamfered wedges, the segment's barrel) as static `Mesh3D`s under `segment/` and
//!   `base/`, posed per frame by a `Transform3D` on `segment` and `base`.
//! - **The panels' numbers** as `Scalars` under `metrics/` (lateral pin error and depth in mm,
//!   tilt in °, contact force and wrist force in N, wrist torque in N·m, the hold counter, the success predicate, the reward) and
//!   `residual/<axis>` (`α·u`), and the outcome as a `TextLog` on the last frame.
//!
//! With several episodes (`--compare`), the first drives the arm and every episode's segment and
//! numbers go under `episodes/<k>_<policy>/`.

use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use re_sdk::RecordingStreamBuilder;
use re_sdk_types::archetypes::{Mesh3D, Scalars, TextLog, Transform3D};
use re_sdk_types::datatypes::Quaternion as RrQuat;

use super::episode::ReplayEpisode;
use super::scene::ReplayScene;
use crate::error::{ExperimentError, Result};
use resdock_physics::VisualBody;

fn iso(p: &[f64; 7]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(p[6], p[3], p[4], p[5])),
    )
}

fn transform(p: &Isometry3<f64>) -> Transform3D {
    let t = p.translation.vector;
    let q = p.rotation.quaternion().coords;
    Transform3D::from_translation_rotation(
        [t.x as f32, t.y as f32, t.z as f32],
        RrQuat::from_xyzw([q.x as f32, q.y as f32, q.z as f32, q.w as f32]),
    )
}

fn rerun_err(e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::Replay {
        reason: format!("rerun: {e}"),
    }
}

const AXES: [&str; 6] = ["x", "y", "z", "rx", "ry", "rz"];

/// Writes `episodes` (at least one) of `scene` to `path` as a rerun recording, through a
/// temporary file renamed into place once the recording is flushed.
pub fn write_rrd(path: &Path, scene: &ReplayScene, episodes: &[ReplayEpisode]) -> Result<()> {
    if episodes.is_empty() {
        return Err(ExperimentError::Replay {
            reason: "nothing to record".into(),
        });
    }
    let tmp = path.with_extension("rrd.partial");
    let rec = RecordingStreamBuilder::new("resdock")
        .save(&tmp)
        .map_err(rerun_err)?;
    let link_names: Vec<&str> = scene.links.iter().map(|l| l.name.as_str()).collect();
    let prefix = |k: usize, e: &ReplayEpisode| {
        if episodes.len() == 1 {
            String::new()
        } else {
            format!(
                "episodes/{k}_{}/",
                e.policy.replace(|c: char| !c.is_ascii_alphanumeric(), "_")
            )
        }
    };
    // The static geometry: every episode's segment, one base (the same scene).
    for (k, e) in episodes.iter().enumerate() {
        for m in &scene.meshes {
            let (root, color) = match m.body {
                VisualBody::Segment => (format!("{}segment", prefix(k, e)), [150, 160, 175, 255]),
                VisualBody::Base if k == 0 => ("base".to_string(), [120, 120, 110, 255]),
                VisualBody::Base => continue,
            };
            let v: Vec<[f32; 3]> = m
                .vertices
                .iter()
                .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
                .collect();
            let [r, g, b, a] = color;
            rec.log_static(
                format!("{root}/{}", m.name),
                &Mesh3D::new(v)
                    .with_triangle_indices(m.triangles.iter().copied())
                    .with_albedo_factor(re_sdk_types::datatypes::Rgba32::from_unmultiplied_rgba(
                        r, g, b, a,
                    )),
            )
            .map_err(rerun_err)?;
        }
    }
    for (k, e) in episodes.iter().enumerate() {
        let pre = prefix(k, e);
        for f in &e.frames {
            rec.set_time_sequence("step", f.step as i64);
            rec.set_duration_secs("sim_time", f.time_s);
            if k == 0 {
                let poses: Vec<Isometry3<f64>> = f.links.iter().map(iso).collect();
                for j in 1..poses.len().min(link_names.len()) {
                    let rel = poses[j - 1].inverse() * poses[j];
                    rec.log(
                        format!("transforms/joint_{j}"),
                        &transform(&rel)
                            .with_parent_frame(link_names[j - 1])
                            .with_child_frame(link_names[j]),
                    )
                    .map_err(rerun_err)?;
                }
                rec.log("base", &transform(&iso(&f.base)))
                    .map_err(rerun_err)?;
            }
            rec.log(format!("{pre}segment"), &transform(&iso(&f.segment)))
                .map_err(rerun_err)?;
            let scalars = [
                ("lateral_mm", f.lateral_mm),
                ("depth_mm", f.depth_mm),
                ("tilt_deg", f.tilt_deg),
                ("force_n", f.force_n),
                ("wrist_force_n", f.wrist_force_n),
                ("wrist_torque_nm", f.wrist_torque_nm),
                ("hold", f.hold as f64),
                ("predicate", if f.predicate { 1.0 } else { 0.0 }),
                ("reward", f.reward as f64),
            ];
            for (name, v) in scalars {
                rec.log(format!("{pre}metrics/{name}"), &Scalars::single(v))
                    .map_err(rerun_err)?;
            }
            for (axis, r) in AXES.iter().zip(f.residual) {
                rec.log(format!("{pre}residual/{axis}"), &Scalars::single(r as f64))
                    .map_err(rerun_err)?;
            }
        }
        let outcome = if e.success {
            format!("{}: success in {} steps", e.label, e.frames.len() - 1)
        } else {
            format!(
                "{}: failed ({}) after {} steps",
                e.label,
                e.failure.as_deref().unwrap_or("unclassified"),
                e.frames.len() - 1
            )
        };
        rec.log(format!("{pre}outcome"), &TextLog::new(outcome))
            .map_err(rerun_err)?;
    }
    rec.flush_blocking().map_err(rerun_err)?;
    drop(rec);
    std::fs::rename(&tmp, path).map_err(crate::error::io_err(path))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::io::BufReader;

    use re_sdk::external::re_log_encoding::DecoderApp;
    use re_sdk::log::{Chunk, LogMsg};
    use resdock_env::Env;
    use resdock_task::DockingEnv;

    use super::*;
    use crate::{ConfigSource, ExperimentConfig};

    /// Law: the recording decodes back, and holds one row per frame of every joint's named
    /// transform, of the segment's and the base's poses and of every panel number, plus every
    /// collider mesh once (static).
    #[test]
    fn the_recording_holds_every_frame_and_every_mesh() {
        let mut cfg = ExperimentConfig::load(&ConfigSource {
            quick: true,
            ..Default::default()
        })
        .unwrap();
        cfg.task.episode.time_limit = 20;
        let mut env = DockingEnv::new(cfg.task.clone()).unwrap();
        let (obs, _) = env.reset(Some(5)).unwrap();
        let ep = crate::replay::record::run_still(&mut env, obs).unwrap();
        let frames = ep.frames.len();
        assert_eq!(frames, 21);
        let scene = ReplayScene::kr210(&cfg.task.scene).unwrap();
        let path = std::env::temp_dir().join(format!("resdock_rrd_{}.rrd", std::process::id()));
        write_rrd(&path, &scene, std::slice::from_ref(&ep)).unwrap();
        assert!(!path.with_extension("rrd.partial").exists());

        let file = std::fs::File::open(&path).unwrap();
        let mut rows: BTreeMap<String, usize> = BTreeMap::new();
        for msg in DecoderApp::decode_eager(BufReader::new(file)).unwrap() {
            if let LogMsg::ArrowMsg(_, m) = msg.unwrap() {
                let c = Chunk::from_arrow_msg(&m).unwrap();
                *rows.entry(c.entity_path().to_string()).or_default() += c.num_rows();
            }
        }
        std::fs::remove_file(&path).unwrap();
        for j in 1..=6 {
            assert_eq!(
                rows.get(&format!("/transforms/joint_{j}")),
                Some(&frames),
                "{rows:?}"
            );
        }
        for e in [
            "/segment",
            "/base",
            "/metrics/lateral_mm",
            "/metrics/hold",
            "/residual/rz",
        ] {
            assert_eq!(rows.get(e), Some(&frames), "{e}: {rows:?}");
        }
        assert_eq!(rows.get("/outcome"), Some(&1));
        for m in &scene.meshes {
            let root = match m.body {
                VisualBody::Segment => "segment",
                VisualBody::Base => "base",
            };
            assert_eq!(
                rows.get(&format!("/{root}/{}", m.name)),
                Some(&1),
                "{rows:?}"
            );
        }
    }
}
