//! The benchmark's tables: `bench/summary.csv` (one row per regime × method × seed slot, read
//! from the regimes' own evaluation files) and `bench/summary.md` (mean ± sd over the seeds,
//! env steps to 90 % / 95 %, the failure taxonomy per regime).

use resdock_ppo::EvalReport;

use super::layout::{regime_run, scratch_home, slot_options, BenchOptions};
use super::regimes::Regime;
use crate::error::{ExperimentError, Result};
use crate::policy_kind::PolicyKind;
use crate::report::{failures_markdown, Spread};
use crate::rundir::RunDir;
use crate::runfiles::csv::{num, read_csv, read_text};
use crate::runfiles::eval::eval_complete;
use crate::runfiles::{read_curve_csv, read_eval_csv};
use crate::stages::PpoSummary;

/// The header of `bench/summary.csv`.
pub const SUMMARY_HEADER: &str = "regime,method,seed_slot,success_pct,ci_low_pct,ci_high_pct,avg_steps_all,avg_steps_success,episodes,env_steps,wall_s";

/// One row of `bench/summary.csv`: one final policy of one regime, evaluated on the held-out
/// Table 1 seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchRow {
    /// The regime.
    pub regime: String,
    /// The method id (`dp`, `resi`, `c-resi`, `scratch`).
    pub method: String,
    /// The training seed slot (0 for the DP, trained once per regime, and for scratch).
    pub seed_slot: usize,
    /// The evaluation (every episode).
    pub eval: EvalReport,
    /// RL env steps of the training (0 for the DP, which learns from the demonstrations only).
    pub env_steps: u64,
    /// Wall seconds of the training and the evaluation, as `timings.csv` recorded them (a
    /// stage resumed after a kill counts its last call only).
    pub wall_s: f64,
}

/// Seconds of `stage` in a run's `timings.csv` (0 when it has no such row).
fn stage_seconds(run: &RunDir, stage: &str) -> Result<f64> {
    let path = run.timings();
    if !path.exists() {
        return Ok(0.0);
    }
    let rows = read_csv(&path, &["stage", "seconds"])?;
    let mut s = 0.0;
    for (i, r) in rows.iter().enumerate() {
        if r[0] == stage {
            s += num::<f64>(&path, i + 2, &r[1])?;
        }
    }
    Ok(s)
}

/// A learner slot's summary (`<stage>[/seed_<j>]/summary.json`, `td3[/seed_<j>]/…`).
fn ppo_summary(run: &RunDir, p: PolicyKind, slot: usize) -> Result<PpoSummary> {
    let path = p
        .train_dir(run, slot)
        .expect("a learner has a training directory")
        .join("summary.json");
    serde_json::from_str(&read_text(&path)?).map_err(|e| ExperimentError::Csv {
        path,
        line: e.line(),
        reason: e.to_string(),
    })
}

/// The row of PPO stage `p`, seed slot `slot`, trained and evaluated in `home`; `None` while
/// its evaluation is not complete.
fn ppo_row(
    regime: &str,
    home: &RunDir,
    p: PolicyKind,
    slot: usize,
    episodes: usize,
) -> Result<Option<BenchRow>> {
    let opts = slot_options(slot);
    let out = opts.output_name(p, episodes);
    if !eval_complete(home, &out) {
        return Ok(None);
    }
    let train_timing = match p.stage() {
        Some(stage) => stage.timing_name(slot),
        None => crate::stages::offpolicy_timing_name(p, slot)?,
    };
    Ok(Some(BenchRow {
        regime: regime.into(),
        method: p.name().into(),
        seed_slot: slot,
        eval: read_eval_csv(&home.eval_csv(&out))?,
        env_steps: ppo_summary(home, p, slot)?.env_steps,
        wall_s: stage_seconds(home, &train_timing)?
            + stage_seconds(home, &opts.timing_name(p, episodes))?,
    }))
}

