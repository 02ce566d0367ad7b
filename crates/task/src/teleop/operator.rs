//! The demonstrator interface: whoever (or whatever) drives the robot during demonstration
//! collection.

use crate::action::ACTION_DIM;
use crate::expert::TeleopExpert;

/// A demonstrator: it watches the observations of one episode, one per control step (its own
/// history of them is its business: a human sees the past with a delay), and answers each
/// with the normalised command sent to the robot — for a SpaceMouse operator, the driver's
/// output for that step's [`SpaceMouseReading`](super::SpaceMouseReading).
///
/// The command returned by [`Operator::act`] is executed and recorded as the demonstration's
/// action label unchanged. A real device reader implements the same trait.
pub trait Operator: Send {
    /// Starts an episode; the operator's own randomness (who is operating, their noise) is
    /// drawn from `seed`.
    fn reset(&mut self, seed: u64);

    /// The command for the observation `obs` of the current step (20-D), inside `[-1, 1]^6`.
    fn act(&mut self, obs: &[f32]) -> [f32; ACTION_DIM];

    /// [`act`](Operator::act) for operators that can fail (a real device that is unplugged):
    /// the recorder calls this one. The models never fail.
    fn try_act(&mut self, obs: &[f32]) -> crate::Result<[f32; ACTION_DIM]> {
        Ok(self.act(obs))
    }

    /// A label for the current episode's operator (a skill tier for the human model), used to
    /// split the demonstration statistics.
    fn label(&self) -> &'static str;

    /// The operator's configuration as text, stored in the dataset's metadata.
    fn describe(&self) -> String {
        String::new()
    }
}

/// The scripted expert is an operator that commands the action directly (no device): the
/// "clean expert" ablation.
impl Operator for TeleopExpert {
    fn reset(&mut self, seed: u64) {
        TeleopExpert::reset(self, seed);
    }

    fn act(&mut self, obs: &[f32]) -> [f32; ACTION_DIM] {
        TeleopExpert::act(self, obs)
    }

    fn label(&self) -> &'static str {
        "scripted"
    }

    fn describe(&self) -> String {
        format!(
            "kind = \"scripted\"\n{}",
            toml::to_string(self.params()).unwrap_or_default()
        )
    }
}
