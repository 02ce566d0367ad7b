//! A literature-grounded model of a person docking the segment with a SpaceMouse.
//!
//! Every control step (10 Hz) the operator
//!
//! 1. **perceives** the tool's pose error to the target (in the goal frame) as it was `τ`
//!    ago — the observation `τ` old from a delay line — plus perceptual noise of standard
//!    deviation `σp`, and cannot see an error component smaller than `σp` (it reads as zero);
//! 2. outputs **zero** during a move-and-wait pause;
//! 3. **replans** every `Δ` seconds (intermittent control) and holds the resulting puck
//!    deflection in between. A replan:
//!    - updates the operator's phase: approach the pre-insertion pose (`standoff` before the
//!      bore entry), insert once the perceived lateral and angular errors are inside
//!      `align_tolerance` of the pin tolerances, push along the insertion axis while
//!      correcting laterally, release the puck once seated;
//!    - with probability `p_seq` acts on one DOF group only (translation or rotation,
//!      whichever has the larger tolerance-normalised error; Masliah & Milgram 2000);
//!    - intends `u* = sat(ê / (v_max·Δ), ±1)` per axis (a submovement meant to remove the
//!      perceived error in one interval; `v_max` the action scale);
//!    - pushes the puck, per DOF group, along `u*` far enough that the largest axis clears the
//!      deadband (a practised operator knows the device), then adds signal-dependent motor
//!      noise `δ(1 + cξ)` with one `ξ ~ N(0, 1)` per axis and submovement, and the per-operator
//!      translation↔rotation leakage `K_κ δ` (off-diagonal blocks, entries uniform in ±κ);
//!    - near the goal (perceived error below `pause_zone` tolerances while aligning) queues a
//!      lognormal pause after the submovement;
//! 4. the device reads the deflection as counts; the driver ([`SpaceMouse`]) scales, applies
//!    the deadband and gives the **commanded action** — executed and recorded as the label;
//! 5. **jam handling**: a push that has not made `jam_progress` of its expected progress
//!    over `τ + Δ` (noticed after the delay) makes the operator back off `backoff_m`,
//!    re-align there and push again.
//!
//! ## Parameters, their sources and ranges
//!
//! | term | better / okay / worse (default tier values) | literature range | source |
//! |---|---|---|---|
//! | delay τ | 0.2 / 0.2 / 0.3 s | 0.15–0.3 s | Saunders & Knill 2004; van de Kamp et al. 2013 (td = 0.14 s plus camera/robot lag) |
//! | submovement interval Δ | 0.3 / 0.35 / 0.45 s | 0.25–0.55 s | van de Kamp 2013; Gawthrop et al. 2011 (first-order plant: 0.35 s) |
//! | motor noise CV c | 0.05 / 0.1 / 0.2 | 0.05–0.2 | Harris & Wolpert 1998; Meyer et al. 1988 |
//! | perceptual floor σp | 0.3 / 0.5 / 1.0 mm; 1 / 2 / 3 mrad | 0.3–1 mm, 1–3 mrad | camera / eye resolution (see below) |
//! | deadband d (device) | 0.05 | 0.05–0.08 | Diffusion Policy forks 0.05; LeRobot 0.08 |
//! | cross-coupling κ | 0.05 / 0.1 / 0.15 | 0.05–0.15 | qualitative only (3Dconnexion rotation lock; TNO); no published magnitude |
//! | DOF switching p_seq | 0.6 / 0.75 / 0.9 | 0.6–0.9 | Masliah & Milgram 2000 |
//! | pause median T_w | 0.3 / 0.5 / 0.8 s | 0.3–1.0 s | Ferrell 1965 (move-and-wait); lognormal, σ_ln = 0.5 |
//!
//! The perceptual floor: an operator watching the pins through a cell camera resolves about a
//! pixel's worth of the work cell, 0.3–1 mm at the pins; angles are read off the pins' 0.8 m
//! spacing, 1–3 mrad. The tiers follow robomimic's multi-human datasets (better / okay /
//! worse operators); one operator (tier uniform, `K_κ` and insertion speed drawn) per
//! demonstration. The values were fixed from these ranges and from the paper's mean demo
//! length (≈ 100 control steps) before any diffusion policy was trained on the demos.
//!
//! The task-specific choices (not from the literature, same as the scripted expert's where
//! they exist): `standoff_m` 20 mm, `insert_speed` 0.2–0.3 of full scale, `align_tolerance`
//! 1 (the operator inserts once the perceived error is inside the pin tolerance: the
//! clearance laterally, clearance / pin offset in angle), `pause_zone` 5 tolerances (TELEOP
//! notes: "below about 5× the clearance"), `backoff_m` 3 mm ("a few mm": after a jam the pins
//! are drawn 3 mm out of the bores before re-aligning), `jam_progress` 0.3; the operator
//! calls the segment seated (and releases the puck) once the perceived remaining insertion is
//! below max(1 mm, 2σp), and pushes again if it reads more than three times that.
//!
//! Every term can be switched off ([`HumanTerms`]) for the factor study.

