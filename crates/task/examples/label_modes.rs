//! How bimodal a demonstration set's labels are, and where: the test of the factor study's
//! DOF-switching hypothesis (docs/RESULTS.md, "The factor study").
//!
//! ```text
//! cargo run --release -p resdock-task --example label_modes -- DEMOS.safetensors [DEMOS ...]
//! ```
//!
//! Each labelled step's command has a **mode**: `idle` (all zero), `T` (translation only, the
//! rotation group exactly zero), `R` (rotation only) or `TR` (both). Its **phase** is `final`
//! when the pins are within 20 mm of the bore entry (as `demo_stats`' `final_phase_fraction`)
//! and `approach` otherwise. For every moving step (`T`, `R` or `TR`) the example finds the
//! `K` = 10 nearest moving steps of the *other* demonstrations in the same phase, in the
//! tolerance-normalised pose error (the tool's offset from its goal over ε_p = 2 mm and its
//! rotation vector over ε_q = 0.5°, 6-D), and counts how many carry another mode: the
//! **disagreement**. A set whose labels at nearby states are a clean function of the state
//! scores near 0; one where nearby states carry translation-only in some demos and
//! rotation-only in others scores high. Per phase it prints the share of each mode among the
//! steps, the disagreement, and the share of moving steps whose neighbours include both a `T`
//! and an `R` label (`T|R mixed`).
//!
//! The task geometry comes from each file's own `task_config` metadata.

use resdock_env::EpisodeDataset;
use resdock_task::teleop::{command_groups, in_final_phase, tool_in_goal};
use resdock_task::{expert_geometry, DockingConfig, DockingEnv};

/// Neighbours per step.
const K: usize = 10;
/// The normalising tolerances: the success predicate's ε_p (m) and ε_q (rad).
const EPS_P: f64 = 0.002;
const EPS_Q: f64 = 0.5 * std::f64::consts::PI / 180.0;

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Mode {
    Idle,
    T,
    R,
    Tr,
}

struct Step {
    demo: usize,
    final_phase: bool,
    mode: Mode,
    /// Tolerance-normalised position offset and rotation vector of the tool from its goal.
    x: [f64; 6],
}

fn steps_of(path: &str) -> anyhow::Result<Vec<Step>> {
    let ds = EpisodeDataset::load(std::path::Path::new(path))?;
    let toml = ds
        .metadata()
        .get("task_config")
        .ok_or_else(|| anyhow::anyhow!("{path}: no task_config metadata"))?;
    let geom = expert_geometry(&DockingEnv::new(DockingConfig::from_toml_str(toml)?)?);
    let mut out = Vec::new();
    for e in 0..ds.num_episodes() {
        let (obs, act) = ds.episode(e)?;
        for (o, a) in obs.chunks_exact(ds.obs_dim()).zip(act.chunks_exact(6)) {
            let mode = match command_groups(a) {
                (false, false) => Mode::Idle,
                (true, false) => Mode::T,
                (false, true) => Mode::R,
                (true, true) => Mode::Tr,
            };
            let (p, q) = tool_in_goal(o, &geom);
            let w = q.scaled_axis();
            out.push(Step {
                demo: e,
                final_phase: in_final_phase(&p, &geom),
                mode,
                x: [
                    p.x / EPS_P,
                    p.y / EPS_P,
                    p.z / EPS_P,
                    w.x / EPS_Q,
                    w.y / EPS_Q,
                    w.z / EPS_Q,
                ],
            });
        }
    }
    Ok(out)
}

fn report(path: &str, steps: &[Step]) {
    println!("{path}: {} steps", steps.len());
    println!("phase     steps   idle      T      R     TR  disagreement  T|R mixed");
    for (name, fin) in [("approach", false), ("final", true)] {
        let phase: Vec<&Step> = steps.iter().filter(|s| s.final_phase == fin).collect();
        let moving: Vec<&Step> = phase
            .iter()
            .copied()
            .filter(|s| s.mode != Mode::Idle)
            .collect();
        let share = |m: Mode| {
            100.0 * phase.iter().filter(|s| s.mode == m).count() as f64 / phase.len().max(1) as f64
        };
        let (mut differ, mut counted, mut mixed) = (0usize, 0usize, 0usize);
        for s in &moving {
            let mut near: Vec<(f64, Mode)> = moving
                .iter()
                .filter(|o| o.demo != s.demo)
                .map(|o| {
                    let d: f64 = s.x.iter().zip(&o.x).map(|(a, b)| (a - b) * (a - b)).sum();
                    (d, o.mode)
                })
                .collect();
            if near.len() < K {
                continue;
            }
            near.select_nth_unstable_by(K - 1, |a, b| a.0.total_cmp(&b.0));
            let near = &near[..K];
            differ += near.iter().filter(|n| n.1 != s.mode).count();
            counted += K;
            let has = |m: Mode| near.iter().any(|n| n.1 == m) || s.mode == m;
            mixed += usize::from(has(Mode::T) && has(Mode::R));
        }
        println!(
            "{name:<9} {:>5} {:>5.1}% {:>5.1}% {:>5.1}% {:>5.1}%  {:>11.1}%  {:>8.1}%",
            phase.len(),
            share(Mode::Idle),
            share(Mode::T),
            share(Mode::R),
            share(Mode::Tr),
            100.0 * differ as f64 / counted.max(1) as f64,
            100.0 * mixed as f64 / moving.len().max(1) as f64,
        );
    }
}

fn main() -> anyhow::Result<()> {
    let paths: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(
        !paths.is_empty(),
        "usage: label_modes DEMOS.safetensors [DEMOS ...]"
    );
    for p in &paths {
        report(p, &steps_of(p)?);
    }
    Ok(())
}
