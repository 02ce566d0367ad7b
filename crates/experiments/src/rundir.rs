//! Run directories `runs/<date>_<job>_<seed>/` and the paths of every artifact in them.
//!
//! ```text
//! config.toml                  the resolved ExperimentConfig
//! timings.csv                  stage,seconds,work,unit (measured wall time per stage)
//! demos/demos.safetensors      EpisodeDataset of the demonstrations; demos/demo_stats.json,
//!                              demos/report.json (written last: the stage is complete)
//! dp/policy.safetensors        the diffusion policy (EMA weights), written once training is complete;
//!                              dp/loss.csv, dp/snapshots/epoch_XXXX.safetensors, dp/summary.json
//!                              (written last: the stage is complete); while training,
//!                              dp/train_state.safetensors (the resumable state, after every epoch)
//! dp/curve.csv                 the DP's success against training epochs (complete when present);
//!                              dp/curve/epoch_XXXX.csv, each snapshot's evaluation (seed,success,…)
//! {residual,chunk,scratch}/    PPO: eval.csv (Fig. 4), metrics.csv, config.json, summary.json,
//!                              checkpoints/{iter_XXXXXX,final}.safetensors (final: the stage is complete)
//! eval/<policy>.csv|json       Table 1 evaluations: per-episode seed,success,steps,return,failure + summary
//! report/table1.md|csv, report/failures.md|csv, report/fig4.svg|png, report/dp_curve.svg|png,
//! report/cost.md (time and memory per stage)
//! clean/                       the "DP on clean demos" ablation: its own config, demos, dp (reproduce)
//! resi-paper/                  the "Resi at the paper's log-std" ablation: its own config and
//!                              residual/ (trained on the run's DP; reproduce)
//! study/                       factor studies (`resdock study dp`): study/dp/<factor>/, dp_factors.csv|md
//! ```

use std::path::{Path, PathBuf};

use crate::config::{ExperimentConfig, PpoStage};
use crate::error::{io_err, write_atomic, ExperimentError, Result};

/// A run directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