use std::collections::VecDeque;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::operator::Operator;
use super::spacemouse::{SpaceMouse, SpaceMouseConfig, SpaceMouseReading};
use crate::action::ACTION_DIM;
use crate::expert::ExpertGeometry;
use crate::observation::read_poses;
use crate::{Result, TaskError};

/// A skill tier (robomimic's multi-human datasets: better, okay, worse operators).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Tier {
    /// The most skilled third.
    Better,
    /// The middle third.
    Okay,
    /// The least skilled third.
    Worse,
}

impl Tier {
    /// All tiers.
    pub const ALL: [Tier; 3] = [Tier::Better, Tier::Okay, Tier::Worse];

    /// The name used in statistics and files.
    pub fn name(self) -> &'static str {
        match self {
            Tier::Better => "better",
            Tier::Okay => "okay",
            Tier::Worse => "worse",
        }
    }
}

/// The operator parameters of one skill tier (see the module docs for sources and ranges).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TierParams {
    /// Perceptual + system delay τ (s); a whole number of control periods.
    pub delay_s: f64,
    /// Interval between submovements Δ (s).
    pub submovement_s: f64,
    /// Coefficient of variation c of the signal-dependent motor noise.
    pub motor_noise_cv: f64,
    /// Perceptual floor σp on translation (m).
    pub perceptual_floor_m: f64,
    /// Perceptual floor σp on rotation (rad).
    pub perceptual_floor_rad: f64,
    /// Translation↔rotation leakage κ (fraction of the deflection).
    pub cross_coupling: f64,
    /// Probability p_seq of acting on one DOF group only in a submovement.
    pub p_sequential: f64,
    /// Median move-and-wait pause T_w (s).
    pub pause_median_s: f64,
}

impl TierParams {
    /// The default values of a tier (module docs).
    pub fn default_for(tier: Tier) -> Self {
        match tier {
            Tier::Better => Self {
                delay_s: 0.2,
                submovement_s: 0.25,
                motor_noise_cv: 0.05,
                perceptual_floor_m: 0.3e-3,
                perceptual_floor_rad: 1e-3,
                cross_coupling: 0.05,
                p_sequential: 0.6,
                pause_median_s: 0.3,
            },
            Tier::Okay => Self {
                delay_s: 0.2,
                submovement_s: 0.3,
                motor_noise_cv: 0.1,
                perceptual_floor_m: 0.45e-3,
                perceptual_floor_rad: 1.25e-3,
                cross_coupling: 0.1,
                p_sequential: 0.7,
                pause_median_s: 0.4,
            },
            Tier::Worse => Self {
                delay_s: 0.2,
                submovement_s: 0.35,
                motor_noise_cv: 0.15,
                perceptual_floor_m: 0.6e-3,
                perceptual_floor_rad: 1.5e-3,
                cross_coupling: 0.15,
                p_sequential: 0.75,
                pause_median_s: 0.4,
            },
        }
    }

    fn validate(&self, tier: Tier, dt: f64) -> Result<()> {
        let bad = |key: &'static str, v: f64, reason: &str| {
            Err(TaskError::ConfigRange {
                key,
                value: format!("{v} ({} tier)", tier.name()),
                reason: reason.into(),
            })
        };
        let steps = self.delay_s / dt;
        if !(self.delay_s.is_finite() && self.delay_s >= 0.0 && self.delay_s <= 2.0)
            || (steps - steps.round()).abs() > 1e-6
        {
            return bad(
                "demos.human.<tier>.delay_s",
                self.delay_s,
                &format!("must be a whole number of control periods ({dt} s) in 0–2 s"),
            );
        }
        if !(self.submovement_s.is_finite()
            && self.submovement_s >= dt - 1e-12
            && self.submovement_s <= 5.0)
        {
            return bad(
                "demos.human.<tier>.submovement_s",
                self.submovement_s,
                &format!("must be in one control period ({dt} s) – 5 s"),
            );
        }
        let unit = |key: &'static str, v: f64, hi: f64| {
            if v.is_finite() && (0.0..=hi).contains(&v) {
                Ok(())
            } else {
                bad(key, v, &format!("must be in 0–{hi}"))
            }
        };
        unit(
            "demos.human.<tier>.motor_noise_cv",
            self.motor_noise_cv,
            1.0,
        )?;
        unit(
            "demos.human.<tier>.perceptual_floor_m",
            self.perceptual_floor_m,
            0.01,
        )?;
        unit(
            "demos.human.<tier>.perceptual_floor_rad",
            self.perceptual_floor_rad,
            0.05,
        )?;
        unit(
            "demos.human.<tier>.cross_coupling",
            self.cross_coupling,
            1.0,
        )?;
        unit("demos.human.<tier>.p_sequential", self.p_sequential, 1.0)?;
        if !(self.pause_median_s.is_finite()
            && self.pause_median_s > 0.0
            && self.pause_median_s <= 10.0)
        {
            return bad(
                "demos.human.<tier>.pause_median_s",
                self.pause_median_s,
                "must be in (0, 10] s",
            );
        }
        Ok(())
    }
}

