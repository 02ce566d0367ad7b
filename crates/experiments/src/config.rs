//! The experiment configuration: one TOML file embedded as the default
//! (`assets/experiments/default.toml`), the `--quick` overlay (`assets/experiments/quick.toml`)
//! and a user file laid over them key by key. Unknown keys are errors that name the key.
//!
//! Two forms: the *input* form (what a user writes: `[task]` holds overrides of the task
//! config, the PPO sections hold only the fields that differ from their defaults) and the
//! *resolved* form ([`ExperimentConfig`], written to every run directory as `config.toml`,
//! with the full task and PPO configs and the pipeline-set fields filled in).

use std::path::Path;

use resdock_env::derive_seed;
use resdock_ppo::{PpoConfig, ResidualMode};
use resdock_task::teleop::HumanConfig;
use resdock_task::{merge_toml, one_line, DockingConfig, OperatorKind};
use serde::{Deserialize, Serialize};

use crate::error::{ExperimentError, Result};

/// The embedded default configuration.
pub const DEFAULT_TOML: &str = include_str!("../../../assets/experiments/default.toml");
/// The embedded `--quick` overlay.
pub const QUICK_TOML: &str = include_str!("../../../assets/experiments/quick.toml");

/// Stage indices of the seed scheme (`derive_seed(seed, index)`).
pub mod seed_index {
    /// Demonstration collection.
    pub const DEMOS: u64 = 1;
    /// Diffusion-policy training.
    pub const DP: u64 = 2;
    /// Per-step residual PPO.
    pub const RESIDUAL: u64 = 3;
    /// Chunk-level residual PPO.
    pub const CHUNK: u64 = 4;
    /// PPO from scratch.
    pub const SCRATCH: u64 = 5;
    /// DDIM noise of the DP at rollout time: `DP_NOISE + stage index`.
    pub const DP_NOISE: u64 = 20;
    /// Final evaluation (stage index of the DP noise during `eval`).
    pub const EVAL: u64 = 6;
    /// The TD3 residual (resdock-offpolicy).
    pub const TD3: u64 = 7;
    /// The chunk-level SAC residual (resdock-offpolicy).
    pub const SAC_CHUNK: u64 = 8;
    /// DSRL, SAC in the DP's noise space (resdock-offpolicy).
    pub const DSRL: u64 = 9;
    /// The start poses of `resdock teleop`'s attempts (a person's demonstrations).
    pub const TELEOP: u64 = 10;
}

/// Fields of the PPO sections that the pipeline sets (and where the user sets them instead).
const PIPELINE_KEYS: &[(&str, &str)] = &[
    ("seed", "derived from the top-level `seed`"),
    ("mode", "fixed by the section"),
    ("exec_horizon", "set it in [dp] exec_horizon"),
    ("total_env_steps", "set it in [budget]"),
    ("eval_every", "set it in [budget] eval_every"),
    (
        "eval_seeds",
        "set by [eval] curve_seed_base / curve_episodes",
    ),
];

/// `[demos]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemosConfig {
    /// Successful demonstrations to collect.
    pub n: usize,
    /// Who demonstrates: `"human"` (the SpaceMouse operator model, the default) or
    /// `"scripted"` (the clean scripted expert).
    #[serde(default)]
    pub operator: OperatorKind,
    /// `reproduce` also trains and evaluates a DP on scripted ("clean") demonstrations, in
    /// `clean/`, for Table 1's "DP on clean demos" row (only when `operator` is not already
    /// `scripted`).
    #[serde(default = "yes")]
    pub clean_ablation: bool,
    /// The human operator model (`[demos.human]`, its terms in `[demos.human.terms]`).
    #[serde(default)]
    pub human: HumanConfig,
}

fn yes() -> bool {
    true
}

/// `[dp]`: the diffusion policy's shapes, network and optimisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DpConfig {
    /// `T_o`.
    pub obs_horizon: usize,
    /// `T_a`.
    pub action_horizon: usize,
    /// `T_exec` (also used by the PPO stages).
    pub exec_horizon: usize,
    /// U-Net widths per level.
    pub down_dims: Vec<usize>,
    /// Convolution kernel size.
    pub kernel_size: usize,
    /// GroupNorm groups.
    pub n_groups: usize,
    /// Diffusion-step embedding size.
    pub step_embed_dim: usize,
    /// Diffusion steps in training.
    pub num_train_timesteps: usize,
    /// DDIM steps at inference.
    pub ddim_steps: usize,
    /// Passes over the demonstrations.
    pub epochs: usize,
    /// Optimisation steps to train for instead of `epochs` passes: the DP then trains
    /// ⌈steps / batches per epoch⌉ epochs, at least `steps` steps and less than one epoch more
    /// (the benchmark's data-scarcity regimes train on fewer demos for the default's 9,780
    /// steps, so they measure data, not optimisation). Absent: `epochs` as given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<usize>,
    /// Batch size.
    pub batch_size: usize,
    /// Peak learning rate.
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Warm-up steps.
    pub warmup_steps: usize,
    /// Gradient-norm clip.
    pub grad_clip_norm: f64,
    /// EMA warm-up power.
    pub ema_power: f64,
    /// EMA maximum decay.
    pub ema_max_decay: f64,
    /// Keep a snapshot every this many epochs (`dp/snapshots/epoch_XXXX.safetensors`; the
    /// final epoch always), each evaluated by `dp-curve`: the DP's success against training
    /// epochs, from which the epoch budget is chosen. 0: the final checkpoint only.
    pub snapshot_every: usize,
}

