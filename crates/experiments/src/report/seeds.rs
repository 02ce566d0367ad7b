//! "Table 1 over training seeds" (`report/table1_seeds.md`, `report/table1_seeds.csv`): each
//! method trained once per PPO seed slot (`budget.ppo_seeds`), every slot's final policy
//! evaluated on Table 1's held-out seeds (`eval/<policy>.csv` for slot 0, the row of Table 1
//! itself, and `eval/<policy>@seed<j>.csv` for slot `j`), and the mean, sample standard
//! deviation and min–max over the slots of the success rate and the average steps.
//!
//! Table 1 stays slot 0's row with its Wilson interval over evaluation episodes; this table
//! is the other source of spread, the one between training runs that the paper's Fig. 4
//! remark on variance is about. Below it, the same file gives the spread of the Fig. 4 curves
//! themselves between the seeds ([`curve_spread_markdown`]), beside the part of it that the
//! curve's few evaluation episodes alone would make.

use std::path::Path;

use resdock_ppo::EvalReport;

use super::spread::{common_points, Spread};
use crate::config::PpoStage;
use crate::error::{ExperimentError, Result};
use crate::paper::PAPER_TABLE1;
use crate::policy_kind::{stage_label, PolicyKind};
use crate::rundir::RunDir;
use crate::runfiles::curve::CurvePoint;
use crate::runfiles::eval::read_eval_csv;

/// One method's evaluations, one per training seed slot, slot 0 first.
#[derive(Debug, Clone)]
pub struct SeededRow {
    /// The method.
    pub policy: PolicyKind,
    /// Its evaluation of slot `j` at index `j`.
    pub slots: Vec<EvalReport>,
}

impl SeededRow {
    /// The success rates (%), slot by slot.
    pub fn success_pct(&self) -> Vec<f64> {
        self.slots.iter().map(|r| 100.0 * r.success_rate).collect()
    }
    /// The average steps over all episodes, slot by slot.
    pub fn steps_all(&self) -> Vec<f64> {
        self.slots.iter().map(|r| r.mean_steps_all).collect()
    }
}

/// The seeded methods' evaluations of a run: slot 0 from `table1` (the rows Table 1 read), then
/// `eval/<policy>@seed<j>.csv` for `j = 1, 2, …` while it exists. A method without its slot 0 is
/// left out. Errors when a slot was evaluated on other seeds than slot 0 (the spread would mix
/// evaluation noise into the training spread).
pub fn read_seeded_rows(
    run: &RunDir,
    table1: &[(PolicyKind, EvalReport)],
) -> Result<Vec<SeededRow>> {
    let mut rows = Vec::new();
    for p in PolicyKind::SEEDED {
        let Some((_, first)) = table1.iter().find(|(k, _)| *k == p) else {
            continue;
        };
        let mut slots = vec![first.clone()];
        loop {
            let path = run.eval_csv(&format!("{}@seed{}", p.name(), slots.len()));
            if !path.exists() {
                break;
            }
            let r = read_eval_csv(&path)?;
            check_same_seeds(&path, first, &r)?;
            slots.push(r);
        }
        rows.push(SeededRow { policy: p, slots });
    }
    Ok(rows)
}

fn check_same_seeds(path: &Path, first: &EvalReport, r: &EvalReport) -> Result<()> {
    let seeds = |r: &EvalReport| r.episodes.iter().map(|e| e.seed).collect::<Vec<_>>();
    if seeds(first) == seeds(r) {
        return Ok(());
    }
    Err(ExperimentError::Csv {
        path: path.to_path_buf(),
        line: 2,
        reason: format!(
            "evaluated on other seeds than Table 1's ({} episodes from seed {}, Table 1: {} from {}); \
             re-run `resdock eval --seed-slot J` without --episodes or --seed-offset",
            r.episodes.len(),
            r.episodes.first().map_or(0, |e| e.seed),
            first.episodes.len(),
            first.episodes.first().map_or(0, |e| e.seed),
        ),
    })
}

fn label(p: PolicyKind) -> &'static str {
    PAPER_TABLE1
        .iter()
        .find(|(k, _, _)| *k == p)
        .map_or(p.name(), |(_, l, _)| *l)
}

fn list(xs: &[f64]) -> String {
    xs.iter()
        .map(|x| format!("{x:.1}"))
        .collect::<Vec<_>>()
        .join(" / ")
}

