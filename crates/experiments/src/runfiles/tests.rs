//! Round trips: what a run file's writer writes, its reader reads back exactly.

use proptest::prelude::*;
use resdock_ppo::{EpisodeOutcome, EvalReport};
use resdock_task::FailureClass;

use super::curve::{dp_curve_header, dp_curve_row, read_dp_curve_csv};
use super::eval::{eval_csv_text, read_eval_csv};

pub(crate) fn temp_file(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("resdock-runfiles-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

pub(crate) fn report(episodes: &[(bool, u32, f64, usize)]) -> EvalReport {
    let classes = FailureClass::ALL;
    EvalReport::from_episodes(
        episodes
            .iter()
            .enumerate()
            .map(|(k, &(success, steps, ret, class))| EpisodeOutcome {
                seed: 2_000_000_000 + k as u64,
                success,
                steps,
                episode_return: ret,
                label: (!success).then(|| classes[class % classes.len()].name().to_string()),
                measures: Default::default(),
            })
            .collect(),
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    /// Law: `read_eval_csv(eval_csv_text(r)) == r`, every episode and every statistic to the bit
    /// (Rust prints floats so that they parse back exactly).
    #[test]
    fn eval_csv_round_trips(eps in proptest::collection::vec((any::<bool>(), 1u32..400, -1e3f64..1e3, 0usize..16), 1..40), case in 0u32..1_000_000) {
        let r = report(&eps);
        let path = temp_file(&format!("eval-{case}.csv"));
        std::fs::write(&path, eval_csv_text(&r)).unwrap();
        let back = read_eval_csv(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        prop_assert_eq!(back.episodes, r.episodes);
        prop_assert_eq!(back.success_rate.to_bits(), r.success_rate.to_bits());
        prop_assert_eq!(back.mean_steps_all.to_bits(), r.mean_steps_all.to_bits());
        prop_assert_eq!(back.mean_return.to_bits(), r.mean_return.to_bits());
    }

    /// Law: with the episodes' loads (some episodes measuring only some of them, one measuring
    /// none), the eval CSV still reads back exactly, every load to the bit; a never-seated
    /// episode's NaN reads back as NaN.
    #[test]
    fn eval_csv_round_trips_with_loads(eps in proptest::collection::vec((any::<bool>(), 1u32..400, -1e3f64..1e3, 0usize..16), 2..30), loads in proptest::collection::vec(0.0..2e4f64, 7), case in 0u32..1_000_000) {
        let mut r = report(&eps);
        for (k, e) in r.episodes.iter_mut().enumerate().skip(1) {
            for (j, name) in resdock_task::EpisodeForces::NAMES.iter().enumerate() {
                if (k + j) % 4 != 0 {
                    e.measures.insert(name.to_string(), loads[j] * (k as f64 + 0.5));
                }
            }
        }
        r.episodes[0].measures.insert("mean_seated_force_n".into(), f64::NAN);
        let path = temp_file(&format!("eval-loads-{case}.csv"));
        std::fs::write(&path, eval_csv_text(&r)).unwrap();
        let back = read_eval_csv(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        prop_assert!(back.episodes[0].measures["mean_seated_force_n"].is_nan());
        prop_assert_eq!(back.episodes[0].measures.len(), 1);
        prop_assert_eq!(&back.episodes[1..], &r.episodes[1..]);
    }

    /// Law: every row of `dp/curve.csv` reads back as the epoch count and the evaluation's
    /// success rate and Wilson interval, to the bit.
    #[test]
    fn dp_curve_round_trips(epochs in proptest::collection::vec((1usize..500, proptest::collection::vec((any::<bool>(), 1u32..400, 0f64..1.0, 0usize..4), 1..20)), 1..6), case in 0u32..1_000_000) {
        let mut csv = dp_curve_header();
        let reports: Vec<(usize, EvalReport)> = epochs.iter().map(|(e, eps)| (*e, report(eps))).collect();
        for (e, r) in &reports {
            csv.push_str(&dp_curve_row(*e, r));
        }
        let path = temp_file(&format!("curve-{case}.csv"));
        std::fs::write(&path, csv).unwrap();
        let back = read_dp_curve_csv(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        prop_assert_eq!(back.len(), reports.len());
        for (p, (e, r)) in back.iter().zip(&reports) {
            prop_assert_eq!(p.env_steps, *e as f64);
            prop_assert_eq!(p.success.to_bits(), r.success_rate.to_bits());
            prop_assert_eq!(p.ci, r.success_ci95);
        }
    }
}