/// Which terms of the model are on (all by default); a term that is off is removed exactly
/// (zero delay, a replan every step, no noise, …), for the factor study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HumanTerms {
    /// Perceptual + system delay τ.
    pub delay: bool,
    /// Intermittent control (off: a replan every control step).
    pub intermittent: bool,
    /// Signal-dependent motor noise.
    pub motor_noise: bool,
    /// Perceptual floor and noise.
    pub perceptual_floor: bool,
    /// The device deadband (off: a driver without deadband).
    pub deadband: bool,
    /// Translation↔rotation cross-coupling.
    pub cross_coupling: bool,
    /// DOF-group switching.
    pub dof_switching: bool,
    /// Move-and-wait pauses.
    pub pauses: bool,
    /// Jam detection and retry.
    pub jam_handling: bool,
}

impl Default for HumanTerms {
    fn default() -> Self {
        Self {
            delay: true,
            intermittent: true,
            motor_noise: true,
            perceptual_floor: true,
            deadband: true,
            cross_coupling: true,
            dof_switching: true,
            pauses: true,
            jam_handling: true,
        }
    }
}

impl HumanTerms {
    /// The term names, in declaration order (for the factor study's CLI and tables).
    pub const NAMES: [&'static str; 9] = [
        "delay",
        "intermittent",
        "motor_noise",
        "perceptual_floor",
        "deadband",
        "cross_coupling",
        "dof_switching",
        "pauses",
        "jam_handling",
    ];

    /// Switches the named term off; an unknown name is an error listing the known ones.
    pub fn switch_off(&mut self, name: &str) -> Result<()> {
        let t = match name {
            "delay" => &mut self.delay,
            "intermittent" => &mut self.intermittent,
            "motor_noise" => &mut self.motor_noise,
            "perceptual_floor" => &mut self.perceptual_floor,
            "deadband" => &mut self.deadband,
            "cross_coupling" => &mut self.cross_coupling,
            "dof_switching" => &mut self.dof_switching,
            "pauses" => &mut self.pauses,
            "jam_handling" => &mut self.jam_handling,
            _ => {
                return Err(TaskError::ConfigRange {
                    key: "demos.human.terms",
                    value: name.into(),
                    reason: format!("unknown term (expected one of {})", Self::NAMES.join(", ")),
                })
            }
        };
        *t = false;
        Ok(())
    }
}

/// The human operator model's configuration (`[demos.human]` of the experiment config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HumanConfig {
    /// The SpaceMouse driver.
    pub device: SpaceMouseConfig,
    /// The "better" tier.
    pub better: TierParams,
    /// The "okay" tier.
    pub okay: TierParams,
    /// The "worse" tier.
    pub worse: TierParams,
    /// Which terms are on.
    pub terms: HumanTerms,
    /// Log-space standard deviation of the lognormal pause length.
    pub pause_log_sigma: f64,
    /// Pauses are queued when the perceived error is below this many tolerances.
    pub pause_zone: f64,
    /// Distance before the bore entry of the pre-insertion pose (m).
    pub standoff_m: f64,
    /// The operator inserts once the perceived lateral and angular errors are below this
    /// fraction of the pin tolerances (clearance; clearance / pin offset).
    pub align_tolerance: f64,
    /// Insertion push as a fraction of full scale, drawn uniformly per operator.
    pub insert_speed: [f64; 2],
    /// Back-off distance after a jam (m).
    pub backoff_m: f64,
    /// A push that made less than this fraction of its expected progress is a jam.
    pub jam_progress: f64,
}

