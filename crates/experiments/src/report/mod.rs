//! `report`: Table 1 (`report/table1.md`, `report/table1.csv`) with the paper's numbers beside
//! ours, followed in `table1.md` by the failure taxonomy of every method (also on its own in
//! `report/failures.md`, `report/failures.csv`: how each failed episode failed, per
//! [`resdock_task::FailureClass`]), with several PPO training seeds the spread of every
//! seed's final policy on Table 1's seeds ([`seeds`]), Fig. 4
//! (`report/fig4.svg`, `report/fig4.png`) from the PPO stages' `eval.csv`, and where the run's time went (`report/cost.md`, from `timings.csv` and
//! the PPO stages' `time/…` columns of `metrics.csv`).
//!
//! Only the run directory's CSV files are read, so a report can be redrawn from a copied run.

mod cost;
mod forces;
mod page;
mod plots;
mod seeds;
mod spread;
mod tables;
#[cfg(test)]
mod tests;

pub use cost::cost_markdown;
pub use forces::{forces_csv, forces_markdown, quantile, ForceRow, FORCE_LIMIT_SWEEP_N};
pub(crate) use plots::write_fig4_as;
pub use plots::{write_dp_curve, write_fig4};
pub use seeds::{
    curve_spread_markdown, read_seeded_rows, seeds_csv, seeds_markdown, SeededRow, FIG4_THRESHOLD,
};
pub use spread::{aggregate_seeds, Spread};
pub use tables::{failures_csv, failures_markdown, table1_csv, table1_markdown, FailureRow};

use std::path::{Path, PathBuf};

use resdock_ppo::EvalReport;

use crate::config::PpoStage;
use crate::error::{io_err, write_atomic, ExperimentError, Result};
use crate::policy_kind::PolicyKind;
use crate::progress::Reporter;
use crate::rundir::RunDir;
use crate::runfiles::csv::read_text;
use crate::runfiles::curve::{curve_episodes, read_curve_csv, read_dp_curve_csv, CurvePoint};
use crate::runfiles::eval::read_eval_csv;

/// What `report` wrote.
#[derive(Debug, Clone)]
pub struct ReportSummary {
    /// The Table 1 rows that had an evaluation.
    pub rows: Vec<(PolicyKind, EvalReport)>,
    /// The Markdown table text.
    pub table_md: String,
    /// Fig. 4 curves (stage, points).
    pub curves: Vec<(PpoStage, Vec<CurvePoint>)>,
    /// The files written.
    pub files: Vec<PathBuf>,
}

/// The benchmark's tables and figures in `root/bench/` (`resdock bench` into this run
/// directory), as (title, path relative to `root/report/`): the summary first, then each
/// regime's Fig. 4 in name order. None when the run holds no benchmark summary.
fn bench_links(root: &Path) -> Result<Vec<(String, String)>> {
    let dir = root.join("bench");
    if !dir.join("summary.md").exists() {
        return Ok(Vec::new());
    }
    let mut links = vec![
        (
            "Benchmark summary (Markdown)".to_string(),
            "../bench/summary.md".to_string(),
        ),
        (
            "Benchmark summary (CSV)".to_string(),
            "../bench/summary.csv".to_string(),
        ),
    ];
    let mut figs: Vec<String> = std::fs::read_dir(&dir)
        .map_err(io_err(&dir))?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with("fig4_") && n.ends_with(".svg"))
        .collect();
    figs.sort();
    for f in figs {
        let regime = &f["fig4_".len()..f.len() - ".svg".len()];
        links.push((format!("Fig. 4, regime {regime}"), format!("../bench/{f}")));
    }
    Ok(links)
}

