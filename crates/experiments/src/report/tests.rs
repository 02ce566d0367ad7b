//! Tests of the report's tables, figures and cost page.

use plotters::prelude::*;
use resdock_task::FailureClass;

use super::cost::cost_markdown;
use super::plots::register_font;
use super::spread::aggregate_seeds;
use super::write_report;
use crate::progress::Reporter;
use crate::rundir::RunDir;
use crate::runfiles::curve::CurvePoint;
use crate::runfiles::eval::read_eval_csv;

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
        md.contains("| peak RSS (MiB) | host GFLOP/s |\n|---|---:|---:|---:|---:|---|---:|---:|\n"),
        "{md}"
    );
    assert!(
        md.contains("| train-dp | 100.0 | 190.0 | 1.90 | 10 | optimisation steps | 50.0 | 187.5 |"),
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
    std::fs::write(
        run.eval_csv("resi"),
        "seed,success,steps,return,failure\n1,1,90,1,\n2,1,95,1,\n3,0,300,0,not_held\n4,1,99,1,\n",
    )
    .unwrap();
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
    assert!(
        failures.contains(
            "| DP (IL-only) | 4 (80.0 %) | 0 | 1 (20.0 %) | 2 (40.0 %) | 0 | 0 | 0 | 1 (20.0 %) |"
        ),
        "{failures}"
    );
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

/// Law: the page links the benchmark's summary and each regime's Fig. 4 exactly when the run
/// holds a benchmark summary, with paths that resolve from `report/`.
#[test]
fn the_page_links_the_benchmark_when_the_run_has_one() {
    let root = std::env::temp_dir().join(format!("resdock_bench_links_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(root.join("bench")).unwrap();
    std::fs::write(root.join("bench/fig4_servo-5hz.svg"), "<svg/>").unwrap();
    // A figure without a summary is not a benchmark (an interrupted first regime).
    assert!(super::bench_links(&root).unwrap().is_empty());
    std::fs::write(root.join("bench/summary.md"), "# bench\n").unwrap();
    std::fs::write(root.join("bench/fig4_default.svg"), "<svg/>").unwrap();
    std::fs::write(root.join("bench/fig4_default.png"), "png").unwrap();
    let links = super::bench_links(&root).unwrap();
    let hrefs: Vec<&str> = links.iter().map(|(_, h)| h.as_str()).collect();
    assert_eq!(
        hrefs,
        [
            "../bench/summary.md",
            "../bench/summary.csv",
            "../bench/fig4_default.svg",
            "../bench/fig4_servo-5hz.svg"
        ]
    );
    let report = root.join("report");
    std::fs::create_dir_all(&report).unwrap();
    for (_, h) in &links[2..] {
        assert!(report.join(h).exists(), "{h}");
    }
    let page = super::page::index_html(&super::page::PageParts {
        table_md: "",
        cost_md: None,
        figures: Vec::new(),
        gallery: Err("none".into()),
        bench: links,
    });
    assert!(page.contains("<a href=\"../bench/fig4_servo-5hz.svg\">Fig. 4, regime servo-5hz</a>"));
    std::fs::remove_dir_all(&root).unwrap();
}
