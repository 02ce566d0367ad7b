//! Laws of the benchmark's regimes and layout (the end-to-end run is `tests/cli.rs`'s).

use super::layout::{regime_config, BenchOptions};
use super::regimes::{select_regimes, REGIMES};
use crate::config::ExperimentConfig;
use crate::policy_kind::PolicyKind;

/// The paths (`a.b.c`) and values of every leaf of a JSON object (a config as serde sees it).
fn leaves(t: &serde_json::Value, prefix: &str, out: &mut Vec<(String, serde_json::Value)>) {
    let Some(map) = t.as_object() else { return };
    for (k, v) in map {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            serde_json::Value::Object(_) => leaves(v, &key, out),
            v => out.push((key, v.clone())),
        }
    }
}

fn as_table(cfg: &ExperimentConfig) -> serde_json::Value {
    serde_json::to_value(cfg).unwrap()
}

fn overlay_value(overlay: &str) -> serde_json::Value {
    serde_json::to_value(overlay.parse::<toml::Table>().unwrap()).unwrap()
}

/// The keys a regime's overlay sets (dotted paths).
fn overlay_keys(overlay: &str) -> Vec<String> {
    let mut v = Vec::new();
    leaves(&overlay_value(overlay), "", &mut v);
    v.into_iter().map(|(k, _)| k).collect()
}

/// Law: every regime's overlay resolves, and its config differs from the default's (under the
/// same bench options) in exactly the keys its overlay sets, each to the overlay's value.
#[test]
fn each_regime_differs_from_the_default_only_in_its_keys() {
    let opts = BenchOptions::default();
    let base = as_table(&regime_config(&REGIMES[0], &opts).unwrap());
    let mut base_leaves = Vec::new();
    leaves(&base, "", &mut base_leaves);
    for r in REGIMES {
        let cfg = regime_config(&r, &opts).unwrap();
        let mut got = Vec::new();
        leaves(&as_table(&cfg), "", &mut got);
        let keys = overlay_keys(r.overlay);
        let mut over = Vec::new();
        leaves(&overlay_value(r.overlay), "", &mut over);
        for (k, v) in &got {
            let before = base_leaves.iter().find(|(b, _)| b == k).map(|(_, v)| v);
            if keys.contains(k) {
                let want = &over.iter().find(|(o, _)| o == k).unwrap().1;
                assert_eq!(v, want, "{}: {k}", r.name);
            } else {
                assert_eq!(
                    Some(v),
                    before,
                    "{}: {k} changed without its overlay",
                    r.name
                );
            }
        }
        // A key the default lacks (dp.steps) appears only where the overlay sets it.
        for (k, _) in &got {
            assert!(
                keys.contains(k) || base_leaves.iter().any(|(b, _)| b == k),
                "{}: {k}",
                r.name
            );
        }
        assert!(
            !r.why().is_empty(),
            "{} states why it is in the benchmark",
            r.name
        );
        if r.name != "default" {
            assert!(!keys.is_empty(), "{} changes something", r.name);
        }
    }
}

