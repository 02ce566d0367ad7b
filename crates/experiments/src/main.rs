//! `resdock` — the command-line pipeline: collect-demos → train-dp → train-residual /
//! train-scratch → eval → report, or all of it with `reproduce`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use resdock_experiments::{
    collect_demos, dp_curve, evaluate_policy, replay, report::write_report, reproduce, train_dp,
    train_ppo, write_atomic, ConfigSource, EvalOptions, ExperimentConfig, PolicyKind, PpoStage,
    Reporter, RunDir, Verbosity,
};

#[derive(Parser, Debug)]
#[command(
    name = "resdock",
    version,
    about = "Demonstration-guided residual RL for large-component docking: the experiment pipeline."
)]
struct Cli {
    /// Errors only.
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    quiet: bool,
    /// One line per PPO iteration / DP epoch.
    #[arg(short, long, global = true)]
    verbose: bool,
    /// Threads for this process (rayon's pool, the DP's workers, the env pool); default: the
    /// CPUs it may use. Results depend on it only through the DP's batch split: the same seed
    /// and thread count give the same bytes.
    #[arg(long, global = true, value_parser = clap::value_parser!(u16).range(1..))]
    threads: Option<u16>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Args, Debug, Clone)]
struct RunArgs {
    /// Experiment config laid over the embedded default (assets/experiments/default.toml).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Tiny budgets (assets/experiments/quick.toml): a smoke run of the pipeline.
    #[arg(long)]
    quick: bool,
    /// Master seed (replaces the config's `seed`).
    #[arg(long)]
    seed: Option<u64>,
    /// Run directory: an existing one is continued with its own config.toml; without it a new
    /// `<runs>/<date>_<job>_<seed>/` is created.
    #[arg(long, value_name = "DIR")]
    run_dir: Option<PathBuf>,
    /// Parent of new run directories.
    #[arg(long, value_name = "DIR", default_value = "runs")]
    runs: PathBuf,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Collect demonstrations by the configured operator (demos/demos.safetensors, demos/demo_stats.json).
    CollectDemos(RunArgs),
    /// Train the diffusion base policy on the run's demonstrations (dp/policy.safetensors); an interrupted training continues from dp/train_state.safetensors.
    TrainDp(RunArgs),
    /// Evaluate every DP snapshot on the Fig. 4 held-out seeds: success against training epochs (dp/curve.csv; each snapshot's evaluation is kept in dp/curve/ and not redone).
    DpCurve(RunArgs),
    /// Train the residual policy on top of the run's frozen DP: with PPO (the paper's learner) or with an off-policy learner.
    TrainResidual {
        /// PPO's mode: per-step (Resi, the method; the default) or chunk (C-Resi, the ablation). The off-policy learners have their own: td3 is per-step, sac-chunk chunk-level.
        #[arg(long, value_enum)]
        mode: Option<Mode>,
        /// The learner: ppo (the paper's, default), td3 (ResFiT's TD3 with a critic ensemble; [td3] of the config; written to td3/), sac-chunk (Policy Decorator's chunk-level SAC with progressive exploration; [sac_chunk]; written to sac-chunk/) or dsrl (SAC on the DP's DDIM noise, the DP frozen; [dsrl]; written to dsrl/).
        #[arg(long, value_enum, default_value = "ppo")]
        learner: Learner,
        /// Continue from the stage's latest checkpoint.
        #[arg(long)]
        resume: bool,
        #[command(flatten)]
        run: RunArgs,
    },
    /// Train PPO from scratch (the baseline without demonstrations).
    TrainScratch {
        /// Continue from the stage's latest checkpoint.
        #[arg(long)]
        resume: bool,
        #[command(flatten)]
        run: RunArgs,
    },
    /// Evaluate a policy on the held-out Table 1 seeds (eval/<policy>.csv|json).
    Eval {
        /// expert (the run's demonstrator), dp, dp-clean (the DP on clean demos in clean/), resi, resi-paper (Resi at the paper's log-std −3, in resi-paper/), c-resi or scratch.
        #[arg(long, value_parser = parse_policy)]
        policy: PolicyKind,
        /// Episodes (default: the config's eval.episodes; another count is written to eval/<policy>@episodesN.*, not Table 1).
        #[arg(long, value_parser = parse_episodes, allow_hyphen_values = true)]
        episodes: Option<usize>,
        /// Evaluate on seeds eval.seed_base + N + k instead (written to eval/<policy>@offsetN.*, not Table 1).
        #[arg(long, value_name = "N")]
        seed_offset: Option<u64>,
        /// Evaluate this checkpoint instead of the run's (DP checkpoint for dp, PPO checkpoint otherwise; written to eval/<policy>@<file stem>.*).
        #[arg(long, value_name = "FILE")]
        checkpoint: Option<PathBuf>,
        /// Evaluation override: TOML laid over the run's config for this evaluation only; it may set [task] (a perturbed setting, e.g. [task.observation] noise = true), [eval] and [dp] ddim_steps. Written to eval/<policy>@<file stem>.*, with the override copied beside it.
        #[arg(long = "override", value_name = "FILE")]
        eval_override: Option<PathBuf>,
        /// Also keep every failed episode as the evaluation played it, in eval/<name>.failures.json (the gallery's format; `replay --seed N` shows any of them). Changes no result.
        #[arg(long)]
        record_failures: bool,
        /// Evaluate the final checkpoint of this PPO training-seed slot (resi, c-resi, scratch; slot 0 is Table 1's): written to eval/<policy>@seedJ.*, which the report's "Table 1 over training seeds" reads. `reproduce --seeds K` evaluates every slot itself.
        #[arg(long, value_name = "J")]
        seed_slot: Option<usize>,
        #[command(flatten)]
        run: RunArgs,
    },
    /// The whole pipeline and the report.
    Reproduce {
        /// Tiny budgets (assets/experiments/quick.toml).
        #[arg(long)]
        quick: bool,
        /// Continue an interrupted run directory: finished stages are skipped, an interrupted one continues from what it saved; the results equal an uninterrupted run's.
        #[arg(long, value_name = "DIR")]
        resume: Option<PathBuf>,
        /// Experiment config laid over the embedded default.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Master seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Training seeds per PPO stage (budget.ppo_seeds): Fig. 4 draws the mean and min–max spread over them. With --resume it adds seed slots to a finished run (only the new slots are trained).
        #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
        seeds: Option<u64>,
        /// Parent of the new run directory.
        #[arg(long, value_name = "DIR", default_value = "runs")]
        runs: PathBuf,
    },
    /// Watch one episode: a self-contained HTML page (opens offline: three.js and the
    /// recording are inline) with the KR210, the segment, the pins and the bores as rapier
    /// computed them at every control step, controls, camera presets and synced panels.
    Replay {
        /// The run directory (its config.toml and trained policies).
        #[arg(long, value_name = "DIR")]
        run_dir: PathBuf,
        /// The policy to run (expert, dp, dp-clean, resi, resi-paper, c-resi, scratch).
        #[arg(long, value_parser = parse_policy, conflicts_with_all = ["compare", "demo"], required_unless_present_any = ["compare", "demo"])]
        policy: Option<PolicyKind>,
        /// Two or more policies on the same seed, comma-separated: the first drawn solid, the
        /// others as translucent ghosts over it, all in the panels.
        #[arg(long, value_parser = parse_policy, value_delimiter = ',', num_args = 1.., conflicts_with = "demo")]
        compare: Vec<PolicyKind>,
        /// Reset seed (default: the first Table 1 seed, eval.seed_base). A seed the Table 1
        /// evaluation kept (eval/<policy>.gallery.json: the first episode of each outcome class)
        /// shows that evaluation's own episode; any other is simulated on one env, where a
        /// DP-based policy draws its DDIM noise for one env and can end otherwise than its row.
        #[arg(long)]
        seed: Option<u64>,
        /// Replay demonstration K of --dataset (its recorded actions from its recorded seed).
        #[arg(long, value_name = "K", requires = "dataset")]
        demo: Option<usize>,
        /// The demonstration dataset (e.g. <run>/demos/demos.safetensors).
        #[arg(long, value_name = "FILE", requires = "demo")]
        dataset: Option<PathBuf>,
        /// A PPO or DP checkpoint instead of the run's (as `eval --checkpoint`; one policy only).
        #[arg(long, value_name = "FILE", conflicts_with_all = ["compare", "demo"])]
        checkpoint: Option<PathBuf>,
        /// The output file.
        #[arg(short, long, value_name = "FILE", default_value = "episode.html")]
        output: PathBuf,
        /// html: the self-contained page; rrd: a rerun recording (the arm's joints under the
        /// URDF's frame names, so `rerun assets/kr210/kr210_r2700_2.urdf episode.rrd` shows the
        /// robot; the segment, the base and the panels' numbers as time series). rrd needs a
        /// binary built with `--features rerun`.
        #[arg(long, value_enum, default_value = "html")]
        format: ReplayFormat,
    },
    /// Table 1 (report/table1.md|csv) and Fig. 4 (report/fig4.svg|png) from a run directory.
    Report {
        /// The run directory.
        run_dir: PathBuf,
    },
    /// Factor studies: `study dp` asks why the DP fails, one change at a time from the embedded
    /// default, each factor with its own demos, DP and held-out evaluation
    /// (<run>/study/dp/<factor>/, <run>/study/dp_factors.csv|md; resumable factor by factor).
    Study {
        #[command(subcommand)]
        what: StudyKind,
    },
    /// The residual benchmark: every regime (assets/bench/<regime>.toml; `--list` shows them
    /// with their reasons) × every residual learner × K training seeds, each regime a run
    /// directory of its own (<run>/bench/<regime>/), then bench/summary.csv|md and one Fig. 4
    /// per regime (bench/fig4_<regime>.svg|png). Resumable stage by stage (`--resume DIR`).
    Bench {
        /// List the regimes and why each is in the benchmark, and exit.
        #[arg(long)]
        list: bool,
        /// Comma-separated regimes (default: all).
        #[arg(long, value_delimiter = ',', value_name = "NAMES")]
        regimes: Vec<String>,
        /// Comma-separated residual learners by method id (default: all of this build's).
        #[arg(long, value_delimiter = ',', value_name = "IDS")]
        learners: Vec<String>,
        /// Training seeds per learner and regime.
        #[arg(long, default_value_t = 3)]
        seeds: usize,
        /// Held-out episodes per final policy (Table 1's seeds; Wilson intervals as Table 1).
        /// Default: the config's eval.episodes (1000; 16 with --quick).
        #[arg(long, value_parser = parse_episodes, allow_hyphen_values = true)]
        episodes: Option<usize>,
        /// Tiny budgets (assets/experiments/quick.toml): a smoke run of every stage.
        #[arg(long)]
        quick: bool,
        /// Experiment config laid over the embedded default before each regime's overlay.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Master seed (replaces the config's).
        #[arg(long)]
        seed: Option<u64>,
        /// Run directory (created if absent). Default: a new <runs>/<date>_bench_<seed>/.
        #[arg(long, value_name = "DIR", conflicts_with = "resume")]
        run_dir: Option<PathBuf>,
        /// Parent of new run directories.
        #[arg(long, value_name = "DIR", default_value = "runs")]
        runs: PathBuf,
        /// Continue a bench run directory with the options it was started with: complete
        /// stages are skipped, an interrupted one continues where it was.
        #[arg(long, value_name = "DIR")]
        resume: Option<PathBuf>,
        /// Print the benchmark's jobs as JSON lines (for `resdock sweep`, Ray or Slurm) instead
        /// of running them: the run directory and each regime's config are written, nothing
        /// is trained. The jobs get `--threads` threads each (default: the CPUs here).
        #[arg(long)]
        plan: bool,
        /// With --plan: the resdock binary the jobs call (default: this one).
        #[arg(long, value_name = "PATH", requires = "plan")]
        exe: Option<PathBuf>,
    },
    /// Write a demonstrations file (demos/demos.safetensors) in another dataset format:
    /// `--format lerobot` is a state-only LeRobotDataset v3.0 (meta/info.json, meta/stats.json,
    /// meta/tasks.parquet, meta/episodes/…, data/chunk-000/file-000.parquet; no videos).
    ExportDemos {
        /// The output format.
        #[arg(long, value_enum)]
        format: ExportFormat,
        /// The demonstrations (a run's demos/demos.safetensors).
        #[arg(long, value_name = "FILE")]
        dataset: PathBuf,
        /// The dataset directory to write.
        #[arg(short, long, value_name = "DIR")]
        out: PathBuf,
        /// Frames per second of the recorded steps (the task's control rate).
        #[arg(long, default_value_t = 10)]
        fps: u32,
    },
    /// Record demonstrations with a real 3Dconnexion SpaceMouse: the task steps at its control
    /// rate from the device (left button: start or restart an attempt at a new seeded start
    /// pose; right button: discard it), each successful attempt is appended to
    /// demos/demos.safetensors labelled real:<operator>, and the browser shows it live
    /// (http://127.0.0.1:PORT/). See the README's "Record your own demonstrations".
    Teleop {
        #[command(flatten)]
        run: RunArgs,
        /// The device node (default: the first SpaceMouse found under /sys/class/hidraw).
        #[arg(long, value_name = "PATH")]
        device: Option<PathBuf>,
        /// Read the node as a byte stream of reports in this layout (`two-reports` or
        /// `one-report`): a FIFO or pty standing in for the device, or a recording.
        #[arg(long, value_name = "LAYOUT")]
        stream_layout: Option<String>,
        /// Port of the live view on 127.0.0.1 (0: any free port).
        #[arg(long, default_value_t = 8765)]
        port: u16,
        /// No live view.
        #[arg(long)]
        no_view: bool,
        /// Who operates (the demonstrations' label is real:<operator>).
        #[arg(long, default_value = "operator")]
        operator: String,
        /// Control steps per second (default: the task's control rate).
        #[arg(long)]
        rate_hz: Option<f64>,
        /// End the sitting once this many attempts were kept.
        #[arg(long)]
        stop_after_kept: Option<usize>,
        /// A policy of the run (dp, resi, c-resi, …) drives each attempt; hold the right button
        /// to add your command to its action. The corrected steps go to
        /// demos/corrections.safetensors, not to the demonstrations.
        #[arg(long)]
        policy: Option<PolicyKind>,
    },
    /// Print the jobs of a pipeline on a run directory as JSON lines (id, argv, depends_on,
    /// threads, writes), for `resdock sweep` or another scheduler. The run directory is created
    /// (with its config.toml) if new. Only `reproduce` for now.
    Plan {
        /// The pipeline.
        #[arg(value_enum)]
        pipeline: PlanPipeline,
        #[command(flatten)]
        run: RunArgs,
        /// PPO training seeds (budget.ppo_seeds), as `reproduce --seeds`.
        #[arg(long)]
        seeds: Option<u32>,
        /// The resdock binary the jobs call (default: this one).
        #[arg(long, value_name = "PATH")]
        exe: Option<PathBuf>,
    },
    /// Run one job of a plan on its run directory (see `resdock plan`): nothing if it is
    /// complete, its own files continued if it was killed.
    Job {
        /// The run directory (made by `resdock plan`).
        #[arg(long, value_name = "DIR")]
        run_dir: PathBuf,
        /// The job's id (`train-dp`, `ppo/resi/1`, `eval/dp`, `report`, …).
        id: String,
    },
    /// Run a plan's jobs (`resdock plan … > plan.jsonl`): `--backend local` on this machine,
    /// `--jobs` at once, each job with its own threads. Ray and Slurm: the Python package.
    Sweep {
        /// Where the jobs run.
        #[arg(long, value_enum, default_value = "local")]
        backend: SweepBackend,
        /// Jobs at once.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Tries after a job's first failure.
        #[arg(long, default_value_t = 1)]
        retries: usize,
        /// Each job's log (`<id>.log`); default: `sweep-logs/` beside the plan file.
        #[arg(long, value_name = "DIR")]
        log_dir: Option<PathBuf>,
        /// Ray: the cluster to join (`ray.init(address=…)`); default: a local one.
        #[arg(long)]
        address: Option<String>,
        /// Slurm: submitit's cluster (`local` runs on this machine); default: detected.
        #[arg(long)]
        cluster: Option<String>,
        /// The plan (JSON lines).
        plan: PathBuf,
    },
    /// Print the resolved configuration (TOML).
    Config {
        /// Experiment config laid over the embedded default.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Tiny budgets.
        #[arg(long)]
        quick: bool,
        /// Master seed.
        #[arg(long)]
        seed: Option<u64>,
    },
}

