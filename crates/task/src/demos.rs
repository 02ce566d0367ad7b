//! Demonstration collection with the scripted expert (paper §3.2) and open-loop replay.

use std::collections::BTreeMap;

use resdock_env::{derive_seed, EpisodeDataset};

use crate::action::ACTION_DIM;
use crate::config::DockingConfig;
use crate::docking_env::DockingEnv;
use crate::expert::{ExpertGeometry, ExpertParams, TeleopExpert};
use crate::observation::{read_poses, OBS_DIM};
use crate::{Result, TaskError};

/// What a demonstration collection did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DemoReport {
    /// Episodes tried.
    pub attempts: usize,
    /// Episodes kept (successful).
    pub successes: usize,
    /// `successes / attempts`.
    pub success_rate: f64,
    /// Mean length of the kept episodes (control steps).
    pub mean_length: f64,
    /// Shortest and longest kept episode (control steps).
    pub min_length: usize,
    /// Longest kept episode (control steps).
    pub max_length: usize,
    /// The reset seed of every kept episode, in dataset order.
    pub episode_seeds: Vec<u64>,
}

/// One expert episode: observations before each action, the actions, and whether it succeeded.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpertEpisode {
    /// `[T, 20]` observations `o_t` (before `a_t`).
    pub obs: Vec<f32>,
    /// `[T, 6]` actions `a_t`.
    pub actions: Vec<f32>,
    /// Whether the episode ended in success (terminated).
    pub success: bool,
    /// Number of steps.
    pub length: usize,
}

/// The expert geometry that matches an env (insertion axis, bore entry, action scale).
pub fn expert_geometry(env: &DockingEnv) -> ExpertGeometry {
    let c = env.config();
    ExpertGeometry {
        insertion_axis: DockingEnv::insertion_axis(),
        entry_distance_m: c.scene.insertion_depth + c.scene.chamfer,
        max_translation_m: c.control.max_translation_m,
        max_rotation_rad: c.control.max_rotation_rad,
        obs_frame: c.observation.frame,
    }
}

/// Runs one expert episode from reset seed `seed` (the expert's operator is drawn from a seed
/// derived from it).
pub fn run_expert_episode(env: &mut DockingEnv, expert: &mut TeleopExpert, seed: u64) -> Result<ExpertEpisode> {
    use resdock_env::Env;
    let (mut obs, _) = env.reset(Some(seed)).map_err(TaskError::Env)?;
    expert.reset(derive_seed(seed, 0xE));
    let mut ep = ExpertEpisode { obs: Vec::new(), actions: Vec::new(), success: false, length: 0 };
    loop {
        let a = expert.act(&obs);
        ep.obs.extend_from_slice(&obs);
        ep.actions.extend_from_slice(&a);
        let step = env.step(&a).map_err(TaskError::Env)?;
        ep.length += 1;
        obs = step.obs;
        if step.terminated || step.truncated {
            ep.success = step.terminated;
            return Ok(ep);
        }
    }
}