impl Default for HumanConfig {
    fn default() -> Self {
        Self {
            device: SpaceMouseConfig::default(),
            better: TierParams::default_for(Tier::Better),
            okay: TierParams::default_for(Tier::Okay),
            worse: TierParams::default_for(Tier::Worse),
            terms: HumanTerms::default(),
            pause_log_sigma: 0.5,
            pause_zone: 5.0,
            standoff_m: 0.02,
            align_tolerance: 1.0,
            insert_speed: [0.25, 0.4],
            backoff_m: 0.003,
            jam_progress: 0.3,
        }
    }
}

impl HumanConfig {
    /// The parameters of a tier.
    pub fn tier(&self, t: Tier) -> &TierParams {
        match t {
            Tier::Better => &self.better,
            Tier::Okay => &self.okay,
            Tier::Worse => &self.worse,
        }
    }

    /// Checks every range (`dt`: the control period, s).
    pub fn validate(&self, dt: f64) -> Result<()> {
        self.device.validate()?;
        for t in Tier::ALL {
            self.tier(t).validate(t, dt)?;
        }
        let bad = |key: &'static str, v: String, reason: &str| {
            Err(TaskError::ConfigRange {
                key,
                value: v,
                reason: reason.into(),
            })
        };
        if !(self.pause_log_sigma.is_finite() && (0.0..=3.0).contains(&self.pause_log_sigma)) {
            return bad(
                "demos.human.pause_log_sigma",
                self.pause_log_sigma.to_string(),
                "must be in 0–3",
            );
        }
        if !(self.pause_zone.is_finite() && self.pause_zone >= 0.0) {
            return bad(
                "demos.human.pause_zone",
                self.pause_zone.to_string(),
                "must be ≥ 0",
            );
        }
        if !(self.standoff_m.is_finite() && (0.0..=0.2).contains(&self.standoff_m)) {
            return bad(
                "demos.human.standoff_m",
                self.standoff_m.to_string(),
                "must be in 0–0.2 m",
            );
        }
        if !(self.align_tolerance.is_finite()
            && self.align_tolerance > 0.0
            && self.align_tolerance <= 10.0)
        {
            return bad(
                "demos.human.align_tolerance",
                self.align_tolerance.to_string(),
                "must be in (0, 10]",
            );
        }
        let [lo, hi] = self.insert_speed;
        if !(lo.is_finite() && hi.is_finite() && 0.0 < lo && lo <= hi && hi <= 1.0) {
            return bad(
                "demos.human.insert_speed",
                format!("[{lo}, {hi}]"),
                "must be 0 < low ≤ high ≤ 1",
            );
        }
        if !(self.backoff_m.is_finite() && self.backoff_m > 0.0 && self.backoff_m <= 0.05) {
            return bad(
                "demos.human.backoff_m",
                self.backoff_m.to_string(),
                "must be in (0, 0.05] m",
            );
        }
        if !(self.jam_progress.is_finite() && (0.0..=1.0).contains(&self.jam_progress)) {
            return bad(
                "demos.human.jam_progress",
                self.jam_progress.to_string(),
                "must be in 0–1",
            );
        }
        Ok(())
    }
}

/// The operator's phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum HumanPhase {
    /// Moving to (and aligning at) the pre-insertion pose.
    Approach,
    /// Pushing along the insertion axis.
    Insert,
    /// Backing off after a jam.
    Backoff,
    /// Seated: the puck released.
    Hold,
}

/// The SpaceMouse operator model (module docs).
#[derive(Debug, Clone)]
pub struct HumanOperator {
    cfg: HumanConfig,
    geom: ExpertGeometry,
    mouse: SpaceMouse,
    rng: ChaCha8Rng,
    // The operator of this episode.
    tier: Tier,
    params: TierParams,
    coupling: [[f64; ACTION_DIM]; ACTION_DIM],
    insert_speed: f64,
    // The episode's state.
    delay_steps: usize,
    history: VecDeque<Vec<f32>>,
    step: u64,
    next_replan_s: f64,
    phase: HumanPhase,
    held: [f32; ACTION_DIM],
    reading: SpaceMouseReading,
    intent: [f64; ACTION_DIM],
    pause_left: u32,
    pause_pending: bool,
    pre_axial: f64,
    backoff_target: f64,
    insert_log: Vec<(u64, f64)>,
    jams: u32,
    perceived: [f64; ACTION_DIM],
    /// Whether the held submovement pushes along the insertion axis.
    pushing: bool,
    /// Per past step: whether the operator was pushing along the axis.
    push_history: Vec<bool>,
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    resdock_env::standard_normal(rng)
}