/// `YYYYMMDD-HHMMSS` (UTC) of the current time.
pub fn timestamp() -> String {
    let secs = unix_seconds();
    let (y, m, d) = civil_from_days((secs / 86_400) as i64);
    let rem = secs % 86_400;
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// `YYYY-MM-DD` (UTC) of the current time.
pub fn utc_date() -> String {
    let (y, m, d) = civil_from_days((unix_seconds() / 86_400) as i64);
    format!("{y:04}-{m:02}-{d:02}")
}

fn unix_seconds() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

/// (year, month, day) of the proleptic Gregorian calendar for `days` since 1970-01-01
/// (Howard Hinnant's civil-from-days).
fn civil_from_days(days: i64) -> (i64, i64, i64) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

impl RunDir {
    /// An existing or planned run directory at `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// A fresh directory `parent/<date>_<job>_<seed>` (suffixed `-2`, `-3`, … if taken).
    pub fn create_new(parent: &Path, job: &str, seed: u64) -> Result<Self> {
        let base = format!("{}_{job}_{seed}", timestamp());
        let mut k = 1;
        loop {
            let name = if k == 1 {
                base.clone()
            } else {
                format!("{base}-{k}")
            };
            let root = parent.join(name);
            if !root.exists() {
                std::fs::create_dir_all(&root).map_err(io_err(&root))?;
                return Ok(Self { root });
            }
            k += 1;
        }
    }

    /// Writes the resolved config, or checks that the one already there is the same.
    pub fn init(&self, cfg: &ExperimentConfig) -> Result<()> {
        let path = self.config();
        if path.exists() {
            let have = ExperimentConfig::from_resolved_file(&path)?;
            if &have != cfg {
                return Err(ExperimentError::ConfigRange {
                    key: "config".into(),
                    reason: format!(
                        "differs from the one in {} (a run directory keeps one config)",
                        path.display()
                    ),
                });
            }
            return Ok(());
        }
        write_atomic(&path, cfg.to_toml_string()?.as_bytes())
    }

    /// Raises the run's PPO seed count (`budget.ppo_seeds`) to `k` and rewrites its
    /// `config.toml`: seed slots are independent trainings, so a finished run can be given more
    /// of them (`reproduce --resume DIR --seeds K` then trains only the new slots). Lowering
    /// the count is refused — it would orphan trained slots. Returns the updated config.
    pub fn raise_ppo_seeds(&self, k: usize) -> Result<ExperimentConfig> {
        let mut cfg = self.load_config()?;
        if k < cfg.budget.ppo_seeds {
            return Err(ExperimentError::ConfigRange {
                key: "seeds".into(),
                reason: format!("{} already has {} PPO seed slots; a run's slots can be added, not removed (got {k})", self.root.display(), cfg.budget.ppo_seeds),
            });
        }
        if k > cfg.budget.ppo_seeds {
            cfg.budget.ppo_seeds = k;
            cfg.validate()?;
            write_atomic(&self.config(), cfg.to_toml_string()?.as_bytes())?;
        }
        Ok(cfg)
    }

    /// Loads the run's resolved config.
    pub fn load_config(&self) -> Result<ExperimentConfig> {
        let path = self.config();
        if !path.exists() {
            return Err(ExperimentError::MissingArtifact {
                what: "run config",
                path,
                hint: "not a run directory (run a stage without --run-dir, or `resdock reproduce`)"
                    .into(),
            });
        }
        ExperimentConfig::from_resolved_file(&path)
    }

    /// The root.
    pub fn root(&self) -> &Path {
        &self.root
    }
    /// `config.toml`.
    pub fn config(&self) -> PathBuf {
        self.root.join("config.toml")
    }
    /// `timings.csv`.
    pub fn timings(&self) -> PathBuf {
        self.root.join("timings.csv")
    }
    /// `demos/demo_stats.json`: the demonstrations' statistics, overall and per operator tier.
    pub fn demo_stats(&self) -> PathBuf {
        self.root.join("demos").join("demo_stats.json")
    }
    /// `demos/demos.safetensors`.
    pub fn demos(&self) -> PathBuf {
        self.root.join("demos").join("demos.safetensors")
    }
    /// `demos/report.json`, written last by `collect-demos`: its presence means a complete
    /// collection.
    pub fn demo_report(&self) -> PathBuf {
        self.root.join("demos").join("report.json")
    }
    /// `dp/`.
    pub fn dp_dir(&self) -> PathBuf {
        self.root.join("dp")
    }
    /// `dp/snapshots/` (`epoch_XXXX.safetensors`).
    pub fn dp_snapshots(&self) -> PathBuf {
        self.root.join("dp").join("snapshots")
    }
    /// `dp/curve.csv`: the DP's held-out success against training epochs.
    pub fn dp_curve(&self) -> PathBuf {
        self.root.join("dp").join("curve.csv")
    }
    /// `dp/policy.safetensors`.
    pub fn dp_policy(&self) -> PathBuf {
        self.dp_dir().join("policy.safetensors")
    }
    /// `dp/summary.json`, written last by `train-dp`: its presence means a finished training.
    pub fn dp_summary(&self) -> PathBuf {
        self.dp_dir().join("summary.json")
    }
    /// `dp/train_state.safetensors`: the DP training's resumable state (removed once the
    /// training is complete).
    pub fn dp_train_state(&self) -> PathBuf {
        self.dp_dir().join("train_state.safetensors")
    }
    /// `dp/curve/`: one evaluation per DP snapshot (`epoch_XXXX.csv`, the eval CSV format),
    /// from which `dp-curve` resumes snapshot by snapshot.
    pub fn dp_curve_dir(&self) -> PathBuf {
        self.dp_dir().join("curve")
    }
    /// `<stage>/`.
    pub fn ppo_dir(&self, stage: PpoStage) -> PathBuf {
        self.root.join(stage.name())
    }
    /// `<stage>/checkpoints/final.safetensors` (seed slot 0, the one Table 1 evaluates).
    pub fn ppo_final(&self, stage: PpoStage) -> PathBuf {
        self.ppo_slot_final(stage, 0)
    }
    /// The final checkpoint of a stage's seed slot.
    pub fn ppo_slot_final(&self, stage: PpoStage, slot: usize) -> PathBuf {
        self.ppo_slot_dir(stage, slot)
            .join("checkpoints")
            .join("final.safetensors")
    }
    /// The directory of a stage's seed slot: `<stage>/` for slot 0, `<stage>/seed_<j>/` else.
    pub fn ppo_slot_dir(&self, stage: PpoStage, slot: usize) -> PathBuf {
        match slot {
            0 => self.ppo_dir(stage),
            j => self.ppo_dir(stage).join(format!("seed_{j}")),
        }
    }
    /// `eval/`.
    pub fn eval_dir(&self) -> PathBuf {
        self.root.join("eval")
    }
    /// `eval/<policy>.csv`.
    pub fn eval_csv(&self, policy: &str) -> PathBuf {
        self.eval_dir().join(format!("{policy}.csv"))
    }
    /// `report/`.
    pub fn report_dir(&self) -> PathBuf {
        self.root.join("report")
    }

    /// Records a stage's wall time and CPU time in `timings.csv` (replacing an earlier row of
    /// the stage), with the process's peak resident memory so far (`VmHWM`, MiB; empty where
    /// `/proc/self/status` is missing) — in `reproduce` that is the peak over every stage up to
    /// this one. `clock` is what the stage's [`StageClock`] read; its CPU seconds (every thread of the
    /// process, user + system) are empty where the process CPU clock is missing. The last
    /// column, `host_gflops`, is the host's speed right after the stage: the cores' fused
    /// multiply-add rate on every thread at once ([`resdock_gemm::fma_peak`], 50 ms; empty
    /// without AVX2 and FMA), so that stage times from different hours or hosts can be read
    /// against what the cores could do.
    pub fn record_timing(
        &self,
        stage: &str,
        clock: &StageTime,
        work: f64,
        unit: &str,
    ) -> Result<()> {
        let path = self.timings();
        // Jobs of one run side by side (`resdock sweep`) each add their row: read, add and
        // rename under an exclusive lock, so that no row is lost (released on drop).
        let lock_path = self.root.join(".timings.lock");
        let lock = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock_path)
            .map_err(io_err(&lock_path))?;
        lock.lock().map_err(io_err(&lock_path))?;
        let rows: Vec<String> = match std::fs::read_to_string(&path) {
            Ok(t) => t
                .lines()
                .skip(1)
                .filter(|l| l.split(',').next() != Some(stage))
                .map(str::to_string)
                .collect(),
            // Only a missing file is empty: any other read error would drop the earlier rows.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => {
                return Err(ExperimentError::Io {
                    path: path.clone(),
                    source: e,
                })
            }
        };
        let peak = peak_rss_mib()
            .map(|m| format!("{m:.1}"))
            .unwrap_or_default();
        let cpu = clock
            .cpu_seconds
            .map(|c| format!("{c:.3}"))
            .unwrap_or_default();
        let host = resdock_gemm::fma_peak(HOST_PROBE)
            .map(|r| format!("{:.1}", r / 1e9))
            .unwrap_or_default();
        let seconds = clock.seconds;
        // Rows of an older file (no CPU or host column) get empty ones.
        let mut rows: Vec<String> = rows
            .into_iter()
            .map(|r| {
                let missing = TIMINGS_HEADER
                    .split(',')
                    .count()
                    .saturating_sub(r.split(',').count());
                format!("{r}{}", ",".repeat(missing))
            })
            .collect();
        rows.push(format!(
            "{stage},{seconds:.3},{work},{unit},{peak},{cpu},{host}"
        ));
        let text = format!("{TIMINGS_HEADER}\n{}\n", rows.join("\n"));
        write_atomic(&path, text.as_bytes())
    }
}

