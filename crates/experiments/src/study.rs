//! `study dp`: why does the diffusion policy fail? One factor at a time from the embedded
//! default, each a whole demos → DP → held-out evaluation pipeline of its own.
//!
//! A factor is a TOML overlay on the embedded default configuration (with the run's seed):
//! half the DP's training epochs (`epochs-30`: the budget that converged on clean demos),
//! every term of the human operator model switched off in turn (`no-<term>`), the scripted
//! expert instead of the human model (`scripted`), and the scene's realism factors
//! (observation noise, a wider base-pose randomisation, another radial clearance, the drives'
//! position loop at 10, 5 and 2.5 Hz as in the benchmark's servo regimes). Each one
//! runs in `<run>/study/dp/<factor>/` (collect-demos, train-dp, `eval --policy dp`), so a study
//! resumes factor by factor; `<run>/study/dp_factors.csv|md` hold one row per factor: the
//! demonstrations' mean length and attempt success, the DP's success with its Wilson interval,
//! its average steps and how its failures split over the failure classes.
//!
//! The `default` row is the unchanged configuration: the run's own `eval/dp.csv` when the run
//! is the embedded default with its seed, otherwise computed like any factor.

use resdock_ppo::EvalReport;
use resdock_task::teleop::HumanTerms;
use resdock_task::FailureClass;

use crate::bench::REGIMES;
use crate::config::{ConfigSource, ExperimentConfig};
use crate::error::{write_atomic, ExperimentError, Result};
use crate::policy_kind::PolicyKind;
use crate::progress::Reporter;
use crate::report::FailureRow;
use crate::rundir::RunDir;
use crate::runfiles::csv::read_text;
use crate::runfiles::eval::read_eval_csv;
use crate::stages::{collect_demos, evaluate_policy, train_dp, DemoSummary, EvalOptions};

/// One factor of the study.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DpFactor {
    /// Its name (directory and CSV row).
    pub name: String,
    /// What it changes, in words.
    pub what: String,
    /// The TOML overlay on the embedded default.
    pub overlay: String,
}

/// Every factor, in table order.
pub fn dp_factors() -> Vec<DpFactor> {
    let f = |name: &str, what: &str, overlay: &str| DpFactor {
        name: name.into(),
        what: what.into(),
        overlay: overlay.into(),
    };
    let mut v = vec![
        f(
            "default",
            "the embedded default (human operator model, all terms on)",
            "",
        ),
        f(
            "epochs-30",
            "the DP trained for 30 epochs instead of 60 (the budget that converged on clean demos)",
            "[dp]\nepochs = 30\nsnapshot_every = 5\n",
        ),
    ];
    for t in HumanTerms::NAMES {
        v.push(f(
            &format!("no-{}", t.replace('_', "-")),
            &format!("operator term `{t}` off"),
            &format!("[demos.human.terms]\n{t} = false\n"),
        ));
    }
    v.push(f(
        "scripted",
        "the scripted expert's clean demos",
        "[demos]\noperator = \"scripted\"\n",
    ));
    v.push(f(
        "obs-noise",
        "Gaussian observation noise on (0.2 mm, 1 mrad, 0.001 m/s·rad/s: the task config's levels)",
        "[task.observation]\nnoise = true\n",
    ));
    v.push(f(
        "wide-base",
        "base-pose randomisation ×4 (±20 mm, ±2° per axis)",
        "[task.randomization]\nbase_offset_m = 0.02\nbase_rotation_deg = 2.0\n",
    ));
    v.push(f(
        "clearance-0.5",
        "radial clearance 0.5 mm (default 1 mm)",
        "[task.scene]\nclearance = 0.0005\n",
    ));
    v.push(f(
        "clearance-2",
        "radial clearance 2 mm (default 1 mm)",
        "[task.scene]\nclearance = 0.002\n",
    ));
    // The joint drives with a real position loop's lag: the benchmark's servo regimes, the
    // same overlays (one copy, in assets/bench/), with the same caveat about their source.
    for r in REGIMES.iter().filter(|r| r.name.starts_with("servo-")) {
        let hz = r.name.trim_start_matches("servo-").trim_end_matches("hz");
        v.push(f(
            r.name,
            &format!(
                "the drives' position loop at {hz} Hz, critically damped, the payload fed forward \
                 (assets/bench/{}.toml: no published bandwidth of a 210 kg-class arm was found, \
                 so 10 / 5 / 2.5 Hz span the plausible range)",
                r.name
            ),
            r.overlay,
        ));
    }
    v
}