impl DpConfig {
    /// The diffusion crate's policy config (20-D observation, 6-D action).
    pub fn policy_config(
        &self,
        obs_dim: usize,
        action_dim: usize,
    ) -> resdock_diffusion::PolicyConfig {
        let unet = resdock_diffusion::UnetConfig {
            down_dims: self.down_dims.clone(),
            kernel_size: self.kernel_size,
            n_groups: self.n_groups,
            diffusion_step_embed_dim: self.step_embed_dim,
            ..Default::default()
        };
        let schedule = resdock_diffusion::ScheduleConfig {
            num_train_timesteps: self.num_train_timesteps,
            ..Default::default()
        };
        resdock_diffusion::PolicyConfig::new(
            self.obs_horizon,
            self.action_horizon,
            obs_dim,
            action_dim,
            unet,
            schedule,
        )
    }

    /// The chunk contract of this DP on the docking task (its 20-D observation, 6-D action):
    /// what a loaded checkpoint must match.
    pub fn chunk_spec(&self) -> resdock_env::ChunkSpec {
        self.policy_config(
            resdock_task::observation::OBS_DIM,
            resdock_task::action::ACTION_DIM,
        )
        .chunk_spec()
    }

    /// The diffusion crate's train config with `seed`.
    pub fn train_config(&self, seed: u64) -> resdock_diffusion::TrainConfig {
        resdock_diffusion::TrainConfig {
            seed,
            epochs: self.epochs,
            batch_size: self.batch_size,
            lr: self.lr,
            weight_decay: self.weight_decay,
            warmup_steps: self.warmup_steps,
            grad_clip_norm: self.grad_clip_norm,
            ema_power: self.ema_power,
            ema_max_decay: self.ema_max_decay,
            checkpoint_every: self.snapshot_every,
        }
    }

    /// The epochs to train on `windows` training samples: `epochs`, or with [`Self::steps`]
    /// the fewest whole epochs of ⌈windows / batch_size⌉ batches that take `steps` steps.
    pub fn epochs_for(&self, windows: usize) -> usize {
        match self.steps {
            Some(s) => s.div_ceil(windows.div_ceil(self.batch_size).max(1)).max(1),
            None => self.epochs,
        }
    }

    /// The inference sampler.
    pub fn sampler(&self) -> resdock_diffusion::Sampler {
        resdock_diffusion::Sampler::Ddim {
            steps: self.ddim_steps,
        }
    }
}

/// `[eval]`: the held-out seed blocks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// Table 1 episodes per method, 1 to [`EvalConfig::MAX_EPISODES`].
    pub episodes: usize,
    /// First Table 1 seed.
    pub seed_base: u64,
    /// Episodes per Fig. 4 point, 1 to [`EvalConfig::MAX_EPISODES`].
    pub curve_episodes: usize,
    /// First Fig. 4 seed.
    pub curve_seed_base: u64,
}

impl EvalConfig {
    /// The most episodes of either seed block (10^6; Table 1 uses 1000): the blocks' seed lists
    /// are built in memory (the Fig. 4 one while the config is resolved).
    pub const MAX_EPISODES: usize = 1_000_000;

    /// Both blocks hold 1 to [`Self::MAX_EPISODES`] seeds that fit in `u64`, and they do not
    /// overlap.
    fn check(&self) -> Result<()> {
        for (key, n, base) in [
            ("eval.episodes", self.episodes, self.seed_base),
            (
                "eval.curve_episodes",
                self.curve_episodes,
                self.curve_seed_base,
            ),
        ] {
            if !(1..=Self::MAX_EPISODES).contains(&n) {
                return Err(ExperimentError::ConfigRange {
                    key: key.into(),
                    reason: format!("must be in [1, {}], got {n}", Self::MAX_EPISODES),
                });
            }
            if base.checked_add(n as u64).is_none() {
                return Err(ExperimentError::ConfigRange {
                    key: key.into(),
                    reason: format!("{n} seeds from {base} pass 2^64"),
                });
            }
        }
        let (a, b) = (self, self.episodes as u64);
        let overlap = a.seed_base < a.curve_seed_base + a.curve_episodes as u64
            && a.curve_seed_base < a.seed_base + b;
        if overlap {
            return Err(ExperimentError::ConfigRange {
                key: "eval.seed_base".into(),
                reason: "the Table 1 and Fig. 4 seed blocks overlap".into(),
            });
        }
        Ok(())
    }

    /// The Table 1 seeds.
    pub fn seeds(&self) -> Vec<u64> {
        (0..self.episodes as u64)
            .map(|k| self.seed_base + k)
            .collect()
    }

    /// The Fig. 4 seeds.
    pub fn curve_seeds(&self) -> Vec<u64> {
        (0..self.curve_episodes as u64)
            .map(|k| self.curve_seed_base + k)
            .collect()
    }
}

/// `[budget]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BudgetConfig {
    /// Parallel envs.
    pub num_envs: usize,
    /// Threads stepping them (0: one per core).
    pub threads: usize,
    /// Per-step residual budget (env steps).
    pub residual_env_steps: u64,
    /// Chunk-level residual budget.
    pub chunk_env_steps: u64,
    /// PPO-from-scratch budget.
    pub scratch_env_steps: u64,
    /// Evaluation period during training (env steps).
    pub eval_every: u64,
    /// Training seeds per PPO stage (Fig. 4 draws the mean and the min–max spread over them;
    /// Table 1 evaluates the first). Seed slot `j ≥ 1` trains in `<stage>/seed_<j>/`.
    #[serde(default = "one")]
    pub ppo_seeds: usize,
}

fn one() -> usize {
    1
}

impl BudgetConfig {
    /// The thread count to use.
    pub fn threads(&self) -> usize {
        if self.threads == 0 {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        } else {
            self.threads
        }
    }
}

/// `[ablations]`: Table 1 rows that change one setting of the default pipeline, each trained and
/// evaluated by `reproduce` in its own sub-directory of the run. (The "DP on clean demos" row is
/// `[demos] clean_ablation`.)
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AblationsConfig {
    /// Table 1's "Resi at the paper's log-std" row: the per-step residual trained as in
    /// `[residual]` but with the paper's exploration, `log_std_init` =
    /// [`PpoConfig::default`]'s −3, on the run's own DP, in `resi-paper/` (only when
    /// `[residual]` explores otherwise).
    #[serde(default = "yes")]
    pub resi_paper_log_std: bool,
}

