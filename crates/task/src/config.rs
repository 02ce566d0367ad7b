//! The task configuration: one TOML file, embedded as the default and overridable key by key.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::toml_overlay::{merge_toml, one_line};
use crate::{Result, TaskError};

/// The embedded default configuration (`assets/tasks/docking.toml`).
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../../assets/tasks/docking.toml");

/// The control interface: how a normalised 6-D action becomes joint targets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    /// Physics substeps per control step (120 Hz / 10 Hz = 12).
    pub substeps: u32,
    /// Translation per control step at |action| = 1 (m).
    pub max_translation_m: f64,
    /// Rotation per control step at |action| = 1 (rad).
    pub max_rotation_rad: f64,
    /// Bound on the distance between the commanded and the measured tool position (m).
    pub max_command_drift_m: f64,
    /// Bound on the angle between the commanded and the measured tool orientation (rad).
    pub max_command_drift_rad: f64,
    /// DLS iterations per control step.
    pub ik_iterations: u32,
    /// The controller between the command and the IK target. Default `"none"` (position
    /// control, the paper's); `"admittance"` yields to the measured wrench
    /// ([`crate::admittance`]).
    #[serde(default)]
    pub compliance: crate::admittance::Compliance,
    /// The admittance's gains (used with `compliance = "admittance"`).
    #[serde(default)]
    pub admittance: crate::admittance::AdmittanceConfig,
}

/// Which reward the env computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardKind {
    /// The paper's sparse action-hold reward, eq. (6)–(7).
    ActionHold,
    /// A dense shaped reward (negative scaled distance), for comparison only; it still
    /// terminates on the action-hold success.
    Dense,
}

/// The reward: the success predicate (6) and the hold requirement (7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardConfig {
    /// Which reward.
    pub kind: RewardKind,
    /// ε_p (m).
    pub position_tolerance_m: f64,
    /// ε_q (degrees).
    pub orientation_tolerance_deg: f64,
    /// K_hold (control steps).
    pub hold_steps: u32,
}

/// Episode limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeConfig {
    /// Time limit in control steps; reaching it truncates.
    pub time_limit: u32,
}

/// Ranges of the randomised initial configuration (all uniform).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomizationConfig {
    /// Least start distance back along the insertion axis (m).
    pub back_min_m: f64,
    /// Largest start distance back along the insertion axis (m).
    pub back_max_m: f64,
    /// Lateral start offset per cross axis, ± (m).
    pub lateral_m: f64,
    /// Start rotation about each goal-frame axis, ± (degrees).
    pub rotation_deg: f64,
    /// Base position offset per axis, ± (m).
    pub base_offset_m: f64,
    /// Base rotation offset per axis, ± (degrees).
    pub base_rotation_deg: f64,
}

/// How the tool pose appears in the observation (see [`crate::observation`]).
///
/// Both frames carry the same information (the tool pose, its twist and the target pose); they
/// differ in what a learner has to compute. In `world` the tool pose is absolute, so a policy
/// must subtract two inputs of very different spread (the tool moves over ≈ 300 mm, the target
/// over ±5 mm) to millimetre precision; in `goal-relative` that difference is the input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObservationFrame {
    /// Tool position and orientation in the world (robot base) frame.
    World,
    /// Tool position minus target position, and the tool's rotation relative to the target
    /// (`q_tool ⊗ q_target⁻¹`), both in the world frame.
    GoalRelative,
}

/// The observation's frame and noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationConfig {
    /// How the tool pose is encoded (no serde default on purpose: a run's `config.toml` always
    /// says which frame its recorded observations are in).
    pub frame: ObservationFrame,
    /// Whether Gaussian noise is added to the observation.
    pub noise: bool,
    /// Standard deviation of the position noise (m).
    pub position_noise_m: f64,
    /// Standard deviation of the orientation noise (rad, as a random rotation vector).
    pub orientation_noise_rad: f64,
    /// Standard deviation of the velocity noise (m/s and rad/s).
    pub velocity_noise: f64,
    /// Whether the observation ends with the wrist force/torque sensor's 6 entries
    /// ([`crate::wrench_sensor`]): 26-D instead of the paper's 20-D. Default false.
    #[serde(default)]
    pub wrench: bool,
    /// The sensor's range, noise and filter (used when `wrench` is set).
    #[serde(default)]
    pub wrench_sensor: crate::wrench_sensor::WrenchSensorConfig,
}

