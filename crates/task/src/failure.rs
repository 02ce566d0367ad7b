//! The failure taxonomy: where and how a docking episode that did not succeed failed.
//!
//! An [`EpisodeTracker`] is fed one [`FailureSample`] per control step (no physics of its own)
//! and, at the episode's end, [`EpisodeTracker::classify`] names the furthest stage the episode
//! reached as a [`FailureClass`]; each class belongs to one [`FailurePhase`] of the docking
//! motion. [`DockingEnv`](crate::DockingEnv) runs a tracker and reports the class of a failed
//! episode in the last step's [`DockingMetrics::failure`](crate::DockingMetrics::failure).
//!
//! The classes are defined on [`FailureClass`], the thresholds (each with its reason) on
//! [`FailureThresholds`].

use nalgebra::{Isometry3, Point3};
use resdock_physics::SceneConfig;
use serde::{Deserialize, Serialize};

use crate::config::DockingConfig;

/// Distance of the pin tips from their bore mouths within which the final approach begins
/// (m; see [`FailureThresholds`]).
pub const NEAR_MOUTH_M: f64 = 0.040;

/// Consecutive control steps of contact near the bore mouths that make a "sustained" contact
/// (0.5 s at 10 Hz; see [`FailureThresholds`]).
pub const SUSTAINED_CONTACT_STEPS: u32 = 5;

/// The contact-force threshold as a fraction of the segment's weight `m·g₀` (see
/// [`FailureThresholds`]).
pub const CONTACT_FORCE_FRACTION_OF_WEIGHT: f64 = 0.05;

/// g₀ (m/s²) of the weight in the contact threshold: standard gravity, not the scene's `gravity`,
/// so a zero-gravity test scene (where the drives still push) keeps a non-zero threshold.
const STANDARD_GRAVITY: f64 = 9.81;

/// The phase of the docking motion in which an episode failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum FailurePhase {
    /// Moving from the start toward the bores.
    Approach,
    /// Within reach of the bore mouths, before touching them.
    FinalApproach,
    /// The pins at the bore mouths (rim, chamfer).
    Entry,
    /// The pins in the bores, short of the goal depth.
    Insertion,
    /// At the goal position: alignment and holding.
    Seated,
}

impl FailurePhase {
    /// A stable snake_case name (`approach`, `final_approach`, `entry`, `insertion`, `seated`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Approach => "approach",
            Self::FinalApproach => "final_approach",
            Self::Entry => "entry",
            Self::Insertion => "insertion",
            Self::Seated => "seated",
        }
    }

    /// A human label for reports.
    pub fn label(self) -> &'static str {
        match self {
            Self::Approach => "approach",
            Self::FinalApproach => "final approach",
            Self::Entry => "entry",
            Self::Insertion => "insertion",
            Self::Seated => "seated",
        }
    }
}

/// How a failed docking episode failed: the furthest stage it reached. Serialised as its
/// [`name`](FailureClass::name); [`EpisodeTracker::classify`] decides it with the
/// [`FailureThresholds`].
///
/// The classes, in order of progress (the first that applies wins):
///
/// | class | phase | the episode … |
/// |---|---|---|
/// | [`Fault`](FailureClass::Fault) | — | ended in a physics fault (any phase) |
/// | [`OverForce`](FailureClass::OverForce) | — | was stopped at the force limit (any phase; only with `[safety] enforce`) |
/// | [`NotHeld`](FailureClass::NotHeld) | seated | met the success predicate on some step, never for `K_hold` consecutive steps |
/// | [`Tilted`](FailureClass::Tilted) | seated | reached `‖p_ee − p_goal‖ < ε_p`, but never with `∠(R_ee, R_goal) < ε_q` (the predicate never held) |
/// | [`JammedInBore`](FailureClass::JammedInBore) | insertion | had both pins in their bores, never within ε_p of the goal |
/// | [`OnRim`](FailureClass::OnRim) | entry | pressed on a bore mouth (sustained contact near it), the pins never entered |
/// | [`Dithering`](FailureClass::Dithering) | final approach | came near the bore mouths, never made sustained contact there, never entered: hovering or going back and forth until the time limit |
/// | [`NeverReached`](FailureClass::NeverReached) | approach | never came near the bore mouths (it may have touched the base elsewhere) |
///
/// A success has no class. Every other failure ended at the time limit (success terminates, a
/// fault or the force limit truncates), so a class says how far the episode got in its time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum FailureClass {
    /// The pins never came within [`NEAR_MOUTH_M`] of their bore mouths.
    NeverReached,
    /// Near the mouths, but no sustained contact there and no entry until the time limit.
    Dithering,
    /// Sustained contact at the bore mouths; the pins never entered the bores.
    OnRim,
    /// Both pins entered their bores, but the tool never came within ε_p of the goal.
    JammedInBore,
    /// Within ε_p of the goal, but the angle error stayed ≥ ε_q: the predicate never held.
    Tilted,
    /// The success predicate held on some step, but never for `K_hold` consecutive steps.
    NotHeld,
    /// The episode ended in a physics fault.
    Fault,
    /// The episode was stopped at the force limit (`[safety] enforce`): a substep's contact
    /// force exceeded `force_limit_n`.
    OverForce,
}

