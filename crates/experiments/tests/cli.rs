//! End-to-end tests of the `resdock` binary: the whole pipeline on a tiny budget, `report` on a
//! committed fixture, and one-line errors with a non-zero exit for bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use resdock_experiments::{report, ConfigSource, ExperimentConfig, PolicyKind, PpoStage, RunDir};

/// Smaller than `--quick` (laid over it): 2 demos, 3 DP epochs, a 150-step time limit, 4 envs, 128 PPO steps.
const TINY: &str = r#"
[task.episode]
time_limit = 150
[demos]
n = 2
[dp]
epochs = 3
snapshot_every = 2
[eval]
episodes = 4
curve_episodes = 4
[budget]
num_envs = 4
threads = 2
residual_env_steps = 128
chunk_env_steps = 128
scratch_env_steps = 128
eval_every = 64
"#;

/// `(epochs, steps, every weight flattened)` of a DP checkpoint (its bytes are not canonical:
/// the header's metadata order may differ between two writes of the same checkpoint).
fn dp_weights(path: &Path) -> (usize, usize, Vec<(String, Vec<f32>)>) {
    let ck = resdock_diffusion::Checkpoint::load(path).unwrap();
    let w = ck
        .weights()
        .iter()
        .map(|(k, t)| (k.clone(), t.flatten_all().unwrap().to_vec1().unwrap()))
        .collect();
    (ck.epochs(), ck.steps(), w)
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_resdock"))
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("resdock-exp-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(cmd: &mut Command) -> Output {
    cmd.output().expect("runs the binary")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A failing command: non-zero exit and exactly one line on stderr that contains `needle`.
fn assert_one_line_error(o: &Output, needle: &str) {
    assert!(
        !o.status.success(),
        "expected failure, stderr: {}",
        stderr(o)
    );
    let e = stderr(o);
    let lines: Vec<&str> = e.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "not one line: {e:?}");
    assert!(
        lines[0].contains(needle),
        "{:?} does not mention {needle:?}",
        lines[0]
    );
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

/// `reproduce --quick` (with the tiny overlay) writes every artifact, each parses and agrees
/// with the config; `report` redraws the same table; `--resume` of a finished run runs nothing.
#[test]
fn reproduce_quick_end_to_end() {
    let tmp = temp_dir("e2e");
    let cfg_path = tmp.join("tiny.toml");
    std::fs::write(&cfg_path, TINY).unwrap();
    let runs = tmp.join("runs");
    let o = run(bin()
        .args(["reproduce", "--quick", "-q", "--seeds", "2", "--config"])
        .arg(&cfg_path)
        .arg("--runs")
        .arg(&runs));
    assert!(o.status.success(), "reproduce failed: {}", stderr(&o));
    let root = only_subdir(&runs);
    let name = root.file_name().unwrap().to_str().unwrap().to_string();
    assert!(name.ends_with("_reproduce-quick_0"), "{name}");
    let run = RunDir::new(&root);

    // The resolved config is the one the sources give.
    let mut want = ExperimentConfig::load(&ConfigSource {
        quick: true,
        file: Some(&cfg_path),
        ..Default::default()
    })
    .unwrap();
    want.budget.ppo_seeds = 2;
    let cfg = run.load_config().unwrap();
    assert_eq!(cfg, want);

    // Demonstrations and the DP.
    let demos = resdock_env::EpisodeDataset::load(&run.demos()).unwrap();
    assert_eq!(demos.num_episodes(), cfg.demos.n);
    assert!(run.demo_report().exists());
    resdock_experiments::load_dp(&cfg, &run, 0).unwrap();
    let loss = std::fs::read_to_string(run.dp_dir().join("loss.csv")).unwrap();
    assert_eq!(loss.lines().count(), 1 + cfg.dp.epochs);

    // PPO stages: checkpoints load, the curve ends at the budget.
    for stage in [PpoStage::Residual, PpoStage::Chunk, PpoStage::Scratch] {
        let ck = resdock_ppo::Checkpoint::load(&run.ppo_final(stage)).unwrap();
        assert_eq!(&ck.config, cfg.ppo(stage));
        let curve =
            resdock_experiments::read_curve_csv(&run.ppo_dir(stage).join("eval.csv")).unwrap();
        assert!(curve.len() >= 2, "{stage:?}: {curve:?}");
        assert_eq!(curve[0].env_steps, 0.0);
        assert_eq!(curve.last().unwrap().env_steps, ck.env_steps as f64);
        assert!(run.ppo_dir(stage).join("metrics.csv").exists());
    }

    // Table 1 evaluations on exactly the held-out seeds, and a report that matches them.
    let mut rows = Vec::new();
    // `reproduce` is the paper's pipeline: every policy of Table 1, not the off-policy learners.
    for p in PolicyKind::ALL
        .into_iter()
        .filter(|p| !PolicyKind::OFFPOLICY.contains(p))
    {
        let r = resdock_experiments::read_eval_csv(&run.eval_csv(p.name())).unwrap();
        let seeds: Vec<u64> = r.episodes.iter().map(|e| e.seed).collect();
        assert_eq!(seeds, cfg.eval.seeds(), "{p:?}");
        assert!(r
            .episodes
            .iter()
            .all(|e| e.steps >= 1 && e.steps <= cfg.task.episode.time_limit));
        // Every failed episode carries its failure class, no successful one does.
        assert!(
            r.episodes.iter().all(|e| e.success == e.label.is_none()),
            "{p:?}: {:?}",
            r.episodes
        );
        rows.push((p, r));
    }
    let table = std::fs::read_to_string(run.report_dir().join("table1.md")).unwrap();
    assert_eq!(table, report::table1_markdown(&rows));

    // Each learned policy's Table 1 evaluation recorded its gallery as it ran: the first
    // episode of each outcome class, each ending as its row says, with the frames the
    // simulator gives for the recorded actions (a fresh env driven open loop by them
    // reproduces every frame bit for bit).
    for (p, r) in rows.iter().filter(|(p, _)| *p != PolicyKind::Expert) {
        let path = run.eval_dir().join(format!("{}.gallery.json", p.name()));
        let g = resdock_experiments::replay::read_gallery_file(&path)
            .unwrap()
            .unwrap_or_else(|| panic!("{p:?}: no gallery"));
        let picks = resdock_experiments::replay::gallery_picks(r);
        assert_eq!(
            g.episodes.iter().map(|e| e.seed).collect::<Vec<_>>(),
            {
                let mut s: Vec<u64> = picks.iter().map(|p| p.0).collect();
                s.sort_by_key(|x| r.episodes.iter().position(|e| e.seed == *x));
                s
            },
            "{p:?}"
        );
        for ep in &g.episodes {
            let row = r.episodes.iter().find(|e| e.seed == ep.seed).unwrap();
            assert_eq!(
                (ep.success, &ep.failure),
                (row.success, &row.label),
                "{p:?}"
            );
            assert_eq!(ep.frames.len(), row.steps as usize + 1, "{p:?}");
            let mut env = resdock_experiments::replay::RecordingEnv::new(cfg.task.clone()).unwrap();
            use resdock_env::Env;
            env.reset(Some(ep.seed)).unwrap();
            for f in &ep.frames[1..] {
                env.step(&f.action).unwrap();
            }
            let again = &env
                .finished()
                .expect("the open-loop replay ends too")
                .frames;
            assert_eq!(again.len(), ep.frames.len(), "{p:?} seed {}", ep.seed);
            for (a, b) in again.iter().zip(&ep.frames) {
                let mut b = b.clone();
                b.residual = [0.0; 6];
                assert_eq!(a, &b, "{p:?} seed {} step {}", ep.seed, b.step);
            }
        }
        let resid = g
            .episodes
            .iter()
            .flat_map(|e| &e.frames)
            .any(|f| f.residual.iter().any(|x| *x != 0.0));
        assert_eq!(
            resid,
            *p != PolicyKind::Dp && *p != PolicyKind::DpClean,
            "{p:?}"
        );
    }
    let index = std::fs::read_to_string(run.report_dir().join("index.html")).unwrap();
    assert!(index.contains("the evaluation's episode"));

    // `replay` writes one page with its recording inline. The expert's episode runs one env as
    // its evaluation does, so the replay is that Table 1 episode: one frame per control step
    // plus the reset state, and the same outcome.
    let seed = cfg.eval.seeds()[0];
    let page = tmp.join("expert.html");
    let replay = |args: &[&str], out: &Path| {
        bin()
            .args(["replay", "-q", "--run-dir"])
            .arg(&root)
            .args(args)
            .arg("-o")
            .arg(out)
            .output()
            .unwrap()
    };
    let o = replay(&["--policy", "expert", "--seed", &seed.to_string()], &page);
    assert!(o.status.success(), "replay failed: {}", stderr(&o));
    let html = std::fs::read_to_string(&page).unwrap();
    let open = "<script type=\"application/json\" id=\"resdock-data\">";
    let start = html.find(open).expect("the recording is embedded") + open.len();
    let len = html[start..].find("</script>").unwrap();
    let data: serde_json::Value = serde_json::from_str(&html[start..start + len]).unwrap();
    let ep = &data["episodes"][0];
    let want = &rows
        .iter()
        .find(|(p, _)| *p == PolicyKind::Expert)
        .unwrap()
        .1
        .episodes[0];
    assert_eq!(ep["seed"].as_u64(), Some(seed));
    assert_eq!(ep["success"].as_bool(), Some(want.success));
    assert_eq!(
        ep["frames"].as_array().unwrap().len(),
        want.steps as usize + 1
    );
    // A seed the DP's evaluation kept is replayed from that recording: the page carries the
    // evaluation's episode itself.
    let g = resdock_experiments::replay::read_gallery_file(&run.eval_dir().join("dp.gallery.json"))
        .unwrap()
        .unwrap();
    let kept = &g.episodes[g.episodes.len() - 1];
    let page = tmp.join("dp.html");
    let o = replay(&["--policy", "dp", "--seed", &kept.seed.to_string()], &page);
    assert!(o.status.success(), "replay failed: {}", stderr(&o));
    let html = std::fs::read_to_string(&page).unwrap();
    let start = html.find(open).unwrap() + open.len();
    let len = html[start..].find("</script>").unwrap();
    let data: serde_json::Value = serde_json::from_str(&html[start..start + len]).unwrap();
    let shown: resdock_experiments::replay::ReplayEpisode =
        serde_json::from_value(data["episodes"][0].clone()).unwrap();
    assert_eq!(&shown, kept);
    // `--format rrd`: a rerun recording with the `rerun` feature; without it a one-line error
    // that names the feature, and no file.
    let rrd = tmp.join("expert.rrd");
    let o = bin()
        .args([
            "replay",
            "-q",
            "--format",
            "rrd",
            "--policy",
            "expert",
            "--run-dir",
        ])
        .arg(&root)
        .arg("-o")
        .arg(&rrd)
        .output()
        .unwrap();
    if cfg!(feature = "rerun") {
        assert!(o.status.success(), "replay --format rrd: {}", stderr(&o));
        let bytes = std::fs::read(&rrd).unwrap();
        assert_eq!(&bytes[..4], b"RRF2", "an .rrd file");
        assert!(bytes.len() > 10_000, "{} bytes", bytes.len());
    } else {
        assert_one_line_error(&o, "`rerun` feature");
        assert!(!rrd.exists());
    }
    // A policy that is not in the run is a one-line error naming it, and writes nothing.
    let bad = tmp.join("bad.html");
    let o = replay(&["--policy", "no-such-policy"], &bad);
    assert!(!o.status.success() && stderr(&o).contains("no-such-policy") && !bad.exists());
    let csv = std::fs::read_to_string(run.report_dir().join("table1.csv")).unwrap();
    // Every Table 1 policy but the off-policy learners, which `reproduce` does not train
    // (the header line is the one more).
    assert_eq!(
        csv.lines().count(),
        PolicyKind::ALL.len() - PolicyKind::OFFPOLICY.len() + 1
    );
    let svg = std::fs::read_to_string(run.report_dir().join("fig4.svg")).unwrap();
    assert!(
        svg.contains("<svg")
            && svg.contains("Resi (per-step residual)")
            && svg.contains("over 2 seeds")
            && svg.contains("band: min–max over training seeds")
    );
    let png = std::fs::read(run.report_dir().join("fig4.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let timings = std::fs::read_to_string(run.timings()).unwrap();
    // demos, dp, dp-curve; 3 PPO stages × 2 seeds; the paper-log-std residual; the clean-demos
    // DP's two stages; one evaluation per policy but the off-policy learners, and one of each
    // seeded policy's slot 1.
    assert_eq!(
        timings.lines().count(),
        1 + 3
            + 2 * 3
            + 1
            + 2
            + (PolicyKind::ALL.len() - PolicyKind::OFFPOLICY.len())
            + PolicyKind::SEEDED.len(),
        "{timings}"
    );
    for p in PolicyKind::SEEDED {
        let stage = format!("eval-{}#1,", p.name());
        assert!(timings.lines().any(|l| l.starts_with(&stage)), "{timings}");
        assert!(run.eval_csv(&format!("{}@seed1", p.name())).exists());
    }
    // The paper-log-std ablation: Resi's config but the paper's exploration, one seed, trained
    // on the run's own DP (no DP of its own).
    let paper = resdock_experiments::paper_std_run(&run);
    let pcfg = paper.load_config().unwrap();
    assert_eq!(pcfg.residual.log_std_init, -3.0);
    assert_eq!(
        resdock_ppo::PpoConfig {
            log_std_init: cfg.residual.log_std_init,
            ..pcfg.residual.clone()
        },
        cfg.residual
    );
    let ck = resdock_ppo::Checkpoint::load(&paper.ppo_final(PpoStage::Residual)).unwrap();
    assert_eq!(ck.config, pcfg.residual);
    assert!(!paper.dp_policy().exists() && !paper.ppo_slot_dir(PpoStage::Residual, 1).exists());
    let metrics = |d: PathBuf| std::fs::read_to_string(d.join("metrics.csv")).unwrap();
    assert_ne!(
        metrics(paper.ppo_dir(PpoStage::Residual)),
        metrics(run.ppo_dir(PpoStage::Residual))
    );
    // The demonstrations' statistics, per tier, and the clean-demos ablation's own run.
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.demo_stats()).unwrap()).unwrap();
    assert!(
        stats["overall"]["mean_length"].as_f64().unwrap() > 0.0
            && !stats["tiers"].as_object().unwrap().is_empty(),
        "{stats}"
    );
    assert!(stats["tiers"]
        .as_object()
        .unwrap()
        .keys()
        .all(|k| ["better", "okay", "worse"].contains(&k.as_str())));
    let clean = resdock_experiments::clean_run(&run);
    assert_eq!(
        clean.load_config().unwrap().demos.operator,
        resdock_task::OperatorKind::Scripted
    );
    let clean_stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(clean.demo_stats()).unwrap()).unwrap();
    assert!(
        clean_stats["tiers"]["scripted"]["num_demos"]
            .as_u64()
            .unwrap()
            >= 1,
        "{clean_stats}"
    );
    // --seeds 2: a second training seed per PPO stage in <stage>/seed_1/, with its own curve
    // (a different seed, so different training), and Fig. 4 draws the mean and spread.
    for s in [PpoStage::Residual, PpoStage::Chunk, PpoStage::Scratch] {
        let (a, b) = (run.ppo_slot_dir(s, 0), run.ppo_slot_dir(s, 1));
        assert!(
            b.join("checkpoints/final.safetensors").exists() && b.join("eval.csv").exists(),
            "{}",
            b.display()
        );
        assert_ne!(
            std::fs::read_to_string(a.join("metrics.csv")).unwrap(),
            std::fs::read_to_string(b.join("metrics.csv")).unwrap()
        );
    }
    // Table 1 over training seeds: each seeded method's two slots, read from their evaluations.
    let seeded = std::fs::read_to_string(run.report_dir().join("table1_seeds.csv")).unwrap();
    for p in PolicyKind::SEEDED {
        for j in 0..2 {
            let name = if j == 0 {
                p.name().to_string()
            } else {
                format!("{}@seed{j}", p.name())
            };
            let r = resdock_experiments::read_eval_csv(&run.eval_csv(&name)).unwrap();
            let row = format!("{},{j},{:.4},", p.name(), 100.0 * r.success_rate);
            assert!(seeded.contains(&row), "{row} not in {seeded}");
        }
    }
    let seeds_md = std::fs::read_to_string(run.report_dir().join("table1_seeds.md")).unwrap();
    assert!(
        seeds_md.contains("| Residual RL (Ours) | 2 |"),
        "{seeds_md}"
    );
    assert!(
        seeds_md.contains("| Resi (per-step residual) | 2 |"),
        "{seeds_md}"
    );
    // `eval --seed-slot 1` evaluates the same policy again: the same episodes, bit for bit.
    let resi1 = std::fs::read_to_string(run.eval_csv("resi@seed1")).unwrap();
    std::fs::remove_file(run.eval_csv("resi@seed1")).unwrap();
    let o = run_cmd(
        bin()
            .args([
                "eval",
                "-q",
                "--policy",
                "resi",
                "--seed-slot",
                "1",
                "--run-dir",
            ])
            .arg(&root),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(run.eval_csv("resi@seed1")).unwrap(),
        resi1
    );
    // A policy without slots, a slot the run lacks, and a slot beside --checkpoint are refused.
    for (args, needle) in [
        (
            vec!["--policy", "dp", "--seed-slot", "1"],
            "which is trained once",
        ),
        (
            vec!["--policy", "c-resi", "--seed-slot", "2"],
            "has PPO seed slots 0…1 only",
        ),
        (
            vec![
                "--policy",
                "resi",
                "--seed-slot",
                "1",
                "--checkpoint",
                "x.safetensors",
            ],
            "error: config: `seed-slot` names a checkpoint itself; give it or a checkpoint, not both",
        ),
    ] {
        let o = run_cmd(bin().arg("eval").args(&args).arg("--run-dir").arg(&root));
        assert_one_line_error(&o, needle);
    }
    // The DP curve: one row per snapshot (3 epochs, a snapshot every 2, and the final one),
    // its last row the final checkpoint, drawn in the report.
    let curve = std::fs::read_to_string(root.join("dp/curve.csv")).unwrap();
    let epochs: Vec<&str> = curve
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(epochs, ["2", "3"], "{curve}");
    assert_eq!(
        dp_weights(&root.join("dp/snapshots/epoch_0003.safetensors")),
        dp_weights(&run.dp_policy())
    );
    assert!(
        std::fs::read_to_string(run.report_dir().join("dp_curve.svg"))
            .unwrap()
            .contains("<svg")
    );
    // Every stage row carries the process's peak memory so far, non-decreasing down the file
    // up to the kernel's lazy high-water accounting (VmHWM may read the current RSS until the
    // high-water mark is next folded in, so it can dip by a little): within 5 % of the running max.
    let field = |l: &str, k: usize| -> f64 { l.split(',').nth(k).unwrap().parse().unwrap() };
    let peaks: Vec<f64> = timings.lines().skip(1).map(|l| field(l, 4)).collect();
    let mut max = 0.0f64;
    for &p in &peaks {
        assert!(p > 1.0 && p >= 0.95 * max, "{timings}");
        max = max.max(p);
    }
    // And its CPU seconds, every thread: at most the wall time on every core (one tick of slack).
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
    for l in timings.lines().skip(1) {
        let (wall, cpu) = (field(l, 1), field(l, 5));
        assert!(cpu >= 0.0 && cpu <= wall * cores + 0.02, "{l}");
    }

    // `report` again gives the same table; `--resume` on a finished run runs no stage.
    std::fs::remove_dir_all(run.report_dir()).unwrap();
    let o = run_cmd(bin().arg("report").arg(&root).arg("-q"));
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(run.report_dir().join("table1.md")).unwrap(),
        table
    );
    let o = run_cmd(bin().arg("reproduce").arg("--resume").arg(&root));
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("reproduce: 0 stages"), "{}", stderr(&o));
    // `--resume --seeds K` adds seed slots to a finished run (and refuses to remove them).
    let o = run_cmd(
        bin()
            .args(["reproduce", "--seeds", "1", "--resume"])
            .arg(&root),
    );
    assert_one_line_error(&o, "can be added, not removed");
    let o = run_cmd(
        bin()
            .args(["reproduce", "-q", "--seeds", "3", "--resume"])
            .arg(&root),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(run.load_config().unwrap().budget.ppo_seeds, 3);
    for stage in [PpoStage::Residual, PpoStage::Chunk, PpoStage::Scratch] {
        assert!(
            run.ppo_slot_final(stage, 2).is_file(),
            "{stage:?} slot 2 not trained"
        );
    }
    let seeds_md = std::fs::read_to_string(run.report_dir().join("table1_seeds.md")).unwrap();
    assert!(
        seeds_md.contains("| Residual RL (Ours) | 3 |"),
        "{seeds_md}"
    );
    assert_eq!(
        std::fs::read_to_string(run.report_dir().join("table1.md")).unwrap(),
        table,
        "Table 1 changed by adding seeds"
    );

    // `eval` overrides write tagged files beside (never over) Table 1's: shifted seeds, and an
    // earlier DP snapshot; the expert has no checkpoint.
    let dp_csv = std::fs::read_to_string(run.eval_csv("dp")).unwrap();
    let eval_dp2 = || {
        let mut c = bin();
        c.args([
            "eval",
            "-q",
            "--policy",
            "dp",
            "--episodes",
            "2",
            "--run-dir",
        ])
        .arg(&root);
        c
    };
    let o = run_cmd(eval_dp2().args(["--seed-offset", "100"]));
    assert!(o.status.success(), "{}", stderr(&o));
    let shifted = std::fs::read_to_string(run.eval_csv("dp@episodes2@offset100")).unwrap();
    let seeds: Vec<&str> = shifted
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(
        seeds,
        [
            (cfg.eval.seed_base + 100).to_string(),
            (cfg.eval.seed_base + 101).to_string()
        ]
    );
    let snap = root.join("dp/snapshots/epoch_0002.safetensors");
    let o = run_cmd(eval_dp2().arg("--checkpoint").arg(&snap));
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(run.eval_csv("dp@episodes2@epoch_0002"))
            .unwrap()
            .lines()
            .count(),
        3
    );
    // Fewer episodes alone are not Table 1's evaluation either.
    let o = run_cmd(&mut eval_dp2());
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(run.eval_csv("dp@episodes2"))
            .unwrap()
            .lines()
            .count(),
        3
    );
    assert_eq!(
        std::fs::read_to_string(run.eval_csv("dp")).unwrap(),
        dp_csv,
        "Table 1's file was touched"
    );
    // `--record-failures` keeps every failed episode of the evaluation, in seed order, each
    // ending as its row; the evaluation's results do not change. Scratch fails every quick
    // episode, so the file is not empty.
    let scratch_csv = std::fs::read_to_string(run.eval_csv("scratch")).unwrap();
    let record_failures = |policy: &str| {
        run_cmd(
            bin()
                .args(["eval", "-q", "--record-failures", "--policy", policy])
                .arg("--run-dir")
                .arg(&root),
        )
    };
    let o = record_failures("scratch");
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(run.eval_csv("scratch")).unwrap(),
        scratch_csv
    );
    let rows = resdock_experiments::read_eval_csv(&run.eval_csv("scratch")).unwrap();
    let failed: Vec<_> = rows.episodes.iter().filter(|e| !e.success).collect();
    assert!(!failed.is_empty());
    let kept = resdock_experiments::replay::read_gallery_file(
        &run.eval_dir().join("scratch.failures.json"),
    )
    .unwrap()
    .expect("a failures file");
    assert_eq!(
        kept.episodes.iter().map(|e| e.seed).collect::<Vec<_>>(),
        failed.iter().map(|e| e.seed).collect::<Vec<_>>()
    );
    for (ep, row) in kept.episodes.iter().zip(&failed) {
        assert_eq!((ep.success, &ep.failure), (false, &row.label));
        assert_eq!(ep.frames.len(), row.steps as usize + 1);
    }
    let o = record_failures("expert");
    assert_one_line_error(&o, "only learned policies");
    let o = run_cmd(
        bin()
            .args(["eval", "-q", "--policy", "expert", "--run-dir"])
            .arg(&root)
            .arg("--checkpoint")
            .arg(&snap),
    );
    assert!(
        !o.status.success() && stderr(&o).contains("expert has no checkpoint"),
        "{}",
        stderr(&o)
    );
    // An evaluation override: a perturbed task (observation noise) for the residual policy,
    // tagged with the file's stem and kept beside its results; one that would change the
    // trained policies' inputs is refused by name.
    let resi_csv = std::fs::read_to_string(run.eval_csv("resi")).unwrap();
    let noisy = tmp.join("noisy.toml");
    std::fs::write(
        &noisy,
        "[task.observation]\nnoise = true\n[eval]\nepisodes = 2\n",
    )
    .unwrap();
    let o = run_cmd(
        bin()
            .args(["eval", "-q", "--policy", "resi", "--run-dir"])
            .arg(&root)
            .arg("--override")
            .arg(&noisy),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(run.eval_csv("resi@noisy"))
            .unwrap()
            .lines()
            .count(),
        3
    );
    assert!(run.eval_dir().join("resi@noisy.override.toml").is_file());
    assert_eq!(
        std::fs::read_to_string(run.eval_csv("resi")).unwrap(),
        resi_csv,
        "Table 1's file was touched"
    );
    let bad = tmp.join("world.toml");
    std::fs::write(&bad, "[task.observation]\nframe = \"world\"\n").unwrap();
    let o = run_cmd(
        bin()
            .args(["eval", "-q", "--policy", "dp", "--run-dir"])
            .arg(&root)
            .arg("--override")
            .arg(&bad),
    );
    assert_one_line_error(&o, "task.observation.frame");

    // Determinism: the same config in a fresh run directory gives bit-identical demos and DP.
    let again = RunDir::new(tmp.join("again"));
    let o = run_cmd(
        bin()
            .args(["collect-demos", "--quick", "-q", "--config"])
            .arg(&cfg_path)
            .arg("--run-dir")
            .arg(again.root()),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run_cmd(
        bin()
            .args(["train-dp", "-q", "--run-dir"])
            .arg(again.root()),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    // (Compared by content: the safetensors metadata map is written in hash order.)
    let (a, b) = (
        resdock_env::EpisodeDataset::load(&again.demos()).unwrap(),
        demos,
    );
    assert!(
        a.obs() == b.obs() && a.actions() == b.actions() && a.episode_ends() == b.episode_ends(),
        "demos differ"
    );
    let (a, b) = (
        resdock_diffusion::Checkpoint::load(&again.dp_policy()).unwrap(),
        resdock_diffusion::Checkpoint::load(&run.dp_policy()).unwrap(),
    );
    assert_eq!(
        a.weights().keys().collect::<Vec<_>>(),
        b.weights().keys().collect::<Vec<_>>()
    );
    for (k, t) in a.weights() {
        let (x, y) = (
            t.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            b.weights()[k]
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap(),
        );
        assert!(
            x == y,
            "DP weight {k} differs between two runs of the same config"
        );
    }
    // The off-policy TD3 residual on the same run: trained by `train-residual --learner td3`
    // into td3/, evaluated by `eval --policy td3` through the shared composition, drawn as a
    // Table 1 row once evaluated; the same seed gives the same agent file, to the byte.
    let o = run_cmd(
        bin()
            .args(["train-residual", "-q", "--learner", "td3", "--run-dir"])
            .arg(&root),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    for f in [
        "eval.csv",
        "metrics.csv",
        "agent.safetensors",
        "summary.json",
        "config.json",
    ] {
        assert!(root.join("td3").join(f).is_file(), "td3/{f}");
    }
    let agent = std::fs::read(root.join("td3/agent.safetensors")).unwrap();
    let curve = resdock_experiments::read_curve_csv(&root.join("td3/eval.csv")).unwrap();
    assert_eq!(curve.first().map(|p| p.env_steps), Some(0.0));
    std::fs::remove_file(root.join("td3/summary.json")).unwrap();
    let o = run_cmd(
        bin()
            .args(["train-residual", "-q", "--learner", "td3", "--run-dir"])
            .arg(&root),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read(root.join("td3/agent.safetensors")).unwrap(),
        agent
    );
    let o = run_cmd(
        bin()
            .args(["eval", "-q", "--policy", "td3", "--run-dir"])
            .arg(&root),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(run.eval_csv("td3").is_file());
    let o = run_cmd(bin().arg("report").arg(&root).arg("-q"));
    assert!(o.status.success(), "{}", stderr(&o));
    let t1 = std::fs::read_to_string(run.report_dir().join("table1.md")).unwrap();
    assert!(t1.contains("| TD3 residual (off-policy, ResFiT) |"), "{t1}");
    let o = run_cmd(
        bin()
            .args([
                "train-residual",
                "--learner",
                "td3",
                "--mode",
                "chunk",
                "--run-dir",
            ])
            .arg(&root),
    );
    assert_one_line_error(&o, "the TD3 residual is per-step");

    // The chunk-level SAC residual (Policy Decorator): trained, resumed as complete,
    // evaluated through the shared composition, a row of Table 1 and a Fig. 4 curve.
    let o = run_cmd(
        bin()
            .args([
                "train-residual",
                "-q",
                "--learner",
                "sac-chunk",
                "--run-dir",
            ])
            .arg(&root),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let sac = root.join("sac-chunk");
    for f in [
        "eval.csv",
        "metrics.csv",
        "agent.safetensors",
        "summary.json",
        "config.json",
    ] {
        assert!(sac.join(f).is_file(), "sac-chunk/{f}");
    }
    let agent = std::fs::read(sac.join("agent.safetensors")).unwrap();
    let (_, scfg) = resdock_offpolicy::SacChunkAgent::load(&sac.join("agent.safetensors")).unwrap();
    assert_eq!(scfg, cfg.sac_chunk);
    let o = run_cmd(
        bin()
            .args([
                "train-residual",
                "-q",
                "--learner",
                "sac-chunk",
                "--resume",
                "--run-dir",
            ])
            .arg(&root),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read(sac.join("agent.safetensors")).unwrap(), agent);
    let o = run_cmd(
        bin()
            .args(["eval", "-q", "--policy", "sac-chunk", "--run-dir"])
            .arg(&root),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let r = resdock_experiments::read_eval_csv(&run.eval_csv("sac-chunk")).unwrap();
    assert_eq!(
        r.episodes.iter().map(|e| e.seed).collect::<Vec<_>>(),
        cfg.eval.seeds()
    );
    let o = run_cmd(bin().arg("report").arg(&root).arg("-q"));
    assert!(o.status.success(), "{}", stderr(&o));
    let t1 = std::fs::read_to_string(run.report_dir().join("table1.md")).unwrap();
    assert!(
        t1.contains("| Chunk-SAC residual (off-policy, Policy Decorator) |"),
        "{t1}"
    );
    let o = run_cmd(
        bin()
            .args([
                "train-residual",
                "--learner",
                "sac-chunk",
                "--mode",
                "per-step",
                "--run-dir",
            ])
            .arg(&root),
    );
    assert_one_line_error(&o, "the chunk-SAC residual is chunk-level");

    // DSRL: the DP steered through its initial noise, trained, evaluated, a row of Table 1.
    let o = run_cmd(
        bin()
            .args(["train-residual", "-q", "--learner", "dsrl", "--run-dir"])
            .arg(&root),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let (_, dcfg) = resdock_offpolicy::DsrlAgent::load(
        &root.join("dsrl/agent.safetensors"),
        resdock_task::action::ACTION_DIM,
    )
    .unwrap();
    assert_eq!(dcfg, cfg.dsrl);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("dsrl/summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["env_steps"], cfg.dsrl.total_env_steps);
    let o = run_cmd(
        bin()
            .args(["eval", "-q", "--policy", "dsrl", "--run-dir"])
            .arg(&root),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(run.eval_csv("dsrl").is_file());
    let o = run_cmd(bin().arg("report").arg(&root).arg("-q"));
    assert!(o.status.success(), "{}", stderr(&o));
    let t1 = std::fs::read_to_string(run.report_dir().join("table1.md")).unwrap();
    assert!(t1.contains("| DSRL (SAC on the DP's noise) |"), "{t1}");
    let o = run_cmd(
        bin()
            .args([
                "train-residual",
                "--learner",
                "dsrl",
                "--mode",
                "chunk",
                "--run-dir",
            ])
            .arg(&root),
    );
    assert_one_line_error(&o, "DSRL steers the DP's noise");

    // The wrist wrench in the residual's observation (issue: the residual may see more than
    // its DP): the run's demos and DP under `[task.observation] wrench = true`. The DP runs
    // on the 26-D observation's 20-D prefix, so its evaluation is the 20-D run's, byte for
    // byte (the sensor is noiseless by default); PPO's and TD3's residuals learn on 26-D.
    let wrun_dir = tmp.join("wrench");
    std::fs::create_dir_all(&wrun_dir).unwrap();
    for d in ["demos", "dp"] {
        let o = run_cmd(
            Command::new("cp")
                .arg("-r")
                .arg(root.join(d))
                .arg(&wrun_dir),
        );
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let mut wcfg = cfg.clone();
    wcfg.task.observation.wrench = true;
    std::fs::write(wrun_dir.join("config.toml"), wcfg.to_toml_string().unwrap()).unwrap();
    let wrun = RunDir::new(&wrun_dir);
    for args in [
        &["train-residual", "-q"][..],
        &["train-residual", "-q", "--learner", "td3"],
    ] {
        let o = run_cmd(bin().args(args).arg("--run-dir").arg(&wrun_dir));
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    }
    let ck = resdock_ppo::Checkpoint::load(&wrun.ppo_final(PpoStage::Residual)).unwrap();
    assert_eq!(ck.agent.obs_dim(), resdock_task::observation::OBS_DIM + 6);
    for p in ["dp", "resi", "td3"] {
        let o = run_cmd(
            bin()
                .args(["eval", "-q", "--policy", p, "--run-dir"])
                .arg(&wrun_dir),
        );
        assert!(o.status.success(), "eval {p}: {}", stderr(&o));
    }
    assert_eq!(
        std::fs::read(wrun.eval_csv("dp")).unwrap(),
        std::fs::read(run.eval_csv("dp")).unwrap(),
        "the DP on the wrench observation sees the paper's 20-D prefix"
    );
    std::fs::remove_dir_all(&tmp).ok();
}

fn run_cmd(cmd: &mut Command) -> Output {
    run(cmd)
}

/// `report` on the committed fixture run (tiny CSVs) produces exactly the expected table (Table 1
/// and the failure taxonomy).
#[test]
fn report_on_fixture_gives_expected_table() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/report_run");
    let tmp = temp_dir("fixture");
    for sub in ["eval", "residual", "chunk"] {
        std::fs::create_dir_all(tmp.join(sub)).unwrap();
        for e in std::fs::read_dir(fixture.join(sub)).unwrap() {
            let p = e.unwrap().path();
            std::fs::copy(&p, tmp.join(sub).join(p.file_name().unwrap())).unwrap();
        }
    }
    let o = run(bin().arg("report").arg(&tmp).arg("-q"));
    assert!(o.status.success(), "{}", stderr(&o));
    let got = std::fs::read_to_string(tmp.join("report/table1.md")).unwrap();
    let want = std::fs::read_to_string(fixture.parent().unwrap().join("report_expected_table1.md"))
        .unwrap();
    assert_eq!(got, want);
    assert!(tmp.join("report/fig4.svg").exists() && tmp.join("report/fig4.png").exists());
    // No expert row without an expert evaluation; the CSV has the four methods.
    let csv = std::fs::read_to_string(tmp.join("report/table1.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5);
    // The failure taxonomy: its own files, the same table as in table1.md; the fixture's DP and
    // scratch CSVs predate the `failure` column (not recorded), C-Resi's and Resi's have it.
    let failures = std::fs::read_to_string(tmp.join("report/failures.md")).unwrap();
    assert!(got.ends_with(&failures));
    let csv = std::fs::read_to_string(tmp.join("report/failures.csv")).unwrap();
    assert!(
        csv.contains("\nc-resi,4,2,50.0000,1,0,0.0000,0,0.0000,1,25.0000,")
            && csv.contains("\ndp,4,3,75.0000,0,,"),
        "{csv}"
    );
    std::fs::remove_dir_all(&tmp).ok();
}

/// Bad input exits non-zero with a one-line message.
#[test]
fn bad_cli_input_is_a_one_line_error() {
    let tmp = temp_dir("badcli");
    let runs = tmp.join("runs");
    let o = run(bin()
        .args(["eval", "--policy", "ppo"])
        .arg("--runs")
        .arg(&runs));
    assert_one_line_error(&o, "unknown policy `ppo`");
    let o = run(bin()
        .args(["eval", "--policy", "dp", "--episodes", "-3"])
        .arg("--runs")
        .arg(&runs));
    assert_one_line_error(&o, "positive");
    let o = run(bin()
        .args(["eval", "--policy", "dp", "--episodes", "0"])
        .arg("--runs")
        .arg(&runs));
    assert_one_line_error(&o, "positive");
    let o = run(bin()
        .args(["train-residual", "--mode", "sideways"])
        .arg("--runs")
        .arg(&runs));
    assert_one_line_error(&o, "sideways");
    // A run without a DP / PPO checkpoint.
    let o = run(bin()
        .args(["eval", "--policy", "resi", "--run-dir"])
        .arg(tmp.join("empty")));
    assert_one_line_error(&o, "missing PPO checkpoint");
    let o = run(bin()
        .args(["eval", "--policy", "dp", "--run-dir"])
        .arg(tmp.join("empty")));
    assert_one_line_error(&o, "missing diffusion-policy checkpoint");
    let o = run(bin().args(["train-dp", "--run-dir"]).arg(tmp.join("empty")));
    assert_one_line_error(&o, "missing demonstrations");
    // Config errors name the key.
    let bad = tmp.join("bad.toml");
    std::fs::write(&bad, "[dp]\nepochz = 3\n").unwrap();
    let o = run(bin().arg("config").arg("--config").arg(&bad));
    assert_one_line_error(&o, "`dp.epochz`");
    let o = run(bin()
        .args(["config", "--config"])
        .arg(tmp.join("nope.toml")));
    assert_one_line_error(&o, "nope.toml");
    let o = run(bin().arg("report").arg(tmp.join("no-such-run")));
    assert_one_line_error(&o, "does not exist");
    std::fs::remove_dir_all(&tmp).ok();
}
