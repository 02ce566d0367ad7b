//! A person at a real SpaceMouse as an [`Operator`]: at each control step the device's latest
//! state, through the [`AxisMap`] and the same [`SpaceMouse`] driver map the operator model
//! uses, is the command. A recorded demonstration and a modelled one share every step after
//! the raw reading.

use super::device_error::DeviceError;
use super::hid::AxisMap;
use super::hidraw::SpaceMouseDevice;
use super::{Operator, SpaceMouse};
use crate::action::ACTION_DIM;
use crate::{Result, TaskError};

/// A real device driven by a person (see the module docs).
#[derive(Debug)]
pub struct DeviceOperator {
    device: SpaceMouseDevice,
    driver: SpaceMouse,
    map: AxisMap,
    error: Option<DeviceError>,
}

impl DeviceOperator {
    /// An operator reading `device` through `map` and `driver`.
    pub fn new(device: SpaceMouseDevice, driver: SpaceMouse, map: AxisMap) -> Result<Self> {
        map.validate()?;
        Ok(Self {
            device,
            driver,
            map,
            error: None,
        })
    }

    /// The device (its buttons, its node).
    pub fn device(&self) -> &SpaceMouseDevice {
        &self.device
    }

    /// Reads the device and returns the command of its latest state.
    pub fn poll_command(&mut self) -> Result<[f32; ACTION_DIM]> {
        let st = self.device.poll()?;
        Ok(self.driver.to_action(&self.map.map(&st.axes)))
    }

    /// The error that stopped the device, if any (after which [`Operator::act`] commands rest).
    pub fn take_error(&mut self) -> Option<DeviceError> {
        self.error.take()
    }
}

impl Operator for DeviceOperator {
    /// A person's seed is theirs: nothing to draw.
    fn reset(&mut self, _seed: u64) {}

    /// The command, or rest (all zeros: the arm holds its pose) once the device has failed;
    /// [`Operator::try_act`] gives the error instead.
    fn act(&mut self, obs: &[f32]) -> [f32; ACTION_DIM] {
        match self.try_act(obs) {
            Ok(a) => a,
            Err(TaskError::Device(e)) => {
                self.error = Some(e);
                [0.0; ACTION_DIM]
            }
            Err(_) => [0.0; ACTION_DIM],
        }
    }

    fn try_act(&mut self, _obs: &[f32]) -> Result<[f32; ACTION_DIM]> {
        self.poll_command()
    }

    fn label(&self) -> &'static str {
        "real"
    }

    fn describe(&self) -> String {
        format!(
            "kind = \"device\"\nnode = \"{}\"\naxis_map = \"{:?}\"\n{}",
            self.device.path().display(),
            self.map.source,
            toml::to_string(self.driver.config()).unwrap_or_default()
        )
    }
}
