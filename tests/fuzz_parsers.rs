//! Fuzzed parsers: the experiment and task config loaders, the URDF loader, the demonstration
//! dataset reader and both checkpoint readers, fed arbitrary bytes and structured mutations of
//! valid files (bit flips, byte insertions and deletions, truncations, splices, repeated chunks,
//! numeric tokens replaced by NaN, ±∞, huge, negative or zero, dictionary tokens, a corrupted
//! safetensors header length, edits inside the safetensors JSON header with its length fixed
//! up, and tensor-level edits: dropped, renamed, reshaped, retyped tensors, single elements set
//! to NaN, ∞, huge or negative values, metadata entries dropped, swapped or replaced).
//!
//! Law, per case: the parser returns `Ok` or a typed `Err`, never panics, never hangs (a case
//! may use at most [`CASE_CPU`] of CPU time), never holds more than [`CASE_MEMORY`] at once (a
//! corrupted length that allocates gigabytes is a bug too), and a value it accepts is valid: it
//! passes its own `validate`, its numbers are finite where the type promises it, it
//! round-trips through its writer, and the next consumer in the pipeline takes it without a
//! panic (a URDF's serial chain, a dataset's training windows in `[-1, 1]`, a diffusion
//! checkpoint's sampler, a PPO checkpoint's trainer resume).
//!
//! Stable Rust: `proptest` drives the cases (cargo-fuzz needs nightly). Two modes:
//!
//! - short (CI, inside `cargo test --workspace --release`): [`SHORT_CASES`] cases per target,
//!   from a fixed seed (`RESDOCK_FUZZ_CASES`, `RESDOCK_FUZZ_SEED` change them);
//! - long: `RESDOCK_FUZZ_SECS=600` runs each target for that many seconds, in batches, from a
//!   random seed that it prints. One target at a time:
//!   `RESDOCK_FUZZ_SECS=600 nice -n 19 cargo test --release -p resdock --test fuzz_parsers -- --nocapture --test-threads 1 fuzz_urdf`.
//!
//! A failing case is shrunk by proptest, and its bytes are written to
//! `target/tmp/fuzz_parsers/<target>/failure-e<entry>-<hash>.bin` (the message names the file);
//! `RESDOCK_FUZZ_REPLAY=<file>` (with `RESDOCK_FUZZ_ENTRY=<n>` for a target with several entry
//! points) runs one such file on the test thread, so that a panic shows its backtrace. A case
//! that kills the process (an allocation over [`HARD_ALLOC_LIMIT`], a stack overflow) leaves
//! its input in `target/tmp/fuzz_parsers/<target>/last-input.bin`. Every crash found is kept
//! below as a regression test named after the bug (`regression_*`), and
//! `docs/RELIABILITY.md` ("Fuzzed parsers") lists them with the long runs.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::{Cell, RefCell};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::sample::{select, Index};
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestError, TestRng, TestRunner};
use resdock::diffusion::{
    self, Device, MinMaxNormalizer, PolicyConfig, Sampler, ScheduleConfig, SequenceDataset,
    UnetConfig,
};
use resdock::env::toy::{PointReach, PointReachConfig};
use resdock::env::{EpisodeDataset, SyncVecEnv};
use resdock::kinematics::{self, RobotModel, SerialChain};
use resdock::ppo::{self, PpoConfig};
use resdock::task::DockingConfig;
use resdock_experiments::{ConfigSource, ExperimentConfig};
use safetensors::{Dtype, SafeTensors};

// ---------------------------------------------------------------------------------------------
// Bounds of one case.

/// Cases per target in the short (CI) mode.
const SHORT_CASES: u32 = 256;
/// CPU time one case may use before it counts as a hang (process CPU time while the case runs,
/// so that a fuzz run under `nice -n 19` on a loaded machine is not mistaken for a hang).
const CASE_CPU: Duration = Duration::from_secs(10);
/// Wall time after which a case counts as a hang whatever its CPU time.
const CASE_WALL: Duration = Duration::from_secs(600);
/// The most memory one case may hold at once (its worker thread's live heap bytes).
const CASE_MEMORY: usize = 256 << 20;
/// A single allocation above this is refused (the process aborts, leaving `last-input.bin`):
/// a corrupted length must not take the machine's memory before the case can be judged.
const HARD_ALLOC_LIMIT: usize = 2 << 30;

/// The global allocator of this test binary: the system allocator, with the live and peak
/// heap bytes of the calling thread counted (each case runs on its own thread).
struct CountingAlloc;

thread_local! {
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

fn track(delta: isize) {
    let _ = LIVE.try_with(|live| {
        let v = live.get() + delta;
        live.set(v);
        let _ = PEAK.try_with(|p| p.set(p.get().max(v)));
    });
}

unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > HARD_ALLOC_LIMIT {
            return std::ptr::null_mut();
        }
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            track(layout.size() as isize);
        }
        p
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > HARD_ALLOC_LIMIT {
            return std::ptr::null_mut();
        }
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            track(layout.size() as isize);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        track(-(layout.size() as isize));
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > HARD_ALLOC_LIMIT {
            return std::ptr::null_mut();
        }
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            track(new_size as isize - layout.size() as isize);
        }
        p
    }
}

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

/// User + system CPU time of this process (Linux: `/proc/self/stat`; elsewhere `None`, and
/// only the wall-time bound applies).
fn process_cpu() -> Option<Duration> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // Fields 14 and 15 of proc(5) (utime, stime), counted from field 3 after the name.
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(Duration::from_millis(ticks * 10)) // USER_HZ = 100 on Linux
}

// ---------------------------------------------------------------------------------------------
// Targets.

/// What a case did with its input: accepted it, or refused it with this message.
enum Outcome {
    Accepted,
    Refused(String),
}

/// A parser under test: `run(entry, bytes)` feeds `bytes` to entry point `entry` and returns
/// the outcome, or `Err` when an accepted value breaks a law.
struct Target {
    name: &'static str,
    /// The entry points, by name (a seed or a raw input picks one).
    entries: &'static [&'static str],
    /// Valid files, each with its entry point.
    seeds: fn() -> &'static [(usize, Vec<u8>)],
    kind: Kind,
    run: fn(usize, &[u8]) -> Result<Outcome, String>,
}

/// The input language, which picks the raw-text generator and the token dictionaries.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Toml,
    Xml,
    Safetensors,
}

fn scratch_dir(target: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("fuzz_parsers")
        .join(target);
    std::fs::create_dir_all(&d).expect("a scratch directory under target/tmp");
    d
}

/// A file of one case, named after the case's thread (each case has its own, and tests of one
/// target run side by side), removed when dropped.
struct CaseFile(PathBuf);

impl CaseFile {
    fn new(target: &str, name: &str) -> Self {
        let id = format!("{:?}", std::thread::current().id())
            .replace(|c: char| !c.is_ascii_alphanumeric(), "");
        Self(scratch_dir(target).join(format!("{id}-{name}")))
    }
}

impl Drop for CaseFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn refused(e: impl std::fmt::Display) -> Result<Outcome, String> {
    let msg = e.to_string();
    if msg.trim().is_empty() {
        return Err("refused with an empty error message".into());
    }
    Ok(Outcome::Refused(msg))
}

/// Every float a TOML text holds is finite: no `nan` or `inf` token outside strings and
/// comments (the resolved forms hold integers above `i64::MAX`, which `toml::Table` refuses, so
/// the text is scanned rather than parsed).
fn toml_floats_finite(text: &str, what: &str) -> Result<(), String> {
    for (i, line) in text.lines().enumerate() {
        // `TrainConfig::validate` takes +∞ here on purpose (no clipping; an EMA at its maximum
        // decay from the start): only NaN is refused.
        let key = line.split('=').next().unwrap_or("").trim();
        if matches!(key, "grad_clip_norm" | "ema_power")
            && matches!(line.split('=').nth(1).map(str::trim), Some("inf" | "+inf"))
        {
            continue;
        }
        let mut code = String::new();
        let mut quote: Option<char> = None;
        for c in line.chars() {
            match (quote, c) {
                (None, '#') => break,
                (None, '"' | '\'') => quote = Some(c),
                (Some(q), c) if c == q => quote = None,
                (None, c) => code.push(c),
                _ => {}
            }
        }
        let bad = code
            .split(|c: char| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '+' | '-' | '.')))
            .any(|t| matches!(t, "nan" | "+nan" | "-nan" | "inf" | "+inf" | "-inf"));
        if bad {
            return Err(format!(
                "accepted a non-finite value: {what} line {}: {line}",
                i + 1
            ));
        }
    }
    Ok(())
}

// --- the experiment config ---------------------------------------------------------------

/// The base of the evaluation-override entry: the resolved `--quick` config.
fn quick_config() -> &'static ExperimentConfig {
    static C: OnceLock<ExperimentConfig> = OnceLock::new();
    C.get_or_init(|| {
        ExperimentConfig::load(&ConfigSource {
            quick: true,
            ..Default::default()
        })
        .expect("the quick config")
    })
}

/// The U-Net's documented shape rule, in exact arithmetic: `T_a` a positive multiple of
/// `2^(levels − 1)`, and `T_o·D_o` (the conditioning size) representable.
fn check_unet_shapes(
    obs_horizon: usize,
    action_horizon: usize,
    obs_dim: usize,
    levels: usize,
) -> Result<(), String> {
    let m = u32::try_from(levels.saturating_sub(1))
        .ok()
        .and_then(|s| 1u128.checked_shl(s))
        .filter(|m| *m <= u64::MAX as u128);
    match m {
        Some(m) if action_horizon > 0 && (action_horizon as u128).is_multiple_of(m) => {}
        _ => return Err(format!("accepted T_a = {action_horizon} with {levels} U-Net levels (T_a must be a multiple of 2^(levels − 1))")),
    }
    if obs_horizon.checked_mul(obs_dim).is_none() {
        return Err(format!(
            "accepted T_o = {obs_horizon} with D_o = {obs_dim}: T_o·D_o overflows"
        ));
    }
    Ok(())
}