/// Every measured row of the benchmark, from the regimes' files, in table order: per regime
/// the DP, each learner's seed slots, then scratch. A cell whose evaluation is not complete
/// (a bench still running, or stopped) has no row yet.
pub fn read_bench_rows(run: &RunDir, opts: &BenchOptions) -> Result<Vec<BenchRow>> {
    let mut rows = Vec::new();
    for r in &opts.regimes {
        let dir = regime_run(run, r.name);
        if !dir.config().exists() {
            continue;
        }
        let episodes = dir.load_config()?.eval.episodes;
        if eval_complete(&dir, PolicyKind::Dp.name()) {
            rows.push(BenchRow {
                regime: r.name.into(),
                method: PolicyKind::Dp.name().into(),
                seed_slot: 0,
                eval: read_eval_csv(&dir.eval_csv(PolicyKind::Dp.name()))?,
                env_steps: 0,
                wall_s: stage_seconds(&dir, "train-dp")? + stage_seconds(&dir, "eval-dp")?,
            });
        }
        for &p in &opts.learners {
            for slot in 0..opts.seeds {
                rows.extend(ppo_row(r.name, &dir, p, slot, episodes)?);
            }
        }
        let home = scratch_home(run, r);
        if home.config().exists() {
            rows.extend(ppo_row(r.name, &home, PolicyKind::Scratch, 0, episodes)?);
        }
    }
    Ok(rows)
}

/// `bench/summary.csv`: [`SUMMARY_HEADER`], then one line per row (percentages and means as
/// Rust prints them, which read back exactly).
pub fn summary_csv(rows: &[BenchRow]) -> String {
    let mut s = format!("{SUMMARY_HEADER}\n");
    for r in rows {
        let e = &r.eval;
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{}\n",
            r.regime,
            r.method,
            r.seed_slot,
            100.0 * e.success_rate,
            100.0 * e.success_ci95.0,
            100.0 * e.success_ci95.1,
            e.mean_steps_all,
            e.mean_steps_success,
            e.episodes.len(),
            r.env_steps,
            r.wall_s
        ));
    }
    s
}

fn mean_sd(xs: &[f64]) -> String {
    match Spread::of(xs) {
        Some(s) if s.n > 1 => format!("{:.1} ± {:.1}", s.mean, s.sd),
        Some(s) => format!("{:.1}", s.mean),
        None => "—".into(),
    }
}

fn range(xs: &[f64]) -> String {
    match Spread::of(xs) {
        Some(s) if s.n > 1 => format!("{:.1}–{:.1}", s.min, s.max),
        _ => "".into(),
    }
}

/// The first Fig. 4 point of each curve at or above `threshold`: "mean env steps (k/K seeds)".
fn steps_to(curves: &[Vec<crate::runfiles::CurvePoint>], threshold: f64) -> String {
    let hits: Vec<f64> = curves
        .iter()
        .filter_map(|c| {
            c.iter()
                .find(|p| p.success >= threshold)
                .map(|p| p.env_steps)
        })
        .collect();
    if hits.is_empty() {
        return format!("never (0/{})", curves.len());
    }
    format!(
        "{:.0} ({}/{})",
        hits.iter().sum::<f64>() / hits.len() as f64,
        hits.len(),
        curves.len()
    )
}

fn methods(opts: &BenchOptions) -> Vec<PolicyKind> {
    std::iter::once(PolicyKind::Dp)
        .chain(opts.learners.iter().copied())
        .chain(std::iter::once(PolicyKind::Scratch))
        .collect()
}

/// The rows of one regime and method.
fn cell<'a>(rows: &'a [BenchRow], regime: &str, p: PolicyKind) -> Vec<&'a BenchRow> {
    rows.iter()
        .filter(|r| r.regime == regime && r.method == p.name())
        .collect()
}

fn pct(rows: &[&BenchRow]) -> Vec<f64> {
    rows.iter().map(|r| 100.0 * r.eval.success_rate).collect()
}

