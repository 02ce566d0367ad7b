//! Demonstration collection with any [`Operator`] (paper §3.2) and open-loop replay.

use std::collections::BTreeMap;

use resdock_env::{derive_seed, EpisodeDataset};

use crate::action::ACTION_DIM;
use crate::config::DockingConfig;
use crate::docking_env::DockingEnv;
use crate::expert::{ExpertGeometry, ExpertParams, TeleopExpert};
use crate::observation::{read_poses, OBS_DIM};
use crate::teleop::{DemoStatsReport, EpisodeFeatures, HumanConfig, HumanOperator, Operator};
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
    /// The operator label (skill tier, or `scripted`) of every kept episode, in dataset order.
    #[serde(default)]
    pub episode_labels: Vec<String>,
    /// The demonstrations' statistics, overall and per label (`demo_stats.json`).
    pub stats: DemoStatsReport,
}

/// One demonstration episode: observations before each action, the commanded actions (the
/// labels), and whether it succeeded.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoEpisode {
    /// `[T, 20]` observations `o_t` (before `a_t`).
    pub obs: Vec<f32>,
    /// `[T, 6]` actions `a_t`: exactly what was sent to the env.
    pub actions: Vec<f32>,
    /// Whether the episode ended in success (terminated).
    pub success: bool,
    /// Number of steps.
    pub length: usize,
    /// The operator's label for this episode.
    pub label: &'static str,
}

/// The operator geometry that matches an env (insertion axis, bore entry, action scale,
/// clearance, pin offset, control period).
pub fn expert_geometry(env: &DockingEnv) -> ExpertGeometry {
    let c = env.config();
    ExpertGeometry {
        insertion_axis: DockingEnv::insertion_axis(),
        entry_distance_m: c.scene.insertion_depth + c.scene.chamfer,
        max_translation_m: c.control.max_translation_m,
        max_rotation_rad: c.control.max_rotation_rad,
        obs_frame: c.observation.frame,
        clearance_m: c.scene.clearance,
        pin_offset_m: c.scene.pin_offset,
        control_dt_s: c.control_period_s(),
    }
}

/// Which demonstrator collects the demonstrations (`[demos] operator` of the experiment).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OperatorKind {
    /// The SpaceMouse operator model ([`HumanOperator`]). Default.
    #[default]
    Human,
    /// The scripted expert ([`TeleopExpert`]): the "clean demos" ablation.
    Scripted,
}

impl OperatorKind {
    /// The config spelling.
    pub fn name(self) -> &'static str {
        match self {
            Self::Human => "human",
            Self::Scripted => "scripted",
        }
    }
}

/// The demonstrator of `kind` for an env's geometry (`human` configures the human model; the
/// scripted expert uses its defaults).
pub fn make_operator(
    kind: OperatorKind,
    human: &HumanConfig,
    env: &DockingEnv,
) -> Result<Box<dyn Operator>> {
    Ok(match kind {
        OperatorKind::Human => Box::new(HumanOperator::new(human.clone(), expert_geometry(env))?),
        OperatorKind::Scripted => Box::new(TeleopExpert::new(
            ExpertParams::default(),
            expert_geometry(env),
        )),
    })
}

