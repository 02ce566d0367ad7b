//! The report's gallery: for every evaluated method one successful episode and one failed
//! episode of each failure class (the first of each in the Table 1 evaluation), replayed.

use resdock_ppo::EvalReport;

use super::html::write_replay;
use super::record::record_policy_episode;
use super::scene::ReplayScene;
use crate::error::Result;
use crate::policy_kind::PolicyKind;
use crate::rundir::RunDir;

/// One gallery entry.
#[derive(Debug, Clone, PartialEq)]
pub struct GalleryEntry {
    /// The method.
    pub policy: PolicyKind,
    /// The evaluation seed.
    pub seed: u64,
    /// What the Table 1 evaluation recorded for this seed: `success` or the failure class.
    pub evaluated: String,
    /// What the replay shows (`success` / the failure class), or why there is no replay.
    pub replayed: std::result::Result<String, String>,
    /// The page, relative to the report directory (`replays/<policy>_<seed>.html`).
    pub file: String,
}

/// The episodes a gallery shows for one method: the first success, then the first failure of
/// each class, in evaluation order.
pub fn gallery_picks(report: &EvalReport) -> Vec<(u64, String)> {
    let mut out: Vec<(u64, String)> = Vec::new();
    for e in &report.episodes {
        let what = if e.success {
            "success".to_string()
        } else {
            e.label.clone().unwrap_or_else(|| "failed".into())
        };
        if !out.iter().any(|(_, w)| *w == what) {
            out.push((e.seed, what));
        }
    }
    out
}

/// Replays the picks of every method into `<report>/replays/`. A pick that cannot be replayed
/// (a policy whose checkpoint is gone) keeps its reason in the entry, shown on the page.
pub fn write_gallery(run: &RunDir, rows: &[(PolicyKind, EvalReport)]) -> Result<Vec<GalleryEntry>> {
    let cfg = run.load_config()?;
    let scene = ReplayScene::kr210(&cfg.task.scene)?;
    let dir = run.report_dir().join("replays");
    let hz = 1.0 / cfg.task.control_period_s();
    let mut out = Vec::new();
    for (p, report) in rows {
        for (seed, evaluated) in gallery_picks(report) {
            let file = format!("replays/{}_{seed}.html", p.name());
            let replayed = match record_policy_episode(&cfg, run, *p, seed, None) {
                Ok(ep) => {
                    let title = format!("resdock replay — {} (Table 1: {evaluated})", ep.label);
                    write_replay(
                        &dir.join(format!("{}_{seed}.html", p.name())),
                        &title,
                        &scene,
                        std::slice::from_ref(&ep),
                        hz,
                    )?;
                    Ok(if ep.success {
                        "success".to_string()
                    } else {
                        ep.failure.unwrap_or_else(|| "failed".into())
                    })
                }
                Err(e) => Err(e.to_string()),
            };
            out.push(GalleryEntry {
                policy: *p,
                seed,
                evaluated,
                replayed,
                file,
            });
        }
    }
    Ok(out)
}
