//! The report's gallery: for every evaluated method one successful episode and one failed
//! episode of each failure class (the first of each in the Table 1 evaluation). A learned
//! policy's episodes are the ones its Table 1 evaluation recorded as it ran
//! (`eval/<policy>.gallery.json`, [`super::in_eval`]), so each ends as its row says; the
//! demonstrator's, and those of a run evaluated before the evaluation recorded them, are
//! re-simulated on one env.

use resdock_ppo::EvalReport;

use super::html::write_replay;
use super::in_eval::read_gallery_file;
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
    /// Whether the replay is the evaluation's own episode (recorded as the Table 1 evaluation
    /// ran it) rather than a re-simulation of its seed on one env.
    pub recorded: bool,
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
        let recorded =
            read_gallery_file(&run.eval_dir().join(format!("{}.gallery.json", p.name())))
                .map(|f| f.map(|f| f.episodes).unwrap_or_default());
        for (seed, evaluated) in gallery_picks(report) {
            let file = format!("replays/{}_{seed}.html", p.name());
            let (episode, from_eval) = match &recorded {
                Err(e) => (Err(e.to_string()), false),
                Ok(eps) => match eps.iter().find(|e| e.seed == seed) {
                    Some(ep) => (Ok(ep.clone()), true),
                    None => (
                        record_policy_episode(&cfg, run, *p, seed, None).map_err(|e| e.to_string()),
                        false,
                    ),
                },
            };
            let replayed = match episode {
                Ok(ep) => {
                    let how = if from_eval {
                        "the evaluation's episode"
                    } else {
                        "re-simulated"
                    };
                    let title = format!(
                        "resdock replay — {} (Table 1: {evaluated}; {how})",
                        ep.label
                    );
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
                Err(e) => Err(e),
            };
            out.push(GalleryEntry {
                policy: *p,
                seed,
                evaluated,
                replayed,
                recorded: from_eval,
                file,
            });
        }
    }
    Ok(out)
}