/// The Markdown of the table, or `None` when no method has more than one slot.
pub fn seeds_markdown(rows: &[SeededRow]) -> Option<String> {
    if rows.iter().all(|r| r.slots.len() < 2) {
        return None;
    }
    let episodes = rows
        .iter()
        .find_map(|r| r.slots.first())
        .map_or(0, |r| r.episodes.len());
    let mut s = String::from("# Table 1 over training seeds\n\n");
    s.push_str(&format!(
        "Each method trained once per PPO seed slot (slot 0 is Table 1's row); every slot's final \
         policy evaluated on the same {episodes} held-out seeds. Mean ± sample standard deviation \
         over the training seeds, and the range. This spread is between training runs; Table 1's \
         Wilson interval is over evaluation episodes of one run.\n\n"
    ));
    s.push_str("| Method | Training seeds | Success per seed (%) | Success mean ± sd (%) | Success range (%) | Avg. steps, all, per seed | Avg. steps, all, mean ± sd |\n");
    s.push_str("|---|---:|---|---|---|---|---|\n");
    for r in rows {
        let (Some(ok), Some(st)) = (Spread::of(&r.success_pct()), Spread::of(&r.steps_all()))
        else {
            continue;
        };
        s.push_str(&format!(
            "| {} | {} | {} | {:.1} ± {:.1} | {:.1}–{:.1} | {} | {:.1} ± {:.1} |\n",
            label(r.policy),
            ok.n,
            list(&r.success_pct()),
            ok.mean,
            ok.sd,
            ok.min,
            ok.max,
            list(&r.steps_all()),
            st.mean,
            st.sd,
        ));
    }
    Some(s)
}

/// The paper's Fig. 4 threshold: C-Resi "reaches > 90 % success only after more interaction
/// steps" than Resi.
pub const FIG4_THRESHOLD: f64 = 0.9;

/// The spread of the Fig. 4 curves between training seeds, as Markdown (`None` when no stage
/// has two seeds): per stage, over the evaluation points that every seed reached, the mean
/// and largest across-seed sd of the success rate, the sd that the evaluation episodes alone
/// would give (binomial, at each point's mean rate), and the env steps at which each seed's
/// curve first reached [`FIG4_THRESHOLD`].
pub fn curve_spread_markdown(stages: &[(PpoStage, Vec<Vec<CurvePoint>>, usize)]) -> Option<String> {
    if stages.iter().all(|(_, c, _)| c.len() < 2) {
        return None;
    }
    let mut s = String::from("## Fig. 4 across training seeds\n\n");
    s.push_str(&format!(
        "Over the evaluation points that every seed reached: the across-seed sample sd of the \
         success rate (mean over the points, and the largest), beside the sd that the evaluation \
         episodes alone give at each point's mean rate (√(p(1−p)/n), averaged over the points), \
         and the env steps at which each seed's curve first reached {:.0} % (the paper's Fig. 4 \
         threshold; — if never).\n\n",
        100.0 * FIG4_THRESHOLD
    ));
    s.push_str("| Stage | Seeds | Points | Across-seed sd, mean (pp) | Across-seed sd, largest (pp) | Evaluation-noise sd (pp) | Env steps to ≥ 90 %, per seed |\n");
    s.push_str("|---|---:|---:|---:|---:|---:|---|\n");
    for (stage, curves, episodes) in stages {
        if curves.is_empty() {
            continue;
        }
        let points = common_points(curves);
        let mut sds = Vec::new();
        let mut noise = Vec::new();
        for i in 0..points {
            let v: Vec<f64> = curves.iter().map(|c| 100.0 * c[i].success).collect();
            if let Some(sp) = Spread::of(&v) {
                sds.push(sp.sd);
                let p = sp.mean / 100.0;
                noise.push(100.0 * (p * (1.0 - p) / (*episodes).max(1) as f64).sqrt());
            }
        }
        let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len().max(1) as f64;
        let reach: Vec<String> = curves
            .iter()
            .map(|c| {
                c.iter()
                    .find(|p| p.success >= FIG4_THRESHOLD)
                    .map_or("—".into(), |p| format!("{:.0}", p.env_steps))
            })
            .collect();
        s.push_str(&format!(
            "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {} |\n",
            stage_label(*stage),
            curves.len(),
            points,
            mean(&sds),
            sds.iter().cloned().fold(0.0, f64::max),
            mean(&noise),
            reach.join(" / ")
        ));
    }
    Some(s)
}