impl Default for AblationsConfig {
    fn default() -> Self {
        Self {
            resi_paper_log_std: true,
        }
    }
}

/// The resolved experiment configuration (the form stored in a run directory).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Master seed.
    pub seed: u64,
    /// The resolved docking task.
    pub task: DockingConfig,
    /// Demonstrations.
    pub demos: DemosConfig,
    /// Diffusion policy.
    pub dp: DpConfig,
    /// Per-step residual PPO (mode `per_step`).
    pub residual: PpoConfig,
    /// Chunk-level residual PPO (mode `chunk_level`).
    pub chunk: PpoConfig,
    /// PPO from scratch (mode `scratch`).
    pub scratch: PpoConfig,
    /// Held-out evaluation.
    pub eval: EvalConfig,
    /// Budgets and parallelism.
    pub budget: BudgetConfig,
    /// Ablation rows of Table 1 (absent in run directories written before it: all on).
    #[serde(default)]
    pub ablations: AblationsConfig,
    /// The TD3 residual (`train-residual --learner td3`); its seed, `T_exec`, budget
    /// (`budget.residual_env_steps`, the same as Resi's), evaluation points and seeds are set
    /// by the pipeline as for the PPO sections. Absent in run directories written before it:
    /// ResFiT's defaults.
    #[serde(default)]
    pub td3: resdock_offpolicy::Td3Config,
    /// The chunk-level SAC residual (`train-residual --learner sac-chunk`, Policy Decorator);
    /// the pipeline sets the same keys as in `[td3]`. Absent in run directories written
    /// before it: Policy Decorator's defaults.
    #[serde(default)]
    pub sac_chunk: resdock_offpolicy::SacChunkConfig,
    /// DSRL (`train-residual --learner dsrl`); the pipeline sets the same keys as in
    /// `[td3]`. Absent in run directories written before it: DSRL's defaults.
    #[serde(default)]
    pub dsrl: resdock_offpolicy::DsrlConfig,
}

/// Which PPO training.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PpoStage {
    /// Per-step residual (Resi).
    Residual,
    /// Chunk-level residual (C-Resi).
    Chunk,
    /// From scratch.
    Scratch,
}

impl PpoStage {
    /// The section / run sub-directory name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Residual => "residual",
            Self::Chunk => "chunk",
            Self::Scratch => "scratch",
        }
    }

    /// The stage's row name in `timings.csv`: `train-<name>` for seed slot 0, `train-<name>#j`
    /// for slot `j ≥ 1`.
    pub fn timing_name(self, slot: usize) -> String {
        match slot {
            0 => format!("train-{}", self.name()),
            j => format!("train-{}#{j}", self.name()),
        }
    }

    /// The stage's seed index.
    pub fn seed_index(self) -> u64 {
        match self {
            Self::Residual => seed_index::RESIDUAL,
            Self::Chunk => seed_index::CHUNK,
            Self::Scratch => seed_index::SCRATCH,
        }
    }

    fn mode(self) -> ResidualMode {
        match self {
            Self::Residual => ResidualMode::PerStep,
            Self::Chunk => ResidualMode::ChunkLevel,
            Self::Scratch => ResidualMode::Scratch,
        }
    }

    fn defaults(self) -> PpoConfig {
        match self {
            Self::Scratch => PpoConfig::scratch(),
            s => PpoConfig {
                mode: s.mode(),
                ..PpoConfig::default()
            },
        }
    }
}

fn parse(text: &str, origin: &str) -> Result<toml::Table> {
    text.parse::<toml::Table>()
        .map_err(|e| ExperimentError::ConfigParse {
            origin: origin.into(),
            message: one_line(&e.to_string()),
        })
}

/// Every key of `user` must exist in `schema` (recursing where both are tables).
fn check_keys(user: &toml::Table, schema: &toml::Table, prefix: &str, origin: &str) -> Result<()> {
    for (k, v) in user {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        let Some(s) = schema.get(k) else {
            return Err(ExperimentError::UnknownKey {
                origin: origin.into(),
                key,
                hint: String::new(),
            });
        };
        if let (toml::Value::Table(u), toml::Value::Table(s)) = (v, s) {
            check_keys(u, s, &key, origin)?;
        }
    }
    Ok(())
}

fn ppo_schema(stage: PpoStage) -> Result<toml::Table> {
    let v = toml::Table::try_from(stage.defaults()).map_err(|e| ExperimentError::ConfigParse {
        origin: "PpoConfig".into(),
        message: e.to_string(),
    })?;
    Ok(v)
}

