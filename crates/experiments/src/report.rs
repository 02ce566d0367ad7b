//! `report`: Table 1 (`report/table1.md`, `report/table1.csv`) with the paper's numbers beside
//! ours, followed in `table1.md` by the failure taxonomy of every method (also on its own in
//! `report/failures.md`, `report/failures.csv`: how each failed episode failed, per
//! [`resdock_task::FailureClass`]), with several PPO training seeds the spread of every
//! seed's final policy on Table 1's seeds ([`crate::seeds_table`]), Fig. 4
//! (`report/fig4.svg`, `report/fig4.png`) from the PPO stages' `eval.csv`, and where the run's time went (`report/cost.md`, from `timings.csv` and
//! the PPO stages' `time/…` columns of `metrics.csv`).
//!
//! Only the run directory's CSV files are read, so a report can be redrawn from a copied run.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use resdock_ppo::{EpisodeOutcome, EvalReport};
use resdock_task::FailureClass;

use crate::config::PpoStage;
use crate::error::{write_atomic, ExperimentError, Result};
use crate::policy_kind::PolicyKind;
use crate::progress::Reporter;
use crate::rundir::RunDir;
use crate::seeds_table::Spread;

/// A Table 1 row: the policy, its label, and the paper's (success rate %, avg. steps) if any.
pub type PaperRow = (PolicyKind, &'static str, Option<(f64, f64)>);

/// The paper's Table 1 (numbers from the paper's text), in table order.
pub const PAPER_TABLE1: [PaperRow; 7] = [
    (
        PolicyKind::Expert,
        "Demonstrator (the demos' operator)",
        None,
    ),
    (PolicyKind::Dp, "DP (IL-only)", Some((42.1, 153.3))),
    (
        PolicyKind::DpClean,
        "DP on clean demos (scripted expert)",
        None,
    ),
    (PolicyKind::Scratch, "PPO from Scratch", Some((13.6, 214.5))),
    (
        PolicyKind::CResi,
        "Residual-Chunk (C-Resi)",
        Some((91.1, 125.7)),
    ),
    (
        PolicyKind::ResiPaper,
        "Residual RL at the paper's log-std −3",
        Some((98.4, 93.2)),
    ),
    (PolicyKind::Resi, "Residual RL (Ours)", Some((98.4, 93.2))),
];

/// One point of a Fig. 4 curve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    /// Env steps when evaluated.
    pub env_steps: f64,
    /// Success rate.
    pub success: f64,
    /// Wilson 95 % interval.
    pub ci: (f64, f64),
}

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

fn csv_err(path: &Path, line: usize, reason: impl Into<String>) -> ExperimentError {
    ExperimentError::Csv {
        path: path.to_path_buf(),
        line,
        reason: reason.into(),
    }
}

/// Columns of a CSV by header name.
fn read_csv(path: &Path, want: &[&str]) -> Result<Vec<Vec<String>>> {
    let text = read_text(path)?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| csv_err(path, 1, "empty file"))?
        .split(',')
        .collect();
    let idx: Vec<usize> = want
        .iter()
        .map(|w| {
            header
                .iter()
                .position(|h| h == w)
                .ok_or_else(|| csv_err(path, 1, format!("no column `{w}`")))
        })
        .collect::<Result<_>>()?;
    let mut rows = Vec::new();
    for (i, l) in lines.enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = l.split(',').collect();
        if f.len() != header.len() {
            return Err(csv_err(
                path,
                i + 2,
                format!("{} fields, header has {}", f.len(), header.len()),
            ));
        }
        rows.push(idx.iter().map(|&k| f[k].to_string()).collect());
    }
    Ok(rows)
}

fn num<T: std::str::FromStr>(path: &Path, line: usize, s: &str) -> Result<T> {
    s.parse()
        .map_err(|_| csv_err(path, line, format!("`{s}` is not a number")))
}

/// Reads an `eval/<policy>.csv` (`seed,success,steps,return[,failure]`) back into a report.
///
/// `failure` (each failed episode's [`FailureClass`] name, empty on success) becomes the
/// episodes' `label`; evaluations written before it existed have no such column, and their
/// episodes no label. With the column, a failed episode without a known class, or a successful
/// one with a class, is an error.
pub fn read_eval_csv(path: &Path) -> Result<EvalReport> {
    let with_failure = has_column(path, "failure")?;
    let cols: &[&str] = if with_failure {
        &["seed", "success", "steps", "return", "failure"]
    } else {
        &["seed", "success", "steps", "return"]
    };
    let rows = read_csv(path, cols)?;
    let mut eps = Vec::new();
    for (i, r) in rows.iter().enumerate() {
        let success = match r[1].as_str() {
            "1" | "true" => true,
            "0" | "false" => false,
            s => return Err(csv_err(path, i + 2, format!("success `{s}` is not 0/1"))),
        };
        let label = match r.get(4).map(|f| f.trim()) {
            None => None,
            Some("") if success => None,
            Some("") => {
                return Err(csv_err(
                    path,
                    i + 2,
                    "a failed episode without a failure class",
                ))
            }
            Some(f) if success => {
                return Err(csv_err(
                    path,
                    i + 2,
                    format!("a successful episode with failure class `{f}`"),
                ))
            }
            Some(f) => match FailureClass::from_name(f) {
                Some(c) => Some(c.name().to_string()),
                None => {
                    return Err(csv_err(
                        path,
                        i + 2,
                        format!(
                            "`{f}` is not a failure class ({})",
                            FailureClass::ALL.map(FailureClass::name).join(", ")
                        ),
                    ))
                }
            },
        };
        eps.push(EpisodeOutcome {
            seed: num(path, i + 2, &r[0])?,
            success,
            steps: num(path, i + 2, &r[2])?,
            episode_return: num(path, i + 2, &r[3])?,
            label,
        });
    }
    if eps.is_empty() {
        return Err(csv_err(path, 2, "no episodes"));
    }
    Ok(EvalReport::from_episodes(eps))
}

