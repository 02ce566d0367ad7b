//! Running the benchmark: every stage of every regime that is not yet complete, then its tables
//! and figures.

use std::path::PathBuf;
use std::time::Instant;

use super::layout::{regime_config, regime_run, scratch_home, BenchOptions};
use super::plan::regime_jobs;
use super::regimes::Regime;
use super::summary::{read_bench_rows, summary_csv, summary_markdown, BenchRow};
use crate::error::{write_atomic, ExperimentError, Result};
use crate::policy_kind::PolicyKind;
use crate::progress::Reporter;
use crate::report::{aggregate_seeds, write_fig4_as};
use crate::rundir::RunDir;
use crate::runfiles::{read_curve_csv, CurvePoint};

/// What `bench` did.
#[derive(Debug, Clone)]
pub struct BenchSummary {
    /// Every row of `bench/summary.csv`.
    pub rows: Vec<BenchRow>,
    /// `bench/summary.md`.
    pub markdown: String,
    /// The files written.
    pub files: Vec<PathBuf>,
    /// Wall seconds of this call.
    pub seconds: f64,
}

/// Runs every job of one regime that is not yet complete.
fn run_regime(run: &RunDir, regime: &Regime, opts: &BenchOptions, rep: &Reporter) -> Result<()> {
    let jobs = regime_jobs(run, regime, opts)?;
    rep.summary(&format!(
        "bench: regime {} → {}",
        regime.name,
        regime_run(run, regime.name).root().display()
    ));
    for rj in jobs {
        if !rj.job.complete(&rj.cfg, &rj.dir) {
            rj.job.run(&rj.cfg, &rj.dir, true, rep)?;
        }
    }
    Ok(())
}

/// Runs the benchmark into `run` (resuming whatever is complete there: every stage's
/// completion marker is its last file) and writes its tables and figures.
pub fn bench(run: &RunDir, opts: &BenchOptions, rep: &Reporter) -> Result<BenchSummary> {
    let t0 = Instant::now();
    if opts.seeds == 0 {
        return Err(ExperimentError::ConfigRange {
            key: "seeds".into(),
            reason: "must be ≥ 1, got 0".into(),
        });
    }
    if opts.regimes.is_empty() || opts.learners.is_empty() {
        return Err(ExperimentError::ConfigRange {
            key: if opts.regimes.is_empty() {
                "regimes"
            } else {
                "learners"
            }
            .into(),
            reason: "selects nothing".into(),
        });
    }
    // Every regime's config first: a bad overlay or option fails before hours of work.
    for r in &opts.regimes {
        regime_config(r, opts)?;
    }
    opts.save(run)?;
    resdock_env::remove_stale_temps(run.root()).map_err(|e| ExperimentError::Io {
        path: e.path,
        source: e.source,
    })?;
    for r in &opts.regimes {
        run_regime(run, r, opts, rep)?;
        // The tables so far: a long bench shows (and keeps) every finished regime's rows.
        write_bench_tables(run, opts)?;
    }
    let out = write_bench_tables(run, opts)?;
    rep.summary(&format!(
        "bench: {} regimes × {} learners × {} seeds in {:.1} s → {}",
        opts.regimes.len(),
        opts.learners.len(),
        opts.seeds,
        t0.elapsed().as_secs_f64(),
        run.root().join("bench").display()
    ));
    Ok(BenchSummary {
        seconds: t0.elapsed().as_secs_f64(),
        ..out
    })
}

/// The learners' and scratch's Fig. 4 curves of a regime, each with its seed count.
fn regime_curves(
    run: &RunDir,
    regime: &Regime,
    opts: &BenchOptions,
) -> Result<Vec<(PolicyKind, Vec<CurvePoint>, usize)>> {
    let dir = regime_run(run, regime.name);
    let mut out = Vec::new();
    let stages = opts
        .learners
        .iter()
        .map(|p| (dir.clone(), *p, opts.seeds))
        .chain(std::iter::once((
            scratch_home(run, regime),
            PolicyKind::Scratch,
            1,
        )));
    for (home, p, k) in stages {
        // The slots trained so far (a complete stage's summary is its last file).
        let dirs: Vec<_> = (0..k).filter_map(|j| p.train_dir(&home, j)).collect();
        let curves = dirs
            .iter()
            .filter(|d| d.join("summary.json").exists())
            .map(|d| read_curve_csv(&d.join("eval.csv")))
            .collect::<Result<Vec<_>>>()?;
        if !curves.is_empty() {
            let n = curves.len();
            out.push((p, aggregate_seeds(&curves), n));
        }
    }
    Ok(out)
}

/// Writes `bench/summary.csv`, `bench/summary.md` and each regime's Fig. 4 from the regimes'
/// run files (a bench can be redrawn from a copied run directory).
pub fn write_bench_tables(run: &RunDir, opts: &BenchOptions) -> Result<BenchSummary> {
    let dir = run.root().join("bench");
    let rows = read_bench_rows(run, opts)?;
    let mut files = Vec::new();
    let csv = dir.join("summary.csv");
    write_atomic(&csv, summary_csv(&rows).as_bytes())?;
    files.push(csv);
    let markdown = summary_markdown(run, opts, &rows)?;
    let md = dir.join("summary.md");
    write_atomic(&md, markdown.as_bytes())?;
    files.push(md);
    for r in &opts.regimes {
        let curves = regime_curves(run, r, opts)?;
        if curves.is_empty() {
            continue;
        }
        files.extend(write_fig4_as(
            &dir,
            &format!("fig4_{}", r.name),
            &format!(
                "Fig. 4, regime {} — evaluation success rate during training",
                r.name
            ),
            &curves,
        )?);
    }
    Ok(BenchSummary {
        rows,
        markdown,
        files,
        seconds: 0.0,
    })
}
