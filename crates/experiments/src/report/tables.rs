//! Table 1 (`table1.md|csv`) with the paper's numbers beside ours, and the failure taxonomy
//! (`failures.md|csv`): how each method's failed episodes failed.

use resdock_ppo::EvalReport;
use resdock_task::FailureClass;

use crate::paper::PAPER_TABLE1;
use crate::policy_kind::PolicyKind;
use crate::report::forces::{kn, ForceRow};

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
         average; its value is shown beside both. Peak force = each episode's peak contact force \
         between segment and base, median / 95th percentile over the episodes; seated force = each \
         seated episode's mean contact force while within ε_p of the goal, median (kN; — where not \
         measured; more in `forces.md`). The paper reports no force.\n\n",
    );
    s.push_str("| Method | Success (paper) | Avg. steps (paper) | Success (ours) | 95 % CI (Wilson) | Avg. steps, all (ours) | Avg. steps, succ. (ours) | Episodes | Peak force, median / p95 (kN) | Seated force (kN) |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|---|\n");
    for (kind, label, paper) in PAPER_TABLE1 {
        let Some((_, r)) = rows.iter().find(|(k, _)| *k == kind) else {
            continue;
        };
        let (ps, pa) = match paper {
            Some((a, b)) => (format!("{a:.1} %"), format!("{b:.1}")),
            None => ("—".into(), "—".into()),
        };
        let (peak, seated) = match ForceRow::of(r, f64::INFINITY) {
            Some(f) => (
                format!("{} / {}", kn(f.peak_median_n), kn(f.peak_p95_n)),
                kn(f.seated_mean_median_n),
            ),
            None => ("—".into(), "—".into()),
        };
        s.push_str(&format!(
            "| {label} | {ps} | {pa} | {} % | [{}, {}] % | {} | {} | {} | {peak} | {seated} |\n",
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

/// The CSV text of Table 1; the force columns (N: the median and 95th percentile of the
/// episodes' peak contact force, the median of the seated episodes' mean seated force) are
/// empty where the evaluation did not measure loads.
pub fn table1_csv(rows: &[(PolicyKind, EvalReport)]) -> String {
    let mut s = String::from("method,paper_success_pct,paper_avg_steps,success_pct,ci_low_pct,ci_high_pct,avg_steps_all,avg_steps_success,episodes,peak_force_n_median,peak_force_n_p95,mean_seated_force_n_median\n");
    for (kind, _, paper) in PAPER_TABLE1 {
        let Some((_, r)) = rows.iter().find(|(k, _)| *k == kind) else {
            continue;
        };
        let (ps, pa) = paper
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .unwrap_or_default();
        let forces = match ForceRow::of(r, f64::INFINITY) {
            Some(f) => [f.peak_median_n, f.peak_p95_n, f.seated_mean_median_n]
                .map(|v| {
                    if v.is_finite() {
                        format!("{v:.1}")
                    } else {
                        String::new()
                    }
                })
                .join(","),
            None => ",,".into(),
        };
        s.push_str(&format!(
            "{},{ps},{pa},{:.4},{:.4},{:.4},{:.4},{:.4},{},{forces}\n",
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