/// The episodes per point of a Fig. 4 curve (`eval.csv`'s `episodes` column, the largest: every
/// point uses the config's `eval.curve_episodes`).
fn curve_episodes(path: &Path) -> Result<usize> {
    let rows = read_csv(path, &["episodes"])?;
    rows.iter()
        .enumerate()
        .map(|(i, r)| num::<usize>(path, i + 2, &r[0]))
        .try_fold(0, |m, n| n.map(|n| m.max(n)))
}

/// Reads a PPO stage's `eval.csv` (the Fig. 4 curve).
pub fn read_curve_csv(path: &Path) -> Result<Vec<CurvePoint>> {
    let rows = read_csv(path, &["env_steps", "success_rate", "ci_low", "ci_high"])?;
    rows.iter()
        .enumerate()
        .map(|(i, r)| {
            Ok(CurvePoint {
                env_steps: num(path, i + 2, &r[0])?,
                success: num(path, i + 2, &r[1])?,
                ci: (num(path, i + 2, &r[2])?, num(path, i + 2, &r[3])?),
            })
        })
        .collect()
}

fn fmt1(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.1}")
    } else {
        "—".into()
    }
}

/// One method's failure taxonomy: a row of `report/failures.{md,csv}`.
#[derive(Debug, Clone, PartialEq)]
pub struct FailureRow {
    /// Evaluation episodes.
    pub episodes: usize,
    /// Failed episodes.
    pub failed: usize,
    /// Failed episodes per class, in [`FailureClass::ALL`] order; `None` when the evaluation
    /// did not record the classes (a failed episode without a class label: written before
    /// failures were classified).
    pub by_class: Option<Vec<(FailureClass, usize)>>,
}

impl FailureRow {
    /// Counts an evaluation's failed episodes by their labels.
    pub fn of(r: &EvalReport) -> Self {
        let failed: Vec<Option<FailureClass>> = r
            .episodes
            .iter()
            .filter(|e| !e.success)
            .map(|e| e.label.as_deref().and_then(FailureClass::from_name))
            .collect();
        let by_class = failed.iter().all(Option::is_some).then(|| {
            FailureClass::ALL
                .iter()
                .map(|&c| (c, failed.iter().filter(|f| **f == Some(c)).count()))
                .collect()
        });
        Self {
            episodes: r.episodes.len(),
            failed: failed.len(),
            by_class,
        }
    }
}

fn pct(n: usize, of: usize) -> f64 {
    if of == 0 {
        0.0
    } else {
        100.0 * n as f64 / of as f64
    }
}

/// The header of a class's column: its label and phase.
fn class_header(c: FailureClass) -> String {
    match c.phase() {
        Some(p) => format!("{} ({})", c.label(), p.label()),
        None => format!("{} (any phase)", c.label()),
    }
}

/// The Markdown section of the failure taxonomy (Table 1's methods, in its order): for each
/// method the failed episodes and, per [`FailureClass`], their count and share of all its
/// episodes; "—" where the evaluation did not record classes.
pub fn failures_markdown(rows: &[(PolicyKind, EvalReport)]) -> String {
    let mut s = String::from("## Failure taxonomy — how the failed episodes failed\n\n");
    s.push_str(
        "Every failed episode of the evaluations above, classified by the furthest stage of the docking it \
         reached; a physics fault counts as a fault whatever came before it (definitions and thresholds: \
         `docs/ARCHITECTURE.md`, \"The failure taxonomy\"). Each cell: the failed episodes of that class \
         (% of all the method's episodes).\n\n",
    );
    s.push_str("| Method | Failed |");
    for c in FailureClass::ALL {
        s.push_str(&format!(" {} |", class_header(c)));
    }
    s.push_str("\n|---|---|");
    s.push_str(&"---|".repeat(FailureClass::ALL.len()));
    s.push('\n');
    let mut unrecorded = Vec::new();
    for (kind, label, _) in PAPER_TABLE1 {
        let Some((_, r)) = rows.iter().find(|(k, _)| *k == kind) else {
            continue;
        };
        let f = FailureRow::of(r);
        s.push_str(&format!(
            "| {label} | {} ({} %) |",
            f.failed,
            fmt1(pct(f.failed, f.episodes))
        ));
        match &f.by_class {
            Some(by) => {
                for &(_, n) in by {
                    if n == 0 {
                        s.push_str(" 0 |");
                    } else {
                        s.push_str(&format!(" {n} ({} %) |", fmt1(pct(n, f.episodes))));
                    }
                }
            }
            None => {
                s.push_str(&" — |".repeat(FailureClass::ALL.len()));
                unrecorded.push(label);
            }
        }
        s.push('\n');
    }
    if !unrecorded.is_empty() {
        s.push_str(&format!(
            "\n— = not recorded: the evaluations of {} were written before failures were classified (re-run `resdock eval --policy …` to classify them).\n",
            unrecorded.join(", ")
        ));
    }
    s
}