/// The run directory of the clean-demos ablation: `clean/` inside the run.
pub fn clean_run(run: &RunDir) -> RunDir {
    RunDir::new(run.root().join("clean"))
}

/// The run directory of the paper-log-std ablation: `resi-paper/` inside the run.
pub fn paper_std_run(run: &RunDir) -> RunDir {
    RunDir::new(run.root().join("resi-paper"))
}

/// The header of `timings.csv`: the columns of every row.
const TIMINGS_HEADER: &str = "stage,seconds,work,unit,peak_rss_mib,cpu_seconds,host_gflops";
/// How long [`RunDir::record_timing`]'s host probe runs.
const HOST_PROBE: std::time::Duration = std::time::Duration::from_millis(50);

/// A stage's clock: wall time and this process's CPU time since [`StageClock::start`].
#[derive(Debug, Clone, Copy)]
pub struct StageClock {
    wall: std::time::Instant,
    cpu: Option<f64>,
}

/// What a [`StageClock`] read: wall seconds, and CPU seconds of every thread of the process
/// (user + system; `None` where the process CPU clock is missing). CPU over wall is the number of
/// cores the stage kept busy on average.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct StageTime {
    /// Wall seconds.
    pub seconds: f64,
    /// CPU seconds.
    #[serde(default)]
    pub cpu_seconds: Option<f64>,
}

impl StageClock {
    /// Starts the clock now.
    pub fn start() -> Self {
        Self {
            wall: std::time::Instant::now(),
            cpu: process_cpu_seconds(),
        }
    }

    /// Wall and CPU seconds since the start.
    pub fn read(&self) -> StageTime {
        StageTime {
            seconds: self.wall.elapsed().as_secs_f64(),
            cpu_seconds: match (self.cpu, process_cpu_seconds()) {
                (Some(a), Some(b)) => Some((b - a).max(0.0)),
                _ => None,
            },
        }
    }
}

