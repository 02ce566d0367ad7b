//! `resdock plan reproduce` + `resdock sweep --backend local --jobs 2` against the sequential
//! `reproduce`: with the same seed and thread count, every result file is the same bytes
//! (wall-clock fields aside), also when one job's process is killed mid-run and the sweep's
//! retry continues it from its own files.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::differences;

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_resdock"));
    c.env_remove("RESDOCK_KILL_AT")
        .env_remove("RAYON_NUM_THREADS");
    c
}

/// The pid of a running `resdock job … <id>` on `run` (from /proc).
fn job_pid(run: &Path, id: &str) -> Option<u32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmd
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        if args.iter().any(|a| a == "job")
            && args.iter().any(|a| Path::new(a) == run)
            && args.iter().any(|a| a == id)
        {
            return Some(pid);
        }
    }
    None
}

#[test]
fn a_local_sweep_of_two_jobs_writes_the_sequential_runs_bytes() {
    let tmp = std::env::temp_dir().join(format!("resdock-sweep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let tmp = std::fs::canonicalize(&tmp).unwrap();

    let seq_runs = tmp.join("seq");
    let o = bin()
        .args([
            "--threads",
            "1",
            "reproduce",
            "-q",
            "--quick",
            "--seeds",
            "2",
            "--runs",
        ])
        .arg(&seq_runs)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let seq: PathBuf = std::fs::read_dir(&seq_runs)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();

    let par = tmp.join("par");
    let o = bin()
        .args([
            "--threads",
            "1",
            "plan",
            "reproduce",
            "--quick",
            "--seeds",
            "2",
            "--run-dir",
        ])
        .arg(&par)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let plan = tmp.join("plan.jsonl");
    std::fs::write(&plan, &o.stdout).unwrap();
    let lines = String::from_utf8_lossy(&o.stdout).lines().count();
    assert_eq!(
        lines, 23,
        "demos, DP, curve, 6 PPO slots, 2 ablations' 3 jobs, 10 evaluations, report"
    );

    let sweep = bin()
        .args(["sweep", "--jobs", "2", "--retries", "1"])
        .arg(&plan)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Kill the first Resi training mid-run (it takes seconds even at the quick budget).
    let t0 = Instant::now();
    let pid = loop {
        if let Some(p) = job_pid(&par, "ppo/resi/0") {
            break p;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "the Resi job never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    std::thread::sleep(Duration::from_millis(1500));
    let killed = Command::new("kill")
        .args(["-9", &pid.to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let out = sweep.wait_with_output().unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(
        log.contains("ppo/resi/0 failed") && log.contains("retrying"),
        "{log}"
    );
    assert!(log.contains("sweep: 23 jobs finished"), "{log}");

    let diff = differences(&seq, &par);
    let diff: Vec<&String> = diff
        .iter()
        .filter(|d| !d.starts_with("sweep-logs"))
        .collect();
    assert!(
        diff.is_empty(),
        "the sweep's run differs from the sequential one: {diff:#?}"
    );

    // Run again, every job is complete: nothing is redone.
    let o = bin()
        .args(["job", "--run-dir"])
        .arg(&par)
        .arg("ppo/resi/0")
        .output()
        .unwrap();
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("already complete"));
    let _ = std::fs::remove_dir_all(&tmp);
}

/// `bench/summary.csv` without its `wall_s` column (wall-clock time per cell).
fn bench_rows(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let w = header.iter().position(|h| *h == "wall_s").unwrap();
    text.lines()
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != w)
                .map(|(_, c)| c)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

#[test]
fn a_benchmark_plan_swept_gives_the_sequential_benchmarks_bytes() {
    let tmp = std::env::temp_dir().join(format!("resdock-sweep-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let tmp = std::fs::canonicalize(&tmp).unwrap();
    let args = [
        "--quick",
        "--regimes",
        "demos-10",
        "--learners",
        "resi",
        "--seeds",
        "2",
        "-q",
    ];
    let seq = tmp.join("seq");
    let o = bin()
        .args(["--threads", "1", "bench"])
        .args(args)
        .arg("--run-dir")
        .arg(&seq)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let par = tmp.join("par");
    let o = bin()
        .args(["--threads", "1", "bench", "--plan"])
        .args(args)
        .arg("--run-dir")
        .arg(&par)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    // demos-10: demos, DP, its evaluation, 2 × (Resi, evaluation); scratch and its evaluation
    // on the default scene's directory; the tables.
    let ids: Vec<String> = text
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["id"]
                .as_str()
                .unwrap()
                .to_string()
        })
        .collect();
    assert_eq!(ids.len(), 10, "{ids:?}");
    assert!(
        ids.contains(&"default/ppo/scratch/0".to_string()),
        "{ids:?}"
    );
    assert!(
        !par.join("bench/demos-10/dp").exists(),
        "planning trains nothing"
    );
    let plan = tmp.join("plan.jsonl");
    std::fs::write(&plan, &text).unwrap();
    let o = bin()
        .args(["sweep", "--jobs", "2"])
        .arg(&plan)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    for regime in ["demos-10", "default"] {
        let diff = differences(
            &seq.join("bench").join(regime),
            &par.join("bench").join(regime),
        );
        assert!(diff.is_empty(), "{regime}: {diff:#?}");
    }
    assert_eq!(
        bench_rows(&seq.join("bench/summary.csv")),
        bench_rows(&par.join("bench/summary.csv"))
    );
    let _ = std::fs::remove_dir_all(&tmp);
}