/// An accepted experiment config: valid, finite, and read back equal from its resolved file.
fn check_experiment_config(cfg: &ExperimentConfig) -> Result<(), String> {
    cfg.validate()
        .map_err(|e| format!("accepted a config its own validate refuses: {e}"))?;
    check_unet_shapes(
        cfg.dp.obs_horizon,
        cfg.dp.action_horizon,
        resdock::task::observation::OBS_DIM,
        cfg.dp.down_dims.len(),
    )?;
    let text = cfg
        .to_toml_string()
        .map_err(|e| format!("accepted a config that does not serialise: {e}"))?;
    toml_floats_finite(&text, "the resolved config")?;
    let p = CaseFile::new("config_experiment", "resolved.toml");
    std::fs::write(&p.0, &text).map_err(|e| e.to_string())?;
    let back = ExperimentConfig::from_resolved_file(&p.0)
        .map_err(|e| format!("the resolved form of an accepted config is refused: {e}"))?;
    if &back != cfg {
        return Err("the resolved form reads back different".into());
    }
    Ok(())
}

const EXPERIMENT_ENTRIES: &[&str] = &[
    "load (--quick, extra)",
    "with_eval_override",
    "from_resolved_file",
];

fn experiment_seeds() -> &'static [(usize, Vec<u8>)] {
    static S: OnceLock<Vec<(usize, Vec<u8>)>> = OnceLock::new();
    S.get_or_init(|| {
        let user = "seed = 3\n[task.reward]\nhold_steps = 4\n[task.scene]\nclearance = 0.0015\n[demos]\nn = 4\n[demos.human]\nstandoff_m = 0.05\n[dp]\nepochs = 2\nlr = 1e-4\ndown_dims = [8, 16]\n[residual]\nalpha = 0.2\nactor = { hidden = [8] }\n[eval]\nepisodes = 3\n[budget]\nnum_envs = 2\nthreads = 1\n";
        let eval = "[task.observation]\nnoise = true\nposition_noise_m = 0.001\n[task.scene]\nclearance = 0.0015\n[eval]\nepisodes = 5\nseed_base = 900000\n[dp]\nddim_steps = 4\n";
        vec![
            (0, resdock_experiments::QUICK_TOML.as_bytes().to_vec()),
            (0, resdock_experiments::DEFAULT_TOML.as_bytes().to_vec()),
            (0, user.as_bytes().to_vec()),
            (1, eval.as_bytes().to_vec()),
            (2, quick_config().to_toml_string().expect("serialises").into_bytes()),
        ]
    })
}

fn run_experiment(entry: usize, bytes: &[u8]) -> Result<Outcome, String> {
    let text = String::from_utf8_lossy(bytes);
    let result = match entry {
        0 => ExperimentConfig::load(&ConfigSource {
            quick: true,
            extra: Some(&text),
            ..Default::default()
        }),
        1 => quick_config().with_eval_override(&text, "fuzz"),
        _ => {
            let p = CaseFile::new("config_experiment", "input.toml");
            std::fs::write(&p.0, bytes).map_err(|e| e.to_string())?;
            ExperimentConfig::from_resolved_file(&p.0)
        }
    };
    match result {
        Ok(cfg) => check_experiment_config(&cfg).map(|()| Outcome::Accepted),
        Err(e) => refused(e),
    }
}

static CONFIG_EXPERIMENT: Target = Target {
    name: "config_experiment",
    entries: EXPERIMENT_ENTRIES,
    seeds: experiment_seeds,
    kind: Kind::Toml,
    run: run_experiment,
};

// --- the task config ---------------------------------------------------------------------

fn task_seeds() -> &'static [(usize, Vec<u8>)] {
    static S: OnceLock<Vec<(usize, Vec<u8>)>> = OnceLock::new();
    S.get_or_init(|| {
        let overrides = "[reward]\nhold_steps = 3\nposition_tolerance_m = 0.002\n[episode]\ntime_limit = 200\n[randomization]\nback_min_m = 0.1\nback_max_m = 0.2\n[observation]\nnoise = true\n[scene]\nclearance = 0.0005\n";
        vec![
            (0, DockingConfig::default().to_toml_string().into_bytes()),
            (1, resdock::task::DEFAULT_CONFIG_TOML.as_bytes().to_vec()),
            (1, overrides.as_bytes().to_vec()),
        ]
    })
}

fn run_task(entry: usize, bytes: &[u8]) -> Result<Outcome, String> {
    let text = String::from_utf8_lossy(bytes);
    let result = if entry == 0 {
        DockingConfig::from_toml_str(&text)
    } else {
        DockingConfig::with_overrides(&text)
    };
    let cfg = match result {
        Ok(c) => c,
        Err(e) => return refused(e),
    };
    cfg.validate()
        .map_err(|e| format!("accepted a config its own validate refuses: {e}"))?;
    let text = cfg.to_toml_string();
    toml_floats_finite(&text, "the resolved task config")?;
    let back = DockingConfig::from_toml_str(&text)
        .map_err(|e| format!("the resolved form of an accepted config is refused: {e}"))?;
    if back != cfg {
        return Err("the resolved form reads back different".into());
    }
    Ok(Outcome::Accepted)
}

static CONFIG_TASK: Target = Target {
    name: "config_task",
    entries: &["from_toml_str", "with_overrides"],
    seeds: task_seeds,
    kind: Kind::Toml,
    run: run_task,
};

// --- the URDF ----------------------------------------------------------------------------

/// A small robot with every collision shape and joint type, so that mutations reach every
/// branch of the converter.
const SMALL_URDF: &str = r#"<?xml version="1.0"?>
<robot name="small">
  <link name="base_link">
    <inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="5"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
    <collision name="c0"><origin xyz="0 0 0.05" rpy="0 0 0"/><geometry><box size="0.2 0.2 0.1"/></geometry></collision>
  </link>
  <link name="l1">
    <inertial><mass value="2.5"/><inertia ixx="0.01" ixy="0.001" ixz="0" iyy="0.02" iyz="0" izz="0.03"/></inertial>
    <collision><geometry><cylinder radius="0.05" length="0.3"/></geometry></collision>
    <collision><origin xyz="0 0 0.3" rpy="1.5708 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
  </link>
  <link name="l2"><collision><geometry><capsule radius="0.04" length="0.2"/></geometry></collision></link>
  <link name="l3"><collision><geometry><mesh filename="package://small/l3.stl" scale="1 1 1"/></geometry></collision></link>
  <link name="tool0"/>
  <joint name="j1" type="revolute">
    <parent link="base_link"/><child link="l1"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="100" velocity="2"/>
  </joint>
  <joint name="j2" type="prismatic">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.3" rpy="0 1.5708 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.5" effort="50" velocity="0.5"/>
  </joint>
  <joint name="j3" type="continuous">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0.1 0 0" rpy="0 0 0.7"/><axis xyz="0 1 0"/>
  </joint>
  <joint name="flange" type="fixed">
    <parent link="l3"/><child link="tool0"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
  </joint>
</robot>"#;

fn urdf_seeds() -> &'static [(usize, Vec<u8>)] {
    static S: OnceLock<Vec<(usize, Vec<u8>)>> = OnceLock::new();
    S.get_or_init(|| {
        vec![
            (0, kinematics::KR210_URDF.as_bytes().to_vec()),
            (0, SMALL_URDF.as_bytes().to_vec()),
        ]
    })
}

/// The invariants `RobotModel` documents: names unique, every joint's links exist, at most one
/// parent per link, no loop, finite numbers (positions limits may be ±∞), unit axes on movable
/// joints, `lower ≤ upper`, non-negative mass, effort and velocity, positive shape sizes.
fn check_model(m: &RobotModel) -> Result<(), String> {
    let fin = |what: &str, vs: &[f64]| match vs.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(format!("accepted {what} = {v}")),
        None => Ok(()),
    };
    let iso = |what: &str, o: &nalgebra::Isometry3<f64>| {
        fin(what, o.translation.vector.as_slice())?;
        fin(what, o.rotation.coords.as_slice())?;
        if (o.rotation.coords.norm() - 1.0).abs() > 1e-9 {
            return Err(format!(
                "accepted a rotation of {what} that is not a unit quaternion: {:?}",
                o.rotation.coords
            ));
        }
        Ok(())
    };
    let mut names = BTreeSet::new();
    for l in m.links() {
        if !names.insert(&l.name) {
            return Err(format!("two links named {}", l.name));
        }
        let i = &l.inertial;
        fin(&format!("link {} mass", l.name), &[i.mass])?;
        if i.mass < 0.0 {
            return Err(format!("accepted link {} mass {}", l.name, i.mass));
        }
        fin(&format!("link {} inertia", l.name), i.inertia.as_slice())?;
        iso(&format!("link {} inertial origin", l.name), &i.origin)?;
        for c in &l.collisions {
            iso(&format!("link {} collision origin", l.name), &c.origin)?;
            let sizes: Vec<f64> = match &c.shape {
                kinematics::CollisionShape::Box { half_extents } => {
                    half_extents.as_slice().to_vec()
                }
                kinematics::CollisionShape::Cylinder { radius, length }
                | kinematics::CollisionShape::Capsule { radius, length } => vec![*radius, *length],
                kinematics::CollisionShape::Sphere { radius } => vec![*radius],
                kinematics::CollisionShape::Mesh { scale, .. } => {
                    fin(&format!("link {} mesh scale", l.name), scale.as_slice())?;
                    vec![]
                }
                other => return Err(format!("unknown collision shape {other:?}")),
            };
            if let Some(s) = sizes.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
                return Err(format!("accepted link {} collision size {s}", l.name));
            }
        }
    }
    let mut joints = BTreeSet::new();
    for j in m.joints() {
        if !joints.insert(&j.name) {
            return Err(format!("two joints named {}", j.name));
        }
        for link in [&j.parent, &j.child] {
            if m.link(link).is_none() {
                return Err(format!("joint {} names an unknown link {link}", j.name));
            }
        }
        iso(&format!("joint {} origin", j.name), &j.origin)?;
        let a = j.axis.into_inner();
        fin(&format!("joint {} axis", j.name), a.as_slice())?;
        if (a.norm() - 1.0).abs() > 1e-9 {
            return Err(format!(
                "accepted joint {} with an axis of norm {} ({a:?})",
                j.name,
                a.norm()
            ));
        }
        let lim = &j.limits;
        if lim.lower.is_nan() || lim.upper.is_nan() || lim.lower > lim.upper {
            return Err(format!(
                "accepted joint {} limits [{}, {}]",
                j.name, lim.lower, lim.upper
            ));
        }
        for (what, v) in [("effort", lim.effort), ("velocity", lim.velocity)] {
            // NaN fails this too.
            if v.is_nan() || v < 0.0 {
                return Err(format!("accepted joint {} {what} = {v}", j.name));
            }
        }
    }
    // No loop: every parent walk reaches a root within as many steps as there are links.
    for l in m.links() {
        let mut link = l.name.as_str();
        for _ in 0..=m.links().len() {
            match m.parent_joint(link) {
                Some(j) => link = &j.parent,
                None => break,
            }
        }
        if m.parent_joint(link).is_some() {
            return Err(format!("accepted a kinematic loop through {}", l.name));
        }
    }
    Ok(())
}