/// Checks the keys of an input-form table (the embedded default, the quick overlay or a user
/// file) against the schema; `[task]` against the resolved task config's keys (its values are
/// checked by the task layer).
fn check_input(t: &toml::Table, origin: &str) -> Result<()> {
    let mut schema = parse(DEFAULT_TOML, "default.toml")?;
    for stage in [PpoStage::Residual, PpoStage::Chunk, PpoStage::Scratch] {
        if let Some(toml::Value::Table(sec)) = t.get(stage.name()) {
            for (key, hint) in PIPELINE_KEYS {
                if sec.contains_key(*key) {
                    return Err(ExperimentError::UnknownKey {
                        origin: origin.into(),
                        key: format!("{}.{key}", stage.name()),
                        hint: format!(" (the pipeline sets it: {hint})"),
                    });
                }
            }
        }
        schema.insert(stage.name().into(), toml::Value::Table(ppo_schema(stage)?));
    }
    for name in OFFPOLICY_SECTIONS {
        if let Some(toml::Value::Table(sec)) = t.get(name) {
            for (key, hint) in PIPELINE_KEYS {
                if sec.contains_key(*key) {
                    return Err(ExperimentError::UnknownKey {
                        origin: origin.into(),
                        key: format!("{name}.{key}"),
                        hint: format!(" (the pipeline sets it: {hint})"),
                    });
                }
            }
        }
    }
    let table = |v: Result<toml::Table, toml::ser::Error>, what: &str| {
        v.map_err(|e| ExperimentError::ConfigParse {
            origin: what.into(),
            message: e.to_string(),
        })
    };
    schema.insert(
        "td3".into(),
        toml::Value::Table(table(
            toml::Table::try_from(resdock_offpolicy::Td3Config::default()),
            "Td3Config",
        )?),
    );
    schema.insert(
        "sac_chunk".into(),
        toml::Value::Table(table(
            toml::Table::try_from(resdock_offpolicy::SacChunkConfig::default()),
            "SacChunkConfig",
        )?),
    );
    schema.insert(
        "dsrl".into(),
        toml::Value::Table(table(
            toml::Table::try_from(resdock_offpolicy::DsrlConfig::default()),
            "DsrlConfig",
        )?),
    );
    let task = toml::Table::try_from(DockingConfig::default()).map_err(|e| {
        ExperimentError::ConfigParse {
            origin: "DockingConfig".into(),
            message: e.to_string(),
        }
    })?;
    schema.insert("task".into(), toml::Value::Table(task));
    let human = toml::Table::try_from(HumanConfig::default()).map_err(|e| {
        ExperimentError::ConfigParse {
            origin: "HumanConfig".into(),
            message: e.to_string(),
        }
    })?;
    // `[dp] steps` is optional: absent from the default, allowed in overlays.
    if let Some(toml::Value::Table(dp)) = schema.get_mut("dp") {
        dp.insert("steps".into(), toml::Value::Integer(0));
    }
    if let Some(toml::Value::Table(demos)) = schema.get_mut("demos") {
        demos.insert("human".into(), toml::Value::Table(human));
    }
    check_keys(t, &schema, "", origin)
}

/// How to build a configuration.
#[derive(Debug, Clone, Default)]
pub struct ConfigSource<'a> {
    /// Lay the `--quick` overlay over the default.
    pub quick: bool,
    /// A user file laid over that.
    pub file: Option<&'a Path>,
    /// TOML text laid over everything (tests, `--set`-style overrides).
    pub extra: Option<&'a str>,
    /// Replace the master seed.
    pub seed: Option<u64>,
}

impl ExperimentConfig {
    /// The embedded default, resolved.
    pub fn embedded_default() -> Result<Self> {
        Self::load(&ConfigSource::default())
    }

    /// Resolves a configuration from its sources (default ← quick ← file ← extra ← seed).
    pub fn load(src: &ConfigSource<'_>) -> Result<Self> {
        let mut t = parse(DEFAULT_TOML, "default.toml")?;
        check_input(&t, "default.toml")?;
        if src.quick {
            let q = parse(QUICK_TOML, "quick.toml")?;
            check_input(&q, "quick.toml")?;
            merge_toml(&mut t, q);
        }
        if let Some(path) = src.file {
            let origin = path.display().to_string();
            let text = std::fs::read_to_string(path).map_err(crate::error::io_err(path))?;
            // An empty file is a failed write or a wrong path more often than a wish for the
            // defaults (which need no --config); a file of comments only is taken as meant.
            if text.trim().is_empty() {
                return Err(ExperimentError::ConfigParse {
                    origin,
                    message: "the file is empty".into(),
                });
            }
            let u = parse(&text, &origin)?;
            check_input(&u, &origin)?;
            merge_toml(&mut t, u);
        }
        if let Some(text) = src.extra {
            let u = parse(text, "overrides")?;
            check_input(&u, "overrides")?;
            merge_toml(&mut t, u);
        }
        if let Some(seed) = src.seed {
            t.insert("seed".into(), toml::Value::Integer(seed as i64));
        }
        Self::resolve(t)
    }

