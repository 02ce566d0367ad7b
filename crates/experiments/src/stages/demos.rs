//! Stage 0, `collect-demos`: the demonstrations by the configured operator, checked against
//! the held-out seed blocks.

use resdock_env::derive_seed;
use resdock_task::{DemoReport, DockingEnv};
use serde::{Deserialize, Serialize};

use crate::config::{seed_index, ExperimentConfig};
use crate::error::{io_err, write_json, ExperimentError, Result};
use crate::progress::Reporter;
use crate::rundir::{RunDir, StageClock, StageTime};

/// What `collect-demos` did.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DemoSummary {
    /// The task layer's report.
    pub report: DemoReport,
    /// Control steps kept.
    pub steps: usize,
    /// Wall and CPU seconds (`seconds`, `cpu_seconds` in the JSON).
    #[serde(flatten)]
    pub time: StageTime,
}

/// Stage 0: collects `demos.n` successful demonstrations by the configured operator
/// (`demos.operator`) into `demos/demos.safetensors`, their statistics into
/// `demos/demo_stats.json`, and the report into `demos/report.json`, written last: its presence
/// means a complete collection.
///
/// Every attempt's reset seed is checked against the held-out evaluation blocks.
pub fn collect_demos(cfg: &ExperimentConfig, run: &RunDir, rep: &Reporter) -> Result<DemoSummary> {
    let clock = StageClock::start();
    let seed = cfg.stage_seed(seed_index::DEMOS);
    let pb = rep.bar(cfg.demos.n as u64, "collect-demos");
    let probe = DockingEnv::new(cfg.task.clone())?;
    let mut op = resdock_task::make_operator(cfg.demos.operator, &cfg.demos.human, &probe)?;
    let demo_dir = run.root().join("demos");
    let kill_key = demo_dir.display().to_string();
    let (ds, report) =
        resdock_task::collect_demos(&cfg.task, op.as_mut(), cfg.demos.n, seed, |s, a| {
            pb.set_position(s as u64);
            pb.set_message(format!("{a} attempts"));
            resdock_env::kill_point("collect-demos", &format!("{kill_key}/attempt_{a}"));
        })?;
    pb.finish_and_clear();
    check_disjoint(
        cfg,
        (0..report.attempts as u64).map(|k| derive_seed(seed, k)),
        "demonstration",
    )?;
    std::fs::create_dir_all(&demo_dir).map_err(io_err(&demo_dir))?;
    ds.save(&run.demos())?;
    let t = clock.read();
    let summary = DemoSummary {
        steps: ds.num_steps(),
        report,
        time: t,
    };
    write_json(&run.demo_stats(), &summary.report.stats)?;
    run.record_timing(
        "collect-demos",
        &t,
        summary.steps as f64,
        "kept control steps",
    )?;
    // Last: the report marks the collection complete (a resumed `reproduce` collects again
    // without it; the collection is deterministic).
    write_json(&run.demo_report(), &summary)?;
    rep.summary(&format!(
        "collect-demos: {} demos by the {} operator ({} attempts, {:.0} % attempt success), mean {:.1} steps, {:.1} s → {}",
        summary.report.successes,
        cfg.demos.operator.name(),
        summary.report.attempts,
        100.0 * summary.report.success_rate,
        summary.report.mean_length,
        summary.time.seconds,
        run.demos().display()
    ));
    for (label, st) in std::iter::once(("overall", &summary.report.stats.overall)).chain(
        summary
            .report
            .stats
            .tiers
            .iter()
            .map(|(k, v)| (k.as_str(), v)),
    ) {
        rep.summary(&format!("  {label:>8}: {}", demo_stats_line(st)));
    }
    Ok(summary)
}

/// One line of demonstration statistics.
pub fn demo_stats_line(s: &resdock_task::teleop::DemoStats) -> String {
    format!(
        "{} demos / {} attempts ({:.0} %), length {:.1} [{}, {}], idle {:.1} %, {:.1} submovements, final phase {:.1} %, simultaneity {:.1} %",
        s.num_demos,
        s.attempts,
        100.0 * s.attempt_success_rate,
        s.mean_length,
        s.min_length,
        s.max_length,
        100.0 * s.idle_fraction,
        s.submovements_per_demo,
        100.0 * s.final_phase_fraction,
        100.0 * s.simultaneity
    )
}

/// Errors if a training seed falls in a held-out block.
pub fn check_disjoint(
    cfg: &ExperimentConfig,
    seeds: impl IntoIterator<Item = u64>,
    stage: &'static str,
) -> Result<()> {
    let e = &cfg.eval;
    for s in seeds {
        let in_block = |base: u64, n: usize| s >= base && s < base + n as u64;
        if in_block(e.seed_base, e.episodes) || in_block(e.curve_seed_base, e.curve_episodes) {
            return Err(ExperimentError::SeedOverlap { seed: s, stage });
        }
    }
    Ok(())
}