fn run_urdf(_: usize, bytes: &[u8]) -> Result<Outcome, String> {
    let m = match RobotModel::from_urdf_str(&String::from_utf8_lossy(bytes)) {
        Ok(m) => m,
        Err(e) => return refused(e),
    };
    check_model(&m)?;
    // The next consumer: the serial chain base_link → tool0 and its forward kinematics at the
    // joint position nearest zero (errors are fine, panics are not).
    if let Ok(chain) = SerialChain::new(&m, kinematics::KR210_BASE, kinematics::KR210_TOOL0) {
        let q: Vec<f64> = chain
            .lower_limits()
            .iter()
            .zip(chain.upper_limits())
            .map(|(lo, hi)| 0f64.clamp(*lo, *hi))
            .collect();
        let _ = chain.tip_pose(&q);
        let mut frames = vec![nalgebra::Isometry3::identity(); chain.dof()];
        let _ = chain.frames(&q, &mut frames);
    }
    Ok(Outcome::Accepted)
}

static URDF: Target = Target {
    name: "urdf",
    entries: &["RobotModel::from_urdf_str"],
    seeds: urdf_seeds,
    kind: Kind::Xml,
    run: run_urdf,
};

// --- the demonstration dataset -------------------------------------------------------------

fn small_dataset() -> EpisodeDataset {
    let lens = [3usize, 1, 4];
    let (d_o, d_a) = (3, 2);
    let n: usize = lens.iter().sum();
    let obs = (0..n * d_o).map(|i| (i as f32 * 0.37).sin()).collect();
    let actions = (0..n * d_a)
        .map(|i| (i as f32 * 0.11).cos() * 0.5)
        .collect();
    let ends = vec![3, 4, 8];
    let meta = BTreeMap::from([
        ("task".to_string(), "fuzz".to_string()),
        ("observation.frame".to_string(), "goal-relative".to_string()),
    ]);
    EpisodeDataset::new(d_o, d_a, obs, actions, ends, meta).expect("a valid dataset")
}

fn dataset_bytes(ds: &EpisodeDataset, tag: &str) -> Vec<u8> {
    let p = scratch_dir("seeds").join(format!("{tag}.safetensors"));
    ds.save(&p).expect("saves");
    StFile::canonical(std::fs::read(&p).expect("reads"))
}

fn dataset_seeds() -> &'static [(usize, Vec<u8>)] {
    static S: OnceLock<Vec<(usize, Vec<u8>)>> = OnceLock::new();
    S.get_or_init(|| {
        let empty = EpisodeDataset::new(3, 2, vec![], vec![], vec![], BTreeMap::new())
            .expect("an empty dataset");
        vec![
            (0, dataset_bytes(&small_dataset(), "dataset")),
            (0, dataset_bytes(&empty, "empty")),
            (0, dp_seed().clone()),
        ]
    })
}

/// The invariants `EpisodeDataset` documents, its file round trip, and the training windows
/// built from it (normalised into `[-1, 1]`, finite).
fn run_dataset(_: usize, bytes: &[u8]) -> Result<Outcome, String> {
    let p = CaseFile::new("dataset", "input.safetensors");
    std::fs::write(&p.0, bytes).map_err(|e| e.to_string())?;
    let ds = match EpisodeDataset::load(&p.0) {
        Ok(d) => d,
        Err(e) => return refused(e),
    };
    let (d_o, d_a, n) = (ds.obs_dim(), ds.action_dim(), ds.num_steps());
    if d_o == 0 || d_a == 0 || ds.obs().len() != n * d_o || ds.actions().len() != n * d_a {
        return Err(format!(
            "accepted inconsistent shapes: D_o {d_o}, D_a {d_a}, N {n}, {} obs, {} actions",
            ds.obs().len(),
            ds.actions().len()
        ));
    }
    if let Some(v) = ds.obs().iter().chain(ds.actions()).find(|v| !v.is_finite()) {
        return Err(format!("accepted a non-finite value {v}"));
    }
    let ends = ds.episode_ends();
    if ends.windows(2).any(|w| w[0] >= w[1])
        || ends.first() == Some(&0)
        || ends.last().copied().unwrap_or(0) != n
    {
        return Err(format!("accepted episode ends {ends:?} for {n} steps"));
    }
    let back_path = CaseFile::new("dataset", "back.safetensors");
    ds.save(&back_path.0)
        .map_err(|e| format!("an accepted dataset does not save: {e}"))?;
    let back = EpisodeDataset::load(&back_path.0)
        .map_err(|e| format!("an accepted dataset does not read back: {e}"))?;
    if back != ds {
        return Err("the dataset reads back different".into());
    }
    match SequenceDataset::from_episode_dataset(&ds, 2, 4, None) {
        Err(_) => {}
        Ok(seq) => {
            if seq.len() != n {
                return Err(format!("{} training windows for {n} steps", seq.len()));
            }
            let (mut o, mut a) = (Vec::new(), Vec::new());
            for i in 0..seq.len().min(64) {
                seq.push_sample(i, &mut o, &mut a)
                    .map_err(|e| format!("window {i}: {e}"))?;
            }
            if let Some(v) = o
                .iter()
                .chain(&a)
                .find(|v| !(v.is_finite() && v.abs() <= 1.0 + 1e-3))
            {
                return Err(format!("a normalised training value {v} outside [-1, 1]"));
            }
        }
    }
    Ok(Outcome::Accepted)
}

static DATASET: Target = Target {
    name: "dataset",
    entries: &["EpisodeDataset::load"],
    seeds: dataset_seeds,
    kind: Kind::Safetensors,
    run: run_dataset,
};

// --- the diffusion-policy checkpoint ---------------------------------------------------------

/// A tiny, valid (untrained) diffusion-policy checkpoint: `T_o = 2`, `T_a = 8`, `D_o = 3`,
/// `D_a = 2`, two U-Net levels of widths 8 and 16, 10 diffusion steps.
fn dp_seed() -> &'static Vec<u8> {
    static B: OnceLock<Vec<u8>> = OnceLock::new();
    B.get_or_init(|| {
        let unet = UnetConfig {
            down_dims: vec![8, 16],
            kernel_size: 3,
            n_groups: 4,
            diffusion_step_embed_dim: 8,
            ..UnetConfig::default()
        };
        let schedule = ScheduleConfig {
            num_train_timesteps: 10,
            ..ScheduleConfig::default()
        };
        let mut pcfg = PolicyConfig::new(2, 8, 3, 2, unet, schedule);
        pcfg.data_tags
            .insert("observation.frame".into(), "goal-relative".into());
        let tr = diffusion::Trainer::new(pcfg, diffusion::TrainConfig::default(), &Device::Cpu)
            .expect("a trainer");
        let norm = |d: usize| {
            MinMaxNormalizer::from_min_max(vec![-1.0; d], vec![2.0; d]).expect("a normaliser")
        };
        StFile::canonical(
            tr.checkpoint(norm(3), norm(2), 1)
                .expect("a checkpoint")
                .to_bytes()
                .expect("serialises"),
        )
    })
}

fn dp_seeds() -> &'static [(usize, Vec<u8>)] {
    static S: OnceLock<Vec<(usize, Vec<u8>)>> = OnceLock::new();
    S.get_or_init(|| {
        vec![
            (0, dp_seed().clone()),
            (0, ppo_seeds()[0].1.clone()),
            (0, dataset_bytes(&small_dataset(), "dataset-for-dp")),
        ]
    })
}

fn run_dp(_: usize, bytes: &[u8]) -> Result<Outcome, String> {
    let ck = match diffusion::Checkpoint::from_bytes(bytes, "fuzz") {
        Ok(c) => c,
        Err(e) => return refused(e),
    };
    let cfg = ck.config();
    cfg.validate()
        .map_err(|e| format!("accepted a config its own validate refuses: {e}"))?;
    check_unet_shapes(
        cfg.obs_horizon,
        cfg.action_horizon,
        cfg.obs_dim,
        cfg.unet.down_dims.len(),
    )?;
    for (what, n, d) in [
        ("obs", ck.obs_normalizer(), cfg.obs_dim),
        ("action", ck.action_normalizer(), cfg.action_dim),
    ] {
        if n.dim() != d
            || n.min().iter().chain(n.max()).any(|v| !v.is_finite())
            || n.min().iter().zip(n.max()).any(|(a, b)| a > b)
        {
            return Err(format!("accepted a bad {what} normaliser {n:?}"));
        }
    }
    for (k, t) in ck.weights() {
        let v = t
            .flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(|e| format!("tensor {k}: {e}"))?;
        if v.iter().any(|x| !x.is_finite()) {
            return Err(format!("accepted non-finite weights in {k}"));
        }
    }
    // Round trip through the writer.
    let again = ck
        .to_bytes()
        .map_err(|e| format!("an accepted checkpoint does not serialise: {e}"))?;
    let back = diffusion::Checkpoint::from_bytes(&again, "round trip")
        .map_err(|e| format!("an accepted checkpoint does not read back: {e}"))?;
    if back.config() != ck.config()
        || back.obs_normalizer() != ck.obs_normalizer()
        || back.action_normalizer() != ck.action_normalizer()
        || back.epochs() != ck.epochs()
        || back.steps() != ck.steps()
        || back.weights().len() != ck.weights().len()
    {
        return Err("the checkpoint reads back different".into());
    }
    // The next consumer: a checkpoint of the seed's shape contract runs its sampler.
    let seed_spec = PolicyConfig::new(2, 8, 3, 2, UnetConfig::default(), ScheduleConfig::default())
        .chunk_spec();
    if ck.check_spec(&seed_spec).is_ok() {
        let _ = ck.build_model(&Device::Cpu);
        if let Ok(mut pol) = diffusion::DiffusionPolicy::from_checkpoint(
            &ck,
            Sampler::Ddim { steps: 1 },
            0,
            &Device::Cpu,
        ) {
            let mut chunk = vec![0.0f32; 8 * 2];
            let _ = pol.predict(&[0.1f32; 2 * 3], 1, &mut chunk);
        }
    }
    Ok(Outcome::Accepted)
}

