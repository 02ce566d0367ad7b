//! `resdock teleop`: a person records demonstrations with a real 3Dconnexion SpaceMouse (the
//! paper's §3.2 set-up) and watches the docking live in the browser.
//!
//! - [`TeleopSession`]: one control step at a time, the device's state in (its axes through
//!   the operator model's driver map, its buttons: left starts or restarts an attempt at the
//!   next seeded start pose, right discards it), the docking env stepped, [`TeleopEvent`]s out;
//!   a successful attempt (the task's own success predicate and hold) is appended to the run's
//!   `demos/demos.safetensors` atomically, labelled `real:<operator>`.
//! - [`run_teleop`]: the sitting in real time at the control rate, the device read
//!   non-blocking (`resdock_task::teleop::SpaceMouseDevice`), the events to the log and to the
//!   [`LiveServer`] (HTTP + WebSocket on 127.0.0.1 only), which serves the replay viewer in live
//!   mode.
//! - With a policy driving ([`Assist`], `--policy dp|resi|…`), the right button is
//!   hold-to-correct: while held, the person's command is added to the policy's (HIL-SERL's
//!   interventions); the corrected steps go to `demos/corrections.safetensors`
//!   ([`append_corrections`]), not to the demonstrations.
//! - Attempt `k` resets from `derive_seed(teleop seed, k)`; `demos/teleop.json` holds the next
//!   `k`, so a later sitting sees new start poses. Every seed is checked against the held-out
//!   evaluation blocks.

mod corrections;
mod live;
mod run;
mod session;

pub use corrections::{append_corrections, CorrectionSegment, CORRECTIONS_FORMAT};
pub use live::LiveServer;
pub use run::{run_teleop, TeleopOptions, TeleopSummary};
pub use session::{Assist, SessionSetup, TeleopEvent, TeleopSession, DISCARD_BUTTON, START_BUTTON};

#[cfg(test)]
mod tests;
