//! Demonstrators: who drives the robot when demonstrations are recorded (paper §3.2: a person
//! with a 3Dconnexion SpaceMouse).
//!
//! - [`Operator`]: observation → one command per control step; the command is executed and
//!   recorded unchanged. A real device reader can implement it.
//! - [`SpaceMouse`]: the driver's map from raw axis counts ([`SpaceMouseReading`], about ±350
//!   per axis) to the normalised action, as robosuite's and LeRobot's teleoperators do.
//! - [`DeviceOperator`]: a person at a real SpaceMouse, read from its `hidraw` node
//!   ([`SpaceMouseDevice`], found by vendor id with [`find_spacemouse`]; its reports in
//!   [`hid`]), through the same driver map.
//! - [`HumanOperator`]: a literature-grounded model of a person using it (delay, intermittent
//!   submovements, signal-dependent motor noise, a perceptual floor, the device deadband,
//!   translation↔rotation cross-coupling, DOF-group switching, move-and-wait pauses, jam
//!   handling), in three skill tiers; every term with its source and range in its docs.
//! - The scripted [`TeleopExpert`](crate::TeleopExpert) is an operator too (the "clean expert"
//!   ablation).
//! - [`DemoStats`]: what a set of demonstrations looks like (length, idle share, submovements,
//!   final-phase share, translation–rotation simultaneity), overall and per tier.

mod device_error;
mod device_operator;
pub mod hid;
mod hidraw;
mod human;
mod operator;
mod spacemouse;
mod stats;

pub use device_error::{DeviceError, UDEV_RULE};
pub use device_operator::DeviceOperator;
pub use hidraw::{find_spacemouse, Framing, HidrawInfo, SpaceMouseDevice};

pub use human::{HumanConfig, HumanOperator, HumanPhase, HumanTerms, Tier, TierParams};
pub use operator::Operator;
pub use spacemouse::{SpaceMouse, SpaceMouseConfig, SpaceMouseReading};
pub use stats::{
    command_groups, in_final_phase, tool_in_goal, DemoStats, DemoStatsReport, EpisodeFeatures,
    FINAL_PHASE_M, PEAK_FRACTION,
};

/// The default task's operator geometry without building an env (unit tests): insertion along
/// +z of a goal at the identity, bore entry 61 mm before the seat, 10 mm / 0.01 rad per step,
/// goal-relative observations, 1 mm clearance, pins 0.4 m off the axis, 10 Hz.
#[cfg(test)]
pub(crate) fn test_geometry() -> crate::ExpertGeometry {
    crate::ExpertGeometry {
        insertion_axis: nalgebra::Vector3::z_axis(),
        entry_distance_m: 0.061,
        max_translation_m: 0.01,
        max_rotation_rad: 0.01,
        obs_frame: crate::ObservationFrame::GoalRelative,
        clearance_m: 0.001,
        pin_offset_m: 0.4,
        control_dt_s: 0.1,
    }
}