static DP_CHECKPOINT: Target = Target {
    name: "dp_checkpoint",
    entries: &["diffusion::Checkpoint::from_bytes"],
    seeds: dp_seeds,
    kind: Kind::Safetensors,
    run: run_dp,
};

// --- the PPO checkpoint --------------------------------------------------------------------

fn point_reach_venv() -> SyncVecEnv<PointReach> {
    SyncVecEnv::new(vec![
        PointReach::new(PointReachConfig::default()).expect("an env")
    ])
    .expect("a vector env")
}

/// Two tiny, valid (untrained) PPO-from-scratch checkpoints on `PointReach` (4-D observations,
/// 2-D actions): one plain, one with the return normaliser's statistics.
fn ppo_seeds() -> &'static [(usize, Vec<u8>)] {
    static S: OnceLock<Vec<(usize, Vec<u8>)>> = OnceLock::new();
    S.get_or_init(|| {
        let mut out = Vec::new();
        for (tag, reward_norm) in [("ppo", false), ("ppo-reward-norm", true)] {
            let mut c = PpoConfig::scratch();
            c.actor.hidden = vec![4];
            c.critic.hidden = vec![4];
            c.num_steps = 4;
            c.reward_norm = reward_norm;
            let mut venv = point_reach_venv();
            let mut tr = ppo::Trainer::new(&c, &mut venv, None).expect("a trainer");
            let p = scratch_dir("seeds").join(format!("{tag}.safetensors"));
            tr.save_checkpoint(&p).expect("saves");
            out.push((0, StFile::canonical(std::fs::read(&p).expect("reads"))));
        }
        out.push((0, dp_seed().clone()));
        out
    })
}

fn run_ppo(_: usize, bytes: &[u8]) -> Result<Outcome, String> {
    let p = CaseFile::new("ppo_checkpoint", "input.safetensors");
    std::fs::write(&p.0, bytes).map_err(|e| e.to_string())?;
    let ck = match ppo::Checkpoint::load(&p.0) {
        Ok(c) => c,
        Err(e) => return refused(e),
    };
    ck.config
        .validate()
        .map_err(|e| format!("accepted a config its own validate refuses: {e}"))?;
    if let Some(s) = ck.reward_norm_stats {
        // The rule the return normaliser applies when a run resumes from these statistics.
        ppo::ReturnNormalizer::new(1, 0.99, 5.0)
            .and_then(|mut r| r.set_stats(s))
            .map_err(|e| format!("accepted return-normaliser statistics {s:?}: {e}"))?;
    }
    for (name, var) in ck.agent.named_vars() {
        let v = var
            .as_tensor()
            .flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(|e| format!("{name}: {e}"))?;
        if v.iter().any(|x| !x.is_finite()) {
            return Err(format!("accepted non-finite weights in {name}"));
        }
    }
    // The next consumer: a run resumes from it (errors are fine, panics are not).
    let mut venv = point_reach_venv();
    let _ = ppo::Trainer::resume(&p.0, &mut venv, None);
    Ok(Outcome::Accepted)
}

static PPO_CHECKPOINT: Target = Target {
    name: "ppo_checkpoint",
    entries: &["ppo::Checkpoint::load"],
    seeds: ppo_seeds,
    kind: Kind::Safetensors,
    run: run_ppo,
};

// ---------------------------------------------------------------------------------------------
// Inputs and mutations.

/// Replacements for a numeric token: NaN, ±∞, huge, negative, zero, boundary integers.
const NUMBERS_TOML: &[&str] = &[
    "nan",
    "inf",
    "-inf",
    "+inf",
    "-nan",
    "1e308",
    "1.8e308",
    "-1e308",
    "1e-320",
    "-1",
    "-1.0",
    "0",
    "0.0",
    "-0.0",
    "1",
    "2",
    "3",
    "65",
    "1000",
    "1000000000",
    "100000000000",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "9223372036854775808",
    "18446744073709551616",
    "0.5",
    "1e9",
    "3.4e38",
];
const NUMBERS_XML: &[&str] = &[
    "NaN",
    "nan",
    "inf",
    "-inf",
    "INF",
    "-Infinity",
    "1e308",
    "1e155",
    "-1e155",
    "1e400",
    "-1e308",
    "1e-320",
    "1e-200",
    "-1",
    "0",
    "-0",
    "1",
    "1e9",
    "18446744073709551616",
    "0x10",
    "1,5",
    "",
    "3.4e38",
];
const NUMBERS_JSON: &[&str] = &[
    "-1",
    "0",
    "1",
    "2",
    "3",
    "65",
    "1000",
    "1000000",
    "1000000000",
    "1000000000000",
    "4294967295",
    "4294967296",
    "9223372036854775807",
    "18446744073709551615",
    "18446744073709551616",
    "1e308",
    "1e400",
    "-1e308",
    "0.5",
    "1.5",
    "null",
    "true",
    "\\\"x\\\"",
    "[]",
    "{}",
    "NaN",
];
const DICT_TOML: &[&str] = &[
    "[",
    "]",
    "[[",
    "]]",
    "{",
    "}",
    "=",
    "\"",
    "'",
    "'''",
    "\"\"\"",
    "\n",
    "#",
    ",",
    ".",
    "\\u0000",
    "\\",
    "nan",
    "inf",
    "-1",
    "1e400",
    "[task]\n",
    "[dp]\n",
    "[budget]\n",
    "[task.scene]\n",
    "[demos.human.terms]\n",
    "[[residual]]\n",
    "x = 1\n",
    "a.b.c = 1\n",
    "seed = -1\n",
    "1979-05-27T07:32:00Z",
    "true",
    "[]",
    "{}",
    "{ a = 1 }",
    "[1, \"a\"]",
    "\"\\uD800\"",
    "\u{feff}",
    "\r\n",
];
const DICT_XML: &[&str] = &[
    "<", ">", "/>", "</", "\"", "'", "=", "&", "&amp;", "&#0;", "&#x10FFFF;", "&unknown;", "<![CDATA[", "]]>", "<!--", "-->", "<?xml version=\"1.0\"?>",
    "<!DOCTYPE robot [<!ENTITY a \"aaaaaaaaaa\">]>", "<link name=\"x\"/>", "<link name=\"base_link\"/>", "<joint name=\"j\" type=\"fixed\"><parent link=\"x\"/><child link=\"tool0\"/></joint>",
    "<joint name=\"k\" type=\"revolute\"><parent link=\"tool0\"/><child link=\"base_link\"/><axis xyz=\"0 0 1\"/><limit lower=\"0\" upper=\"1\" effort=\"1\" velocity=\"1\"/></joint>",
    "type=\"floating\"", "type=\"planar\"", "type=\"spherical\"", "type=\"bogus\"", "<robot name=\"r\">", "</robot>", "<inertial/>", "<limit/>", "<axis xyz=\"0 0 0\"/>",
    "<origin/>", "<geometry/>", "<mesh filename=\"\"/>", " xyz=\"1 2\"", " rpy=\"1 2 3 4\"", "\u{0}", "\u{feff}",
];
const DICT_JSON: &[&str] = &[
    "{",
    "}",
    "[",
    "]",
    ",",
    ":",
    "\"",
    "\\",
    "\\u0000",
    "\\\"",
    "null",
    "{\\\"a\\\":1}",
    "\"format\":\"x\",",
    "\"__metadata__\":{},",
    "\"dtype\":\"F64\",",
    "\"dtype\":\"BOOL\",",
    "\"shape\":[],",
    "\"data_offsets\":[0,0],",
];
/// Values a tensor element is set to.
const VALUES: &[f64] = &[
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    3.4e38,
    -3.4e38,
    1e300,
    -1.0,
    0.0,
    -0.0,
    1e-45,
    2147483648.0,
    -9.3e18,
    1e19,
    65504.0,
    1e9,
];
const DTYPES: &[Dtype] = &[
    Dtype::F32,
    Dtype::F64,
    Dtype::F16,
    Dtype::BF16,
    Dtype::I64,
    Dtype::I32,
    Dtype::I16,
    Dtype::I8,
    Dtype::U8,
    Dtype::U16,
    Dtype::U32,
    Dtype::U64,
    Dtype::BOOL,
];

/// A case's input: raw bytes for an entry point, or a seed file with mutations applied in order.
#[derive(Debug, Clone)]
enum Input {
    Raw { entry: Index, bytes: Vec<u8> },
    Mutated { seed: Index, muts: Vec<Mut> },
}

#[derive(Debug, Clone)]
enum Mut {
    FlipBit(Index, u8),
    SetByte(Index, u8),
    Insert(Index, Vec<u8>),
    Delete(Index, u8),
    Truncate(Index),
    /// Copy `len` bytes from `from` to `to`.
    Splice {
        from: Index,
        len: u16,
        to: Index,
    },
    /// Repeat `len` bytes at `at` `times` times (deep nesting, long lists).
    Repeat {
        at: Index,
        len: u8,
        times: u16,
    },
    /// Replace the `nth` numeric token.
    Token {
        nth: Index,
        with: &'static str,
    },
    /// Insert a dictionary token.
    Dict {
        at: Index,
        token: &'static str,
    },
    /// A text mutation inside a safetensors file's JSON header, the header length fixed up.
    InHeader(Box<Mut>),
    /// The safetensors header length rewritten.
    HeaderLen(LenEdit),
    /// A tensor-level edit of a safetensors file.
    Tensor(TensorMut),
}