/// The CSV of the table: one row per method and slot, then the mean and sd rows
/// (`slot` = `mean`, `sd`).
pub fn seeds_csv(rows: &[SeededRow]) -> String {
    let mut s = String::from("method,slot,success_pct,avg_steps_all,avg_steps_success,episodes\n");
    for r in rows {
        for (j, e) in r.slots.iter().enumerate() {
            s.push_str(&format!(
                "{},{j},{:.4},{:.4},{:.4},{}\n",
                r.policy.name(),
                100.0 * e.success_rate,
                e.mean_steps_all,
                e.mean_steps_success,
                e.episodes.len()
            ));
        }
        if let (Some(ok), Some(st)) = (Spread::of(&r.success_pct()), Spread::of(&r.steps_all())) {
            s.push_str(&format!(
                "{},mean,{:.4},{:.4},,\n",
                r.policy.name(),
                ok.mean,
                st.mean
            ));
            s.push_str(&format!(
                "{},sd,{:.4},{:.4},,\n",
                r.policy.name(),
                ok.sd,
                st.sd
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use resdock_ppo::EpisodeOutcome;

    fn report(first_seed: u64, successes: &[bool]) -> EvalReport {
        EvalReport::from_episodes(
            successes
                .iter()
                .enumerate()
                .map(|(k, &ok)| EpisodeOutcome {
                    seed: first_seed + k as u64,
                    success: ok,
                    steps: if ok { 100 } else { 300 },
                    episode_return: if ok { 1.0 } else { 0.0 },
                    label: (!ok).then(|| "never_reached".to_string()),
                    measures: Default::default(),
                })
                .collect(),
        )
    }

    /// The sample standard deviation of known values: (0.9, 1.0, 0.95) has mean 0.95 and
    /// sd 0.05; one value has sd 0.
    #[test]
    fn spread_of_known_values() {
        let s = Spread::of(&[0.9, 1.0, 0.95]).unwrap();
        assert!(
            (s.mean - 0.95).abs() < 1e-12 && (s.sd - 0.05).abs() < 1e-12,
            "{s:?}"
        );
        assert_eq!((s.min, s.max, s.n), (0.9, 1.0, 3));
        assert_eq!(Spread::of(&[0.7]).unwrap().sd, 0.0);
        assert!(Spread::of(&[]).is_none());
    }

    /// The table's numbers are the slots' own: 2 of 4 and 4 of 4 successes read 50.0 / 100.0,
    /// mean 75.0 ± 35.4; a method with one slot still gets its row once another has two.
    #[test]
    fn table_reads_the_slots() {
        let rows = vec![
            SeededRow {
                policy: PolicyKind::Scratch,
                slots: vec![report(10, &[false; 4])],
            },
            SeededRow {
                policy: PolicyKind::Resi,
                slots: vec![
                    report(10, &[true, false, true, false]),
                    report(10, &[true; 4]),
                ],
            },
        ];
        let md = seeds_markdown(&rows).unwrap();
        assert!(md.contains("| Residual RL (Ours) | 2 | 50.0 / 100.0 | 75.0 ± 35.4 | 50.0–100.0 | 200.0 / 100.0 | 150.0 ± 70.7 |"), "{md}");
        assert!(
            md.contains("| PPO from Scratch | 1 | 0.0 | 0.0 ± 0.0 |"),
            "{md}"
        );
        let csv = seeds_csv(&rows);
        assert!(
            csv.contains("resi,1,100.0000,100.0000,100.0000,4\n"),
            "{csv}"
        );
        assert!(csv.contains("resi,mean,75.0000,150.0000,,\n"), "{csv}");
        // One slot everywhere: no table.
        assert!(seeds_markdown(&rows[..1]).is_none());
    }

    fn curve(points: &[(f64, f64)]) -> Vec<CurvePoint> {
        points
            .iter()
            .map(|&(env_steps, success)| CurvePoint {
                env_steps,
                success,
                ci: (success, success),
            })
            .collect()
    }

    /// The curve spread: two seeds at 0.8 / 1.0 then 1.0 / 1.0 give sds of 14.1 and 0 pp (mean
    /// 7.1, largest 14.1), the binomial sd at 90 % and 100 % over 100 episodes is 3.0 and 0
    /// (mean 1.5), and the seeds reach 90 % at 100 and 0 env steps; the point the second seed
    /// never reached is left out.
    #[test]
    fn curve_spread_of_known_curves() {
        let a = curve(&[(0.0, 0.8), (100.0, 1.0), (200.0, 1.0)]);
        let b = curve(&[(0.0, 1.0), (100.0, 1.0)]);
        let md = curve_spread_markdown(&[(PpoStage::Chunk, vec![a.clone(), b], 100)]).unwrap();
        assert!(
            md.contains("| C-Resi (chunk-level residual) | 2 | 2 | 7.1 | 14.1 | 1.5 | 100 / 0 |"),
            "{md}"
        );
        assert!(curve_spread_markdown(&[(PpoStage::Chunk, vec![a], 100)]).is_none());
    }

    /// A slot evaluated on other seeds is refused: its spread would not be the training's.
    #[test]
    fn other_seeds_are_refused() {
        let a = report(10, &[true; 4]);
        let b = report(11, &[true; 4]);
        let e = check_same_seeds(Path::new("eval/resi@seed1.csv"), &a, &b).unwrap_err();
        assert!(e.to_string().contains("other seeds than Table 1's"), "{e}");
        assert!(check_same_seeds(Path::new("x"), &a, &a.clone()).is_ok());
    }

    proptest! {
        /// The laws of the spread: the mean lies in the range, the sd is ≥ 0, 0 (to rounding) for
        /// equal values and positive otherwise, and shifting every value shifts the mean and leaves the sd.
        #[test]
        fn spread_laws(xs in proptest::collection::vec(0f64..=100.0, 1..6), shift in -50f64..50.0) {
            let s = Spread::of(&xs).unwrap();
            prop_assert!(s.min - 1e-9 <= s.mean && s.mean <= s.max + 1e-9);
            prop_assert!(s.sd >= 0.0);
            if xs.iter().all(|x| *x == xs[0]) {
                prop_assert!(s.sd < 1e-9, "{s:?}");
            } else {
                prop_assert!(s.sd > 0.0);
            }
            let shifted: Vec<f64> = xs.iter().map(|x| x + shift).collect();
            let t = Spread::of(&shifted).unwrap();
            prop_assert!((t.mean - s.mean - shift).abs() < 1e-9);
            prop_assert!((t.sd - s.sd).abs() < 1e-9);
        }
    }
}