/// Collects `n` successful expert demonstrations (failed attempts are discarded), attempt `k`
/// using reset seed `derive_seed(seed, k)`. `progress(successes, attempts)` is called after
/// every attempt. Stops with [`TaskError::ExpertFailing`] once at least 20 attempts were made
/// and fewer than half of them succeeded.
pub fn collect_demos(
    cfg: &DockingConfig,
    params: &ExpertParams,
    n: usize,
    seed: u64,
    mut progress: impl FnMut(usize, usize),
) -> Result<(EpisodeDataset, DemoReport)> {
    let mut env = DockingEnv::new(cfg.clone())?;
    let mut expert = TeleopExpert::new(params.clone(), expert_geometry(&env));
    let (mut obs, mut actions, mut ends, mut seeds) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut lengths = Vec::new();
    let mut attempts = 0usize;
    while lengths.len() < n {
        let s = derive_seed(seed, attempts as u64);
        let ep = run_expert_episode(&mut env, &mut expert, s)?;
        attempts += 1;
        if ep.success {
            obs.extend_from_slice(&ep.obs);
            actions.extend_from_slice(&ep.actions);
            ends.push(obs.len() / OBS_DIM);
            seeds.push(s);
            lengths.push(ep.length);
        }
        progress(lengths.len(), attempts);
        if attempts >= 20 && lengths.len() * 2 < attempts {
            return Err(TaskError::ExpertFailing { attempts, successes: lengths.len() });
        }
    }
    let report = DemoReport {
        attempts,
        successes: lengths.len(),
        success_rate: lengths.len() as f64 / attempts.max(1) as f64,
        mean_length: lengths.iter().sum::<usize>() as f64 / lengths.len().max(1) as f64,
        min_length: lengths.iter().copied().min().unwrap_or(0),
        max_length: lengths.iter().copied().max().unwrap_or(0),
        episode_seeds: seeds.clone(),
    };
    let mut meta = BTreeMap::new();
    meta.insert("format".into(), "resdock-demos-v1".into());
    meta.insert("task_config".into(), cfg.to_toml_string());
    meta.insert("config_hash".into(), format!("{:016x}", fnv1a(cfg.to_toml_string().as_bytes())));
    meta.insert("expert_params".into(), toml::to_string(params).unwrap_or_default());
    meta.insert("collection_seed".into(), seed.to_string());
    meta.insert("episode_seeds".into(), seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(","));
    meta.insert("report".into(), toml::to_string(&report).unwrap_or_default());
    let ds = EpisodeDataset::new(OBS_DIM, ACTION_DIM, obs, actions, ends, meta).map_err(TaskError::Env)?;
    Ok((ds, report))
}

/// 64-bit FNV-1a: a stable hash for the config fingerprint in dataset metadata.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

/// Where an open-loop replay of a dataset episode went.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReplayReport {
    /// Steps replayed.
    pub steps: usize,
    /// Tool position difference between the replay and the recording at each step (m).
    pub position_deviation_m: Vec<f64>,
    /// First step at which the deviation exceeded the tolerance, if any.
    pub diverged_at: Option<usize>,
    /// Whether the replay ended in success.
    pub success: bool,
}

/// Replays episode `e` of a dataset open loop (its recorded actions, from its recorded reset
/// seed) and reports where the replay's tool position departs from the recording by more than
/// `tolerance_m`. With the same config the replay is exact (the physics is deterministic).
pub fn replay_episode(cfg: &DockingConfig, ds: &EpisodeDataset, e: usize, tolerance_m: f64) -> Result<ReplayReport> {
    use resdock_env::Env;
    let seeds: Vec<u64> = ds
        .metadata()
        .get("episode_seeds")
        .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect())
        .unwrap_or_default();
    let range = ds.episode_range(e).map_err(TaskError::Env)?;
    let seed = *seeds.get(e).ok_or(TaskError::MissingMetadata { key: "episode_seeds" })?;
    let mut env = DockingEnv::new(cfg.clone())?;
    let (mut obs, _) = env.reset(Some(seed)).map_err(TaskError::Env)?;
    let mut rep = ReplayReport { steps: 0, position_deviation_m: Vec::new(), diverged_at: None, success: false };
    for t in range {
        let rec = &ds.obs()[t * OBS_DIM..(t + 1) * OBS_DIM];
        let (a, b) = (read_poses(&obs, cfg.observation.frame).0, read_poses(rec, cfg.observation.frame).0);
        let d = (a.translation.vector - b.translation.vector).norm();
        if d > tolerance_m && rep.diverged_at.is_none() {
            rep.diverged_at = Some(rep.steps);
        }
        rep.position_deviation_m.push(d);
        let step = env.step(&ds.actions()[t * ACTION_DIM..(t + 1) * ACTION_DIM]).map_err(TaskError::Env)?;
        rep.steps += 1;
        obs = step.obs;
        if step.terminated || step.truncated {
            rep.success = step.terminated;
            break;
        }
    }
    Ok(rep)
}
