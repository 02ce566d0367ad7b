//! End-to-end test of `resdock bench --quick`: every regime and learner, two training seeds,
//! on the quick budget. Laws: `bench/summary.csv` has the documented columns and one row per
//! regime × method × seed, each row equal to the stage's own evaluation file; the `demos-10`
//! regime's demonstrations are the first episodes of the `default` regime's, to the bit; a
//! resumed finished bench trains nothing and rewrites the same tables; bad options are one-line
//! errors.

use std::path::{Path, PathBuf};
use std::process::Command;

use resdock_env::EpisodeDataset;
use resdock_experiments::bench::{LEARNERS, REGIMES, SUMMARY_HEADER};
use resdock_experiments::{read_eval_csv, RunDir};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_resdock"))
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("resdock-bench-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run_ok(cmd: &mut Command) -> String {
    let o = cmd.output().expect("runs the binary");
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "failed: {err}");
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The eval file of a summary row: `<regime or default for scratch of a demos regime>/eval/…`.
fn eval_file(root: &Path, regime: &str, method: &str, slot: usize) -> PathBuf {
    let home = if method == "scratch" && regime.starts_with("demos-") {
        "default"
    } else {
        regime
    };
    let name = if slot == 0 {
        method.to_string()
    } else {
        format!("{method}@seed{slot}")
    };
    RunDir::new(root.join("bench").join(home)).eval_csv(&name)
}

#[test]
fn bench_quick_end_to_end() {
    let dir = temp_dir("quick");
    let out = dir.join("run");
    run_ok(
        bin()
            .args(["-q", "bench", "--quick", "--seeds", "2", "--run-dir"])
            .arg(&out),
    );
    let bench = out.join("bench");
    let csv = std::fs::read_to_string(bench.join("summary.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some(SUMMARY_HEADER));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    // Per regime: the DP, every learner (resi, c-resi, td3, sac-chunk, dsrl) × 2 seeds, scratch.
    assert_eq!(rows.len(), REGIMES.len() * (1 + LEARNERS.len() * 2 + 1));
    for r in &rows {
        assert_eq!(r.len(), SUMMARY_HEADER.split(',').count());
        let slot: usize = r[2].parse().unwrap();
        let e = read_eval_csv(&eval_file(&out, r[0], r[1], slot)).unwrap();
        let f = |k: usize| r[k].parse::<f64>().unwrap();
        assert_eq!(f(3), 100.0 * e.success_rate, "{r:?}");
        assert_eq!(
            (f(4), f(5)),
            (100.0 * e.success_ci95.0, 100.0 * e.success_ci95.1)
        );
        assert_eq!(f(6), e.mean_steps_all);
        assert!(f(7) == e.mean_steps_success || (f(7).is_nan() && e.mean_steps_success.is_nan()));
        assert_eq!(r[8].parse::<usize>().unwrap(), e.episodes.len());
        let env_steps: u64 = r[9].parse().unwrap();
        assert_eq!(env_steps == 0, r[1] == "dp", "{r:?}");
        assert!(f(10) > 0.0, "{r:?}: wall time");
    }
    for reg in REGIMES {
        assert!(rows
            .iter()
            .any(|r| r[0] == reg.name && r[1] == "c-resi" && r[2] == "1"));
        for l in ["td3", "sac-chunk", "dsrl"] {
            assert!(rows
                .iter()
                .any(|r| r[0] == reg.name && r[1] == l && r[2] == "1"));
        }
        for ext in ["svg", "png"] {
            assert!(
                bench.join(format!("fig4_{}.{ext}", reg.name)).is_file(),
                "{}",
                reg.name
            );
        }
    }
    let md = std::fs::read_to_string(bench.join("summary.md")).unwrap();
    for reg in REGIMES {
        assert!(md.contains(&format!("## {}\n", reg.name)), "{}", reg.name);
    }
    // The demos regimes' demonstrations are the default's first episodes, to the bit.
    let all = EpisodeDataset::load(&RunDir::new(bench.join("default")).demos()).unwrap();
    for name in ["demos-20", "demos-10"] {
        let few = EpisodeDataset::load(&RunDir::new(bench.join(name)).demos()).unwrap();
        assert!(few.num_episodes() < all.num_episodes(), "{name}");
        for k in 0..few.num_episodes() {
            let (o, a) = few.episode(k).unwrap();
            let (o2, a2) = all.episode(k).unwrap();
            let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                (bits(o), bits(a)),
                (bits(o2), bits(a2)),
                "{name} episode {k}"
            );
        }
    }
    // Resuming the finished bench trains nothing and writes the same tables.
    let before = std::fs::read(out.join("bench/default/timings.csv")).unwrap();
    run_ok(bin().args(["-q", "bench", "--resume"]).arg(&out));
    assert_eq!(
        std::fs::read_to_string(bench.join("summary.csv")).unwrap(),
        csv
    );
    assert_eq!(
        std::fs::read(out.join("bench/default/timings.csv")).unwrap(),
        before
    );
    // Bad options: one line, non-zero exit.
    for (args, needle) in [
        (
            vec!["bench", "--quick", "--regimes", "servo-1hz"],
            "servo-1hz",
        ),
        (vec!["bench", "--quick", "--learners", "expo"], "expo"),
        (vec!["bench", "--quick", "--seeds", "0"], "seeds"),
    ] {
        let o = bin()
            .args(&args)
            .arg("--run-dir")
            .arg(dir.join("bad"))
            .output()
            .unwrap();
        assert!(!o.status.success(), "{args:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        let lines: Vec<&str> = e.lines().filter(|l| !l.trim().is_empty()).collect();
        assert_eq!(lines.len(), 1, "{args:?}: {e}");
        assert!(lines[0].contains(needle), "{args:?}: {e}");
    }
    let o = bin()
        .args(["bench", "--resume"])
        .arg(&out)
        .args(["--seeds", "4"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    std::fs::remove_dir_all(&dir).unwrap();
}