    fn resolve(mut t: toml::Table) -> Result<Self> {
        let field = |t: &mut toml::Table, k: &str| {
            t.remove(k)
                .unwrap_or(toml::Value::Table(toml::Table::new()))
        };
        let seed = match t.remove("seed") {
            Some(toml::Value::Integer(s)) if s >= 0 => s as u64,
            Some(v) => {
                return Err(ExperimentError::ConfigRange {
                    key: "seed".into(),
                    reason: format!("must be an integer ≥ 0, got {v}"),
                })
            }
            None => 0,
        };
        let task_over = match field(&mut t, "task") {
            toml::Value::Table(x) => x,
            v => {
                return Err(ExperimentError::ConfigRange {
                    key: "task".into(),
                    reason: format!("must be a table, got {v}"),
                })
            }
        };
        let task_text = toml::to_string(&task_over).map_err(|e| ExperimentError::ConfigParse {
            origin: "[task]".into(),
            message: e.to_string(),
        })?;
        let task = DockingConfig::with_overrides(&task_text)?;
        let typed = |v: toml::Value, sec: &str| -> Result<toml::Value> {
            if v.is_table() {
                Ok(v)
            } else {
                Err(ExperimentError::ConfigRange {
                    key: sec.into(),
                    reason: "must be a table".into(),
                })
            }
        };
        // [demos.human] is laid over the model's defaults key by key (each tier has its own).
        let mut demos_t = typed(field(&mut t, "demos"), "demos")?;
        if let toml::Value::Table(d) = &mut demos_t {
            let mut human = toml::Table::try_from(HumanConfig::default()).map_err(|e| {
                ExperimentError::ConfigParse {
                    origin: "HumanConfig".into(),
                    message: e.to_string(),
                }
            })?;
            if let Some(toml::Value::Table(u)) = d.remove("human") {
                merge_toml(&mut human, u);
            }
            d.insert("human".into(), toml::Value::Table(human));
        }
        let demos: DemosConfig = section(demos_t, "demos")?;
        let dp: DpConfig = section(typed(field(&mut t, "dp"), "dp")?, "dp")?;
        let eval: EvalConfig = section(typed(field(&mut t, "eval"), "eval")?, "eval")?;
        // Before the PPO sections' seed lists are built from it.
        eval.check()?;
        let budget: BudgetConfig = section(typed(field(&mut t, "budget"), "budget")?, "budget")?;
        let ablations: AblationsConfig =
            section(typed(field(&mut t, "ablations"), "ablations")?, "ablations")?;
        let mut ppo = Vec::new();
        for stage in [PpoStage::Residual, PpoStage::Chunk, PpoStage::Scratch] {
            let mut base = ppo_schema(stage)?;
            if let toml::Value::Table(u) = typed(field(&mut t, stage.name()), stage.name())? {
                merge_toml(&mut base, u);
            }
            let mut cfg: PpoConfig = section(toml::Value::Table(base), stage.name())?;
            cfg.seed = section_seed(seed, stage.seed_index());
            cfg.mode = stage.mode();
            cfg.exec_horizon = dp.exec_horizon;
            cfg.total_env_steps = match stage {
                PpoStage::Residual => budget.residual_env_steps,
                PpoStage::Chunk => budget.chunk_env_steps,
                PpoStage::Scratch => budget.scratch_env_steps,
            };
            cfg.eval_every = budget.eval_every;
            cfg.eval_seeds = eval.curve_seeds();
            ppo.push(cfg);
        }
        let mut td3: resdock_offpolicy::Td3Config =
            section(typed(field(&mut t, "td3"), "td3")?, "td3")?;
        let mut sac_chunk: resdock_offpolicy::SacChunkConfig =
            section(typed(field(&mut t, "sac_chunk"), "sac_chunk")?, "sac_chunk")?;
        let mut dsrl: resdock_offpolicy::DsrlConfig =
            section(typed(field(&mut t, "dsrl"), "dsrl")?, "dsrl")?;
        let pipeline = OffPolicyPipeline::new(seed, &dp, &budget, &eval);
        pipeline.set_td3(&mut td3);
        pipeline.set_sac_chunk(&mut sac_chunk);
        pipeline.set_dsrl(&mut dsrl);
        if let Some(k) = t.keys().next() {
            return Err(ExperimentError::UnknownKey {
                origin: "config".into(),
                key: k.clone(),
                hint: String::new(),
            });
        }
        let scratch = ppo.pop().expect("three stages");
        let chunk = ppo.pop().expect("three stages");
        let residual = ppo.pop().expect("three stages");
        let cfg = Self {
            seed,
            task,
            demos,
            dp,
            residual,
            chunk,
            scratch,
            eval,
            budget,
            ablations,
            td3,
            sac_chunk,
            dsrl,
        };
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every value's range and the consistency of the sections.
    pub fn validate(&self) -> Result<()> {
        let range = |key: &str, ok: bool, reason: String| {
            if ok {
                Ok(())
            } else {
                Err(ExperimentError::ConfigRange {
                    key: key.into(),
                    reason,
                })
            }
        };
        // A resolved file holds the task config whole: its ranges are checked here too.
        self.task.validate()?;
        range(
            "demos.n",
            self.demos.n >= 1,
            format!("must be ≥ 1, got {}", self.demos.n),
        )?;
        self.demos.human.validate(self.task.control_period_s())?;
        let d = &self.dp;
        range(
            "dp.exec_horizon",
            d.exec_horizon >= 1 && d.exec_horizon <= d.action_horizon,
            format!(
                "must be in [1, action_horizon = {}], got {}",
                d.action_horizon, d.exec_horizon
            ),
        )?;
        range(
            "dp.epochs",
            d.epochs >= 1,
            format!("must be ≥ 1, got {}", d.epochs),
        )?;
        range(
            "dp.steps",
            d.steps != Some(0),
            "must be ≥ 1 (or absent: train `epochs` epochs)".into(),
        )?;
        range(
            "dp.ddim_steps",
            d.ddim_steps >= 1 && d.ddim_steps <= d.num_train_timesteps,
            format!(
                "must be in [1, num_train_timesteps = {}], got {}",
                d.num_train_timesteps, d.ddim_steps
            ),
        )?;
        d.policy_config(
            resdock_task::observation::OBS_DIM,
            resdock_task::action::ACTION_DIM,
        )
        .validate()
        .map_err(dp_key)?;
        d.train_config(0).validate().map_err(dp_key)?;
        self.eval.check()?;
        range(
            "budget.num_envs",
            self.budget.num_envs >= 1,
            format!("must be ≥ 1, got {}", self.budget.num_envs),
        )?;
        range(
            "budget.ppo_seeds",
            self.budget.ppo_seeds >= 1,
            format!("must be ≥ 1, got {}", self.budget.ppo_seeds),
        )?;
        for (k, v) in [
            ("budget.residual_env_steps", self.budget.residual_env_steps),
            ("budget.chunk_env_steps", self.budget.chunk_env_steps),
            ("budget.scratch_env_steps", self.budget.scratch_env_steps),
        ] {
            range(k, v >= 1, format!("must be ≥ 1, got {v}"))?;
        }
        for stage in [PpoStage::Residual, PpoStage::Chunk, PpoStage::Scratch] {
            // The PPO layer names its own field (`gamma`); the error names the section's key.
            self.ppo(stage).validate().map_err(|e| match e {
                resdock_ppo::PpoError::InvalidConfig { key, reason } => {
                    ExperimentError::ConfigRange {
                        key: format!("{}.{key}", stage.name()),
                        reason,
                    }
                }
                e => e.into(),
            })?;
        }
        let offpolicy = |name: &'static str| {
            move |e| match e {
                resdock_offpolicy::OffPolicyError::InvalidConfig { key, reason } => {
                    ExperimentError::ConfigRange {
                        key: format!("{name}.{key}"),
                        reason,
                    }
                }
                e => e.into(),
            }
        };
        self.td3.validate().map_err(offpolicy("td3"))?;
        self.sac_chunk.validate().map_err(offpolicy("sac_chunk"))?;
        self.dsrl.validate().map_err(offpolicy("dsrl"))?;
        Ok(())
    }