/// CPU seconds this process has used, every thread, user + system
/// ([`resdock_env::process_cpu_ns`], `CLOCK_PROCESS_CPUTIME_ID`). `None` where the clock is
/// missing.
pub fn process_cpu_seconds() -> Option<f64> {
    resdock_env::process_cpu_ns().map(|ns| ns / 1e9)
}

/// The peak resident set size of this process in MiB (`VmHWM` of `/proc/self/status`, Linux).
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Law: a stage clock's CPU time grows with the work done on it and never exceeds the wall
    /// time times the cores (it would, reading the wrong clock).
    /// Law: the civil date of known day counts (the epoch, a leap day, the day after a
    /// century non-leap February, a date before 1970).
    #[test]
    fn civil_dates_of_known_days() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
        assert_eq!(civil_from_days(47_541), (2100, 3, 1));
        assert_eq!(civil_from_days(-1), (1969, 12, 31));
        assert_eq!(civil_from_days(20_811), (2026, 12, 24));
    }

    #[test]
    fn cpu_time_follows_the_work() {
        let Some(_) = process_cpu_seconds() else {
            return; // no process CPU clock: nothing to read
        };
        let clock = StageClock::start();
        let mut x = 1u64;
        let t = loop {
            for _ in 0..100_000 {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
            }
            let t = clock.read();
            if t.cpu_seconds.unwrap() >= 0.05 || t.seconds > 20.0 {
                break t;
            }
        };
        std::hint::black_box(x);
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
        let cpu = t.cpu_seconds.unwrap();
        assert!(cpu >= 0.05, "{t:?}");
        assert!(cpu <= t.seconds * cores + 0.02, "{t:?}");
    }

    /// Law: a `timings.csv` that exists but cannot be read is an error, never a fresh file that
    /// drops the earlier stages' rows (only a missing file starts empty).
    #[test]
    fn an_unreadable_timings_file_is_an_error_not_a_fresh_start() {
        let dir = std::env::temp_dir().join(format!("resdock_timings_bad_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let run = RunDir::new(&dir);
        let t = StageTime {
            seconds: 1.0,
            cpu_seconds: None,
        };
        // Missing: the first row.
        run.record_timing("a", &t, 1.0, "steps").unwrap();
        assert_eq!(
            std::fs::read_to_string(run.timings())
                .unwrap()
                .lines()
                .count(),
            2
        );
        // Not valid UTF-8 (a read error that is not "not found"): an error, the file untouched.
        std::fs::write(run.timings(), b"stage\xff,seconds\n").unwrap();
        let err = run.record_timing("b", &t, 1.0, "steps").unwrap_err();
        assert!(matches!(err, ExperimentError::Io { .. }), "{err}");
        assert_eq!(
            std::fs::read(run.timings()).unwrap(),
            b"stage\xff,seconds\n"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Law: a row of an older `timings.csv` (no CPU or host column, or no memory column
    /// either) keeps its values and gains empty fields; a stage recorded again replaces its row;
    /// a new row carries the host's speed where the CPU has AVX2 and FMA.
    #[test]
    fn timings_rows_gain_the_cpu_and_host_columns() {
        let dir = std::env::temp_dir().join(format!("resdock_timings_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let run = RunDir::new(&dir);
        std::fs::write(
            run.timings(),
            "stage,seconds,work,unit,peak_rss_mib\ntrain-dp,100.000,10,optimisation steps,50.0\ncollect-demos,1.000,5,kept control steps\n",
        )
        .unwrap();
        let t = StageTime {
            seconds: 2.0,
            cpu_seconds: Some(3.5),
        };
        run.record_timing("eval-dp", &t, 7.0, "env steps").unwrap();
        run.record_timing("eval-dp", &t, 8.0, "env steps").unwrap();
        let text = std::fs::read_to_string(run.timings()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[..3],
            [
                "stage,seconds,work,unit,peak_rss_mib,cpu_seconds,host_gflops",
                "train-dp,100.000,10,optimisation steps,50.0,,",
                "collect-demos,1.000,5,kept control steps,,,",
            ]
        );
        assert_eq!(lines.len(), 4, "{text}");
        // The peak memory (field 4) is the process's, which other tests move.
        let f: Vec<&str> = lines[3].split(',').collect();
        assert_eq!(f.len(), 7, "{text}");
        assert_eq!(
            (&f[..4], f[5]),
            (&["eval-dp", "2.000", "8", "env steps"][..], "3.500")
        );
        match resdock_gemm::fma_peak(std::time::Duration::from_millis(1)) {
            Some(_) => assert!(f[6].parse::<f64>().unwrap() > 0.0, "{text}"),
            None => assert_eq!(f[6], ""),
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