#[derive(Debug, Clone)]
enum LenEdit {
    Delta(i16),
    Set(u64),
    /// The file length minus this.
    FileMinus(u8),
}

#[derive(Debug, Clone)]
enum TensorMut {
    Drop(Index),
    /// Rename to another tensor's name (replacing it), or to `x` when the flag is set.
    Rename(Index, Index, bool),
    Reshape(Index, Reshape),
    /// Relabel the bytes with another dtype (1-D, as many whole elements as the bytes hold).
    Retype(Index, Dtype),
    SetValue {
        tensor: Index,
        at: Index,
        value: f64,
    },
    DropMeta(Index),
    SetMeta(Index, &'static str),
    /// Replace the `nth` numeric token of metadata entry `meta` (its JSON config, statistics or
    /// counters), keeping the file well-formed.
    MetaToken {
        meta: Index,
        nth: Index,
        with: &'static str,
    },
    SwapMeta(Index, Index),
}

#[derive(Debug, Clone, Copy)]
enum Reshape {
    Flatten,
    LeadingOne,
    SwapLast,
    Empty,
    Split,
}

fn pos(i: &Index, len: usize) -> usize {
    if len == 0 {
        0
    } else {
        i.index(len + 1)
    }
}

/// Start and end of every numeric token: a run of `[0-9.eE+-_]` that starts with a digit (or a
/// sign or point before one) and is not part of a name.
fn numeric_tokens(b: &[u8]) -> Vec<(usize, usize)> {
    let body = |c: u8| c.is_ascii_digit() || matches!(c, b'.' | b'e' | b'E' | b'+' | b'-' | b'_');
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let starts = b[i].is_ascii_digit()
            || (matches!(b[i], b'-' | b'+' | b'.') && b.get(i + 1).is_some_and(u8::is_ascii_digit));
        let after_name = i > 0 && (b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_');
        if starts && !after_name {
            let mut j = i + 1;
            while j < b.len() && body(b[j]) {
                j += 1;
            }
            out.push((i, j));
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

/// The JSON header of a safetensors file: `(n, header)` where the file is `n` as 8 LE bytes,
/// then `header` (n bytes), then the data.
fn st_header(b: &[u8]) -> Option<(usize, &[u8])> {
    let n = u64::from_le_bytes(b.get(..8)?.try_into().ok()?) as usize;
    Some((n, b.get(8..8usize.checked_add(n)?)?))
}

/// A safetensors file taken apart: metadata and `(name, dtype, shape, bytes)` per tensor.
struct StFile {
    meta: Vec<(String, String)>,
    tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)>,
}

impl StFile {
    fn parse(b: &[u8]) -> Option<Self> {
        let (_, header) = SafeTensors::read_metadata(b).ok()?;
        let mut meta: Vec<_> = header
            .metadata()
            .clone()
            .unwrap_or_default()
            .into_iter()
            .collect();
        meta.sort();
        let st = SafeTensors::deserialize(b).ok()?;
        let mut tensors: Vec<_> = st
            .tensors()
            .into_iter()
            .map(|(k, v)| (k, v.dtype(), v.shape().to_vec(), v.data().to_vec()))
            .collect();
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        Some(Self { meta, tensors })
    }

    /// The file, written here rather than by `safetensors::serialize`, whose header order
    /// follows a `HashMap` (so that a case's bytes, and the token a header edit hits, are the
    /// same in every run): metadata and tensors sorted by name, the header padded with spaces
    /// to a multiple of 8. Of two tensors with one name (an edit may make them) the later is
    /// kept.
    fn bytes(&self) -> Option<Vec<u8>> {
        let mut by_name = BTreeMap::new();
        for t in &self.tensors {
            by_name.insert(t.0.as_str(), t);
        }
        let mut header = serde_json::Map::new();
        if !self.meta.is_empty() {
            let meta: BTreeMap<&str, &str> = self
                .meta
                .iter()
                .map(|(k, v)| (k.as_str(), v.as_str()))
                .collect();
            header.insert("__metadata__".into(), serde_json::json!(meta));
        }
        let mut data = Vec::new();
        let mut entries = Vec::new();
        for (name, (_, dt, shape, b)) in by_name {
            entries.push((name, serde_json::json!({ "dtype": dt.to_string(), "shape": shape, "data_offsets": [data.len(), data.len() + b.len()] })));
            data.extend_from_slice(b);
        }
        // `__metadata__` first, then the tensors by name (serde_json's map may keep insertion
        // order or sort; both are deterministic).
        header.extend(entries.into_iter().map(|(k, v)| (k.to_string(), v)));
        let mut h = serde_json::to_vec(&serde_json::Value::Object(header)).ok()?;
        while h.len() % 8 != 0 {
            h.push(b' ');
        }
        let mut out = (h.len() as u64).to_le_bytes().to_vec();
        out.extend(h);
        out.extend(data);
        Some(out)
    }

    /// `bytes` rewritten by [`StFile::bytes`] (a seed in the canonical order), or as it was
    /// when it is not a safetensors file.
    fn canonical(bytes: Vec<u8>) -> Vec<u8> {
        Self::parse(&bytes).and_then(|f| f.bytes()).unwrap_or(bytes)
    }

    fn edit(&mut self, m: &TensorMut) {
        let nt = self.tensors.len();
        let nm = self.meta.len();
        match m {
            TensorMut::Drop(i) if nt > 0 => {
                self.tensors.remove(i.index(nt));
            }
            TensorMut::Rename(i, j, fresh) if nt > 0 => {
                let (i, j) = (i.index(nt), j.index(nt));
                let name = if *fresh {
                    "x".to_string()
                } else {
                    self.tensors[j].0.clone()
                };
                self.tensors[i].0 = name.clone();
                if !*fresh && i != j {
                    self.tensors.remove(j);
                }
            }
            TensorMut::Reshape(i, r) if nt > 0 => {
                let t = &mut self.tensors[i.index(nt)];
                let numel: usize = t.2.iter().product();
                t.2 = match r {
                    Reshape::Flatten => vec![numel],
                    Reshape::LeadingOne => std::iter::once(1).chain(t.2.iter().copied()).collect(),
                    Reshape::SwapLast if t.2.len() >= 2 => {
                        let mut s = t.2.clone();
                        let n = s.len();
                        s.swap(n - 1, n - 2);
                        s
                    }
                    Reshape::SwapLast => vec![numel, 1],
                    Reshape::Empty => {
                        t.3.clear();
                        let mut s = t.2.clone();
                        if let Some(first) = s.first_mut() {
                            *first = 0;
                        } else {
                            s = vec![0];
                        }
                        s
                    }
                    Reshape::Split if numel.is_multiple_of(2) && numel > 0 => vec![2, numel / 2],
                    Reshape::Split => vec![1, numel],
                };
            }
            TensorMut::Retype(i, dt) if nt > 0 => {
                let t = &mut self.tensors[i.index(nt)];
                let size = (dt.bitsize() / 8).max(1);
                let n = t.3.len() / size;
                t.3.truncate(n * size);
                t.1 = *dt;
                t.2 = vec![n];
            }
            TensorMut::SetValue { tensor, at, value } if nt > 0 => {
                let t = &mut self.tensors[tensor.index(nt)];
                let size = (t.1.bitsize() / 8).max(1);
                let n = t.3.len() / size;
                if n == 0 {
                    return;
                }
                let k = at.index(n) * size;
                let v = *value;
                let bytes: Vec<u8> = match t.1 {
                    Dtype::F32 => (v as f32).to_le_bytes().to_vec(),
                    Dtype::F64 => v.to_le_bytes().to_vec(),
                    Dtype::I64 => (v as i64).to_le_bytes().to_vec(),
                    Dtype::I32 => (v as i32).to_le_bytes().to_vec(),
                    Dtype::U64 => (v as u64).to_le_bytes().to_vec(),
                    Dtype::U32 => (v as u32).to_le_bytes().to_vec(),
                    _ => (v.to_bits() as u16).to_le_bytes()[..size.min(2)].to_vec(),
                };
                let end = (k + bytes.len()).min(t.3.len());
                t.3[k..end].copy_from_slice(&bytes[..end - k]);
            }
            TensorMut::DropMeta(i) if nm > 0 => {
                self.meta.remove(i.index(nm));
            }
            TensorMut::MetaToken { meta, nth, with } if nm > 0 => {
                let mut v = std::mem::take(&mut self.meta[meta.index(nm)].1).into_bytes();
                Mut::Token { nth: *nth, with }.apply(&mut v);
                self.meta[meta.index(nm)].1 = String::from_utf8_lossy(&v).into_owned();
            }
            TensorMut::SetMeta(i, s) if nm > 0 => {
                self.meta[i.index(nm)].1 = s.to_string();
            }
            TensorMut::SwapMeta(i, j) if nm > 0 => {
                let (i, j) = (i.index(nm), j.index(nm));
                let v = self.meta[i].1.clone();
                self.meta[i].1 = self.meta[j].1.clone();
                self.meta[j].1 = v;
            }
            _ => {}
        }
    }
}

impl Mut {
    fn apply(&self, b: &mut Vec<u8>) {
        let len = b.len();
        match self {
            Mut::FlipBit(i, bit) if len > 0 => b[i.index(len)] ^= 1 << (bit % 8),
            Mut::SetByte(i, v) if len > 0 => b[i.index(len)] = *v,
            Mut::Insert(i, bytes) => {
                let at = pos(i, len);
                b.splice(at..at, bytes.iter().copied());
            }
            Mut::Delete(i, n) if len > 0 => {
                let at = i.index(len);
                let end = (at + *n as usize + 1).min(len);
                b.drain(at..end);
            }
            Mut::Truncate(i) => b.truncate(pos(i, len).min(len)),
            Mut::Splice { from, len: n, to } if len > 0 => {
                let from = from.index(len);
                let chunk: Vec<u8> = b[from..(from + *n as usize + 1).min(len)].to_vec();
                let to = pos(to, len);
                b.splice(to..to, chunk);
            }
            Mut::Repeat { at, len: n, times } if len > 0 => {
                let at = at.index(len);
                let chunk: Vec<u8> = b[at..(at + *n as usize + 1).min(len)].to_vec();
                let rep: Vec<u8> = chunk
                    .iter()
                    .copied()
                    .cycle()
                    .take(chunk.len() * *times as usize)
                    .collect();
                b.splice(at..at, rep);
            }
            Mut::Token { nth, with } => {
                let toks = numeric_tokens(b);
                if !toks.is_empty() {
                    let (s, e) = toks[nth.index(toks.len())];
                    b.splice(s..e, with.bytes());
                }
            }
            Mut::Dict { at, token } => {
                let at = pos(at, len);
                b.splice(at..at, token.bytes());
            }
            Mut::InHeader(m) => {
                if let Some((_, header)) = st_header(b) {
                    let mut h = header.to_vec();
                    let rest = b[8 + h.len()..].to_vec();
                    m.apply(&mut h);
                    let mut out = (h.len() as u64).to_le_bytes().to_vec();
                    out.extend(h);
                    out.extend(rest);
                    *b = out;
                } else {
                    m.apply(b);
                }
            }
            Mut::HeaderLen(e) if len >= 8 => {
                let n = u64::from_le_bytes(b[..8].try_into().expect("8 bytes"));
                let v = match e {
                    LenEdit::Delta(d) => n.wrapping_add(*d as i64 as u64),
                    LenEdit::Set(v) => *v,
                    LenEdit::FileMinus(k) => (len as u64).wrapping_sub(*k as u64),
                };
                b[..8].copy_from_slice(&v.to_le_bytes());
            }
            Mut::Tensor(t) => {
                if let Some(mut f) = StFile::parse(b) {
                    f.edit(t);
                    if let Some(out) = f.bytes() {
                        *b = out;
                    }
                }
            }
            _ => {}
        }
    }
}

fn materialize(input: &Input, t: &Target) -> (usize, Vec<u8>) {
    let seeds = (t.seeds)();
    match input {
        Input::Raw { entry, bytes } => (entry.index(t.entries.len()), bytes.clone()),
        Input::Mutated { seed, muts } => {
            let (entry, bytes) = &seeds[seed.index(seeds.len())];
            let mut b = bytes.clone();
            for m in muts {
                m.apply(&mut b);
            }
            (*entry, b)
        }
    }
}

fn byte_muts(
    numbers: &'static [&'static str],
    dict: &'static [&'static str],
) -> impl Strategy<Value = Mut> + Clone {
    prop_oneof![
        3 => (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mut::FlipBit(i, b)),
        1 => (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mut::SetByte(i, b)),
        1 => (any::<Index>(), prop::collection::vec(any::<u8>(), 1..16)).prop_map(|(i, v)| Mut::Insert(i, v)),
        2 => (any::<Index>(), any::<u8>()).prop_map(|(i, n)| Mut::Delete(i, n % 64)),
        1 => any::<Index>().prop_map(Mut::Truncate),
        1 => (any::<Index>(), 0u16..512, any::<Index>()).prop_map(|(from, len, to)| Mut::Splice { from, len, to }),
        1 => (any::<Index>(), 0u8..16, 2u16..2000).prop_map(|(at, len, times)| Mut::Repeat { at, len, times }),
        4 => (any::<Index>(), select(numbers)).prop_map(|(nth, with)| Mut::Token { nth, with }),
        2 => (any::<Index>(), select(dict)).prop_map(|(at, token)| Mut::Dict { at, token }),
    ]
}

fn tensor_muts() -> impl Strategy<Value = TensorMut> {
    let reshape = prop_oneof![
        Just(Reshape::Flatten),
        Just(Reshape::LeadingOne),
        Just(Reshape::SwapLast),
        Just(Reshape::Empty),
        Just(Reshape::Split)
    ];
    prop_oneof![
        1 => any::<Index>().prop_map(TensorMut::Drop),
        1 => (any::<Index>(), any::<Index>(), any::<bool>()).prop_map(|(i, j, f)| TensorMut::Rename(i, j, f)),
        1 => (any::<Index>(), reshape).prop_map(|(i, r)| TensorMut::Reshape(i, r)),
        1 => (any::<Index>(), select(DTYPES)).prop_map(|(i, d)| TensorMut::Retype(i, d)),
        3 => (any::<Index>(), any::<Index>(), select(VALUES)).prop_map(|(tensor, at, value)| TensorMut::SetValue { tensor, at, value }),
        1 => any::<Index>().prop_map(TensorMut::DropMeta),
        1 => (any::<Index>(), select(&["", "x", "{}", "[]", "null", "-1", "1e400", "resdock-diffusion-policy/1", "resdock-diffusion-policy/2"][..])).prop_map(|(i, s)| TensorMut::SetMeta(i, s)),
        1 => (any::<Index>(), any::<Index>()).prop_map(|(i, j)| TensorMut::SwapMeta(i, j)),
        6 => (any::<Index>(), any::<Index>(), select(NUMBERS_JSON)).prop_map(|(meta, nth, with)| TensorMut::MetaToken { meta, nth, with }),
    ]
}

fn mutation(kind: Kind) -> BoxedStrategy<Mut> {
    match kind {
        Kind::Toml => byte_muts(NUMBERS_TOML, DICT_TOML).boxed(),
        Kind::Xml => byte_muts(NUMBERS_XML, DICT_XML).boxed(),
        Kind::Safetensors => prop_oneof![
            3 => byte_muts(NUMBERS_JSON, DICT_JSON),
            4 => byte_muts(NUMBERS_JSON, DICT_JSON).prop_map(|m| Mut::InHeader(Box::new(m))),
            1 => prop_oneof![
                (-64i16..64).prop_map(LenEdit::Delta),
                select(&[0u64, 1, 2, 7, 8, 9, 255, 4096, 1 << 20, 100_000_000, 1 << 32, 1 << 40, u64::MAX / 2, u64::MAX][..]).prop_map(LenEdit::Set),
                (0u8..16).prop_map(LenEdit::FileMinus),
            ]
            .prop_map(Mut::HeaderLen),
            4 => tensor_muts().prop_map(Mut::Tensor),
        ]
        .boxed(),
    }
}

fn input(kind: Kind) -> BoxedStrategy<Input> {
    let raw_text = match kind {
        Kind::Toml => "[\\[\\]{}a-z_.=0-9\" ,#+\n-]{0,300}",
        Kind::Xml => "[<>/=\" a-z_0-9.\n-]{0,300}",
        Kind::Safetensors => "\\{\"[a-z_]{0,8}\":\\{\"dtype\":\"F32\",\"shape\":\\[[0-9,]{0,6}\\],\"data_offsets\":\\[[0-9,]{0,8}\\]\\}\\}",
    };
    let text = (any::<Index>(), raw_text).prop_map(move |(entry, s)| {
        let bytes = if kind == Kind::Safetensors {
            let mut b = (s.len() as u64).to_le_bytes().to_vec();
            b.extend(s.bytes());
            b.extend([0u8; 64]);
            b
        } else {
            s.into_bytes()
        };
        Input::Raw { entry, bytes }
    });
    prop_oneof![
        1 => (any::<Index>(), prop::collection::vec(any::<u8>(), 0..2048)).prop_map(|(entry, bytes)| Input::Raw { entry, bytes }),
        1 => text,
        6 => (any::<Index>(), prop::collection::vec(mutation(kind), 1..5)).prop_map(|(seed, muts)| Input::Mutated { seed, muts }),
    ]
    .boxed()
}

// ---------------------------------------------------------------------------------------------
// The runner.

/// What one case cost.
struct Cost {
    cpu: Duration,
    peak: usize,
}

/// Runs one case on its own thread (8 MiB of stack, as a main thread has) and judges it.
fn run_case(t: &'static Target, entry: usize, bytes: Vec<u8>) -> Result<(Outcome, Cost), String> {
    // Left behind if the case kills the process.
    let _ = std::fs::write(scratch_dir(t.name).join("last-input.bin"), &bytes);
    let (tx, rx) = std::sync::mpsc::channel();
    let worker = std::thread::Builder::new()
        .name(format!("fuzz-{}", t.name))
        .stack_size(8 << 20)
        .spawn(move || {
            let r = std::panic::catch_unwind(|| (t.run)(entry, &bytes));
            let peak = PEAK.with(Cell::get).max(0) as usize;
            let _ = tx.send((r, peak));
        })
        .map_err(|e| format!("cannot spawn a worker: {e}"))?;
    let (cpu0, wall0) = (process_cpu(), Instant::now());
    loop {
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok((r, peak)) => {
                let _ = worker.join();
                let cpu = process_cpu()
                    .zip(cpu0)
                    .map(|(a, b)| a.saturating_sub(b))
                    .unwrap_or_else(|| wall0.elapsed());
                let outcome = match r {
                    Ok(Ok(o)) => o,
                    Ok(Err(law)) => return Err(law),
                    Err(p) => {
                        let what = p
                            .downcast_ref::<String>()
                            .cloned()
                            .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                            .unwrap_or_default();
                        return Err(format!("panicked: {what}"));
                    }
                };
                if peak > CASE_MEMORY {
                    return Err(format!(
                        "held {} MiB at once (the bound is {} MiB)",
                        peak >> 20,
                        CASE_MEMORY >> 20
                    ));
                }
                if cpu > CASE_CPU {
                    return Err(format!(
                        "took {:.1} s of CPU (the bound is {} s)",
                        cpu.as_secs_f64(),
                        CASE_CPU.as_secs()
                    ));
                }
                return Ok((outcome, Cost { cpu, peak }));
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                let cpu = process_cpu().zip(cpu0).map(|(a, b)| a.saturating_sub(b));
                if cpu.is_some_and(|c| c > CASE_CPU) || wall0.elapsed() > CASE_WALL {
                    // The worker is left running; the process ends with the test.
                    return Err(format!(
                        "hangs: no answer after {:.0} s ({:.1} s of CPU)",
                        wall0.elapsed().as_secs_f64(),
                        cpu.unwrap_or_default().as_secs_f64()
                    ));
                }
            }
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                return Err("the worker died without an answer".into())
            }
        }
    }
}