impl FailureClass {
    /// Every class, in the order of the docking motion (approach → seated, then fault): the
    /// column order of the reports.
    pub const ALL: [FailureClass; 8] = [
        Self::NeverReached,
        Self::Dithering,
        Self::OnRim,
        Self::JammedInBore,
        Self::Tilted,
        Self::NotHeld,
        Self::Fault,
        Self::OverForce,
    ];

    /// A stable snake_case name for CSV files (`never_reached`, `dithering`, `on_rim`,
    /// `jammed_in_bore`, `tilted`, `not_held`, `fault`, `over_force`); the serde name too.
    pub fn name(self) -> &'static str {
        match self {
            Self::NeverReached => "never_reached",
            Self::Dithering => "dithering",
            Self::OnRim => "on_rim",
            Self::JammedInBore => "jammed_in_bore",
            Self::Tilted => "tilted",
            Self::NotHeld => "not_held",
            Self::Fault => "fault",
            Self::OverForce => "over_force",
        }
    }

    /// The class with this [`name`](FailureClass::name), if any.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }

    /// A human label for reports.
    pub fn label(self) -> &'static str {
        match self {
            Self::NeverReached => "never reached the bores",
            Self::Dithering => "dithering near the bores",
            Self::OnRim => "on the rim, never entered",
            Self::JammedInBore => "jammed in the bores",
            Self::Tilted => "inserted, tilted beyond ε_q",
            Self::NotHeld => "seated, not held K_hold steps",
            Self::Fault => "physics fault",
            Self::OverForce => "stopped at the force limit",
        }
    }

    /// The phase the class belongs to; `None` for [`Fault`](FailureClass::Fault) and
    /// [`OverForce`](FailureClass::OverForce), which can end an episode in any phase.
    pub fn phase(self) -> Option<FailurePhase> {
        match self {
            Self::NeverReached => Some(FailurePhase::Approach),
            Self::Dithering => Some(FailurePhase::FinalApproach),
            Self::OnRim => Some(FailurePhase::Entry),
            Self::JammedInBore => Some(FailurePhase::Insertion),
            Self::Tilted | Self::NotHeld => Some(FailurePhase::Seated),
            Self::Fault | Self::OverForce => None,
        }
    }
}

impl std::fmt::Display for FailureClass {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Where the two pin tips are relative to their bore mouths (the worse pin of each measure).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PinTips {
    /// Depth of the shallower pin tip below the base's mating face, along z_B (m; negative
    /// above the face, `insertion_depth` when seated).
    pub depth_m: f64,
    /// The larger distance of a pin tip from its bore's axis, in the x_B–y_B plane (m).
    pub lateral_m: f64,
}

impl PinTips {
    /// The pin tips of a segment at `segment_in_base` (the pose of S in B) for the scene's
    /// geometry: tip `(±pin_offset, 0, insertion_depth)` in S against mouth centre
    /// `(±pin_offset, 0, 0)` in B.
    pub fn of(segment_in_base: &Isometry3<f64>, scene: &SceneConfig) -> Self {
        let mut out = Self {
            depth_m: f64::INFINITY,
            lateral_m: 0.0,
        };
        for sx in [-1.0, 1.0] {
            let x = sx * scene.pin_offset;
            let tip = segment_in_base * Point3::new(x, 0.0, scene.insertion_depth);
            out.depth_m = out.depth_m.min(tip.z);
            out.lateral_m = out.lateral_m.max((tip.x - x).hypot(tip.y));
        }
        out
    }