impl HumanOperator {
    /// An operator model with checked parameters; call [`Operator::reset`] before each episode.
    pub fn new(cfg: HumanConfig, geom: ExpertGeometry) -> Result<Self> {
        cfg.validate(geom.control_dt_s)?;
        let device = if cfg.terms.deadband {
            cfg.device
        } else {
            SpaceMouseConfig {
                deadband: 0.0,
                ..cfg.device
            }
        };
        let mouse = SpaceMouse::new(device)?;
        let params = cfg.okay;
        let mut h = Self {
            cfg,
            geom,
            mouse,
            rng: ChaCha8Rng::seed_from_u64(0),
            tier: Tier::Okay,
            params,
            coupling: [[0.0; ACTION_DIM]; ACTION_DIM],
            insert_speed: 0.0,
            delay_steps: 0,
            history: VecDeque::new(),
            step: 0,
            next_replan_s: 0.0,
            phase: HumanPhase::Approach,
            held: [0.0; ACTION_DIM],
            reading: SpaceMouseReading::default(),
            intent: [0.0; ACTION_DIM],
            pause_left: 0,
            pause_pending: false,
            pre_axial: 0.0,
            backoff_target: 0.0,
            insert_log: Vec::new(),
            jams: 0,
            perceived: [0.0; ACTION_DIM],
            pushing: false,
            push_history: Vec::new(),
        };
        Operator::reset(&mut h, 0);
        Ok(h)
    }

    /// This episode's tier.
    pub fn tier(&self) -> Tier {
        self.tier
    }

    /// The operator's phase.
    pub fn phase(&self) -> HumanPhase {
        self.phase
    }

    /// The device reading behind the last command.
    pub fn last_reading(&self) -> SpaceMouseReading {
        self.reading
    }

    /// The driver.
    pub fn device(&self) -> &SpaceMouse {
        &self.mouse
    }

    /// The operator's intention `u*` of the current submovement (before device, noise and
    /// leakage); zero during a pause.
    pub fn last_intent(&self) -> [f64; ACTION_DIM] {
        self.intent
    }

    /// The perceived pose error at the last replan: tool position relative to the goal (goal
    /// frame, m) and rotation vector (rad).
    pub fn last_perceived(&self) -> [f64; ACTION_DIM] {
        self.perceived
    }

    /// The delay line's length in control steps (τ / dt, 0 with the delay term off).
    pub fn delay_steps(&self) -> usize {
        self.delay_steps
    }

    /// Jams noticed so far in this episode.
    pub fn jams(&self) -> u32 {
        self.jams
    }

    fn dt(&self) -> f64 {
        self.geom.control_dt_s
    }

    fn release(&mut self) {
        self.pushing = false;
        self.held = [0.0; ACTION_DIM];
        self.reading = SpaceMouseReading::default();
        self.intent = [0.0; ACTION_DIM];
    }

    fn pause_steps(&mut self) -> u32 {
        let ln = self.params.pause_median_s.ln() + self.cfg.pause_log_sigma * gauss(&mut self.rng);
        ((ln.exp() / self.dt()).round() as u32).max(1)
    }