    /// The PPO config of a stage.
    pub fn ppo(&self, stage: PpoStage) -> &PpoConfig {
        match stage {
            PpoStage::Residual => &self.residual,
            PpoStage::Chunk => &self.chunk,
            PpoStage::Scratch => &self.scratch,
        }
    }

    /// The PPO config of seed slot `slot` of a stage: slot 0 is [`ppo`](Self::ppo) itself,
    /// slot `j ≥ 1` the same with seed `derive_seed(seed, j)`.
    pub fn ppo_slot(&self, stage: PpoStage, slot: usize) -> PpoConfig {
        let mut c = self.ppo(stage).clone();
        if slot > 0 {
            c.seed = derive_seed(c.seed, slot as u64);
        }
        c
    }

    /// The seed of a stage (`derive_seed(seed, index)`).
    pub fn stage_seed(&self, index: u64) -> u64 {
        derive_seed(self.seed, index)
    }

    /// The resolved form as TOML (a run directory's `config.toml`).
    pub fn to_toml_string(&self) -> Result<String> {
        toml::to_string_pretty(self).map_err(|e| ExperimentError::ConfigParse {
            origin: "resolved config".into(),
            message: e.to_string(),
        })
    }

    /// This (a run's resolved) config with an *evaluation override* laid over it, key by key:
    /// TOML that may set `[task]` (a perturbed setting: observation noise, clearance,
    /// randomisation ranges, …), `[eval]` (episodes, seed blocks) and `[dp] ddim_steps` (the
    /// sampler) — nothing that would change what was trained. `task.observation.frame` is
    /// refused too: the run's policies were trained on its frame. Unknown keys are errors that
    /// name the key; the result is validated.
    pub fn with_eval_override(&self, text: &str, origin: &str) -> Result<Self> {
        let refuse = |key: String, hint: &str| ExperimentError::UnknownKey {
            origin: origin.into(),
            key,
            hint: hint.into(),
        };
        let mut out = self.clone();
        for (k, v) in parse(text, origin)? {
            let toml::Value::Table(t) = v else {
                return Err(ExperimentError::ConfigRange {
                    key: k,
                    reason: "must be a table".into(),
                });
            };
            match k.as_str() {
                "task" => {
                    if t.get("observation").and_then(|o| o.get("frame")).is_some() {
                        return Err(refuse(
                            "task.observation.frame".into(),
                            " (the run's policies were trained on its observation frame)",
                        ));
                    }
                    let base = overlaid(&self.task, t, "task", origin)?;
                    let text =
                        toml::to_string(&base).map_err(|e| ExperimentError::ConfigParse {
                            origin: "[task]".into(),
                            message: e.to_string(),
                        })?;
                    out.task = DockingConfig::from_toml_str(&text)?;
                }
                "eval" => {
                    out.eval = section(
                        toml::Value::Table(overlaid(&self.eval, t, "eval", origin)?),
                        "eval",
                    )?;
                }
                "dp" => {
                    for (key, v) in t {
                        match (key.as_str(), v) {
                            ("ddim_steps", toml::Value::Integer(n)) if n >= 1 => {
                                out.dp.ddim_steps = n as usize
                            }
                            ("ddim_steps", v) => {
                                return Err(ExperimentError::ConfigRange {
                                    key: "dp.ddim_steps".into(),
                                    reason: format!("must be an integer ≥ 1, got {v}"),
                                })
                            }
                            (key, _) => return Err(refuse(
                                format!("dp.{key}"),
                                " (an evaluation override may set only [dp] ddim_steps of the DP)",
                            )),
                        }
                    }
                }
                _ => {
                    return Err(refuse(
                        k,
                        " (an evaluation override may set [task], [eval] and [dp] ddim_steps)",
                    ))
                }
            }
        }
        out.validate()?;
        Ok(out)
    }