/// The factors named in `names` (all of them for an empty list); an unknown name is an error
/// listing the known ones.
pub fn select_factors(names: &[String]) -> Result<Vec<DpFactor>> {
    let all = dp_factors();
    if names.is_empty() {
        return Ok(all);
    }
    names
        .iter()
        .map(|n| {
            all.iter()
                .find(|f| &f.name == n)
                .cloned()
                .ok_or_else(|| ExperimentError::ConfigRange {
                    key: "factors".into(),
                    reason: format!(
                        "unknown factor `{n}` (expected one of {})",
                        all.iter()
                            .map(|f| f.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                })
        })
        .collect()
}

/// One row of the study.
#[derive(Debug, Clone)]
pub struct FactorResult {
    /// The factor.
    pub factor: DpFactor,
    /// Mean length of its demonstrations (control steps).
    pub demo_mean_length: f64,
    /// Its demonstrator's attempt success rate.
    pub demo_attempt_success: f64,
    /// The DP's held-out evaluation.
    pub eval: EvalReport,
}

/// Where a factor's pipeline lives and what its evaluation is called: the run itself for the
/// `default` factor when the run already holds that DP's evaluation on the same episodes (the
/// study then reuses it), else `study/dp/<factor>/`, whose config is written here.
struct FactorDir {
    dir: RunDir,
    eval_name: String,
    cfg: ExperimentConfig,
    reuse: bool,
}

fn factor_dir(
    run: &RunDir,
    base: &ExperimentConfig,
    f: &DpFactor,
    episodes: Option<usize>,
) -> Result<FactorDir> {
    let cfg = ExperimentConfig::load(&ConfigSource {
        extra: Some(&f.overlay),
        seed: Some(base.seed),
        ..Default::default()
    })?;
    let reuse = f.overlay.is_empty()
        && cfg == *base
        && run.eval_dir().join("dp.json").exists()
        && run.demo_report().exists()
        && episodes.is_none_or(|n| n == cfg.eval.episodes);
    if reuse {
        return Ok(FactorDir {
            dir: run.clone(),
            eval_name: "dp".into(),
            cfg,
            reuse,
        });
    }
    let dir = RunDir::new(run.root().join("study").join("dp").join(&f.name));
    std::fs::create_dir_all(dir.root()).map_err(crate::error::io_err(dir.root()))?;
    dir.init(&cfg)?;
    let eval_name = EvalOptions {
        episodes,
        ..Default::default()
    }
    .output_name(PolicyKind::Dp, cfg.eval.episodes);
    Ok(FactorDir {
        dir,
        eval_name,
        cfg,
        reuse,
    })
}

/// The study as jobs for `resdock sweep`: each factor's demos, DP and DP evaluation on its own
/// directory (none for a reused `default`), then one `study dp` that, with everything
/// complete, writes the tables. Only on the config's Table 1 episode count (`--episodes`
/// otherwise is refused: the jobs evaluate as `reproduce` does).
pub fn study_plan(
    run: &RunDir,
    factors: &[DpFactor],
    episodes: Option<usize>,
    exe: &str,
    threads: usize,
) -> Result<Vec<crate::stages::PlannedJob>> {
    use crate::stages::{Job, PlannedJob};
    let base = run.load_config()?;
    if episodes.is_some_and(|n| n != base.eval.episodes) {
        return Err(ExperimentError::ConfigRange {
            key: "episodes".into(),
            reason: "a study's plan evaluates on the config's eval.episodes; run `study dp --episodes` without --plan".into(),
        });
    }
    let root = std::fs::canonicalize(run.root()).map_err(crate::error::io_err(run.root()))?;
    let mut out = Vec::new();
    for f in factors {
        let fd = factor_dir(run, &base, f, None)?;
        if fd.reuse {
            continue;
        }
        let dir = root.join("study").join("dp").join(&f.name);
        for job in [
            Job::CollectDemos,
            Job::TrainDp,
            Job::Eval(PolicyKind::Dp, 0),
        ] {
            out.push(PlannedJob::of(
                job,
                Some(&f.name),
                &dir,
                &fd.cfg,
                exe,
                threads,
                &format!("study/dp/{}/", f.name),
            ));
        }
    }
    let all: Vec<String> = out.iter().map(|j: &PlannedJob| j.id.clone()).collect();
    let names: Vec<&str> = factors.iter().map(|f| f.name.as_str()).collect();
    out.push(PlannedJob {
        id: "tables".into(),
        argv: vec![
            exe.to_string(),
            "--threads".into(),
            threads.to_string(),
            "study".into(),
            "dp".into(),
            "--run-dir".into(),
            root.display().to_string(),
            "--factors".into(),
            names.join(","),
        ],
        depends_on: all,
        threads,
        writes: vec!["study/dp_factors.csv".into(), "study/dp_factors.md".into()],
    });
    Ok(out)
}

/// Runs (or resumes) the study for `factors` in `<run>/study/dp/`, evaluating each DP on
/// `episodes` Table 1 seeds (default: `eval.episodes`), and writes `study/dp_factors.csv|md`.
pub fn study_dp(
    run: &RunDir,
    factors: &[DpFactor],
    episodes: Option<usize>,
    rep: &Reporter,
) -> Result<Vec<FactorResult>> {
    let base = run.load_config()?;
    let mut out = Vec::new();
    for f in factors {
        let FactorDir {
            dir,
            eval_name,
            cfg,
            reuse,
        } = factor_dir(run, &base, f, episodes)?;
        if !reuse {
            if !dir.demo_report().exists() {
                collect_demos(&cfg, &dir, rep)?;
            }
            if !dir.dp_summary().exists() {
                train_dp(&cfg, &dir, rep)?;
            }
            // The JSON is written last: without it the evaluation is redone.
            if !dir.eval_dir().join(format!("{eval_name}.json")).exists() {
                evaluate_policy(
                    &cfg,
                    &dir,
                    PolicyKind::Dp,
                    &EvalOptions {
                        episodes,
                        ..Default::default()
                    },
                    rep,
                )?;
            }
        }
        let demos: DemoSummary =
            serde_json::from_str(&read_text(&dir.demo_report())?).map_err(|e| {
                ExperimentError::ConfigParse {
                    origin: dir.demo_report().display().to_string(),
                    message: e.to_string(),
                }
            })?;
        let eval = read_eval_csv(&dir.eval_csv(&eval_name))?;
        rep.summary(&format!(
            "study dp {}: DP {:.1} % [{:.1}, {:.1}] over {} episodes, {:.1} steps; demos {:.1} steps",
            f.name,
            100.0 * eval.success_rate,
            100.0 * eval.success_ci95.0,
            100.0 * eval.success_ci95.1,
            eval.episodes.len(),
            eval.mean_steps_all,
            demos.report.mean_length
        ));
        out.push(FactorResult {
            factor: f.clone(),
            demo_mean_length: demos.report.mean_length,
            demo_attempt_success: demos.report.success_rate,
            eval,
        });
        write_atomic(
            &run.root().join("study").join("dp_factors.csv"),
            study_csv(&out).as_bytes(),
        )?;
        write_atomic(
            &run.root().join("study").join("dp_factors.md"),
            study_markdown(&out).as_bytes(),
        )?;
    }
    Ok(out)
}

/// `study/dp_factors.csv`.
pub fn study_csv(rows: &[FactorResult]) -> String {
    let mut s = String::from("factor,demo_mean_length,demo_attempt_success,success_pct,ci_low_pct,ci_high_pct,avg_steps_all,avg_steps_success,episodes");
    for c in FailureClass::ALL {
        s.push_str(&format!(",{}", c.name()));
    }
    s.push('\n');
    for r in rows {
        let e = &r.eval;
        s.push_str(&format!(
            "{},{:.2},{:.4},{:.2},{:.2},{:.2},{:.2},{:.2},{}",
            r.factor.name,
            r.demo_mean_length,
            r.demo_attempt_success,
            100.0 * e.success_rate,
            100.0 * e.success_ci95.0,
            100.0 * e.success_ci95.1,
            e.mean_steps_all,
            e.mean_steps_success,
            e.episodes.len()
        ));
        match FailureRow::of(e).by_class {
            Some(by) => by.iter().for_each(|(_, n)| s.push_str(&format!(",{n}"))),
            None => s.push_str(&",".repeat(FailureClass::ALL.len())),
        }
        s.push('\n');
    }
    s
}

/// `study/dp_factors.md`.
pub fn study_markdown(rows: &[FactorResult]) -> String {
    let mut s = String::from("# Why does the DP fail? One factor at a time\n\nEach row: demos → DP → held-out evaluation with one change from the embedded default.\n\n");
    s.push_str("| factor | what | demo length | demo attempts ok | DP success | 95 % CI | avg. steps (all) | failures by class |\n|---|---|---:|---:|---:|---|---:|---|\n");
    for r in rows {
        let e = &r.eval;
        let classes = match FailureRow::of(e).by_class {
            Some(by) => by
                .iter()
                .filter(|(_, n)| *n > 0)
                .map(|(c, n)| format!("{} {n}", c.name()))
                .collect::<Vec<_>>()
                .join(", "),
            None => "not recorded".into(),
        };
        s.push_str(&format!(
            "| {} | {} | {:.1} | {:.0} % | {:.1} % | [{:.1}, {:.1}] % | {:.1} | {} |\n",
            r.factor.name,
            r.factor.what,
            r.demo_mean_length,
            100.0 * r.demo_attempt_success,
            100.0 * e.success_rate,
            100.0 * e.success_ci95.0,
            100.0 * e.success_ci95.1,
            e.mean_steps_all,
            if classes.is_empty() {
                "—".into()
            } else {
                classes
            }
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every factor's overlay resolves and changes exactly what it says (the default changes
    /// nothing); names are unique and selectable; an unknown one is named in the error.
    #[test]
    fn every_factor_resolves_and_is_one_change() {
        let base = ExperimentConfig::embedded_default().unwrap();
        let all = dp_factors();
        let names: std::collections::HashSet<&str> = all.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names.len(), all.len());
        for f in &all {
            let c = ExperimentConfig::load(&ConfigSource {
                extra: Some(&f.overlay),
                ..Default::default()
            })
            .unwrap();
            assert_eq!(c == base, f.name == "default", "{}", f.name);
            assert_eq!(
                (c.eval.clone(), c.demos.n),
                (base.eval.clone(), base.demos.n),
                "{}",
                f.name
            );
            assert_eq!(c.dp == base.dp, f.name != "epochs-30", "{}", f.name);
        }
        let off = ExperimentConfig::load(&ConfigSource {
            extra: Some(&select_factors(&["no-pauses".into()]).unwrap()[0].overlay),
            ..Default::default()
        })
        .unwrap();
        assert!(!off.demos.human.terms.pauses && off.demos.human.terms.delay);
        // The servo factors are the benchmark's regimes: the loop at their bandwidth, the
        // payload fed forward.
        for (name, hz) in [
            ("servo-10hz", 10.0),
            ("servo-5hz", 5.0),
            ("servo-2.5hz", 2.5),
        ] {
            let c = ExperimentConfig::load(&ConfigSource {
                extra: Some(&select_factors(&[name.into()]).unwrap()[0].overlay),
                ..Default::default()
            })
            .unwrap();
            let w = 2.0 * std::f64::consts::PI * hz;
            assert!(
                (c.task.scene.drive_stiffness[0].sqrt() / w - 1.0).abs() < 1e-6,
                "{name}"
            );
            assert!(c.task.scene.payload_feedforward, "{name}");
        }
        let e = select_factors(&["no-gravity".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("no-gravity") && e.contains("no-pauses"), "{e}");
    }

    /// Law: a study's plan has each factor's demos → DP → evaluation on its own directory
    /// (whose config is written with the factor's overlay), then the tables after all of them;
    /// another episode count than the config's is refused.
    #[test]
    fn the_study_plan_chains_each_factors_pipeline() {
        let dir = std::env::temp_dir().join(format!("resdock-study-plan-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let run = RunDir::new(&dir);
        let base = ExperimentConfig::load(&ConfigSource::default()).unwrap();
        run.init(&base).unwrap();
        let factors = select_factors(&["no-pauses".into(), "servo-5hz".into()]).unwrap();
        let plan = study_plan(&run, &factors, None, "resdock", 2).unwrap();
        let ids: Vec<&str> = plan.iter().map(|j| j.id.as_str()).collect();
        assert_eq!(
            ids,
            [
                "no-pauses/collect-demos",
                "no-pauses/train-dp",
                "no-pauses/eval/dp",
                "servo-5hz/collect-demos",
                "servo-5hz/train-dp",
                "servo-5hz/eval/dp",
                "tables"
            ]
        );
        assert_eq!(plan[1].depends_on, ["no-pauses/collect-demos"]);
        assert_eq!(plan[6].depends_on.len(), 6);
        assert!(plan[6]
            .argv
            .ends_with(&["--factors".to_string(), "no-pauses,servo-5hz".to_string()]));
        let written = RunDir::new(dir.join("study/dp/no-pauses"))
            .load_config()
            .unwrap();
        assert!(!written.demos.human.terms.pauses);
        assert!(study_plan(&run, &factors, Some(base.eval.episodes + 1), "resdock", 2).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