    /// One replan from the observation `seen` (τ old): sets the held command.
    fn replan(&mut self, seen: &[f32]) {
        let g = self.geom;
        let terms = self.cfg.terms;
        let (ee, goal) = read_poses(seen, g.obs_frame);
        let rg = goal.rotation;
        let p = rg.inverse() * (ee.translation.vector - goal.translation.vector);
        let r = (rg.inverse() * ee.rotation).scaled_axis();
        // Perception: noise of σp, and nothing below σp is seen.
        let (sp, sr) = if terms.perceptual_floor {
            (
                self.params.perceptual_floor_m,
                self.params.perceptual_floor_rad,
            )
        } else {
            (0.0, 0.0)
        };
        let mut seen6 = [p.x, p.y, p.z, r.x, r.y, r.z];
        for (k, x) in seen6.iter_mut().enumerate() {
            let s = if k < 3 { sp } else { sr };
            if s > 0.0 {
                *x += s * gauss(&mut self.rng);
                if x.abs() < s {
                    *x = 0.0;
                }
            }
        }
        self.perceived = seen6;
        let p = Vector3::new(seen6[0], seen6[1], seen6[2]);
        let r = Vector3::new(seen6[3], seen6[4], seen6[5]);
        let axis = g.insertion_axis.into_inner();
        let axial = p.dot(&axis);
        let lateral = p - axis * axial;
        let tol_t = g.clearance_m;
        let tol_r = g.clearance_m / g.pin_offset_m;
        let align = self.cfg.align_tolerance;
        let seat_margin = (2.0 * sp).max(0.001);

        // Phase update, then the error to remove (goal frame) and the push along the axis.
        if self.phase == HumanPhase::Approach {
            let near = (axial - self.pre_axial).abs() < 0.005;
            if near && lateral.norm() < align * tol_t && r.norm() < align * tol_r {
                self.phase = HumanPhase::Insert;
                self.insert_log.clear();
            }
        }
        if self.phase == HumanPhase::Backoff && axial <= self.backoff_target {
            self.phase = HumanPhase::Approach;
            self.pre_axial = self.backoff_target;
        }
        if self.phase == HumanPhase::Insert {
            if axial > -seat_margin {
                self.phase = HumanPhase::Hold;
            } else if terms.jam_handling {
                // Judge the push over the last τ + Δ of what the operator can see: the
                // perceived axial progress since then against the pushing done in the same
                // (delayed) window.
                let window =
                    self.delay_steps as u64 + (self.params.submovement_s / self.dt()).ceil() as u64;
                let then = self
                    .insert_log
                    .iter()
                    .rev()
                    .find(|(s, _)| self.step >= s + window)
                    .copied();
                if let Some((s0, a0)) = then {
                    let lag = self.delay_steps as u64;
                    let (from, to) = (
                        s0.saturating_sub(lag) as usize,
                        self.step.saturating_sub(lag) as usize,
                    );
                    let pushed = self.push_history
                        [from.min(self.push_history.len())..to.min(self.push_history.len())]
                        .iter()
                        .filter(|&&p| p)
                        .count();
                    let expected = self.insert_speed * g.max_translation_m * pushed as f64;
                    if pushed > 0 && axial - a0 < self.cfg.jam_progress * expected {
                        self.jams += 1;
                        self.phase = HumanPhase::Backoff;
                        // Out of the bores by `backoff_m` (or `backoff_m` back, if further out).
                        self.backoff_target = (axial - self.cfg.backoff_m)
                            .min(-(g.entry_distance_m + self.cfg.backoff_m));
                    }
                }
                self.insert_log.push((self.step, axial));
            }
        }
        if self.phase == HumanPhase::Hold && axial < -3.0 * seat_margin {
            self.phase = HumanPhase::Insert;
            self.insert_log.clear();
        }
        // The translation error that competes with the rotation error for the operator's
        // attention (DOF switching): to the current target; while inserting, to the seat.
        let e_sel = if self.phase == HumanPhase::Insert {
            -p
        } else {
            axis * self.pre_axial - p
        };
        let (e_t, push, e_r) = match self.phase {
            HumanPhase::Approach => (axis * self.pre_axial - p, 0.0, -r),
            HumanPhase::Insert => (-lateral, self.insert_speed, -r),
            HumanPhase::Backoff => (Vector3::zeros(), -self.insert_speed, Vector3::zeros()),
            HumanPhase::Hold => (
                Vector3::zeros(),
                0.0,
                if r.norm() > align * tol_r {
                    -r
                } else {
                    Vector3::zeros()
                },
            ),
        };
        // Intention: remove the perceived error in one interval.
        let steps = self.params.submovement_s / self.dt();
        let mut ut = e_t / (g.max_translation_m * steps) + axis * push;
        let mut ur = e_r / (g.max_rotation_rad * steps);
        if terms.dof_switching && self.rng.random_bool(self.params.p_sequential) {
            if e_sel.norm() / tol_t >= e_r.norm() / tol_r {
                ur = Vector3::zeros();
            } else {
                ut = Vector3::zeros();
            }
        }
        let (ut, ur) = (rg * ut, rg * ur);
        let intent: [f64; ACTION_DIM] =
            std::array::from_fn(|k| if k < 3 { ut[k] } else { ur[k - 3] }.clamp(-1.0, 1.0));
        // The hand: per group, along the intention, the largest axis just past the deadband.
        let mut defl = [0.0f64; ACTION_DIM];
        for g0 in [0usize, 3] {
            let m = intent[g0..g0 + 3]
                .iter()
                .fold(0.0f64, |a, x| a.max(x.abs()));
            if m > 0.0 {
                let s = self.mouse.deflection_for(m).abs() / m;
                for k in g0..g0 + 3 {
                    defl[k] = intent[k] * s;
                }
            }
        }
        if terms.motor_noise {
            let c = self.params.motor_noise_cv;
            for d in defl.iter_mut() {
                *d *= 1.0 + c * gauss(&mut self.rng);
            }
        }
        if terms.cross_coupling {
            let base = defl;
            for (i, d) in defl.iter_mut().enumerate() {
                *d += (0..ACTION_DIM)
                    .map(|j| self.coupling[i][j] * base[j])
                    .sum::<f64>();
            }
        }
        self.pushing = push != 0.0 && ut != Vector3::zeros();
        self.reading = self.mouse.reading_of(&defl);
        self.held = self.mouse.to_action(&self.reading);
        self.intent = intent;
        if terms.pauses && self.phase == HumanPhase::Approach {
            let err = (e_t.norm() / tol_t).max(e_r.norm() / tol_r);
            if err < self.cfg.pause_zone {
                self.pause_pending = true;
            }
        }
    }
}