#[derive(Subcommand, Debug)]
enum StudyKind {
    /// The DP factor study (operator terms off in turn, clean demos, observation noise, base
    /// randomisation, clearance).
    Dp {
        /// The run whose seed the study uses; the study lands inside it.
        #[arg(long, value_name = "DIR", required_unless_present = "list")]
        run_dir: Option<PathBuf>,
        /// Comma-separated factor names (default: all; `--list` shows them).
        #[arg(long, value_delimiter = ',', value_name = "NAMES")]
        factors: Vec<String>,
        /// Held-out episodes per factor (default: the config's eval.episodes).
        #[arg(long, value_parser = parse_episodes, allow_hyphen_values = true)]
        episodes: Option<usize>,
        /// List the factors and what each changes, and exit.
        #[arg(long)]
        list: bool,
        /// Print the study's jobs as JSON lines (for `resdock sweep`, Ray or Slurm) instead of
        /// running them; each job gets `--threads` threads (default: the CPUs here).
        #[arg(long)]
        plan: bool,
        /// With --plan: the resdock binary the jobs call (default: this one).
        #[arg(long, value_name = "PATH", requires = "plan")]
        exe: Option<PathBuf>,
    },
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum Learner {
    /// PPO (Resi / C-Resi).
    Ppo,
    /// TD3 with a critic ensemble (ResFiT), per step.
    Td3,
    /// Chunk-level SAC with progressive exploration (Policy Decorator).
    SacChunk,
    /// SAC on the DP's initial noise, the DP frozen (DSRL).
    Dsrl,
}

#[derive(ValueEnum, Clone, Copy, Debug)]
enum Mode {
    /// Residual at every control step (Resi).
    PerStep,
    /// Residual at chunk boundaries only (C-Resi).
    Chunk,
}

fn parse_policy(s: &str) -> std::result::Result<PolicyKind, String> {
    s.parse()
}

fn parse_episodes(s: &str) -> std::result::Result<usize, String> {
    match s.parse::<i64>() {
        Ok(n) if n >= 1 => Ok(n as usize),
        Ok(n) => Err(format!("must be a positive number of episodes, got {n}")),
        Err(_) => Err(format!("`{s}` is not a number of episodes")),
    }
}

fn load_config(config: Option<&Path>, quick: bool, seed: Option<u64>) -> Result<ExperimentConfig> {
    Ok(ExperimentConfig::load(&ConfigSource {
        quick,
        file: config,
        extra: None,
        seed,
    })?)
}

/// The run directory of a single-stage command: the given one (its own config; --config,
/// --quick and --seed must then be absent) or a new one.
fn open_run(a: &RunArgs, job: &str) -> Result<(ExperimentConfig, RunDir)> {
    match &a.run_dir {
        Some(dir) if dir.join("config.toml").exists() => {
            if a.config.is_some() || a.quick || a.seed.is_some() {
                anyhow::bail!("{} already has a config.toml; --config, --quick and --seed only apply to a new run", dir.display());
            }
            let run = RunDir::new(dir);
            Ok((run.load_config()?, run))
        }
        Some(dir) => {
            let cfg = load_config(a.config.as_deref(), a.quick, a.seed)?;
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            let run = RunDir::new(dir);
            run.init(&cfg)?;
            Ok((cfg, run))
        }
        None => {
            let cfg = load_config(a.config.as_deref(), a.quick, a.seed)?;
            let run = RunDir::create_new(&a.runs, job, cfg.seed)?;
            run.init(&cfg)?;
            Ok((cfg, run))
        }
    }
}

/// The output formats of `replay`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ReplayFormat {
    /// One self-contained HTML page (three.js and the recording inline).
    Html,
    /// A rerun recording (.rrd); needs the `rerun` feature.
    Rrd,
}