/// Counts over a fuzz run.
#[derive(Default)]
struct Stats {
    cases: u64,
    accepted: u64,
    /// Refusal messages with the scratch path blanked and each run of digits made one `#`, cut
    /// at 80 characters: a coverage proxy.
    messages: BTreeSet<String>,
    slowest: Duration,
    peak: usize,
}

fn seed_from(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

fn rng(seed: u64, batch: u64) -> TestRng {
    let mut bytes = [0u8; 32];
    for (i, chunk) in bytes.chunks_mut(8).enumerate() {
        chunk.copy_from_slice(&resdock::env::derive_seed(seed, batch * 4 + i as u64).to_le_bytes());
    }
    TestRng::from_seed(RngAlgorithm::ChaCha, &bytes)
}

fn env_u64(key: &str) -> Option<u64> {
    std::env::var(key).ok().map(|v| {
        v.trim()
            .parse()
            .unwrap_or_else(|_| panic!("{key} must be a whole number, got {v:?}"))
    })
}

/// Fuzzes `t`: the short mode's cases, or batches until `RESDOCK_FUZZ_SECS` have passed.
fn fuzz(t: &'static Target) {
    // `RESDOCK_FUZZ_REPLAY=<file>` runs one saved input on this thread, uncaught (a panic shows
    // its backtrace), through entry point `RESDOCK_FUZZ_ENTRY` (default 0).
    if let Ok(file) = std::env::var("RESDOCK_FUZZ_REPLAY") {
        let bytes = std::fs::read(&file).unwrap_or_else(|e| panic!("{file}: {e}"));
        let entry = env_u64("RESDOCK_FUZZ_ENTRY").unwrap_or(0) as usize;
        match (t.run)(entry, &bytes) {
            Ok(Outcome::Accepted) => println!("{}: {file}: accepted", t.name),
            Ok(Outcome::Refused(m)) => println!("{}: {file}: refused: {m}", t.name),
            Err(law) => panic!("{}: {file}: {law}", t.name),
        }
        return;
    }
    let secs = env_u64("RESDOCK_FUZZ_SECS");
    let seed = env_u64("RESDOCK_FUZZ_SEED").unwrap_or_else(|| match secs {
        None => seed_from(t.name),
        Some(_) => std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0),
    });
    let cases = env_u64("RESDOCK_FUZZ_CASES")
        .map(|c| c as u32)
        .unwrap_or(if secs.is_some() { 2000 } else { SHORT_CASES });
    // The seeds must be valid inputs: the mutations start from accepted files.
    for (i, (entry, bytes)) in (t.seeds)().iter().enumerate() {
        match run_case(t, *entry, bytes.clone()) {
            Ok((Outcome::Accepted, _)) => {}
            Ok((Outcome::Refused(m), _))
                if t.name == "dataset"
                    || t.name == "dp_checkpoint"
                    || t.name == "ppo_checkpoint" =>
            {
                // The other kinds of file among the seeds are meant to be refused.
                assert!(!m.is_empty());
            }
            Ok((Outcome::Refused(m), _)) => panic!(
                "{}: seed {i} ({}) is refused: {m}",
                t.name, t.entries[*entry]
            ),
            Err(e) => panic!("{}: seed {i} breaks the law: {e}", t.name),
        }
    }
    let strategy = input(t.kind);
    let stats = RefCell::new(Stats::default());
    let start = Instant::now();
    let mut batch = 0u64;
    loop {
        let config = Config {
            cases,
            failure_persistence: None,
            max_shrink_iters: 2048,
            max_shrink_time: 120_000,
            ..Config::default()
        };
        let mut runner = TestRunner::new_with_rng(config, rng(seed, batch));
        let result = runner.run(&strategy, |input| {
            let (entry, bytes) = materialize(&input, t);
            let (outcome, cost) = run_case(t, entry, bytes).map_err(TestCaseError::fail)?;
            let mut s = stats.borrow_mut();
            s.cases += 1;
            s.slowest = s.slowest.max(cost.cpu);
            s.peak = s.peak.max(cost.peak);
            match outcome {
                Outcome::Accepted => s.accepted += 1,
                Outcome::Refused(m) => {
                    let m = m.replace(&scratch_dir(t.name).display().to_string(), "…");
                    let mut m: String = m
                        .chars()
                        .map(|c| if c.is_ascii_digit() { '#' } else { c })
                        .collect();
                    while m.contains("##") {
                        m = m.replace("##", "#");
                    }
                    let m: String = m.chars().take(80).collect();
                    s.messages.insert(m);
                }
            }
            Ok(())
        });
        match result {
            Ok(()) => {}
            Err(TestError::Fail(reason, input)) => {
                let (entry, bytes) = materialize(&input, t);
                let path = scratch_dir(t.name).join(format!(
                    "failure-e{entry}-{:016x}.bin",
                    seed_from(&String::from_utf8_lossy(&bytes))
                ));
                let _ = std::fs::write(&path, &bytes);
                let shown = format!("{input:?}");
                panic!(
                    "{} ({}): {reason}\ninput ({} bytes) written to {}\nshrunk case: {}\nrerun: RESDOCK_FUZZ_SEED={seed} (batch {batch})",
                    t.name,
                    t.entries[entry],
                    bytes.len(),
                    path.display(),
                    &shown[..shown.len().min(2000)]
                );
            }
            Err(TestError::Abort(reason)) => panic!("{}: proptest aborted: {reason}", t.name),
        }
        batch += 1;
        if secs.is_none_or(|s| start.elapsed() >= Duration::from_secs(s)) {
            break;
        }
    }
    let s = stats.into_inner();
    let summary = format!(
        "fuzz {}: {} cases in {:.1} s (seed {seed}): {} accepted, {} refused with {} distinct messages; slowest case {:.0} ms of CPU, peak {:.1} MiB",
        t.name,
        s.cases,
        start.elapsed().as_secs_f64(),
        s.accepted,
        s.cases - s.accepted,
        s.messages.len(),
        s.slowest.as_secs_f64() * 1e3,
        s.peak as f64 / (1 << 20) as f64,
    );
    println!("{summary}");
    if secs.is_some() {
        let _ = std::fs::write(
            scratch_dir(t.name).join("summary.txt"),
            format!(
                "{summary}\n{}\n",
                s.messages.into_iter().collect::<Vec<_>>().join("\n")
            ),
        );
    }
}