/// Writes Table 1 (with the failure taxonomy) and Fig. 4 for a run directory from its CSV files.
pub fn write_report(root: &Path, rep: &Reporter) -> Result<ReportSummary> {
    let run = RunDir::new(root);
    let mut rows = Vec::new();
    for p in PolicyKind::ALL {
        let path = run.eval_csv(p.name());
        if path.exists() {
            rows.push((p, read_eval_csv(&path)?));
        }
    }
    if rows.is_empty() {
        return Err(ExperimentError::MissingArtifact {
            what: "evaluations",
            path: run.eval_dir(),
            hint: "run `resdock eval --policy …` first".into(),
        });
    }
    // Each stage's curve, over its seed slots (<stage>/, <stage>/seed_1/, …) when there are
    // several; Fig. 4 uses the smallest slot count that every drawn stage has.
    let mut per_stage = Vec::new();
    for s in [PpoStage::Residual, PpoStage::Chunk, PpoStage::Scratch] {
        let mut slots = Vec::new();
        while run.ppo_slot_dir(s, slots.len()).join("eval.csv").exists() {
            slots.push(read_curve_csv(
                &run.ppo_slot_dir(s, slots.len()).join("eval.csv"),
            )?);
        }
        if !slots.is_empty() {
            per_stage.push((s, slots));
        }
    }
    let seeds = per_stage.iter().map(|(_, v)| v.len()).min().unwrap_or(1);
    let mut spread_input = Vec::new();
    for (s, v) in &per_stage {
        let episodes = curve_episodes(&run.ppo_dir(*s).join("eval.csv"))?;
        spread_input.push((*s, v[..seeds].to_vec(), episodes));
    }
    let curve_spread_md = seeds::curve_spread_markdown(&spread_input);
    let curves: Vec<(PpoStage, Vec<CurvePoint>)> = per_stage
        .into_iter()
        .map(|(s, v)| (s, aggregate_seeds(&v[..seeds])))
        .collect();
    let dir = run.report_dir();
    let table_md = table1_markdown(&rows);
    let mut files = vec![
        dir.join("table1.md"),
        dir.join("table1.csv"),
        dir.join("failures.md"),
        dir.join("failures.csv"),
    ];
    write_atomic(&files[0], table_md.as_bytes())?;
    write_atomic(&files[1], table1_csv(&rows).as_bytes())?;
    write_atomic(&files[2], failures_markdown(&rows).as_bytes())?;
    write_atomic(&files[3], failures_csv(&rows).as_bytes())?;
    // The loads, against the run's force limit (the default for a run without a config).
    let limit = if run.config().exists() {
        crate::config::ExperimentConfig::from_resolved_file(&run.config())?
            .task
            .safety
            .force_limit_n
    } else {
        resdock_task::SafetyConfig::default().force_limit_n
    };
    for (name, text) in [
        ("forces.md", forces_markdown(&rows, limit)),
        ("forces.csv", forces_csv(&rows, limit)),
    ] {
        let path = dir.join(name);
        write_atomic(&path, text.as_bytes())?;
        files.push(path);
    }
    // With several training seeds: every seed's final policy on Table 1's seeds.
    let seeded = seeds::read_seeded_rows(&run, &rows)?;
    let table_seeds_md = seeds::seeds_markdown(&seeded);
    if table_seeds_md.is_some() {
        let c = dir.join("table1_seeds.csv");
        write_atomic(&c, seeds::seeds_csv(&seeded).as_bytes())?;
        files.push(c);
    }
    let parts: Vec<String> = [table_seeds_md, curve_spread_md]
        .into_iter()
        .flatten()
        .collect();
    let seeds_md = (!parts.is_empty()).then(|| parts.join("\n"));
    if let Some(md) = &seeds_md {
        let m = dir.join("table1_seeds.md");
        write_atomic(&m, md.as_bytes())?;
        files.push(m);
    }
    if !curves.is_empty() {
        files.extend(write_fig4(&dir, &curves, seeds)?);
    }
    let dp_curve = run.dp_dir().join("curve.csv");
    if dp_curve.exists() {
        files.extend(write_dp_curve(&dir, &read_dp_curve_csv(&dp_curve)?)?);
    }
    if let Some(cost) = cost_markdown(&run)? {
        let path = dir.join("cost.md");
        write_atomic(&path, cost.as_bytes())?;
        files.push(path);
    }
    // The page: everything above, and the gallery of replays (which needs the run's config).
    let gallery = if run.config().exists() {
        crate::replay::write_gallery(&run, &rows).map_err(|e| e.to_string())
    } else {
        Err(format!("{} has no config.toml", root.display()))
    };
    let mut figures = Vec::new();
    for (title, name) in [
        ("Fig. 4: success against PPO iterations", "fig4.svg"),
        ("The DP's success against training epochs", "dp_curve.svg"),
    ] {
        let path = dir.join(name);
        if path.exists() {
            figures.push((title, read_text(&path)?));
        }
    }
    let cost = cost_markdown(&run)?;
    let page_tables = match &seeds_md {
        Some(md) => format!("{table_md}\n{md}"),
        None => table_md.clone(),
    };
    let page = page::index_html(&page::PageParts {
        table_md: &page_tables,
        cost_md: cost.as_deref(),
        figures,
        gallery,
        bench: bench_links(run.root())?,
    });
    let index = dir.join("index.html");
    write_atomic(&index, page.as_bytes())?;
    files.push(index);
    rep.summary(&format!(
        "report: Table 1 ({} methods), Fig. 4 ({} curves × {seeds} seeds) → {}",
        rows.len(),
        curves.len(),
        dir.display()
    ));
    Ok(ReportSummary {
        rows,
        table_md,
        curves,
        files,
    })
}