    /// The farther pin's distance from its mouth centre, bounded above by combining the two
    /// worse measures: `√(max(−depth, 0)² + lateral²)` (m; the lateral distance alone once both
    /// tips are below the face).
    pub fn mouth_distance_m(&self) -> f64 {
        (-self.depth_m).max(0.0).hypot(self.lateral_m)
    }
}

/// What an [`EpisodeTracker`] reads from one control step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FailureSample {
    /// The pin tips after the step.
    pub pins: PinTips,
    /// ‖p_ee − p_goal‖ after the step (m).
    pub position_error_m: f64,
    /// Norm of the net contact force on the segment (N).
    pub contact_force_n: f64,
    /// The reward's hold count: consecutive steps, this one included, on which the success
    /// predicate held.
    pub hold_count: u32,
    /// Whether the step ended in a physics fault (its other quantities are then ignored).
    pub fault: bool,
    /// Whether the step was stopped at the force limit.
    pub over_force: bool,
}

/// The thresholds of the failure taxonomy ([`FailureThresholds::for_task`] for a task).
///
/// Progress is measured at the **pin tips**, not at the segment's centre: the pins sit
/// `pin_offset` = 0.4 m from the axis, so the ±3° start tilt moves them ±21 mm along the
/// insertion axis against the centre (one pin can be in its bore while the other is on the rim).
/// A pin tip is the point `(±pin_offset, 0, insertion_depth)` of the segment frame S; its
/// bore's mouth centre is `(±pin_offset, 0, 0)` of the base frame B, on the mating face (the
/// lead-in chamfer is cut *below* the face). [`PinTips`] keeps the worse pin of each measure:
/// the shallower tip depth below the face and the larger distance from the bore axis.
///
/// - **Near the mouths**: both tips within [`NEAR_MOUTH_M`] = 40 mm of their mouth centres,
///   `√(max(−depth, 0)² + lateral²) < 40 mm`. The final approach starts at the pre-insertion
///   pose where both demonstrators (the scripted expert and the human-operator model) align
///   before inserting: their 20 mm standoff before the entry, i.e. the tips 21 mm above the
///   mouths. A policy stalled there is in its final approach, so the bound must contain that
///   pose with a margin for hovering and tracking error (the expert hovers at 21–23 mm); 40 mm
///   (about twice the standoff, one pin diameter, four full-scale control steps) does, and
///   stays far from the starts (≥ 150 mm back).
/// - **In the bores**: the shallower tip deeper than `chamfer + pin_edge_radius` (1.75 mm)
///   below the face — the pin's full-radius flank is past the lead-in, inside the straight
///   wall — and the tips within `clearance + chamfer` (2 mm) of the bore axes. The lateral test
///   keeps a pin pressed onto the flat rim (≥ 2.75 mm off axis: clearance + chamfer + edge
///   radius) from counting as inserted when it penetrates the rim by a few millimetres before
///   the 5 mm penetration fault; a pin in its bore is at most `clearance` (1 mm) off axis.
/// - **Contact**: the net contact force on the segment above 5 % of its weight (73.6 N for
///   150 kg). A segment moving freely reads exactly 0 N (rapier reports no force without a
///   touching contact), while every real contact of the 150 kg segment under the 50 Hz drives
///   is in the kilonewtons (measured with the default scene: pins sliding in the bores
///   0.9–2 kN, seated on the pads 1.2 kN at rest and ≈ 9 kN with the expert still pushing, a pin
///   pressed on the rim 6–15 kN). The threshold sits far above the first and far below the
///   second, and scales with the payload.
/// - **Sustained**: [`SUSTAINED_CONTACT_STEPS`] = 5 consecutive control steps (0.5 s) of
///   contact while near the mouths. Half a second of continuous load is the arm pushing on
///   the rim, not a passing touch; it is half of `K_hold`, the reward's own "stable rather than
///   transient" time scale.
/// - **Positioned**: `‖p_ee − p_goal‖ < ε_p` (the reward's own test, 2 mm by default). The
///   predicate's verdict (whether the angle was within ε_q too) and the `K_hold` requirement
///   come in through the reward's hold count and the success flag, so the tracker cannot
///   disagree with the reward.
///
/// None of these values was chosen by looking at any method's results: each follows from the
/// geometry, the action scale or the reward's definition above.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FailureThresholds {
    /// Both pin tips within this distance of their mouth centres are near the mouths (m;
    /// [`NEAR_MOUTH_M`]).
    pub near_mouth_m: f64,
    /// The shallower tip deeper than this below the face is in the bores (m;
    /// `chamfer + pin_edge_radius`).
    pub entry_depth_m: f64,
    /// … and the tips closer than this to the bore axes (m; `clearance + chamfer`).
    pub entry_lateral_m: f64,
    /// ε_p: the tool within this distance of the goal is positioned (m).
    pub position_tolerance_m: f64,
    /// A net contact force above this is contact (N; 5 % of the segment's weight).
    pub contact_force_n: f64,
    /// Consecutive steps of contact near the mouths that make a sustained contact.
    pub sustained_contact_steps: u32,
}