/// The CSV text of the failure taxonomy: `method,episodes,failed,failed_pct,recorded`, then
/// `<class>,<class>_pct` for every [`FailureClass`] (`pct` = % of all the method's episodes;
/// empty where `recorded` is 0).
pub fn failures_csv(rows: &[(PolicyKind, EvalReport)]) -> String {
    let mut s = String::from("method,episodes,failed,failed_pct,recorded");
    for c in FailureClass::ALL {
        s.push_str(&format!(",{0},{0}_pct", c.name()));
    }
    s.push('\n');
    for (kind, _, _) in PAPER_TABLE1 {
        let Some((_, r)) = rows.iter().find(|(k, _)| *k == kind) else {
            continue;
        };
        let f = FailureRow::of(r);
        s.push_str(&format!(
            "{},{},{},{:.4},{}",
            kind.name(),
            f.episodes,
            f.failed,
            pct(f.failed, f.episodes),
            f.by_class.is_some() as u8
        ));
        match &f.by_class {
            Some(by) => {
                for &(_, n) in by {
                    s.push_str(&format!(",{n},{:.4}", pct(n, f.episodes)));
                }
            }
            None => s.push_str(&",,".repeat(FailureClass::ALL.len())),
        }
        s.push('\n');
    }
    s
}

/// The Markdown text of `report/table1.md` for the given evaluations: Table 1, then the
/// failure taxonomy ([`failures_markdown`]).
pub fn table1_markdown(rows: &[(PolicyKind, EvalReport)]) -> String {
    let mut s = String::from("# Table 1 — docking success rate and average steps\n\n");
    let seeds: Vec<u64> = rows
        .iter()
        .flat_map(|(_, r)| r.episodes.iter().map(|e| e.seed))
        .collect();
    if let (Some(lo), Some(hi)) = (seeds.iter().min(), seeds.iter().max()) {
        s.push_str(&format!(
            "Held-out evaluation seeds {lo}…{hi}, one episode each, deterministic policies.\n"
        ));
    }
    s.push_str(
        "Avg. steps (all) = mean episode length in control steps over all evaluation episodes, a failed \
         episode counting its full length (the time limit, or the step of a physics fault); Avg. steps \
         (succ.) = mean over the successful episodes only (— if none). The paper does not define its \
         average; its value is shown beside both.\n\n",
    );
    s.push_str("| Method | Success (paper) | Avg. steps (paper) | Success (ours) | 95 % CI (Wilson) | Avg. steps, all (ours) | Avg. steps, succ. (ours) | Episodes |\n");
    s.push_str("|---|---|---|---|---|---|---|---|\n");
    for (kind, label, paper) in PAPER_TABLE1 {
        let Some((_, r)) = rows.iter().find(|(k, _)| *k == kind) else {
            continue;
        };
        let (ps, pa) = match paper {
            Some((a, b)) => (format!("{a:.1} %"), format!("{b:.1}")),
            None => ("—".into(), "—".into()),
        };
        s.push_str(&format!(
            "| {label} | {ps} | {pa} | {} % | [{}, {}] % | {} | {} | {} |\n",
            fmt1(100.0 * r.success_rate),
            fmt1(100.0 * r.success_ci95.0),
            fmt1(100.0 * r.success_ci95.1),
            fmt1(r.mean_steps_all),
            fmt1(r.mean_steps_success),
            r.episodes.len()
        ));
    }
    s.push('\n');
    s.push_str(&failures_markdown(rows));
    s
}

/// The CSV text of Table 1.
pub fn table1_csv(rows: &[(PolicyKind, EvalReport)]) -> String {
    let mut s = String::from("method,paper_success_pct,paper_avg_steps,success_pct,ci_low_pct,ci_high_pct,avg_steps_all,avg_steps_success,episodes\n");
    for (kind, _, paper) in PAPER_TABLE1 {
        let Some((_, r)) = rows.iter().find(|(k, _)| *k == kind) else {
            continue;
        };
        let (ps, pa) = paper
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .unwrap_or_default();
        s.push_str(&format!(
            "{},{ps},{pa},{:.4},{:.4},{:.4},{:.4},{:.4},{}\n",
            kind.name(),
            100.0 * r.success_rate,
            100.0 * r.success_ci95.0,
            100.0 * r.success_ci95.1,
            r.mean_steps_all,
            r.mean_steps_success,
            r.episodes.len()
        ));
    }
    s
}

pub(crate) fn stage_label(s: PpoStage) -> &'static str {
    match s {
        PpoStage::Residual => "Resi (per-step residual)",
        PpoStage::Chunk => "C-Resi (chunk-level residual)",
        PpoStage::Scratch => "PPO from scratch",
    }
}

fn stage_color(s: PpoStage) -> RGBColor {
    match s {
        PpoStage::Residual => RGBColor(31, 119, 180),
        PpoStage::Chunk => RGBColor(255, 127, 14),
        PpoStage::Scratch => RGBColor(127, 127, 127),
    }
}

/// One line (with its 95 % band) of a success-rate plot.
struct Series<'a> {
    label: &'a str,
    color: RGBColor,
    points: &'a [CurvePoint],
}

/// What a success-rate plot shows: `stem` names the files (`<stem>.svg`, `<stem>.png`).
struct PlotSpec<'a> {
    stem: &'a str,
    title: &'a str,
    x_desc: &'a str,
    /// The y axis, naming the band drawn around each line.
    y_desc: &'a str,
}

/// The font the PNG's text is rasterised with (DejaVu Sans Mono, `assets/fonts/`, Bitstream
/// Vera licence): embedded, so a machine without system fonts draws the same figure.
const FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSansMono.ttf");

/// Registers [`FONT`] as plotters' "sans-serif" once per process.
fn register_font() -> std::result::Result<(), String> {
    static DONE: std::sync::OnceLock<std::result::Result<(), String>> = std::sync::OnceLock::new();
    DONE.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .map_err(|_| "the embedded font does not parse".to_string())
    })
    .clone()
}