impl Operator for HumanOperator {
    fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.tier = Tier::ALL[self.rng.random_range(0..3usize)];
        self.params = *self.cfg.tier(self.tier);
        let k = self.params.cross_coupling;
        self.coupling = [[0.0; ACTION_DIM]; ACTION_DIM];
        for i in 0..3 {
            for j in 3..6 {
                self.coupling[i][j] = k * self.rng.random_range(-1.0..=1.0);
                self.coupling[j][i] = k * self.rng.random_range(-1.0..=1.0);
            }
        }
        let [lo, hi] = self.cfg.insert_speed;
        self.insert_speed = if hi > lo {
            self.rng.random_range(lo..=hi)
        } else {
            lo
        };
        self.delay_steps = if self.cfg.terms.delay {
            (self.params.delay_s / self.dt()).round() as usize
        } else {
            0
        };
        self.history.clear();
        self.step = 0;
        self.next_replan_s = 0.0;
        self.phase = HumanPhase::Approach;
        self.release();
        self.pause_left = 0;
        self.pause_pending = false;
        self.pre_axial = -(self.geom.entry_distance_m + self.cfg.standoff_m);
        self.backoff_target = 0.0;
        self.insert_log.clear();
        self.jams = 0;
        self.perceived = [0.0; ACTION_DIM];
        self.pushing = false;
        self.push_history.clear();
    }

    fn act(&mut self, obs: &[f32]) -> [f32; ACTION_DIM] {
        self.history.push_back(obs.to_vec());
        while self.history.len() > self.delay_steps + 1 {
            self.history.pop_front();
        }
        let t = self.step;
        let dt = self.dt();
        let now = t as f64 * dt;
        let out = if self.pause_left > 0 {
            self.pause_left -= 1;
            self.release();
            if self.pause_left == 0 {
                self.next_replan_s = now + dt;
            }
            self.held
        } else if !self.cfg.terms.intermittent || now + 1e-9 >= self.next_replan_s {
            if self.pause_pending {
                self.pause_pending = false;
                self.pause_left = self.pause_steps() - 1;
                self.release();
                if self.pause_left == 0 {
                    self.next_replan_s = now + dt;
                }
            } else {
                let seen = self
                    .history
                    .front()
                    .cloned()
                    .unwrap_or_else(|| obs.to_vec());
                self.replan(&seen);
                self.next_replan_s =
                    (self.next_replan_s + self.params.submovement_s).max(now + 0.5 * dt);
            }
            self.held
        } else {
            self.held
        };
        self.push_history.push(self.pushing);
        self.step += 1;
        out
    }

    fn label(&self) -> &'static str {
        self.tier.name()
    }

    fn describe(&self) -> String {
        format!(
            "kind = \"human\"\n{}",
            toml::to_string(&self.cfg).unwrap_or_default()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::teleop::test_geometry as geom;

    /// A goal-relative observation of the tool at `p` (goal frame = world frame here: the goal
    /// rotation is the identity), not rotated.
    fn obs(p: [f64; 3]) -> Vec<f32> {
        let mut o = vec![0.0f32; crate::observation::OBS_DIM];
        for k in 0..3 {
            o[k] = p[k] as f32;
        }
        o[3] = 1.0;
        o[13..16].copy_from_slice(&[1.6, 0.0, 1.3]);
        o[16] = 1.0;
        o
    }

    fn only(terms: &[&str]) -> HumanConfig {
        let mut cfg = HumanConfig::default();
        for t in HumanTerms::NAMES {
            if !terms.contains(&t) {
                cfg.terms.switch_off(t).unwrap();
            }
        }
        cfg
    }

    /// Law: the operator acts on the observation exactly τ old (the first one until τ steps
    /// have passed), for every tier's τ.
    #[test]
    fn the_delay_line_is_exact() {
        let mut h = HumanOperator::new(only(&["delay"]), geom()).unwrap();
        for seed in 0..6 {
            h.reset(seed);
            let tau = h.delay_steps();
            assert_eq!(tau as f64 * 0.1, h.params.delay_s, "τ in steps");
            assert!(tau >= 1);
            let zs: Vec<f64> = (0..12).map(|t| -0.2 + 0.003 * t as f64).collect();
            for (t, &z) in zs.iter().enumerate() {
                h.act(&obs([0.001 * t as f64, 0.0, z]));
                let seen = t.saturating_sub(tau);
                let p = h.last_perceived();
                assert!(
                    (p[2] - zs[seen] as f32 as f64).abs() < 1e-9,
                    "step {t}: saw {} expected {}",
                    p[2],
                    zs[seen]
                );
                assert!((p[0] - (0.001 * seen as f64) as f32 as f64).abs() < 1e-9);
            }
        }
    }

    /// Law: with the delay term off the operator acts on the current observation.
    #[test]
    fn without_delay_the_operator_sees_the_present() {
        let mut h = HumanOperator::new(only(&[]), geom()).unwrap();
        h.reset(3);
        assert_eq!(h.delay_steps(), 0);
        for t in 0..5 {
            let z = -0.2 + 0.01 * t as f64;
            h.act(&obs([0.0, 0.0, z]));
            assert!((h.last_perceived()[2] - z as f32 as f64).abs() < 1e-9);
        }
    }

    /// Law: a move-and-wait pause outputs exactly zero (and no intention) while the perceived
    /// error is still nonzero, and the operator resumes afterwards.
    #[test]
    fn a_pause_outputs_zeros() {
        let mut h = HumanOperator::new(only(&["pauses", "intermittent"]), geom()).unwrap();
        h.reset(1);
        // 2 mm beside the pre-insertion point: inside the pause zone (5 tolerances), outside
        // the alignment tolerance, so the operator keeps correcting.
        let o = obs([0.002, 0.0, -(0.061 + 0.02)]);
        let first = h.act(&o);
        assert!(
            first[0] < 0.0,
            "corrects the lateral error first: {first:?}"
        );
        let outs: Vec<[f32; 6]> = (0..40).map(|_| h.act(&o)).collect();
        let zero = outs.iter().position(|a| *a == [0.0; 6]).expect("a pause");
        assert!(
            outs[zero..].iter().any(|a| *a != [0.0; 6]),
            "the operator resumes after the pause"
        );
        let paused: Vec<usize> = (0..outs.len()).filter(|&k| outs[k] == [0.0; 6]).collect();
        assert!(paused.len() >= 2 && paused.len() < outs.len(), "{paused:?}");
        // The perceived error stays 2 mm throughout (the tool does not move here).
        assert!((h.last_perceived()[0] - 0.002).abs() < 1e-6);
    }

    /// Law: the held command changes only at replans (every Δ), never in between.
    #[test]
    fn submovements_are_piecewise_constant() {
        let mut h = HumanOperator::new(only(&["intermittent"]), geom()).unwrap();
        h.reset(2);
        let dt_steps = h.params.submovement_s / 0.1;
        let mut changes = 0;
        let mut last = None;
        for t in 0..30 {
            let a = h.act(&obs([0.01 - 0.0003 * t as f64, 0.0, -0.081]));
            if last.is_some_and(|l| l != a) {
                changes += 1;
            }
            last = Some(a);
        }
        assert!(
            changes as f64 <= 30.0 / dt_steps + 1.0 && changes >= 5,
            "{changes} changes with Δ = {dt_steps} steps"
        );
    }

    #[test]
    fn bad_parameters_are_refused_by_name() {
        let mut cfg = HumanConfig::default();
        cfg.worse.delay_s = 0.25;
        let e = HumanOperator::new(cfg, geom()).unwrap_err().to_string();
        assert!(
            e.contains("delay_s") && e.contains("worse") && e.contains("control periods"),
            "{e}"
        );
        let mut cfg = HumanConfig::default();
        cfg.okay.p_sequential = 1.5;
        assert!(HumanOperator::new(cfg, geom())
            .unwrap_err()
            .to_string()
            .contains("p_sequential"));
        let cfg = HumanConfig {
            insert_speed: [0.5, 0.2],
            ..HumanConfig::default()
        };
        assert!(HumanOperator::new(cfg, geom())
            .unwrap_err()
            .to_string()
            .contains("insert_speed"));
        assert!(HumanTerms::default()
            .switch_off("telepathy")
            .unwrap_err()
            .to_string()
            .contains("pauses"));
    }
}