impl FailureThresholds {
    /// The thresholds for a task configuration (its scene geometry, payload and ε_p).
    pub fn for_task(cfg: &DockingConfig) -> Self {
        let s = &cfg.scene;
        Self {
            near_mouth_m: NEAR_MOUTH_M,
            entry_depth_m: s.chamfer + s.pin_edge_radius,
            entry_lateral_m: s.clearance + s.chamfer,
            position_tolerance_m: cfg.reward.position_tolerance_m,
            contact_force_n: CONTACT_FORCE_FRACTION_OF_WEIGHT * s.segment_mass * STANDARD_GRAVITY,
            sustained_contact_steps: SUSTAINED_CONTACT_STEPS,
        }
    }
}

/// Follows one episode's progress toward the seat and classifies its failure (pure: no physics;
/// the caller feeds it each step's [`FailureSample`]).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeTracker {
    thresholds: FailureThresholds,
    fault: bool,
    over_force: bool,
    held: bool,
    positioned: bool,
    entered: bool,
    near: bool,
    contact_run: u32,
    sustained_contact: bool,
}

impl EpisodeTracker {
    /// A tracker at the start of an episode.
    pub fn new(thresholds: FailureThresholds) -> Self {
        Self {
            thresholds,
            fault: false,
            over_force: false,
            held: false,
            positioned: false,
            entered: false,
            near: false,
            contact_run: 0,
            sustained_contact: false,
        }
    }

    /// The thresholds in use.
    pub fn thresholds(&self) -> &FailureThresholds {
        &self.thresholds
    }

    /// Forgets the episode (call on reset).
    pub fn reset(&mut self) {
        *self = Self::new(self.thresholds);
    }

    /// Records one control step. Non-finite quantities count as "not reached".
    pub fn observe(&mut self, s: &FailureSample) {
        let t = &self.thresholds;
        if s.fault {
            self.fault = true;
            return;
        }
        self.over_force |= s.over_force;
        let near = s.pins.mouth_distance_m() < t.near_mouth_m;
        self.near |= near;
        self.held |= s.hold_count >= 1;
        self.positioned |= s.position_error_m < t.position_tolerance_m;
        self.entered |= s.pins.depth_m > t.entry_depth_m && s.pins.lateral_m < t.entry_lateral_m;
        self.contact_run = if near && s.contact_force_n > t.contact_force_n {
            self.contact_run + 1
        } else {
            0
        };
        self.sustained_contact |= self.contact_run >= t.sustained_contact_steps;
    }

