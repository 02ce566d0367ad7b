//! What each method's episodes cost in force (`report/forces.md|csv`, and Table 1's force
//! columns): the distribution over episodes of each episode's peak contact force, its seated
//! mean and its wrist loads ([`resdock_task::EpisodeForces`]), and the share of episodes above
//! the force limit and above a sweep of limits.

use resdock_ppo::EvalReport;

use crate::paper::PAPER_TABLE1;
use crate::policy_kind::PolicyKind;

/// The limits every report shows the share above (N), beside the configured one: no source
/// fixes a contact-force limit for this docking, so the share is given across a range.
pub const FORCE_LIMIT_SWEEP_N: [f64; 4] = [2_500.0, 5_000.0, 10_000.0, 20_000.0];

/// The `q`-quantile (0–1) of `v` by linear interpolation between order statistics (the
/// "type 7" estimator of R and NumPy's default); NaN for an empty sample.
pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let h = q.clamp(0.0, 1.0) * (s.len() - 1) as f64;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    s[lo] + (h - lo as f64) * (s[hi] - s[lo])
}

/// One method's loads over its evaluation episodes.
#[derive(Debug, Clone, PartialEq)]
pub struct ForceRow {
    /// Episodes that measured their loads.
    pub measured: usize,
    /// Median and 95th percentile of the episodes' peak contact force (N).
    pub peak_median_n: f64,
    /// 95th percentile of the episodes' peak contact force (N).
    pub peak_p95_n: f64,
    /// Episodes with at least one seated step.
    pub seated: usize,
    /// Median over the seated episodes of their mean seated contact force (N; NaN if none).
    pub seated_mean_median_n: f64,
    /// Median of the episodes' peak wrist force (N) and torque (N·m).
    pub wrist_force_median_n: f64,
    /// Median of the episodes' peak wrist torque (N·m).
    pub wrist_torque_median_nm: f64,
    /// % of the measured episodes whose peak contact force exceeds each limit, as
    /// `(limit_n, pct)`: the configured limit first, then [`FORCE_LIMIT_SWEEP_N`].
    pub above: Vec<(f64, f64)>,
}

impl ForceRow {
    /// The row of an evaluation, with `limit_n` the configured force limit; `None` when no
    /// episode measured its loads (an evaluation written before they were recorded).
    pub fn of(r: &EvalReport, limit_n: f64) -> Option<Self> {
        let get = |name: &str| -> Vec<f64> {
            r.episodes
                .iter()
                .filter_map(|e| e.measures.get(name).copied())
                .filter(|v| v.is_finite())
                .collect()
        };
        let peaks = get("peak_contact_force_n");
        if peaks.is_empty() {
            return None;
        }
        let seated = get("mean_seated_force_n");
        let share =
            |l: f64| 100.0 * peaks.iter().filter(|&&p| p > l).count() as f64 / peaks.len() as f64;
        let mut above = vec![(limit_n, share(limit_n))];
        above.extend(FORCE_LIMIT_SWEEP_N.iter().map(|&l| (l, share(l))));
        Some(Self {
            measured: peaks.len(),
            peak_median_n: quantile(&peaks, 0.5),
            peak_p95_n: quantile(&peaks, 0.95),
            seated: seated.len(),
            seated_mean_median_n: quantile(&seated, 0.5),
            wrist_force_median_n: quantile(&get("peak_wrist_force_n"), 0.5),
            wrist_torque_median_nm: quantile(&get("peak_wrist_torque_nm"), 0.5),
            above,
        })
    }
}

/// A force (N) or torque (N·m) in kN / kN·m with two decimals; "—" when not finite.
pub(crate) fn kn(x: f64) -> String {
    if x.is_finite() {
        format!("{:.2}", x / 1000.0)
    } else {
        "—".into()
    }
}

fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.1}")
    } else {
        String::new()
    }
}

