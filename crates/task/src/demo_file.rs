//! Adding one demonstration to a demonstrations file: what a recorder (`resdock teleop`) does
//! after each successful attempt. The file is rewritten whole, atomically (temp file and
//! rename), so an interrupted append leaves the previous file.

use std::collections::BTreeMap;
use std::path::Path;

use resdock_env::EpisodeDataset;

use crate::action::ACTION_DIM;
use crate::config::DockingConfig;
use crate::demos::{expert_geometry, DemoEpisode};
use crate::docking_env::DockingEnv;
use crate::observation::{observation_dim, OBS_DIM};
use crate::teleop::{DemoStatsReport, EpisodeFeatures};
use crate::{Result, TaskError};

/// What [`append_demo`] left in the file.
#[derive(Debug, Clone, PartialEq)]
pub struct AppendReport {
    /// Demonstrations in the file now.
    pub episodes: usize,
    /// The statistics over all of them, per label (`demo_stats.json`).
    pub stats: DemoStatsReport,
}

fn config_hash(cfg: &DockingConfig) -> String {
    format!(
        "{:016x}",
        resdock_env::fnv1a(cfg.to_toml_string().as_bytes())
    )
}

fn list(meta: &BTreeMap<String, String>, key: &str) -> Vec<String> {
    meta.get(key)
        .filter(|s| !s.is_empty())
        .map(|s| s.split(',').map(str::to_string).collect())
        .unwrap_or_default()
}