    /// Reads a resolved config (a run directory's `config.toml`).
    pub fn from_resolved_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(crate::error::io_err(path))?;
        if text.trim().is_empty() {
            return Err(ExperimentError::ConfigParse {
                origin: path.display().to_string(),
                message: "the file is empty".into(),
            });
        }
        let mut cfg: Self = toml::from_str(&text).map_err(|e| ExperimentError::ConfigParse {
            origin: path.display().to_string(),
            message: one_line(&e.to_string()),
        })?;
        // A run directory written before an off-policy section: the learner's defaults with
        // the keys the pipeline sets taken from the run's own sections, as a new run would
        // resolve them.
        let has = |name: &str| {
            text.parse::<toml::Table>()
                .is_ok_and(|t| t.contains_key(name))
        };
        let pipeline = OffPolicyPipeline::new(cfg.seed, &cfg.dp, &cfg.budget, &cfg.eval);
        if !has("td3") {
            pipeline.set_td3(&mut cfg.td3);
        }
        if !has("sac_chunk") {
            pipeline.set_sac_chunk(&mut cfg.sac_chunk);
        }
        if !has("dsrl") {
            pipeline.set_dsrl(&mut cfg.dsrl);
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// The seed the pipeline writes into a learner's section: `derive_seed(seed, index)` with its
/// top bit cleared, since a TOML integer is an `i64` and the resolved config must be written
/// and read back (every seed a run directory holds already had it clear, so no run moves).
fn section_seed(seed: u64, index: u64) -> u64 {
    derive_seed(seed, index) & (i64::MAX as u64)
}

/// The sections of the off-policy learners, in each of which the pipeline sets the same keys.
const OFFPOLICY_SECTIONS: [&str; 3] = ["td3", "sac_chunk", "dsrl"];

/// The keys of the off-policy sections the pipeline sets, as it sets the PPO sections'
/// (`PIPELINE_KEYS`): the seed from the master seed and the learner's seed index, `T_exec`
/// from `[dp]`, Resi's budget and Fig. 4 points, the curve seeds.
struct OffPolicyPipeline {
    seed: u64,
    exec_horizon: usize,
    total_env_steps: u64,
    eval_every: u64,
    eval_seeds: Vec<u64>,
}

impl OffPolicyPipeline {
    fn new(seed: u64, dp: &DpConfig, budget: &BudgetConfig, eval: &EvalConfig) -> Self {
        Self {
            seed,
            exec_horizon: dp.exec_horizon,
            total_env_steps: budget.residual_env_steps,
            eval_every: budget.eval_every,
            eval_seeds: eval.curve_seeds(),
        }
    }

    fn set_td3(&self, c: &mut resdock_offpolicy::Td3Config) {
        c.seed = section_seed(self.seed, seed_index::TD3);
        c.exec_horizon = self.exec_horizon;
        c.total_env_steps = self.total_env_steps;
        c.eval_every = self.eval_every;
        c.eval_seeds = self.eval_seeds.clone();
    }

    fn set_sac_chunk(&self, c: &mut resdock_offpolicy::SacChunkConfig) {
        c.seed = section_seed(self.seed, seed_index::SAC_CHUNK);
        c.exec_horizon = self.exec_horizon;
        c.total_env_steps = self.total_env_steps;
        c.eval_every = self.eval_every;
        c.eval_seeds = self.eval_seeds.clone();
    }

    fn set_dsrl(&self, c: &mut resdock_offpolicy::DsrlConfig) {
        c.seed = section_seed(self.seed, seed_index::DSRL);
        c.exec_horizon = self.exec_horizon;
        c.total_env_steps = self.total_env_steps;
        c.eval_every = self.eval_every;
        c.eval_seeds = self.eval_seeds.clone();
    }
}

/// `base` as a TOML table with `over` merged into it; every key of `over` must exist in `base`
/// (`name` prefixes the key in the error).
fn overlaid<T: Serialize>(
    base: &T,
    over: toml::Table,
    name: &str,
    origin: &str,
) -> Result<toml::Table> {
    let mut t = toml::Table::try_from(base).map_err(|e| ExperimentError::ConfigParse {
        origin: format!("[{name}]"),
        message: e.to_string(),
    })?;
    check_keys(&over, &t, name, origin)?;
    merge_toml(&mut t, over);
    Ok(t)
}

/// A diffusion-layer config error under the `[dp]` key the user writes (`train.lr` → `dp.lr`).
fn dp_key(e: resdock_diffusion::DiffusionError) -> ExperimentError {
    match e {
        resdock_diffusion::DiffusionError::InvalidConfig { key, reason } => {
            let key = match key {
                "unet.diffusion_step_embed_dim" => "dp.step_embed_dim".to_string(),
                "train.ema" => "dp.ema_power / dp.ema_max_decay".to_string(),
                "policy" => "dp.obs_horizon".to_string(),
                k => format!("dp.{}", k.rsplit('.').next().unwrap_or(k)),
            };
            ExperimentError::ConfigRange { key, reason }
        }
        e => e.into(),
    }
}

fn section<T: serde::de::DeserializeOwned>(v: toml::Value, name: &str) -> Result<T> {
    v.try_into()
        .map_err(|e: toml::de::Error| ExperimentError::ConfigParse {
            origin: format!("[{name}]"),
            message: one_line(&e.to_string()),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(extra: &str) -> Result<ExperimentConfig> {
        ExperimentConfig::load(&ConfigSource {
            extra: Some(extra),
            ..Default::default()
        })
    }

    /// The embedded default and the quick overlay resolve, and the pipeline-set PPO fields
    /// follow [dp], [budget] and [eval].
    #[test]
    fn default_and_quick_resolve() {
        let d = ExperimentConfig::embedded_default().unwrap();
        assert_eq!(d.demos.n, 80);
        assert_eq!(d.dp.action_horizon, 32);
        assert_eq!(d.residual.mode, ResidualMode::PerStep);
        assert_eq!(d.chunk.mode, ResidualMode::ChunkLevel);
        assert_eq!(d.scratch.mode, ResidualMode::Scratch);
        assert_eq!(d.scratch.log_std_init, PpoConfig::scratch().log_std_init);
        // Both residuals explore at ResiP's log-std −1; the paper's −3 is the ablation row.
        assert_eq!(
            (d.residual.log_std_init, d.chunk.log_std_init),
            (-1.0, -1.0)
        );
        assert_eq!(PpoConfig::default().log_std_init, -3.0);
        assert!(d.ablations.resi_paper_log_std);
        assert_eq!(
            with("[ablations]\nresi_paper_log_std = false\n")
                .unwrap()
                .ablations,
            AblationsConfig {
                resi_paper_log_std: false
            }
        );
        assert!(matches!(
            with("[ablations]\nlog_std = -3\n"),
            Err(ExperimentError::UnknownKey { .. })
        ));
        assert_eq!(d.residual.actor.hidden, vec![512, 512]);
        assert_eq!(d.residual.eval_seeds, d.eval.curve_seeds());
        assert_eq!(d.residual.total_env_steps, d.budget.residual_env_steps);
        let q = ExperimentConfig::load(&ConfigSource {
            quick: true,
            ..Default::default()
        })
        .unwrap();
        assert_eq!(q.residual.actor.hidden, vec![64, 64]);
        // A partial table keeps the other fields of the section's defaults.
        assert_eq!(q.residual.actor.output_gain, d.residual.actor.output_gain);
        assert_eq!(
            q.scratch.actor.output_gain,
            PpoConfig::scratch().actor.output_gain
        );
        assert_ne!(q.residual.seed, q.chunk.seed);
    }

    /// Law: the resolved form round-trips through its TOML text.
    #[test]
    fn resolved_round_trips() {
        let q = ExperimentConfig::load(&ConfigSource {
            quick: true,
            seed: Some(7),
            ..Default::default()
        })
        .unwrap();
        let back: ExperimentConfig = toml::from_str(&q.to_toml_string().unwrap()).unwrap();
        assert_eq!(back, q);
    }

    /// A run directory written before the `[td3]` section reads with the `[td3]` a new run of
    /// its config resolves: ResFiT's defaults with the pipeline's seed, T_exec, budget and
    /// curve seeds (not the learner's own defaults for them).
    #[test]
    fn a_run_without_td3_gets_the_pipelines_td3() {
        let c = ExperimentConfig::load(&ConfigSource {
            seed: Some(7),
            ..Default::default()
        })
        .unwrap();
        let mut t: toml::Table = c.to_toml_string().unwrap().parse().unwrap();
        t.remove("td3").unwrap();
        t.remove("sac_chunk").unwrap();
        t.remove("dsrl").unwrap();
        let dir = std::env::temp_dir().join(format!("resdock-old-run-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("config.toml");
        std::fs::write(&path, toml::to_string(&t).unwrap()).unwrap();
        let back = ExperimentConfig::from_resolved_file(&path).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(back.td3, c.td3);
        assert_eq!(back.sac_chunk, c.sac_chunk);
        assert_eq!(back.dsrl, c.dsrl);
        assert_ne!(
            back.td3.eval_seeds,
            resdock_offpolicy::Td3Config::default().eval_seeds
        );
        assert_eq!(back, c);
    }

    /// An evaluation override changes the task, the eval blocks and the DP sampler of a
    /// resolved config and nothing else; keys it may not set are refused by name.
    #[test]
    fn eval_override_sets_only_evaluation_settings() {
        let run = ExperimentConfig::load(&ConfigSource {
            quick: true,
            ..Default::default()
        })
        .unwrap();
        let o = run
            .with_eval_override("[task.observation]\nnoise = true\n[task.scene]\nclearance = 0.0005\n[eval]\nepisodes = 5\n[dp]\nddim_steps = 2\n", "o.toml")
            .unwrap();
        assert!(o.task.observation.noise && !run.task.observation.noise);
        assert_eq!(o.task.scene.clearance, 0.0005);
        assert_eq!((o.eval.episodes, o.dp.ddim_steps), (5, 2));
        // Everything else is the run's.
        let mut back = o.clone();
        back.task = run.task.clone();
        back.eval = run.eval.clone();
        back.dp.ddim_steps = run.dp.ddim_steps;
        assert_eq!(back, run);
        for (text, key) in [
            (
                "[task.observation]\nframe = \"world\"\n",
                "task.observation.frame",
            ),
            (
                "[task.observation]\nnoize = true\n",
                "task.observation.noize",
            ),
            ("[dp]\nepochs = 3\n", "dp.epochs"),
            ("[demos]\nn = 3\n", "demos"),
            ("[residual]\nalpha = 0.5\n", "residual"),
        ] {
            let e = run
                .with_eval_override(text, "o.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("`{key}`")), "{text}: {e}");
        }
        // Out-of-range task values are the task layer's errors.
        assert!(run
            .with_eval_override("[task.scene]\nclearance = 0.5\n", "o.toml")
            .is_err());
    }

    /// Unknown keys anywhere are errors naming the key; pipeline keys say where to set them.
    /// The demonstrator is the human model by default; its terms and tier values are set key by
    /// key under [demos.human], unknown keys and bad values are named.
    #[test]
    fn the_demonstrator_is_configured_key_by_key() {
        let d = ExperimentConfig::embedded_default().unwrap();
        assert_eq!(d.demos.operator, OperatorKind::Human);
        assert!(d.demos.clean_ablation && d.demos.human == HumanConfig::default());
        let c = with("[demos]\noperator = \"scripted\"\n[demos.human.terms]\npauses = false\n[demos.human.worse]\ndelay_s = 0.3\n").unwrap();
        assert_eq!(c.demos.operator, OperatorKind::Scripted);
        assert!(!c.demos.human.terms.pauses && c.demos.human.terms.delay);
        assert_eq!(c.demos.human.worse.delay_s, 0.3);
        assert_eq!(c.demos.human.better, HumanConfig::default().better);
        let e = with("[demos.human.terms]\npausez = false\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("demos.human.terms.pausez"), "{e}");
        let e = with("[demos]\noperator = \"robot\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("operator") || e.contains("robot"), "{e}");
        let e = with("[demos.human.okay]\ndelay_s = 0.25\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("delay_s") && e.contains("okay"), "{e}");
    }

    #[test]
    fn unknown_keys_are_named() {
        for (text, key) in [
            ("[dp]\nepochz = 3\n", "dp.epochz"),
            ("[residual]\nfoo = 1\n", "residual.foo"),
            ("[scratch.actor]\nwidth = 3\n", "scratch.actor.width"),
            ("[bogus]\nx = 1\n", "bogus"),
            ("[budget]\nnum_env = 3\n", "budget.num_env"),
        ] {
            let e = with(text).unwrap_err().to_string();
            assert!(e.contains(&format!("`{key}`")), "{text}: {e}");
        }
        let e = with("[residual]\ntotal_env_steps = 5\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("residual.total_env_steps") && e.contains("[budget]"),
            "{e}"
        );
        let e = with("[task.reward]\nhold_stepz = 3\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("hold_stepz"), "{e}");
    }

    /// Out-of-range values name the key.
    #[test]
    fn bad_values_are_named() {
        assert!(with("[dp]\nexec_horizon = 64\n")
            .unwrap_err()
            .to_string()
            .contains("dp.exec_horizon"));
        assert!(with("[eval]\nepisodes = 0\n")
            .unwrap_err()
            .to_string()
            .contains("eval.episodes"));
        assert!(with("[eval]\ncurve_seed_base = 2000000010\n")
            .unwrap_err()
            .to_string()
            .contains("overlap"));
        assert!(with("seed = -1\n")
            .unwrap_err()
            .to_string()
            .contains("seed"));
        assert!(with("[residual]\ngamma = 2.0\n")
            .unwrap_err()
            .to_string()
            .contains("gamma"));
    }
}