/// A plan's binary (default: this one) and each job's threads (default: the CPUs here).
fn plan_exe_threads(exe: Option<PathBuf>, threads: Option<u16>) -> Result<(PathBuf, usize)> {
    let exe = match exe {
        Some(e) => e,
        None => std::env::current_exe().context("the path of this binary")?,
    };
    let threads = threads
        .map(usize::from)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    Ok((exe, threads))
}

/// The pipelines `plan` knows.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum PlanPipeline {
    /// `reproduce`'s jobs.
    Reproduce,
}

/// Where `sweep` runs jobs.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum SweepBackend {
    /// This machine, `--jobs` at once.
    Local,
    /// Ray Core tasks (`python -m resdock.sweep --backend ray`; the Python package's `ray` extra).
    Ray,
    /// submitit's AutoExecutor on Slurm (`python -m resdock.sweep --backend slurm`; the `slurm` extra).
    Slurm,
}

/// The dataset formats of `export-demos`.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum ExportFormat {
    /// LeRobotDataset v3.0, state only (the `lerobot` Python package 0.4.4's format).
    Lerobot,
}

fn run(cli: Cli) -> Result<()> {
    let verbosity = if cli.quiet {
        Verbosity::Quiet
    } else if cli.verbose {
        Verbosity::Verbose
    } else {
        Verbosity::Normal
    };
    let rep = Reporter::new(verbosity);
    match cli.command {
        Command::CollectDemos(a) => {
            let (cfg, run) = open_run(&a, "collect-demos")?;
            collect_demos(&cfg, &run, &rep)?;
        }
        Command::TrainDp(a) => {
            let (cfg, run) = open_run(&a, "train-dp")?;
            train_dp(&cfg, &run, &rep)?;
        }
        Command::DpCurve(a) => {
            let (cfg, run) = open_run(&a, "dp-curve")?;
            dp_curve(&cfg, &run, &rep)?;
        }
        Command::TrainResidual {
            mode,
            learner: learner @ (Learner::Td3 | Learner::SacChunk | Learner::Dsrl),
            resume,
            run: a,
        } => {
            let p = match (learner, mode) {
                (Learner::Td3, Some(Mode::Chunk)) => anyhow::bail!(
                    "the TD3 residual is per-step: `--mode chunk` goes with `--learner ppo`"
                ),
                (Learner::SacChunk, Some(Mode::PerStep)) => anyhow::bail!(
                    "the chunk-SAC residual is chunk-level: `--mode per-step` goes with `--learner ppo` or `td3`"
                ),
                (Learner::Dsrl, Some(_)) => anyhow::bail!(
                    "DSRL steers the DP's noise and adds no residual: `--mode` goes with `--learner ppo`"
                ),
                (Learner::Td3, _) => PolicyKind::Td3,
                (Learner::Dsrl, _) => PolicyKind::Dsrl,
                _ => PolicyKind::SacChunk,
            };
            let (cfg, run) = open_run(&a, p.name())?;
            resdock_experiments::train_offpolicy_slot(&cfg, &run, p, 0, resume, &rep)?;
        }
        Command::TrainResidual {
            mode,
            learner: Learner::Ppo,
            resume,
            run: a,
        } => {
            let stage = match mode.unwrap_or(Mode::PerStep) {
                Mode::PerStep => PpoStage::Residual,
                Mode::Chunk => PpoStage::Chunk,
            };
            let (cfg, run) = open_run(&a, stage.name())?;
            train_ppo(&cfg, &run, stage, resume, &rep)?;
        }
        Command::TrainScratch { resume, run: a } => {
            let (cfg, run) = open_run(&a, "scratch")?;
            train_ppo(&cfg, &run, PpoStage::Scratch, resume, &rep)?;
        }
        Command::Eval {
            policy,
            episodes,
            seed_offset,
            checkpoint,
            eval_override,
            record_failures,
            seed_slot,
            run: a,
        } => {
            let (mut cfg, run) = open_run(&a, "eval")?;
            let mut opts = EvalOptions {
                episodes,
                seed_offset,
                checkpoint,
                variant: None,
                record_failures,
                seed_slot,
            };
            let mut override_text = None;
            if let Some(path) = &eval_override {
                let text = std::fs::read_to_string(path).with_context(|| {
                    format!("reading the evaluation override {}", path.display())
                })?;
                cfg = cfg.with_eval_override(&text, &path.display().to_string())?;
                let stem = path
                    .file_stem()
                    .and_then(|s| s.to_str())
                    .context("the evaluation override needs a file name")?;
                opts.variant = Some(stem.to_string());
                override_text = Some(text);
            }
            evaluate_policy(&cfg, &run, policy, &opts, &rep)?;
            // The override travels with its results (written once they exist, so a failed
            // evaluation leaves no orphan).
            if let Some(text) = override_text {
                write_atomic(
                    &run.eval_dir().join(format!(
                        "{}.override.toml",
                        opts.output_name(policy, cfg.eval.episodes)
                    )),
                    text.as_bytes(),
                )?;
            }
        }
        Command::Reproduce {
            quick,
            resume,
            config,
            seed,
            seeds,
            runs,
        } => {
            let (cfg, run) = match resume {
                Some(dir) => {
                    if config.is_some() || quick || seed.is_some() {
                        anyhow::bail!("--resume continues {} with its own config.toml; drop --config, --quick and --seed", dir.display());
                    }
                    let run = RunDir::new(&dir);
                    // --seeds on a resumed run adds PPO seed slots (trained, then Fig. 4 redrawn).
                    let cfg = match seeds {
                        Some(k) => run.raise_ppo_seeds(k as usize)?,
                        None => run.load_config()?,
                    };
                    (cfg, run)
                }
                None => {
                    let mut cfg = load_config(config.as_deref(), quick, seed)?;
                    if let Some(k) = seeds {
                        cfg.budget.ppo_seeds = k as usize;
                    }
                    let job = if quick {
                        "reproduce-quick"
                    } else {
                        "reproduce"
                    };
                    (cfg.clone(), RunDir::create_new(&runs, job, cfg.seed)?)
                }
            };
            let resuming = run.config().exists();
            let s = reproduce(&cfg, &run, resuming, &rep)?;
            if verbosity > Verbosity::Quiet {
                println!("{}", s.report.table_md);
            }
        }
        Command::Replay {
            run_dir,
            policy,
            compare,
            seed,
            demo,
            dataset,
            checkpoint,
            output,
            format,
        } => {
            if format == ReplayFormat::Rrd && !cfg!(feature = "rerun") {
                anyhow::bail!(
                    "--format rrd needs a binary built with the `rerun` feature: \
                     cargo build --release -p resdock-experiments --features rerun"
                );
            }
            if !run_dir.join("config.toml").exists() {
                anyhow::bail!(
                    "{} is not a run directory (no config.toml)",
                    run_dir.display()
                );
            }
            let t0 = std::time::Instant::now();
            let run = RunDir::new(&run_dir);
            let cfg = run.load_config()?;
            let request = match (demo, dataset) {
                (Some(index), Some(dataset)) => replay::ReplayRequest::Demo { dataset, index },
                _ => replay::ReplayRequest::Policies {
                    policies: policy.map_or(compare, |p| vec![p]),
                    seed: seed.unwrap_or(cfg.eval.seed_base),
                    checkpoint,
                },
            };
            let mut episodes = Vec::new();
            for (ep, origin) in replay::replay_episodes(&cfg, &run, &request)? {
                if verbosity > Verbosity::Quiet && origin != replay::ReplayOrigin::Demonstration {
                    println!("{}: {}", ep.label, origin.describe());
                }
                episodes.push(ep);
            }
            let title = replay::replay_title(&episodes, &run);
            let scene = replay::ReplayScene::kr210(&cfg.task.scene)?;
            match format {
                ReplayFormat::Html => replay::write_replay(
                    &output,
                    &title,
                    &scene,
                    &episodes,
                    1.0 / cfg.task.control_period_s(),
                )?,
                #[cfg(feature = "rerun")]
                ReplayFormat::Rrd => replay::write_rrd(&output, &scene, &episodes)?,
                #[cfg(not(feature = "rerun"))]
                ReplayFormat::Rrd => unreachable!("refused above"),
            }
            if verbosity > Verbosity::Quiet {
                for e in &episodes {
                    println!(
                        "{}: {} in {} steps",
                        e.label,
                        if e.success {
                            "success".to_string()
                        } else {
                            format!(
                                "failed ({})",
                                e.failure.as_deref().unwrap_or("unclassified")
                            )
                        },
                        e.frames.len() - 1
                    );
                }
                let bytes = std::fs::metadata(&output).map(|m| m.len()).unwrap_or(0);
                println!(
                    "replay → {} ({:.1} MB, {:.2} s)",
                    output.display(),
                    bytes as f64 / 1e6,
                    t0.elapsed().as_secs_f64()
                );
            }
        }
        Command::Report { run_dir } => {
            if !run_dir.is_dir() {
                anyhow::bail!("run directory {} does not exist", run_dir.display());
            }
            let s = write_report(&run_dir, &rep)?;
            if verbosity > Verbosity::Quiet {
                println!("{}", s.table_md);
            }
        }
        Command::Study {
            what:
                StudyKind::Dp {
                    run_dir,
                    factors,
                    episodes,
                    list,
                    plan,
                    exe,
                },
        } => {
            let all = resdock_experiments::study::dp_factors();
            let Some(run_dir) = run_dir.filter(|_| !list) else {
                let width = all.iter().map(|f| f.name.len()).max().unwrap_or(0);
                for f in all {
                    println!("{:width$}  {}", f.name, f.what);
                }
                return Ok(());
            };
            let run = RunDir::new(&run_dir);
            let chosen = resdock_experiments::study::select_factors(&factors)?;
            if plan {
                let (exe, threads) = plan_exe_threads(exe, cli.threads)?;
                let jobs = resdock_experiments::study::study_plan(
                    &run,
                    &chosen,
                    episodes,
                    &exe.display().to_string(),
                    threads,
                )?;
                for j in jobs {
                    println!("{}", serde_json::to_string(&j)?);
                }
                return Ok(());
            }
            let rows = resdock_experiments::study::study_dp(&run, &chosen, episodes, &rep)?;
            if verbosity > Verbosity::Quiet {
                print!("{}", resdock_experiments::study::study_markdown(&rows));
            }
        }
        Command::Bench {
            list,
            regimes,
            learners,
            seeds,
            episodes,
            quick,
            config,
            seed,
            run_dir,
            runs,
            resume,
            plan,
            exe,
        } => {
            use resdock_experiments::bench;
            if list {
                for r in bench::REGIMES {
                    println!("{}\n    {}\n", r.name, r.why());
                }
                return Ok(());
            }
            let (opts, run) = match resume {
                Some(dir) => {
                    let given = !regimes.is_empty()
                        || !learners.is_empty()
                        || seeds != 3
                        || episodes.is_some()
                        || quick
                        || config.is_some()
                        || seed.is_some();
                    if given {
                        anyhow::bail!("--resume continues {} with the options it was started with ({}); give no other option", dir.display(), bench::BenchOptions::file(&RunDir::new(&dir)).display());
                    }
                    let run = RunDir::new(&dir);
                    (bench::BenchOptions::load(&run)?, run)
                }
                None => {
                    let opts = bench::BenchOptions {
                        regimes: bench::select_regimes(&regimes)?,
                        learners: bench::select_learners(&learners)?,
                        seeds,
                        episodes,
                        quick,
                        config,
                        seed,
                    };
                    let run = match run_dir {
                        Some(d) => {
                            if bench::BenchOptions::file(&RunDir::new(&d)).exists() {
                                anyhow::bail!("{} already holds a benchmark: continue it with `resdock bench --resume {}`", d.display(), d.display());
                            }
                            std::fs::create_dir_all(&d)
                                .with_context(|| format!("creating {}", d.display()))?;
                            RunDir::new(d)
                        }
                        None => {
                            let s = bench::regime_config(&opts.regimes[0], &opts)?.seed;
                            RunDir::create_new(
                                &runs,
                                if quick { "bench-quick" } else { "bench" },
                                s,
                            )?
                        }
                    };
                    (opts, run)
                }
            };
            if plan {
                let (exe, threads) = plan_exe_threads(exe, cli.threads)?;
                for j in bench::bench_plan(&run, &opts, &exe.display().to_string(), threads)? {
                    println!("{}", serde_json::to_string(&j)?);
                }
                return Ok(());
            }
            let s = bench::bench(&run, &opts, &rep)?;
            if verbosity > Verbosity::Quiet {
                print!("{}", s.markdown.split("\n## ").next().unwrap_or(""));
            }
        }
        Command::Plan {
            pipeline: PlanPipeline::Reproduce,
            run,
            seeds,
            exe,
        } => {
            let (cfg, dir) = match &run.run_dir {
                Some(d) if d.join("config.toml").exists() => {
                    let r = RunDir::new(d);
                    let cfg = match seeds {
                        Some(k) => r.raise_ppo_seeds(k as usize)?,
                        None => r.load_config()?,
                    };
                    (cfg, r)
                }
                _ => {
                    let mut cfg = load_config(run.config.as_deref(), run.quick, run.seed)?;
                    if let Some(k) = seeds {
                        cfg.budget.ppo_seeds = k as usize;
                    }
                    let r = match &run.run_dir {
                        Some(d) => {
                            std::fs::create_dir_all(d)
                                .with_context(|| format!("creating {}", d.display()))?;
                            RunDir::new(d)
                        }
                        None => RunDir::create_new(&run.runs, "reproduce", cfg.seed)?,
                    };
                    r.init(&cfg)?;
                    (cfg, r)
                }
            };
            let (exe, threads) = plan_exe_threads(exe, cli.threads)?;
            let root = std::fs::canonicalize(dir.root())
                .with_context(|| format!("resolving {}", dir.root().display()))?;
            for j in resdock_experiments::reproduce_plan(
                &cfg,
                &exe.display().to_string(),
                &root,
                threads,
            ) {
                println!("{}", serde_json::to_string(&j)?);
            }
        }
        Command::Job { run_dir, id } => {
            let run = RunDir::new(&run_dir);
            let cfg = run.load_config()?;
            let job = resdock_experiments::Job::parse(&id)?;
            resdock_experiments::run_job(&cfg, &run, job, &rep)?;
        }
        Command::Sweep {
            backend: backend @ (SweepBackend::Ray | SweepBackend::Slurm),
            retries,
            log_dir,
            plan,
            address,
            cluster,
            ..
        } => {
            // The Python package's backends; `RESDOCK_PYTHON` names the interpreter it is in.
            let python = std::env::var_os("RESDOCK_PYTHON").unwrap_or_else(|| "python3".into());
            let mut cmd = std::process::Command::new(&python);
            cmd.args(["-m", "resdock.sweep", "--retries", &retries.to_string()])
                .arg("--backend")
                .arg(if matches!(backend, SweepBackend::Ray) {
                    "ray"
                } else {
                    "slurm"
                })
                .arg(&plan);
            if let Some(d) = log_dir {
                cmd.arg("--log-dir").arg(d);
            }
            if let Some(a) = address {
                cmd.args(["--address", &a]);
            }
            if let Some(c) = cluster {
                cmd.args(["--cluster", &c]);
            }
            let st = cmd.status().with_context(|| {
                format!(
                    "starting {} -m resdock.sweep (install the Python package with its extra: pip install ./crates/python[ray] or [slurm])",
                    std::path::Path::new(&python).display()
                )
            })?;
            if !st.success() {
                anyhow::bail!("the sweep failed ({st})");
            }
        }
        Command::Sweep {
            backend: SweepBackend::Local,
            jobs,
            retries,
            log_dir,
            plan,
            ..
        } => {
            let p = resdock_experiments::sweep::read_plan(&plan)?;
            let log_dir = log_dir.unwrap_or_else(|| {
                plan.parent()
                    .unwrap_or(std::path::Path::new("."))
                    .join("sweep-logs")
            });
            let r = resdock_experiments::sweep::sweep_local(
                &p,
                &resdock_experiments::sweep::SweepOptions {
                    jobs,
                    retries,
                    log_dir,
                },
                &rep,
            )?;
            rep.summary(&format!(
                "sweep: {} jobs finished ({:.1} job-seconds)",
                r.finished.len(),
                r.finished.iter().map(|(_, s)| s).sum::<f64>()
            ));
        }
        Command::Teleop {
            run,
            device,
            stream_layout,
            port,
            no_view,
            operator,
            rate_hz,
            stop_after_kept,
            policy,
        } => {
            let (cfg, run) = open_run(&run, "teleop")?;
            let stream_layout = stream_layout
                .as_deref()
                .map(resdock_task::teleop::hid::HidLayout::parse)
                .transpose()?;
            let s = resdock_experiments::teleop::run_teleop(
                &cfg,
                &run,
                &resdock_experiments::teleop::TeleopOptions {
                    device,
                    stream_layout,
                    port: (!no_view).then_some(port),
                    operator,
                    rate_hz,
                    stop_after_kept,
                    policy,
                },
                &rep,
            )?;
            rep.summary(&format!(
                "teleop: {} kept in this sitting → {}",
                s.kept,
                run.demos().display()
            ));
        }
        Command::ExportDemos {
            format: ExportFormat::Lerobot,
            dataset,
            out,
            fps,
        } => {
            #[cfg(feature = "lerobot")]
            {
                let s = resdock_experiments::export_demos_lerobot(&dataset, &out, fps)?;
                rep.summary(&format!(
                    "export-demos: {} episodes, {} frames → {} (LeRobotDataset v3.0)",
                    s.episodes,
                    s.frames,
                    out.display()
                ));
            }
            #[cfg(not(feature = "lerobot"))]
            {
                let _ = (dataset, out, fps);
                anyhow::bail!(
                    "--format lerobot needs a binary built with the `lerobot` feature: \
                     cargo build --release -p resdock-experiments --features lerobot"
                );
            }
        }
        Command::Config {
            config,
            quick,
            seed,
        } => {
            print!(
                "{}",
                load_config(config.as_deref(), quick, seed)?.to_toml_string()?
            );
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let parsed = Cli::try_parse();
    // A job's threads (`--threads`): rayon's global pool, the DP's workers and the env pool
    // all follow RAYON_NUM_THREADS, set before anything reads it.
    if let Ok(Cli {
        threads: Some(n), ..
    }) = &parsed
    {
        std::env::set_var("RAYON_NUM_THREADS", n.to_string());
    }
    resdock_diffusion::init_cpu_threads();
    resdock_diffusion::keep_freed_memory();
    // Ctrl-C: a PPO stage finishes its iteration and checkpoints; otherwise exit at once
    // (every file is written atomically, so the run directory stays consistent).
    let handler = ctrlc::set_handler(|| {
        if resdock_experiments::interrupt::on_signal() {
            eprintln!("\ninterrupted");
            std::process::exit(130);
        }
        eprintln!("\nstopping after the current PPO iteration (a checkpoint is written; Ctrl-C again quits now)");
    });
    if let Err(e) = handler {
        eprintln!(
            "warning: no Ctrl-C handler ({e}); an interrupt loses the current stage's unsaved work"
        );
    }
    let cli = match parsed {
        Ok(c) => c,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(
                e.kind(),
                ErrorKind::DisplayHelp
                    | ErrorKind::DisplayVersion
                    | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
            ) {
                e.exit();
            }
            // One line: clap's first line without the usage block.
            let text = e.render().to_string();
            eprintln!("{}", text.lines().next().unwrap_or("error: bad arguments"));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let msg = error_message(&e);
            if resdock_experiments::interrupt::stop_requested() {
                eprintln!("stopped: {msg}");
                eprintln!("continue with `resdock reproduce --resume <run dir>` (or the stage's own --resume)");
                return ExitCode::from(130);
            }
            eprintln!("error: {msg}");
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes on one line, each cause once: a typed error whose message already
/// shows its source (`{path}: {source}`) does not print the source a second time.
fn error_message(e: &anyhow::Error) -> String {
    let mut msg = String::new();
    for cause in e.chain() {
        let text = cause.to_string().replace('\n', " ");
        if msg.contains(&text) {
            continue;
        }
        if !msg.is_empty() {
            msg.push_str(": ");
        }
        msg.push_str(&text);
    }
    msg
}

#[cfg(test)]
mod tests {
    use super::error_message;

    /// A cause already in the message is not repeated; a new one is appended.
    #[test]
    fn causes_are_printed_once() {
        let io = std::io::Error::new(
            std::io::ErrorKind::NotFound,
            "No such file or directory (os error 2)",
        );
        let e =
            anyhow::Error::new(io).context("runs/x.toml: No such file or directory (os error 2)");
        assert_eq!(
            error_message(&e),
            "runs/x.toml: No such file or directory (os error 2)"
        );
        let e = anyhow::anyhow!("disk full").context("writing runs/x/config.toml");
        assert_eq!(error_message(&e), "writing runs/x/config.toml: disk full");
    }
}
