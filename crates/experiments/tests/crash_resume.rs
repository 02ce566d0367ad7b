//! Crash and resume: `resdock reproduce --quick` killed with SIGKILL at deterministic points of
//! every kind of stage, each time resumed with `reproduce --resume`, ends with exactly the
//! results of a run that was never interrupted.
//!
//! Law: for a kill at any of the points below — inside collecting demos, inside the DP
//! training, inside the DP curve's evaluation of a snapshot, inside a PPO stage, during the
//! write of a PPO checkpoint, of the DP's training state and of an evaluation's files, inside a
//! Table 1 evaluation — the resumed run directory holds the same files as the uninterrupted
//! one (no temp file, no leftover training state), every CSV, Markdown table, plot, config,
//! checkpoint and dataset equal byte for byte (`report/table1.csv`, `eval/*.csv`,
//! `dp/curve.csv`, the Fig. 4 curves, `dp/policy.safetensors`, …), and the metrics and
//! summaries equal but for their wall-clock fields. The kills form one chain on one run directory: each resume
//! is itself killed at the next point, so stages are resumed more than once (the residual
//! stage twice).
//!
//! The kill points are `RESDOCK_KILL_AT=<site>:<key>` (resdock-env's `killpoint.rs`): the
//! binary sends itself SIGKILL at exactly that point, nothing racing a timer.
//!
//! Run: `cargo test --release -p resdock-experiments --test crash_resume -- --nocapture`
//! (about two minutes on 2 cores).
#![cfg(unix)]

mod common;

use common::{differences, files};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Laid over `--quick`: 2 demos, 3 DP epochs with a snapshot after 2, 4 envs; the residual stage
/// 3 iterations and the chunk stage 2, each checkpointed every iteration; scratch 1 iteration;
/// a Fig. 4 evaluation every iteration.
const CONFIG: &str = r#"
[task.episode]
time_limit = 150
[demos]
n = 2
[dp]
epochs = 3
snapshot_every = 2
[residual]
checkpoint_every = 1
[chunk]
checkpoint_every = 1
[eval]
episodes = 4
curve_episodes = 4
[budget]
num_envs = 4
threads = 2
residual_env_steps = 384
chunk_env_steps = 256
scratch_env_steps = 128
eval_every = 128
"#;

/// SIGKILL's number (9 on every Unix).
const SIGKILL: i32 = 9;

/// The chain of kills, in pipeline order: the crash point, and what must (not) be on disk right
/// after the kill.
const KILLS: &[(&str, &[&str], &[&str])] = &[
    // (point, files present, files absent)
    (
        "collect-demos:demos/attempt_2",
        &["config.toml"],
        &["demos/demos.safetensors", "demos/report.json"],
    ),
    // The DP training one step into its third epoch, two epochs in the training state and the
    // epoch-2 snapshot on disk: the final policy must not be there yet (it once was written at
    // every snapshot, and a resumed run then skipped the rest of the training).
    (
        "train-dp:dp/epoch_0002",
        &[
            "demos/report.json",
            "dp/train_state.safetensors",
            "dp/snapshots/epoch_0002.safetensors",
        ],
        &["dp/policy.safetensors", "dp/summary.json"],
    ),
    (
        "eval:dp/curve/epoch_0003/episode_2",
        &["dp/summary.json", "dp/curve/epoch_0002.csv"],
        &[
            "dp/curve/epoch_0003.csv",
            "dp/curve.csv",
            "dp/train_state.safetensors",
        ],
    ),
    // After iteration 2's update, before its evaluation and checkpoint.
    (
        "ppo:residual/iter_000002",
        &[
            "dp/curve.csv",
            "residual/checkpoints/iter_000001.safetensors",
        ],
        &["residual/checkpoints/iter_000002.safetensors"],
    ),
    // Half of the final checkpoint in its temp file, after the last periodic one.
    (
        "write:residual/checkpoints/final.safetensors",
        &["residual/checkpoints/iter_000003.safetensors"],
        &[
            "residual/checkpoints/final.safetensors",
            "residual/summary.json",
        ],
    ),
    // The clean-demos DP's first training state, half written.
    (
        "write:clean/dp/train_state.safetensors",
        &["scratch/summary.json", "clean/demos/report.json"],
        &["clean/dp/train_state.safetensors"],
    ),
    (
        "eval:eval/dp/episode_2",
        &["clean/dp/summary.json", "eval/expert.json"],
        &["eval/dp.csv", "eval/dp.json"],
    ),
    // The CSV complete, the JSON (written last: the evaluation's completion mark) half written.
    (
        "write:eval/scratch.json",
        &["eval/scratch.csv"],
        &["eval/scratch.json", "report/table1.csv"],
    ),
];

