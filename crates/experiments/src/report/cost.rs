//! `report/cost.md`: where a run's time went, stage by stage and, inside a PPO stage, phase by
//! phase.

use crate::config::PpoStage;
use crate::error::Result;
use crate::rundir::RunDir;
use crate::runfiles::csv::{has_column, num, read_csv};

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