/// The Markdown section of the loads (Table 1's methods, in its order), `limit_n` the
/// configured force limit.
pub fn forces_markdown(rows: &[(PolicyKind, EvalReport)], limit_n: f64) -> String {
    let mut s = String::from("## Force — what the episodes cost in contact and wrist load\n\n");
    s.push_str(
        "Per episode: the peak and the seated-phase mean of the net contact force between segment and base \
         (over the 120 Hz substeps; seated = the tool within ε_p of the goal), and the peak wrist force and \
         torque (the segment's load on the flange, its weight included). Each cell: the median (or 95th \
         percentile) over the method's episodes, in kN and kN·m; the share columns count the episodes whose \
         peak contact force exceeds the limit. The configured limit (`[task.safety] force_limit_n`) stops an \
         episode only with `enforce = true`.\n\n",
    );
    s.push_str(&format!(
        "| Method | Episodes | Peak contact, median | Peak contact, p95 | Mean seated, median (seated episodes) | Peak wrist force, median | Peak wrist torque, median | > limit {} kN |",
        kn(limit_n)
    ));
    for l in FORCE_LIMIT_SWEEP_N {
        s.push_str(&format!(" > {} kN |", l / 1000.0));
    }
    s.push_str("\n|---|---|---|---|---|---|---|---|");
    s.push_str(&"---|".repeat(FORCE_LIMIT_SWEEP_N.len()));
    s.push('\n');
    let mut unmeasured = Vec::new();
    for (kind, label, _) in PAPER_TABLE1 {
        let Some((_, r)) = rows.iter().find(|(k, _)| *k == kind) else {
            continue;
        };
        let Some(f) = ForceRow::of(r, limit_n) else {
            unmeasured.push(label);
            continue;
        };
        s.push_str(&format!(
            "| {label} | {} | {} | {} | {} ({}) | {} | {} |",
            f.measured,
            kn(f.peak_median_n),
            kn(f.peak_p95_n),
            kn(f.seated_mean_median_n),
            f.seated,
            kn(f.wrist_force_median_n),
            kn(f.wrist_torque_median_nm),
        ));
        for (_, pct) in &f.above {
            s.push_str(&format!(" {pct:.1} % |"));
        }
        s.push('\n');
    }
    if !unmeasured.is_empty() {
        s.push_str(&format!(
            "\nNot measured: the evaluations of {} were written before loads were recorded (re-run `resdock eval --policy …`).\n",
            unmeasured.join(", ")
        ));
    }
    s
}