fn reproduce() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_resdock"));
    // The same thread count for every run, whatever the machine (the DP's workers follow it).
    c.env("RAYON_NUM_THREADS", "2")
        .env_remove("RESDOCK_KILL_AT")
        .arg("reproduce")
        .arg("-q");
    c
}

fn only_subdir(dir: &Path) -> PathBuf {
    let v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(v.len(), 1, "{v:?}");
    v[0].clone()
}

#[test]
fn reproduce_killed_anywhere_resumes_to_identical_results() {
    let tmp = std::env::temp_dir().join(format!("resdock-crash-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let cfg = tmp.join("cfg.toml");
    std::fs::write(&cfg, CONFIG).unwrap();
    let new_run = |runs: &Path| {
        let mut c = reproduce();
        c.arg("--quick")
            .arg("--config")
            .arg(&cfg)
            .arg("--runs")
            .arg(runs);
        c
    };

    // The run that is never interrupted.
    let o = new_run(&tmp.join("whole")).output().unwrap();
    assert!(
        o.status.success(),
        "uninterrupted run failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let whole = only_subdir(&tmp.join("whole"));

    // The run killed at every point in turn: the first kill in a fresh run, the others in the
    // resumes.
    let mut root: Option<PathBuf> = None;
    for (k, &(point, present, absent)) in KILLS.iter().enumerate() {
        let mut c = match &root {
            None => new_run(&tmp.join("killed")),
            Some(r) => {
                let mut c = reproduce();
                c.arg("--resume").arg(r);
                c
            }
        };
        let o = c.env("RESDOCK_KILL_AT", point).output().unwrap();
        let r = root
            .get_or_insert_with(|| only_subdir(&tmp.join("killed")))
            .clone();
        eprintln!("kill {}: {point}: {:?}", k + 1, o.status);
        assert_eq!(
            o.status.signal(),
            Some(SIGKILL),
            "kill point {point} not reached ({:?}): {}",
            o.status,
            String::from_utf8_lossy(&o.stderr)
        );
        for f in present {
            assert!(r.join(f).exists(), "after the kill at {point}: {f} missing");
        }
        for f in absent {
            assert!(
                !r.join(f).exists(),
                "after the kill at {point}: {f} present"
            );
        }
        if point.starts_with("write:") {
            // The torn write is a hidden temp file beside its destination, never the file itself.
            let dest = r.join(point.trim_start_matches("write:"));
            let name = dest.file_name().unwrap().to_str().unwrap().to_string();
            let torn = std::fs::read_dir(dest.parent().unwrap())
                .unwrap()
                .filter_map(|e| e.ok())
                .any(|e| {
                    let n = e.file_name().to_string_lossy().into_owned();
                    n.starts_with(&format!(".{name}.")) && n.ends_with(".tmp")
                });
            assert!(
                torn,
                "after the kill at {point}: no temp file of the torn write"
            );
        }
    }
    let r = root.unwrap();
    let o = reproduce().arg("--resume").arg(&r).output().unwrap();
    assert!(
        o.status.success(),
        "final resume failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );

    let table = |d: &Path| std::fs::read_to_string(d.join("report/table1.csv")).unwrap();
    assert_eq!(table(&r), table(&whole), "Table 1 differs after the kills");
    let diff = differences(&whole, &r);
    assert!(
        diff.is_empty(),
        "the resumed run differs from the uninterrupted one:\n{}",
        diff.join("\n")
    );
    // The comparison covered what matters.
    let covered = files(&r);
    for f in [
        "report/table1.csv",
        "eval/resi.csv",
        "eval/dp.csv",
        "dp/curve.csv",
        "residual/eval.csv",
        "dp/policy.safetensors",
        "clean/dp/policy.safetensors",
        "residual/checkpoints/final.safetensors",
    ] {
        assert!(covered.contains(f), "{f} not compared");
    }
    std::fs::remove_dir_all(&tmp).ok();
}