    /// The episode's failure class: `None` when `success` (the episode's last step reported
    /// success), otherwise the furthest stage it reached (the order of [`FailureClass`]).
    pub fn classify(&self, success: bool) -> Option<FailureClass> {
        if success {
            return None;
        }
        Some(if self.fault {
            FailureClass::Fault
        } else if self.over_force {
            FailureClass::OverForce
        } else if self.held {
            FailureClass::NotHeld
        } else if self.positioned {
            FailureClass::Tilted
        } else if self.entered {
            FailureClass::JammedInBore
        } else if self.sustained_contact {
            FailureClass::OnRim
        } else if self.near {
            FailureClass::Dithering
        } else {
            FailureClass::NeverReached
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The default scene's thresholds, written out (chamfer 1 mm, edge 0.75 mm, clearance 1 mm,
    /// ε_p 2 mm, 150 kg).
    fn thresholds() -> FailureThresholds {
        FailureThresholds {
            near_mouth_m: 0.040,
            entry_depth_m: 0.00175,
            entry_lateral_m: 0.002,
            position_tolerance_m: 0.002,
            contact_force_n: 0.05 * 150.0 * 9.81,
            sustained_contact_steps: 5,
        }
    }

    /// One step: tip depth (m, + = below the face), tip lateral (m), position error (m),
    /// contact force (N), hold count.
    fn s(depth: f64, lateral: f64, pos: f64, force: f64, hold: u32) -> FailureSample {
        FailureSample {
            pins: PinTips {
                depth_m: depth,
                lateral_m: lateral,
            },
            position_error_m: pos,
            contact_force_n: force,
            hold_count: hold,
            fault: false,
            over_force: false,
        }
    }

    fn run(steps: &[FailureSample], success: bool) -> Option<FailureClass> {
        let mut t = EpisodeTracker::new(thresholds());
        for x in steps {
            t.observe(x);
        }
        t.classify(success)
    }

    /// A descent from 200 mm above the mouths to `stop` (m, tip depth), 10 mm a step, at
    /// `lateral` (m) off axis, free of contact; the tool 0.7 m back from the tips.
    fn descend(stop: f64, lateral: f64) -> Vec<FailureSample> {
        let mut v = Vec::new();
        let mut d = -0.2;
        while d < stop {
            v.push(s(d, lateral, 0.06 - d, 0.0, 0));
            d += 0.01;
        }
        v.push(s(stop, lateral, 0.06 - stop, 0.0, 0));
        v
    }

    /// Law: the thresholds follow from the default task's geometry, payload and ε_p.
    #[test]
    fn thresholds_follow_the_default_task() {
        let t = FailureThresholds::for_task(&DockingConfig::default());
        let want = thresholds();
        assert!((t.near_mouth_m - want.near_mouth_m).abs() < 1e-12);
        assert!((t.entry_depth_m - want.entry_depth_m).abs() < 1e-12);
        assert!((t.entry_lateral_m - want.entry_lateral_m).abs() < 1e-12);
        assert!((t.position_tolerance_m - want.position_tolerance_m).abs() < 1e-12);
        assert!(
            (t.contact_force_n - want.contact_force_n).abs() < 1e-9,
            "{}",
            t.contact_force_n
        );
        assert_eq!(t.sustained_contact_steps, want.sustained_contact_steps);
    }

    /// Constructed episode: stops 100 mm above the mouths and stays there → never reached.
    #[test]
    fn stopping_far_away_never_reaches() {
        let mut ep = descend(-0.1, 0.0);
        ep.extend(std::iter::repeat_n(s(-0.1, 0.0, 0.16, 0.0, 0), 200));
        assert_eq!(run(&ep, false), Some(FailureClass::NeverReached));
        // Resting on the base 45 mm beside the bores is not "near the mouths" either.
        let mut ep = descend(0.0, 0.045);
        ep.extend(std::iter::repeat_n(s(0.0, 0.045, 0.06, 4000.0, 0), 200));
        assert_eq!(run(&ep, false), Some(FailureClass::NeverReached));
    }

    /// Constructed episode: comes to 5 mm above the mouths, then moves back and forth between
    /// 5 and 60 mm above them with a few short taps of the rim → dithering.
    #[test]
    fn hovering_and_tapping_is_dithering() {
        let mut ep = descend(-0.005, 0.004);
        for k in 0..40 {
            let d = if k % 2 == 0 { -0.06 } else { -0.005 };
            ep.push(s(d, 0.004, 0.06 - d, 0.0, 0));
            if k % 8 == 0 {
                // A tap: contact on one step (and four in a row once), never five.
                let taps = if k == 16 { 4 } else { 1 };
                ep.extend(std::iter::repeat_n(s(0.0, 0.004, 0.06, 5000.0, 0), taps));
            }
        }
        assert_eq!(run(&ep, false), Some(FailureClass::Dithering));
        // Stalled at the demonstrators' pre-insertion pose (tips 21–23 mm above the mouths).
        let mut ep = descend(-0.021, 0.0005);
        ep.extend((0..200).map(|k| {
            s(
                -0.021 - 0.001 * (k % 3) as f64,
                0.0005 + 0.0002 * (k % 2) as f64,
                0.081,
                0.0,
                0,
            )
        }));
        assert_eq!(run(&ep, false), Some(FailureClass::Dithering));
    }

    /// Constructed episode: lands 3.75 mm off axis on the flat rim and presses on it (the
    /// rim penetrated by 2 mm, deeper than the entry depth) → on the rim.
    #[test]
    fn pressing_on_the_rim_is_on_rim() {
        let mut ep = descend(0.0, 0.00375);
        ep.extend(std::iter::repeat_n(
            s(0.002, 0.00375, 0.058, 10_000.0, 0),
            150,
        ));
        assert_eq!(run(&ep, false), Some(FailureClass::OnRim));
    }

    /// Constructed episode: both pins enter (2 mm → 30 mm deep, 0.5 mm off axis), then stick
    /// 30 mm short of the seat under a large wall force → jammed in the bores.
    #[test]
    fn stopping_inside_the_bores_is_jammed() {
        let mut ep = descend(0.0, 0.0015);
        ep.extend(
            (1..=30).map(|k| s(0.001 * k as f64, 0.0005, 0.06 - 0.001 * k as f64, 1500.0, 0)),
        );
        ep.extend(std::iter::repeat_n(s(0.030, 0.0005, 0.030, 9000.0, 0), 150));
        assert_eq!(run(&ep, false), Some(FailureClass::JammedInBore));
    }

    /// Constructed episode: goes all the way in (the tool 1 mm from the goal), but the angle
    /// stays beyond ε_q, so the hold count never leaves 0 → tilted.
    #[test]
    fn seated_but_tilted_is_tilted() {
        let mut ep = descend(0.0, 0.0005);
        ep.extend(
            (1..=59).map(|k| s(0.001 * k as f64, 0.0005, 0.06 - 0.001 * k as f64, 1500.0, 0)),
        );
        ep.extend(std::iter::repeat_n(
            s(0.0595, 0.0008, 0.001, 9000.0, 0),
            150,
        ));
        assert_eq!(run(&ep, false), Some(FailureClass::Tilted));
    }

    /// Constructed episode: seated, the predicate holds for 3, then 7, then 9 steps, broken up
    /// by a bounce out of ε_p each time, until the time limit → not held.
    #[test]
    fn holding_fewer_than_k_steps_is_not_held() {
        let mut ep = descend(0.0, 0.0005);
        ep.extend(
            (1..=60).map(|k| s(0.001 * k as f64, 0.0005, 0.06 - 0.001 * k as f64, 1500.0, 0)),
        );
        for run_len in [3u32, 7, 9, 9, 9] {
            ep.extend((1..=run_len).map(|k| s(0.06, 0.0005, 0.001, 1200.0, k)));
            ep.push(s(0.057, 0.0005, 0.003, 1200.0, 0));
        }
        assert_eq!(run(&ep, false), Some(FailureClass::NotHeld));
    }

    /// Constructed episode: a fault while the pins are in the bores (the fault step's other
    /// quantities are ignored, e.g. its zero position error) → fault, whatever came before.
    #[test]
    fn a_fault_is_a_fault() {
        let mut ep = descend(0.0, 0.0005);
        ep.extend(
            (1..=20).map(|k| s(0.001 * k as f64, 0.0005, 0.06 - 0.001 * k as f64, 1500.0, 0)),
        );
        ep.push(FailureSample {
            fault: true,
            ..FailureSample::default()
        });
        assert_eq!(run(&ep, false), Some(FailureClass::Fault));
        let mut t = EpisodeTracker::new(thresholds());
        t.observe(&FailureSample {
            fault: true,
            ..FailureSample::default()
        });
        assert_eq!(t.classify(false), Some(FailureClass::Fault));
    }

    /// Constructed episode: stopped at the force limit while seated → over_force, though it had
    /// held the predicate; a fault after it still wins (a fault counts whatever came before).
    #[test]
    fn the_force_limit_is_its_own_class_below_a_fault() {
        let mut ep = descend(0.0, 0.0005);
        ep.extend((1..=3).map(|k| s(0.06, 0.0005, 0.0005, 1200.0, k)));
        ep.push(FailureSample {
            over_force: true,
            ..s(0.06, 0.0005, 0.0005, 20_000.0, 4)
        });
        assert_eq!(run(&ep, false), Some(FailureClass::OverForce));
        ep.push(FailureSample {
            fault: true,
            ..FailureSample::default()
        });
        assert_eq!(run(&ep, false), Some(FailureClass::Fault));
    }

    /// Constructed episode: a clean docking that holds K_hold = 10 steps → success, no class;
    /// after a reset the tracker has forgotten it.
    #[test]
    fn a_success_has_no_class_and_reset_forgets() {
        let mut ep = descend(0.0, 0.0005);
        ep.extend(
            (1..=60).map(|k| s(0.001 * k as f64, 0.0005, 0.06 - 0.001 * k as f64, 1500.0, 0)),
        );
        ep.extend((1..=10).map(|k| s(0.06, 0.0005, 0.0005, 1200.0, k)));
        assert_eq!(run(&ep, true), None);
        let mut t = EpisodeTracker::new(thresholds());
        for x in &ep {
            t.observe(x);
        }
        t.reset();
        assert_eq!(t, EpisodeTracker::new(thresholds()));
        assert_eq!(t.classify(false), Some(FailureClass::NeverReached));
    }

    /// Law: names are stable, unique, round-trip through `from_name`, and are the serde names;
    /// every class but the fault has a phase, in the order of the motion.
    #[test]
    fn names_round_trip_and_phases_follow_the_motion() {
        let names: std::collections::HashSet<&str> =
            FailureClass::ALL.iter().map(|c| c.name()).collect();
        assert_eq!(names.len(), FailureClass::ALL.len());
        for c in FailureClass::ALL {
            assert_eq!(FailureClass::from_name(c.name()), Some(c));
            assert_eq!(toml::Value::try_from(c).unwrap().as_str(), Some(c.name()));
            assert!(!c.label().is_empty());
        }
        assert_eq!(FailureClass::from_name("jammed"), None);
        let phases: Vec<FailurePhase> =
            FailureClass::ALL.iter().filter_map(|c| c.phase()).collect();
        assert!(phases.windows(2).all(|w| w[0] <= w[1]), "{phases:?}");
        assert_eq!(FailureClass::Fault.phase(), None);
        assert_eq!(FailureClass::OverForce.phase(), None);
        assert_eq!(FailurePhase::FinalApproach.name(), "final_approach");
    }

    /// Law: a segment seated in B has both tips `insertion_depth` below the face on their bore
    /// axes; lifted by h and shifted sideways by d, the tips are h − depth above it, d off; a
    /// tilt about y_B sinks one tip and lifts the other by pin_offset·sin θ.
    #[test]
    fn pin_tips_follow_the_segment_pose() {
        let scene = SceneConfig::default();
        let seated = PinTips::of(&Isometry3::identity(), &scene);
        assert!((seated.depth_m - scene.insertion_depth).abs() < 1e-12 && seated.lateral_m < 1e-12);
        let lifted = PinTips::of(&Isometry3::translation(0.003, 0.004, -0.1), &scene);
        assert!((lifted.depth_m - (scene.insertion_depth - 0.1)).abs() < 1e-12);
        assert!((lifted.lateral_m - 0.005).abs() < 1e-12);
        assert!((lifted.mouth_distance_m() - (0.04f64).hypot(0.005)).abs() < 1e-12);
        let theta = 3f64.to_radians();
        let tilted = PinTips::of(&Isometry3::rotation(nalgebra::Vector3::y() * theta), &scene);
        let shallow = scene.insertion_depth * theta.cos() - scene.pin_offset * theta.sin();
        assert!(
            (tilted.depth_m - shallow).abs() < 1e-12,
            "{tilted:?} vs {shallow}"
        );
    }

    /// Law (physics in the loop): the env classifies its own episodes — the expert docks (no
    /// class, and no class on any step); the expert aiming 1 mm beyond the lead-in's capture
    /// range (clearance + chamfer + edge radius) presses on the rim (on_rim, in the entry
    /// phase); zero actions from a start ≥ 150 mm back never reach the bores. Only the last
    /// step of an episode carries the class.
    #[test]
    fn the_env_classifies_its_episodes() {
        use crate::{expert_geometry, DockingEnv, ExpertParams, TeleopExpert};
        use resdock_env::Env;
        let mut env = DockingEnv::new(
            DockingConfig::with_overrides("[episode]\ntime_limit = 150\n").unwrap(),
        )
        .unwrap();
        let scene = env.config().scene.clone();
        let beyond = scene.clearance + scene.chamfer + scene.pin_edge_radius + 1e-3;
        let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
        // Goal-relative observations: a target seen shifted by +b is a tool position shifted by −b.
        let goal_relative = env.config().observation.frame == crate::ObservationFrame::GoalRelative;
        let axis = if goal_relative { 0 } else { 13 };
        let sign = if goal_relative { -1.0 } else { 1.0 };
        for (seed, bias, zero, want) in [
            (500u64, 0.0, false, None),
            (500, beyond, false, Some(FailureClass::OnRim)),
            (501, beyond, false, Some(FailureClass::OnRim)),
            (502, 0.0, true, Some(FailureClass::NeverReached)),
        ] {
            let (mut obs, _) = env.reset(Some(seed)).unwrap();
            expert.reset(seed);
            loop {
                let mut seen = obs.clone();
                seen[axis] += (sign * bias) as f32;
                let a = if zero { [0.0; 6] } else { expert.act(&seen) };
                let st = env.step(&a).unwrap();
                let done = st.done();
                obs = st.obs;
                if !done {
                    assert_eq!(
                        st.info.metrics.failure, None,
                        "seed {seed}: a class before the end"
                    );
                    continue;
                }
                assert_eq!(
                    st.info.success,
                    want.is_none(),
                    "seed {seed} bias {bias}: {:?}",
                    st.info.metrics
                );
                assert_eq!(
                    st.info.metrics.failure, want,
                    "seed {seed} bias {bias}: {:?}",
                    st.info.metrics
                );
                break;
            }
        }
        assert_eq!(FailureClass::OnRim.phase(), Some(FailurePhase::Entry));
    }

    proptest! {
        /// Law: classification is total (any finite or non-finite step sequence gets a class),
        /// and it is `None` exactly when the episode succeeded.
        #[test]
        fn classify_is_total_and_none_iff_success(
            steps in proptest::collection::vec(
                (prop_oneof![-0.3f64..0.08, Just(f64::NAN), Just(f64::INFINITY)], 0f64..0.05, 0f64..0.4, 0f64..2000.0, 0u32..12, proptest::bool::weighted(0.02)),
                0..120,
            ),
            success in any::<bool>(),
        ) {
            let mut t = EpisodeTracker::new(thresholds());
            for (d, l, p, f, h, fault) in steps {
                t.observe(&FailureSample { pins: PinTips { depth_m: d, lateral_m: l }, position_error_m: p, contact_force_n: f, hold_count: h, fault, over_force: false });
            }
            let c = t.classify(success);
            prop_assert_eq!(c.is_none(), success);
            if let Some(c) = c {
                prop_assert!(FailureClass::ALL.contains(&c));
            }
        }
    }
}