/// Draws success rate (with each point's band: the 95 % Wilson interval, or the min–max over
/// training seeds) against `env_steps` (the x value) on any backend, with title, axis labels
/// and legend.
fn draw_success<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    spec: &PlotSpec<'_>,
    series: &[Series<'_>],
) -> std::result::Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let xmax = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.env_steps))
        .fold(1.0f64, f64::max);
    let mut b = ChartBuilder::on(&root);
    b.margin(20);
    b.caption(spec.title, ("sans-serif", 20))
        .x_label_area_size(40)
        .y_label_area_size(50);
    let mut chart = b.build_cartesian_2d(0.0..xmax, 0.0..1.0).map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(spec.x_desc)
        .y_desc(spec.y_desc)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{:.0} %", 100.0 * y))
        .draw()
        .map_err(e)?;
    for s in series {
        let c = s.color;
        let mut band: Vec<(f64, f64)> = s.points.iter().map(|p| (p.env_steps, p.ci.1)).collect();
        band.extend(s.points.iter().rev().map(|p| (p.env_steps, p.ci.0)));
        chart
            .draw_series(std::iter::once(Polygon::new(band, c.mix(0.15).filled())))
            .map_err(e)?;
        let line = chart
            .draw_series(LineSeries::new(
                s.points.iter().map(|p| (p.env_steps, p.success)),
                c.stroke_width(2),
            ))
            .map_err(e)?;
        line.label(s.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(e)?;
    root.present().map_err(e)
}

/// Writes `<stem>.svg` and `<stem>.png`, the same plot (the PNG's text in the embedded font).
fn write_success_plot(
    dir: &Path,
    spec: &PlotSpec<'_>,
    series: &[Series<'_>],
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(crate::error::io_err(dir))?;
    let (w, h) = (900u32, 560u32);
    let svg_path = dir.join(format!("{}.svg", spec.stem));
    // Both backends lay text out with the registered font.
    register_font().map_err(|reason| ExperimentError::Plot {
        path: svg_path.clone(),
        reason,
    })?;
    let mut svg = String::new();
    draw_success(
        SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area(),
        spec,
        series,
    )
    .map_err(|reason| ExperimentError::Plot {
        path: svg_path.clone(),
        reason,
    })?;
    write_atomic(&svg_path, svg.as_bytes())?;
    let png_path = dir.join(format!("{}.png", spec.stem));
    let tmp = dir.join(format!("{}.tmp.png", spec.stem));
    {
        let area = BitMapBackend::new(&tmp, (w, h)).into_drawing_area();
        draw_success(area, spec, series).map_err(|reason| ExperimentError::Plot {
            path: png_path.clone(),
            reason,
        })?;
    }
    // As `write_atomic` does: the data on disk before the name points at it (plotters picks
    // the format from the extension, so the temp file keeps `.png`).
    std::fs::File::open(&tmp)
        .and_then(|f| f.sync_all())
        .map_err(crate::error::io_err(&tmp))?;
    std::fs::rename(&tmp, &png_path).map_err(crate::error::io_err(&png_path))?;
    Ok(vec![svg_path, png_path])
}

/// How many leading evaluation points every curve has in common (the same `env_steps`, in
/// order): the points at which curves of several training seeds can be compared.
pub(crate) fn common_points(curves: &[Vec<CurvePoint>]) -> usize {
    let n = curves.iter().map(Vec::len).min().unwrap_or(0);
    (0..n)
        .take_while(|&i| {
            curves
                .iter()
                .all(|c| c[i].env_steps == curves[0][i].env_steps)
        })
        .count()
}

/// Combines one stage's curves from several training seeds: at every evaluation point that
/// all of them reached ([`common_points`]), the mean success rate with the min–max over the
/// seeds as its band. One curve is returned unchanged (its Wilson band kept).
pub fn aggregate_seeds(curves: &[Vec<CurvePoint>]) -> Vec<CurvePoint> {
    match curves {
        [] => Vec::new(),
        [one] => one.clone(),
        all => (0..common_points(all))
            .filter_map(|i| {
                let v: Vec<f64> = all.iter().map(|c| c[i].success).collect();
                Spread::of(&v).map(|s| CurvePoint {
                    env_steps: all[0][i].env_steps,
                    success: s.mean,
                    ci: (s.min, s.max),
                })
            })
            .collect(),
    }
}

/// Writes `fig4.svg` and `fig4.png` (the same plot). `seeds` is the
/// number of training seeds behind each curve (> 1: mean with min–max band, else the
/// Wilson band of the single run).
pub fn write_fig4(
    dir: &Path,
    curves: &[(PpoStage, Vec<CurvePoint>)],
    seeds: usize,
) -> Result<Vec<PathBuf>> {
    let labels: Vec<String> = curves
        .iter()
        .map(|(s, _)| {
            if seeds > 1 {
                format!("{} — mean, min–max over {seeds} seeds", stage_label(*s))
            } else {
                stage_label(*s).to_string()
            }
        })
        .collect();
    let series: Vec<Series<'_>> = curves
        .iter()
        .zip(&labels)
        .map(|((s, pts), l)| Series {
            label: l,
            color: stage_color(*s),
            points: pts,
        })
        .collect();
    let spec = PlotSpec {
        stem: "fig4",
        title: "Fig. 4 — evaluation success rate during PPO training",
        x_desc: "env steps",
        y_desc: if seeds > 1 {
            "success rate (band: min–max over training seeds)"
        } else {
            "success rate (95 % Wilson band)"
        },
    };
    write_success_plot(dir, &spec, &series)
}

/// Reads `dp/curve.csv` (the DP's success against training epochs) as curve points whose x
/// value (`env_steps`) is the epoch count.
pub fn read_dp_curve_csv(path: &Path) -> Result<Vec<CurvePoint>> {
    let rows = read_csv(path, &["epochs", "success_rate", "ci_low", "ci_high"])?;
    rows.iter()
        .enumerate()
        .map(|(i, r)| {
            Ok(CurvePoint {
                env_steps: num(path, i + 2, &r[0])?,
                success: num(path, i + 2, &r[1])?,
                ci: (num(path, i + 2, &r[2])?, num(path, i + 2, &r[3])?),
            })
        })
        .collect()
}

/// Writes `dp_curve.svg|png`: the DP's held-out success rate against training epochs.
pub fn write_dp_curve(dir: &Path, points: &[CurvePoint]) -> Result<Vec<PathBuf>> {
    let series = [Series {
        label: "DP (IL-only)",
        color: RGBColor(44, 160, 44),
        points,
    }];
    let spec = PlotSpec {
        stem: "dp_curve",
        title: "DP success rate against training epochs (Fig. 4 held-out seeds)",
        x_desc: "training epochs",
        y_desc: "success rate (95 % Wilson band)",
    };
    write_success_plot(dir, &spec, &series)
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
    let curve_spread_md = crate::seeds_table::curve_spread_markdown(&spread_input);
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
    // With several training seeds: every seed's final policy on Table 1's seeds.
    let seeded = crate::seeds_table::read_seeded_rows(&run, &rows)?;
    let table_seeds_md = crate::seeds_table::seeds_markdown(&seeded);
    if table_seeds_md.is_some() {
        let c = dir.join("table1_seeds.csv");
        write_atomic(&c, crate::seeds_table::seeds_csv(&seeded).as_bytes())?;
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
    let page = crate::report_page::index_html(&crate::report_page::PageParts {
        table_md: &page_tables,
        cost_md: cost.as_deref(),
        figures,
        gallery,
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

/// Whether a CSV file's header names `column`.
fn has_column(path: &Path, column: &str) -> Result<bool> {
    Ok(read_text(path)?
        .lines()
        .next()
        .is_some_and(|h| h.split(',').any(|c| c == column)))
}

/// The phases of a PPO iteration, as `metrics.csv` names them.
const TIME_COLUMNS: [&str; 5] = [
    "time/base",
    "time/nets",
    "time/env",
    "time/update",
    "time/total",
];

/// `report/cost.md`: every stage of `timings.csv` (wall time, work, peak memory) and the sum over
/// the pipeline's stages (side evaluations, `eval-<policy>@<variant>`, are listed but not summed),
/// then each PPO stage's iteration time split into its phases (sums of the `time/…` columns of
/// slot 0's `metrics.csv`; the rest of the stage's wall time is the Fig. 4 evaluations and the
/// checkpoints). `None` without a `timings.csv`; a PPO stage whose metrics predate the time
/// columns is left out of the second table.
pub fn cost_markdown(run: &RunDir) -> Result<Option<String>> {
    let path = run.timings();
    if !path.exists() {
        return Ok(None);
    }
    // Older runs have no peak-memory, CPU or host column; a platform without /proc (or a CPU
    // without AVX2 and FMA, for the host's speed) leaves them empty.
    let has_peak = has_column(&path, "peak_rss_mib")?;
    let has_cpu = has_column(&path, "cpu_seconds")?;
    let has_host = has_column(&path, "host_gflops")?;
    let mut cols = vec!["stage", "seconds", "work", "unit"];
    let mut column = |present: bool, name: &'static str| {
        present.then(|| {
            cols.push(name);
            cols.len() - 1
        })
    };
    let (peak_col, cpu_col, host_col) = (
        column(has_peak, "peak_rss_mib"),
        column(has_cpu, "cpu_seconds"),
        column(has_host, "host_gflops"),
    );
    let rows = read_csv(&path, &cols)?;
    let host_head = if has_host {
        (" host GFLOP/s |", "---:|")
    } else {
        ("", "")
    };
    let mut md = if has_cpu {
        format!(
            "| stage | wall s | CPU s | cores busy | work | unit | peak RSS (MiB) |{}\n|---|---:|---:|---:|---:|---|---:|{}\n",
            host_head.0, host_head.1
        )
    } else {
        format!(
            "| stage | wall s | work | unit | peak RSS (MiB) |{}\n|---|---:|---:|---|---:|{}\n",
            host_head.0, host_head.1
        )
    };
    let opt = |i: usize, col: Option<usize>, r: &[String]| -> Result<Option<f64>> {
        match col
            .and_then(|c| r.get(c))
            .map(|m| m.trim())
            .filter(|m| !m.is_empty())
        {
            Some(m) => Ok(Some(num(&path, i + 2, m)?)),
            None => Ok(None),
        }
    };
    let (mut total, mut total_cpu, mut peak) = (0f64, Some(0f64), None::<f64>);
    let mut wall = std::collections::HashMap::new();
    for (i, r) in rows.iter().enumerate() {
        let secs: f64 = num(&path, i + 2, &r[1])?;
        let mib = opt(i, peak_col, r)?;
        let cpu = opt(i, cpu_col, r)?;
        let host = if has_host {
            opt(i, host_col, r)?.map_or(" — |".into(), |h| format!(" {h:.1} |"))
        } else {
            String::new()
        };
        // `eval-dp@ddim4` and the like are side evaluations (`eval --override`), not the pipeline.
        if !r[0].contains('@') {
            total += secs;
            total_cpu = total_cpu.zip(cpu).map(|(a, b)| a + b);
        }
        peak = match (peak, mib) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
        wall.insert(r[0].clone(), secs);
        let mib = mib.map_or("—".into(), |m| format!("{m:.1}"));
        md += &if has_cpu {
            format!(
                "| {} | {secs:.1} | {} | {} | {} | {} | {mib} |{host}\n",
                r[0],
                cpu.map_or("—".into(), |c| format!("{c:.1}")),
                cpu.map_or("—".into(), |c| format!("{:.2}", c / secs.max(1e-9))),
                r[2],
                r[3],
            )
        } else {
            format!(
                "| {} | {secs:.1} | {} | {} | {mib} |{host}\n",
                r[0], r[2], r[3]
            )
        };
    }
    let peak = peak.map_or("—".into(), |m| format!("{m:.1}"));
    let host_blank = if has_host { " |" } else { "" };
    md += &if has_cpu {
        format!(
            "| **pipeline** (every stage without `@`) | **{total:.1}** ({:.1} min) | {} | {} | | | **{peak}** |{host_blank}\n",
            total / 60.0,
            total_cpu.map_or("—".into(), |c| format!("{c:.1}")),
            total_cpu.map_or("—".into(), |c| format!("{:.2}", c / total.max(1e-9))),
        )
    } else {
        format!(
            "| **pipeline** (every stage without `@`) | **{total:.1}** ({:.1} min) | | | **{peak}** |{host_blank}\n",
            total / 60.0,
        )
    };
    if has_host {
        md += "\nhost GFLOP/s: the cores' fused multiply-add rate on every thread at once, measured for 50 ms \
               right after the stage (`resdock_gemm::fma_peak`): the host's speed at that moment. Compare stage \
               times across runs or hosts only where it agrees.\n";
    }
    let mut split = String::new();
    for s in [PpoStage::Residual, PpoStage::Chunk, PpoStage::Scratch] {
        let metrics = run.ppo_dir(s).join("metrics.csv");
        let Some(&stage_wall) = wall.get(&s.timing_name(0)) else {
            continue;
        };
        if !metrics.exists() || !has_column(&metrics, "time/total")? {
            continue;
        }
        let cols = read_csv(&metrics, &TIME_COLUMNS)?;
        let mut sum = [0f64; 5];
        for (i, r) in cols.iter().enumerate() {
            for (k, v) in r.iter().enumerate() {
                sum[k] += num::<f64>(&metrics, i + 2, v)?;
            }
        }
        let pct = |x: f64| 100.0 * x / stage_wall.max(1e-9);
        split += &format!(
            "| train-{} | {} | {:.1} ({:.0} %) | {:.1} ({:.0} %) | {:.1} ({:.0} %) | {:.1} ({:.0} %) | {:.1} ({:.0} %) | {stage_wall:.1} |\n",
            s.name(),
            cols.len(),
            sum[0],
            pct(sum[0]),
            sum[1],
            pct(sum[1]),
            sum[2],
            pct(sum[2]),
            sum[3],
            pct(sum[3]),
            stage_wall - sum[4],
            pct(stage_wall - sum[4]),
        );
    }
    if !split.is_empty() {
        md += "\nPPO stages (seed slot 0), wall seconds and share of the stage: the base policy's chunks, \
               actor and critic in the rollout, the vector env (physics, IK, reward), GAE + update, and the rest \
               (Fig. 4 evaluations, checkpoints, bookkeeping).\n\n\
               | stage | iterations | base | nets | env | update | evaluations & rest | stage wall |\n\
               |---|---:|---:|---:|---:|---:|---:|---:|\n";
        md += &split;
    }
    Ok(Some(md))
}

/// Reads a file as text with the path in the error.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(crate::error::io_err(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Law: the cost table's total is the sum of the stages, its peak the maximum, and a PPO
    /// stage's phases plus the rest add up to the stage's wall time.
    #[test]
    fn cost_table_sums_the_stages_and_splits_a_ppo_stage() {
        let dir = std::env::temp_dir().join(format!("resdock-cost-table-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let run = RunDir::new(&dir);
        std::fs::write(run.timings(), "stage,seconds,work,unit,peak_rss_mib\ntrain-dp,100.0,10,optimisation steps,50.0\ntrain-residual,50.0,8,env steps,80.5\neval-dp@noisy,7.0,3,env steps,20.0\n").unwrap();
        std::fs::create_dir_all(run.ppo_dir(PpoStage::Residual)).unwrap();
        std::fs::write(
            run.ppo_dir(PpoStage::Residual).join("metrics.csv"),
            "iteration,time/base,time/nets,time/env,time/update,time/total\n1,5,1,10,4,21\n2,5,1,10,4,21\n",
        )
        .unwrap();
        let md = cost_markdown(&run).unwrap().unwrap();
        assert!(
            md.contains(
                "| **pipeline** (every stage without `@`) | **150.0** (2.5 min) | | | **80.5** |"
            ),
            "{md}"
        );
        assert!(md.contains("| train-residual | 2 | 10.0 (20 %) | 2.0 (4 %) | 20.0 (40 %) | 8.0 (16 %) | 8.0 (16 %) | 50.0 |"), "{md}");
        std::fs::remove_file(run.timings()).unwrap();
        assert!(cost_markdown(&run).unwrap().is_none());
        // An older timings.csv without the memory column still gives a table.
        std::fs::write(
            run.timings(),
            "stage,seconds,work,unit\ntrain-dp,100.0,10,optimisation steps\n",
        )
        .unwrap();
        assert!(cost_markdown(&run)
            .unwrap()
            .unwrap()
            .contains("| train-dp | 100.0 | 10 | optimisation steps | — |"));
        // With the CPU column: CPU seconds, cores busy (CPU / wall), summed like the wall time;
        // a stage without a CPU reading leaves the pipeline's CPU unknown.
        std::fs::write(
            run.timings(),
            "stage,seconds,work,unit,peak_rss_mib,cpu_seconds\ntrain-dp,100.0,10,optimisation steps,50.0,190.0\ntrain-residual,50.0,8,env steps,80.5,60.0\neval-dp@noisy,7.0,3,env steps,20.0,14.0\n",
        )
        .unwrap();
        let md = cost_markdown(&run).unwrap().unwrap();
        assert!(
            md.contains("| train-dp | 100.0 | 190.0 | 1.90 | 10 | optimisation steps | 50.0 |"),
            "{md}"
        );
        assert!(
            md.contains("| **pipeline** (every stage without `@`) | **150.0** (2.5 min) | 250.0 | 1.67 | | | **80.5** |"),
            "{md}"
        );
        std::fs::write(
            run.timings(),
            "stage,seconds,work,unit,peak_rss_mib,cpu_seconds\ntrain-dp,100.0,10,optimisation steps,50.0,\ntrain-residual,50.0,8,env steps,80.5,60.0\n",
        )
        .unwrap();
        let md = cost_markdown(&run).unwrap().unwrap();
        assert!(md.contains("| train-dp | 100.0 | — | — | 10 |"), "{md}");
        assert!(md.contains("(2.5 min) | — | — |"), "{md}");
        // With the host column: each stage's reading, a dash where it is missing, and the note
        // on what it is; the sums are those without it.
        std::fs::write(
            run.timings(),
            "stage,seconds,work,unit,peak_rss_mib,cpu_seconds,host_gflops\ntrain-dp,100.0,10,optimisation steps,50.0,190.0,187.5\ntrain-residual,50.0,8,env steps,80.5,60.0,\n",
        )
        .unwrap();
        let md = cost_markdown(&run).unwrap().unwrap();
        assert!(
            md.contains(
                "| peak RSS (MiB) | host GFLOP/s |\n|---|---:|---:|---:|---:|---|---:|---:|\n"
            ),
            "{md}"
        );
        assert!(
            md.contains(
                "| train-dp | 100.0 | 190.0 | 1.90 | 10 | optimisation steps | 50.0 | 187.5 |"
            ),
            "{md}"
        );
        assert!(md.contains("| env steps | 80.5 | — |\n"), "{md}");
        assert!(
            md.contains("| **pipeline** (every stage without `@`) | **150.0** (2.5 min) | 250.0 | 1.67 | | | **80.5** | |"),
            "{md}"
        );
        assert!(
            md.contains("host GFLOP/s: the cores' fused multiply-add rate"),
            "{md}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Law: the report built from hand-written eval CSVs with the `failure` column counts every
    /// failed episode under its class in `failures.csv` (count and % of the method's episodes),
    /// and `table1.md` carries the same taxonomy right after Table 1; an older CSV without the
    /// column is "not recorded", not an error.
    #[test]
    fn failures_csv_counts_each_class_and_old_csvs_are_not_recorded() {
        let dir = std::env::temp_dir().join(format!("resdock-failures-{}", std::process::id()));
        let run = RunDir::new(&dir);
        std::fs::create_dir_all(run.eval_dir()).unwrap();
        std::fs::write(
            run.eval_csv("dp"),
            "seed,success,steps,return,failure\n1,1,120,1,\n2,0,300,0,on_rim\n3,0,300,0,on_rim\n4,0,300,0,dithering\n5,0,41,0,fault\n",
        )
        .unwrap();
        std::fs::write(run.eval_csv("resi"), "seed,success,steps,return,failure\n1,1,90,1,\n2,1,95,1,\n3,0,300,0,not_held\n4,1,99,1,\n").unwrap();
        std::fs::write(
            run.eval_csv("scratch"),
            "seed,success,steps,return\n1,0,300,0\n2,0,300,0\n",
        )
        .unwrap();
        write_report(&dir, &Reporter::new(crate::progress::Verbosity::Quiet)).unwrap();
        let csv = std::fs::read_to_string(run.report_dir().join("failures.csv")).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        let header: Vec<&str> = lines[0].split(',').collect();
        assert_eq!(header.len(), 5 + 2 * FailureClass::ALL.len());
        let row = |method: &str| -> std::collections::HashMap<&str, &str> {
            let l = lines
                .iter()
                .find(|l| l.starts_with(&format!("{method},")))
                .unwrap_or_else(|| panic!("no {method} row in {csv}"));
            header.iter().copied().zip(l.split(',')).collect()
        };
        let dp = row("dp");
        assert_eq!(
            (dp["episodes"], dp["failed"], dp["recorded"]),
            ("5", "4", "1")
        );
        assert_eq!((dp["on_rim"], dp["on_rim_pct"]), ("2", "40.0000"));
        assert_eq!(
            (
                dp["dithering"],
                dp["fault"],
                dp["never_reached"],
                dp["not_held"]
            ),
            ("1", "1", "0", "0")
        );
        let resi = row("resi");
        assert_eq!(
            (
                resi["failed"],
                resi["not_held"],
                resi["not_held_pct"],
                resi["on_rim"]
            ),
            ("1", "1", "25.0000", "0")
        );
        let scratch = row("scratch");
        assert_eq!(
            (
                scratch["failed"],
                scratch["recorded"],
                scratch["on_rim"],
                scratch["on_rim_pct"]
            ),
            ("2", "0", "", "")
        );
        // Table 1, then the same taxonomy; the methods in Table 1's order.
        let md = std::fs::read_to_string(run.report_dir().join("table1.md")).unwrap();
        let failures = std::fs::read_to_string(run.report_dir().join("failures.md")).unwrap();
        let (t1, tax) = md.split_once("## Failure taxonomy").unwrap();
        assert!(t1.contains("| DP (IL-only) |") && t1.contains("| Residual RL (Ours) |"));
        assert_eq!(format!("## Failure taxonomy{tax}"), failures);
        assert!(failures.contains("| DP (IL-only) | 4 (80.0 %) | 0 | 1 (20.0 %) | 2 (40.0 %) | 0 | 0 | 0 | 1 (20.0 %) |"), "{failures}");
        assert!(
            failures.contains("| PPO from Scratch | 2 (100.0 %) | — |")
                && failures.contains("not recorded: the evaluations of PPO from Scratch were"),
            "{failures}"
        );
        assert!(failures.find("DP (IL-only)").unwrap() < failures.find("Residual RL").unwrap());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Law: with the `failure` column, an unknown class, a failed episode without a class and a
    /// successful one with a class are typed CSV errors naming the line.
    #[test]
    fn inconsistent_failure_columns_are_errors() {
        let dir = std::env::temp_dir().join(format!("resdock-failures-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("x.csv");
        for (body, needle) in [
            ("1,0,300,0,wobbly\n", "not a failure class"),
            ("1,0,300,0,\n", "without a failure class"),
            ("1,1,90,1,on_rim\n", "successful episode with"),
        ] {
            std::fs::write(
                &path,
                format!("seed,success,steps,return,failure\n2,1,90,1,\n{body}"),
            )
            .unwrap();
            let e = read_eval_csv(&path).unwrap_err();
            assert!(
                matches!(e, ExperimentError::Csv { line: 3, .. }) && e.to_string().contains(needle),
                "{e}"
            );
        }
        std::fs::write(
            &path,
            "seed,success,steps,return,failure\n2,1,90,1,\n3,0,300,0,jammed_in_bore\n",
        )
        .unwrap();
        let r = read_eval_csv(&path).unwrap();
        assert_eq!(r.episodes[1].label.as_deref(), Some("jammed_in_bore"));
        assert_eq!(
            FailureRow::of(&r)
                .by_class
                .unwrap()
                .iter()
                .find(|(c, _)| *c == FailureClass::JammedInBore)
                .unwrap()
                .1,
            1
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The PNG carries text: drawing a label on a white bitmap leaves ink only if the
    /// embedded font is registered and rasterises glyphs.
    #[test]
    fn png_text_is_rasterised() {
        register_font().unwrap();
        let (w, h) = (200u32, 80u32);
        let mut with = vec![0u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut with, (w, h)).into_drawing_area();
            root.fill(&WHITE).unwrap();
            root.draw_text(
                "Resi 98.4 %",
                &("sans-serif", 20).into_text_style(&root),
                (10, 30),
            )
            .unwrap();
            root.present().unwrap();
        }
        let ink = with.iter().filter(|&&b| b < 128).count();
        assert!(ink > 50, "no glyph pixels drawn ({ink})");
    }

    fn curve(xs: &[f64], ys: &[f64]) -> Vec<CurvePoint> {
        xs.iter()
            .zip(ys)
            .map(|(&x, &y)| CurvePoint {
                env_steps: x,
                success: y,
                ci: (y * 0.5, y),
            })
            .collect()
    }

    proptest! {
        /// Law: the seed aggregate's mean lies in its min–max band, the band holds every
        /// seed's value, and it is defined exactly on the common prefix of evaluation points.
        #[test]
        fn aggregate_mean_lies_in_the_spread(ys in proptest::collection::vec(proptest::collection::vec(0f64..=1.0, 4), 2..5), cut in 1usize..4) {
            let xs = [0.0, 10.0, 20.0, 30.0];
            let mut curves: Vec<Vec<CurvePoint>> = ys.iter().map(|y| curve(&xs, y)).collect();
            curves[0].truncate(cut);
            let agg = aggregate_seeds(&curves);
            prop_assert_eq!(agg.len(), cut);
            for (i, p) in agg.iter().enumerate() {
                prop_assert_eq!(p.env_steps, xs[i]);
                prop_assert!(p.ci.0 <= p.success + 1e-12 && p.success <= p.ci.1 + 1e-12);
                for y in &ys {
                    prop_assert!(p.ci.0 <= y[i] && y[i] <= p.ci.1);
                }
            }
        }
    }

    /// Law: one seed is passed through unchanged (Wilson band kept); curves whose evaluation
    /// points disagree are combined only up to the first disagreement.
    #[test]
    fn one_seed_is_unchanged_and_misaligned_points_stop_the_aggregate() {
        let a = curve(&[0.0, 10.0, 20.0], &[0.1, 0.5, 0.9]);
        assert_eq!(aggregate_seeds(std::slice::from_ref(&a)), a);
        let b = curve(&[0.0, 11.0, 20.0], &[0.3, 0.7, 1.0]);
        let agg = aggregate_seeds(&[a, b]);
        assert_eq!(agg.len(), 1);
        assert!((agg[0].success - 0.2).abs() < 1e-12 && agg[0].ci == (0.1, 0.3));
    }
}