/// The force limit ([`FailureClass::OverForce`](crate::FailureClass::OverForce)).
///
/// `force_limit_n` default 10 kN. No source gives a contact-force limit for this docking (the
/// paper measures no force); 10 kN is a round figure an order of magnitude above the segment's
/// weight (1.47 kN), the load class of a large wrist force/torque sensor. Because it is not
/// sourced, the report shows the share of episodes above 2.5, 5, 10 and 20 kN as well as above
/// this limit. `enforce` default false: the paper's Table 1 has no force limit, so its numbers
/// do not move; with `enforce = true` a control step whose substeps' contact force exceeds the
/// limit stops the episode (truncated, class `over_force`), as a safety stop would.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// The contact-force limit (N).
    pub force_limit_n: f64,
    /// Whether exceeding the limit stops the episode.
    pub enforce: bool,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            force_limit_n: 10_000.0,
            enforce: false,
        }
    }
}

/// The whole task configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DockingConfig {
    /// Control interface.
    pub control: ControlConfig,
    /// Reward.
    pub reward: RewardConfig,
    /// Episode limits.
    pub episode: EpisodeConfig,
    /// Initial-state randomisation.
    pub randomization: RandomizationConfig,
    /// Observation noise.
    pub observation: ObservationConfig,
    /// The force limit (off by default; see [`SafetyConfig`]).
    #[serde(default)]
    pub safety: SafetyConfig,
    /// The physics scene (see `resdock_physics::SceneConfig`).
    #[serde(default)]
    pub scene: resdock_physics::SceneConfig,
}

impl Default for DockingConfig {
    /// The embedded default configuration.
    fn default() -> Self {
        Self::from_toml_str(DEFAULT_CONFIG_TOML)
            .expect("the embedded default configuration is valid")
    }
}

impl DockingConfig {
    /// Parses a complete configuration from TOML text and validates it.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        let cfg: Self = toml::from_str(text).map_err(|e| TaskError::ConfigParse {
            origin: None,
            message: one_line(&e.to_string()),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Lays the TOML text `overrides` over the embedded default, key by key, and validates the
    /// result. Unknown keys are errors that name the key.
    pub fn with_overrides(overrides: &str) -> Result<Self> {
        Self::overlay(overrides, None)
    }

    /// Reads a user file and lays it over the embedded default ([`DockingConfig::with_overrides`]).
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| TaskError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::overlay(&text, Some(path))
    }

    fn overlay(overrides: &str, origin: Option<&Path>) -> Result<Self> {
        let parse = |t: &str| -> Result<toml::Table> {
            t.parse::<toml::Table>()
                .map_err(|e| TaskError::ConfigParse {
                    origin: origin.map(Path::to_path_buf),
                    message: one_line(&e.to_string()),
                })
        };
        let mut base = parse(DEFAULT_CONFIG_TOML)?;
        merge_toml(&mut base, parse(overrides)?);
        let cfg: Self = toml::Table::try_into(base).map_err(|e| TaskError::ConfigParse {
            origin: origin.map(Path::to_path_buf),
            message: one_line(&e.to_string()),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Serialises the resolved configuration as TOML (for run directories).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("the configuration serialises")
    }

    /// Checks every value against its valid range; the error names the key.
    pub fn validate(&self) -> Result<()> {
        let c = &self.control;
        range_u("control.substeps", c.substeps, 1, 1000)?;
        range_f("control.max_translation_m", c.max_translation_m, 1e-5, 0.1)?;
        range_f("control.max_rotation_rad", c.max_rotation_rad, 1e-5, 0.2)?;
        range_f(
            "control.max_command_drift_m",
            c.max_command_drift_m,
            1e-5,
            0.1,
        )?;
        range_f(
            "control.max_command_drift_rad",
            c.max_command_drift_rad,
            1e-5,
            0.5,
        )?;
        range_u("control.ik_iterations", c.ik_iterations, 1, 100)?;
        c.admittance.validate()?;
        let r = &self.reward;
        range_f(
            "reward.position_tolerance_m",
            r.position_tolerance_m,
            1e-5,
            0.1,
        )?;
        range_f(
            "reward.orientation_tolerance_deg",
            r.orientation_tolerance_deg,
            1e-3,
            45.0,
        )?;
        range_u("reward.hold_steps", r.hold_steps, 1, 10_000)?;
        range_u("episode.time_limit", self.episode.time_limit, 1, 1_000_000)?;
        let z = &self.randomization;
        range_f("randomization.back_min_m", z.back_min_m, 0.0, 1.0)?;
        range_f("randomization.back_max_m", z.back_max_m, 0.0, 1.0)?;
        if z.back_max_m < z.back_min_m {
            return Err(TaskError::ConfigRange {
                key: "randomization.back_max_m",
                value: z.back_max_m.to_string(),
                reason: format!("must be ≥ randomization.back_min_m = {}", z.back_min_m),
            });
        }
        range_f("randomization.lateral_m", z.lateral_m, 0.0, 0.5)?;
        range_f("randomization.rotation_deg", z.rotation_deg, 0.0, 30.0)?;
        range_f("randomization.base_offset_m", z.base_offset_m, 0.0, 0.1)?;
        range_f(
            "randomization.base_rotation_deg",
            z.base_rotation_deg,
            0.0,
            10.0,
        )?;
        let o = &self.observation;
        range_f("observation.position_noise_m", o.position_noise_m, 0.0, 0.1)?;
        range_f(
            "observation.orientation_noise_rad",
            o.orientation_noise_rad,
            0.0,
            0.5,
        )?;
        range_f("observation.velocity_noise", o.velocity_noise, 0.0, 10.0)?;
        let w = &o.wrench_sensor;
        range_f(
            "observation.wrench_sensor.force_range_n",
            w.force_range_n,
            1e-3,
            1e7,
        )?;
        range_f(
            "observation.wrench_sensor.torque_range_nm",
            w.torque_range_nm,
            1e-3,
            1e7,
        )?;
        range_f(
            "observation.wrench_sensor.force_noise_n",
            w.force_noise_n,
            0.0,
            1e5,
        )?;
        range_f(
            "observation.wrench_sensor.torque_noise_nm",
            w.torque_noise_nm,
            0.0,
            1e5,
        )?;
        if !(w.ema > 0.0 && w.ema <= 1.0) {
            return Err(TaskError::ConfigRange {
                key: "observation.wrench_sensor.ema",
                value: w.ema.to_string(),
                reason: "valid range is (0, 1] (1 = no filter)".into(),
            });
        }
        range_f(
            "safety.force_limit_n",
            self.safety.force_limit_n,
            1.0,
            1.0e7,
        )?;
        // The scene's own ranges (clearance, depth, …), checked here too so that a bad value
        // is reported when the config is read, not when an env is built from it.
        self.scene.validate()?;
        Ok(())
    }

    /// The control period: `substeps` physics substeps of 1/120 s (s).
    pub fn control_period_s(&self) -> f64 {
        self.control.substeps as f64 * resdock_physics::SUBSTEP_DT
    }

    /// ε_q in radians.
    pub fn orientation_tolerance_rad(&self) -> f64 {
        self.reward.orientation_tolerance_deg.to_radians()
    }
}

fn range_f(key: &'static str, v: f64, lo: f64, hi: f64) -> Result<()> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(TaskError::ConfigRange {
            key,
            value: v.to_string(),
            reason: range_reason(lo, hi),
        })
    }
}