#[test]
fn fuzz_config_experiment() {
    fuzz(&CONFIG_EXPERIMENT);
}

#[test]
fn fuzz_config_task() {
    fuzz(&CONFIG_TASK);
}

#[test]
fn fuzz_urdf() {
    fuzz(&URDF);
}

#[test]
fn fuzz_dataset() {
    fuzz(&DATASET);
}

#[test]
fn fuzz_dp_checkpoint() {
    fuzz(&DP_CHECKPOINT);
}

#[test]
fn fuzz_ppo_checkpoint() {
    fuzz(&PPO_CHECKPOINT);
}

// ---------------------------------------------------------------------------------------------
// The harness itself: a law breaker is caught (so that a green fuzz run means something).

/// A parser that panics on one byte, allocates too much on another, and accepts an invalid
/// value on a third: each is reported as a failure by `run_case`.
#[test]
fn harness_catches_panics_allocations_and_invalid_values() {
    fn run(_: usize, b: &[u8]) -> Result<Outcome, String> {
        match b.first() {
            Some(b'p') => panic!("boom"),
            Some(b'm') => {
                let v = vec![1u8; CASE_MEMORY + (1 << 20)];
                std::hint::black_box(&v);
                Ok(Outcome::Accepted)
            }
            Some(b'i') => Err("accepted an invalid value".into()),
            _ => refused("not this"),
        }
    }
    fn seeds() -> &'static [(usize, Vec<u8>)] {
        &[]
    }
    static T: Target = Target {
        name: "harness",
        entries: &["x"],
        seeds,
        kind: Kind::Toml,
        run,
    };
    assert!(matches!(
        run_case(&T, 0, b"x".to_vec()),
        Ok((Outcome::Refused(_), _))
    ));
    let e = run_case(&T, 0, b"p".to_vec())
        .err()
        .expect("a panic is a failure");
    assert!(e.contains("panicked: boom"), "{e}");
    let e = run_case(&T, 0, b"m".to_vec())
        .err()
        .expect("an allocation over the bound is a failure");
    assert!(e.contains("MiB at once"), "{e}");
    let e = run_case(&T, 0, b"i".to_vec())
        .err()
        .expect("an invalid accepted value is a failure");
    assert!(e.contains("invalid"), "{e}");
}

/// The finiteness scan sees `nan` and `inf` values, not names or strings.
#[test]
fn toml_scan_finds_non_finite_values() {
    assert!(toml_floats_finite(
        "a = 1.0\nb = [1, 2]\nname = \"nan inf\" # inf\ninfo = 3\n",
        "x"
    )
    .is_ok());
    assert!(toml_floats_finite("a = nan\n", "x").is_err());
    assert!(toml_floats_finite("t = { a = 1, b = -inf }\n", "x").is_err());
    assert!(toml_floats_finite("v = [0.5, +inf]\n", "x").is_err());
    assert!(toml_floats_finite("grad_clip_norm = inf\n", "x").is_ok());
    assert!(toml_floats_finite("grad_clip_norm = -inf\n", "x").is_err());
}

/// An arbitrary `Index` (proptest gives no constructor).
fn some_index() -> Index {
    use proptest::strategy::ValueTree;
    any::<Index>()
        .new_tree(&mut TestRunner::deterministic())
        .expect("a value")
        .current()
}