/// Law: a servo regime's drives are critically damped at the natural frequency its name
/// states (k = ω², d = 2ω, ω = 2π·f), feed the payload forward, and widen the drift bound by
/// the extra full-speed lag 2·v·(1/ω − 1/ω₀) over the default's.
#[test]
fn servo_regimes_state_their_bandwidth() {
    let opts = BenchOptions::default();
    let base = regime_config(&REGIMES[0], &opts).unwrap();
    let w0 = base.task.scene.drive_stiffness[0].sqrt();
    for (name, f) in [
        ("servo-10hz", 10.0),
        ("servo-5hz", 5.0),
        ("servo-2.5hz", 2.5),
    ] {
        let r = select_regimes(&[name.to_string()]).unwrap()[0];
        let cfg = regime_config(&r, &opts).unwrap();
        let s = &cfg.task.scene;
        let w = 2.0 * std::f64::consts::PI * f;
        for j in 0..6 {
            assert!(
                (s.drive_stiffness[j].sqrt() / w - 1.0).abs() < 1e-6,
                "{name} k[{j}]"
            );
            assert!(
                (s.drive_damping[j] / (2.0 * w) - 1.0).abs() < 1e-6,
                "{name} d[{j}]"
            );
        }
        assert!(s.payload_feedforward, "{name}");
        let extra = 2.0 * cfg.task.control.max_translation_m / cfg.task.control_period_s()
            * (1.0 / w - 1.0 / w0);
        let c = &cfg.task.control;
        assert!(
            (c.max_command_drift_m - base.task.control.max_command_drift_m - extra).abs() < 1e-6
        );
        assert!(
            (c.max_command_drift_rad - base.task.control.max_command_drift_rad - extra).abs()
                < 1e-6
        );
    }
}

/// Law: the bench options of every regime: K training seeds, N held-out episodes, no
/// ablation sub-runs; with `--quick` the demos regimes keep their share of the demonstrations
/// and of the DP's steps at the quick budget's size.
#[test]
fn bench_options_and_quick_scaling() {
    let opts = BenchOptions {
        seeds: 2,
        episodes: Some(16),
        quick: true,
        ..Default::default()
    };
    let quick = regime_config(&REGIMES[0], &opts).unwrap();
    assert_eq!((quick.budget.ppo_seeds, quick.eval.episodes), (2, 16));
    assert!(!quick.demos.clean_ablation && !quick.ablations.resi_paper_log_std);
    let full = ExperimentConfig::embedded_default().unwrap();
    for (name, n) in [("demos-20", 20usize), ("demos-10", 10)] {
        let r = select_regimes(&[name.to_string()]).unwrap()[0];
        let q = regime_config(&r, &opts).unwrap();
        let want =
            ((n as f64 * quick.demos.n as f64 / full.demos.n as f64).round() as usize).max(1);
        assert_eq!(q.demos.n, want, "{name}");
        assert!(
            q.demos.n < quick.demos.n,
            "{name}: fewer demos than the quick default"
        );
        let steps = q.dp.steps.unwrap();
        assert!(steps < 9780 && steps > 0, "{name}: {steps}");
        let f = regime_config(&r, &BenchOptions::default()).unwrap();
        assert_eq!((f.demos.n, f.dp.steps), (n, Some(9780)));
    }
}

/// Unknown regimes and learners are errors that list the known ones.
#[test]
fn unknown_names_are_listed_errors() {
    let e = select_regimes(&["servo-1hz".into()])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("servo-1hz") && e.contains("servo-2.5hz") && e.contains("clearance-2mm"),
        "{e}"
    );
    let e = super::select_learners(&["expo".into()])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`expo`") && e.contains("resi, c-resi, td3, sac-chunk, dsrl"),
        "{e}"
    );
    assert_eq!(
        super::select_learners(&["td3".into(), "resi".into()]).unwrap(),
        vec![PolicyKind::Resi, PolicyKind::Td3],
        "in the benchmark's order"
    );
    assert_eq!(select_regimes(&[]).unwrap().len(), REGIMES.len());
}

/// Law: `dp.steps` trains the fewest whole epochs that take at least that many steps.
#[test]
fn dp_steps_give_whole_epochs() {
    let mut d = ExperimentConfig::embedded_default().unwrap().dp;
    assert_eq!(d.epochs_for(12_345), d.epochs);
    d.steps = Some(9780);
    let b = d.batch_size;
    for windows in [b, 163 * b, 163 * b - 1, 40 * b + 7, 3] {
        let per = windows.div_ceil(b);
        let e = d.epochs_for(windows);
        assert!(
            e * per >= 9780 && (e - 1) * per < 9780,
            "windows {windows}: {e} epochs"
        );
    }
}