/// Appends `ep` (a successful episode from reset seed `seed`) to the demonstrations file at
/// `path` under `label` (`real:<operator>` for a person), counting `attempts` attempts of that
/// label for it (the failed and discarded ones before it, and itself). A missing file is
/// created; an existing one must hold demonstrations of the same task configuration (the
/// hash `collect-demos` records). The statistics are recomputed over every episode.
///
/// Errors: a failed episode, a file of another task or of another observation width, or I/O.
pub fn append_demo(
    path: &Path,
    cfg: &DockingConfig,
    ep: &DemoEpisode,
    seed: u64,
    label: &str,
    attempts: usize,
    describe: &str,
) -> Result<AppendReport> {
    if !ep.success {
        return Err(TaskError::Demo {
            reason: format!("the attempt from seed {seed} did not succeed: only successful attempts are demonstrations"),
        });
    }
    if label.contains(',') || label.is_empty() {
        return Err(TaskError::Demo {
            reason: format!("demo label `{label}` must be non-empty and hold no comma"),
        });
    }
    let hash = config_hash(cfg);
    let (mut obs, mut actions, mut ends, mut meta) = if path.exists() {
        let ds = EpisodeDataset::load(path).map_err(TaskError::Env)?;
        let theirs = ds
            .metadata()
            .get("config_hash")
            .cloned()
            .unwrap_or_default();
        if theirs != hash {
            return Err(TaskError::Demo {
                reason: format!(
                    "{} holds demonstrations of another task configuration (hash {theirs}, this run's {hash})",
                    path.display()
                ),
            });
        }
        if ds.obs_dim() != OBS_DIM || ds.action_dim() != ACTION_DIM {
            return Err(TaskError::Demo {
                reason: format!(
                    "{} has {}-D observations and {}-D actions, not {OBS_DIM} and {ACTION_DIM}",
                    path.display(),
                    ds.obs_dim(),
                    ds.action_dim()
                ),
            });
        }
        (
            ds.obs().to_vec(),
            ds.actions().to_vec(),
            ds.episode_ends().to_vec(),
            ds.metadata().clone(),
        )
    } else {
        let mut meta = BTreeMap::new();
        meta.insert("format".into(), "resdock-demos-v1".into());
        meta.insert("task_config".into(), cfg.to_toml_string());
        meta.insert("config_hash".into(), hash);
        meta.insert("operator".into(), describe.to_string());
        (Vec::new(), Vec::new(), Vec::new(), meta)
    };
    let mut seeds = list(&meta, "episode_seeds");
    let mut labels = list(&meta, "episode_labels");
    // Files written before labels existed: their episodes are the configured operator's.
    labels.resize(ends.len(), "model".into());
    let old: Option<DemoStatsReport> = meta
        .get("report")
        .and_then(|r| serde_json::from_str(r).ok());
    let mut tried: BTreeMap<String, usize> = old
        .map(|r| r.tiers.into_iter().map(|(l, s)| (l, s.attempts)).collect())
        .unwrap_or_default();
    *tried.entry(label.to_string()).or_default() += attempts.max(1);

    // The dataset keeps the paper's 20-D observation (as `collect_demos` does).
    let dim = observation_dim(&cfg.observation);
    obs.extend(ep.obs.chunks_exact(dim).flat_map(|r| &r[..OBS_DIM]));
    actions.extend_from_slice(&ep.actions);
    ends.push(obs.len() / OBS_DIM);
    seeds.push(seed.to_string());
    labels.push(label.to_string());

    let probe = DockingEnv::new(cfg.clone())?;
    let geom = expert_geometry(&probe);
    let mut kept = Vec::with_capacity(ends.len());
    let mut start = 0;
    for (e, &end) in ends.iter().enumerate() {
        let f = EpisodeFeatures::of(
            &obs[start * OBS_DIM..end * OBS_DIM],
            &actions[start * ACTION_DIM..end * ACTION_DIM],
            &geom,
        );
        kept.push((labels[e].clone(), f));
        start = end;
    }
    for (l, _) in &kept {
        tried.entry(l.clone()).or_insert(0);
    }
    let stats = DemoStatsReport::of(&kept, &tried);
    meta.insert("episode_seeds".into(), seeds.join(","));
    meta.insert("episode_labels".into(), labels.join(","));
    meta.insert(
        "report".into(),
        serde_json::to_string(&stats).map_err(|e| TaskError::Demo {
            reason: format!("statistics to JSON: {e}"),
        })?,
    );
    let episodes = ends.len();
    let ds = EpisodeDataset::new(OBS_DIM, ACTION_DIM, obs, actions, ends, meta)
        .map_err(TaskError::Env)?;
    ds.save(path).map_err(TaskError::Env)?;
    Ok(AppendReport { episodes, stats })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::demos::collect_demos;
    use crate::teleop::Operator;
    use crate::{run_operator_episode, ExpertParams, TeleopExpert};

    /// Law: appending the scripted expert's successful episode to a collected file keeps every
    /// earlier episode bit for bit, adds the new one with its seed and label, and the file
    /// round-trips through the dataset reader; a file of another task and a failed episode are
    /// refused and leave the file as it was.
    #[test]
    fn an_appended_demo_round_trips_and_keeps_the_others() {
        let dir = std::env::temp_dir().join(format!("resdock-append-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("demos.safetensors");
        let cfg = DockingConfig::default();
        let env = DockingEnv::new(cfg.clone()).unwrap();
        let mut op = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
        let (ds0, _) = collect_demos(&cfg, &mut op, 1, 5, |_, _| {}).unwrap();
        ds0.save(&path).unwrap();

        let mut env = DockingEnv::new(cfg.clone()).unwrap();
        let ep = run_operator_episode(&mut env, &mut op, 777).unwrap();
        assert!(ep.success);
        let rep = append_demo(&path, &cfg, &ep, 777, "real:tester", 2, &op.describe()).unwrap();
        assert_eq!(rep.episodes, 2);
        let ds = EpisodeDataset::load(&path).unwrap();
        assert_eq!(ds.num_episodes(), 2);
        assert_eq!(ds.episode(0).unwrap(), ds0.episode(0).unwrap());
        assert_eq!(ds.episode(1).unwrap(), (&ep.obs[..], &ep.actions[..]));
        let seeds = &ds.metadata()["episode_seeds"];
        assert!(seeds.ends_with(",777"), "{seeds}");
        assert!(ds.metadata()["episode_labels"].ends_with(",real:tester"));
        let real = &rep.stats.tiers["real:tester"];
        assert_eq!((real.num_demos, real.attempts), (1, 2));
        assert_eq!(rep.stats.tiers["scripted"].num_demos, 1);
        assert_eq!(rep.stats.overall.num_demos, 2);

        let before = std::fs::read(&path).unwrap();
        let mut other = cfg.clone();
        other.episode.time_limit += 1;
        let e = append_demo(&path, &other, &ep, 778, "real:tester", 1, "").unwrap_err();
        assert!(e.to_string().contains("another task configuration"), "{e}");
        let mut failed = ep.clone();
        failed.success = false;
        assert!(append_demo(&path, &cfg, &failed, 779, "real:tester", 1, "").is_err());
        assert!(append_demo(&path, &cfg, &ep, 779, "real,x", 1, "").is_err());
        assert_eq!(std::fs::read(&path).unwrap(), before);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