/// One regime's section of `summary.md`.
fn regime_section(
    run: &RunDir,
    regime: &Regime,
    opts: &BenchOptions,
    rows: &[BenchRow],
) -> Result<String> {
    let mut md = format!("## {}\n\n{}\n\n", regime.name, regime.why());
    md += "| method | seeds | success % (mean ± sd) | min–max | avg steps, all | avg steps, successful | env steps to 90 % | to 95 % | wall s per seed |\n";
    md += "|---|---:|---:|---:|---:|---:|---:|---:|---:|\n";
    let mut table1 = Vec::new();
    for p in methods(opts) {
        let c = cell(rows, regime.name, p);
        if c.is_empty() {
            continue;
        }
        let (to90, to95) = match p.train_dir(run, 0) {
            Some(_) => {
                let home = if p == PolicyKind::Scratch {
                    scratch_home(run, regime)
                } else {
                    regime_run(run, regime.name)
                };
                let curves = c
                    .iter()
                    .map(|r| {
                        read_curve_csv(
                            &p.train_dir(&home, r.seed_slot)
                                .expect("a learner")
                                .join("eval.csv"),
                        )
                    })
                    .collect::<Result<Vec<_>>>()?;
                (steps_to(&curves, 0.9), steps_to(&curves, 0.95))
            }
            None => ("—".into(), "—".into()),
        };
        let steps_all: Vec<f64> = c.iter().map(|r| r.eval.mean_steps_all).collect();
        let steps_ok: Vec<f64> = c
            .iter()
            .map(|r| r.eval.mean_steps_success)
            .filter(|s| s.is_finite())
            .collect();
        let wall: Vec<f64> = c.iter().map(|r| r.wall_s).collect();
        md += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.0} |\n",
            p.name(),
            c.len(),
            mean_sd(&pct(&c)),
            range(&pct(&c)),
            mean_sd(&steps_all),
            mean_sd(&steps_ok),
            to90,
            to95,
            wall.iter().sum::<f64>() / wall.len() as f64
        );
        if let Some(first) = c.iter().find(|r| r.seed_slot == 0) {
            table1.push((p, first.eval.clone()));
        }
    }
    if c_total(rows, regime.name) < 2 + opts.learners.len() * opts.seeds {
        md += "\nNot every cell of this regime is measured yet: the rows above are the measured ones.\n";
    }
    if !table1.is_empty() {
        md += "\nHow the failed episodes of each method's first seed failed:\n\n";
        // The taxonomy's own heading, one level below the regime's.
        md += &failures_markdown(&table1).replacen("## ", "### ", 1);
        md += "\n";
    }
    Ok(md)
}

/// The measured rows of one regime.
fn c_total(rows: &[BenchRow], regime: &str) -> usize {
    rows.iter().filter(|r| r.regime == regime).count()
}

/// `bench/summary.md`: an overview (regime × method, mean ± sd of the success rate over the
/// seeds), then one section per regime with its reason, its table and its failure taxonomy.
pub fn summary_markdown(run: &RunDir, opts: &BenchOptions, rows: &[BenchRow]) -> Result<String> {
    let ms = methods(opts);
    let episodes = rows.first().map_or(0, |r| r.eval.episodes.len());
    let mut md = format!(
        "# Benchmark: success % on {episodes} held-out episodes, mean ± sd over training seeds ({} per learner; the DP is trained once per regime, PPO from scratch once per scene)\n\n",
        opts.seeds
    );
    md += &format!(
        "| regime | {} |\n|---|{}\n",
        ms.iter().map(|p| p.name()).collect::<Vec<_>>().join(" | "),
        "---:|".repeat(ms.len())
    );
    for r in &opts.regimes {
        md += &format!(
            "| {} | {} |\n",
            r.name,
            ms.iter()
                .map(|p| mean_sd(&pct(&cell(rows, r.name, *p))))
                .collect::<Vec<_>>()
                .join(" | ")
        );
    }
    md += "\n";
    for r in &opts.regimes {
        md += &regime_section(run, r, opts, rows)?;
    }
    Ok(md)
}