/// Runs one demonstration episode from reset seed `seed`; the operator of the episode is drawn
/// from `derive_seed(seed, 0xE)`.
pub fn run_operator_episode(
    env: &mut DockingEnv,
    op: &mut dyn Operator,
    seed: u64,
) -> Result<DemoEpisode> {
    use resdock_env::Env;
    let (mut obs, _) = env.reset(Some(seed)).map_err(TaskError::Env)?;
    op.reset(derive_seed(seed, 0xE));
    let mut ep = DemoEpisode {
        obs: Vec::new(),
        actions: Vec::new(),
        success: false,
        length: 0,
        label: op.label(),
    };
    loop {
        let a = op.try_act(&obs)?;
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

/// Collects `n` successful demonstrations with `op` (failed attempts are discarded, as the
/// paper's "80 successful trajectories"), attempt `k` using reset seed `derive_seed(seed, k)`.
/// `progress(successes, attempts)` is called after every attempt. Stops with
/// [`TaskError::ExpertFailing`] once at least 20 attempts were made and fewer than one in five
/// succeeded.
pub fn collect_demos(
    cfg: &DockingConfig,
    op: &mut dyn Operator,
    n: usize,
    seed: u64,
    mut progress: impl FnMut(usize, usize),
) -> Result<(EpisodeDataset, DemoReport)> {
    let mut env = DockingEnv::new(cfg.clone())?;
    let geom = expert_geometry(&env);
    let (mut obs, mut actions, mut ends, mut seeds) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut kept: Vec<(String, EpisodeFeatures)> = Vec::new();
    let mut tried: BTreeMap<String, usize> = BTreeMap::new();
    let mut attempts = 0usize;
    while kept.len() < n {
        let s = derive_seed(seed, attempts as u64);
        let ep = run_operator_episode(&mut env, op, s)?;
        attempts += 1;
        *tried.entry(ep.label.to_string()).or_default() += 1;
        if ep.success {
            // The demonstrations keep the paper's 20-D observation: with the wrist wrench on
            // (`[observation] wrench`), its 6 entries are dropped, so the DP learns from what
            // the paper's demonstrations held and only the residual may see the wrench.
            let dim = crate::observation::observation_dim(&cfg.observation);
            let ep_obs: Vec<f32> = ep
                .obs
                .chunks_exact(dim)
                .flat_map(|row| &row[..OBS_DIM])
                .copied()
                .collect();
            kept.push((
                ep.label.to_string(),
                EpisodeFeatures::of(&ep_obs, &ep.actions, &geom),
            ));
            obs.extend_from_slice(&ep_obs);
            actions.extend_from_slice(&ep.actions);
            ends.push(obs.len() / OBS_DIM);
            seeds.push(s);
        }
        progress(kept.len(), attempts);
        if attempts >= 20 && kept.len() * 5 < attempts {
            return Err(TaskError::ExpertFailing {
                attempts,
                successes: kept.len(),
            });
        }
    }
    let stats = DemoStatsReport::of(&kept, &tried);
    let o = &stats.overall;
    let report = DemoReport {
        attempts,
        successes: kept.len(),
        success_rate: o.attempt_success_rate,
        mean_length: o.mean_length,
        min_length: o.min_length,
        max_length: o.max_length,
        episode_seeds: seeds.clone(),
        episode_labels: kept.iter().map(|(l, _)| l.clone()).collect(),
        stats,
    };
    let mut meta = BTreeMap::new();
    meta.insert("format".into(), "resdock-demos-v1".into());
    meta.insert("task_config".into(), cfg.to_toml_string());
    meta.insert(
        "config_hash".into(),
        format!(
            "{:016x}",
            resdock_env::fnv1a(cfg.to_toml_string().as_bytes())
        ),
    );
    meta.insert("operator".into(), op.describe());
    meta.insert("collection_seed".into(), seed.to_string());
    meta.insert(
        "episode_seeds".into(),
        seeds
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(","),
    );
    meta.insert("episode_labels".into(), report.episode_labels.join(","));
    meta.insert(
        "report".into(),
        serde_json::to_string(&report.stats).unwrap_or_default(),
    );
    let ds = EpisodeDataset::new(OBS_DIM, ACTION_DIM, obs, actions, ends, meta)
        .map_err(TaskError::Env)?;
    Ok((ds, report))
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
pub fn replay_episode(
    cfg: &DockingConfig,
    ds: &EpisodeDataset,
    e: usize,
    tolerance_m: f64,
) -> Result<ReplayReport> {
    use resdock_env::Env;
    let seeds: Vec<u64> = ds
        .metadata()
        .get("episode_seeds")
        .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect())
        .unwrap_or_default();
    let range = ds.episode_range(e).map_err(TaskError::Env)?;
    let seed = *seeds.get(e).ok_or(TaskError::MissingMetadata {
        key: "episode_seeds",
    })?;
    let mut env = DockingEnv::new(cfg.clone())?;
    let (mut obs, _) = env.reset(Some(seed)).map_err(TaskError::Env)?;
    let mut rep = ReplayReport {
        steps: 0,
        position_deviation_m: Vec::new(),
        diverged_at: None,
        success: false,
    };
    for t in range {
        let rec = &ds.obs()[t * OBS_DIM..(t + 1) * OBS_DIM];
        let (a, b) = (
            read_poses(&obs, cfg.observation.frame).0,
            read_poses(rec, cfg.observation.frame).0,
        );
        let d = (a.translation.vector - b.translation.vector).norm();
        if d > tolerance_m && rep.diverged_at.is_none() {
            rep.diverged_at = Some(rep.steps);
        }
        rep.position_deviation_m.push(d);
        let step = env
            .step(&ds.actions()[t * ACTION_DIM..(t + 1) * ACTION_DIM])
            .map_err(TaskError::Env)?;
        rep.steps += 1;
        obs = step.obs;
        if step.terminated || step.truncated {
            rep.success = step.terminated;
            break;
        }
    }
    Ok(rep)
}