/// The CSV text of the loads: `method,episodes,peak_force_n_median,peak_force_n_p95,
/// seated_episodes,mean_seated_force_n_median,peak_wrist_force_n_median,
/// peak_wrist_torque_nm_median,force_limit_n,over_limit_pct`, then `over_<kN>kn_pct` for each
/// of [`FORCE_LIMIT_SWEEP_N`]; only methods whose evaluation measured loads.
pub fn forces_csv(rows: &[(PolicyKind, EvalReport)], limit_n: f64) -> String {
    let mut s = String::from("method,episodes,peak_force_n_median,peak_force_n_p95,seated_episodes,mean_seated_force_n_median,peak_wrist_force_n_median,peak_wrist_torque_nm_median,force_limit_n,over_limit_pct");
    for l in FORCE_LIMIT_SWEEP_N {
        s.push_str(&format!(",over_{}kn_pct", l / 1000.0));
    }
    s.push('\n');
    for (kind, _, _) in PAPER_TABLE1 {
        let Some((_, r)) = rows.iter().find(|(k, _)| *k == kind) else {
            continue;
        };
        let Some(f) = ForceRow::of(r, limit_n) else {
            continue;
        };
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{limit_n}",
            kind.name(),
            f.measured,
            num(f.peak_median_n),
            num(f.peak_p95_n),
            f.seated,
            num(f.seated_mean_median_n),
            num(f.wrist_force_median_n),
            num(f.wrist_torque_median_nm),
        ));
        for (_, pct) in &f.above {
            s.push_str(&format!(",{pct:.4}"));
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use resdock_ppo::EpisodeOutcome;

    fn ep(k: u64, peak: Option<f64>, seated: f64) -> EpisodeOutcome {
        let mut measures = std::collections::BTreeMap::new();
        if let Some(p) = peak {
            measures.insert("peak_contact_force_n".into(), p);
            measures.insert("mean_seated_force_n".into(), seated);
            measures.insert("peak_wrist_force_n".into(), p + 1000.0);
            measures.insert("peak_wrist_torque_nm".into(), 10.0);
        }
        EpisodeOutcome {
            seed: k,
            success: true,
            steps: 100,
            episode_return: 1.0,
            label: None,
            measures,
        }
    }

    /// By hand: peaks 1, 2, 3, 4, 12 kN → median 3 kN, p95 10.4 kN (type 7: 4 + 0.8·8); two
    /// episodes never seated (NaN) leave three seated; above 2.5 kN: 3 of 5; an evaluation
    /// without loads has no row and is named as not measured.
    #[test]
    fn force_row_by_hand() {
        let peaks = [1e3, 2e3, 3e3, 4e3, 12e3];
        let seated = [500.0, f64::NAN, 700.0, f64::NAN, 9000.0];
        let r = EvalReport::from_episodes(
            (0..5)
                .map(|k| ep(k, Some(peaks[k as usize]), seated[k as usize]))
                .collect(),
        );
        let f = ForceRow::of(&r, 3_500.0).unwrap();
        assert_eq!(f.measured, 5);
        assert!((f.peak_median_n - 3e3).abs() < 1e-9);
        assert!((f.peak_p95_n - 10.4e3).abs() < 1e-9, "{}", f.peak_p95_n);
        assert_eq!(f.seated, 3);
        assert!((f.seated_mean_median_n - 700.0).abs() < 1e-9);
        assert!((f.wrist_force_median_n - 4e3).abs() < 1e-9);
        assert_eq!(f.above[0], (3_500.0, 40.0));
        assert_eq!(f.above[1], (2_500.0, 60.0));
        assert_eq!(f.above[4], (20_000.0, 0.0));
        let old = EvalReport::from_episodes(vec![ep(9, None, 0.0)]);
        assert!(ForceRow::of(&old, 1e4).is_none());
        let rows = vec![(PolicyKind::Dp, r), (PolicyKind::Resi, old)];
        let md = forces_markdown(&rows, 3_500.0);
        assert!(md.contains("| 5 | 3.00 | 10.40 | 0.70 (3) |"), "{md}");
        assert!(md.contains("Not measured"), "{md}");
        let csv = forces_csv(&rows, 3_500.0);
        assert_eq!(csv.lines().count(), 2, "{csv}");
        assert!(
            csv.lines()
                .nth(1)
                .unwrap()
                .starts_with("dp,5,3000.0,10400.0,3,700.0,"),
            "{csv}"
        );
    }

    proptest! {
        /// Laws of the quantile: within [min, max], monotone in q, the median of an odd sample
        /// is its middle order statistic.
        #[test]
        fn quantile_laws(v in proptest::collection::vec(-1e4..1e4f64, 1..40), a in 0.0..1.0f64, b in 0.0..1.0f64) {
            let (lo, hi) = (a.min(b), a.max(b));
            let min = v.iter().cloned().fold(f64::INFINITY, f64::min);
            let max = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            prop_assert!(quantile(&v, lo) >= min && quantile(&v, hi) <= max);
            prop_assert!(quantile(&v, lo) <= quantile(&v, hi));
            if v.len() % 2 == 1 {
                let mut s = v.clone();
                s.sort_by(f64::total_cmp);
                prop_assert_eq!(quantile(&v, 0.5), s[v.len() / 2]);
            }
        }
    }
}
