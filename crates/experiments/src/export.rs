//! `export-demos`: a run's demonstrations in another library's dataset format.

use std::path::Path;

use resdock_env::EpisodeDataset;
use resdock_lerobot::{export_lerobot, ExportOptions, ExportSummary};

use crate::error::Result;

/// The task string of every exported episode.
pub const DOCKING_TASK: &str =
    "Dock the aerospace segment onto the fixed base with the KUKA KR210 (pin-and-socket mating, mm clearance)";

/// Writes the demonstrations in `dataset` (a `demos.safetensors`) as a state-only
/// LeRobotDataset v3.0 under `out`, at the task's control rate `fps`.
pub fn export_demos_lerobot(dataset: &Path, out: &Path, fps: u32) -> Result<ExportSummary> {
    let ds = EpisodeDataset::load(dataset)?;
    let names = |n: &[&str]| n.iter().map(|s| s.to_string()).collect();
    Ok(export_lerobot(
        &ds,
        out,
        &ExportOptions {
            fps,
            task: DOCKING_TASK.into(),
            robot_type: "kuka_kr210".into(),
            state_names: names(&resdock_task::observation::OBS_NAMES),
            action_names: names(&resdock_task::action::ACTION_NAMES),
        },
    )?)
}