fn range_u(key: &'static str, v: u32, lo: u32, hi: u32) -> Result<()> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(TaskError::ConfigRange {
            key,
            value: v.to_string(),
            reason: range_reason(lo as f64, hi as f64),
        })
    }
}

fn range_reason(lo: f64, hi: f64) -> String {
    format!("valid range is [{lo}, {hi}]")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_parses_and_validates() {
        let c = DockingConfig::default();
        assert_eq!(c.control.substeps, 12);
        assert_eq!(c.reward.hold_steps, 10);
        assert_eq!(c.reward.kind, RewardKind::ActionHold);
    }

    #[test]
    fn overrides_replace_only_the_given_keys() {
        let c = DockingConfig::with_overrides("[reward]\nhold_steps = 3\n").unwrap();
        assert_eq!(c.reward.hold_steps, 3);
        assert_eq!(
            c.reward.position_tolerance_m,
            DockingConfig::default().reward.position_tolerance_m
        );
    }

    #[test]
    fn unknown_key_is_an_error_naming_the_key() {
        let e = DockingConfig::with_overrides("[reward]\nhold_stepz = 3\n").unwrap_err();
        assert!(matches!(e, TaskError::ConfigParse { .. }));
        assert!(e.to_string().contains("hold_stepz"), "{e}");
    }

    #[test]
    fn out_of_range_value_names_the_key() {
        let e = DockingConfig::with_overrides("[episode]\ntime_limit = 0\n").unwrap_err();
        assert!(
            matches!(
                e,
                TaskError::ConfigRange {
                    key: "episode.time_limit",
                    ..
                }
            ),
            "{e}"
        );
        let e =
            DockingConfig::with_overrides("[randomization]\nback_min_m = 0.3\nback_max_m = 0.2\n")
                .unwrap_err();
        assert!(
            matches!(
                e,
                TaskError::ConfigRange {
                    key: "randomization.back_max_m",
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn resolved_config_round_trips_through_toml() {
        let c = DockingConfig::default();
        let back = DockingConfig::from_toml_str(&c.to_toml_string()).unwrap();
        assert_eq!(c, back);
    }
}
