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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::teleop::hid::{encode_axes, HidLayout};
    use crate::teleop::{Framing, SpaceMouseConfig};

    /// Law: the operator's command is the driver's map of the device's latest state (the same
    /// map the operator model goes through); once the device is gone, `try_act` says so and
    /// `act` commands rest, keeping the error for the recorder.
    #[test]
    fn the_device_operator_commands_the_driver_map_and_reports_a_lost_device() {
        let dir = std::env::temp_dir().join(format!("resdock-devop-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("stream");
        let counts = [175, -350, 0, 20, 0, -100];
        std::fs::write(&path, encode_axes(HidLayout::OneReport, &counts)).unwrap();
        let dev = SpaceMouseDevice::open(&path, Framing::Stream(HidLayout::OneReport)).unwrap();
        let driver = SpaceMouse::new(SpaceMouseConfig::default()).unwrap();
        let map = AxisMap::default();
        let mut op = DeviceOperator::new(dev, driver, map).unwrap();
        // A regular file: its reports, then its end, in one poll.
        let e = op.try_act(&[0.0; 20]).unwrap_err();
        assert!(
            matches!(e, TaskError::Device(DeviceError::Disconnected { .. })),
            "{e}"
        );
        assert_eq!(op.device().state().axes, counts);
        let want = driver.to_action(&map.map(&counts));
        assert_eq!(want[1], 1.0, "device y −350 is action +y at full scale");
        assert_eq!(op.act(&[0.0; 20]), [0.0; ACTION_DIM]);
        assert!(matches!(
            op.take_error(),
            Some(DeviceError::Disconnected { .. })
        ));
        assert_eq!(op.label(), "real");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