/// The mutations do what they say: a numeric token is replaced, a header edit keeps the file a
/// safetensors file, a tensor edit changes exactly what it names.
#[test]
fn mutations_edit_what_they_name() {
    let b = b"a = 12\nb2 = [3.5e-2, -4]\n".to_vec();
    assert_eq!(numeric_tokens(&b), vec![(4, 6), (13, 19), (21, 23)]);
    let mut b = b"a = 12\nb2 = x\n".to_vec();
    Mut::Token {
        nth: some_index(),
        with: "nan",
    }
    .apply(&mut b);
    assert_eq!(String::from_utf8_lossy(&b), "a = nan\nb2 = x\n");

    let dp = dp_seed().clone();
    // The harness's writer is a safetensors writer: what it writes reads back the same, and
    // writing again changes nothing.
    let _ = ppo_seeds();
    let raw =
        std::fs::read(scratch_dir("seeds").join("ppo.safetensors")).expect("the PPO seed file");
    let (a, b) = (
        StFile::parse(&raw).expect("parses"),
        StFile::parse(&StFile::canonical(raw.clone())).expect("parses"),
    );
    assert_eq!((a.meta, a.tensors), (b.meta, b.tensors));
    assert_eq!(StFile::canonical(dp.clone()), dp);
    let mut h = dp.clone();
    Mut::InHeader(Box::new(Mut::Dict {
        at: some_index(),
        token: "",
    }))
    .apply(&mut h);
    assert_eq!(h, dp, "an empty header edit is the identity");
    let mut h = dp.clone();
    Mut::InHeader(Box::new(Mut::Token {
        nth: some_index(),
        with: "1000000000",
    }))
    .apply(&mut h);
    assert!(
        SafeTensors::deserialize(&h).is_err() || StFile::parse(&h).is_some(),
        "the header length is fixed up"
    );
    assert_ne!(h, dp);

    let mut t = dp.clone();
    Mut::Tensor(TensorMut::Drop(some_index())).apply(&mut t);
    let (a, b) = (
        StFile::parse(&dp).expect("parses"),
        StFile::parse(&t).expect("parses"),
    );
    assert_eq!(a.tensors.len(), b.tensors.len() + 1);
    assert_eq!(a.meta, b.meta);
}

// ---------------------------------------------------------------------------------------------
// Regressions: every crash the long runs found, as the input that found it (shrunk), run
// through the same law. Each names the bug it was.

/// `bytes` (a safetensors file) with the JSON metadata entry `key` rewritten by `f`.
fn edit_meta_json(bytes: &[u8], key: &str, f: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
    let mut st = StFile::parse(bytes).expect("a safetensors file");
    let entry = st
        .meta
        .iter_mut()
        .find(|(k, _)| k == key)
        .unwrap_or_else(|| panic!("no metadata entry {key}"));
    let mut v: serde_json::Value = serde_json::from_str(&entry.1).expect("JSON");
    f(&mut v);
    entry.1 = v.to_string();
    st.bytes().expect("serialises")
}

/// Runs `bytes` through target `t` and expects a refusal whose message contains `needle`.
fn expect_refused(t: &'static Target, entry: usize, bytes: Vec<u8>, needle: &str) {
    match run_case(t, entry, bytes) {
        Ok((Outcome::Refused(m), _)) => assert!(
            m.contains(needle),
            "{}: refused, but {m:?} does not name {needle:?}",
            t.name
        ),
        Ok((Outcome::Accepted, _)) => {
            panic!("{}: accepted; expected a refusal naming {needle:?}", t.name)
        }
        Err(e) => panic!("{}: {e}", t.name),
    }
}

/// A PPO checkpoint whose stored config says `num_steps = 2^32` loaded, and resuming from it
/// allocated the rollout storage (64 GiB): the process aborted. `num_steps` is now at most
/// 2^20, checked with the config.
#[test]
fn regression_ppo_checkpoint_huge_num_steps_allocated_the_rollout_on_resume() {
    let b = edit_meta_json(&ppo_seeds()[1].1, "config", |c| {
        c["num_steps"] = serde_json::json!(4294967296u64)
    });
    expect_refused(&PPO_CHECKPOINT, 0, b, "num_steps");
}

/// A PPO checkpoint whose stored config says critic `hidden = [2^32 − 1]` built that network
/// before comparing it with the file's tensors (an allocation of 64 GiB, or minutes of
/// orthogonal initialisation): the process aborted. The tensors are now checked against the
/// shapes the config describes before anything is built.
#[test]
fn regression_ppo_checkpoint_huge_hidden_width_built_the_network_first() {
    let b = edit_meta_json(&ppo_seeds()[0].1, "config", |c| {
        c["critic"]["hidden"] = serde_json::json!([4294967295u64])
    });
    expect_refused(&PPO_CHECKPOINT, 0, b, "critic.0.weight");
    let b = edit_meta_json(&ppo_seeds()[0].1, "state", |s| {
        s["obs_dim"] = serde_json::json!(1u64 << 40)
    });
    expect_refused(&PPO_CHECKPOINT, 0, b, "actor.0.weight");
}

/// A diffusion-policy checkpoint whose stored config says `down_dims = [8, 2^32]` built the
/// whole U-Net it describes (with seeded random weights) to learn the shapes to compare the
/// file with: an allocation of 384 GiB, and the process aborted. The shapes are now recorded
/// by a shape-only variable builder that allocates nothing.
#[test]
fn regression_dp_checkpoint_huge_width_built_the_network_to_compare_shapes() {
    let b = edit_meta_json(dp_seed(), "config", |c| {
        c["unet"]["down_dims"] = serde_json::json!([8, 4294967296u64])
    });
    expect_refused(&DP_CHECKPOINT, 0, b, "expected shape [4294967296]");
}

/// A stored schedule of `num_train_timesteps = 2^64 − 1` panicked (capacity overflow) and one of
/// `10^9` allocated 16 GB while the config was validated: the schedule's tables are built
/// up front.
#[test]
fn regression_dp_checkpoint_huge_num_train_timesteps_allocated_the_schedule() {
    for n in [u64::MAX, 1_000_000_000] {
        let b = edit_meta_json(dp_seed(), "config", |c| {
            c["schedule"]["num_train_timesteps"] = serde_json::json!(n)
        });
        expect_refused(&DP_CHECKPOINT, 0, b, "num_train_timesteps");
    }
}

/// An experiment config with `[eval] curve_episodes = 10^11` built the Fig. 4 seed list of each
/// PPO section (800 GB) while it was resolved, before the range checks: the process aborted.
/// The eval section is now checked (1 to 10^6 episodes per block, the block within `u64`)
/// before the lists are built.
#[test]
fn regression_config_huge_curve_episodes_built_the_seed_lists() {
    expect_refused(
        &CONFIG_EXPERIMENT,
        0,
        b"[eval]\ncurve_episodes = 100000000000\n".to_vec(),
        "eval.curve_episodes",
    );
    // A resolved file may hold a `u64` above `i64::MAX`: a block from 2^64 − 1 passes 2^64.
    let resolved = quick_config().to_toml_string().expect("serialises");
    assert!(
        resolved.contains("\nseed_base = 2000000000\n"),
        "{resolved}"
    );
    let text = resolved.replace(
        "\nseed_base = 2000000000\n",
        "\nseed_base = 18446744073709551615\n",
    );
    expect_refused(&CONFIG_EXPERIMENT, 2, text.into_bytes(), "eval.episodes");
}

/// Found by the shape law, not by a crash: 66 U-Net levels passed the rule "`T_a` is a multiple
/// of 2^(levels − 1)" (the shift wrapped in a release build, and panicked in a debug one), and
/// `T_o·D_o` could wrap to a small number. Both are refused now.
#[test]
fn regression_config_unet_levels_and_conditioning_size_overflowed() {
    let dims = vec!["16"; 66].join(", ");
    expect_refused(
        &CONFIG_EXPERIMENT,
        0,
        format!("[dp]\ndown_dims = [{dims}]\n").into_bytes(),
        "dp.down_dims",
    );
    expect_refused(
        &CONFIG_EXPERIMENT,
        0,
        b"[dp]\nobs_horizon = 9223372036854775807\n".to_vec(),
        "dp.obs_horizon",
    );
}

/// A run directory's resolved `config.toml` with `[task.randomization] back_min_m = nan` was
/// accepted: `ExperimentConfig::validate` checked every section but the task's, whose ranges
/// only the input path (`DockingConfig::with_overrides`) checked. It checks the task now.
#[test]
fn regression_resolved_config_skipped_the_task_ranges() {
    let resolved = quick_config().to_toml_string().expect("serialises");
    let line = resolved
        .lines()
        .find(|l| l.starts_with("back_min_m = "))
        .expect("the key is in the resolved form");
    let text = resolved.replacen(line, "back_min_m = nan", 1);
    expect_refused(
        &CONFIG_EXPERIMENT,
        2,
        text.into_bytes(),
        "randomization.back_min_m",
    );
}

/// Found by the long run of `fuzz_config_experiment`: a resolved config with `alpha = nan` in
/// `[scratch]` was accepted: scratch ignores α, so its range was checked only for the residual
/// modes. A non-finite α is refused in every mode now.
#[test]
fn regression_resolved_config_scratch_alpha_nan_accepted() {
    let resolved = quick_config().to_toml_string().expect("serialises");
    let at = resolved
        .find("[scratch]")
        .expect("the section is in the resolved form");
    let (head, tail) = resolved.split_at(at);
    let line = tail
        .lines()
        .find(|l| l.starts_with("alpha = "))
        .expect("[scratch] has alpha");
    let text = format!("{head}{}", tail.replacen(line, "alpha = nan", 1));
    expect_refused(&CONFIG_EXPERIMENT, 2, text.into_bytes(), "scratch.alpha");
}

/// Found by the resume law, not by a crash: a PPO checkpoint with return-normaliser statistics
/// `[count, mean, var]` of a negative variance (or a zero count) loaded; only a resume refused
/// it. `Checkpoint::load` applies the normaliser's own rule now.
#[test]
fn regression_ppo_checkpoint_negative_return_variance_loaded() {
    for (at, v) in [(16, -1.0f64), (0, 0.0)] {
        let mut st = StFile::parse(&ppo_seeds()[1].1).expect("parses");
        let t = st
            .tensors
            .iter_mut()
            .find(|t| t.0 == "reward_norm.stats")
            .expect("the reward-norm seed has its statistics");
        t.3[at..at + 8].copy_from_slice(&v.to_le_bytes());
        expect_refused(
            &PPO_CHECKPOINT,
            0,
            st.bytes().expect("serialises"),
            "reward_norm.stats",
        );
    }
}
