//! The SpaceMouse's HID input reports, as Linux's `hidraw` delivers them, and the device state
//! they update. Pure: no I/O here (the device node is [`super::hidraw`]).
//!
//! Two layouts exist (the device tables of pyspacemouse and spacenavd):
//!
//! - **two reports** (SpaceNavigator, SpaceExplorer, SpaceMouse Pro, SpacePilot Pro, SpaceMouse
//!   Compact): report 1 is translation, report 2 rotation, each three little-endian `i16` axes
//!   (7 bytes with the id); a movement sends both, one after the other;
//! - **one report** (SpaceMouse Wireless, SpaceMouse Pro Wireless, the Universal Receiver):
//!   report 1 holds all six axes (13 bytes);
//! - either way report 3 is the buttons, a little-endian bit mask (bit 0 the left button, bit 1
//!   the right one; 2 bytes on the two-button models, longer on the Pro models).
//!
//! The device's axes are x right, y toward the user, z down (pushing the cap); the
//! [`AxisMap`] takes them to the action's frame (x right, y away from the user, z up) with
//! pyspacemouse's signs, so that a reading means what the operator model's
//! [`SpaceMouseReading`] means and both go through one [`SpaceMouse`](super::SpaceMouse) map.

use serde::{Deserialize, Serialize};

use super::device_error::DeviceError;
use super::SpaceMouseReading;
use crate::action::ACTION_DIM;

/// 3Dconnexion's USB vendor ids: Logitech's (the older models) and 3Dconnexion's own.
pub const VENDOR_IDS: [u16; 2] = [0x046d, 0x256f];

/// How a model lays out its axes over its reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HidLayout {
    /// Report 1 translation, report 2 rotation (3 axes each).
    TwoReports,
    /// Report 1 with all six axes.
    OneReport,
}

impl HidLayout {
    /// Every model this reader knows: `(vendor id, product id, name, layout)`, from
    /// pyspacemouse's device table.
    pub const KNOWN: [(u16, u16, &'static str, HidLayout); 8] = [
        (0x046d, 0xc626, "SpaceNavigator", HidLayout::TwoReports),
        (0x046d, 0xc627, "SpaceExplorer", HidLayout::TwoReports),
        (0x046d, 0xc629, "SpacePilot Pro", HidLayout::TwoReports),
        (0x046d, 0xc62b, "SpaceMouse Pro", HidLayout::TwoReports),
        (0x256f, 0xc635, "SpaceMouse Compact", HidLayout::TwoReports),
        (0x256f, 0xc62e, "SpaceMouse Wireless", HidLayout::OneReport),
        (
            0x256f,
            0xc632,
            "SpaceMouse Pro Wireless",
            HidLayout::OneReport,
        ),
        (
            0x256f,
            0xc652,
            "3Dconnexion Universal Receiver",
            HidLayout::OneReport,
        ),
    ];

    /// The name and layout of a known model.
    pub fn of_product(vendor: u16, product: u16) -> Option<(&'static str, HidLayout)> {
        Self::KNOWN
            .iter()
            .find(|(v, p, _, _)| *v == vendor && *p == product)
            .map(|&(_, _, n, l)| (n, l))
    }

    /// The length of report 1 (with its id byte).
    pub fn report1_len(self) -> usize {
        match self {
            HidLayout::TwoReports => 7,
            HidLayout::OneReport => 13,
        }
    }

    /// Parses `two-reports` / `one-report` (the command line's spelling).
    pub fn parse(s: &str) -> Result<Self, DeviceError> {
        match s {
            "two-reports" => Ok(HidLayout::TwoReports),
            "one-report" => Ok(HidLayout::OneReport),
            _ => Err(DeviceError::BadLayout(s.to_string())),
        }
    }
}

/// What one report says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HidEvent {
    /// Report 1 of the two-report layout: device x, y, z translation counts.
    Translation([i16; 3]),
    /// Report 2: device x, y, z rotation counts.
    Rotation([i16; 3]),
    /// Report 1 of the one-report layout: all six axes.
    SixAxes([i16; 6]),
    /// Report 3: the buttons' bit mask (bit `k` = button `k` held), its first 32 buttons.
    Buttons(u32),
}

/// Report 3's length on the two-button models (id + 2 bytes): what a byte stream is framed by.
pub const BUTTON_REPORT_LEN: usize = 3;

fn axes<const N: usize>(payload: &[u8]) -> [i16; N] {
    std::array::from_fn(|k| i16::from_le_bytes([payload[2 * k], payload[2 * k + 1]]))
}

/// Parses one whole report (id byte first). A report 1 of 7 bytes is a translation, of 13 all
/// six axes (a hidraw read returns one report, so its length tells the layout); report 2 must
/// be 7 bytes; report 3 at least 2.
pub fn parse_report(report: &[u8]) -> Result<HidEvent, DeviceError> {
    let (&id, payload) = report.split_first().ok_or(DeviceError::Truncated {
        report_id: None,
        got: 0,
        want: 1,
    })?;
    let truncated = |want: usize| DeviceError::Truncated {
        report_id: Some(id),
        got: report.len(),
        want,
    };
    match id {
        1 => match report.len() {
            7 => Ok(HidEvent::Translation(axes(payload))),
            13 => Ok(HidEvent::SixAxes(axes(payload))),
            n if n < 7 => Err(truncated(7)),
            n if n < 13 => Err(truncated(13)),
            _ => Err(DeviceError::BadLength {
                report_id: id,
                got: report.len(),
            }),
        },
        2 => match report.len() {
            7 => Ok(HidEvent::Rotation(axes(payload))),
            n if n < 7 => Err(truncated(7)),
            _ => Err(DeviceError::BadLength {
                report_id: id,
                got: report.len(),
            }),
        },
        3 => {
            if payload.is_empty() {
                return Err(truncated(2));
            }
            let mut mask = [0u8; 4];
            let n = payload.len().min(4);
            mask[..n].copy_from_slice(&payload[..n]);
            Ok(HidEvent::Buttons(u32::from_le_bytes(mask)))
        }
        _ => Err(DeviceError::UnknownReport(id)),
    }
}

/// Cuts a byte stream (a FIFO, a pty, a recording) into whole reports by the layout's report
/// lengths (report 1 by the layout, report 2 7 bytes, report 3 [`BUTTON_REPORT_LEN`]): a hidraw
/// node needs no framing (one report per read), a stream does.
#[derive(Debug, Clone)]
pub struct StreamFramer {
    layout: HidLayout,
    pending: Vec<u8>,
}

impl StreamFramer {
    /// An empty framer for `layout`.
    pub fn new(layout: HidLayout) -> Self {
        Self {
            layout,
            pending: Vec::new(),
        }
    }

    /// Appends `bytes` and returns every report they complete, in order. An unknown report id
    /// cannot be framed: it is an error (the stream is lost from there on).
    pub fn push(&mut self, bytes: &[u8]) -> Result<Vec<HidEvent>, DeviceError> {
        self.pending.extend_from_slice(bytes);
        let mut out = Vec::new();
        let mut at = 0;
        while let Some(&id) = self.pending.get(at) {
            let len = match id {
                1 => self.layout.report1_len(),
                2 => 7,
                3 => BUTTON_REPORT_LEN,
                _ => return Err(DeviceError::UnknownReport(id)),
            };
            if self.pending.len() - at < len {
                break;
            }
            out.push(parse_report(&self.pending[at..at + len])?);
            at += len;
        }
        self.pending.drain(..at);
        Ok(out)
    }

    /// The end of the stream: a report cut short is an error.
    pub fn finish(&self) -> Result<(), DeviceError> {
        match self.pending.first() {
            None => Ok(()),
            Some(&id) => Err(DeviceError::Truncated {
                report_id: Some(id),
                got: self.pending.len(),
                want: match id {
                    1 => self.layout.report1_len(),
                    2 => 7,
                    _ => BUTTON_REPORT_LEN,
                },
            }),
        }
    }
}

/// Where each action axis comes from: `source[k] = (device axis 0–5, sign ±1)` with device axes
/// x, y, z, rx, ry, rz. Default: pyspacemouse's signs, `(x, −y, −z, −rx, −ry, +rz)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct AxisMap {
    /// Per action axis: the device axis and its sign.
    pub source: [(u8, i8); ACTION_DIM],
}

impl Default for AxisMap {
    fn default() -> Self {
        Self {
            source: [(0, 1), (1, -1), (2, -1), (3, -1), (4, -1), (5, 1)],
        }
    }
}

impl AxisMap {
    /// Checks that every device axis is used once and every sign is ±1.
    pub fn validate(&self) -> Result<(), DeviceError> {
        let mut seen = [false; ACTION_DIM];
        for &(axis, sign) in &self.source {
            let a = axis as usize;
            if a >= ACTION_DIM || seen[a] || !(sign == 1 || sign == -1) {
                return Err(DeviceError::BadAxisMap(format!("{:?}", self.source)));
            }
            seen[a] = true;
        }
        Ok(())
    }

    /// The reading in the action's frame of device counts (x, y, z, rx, ry, rz). A count of
    /// −32768 negated saturates to +32767 (the puck never reports it; ±350 is full scale).
    pub fn map(&self, device: &[i16; ACTION_DIM]) -> SpaceMouseReading {
        SpaceMouseReading {
            counts: std::array::from_fn(|k| {
                let (axis, sign) = self.source[k];
                let c = device[axis as usize];
                if sign < 0 {
                    c.saturating_neg()
                } else {
                    c
                }
            }),
        }
    }

    /// The device counts whose [`map`](Self::map) is `reading` (for fixtures and tests).
    pub fn unmap(&self, reading: &SpaceMouseReading) -> [i16; ACTION_DIM] {
        let mut device = [0i16; ACTION_DIM];
        for (k, &(axis, sign)) in self.source.iter().enumerate() {
            let c = reading.counts[k];
            device[axis as usize] = if sign < 0 { c.saturating_neg() } else { c };
        }
        device
    }
}

/// The device's state as its reports leave it: the last counts of each axis and the buttons
/// held, with the count of button presses seen (so a press shorter than a control period is
/// not missed).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DeviceState {
    /// Device axis counts (x, y, z, rx, ry, rz).
    pub axes: [i16; ACTION_DIM],
    /// Buttons held now.
    pub buttons: u32,
    /// Presses (released → held) of button 0 and button 1 since the start.
    pub presses: [u64; 2],
    /// Reports applied.
    pub reports: u64,
}

impl DeviceState {
    /// Applies one report.
    pub fn apply(&mut self, ev: HidEvent) {
        match ev {
            HidEvent::Translation(t) => self.axes[..3].copy_from_slice(&t),
            HidEvent::Rotation(r) => self.axes[3..].copy_from_slice(&r),
            HidEvent::SixAxes(a) => self.axes = a,
            HidEvent::Buttons(b) => {
                for (k, p) in self.presses.iter_mut().enumerate() {
                    if b & (1 << k) != 0 && self.buttons & (1 << k) == 0 {
                        *p += 1;
                    }
                }
                self.buttons = b;
            }
        }
        self.reports += 1;
    }
}

/// The reports a device of `layout` sends for device counts `axes` (a movement), in order:
/// what fixtures and fake devices write.
pub fn encode_axes(layout: HidLayout, axes: &[i16; ACTION_DIM]) -> Vec<u8> {
    let le = |v: &[i16]| v.iter().flat_map(|c| c.to_le_bytes()).collect::<Vec<u8>>();
    match layout {
        HidLayout::TwoReports => {
            let mut out = vec![1];
            out.extend(le(&axes[..3]));
            out.push(2);
            out.extend(le(&axes[3..]));
            out
        }
        HidLayout::OneReport => {
            let mut out = vec![1];
            out.extend(le(axes));
            out
        }
    }
}

/// The two-button report 3 for a bit mask (what fixtures and fake devices write).
pub fn encode_buttons(mask: u16) -> Vec<u8> {
    let b = mask.to_le_bytes();
    vec![3, b[0], b[1]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::teleop::{SpaceMouse, SpaceMouseConfig};
    use proptest::prelude::*;

    /// A recorded stream from the documented two-report layout (the SpaceNavigator's packets
    /// seen on usbmon: `01 …`, `02 00 00 e2 ff 00 00`, `03 01 00`, `03 00 00`): translation
    /// (+100, −200, +350), rotation (0, −30, 0), button 1 pressed and released.
    const TWO_REPORT_FIXTURE: &[u8] = &[
        0x01, 0x64, 0x00, 0x38, 0xff, 0x5e, 0x01, // x +100, y −200, z +350
        0x02, 0x00, 0x00, 0xe2, 0xff, 0x00, 0x00, // rx 0, ry −30, rz 0
        0x03, 0x01, 0x00, // left button down
        0x03, 0x00, 0x00, // released
    ];

    /// The same movement from a one-report model (report 1 with all six axes).
    const ONE_REPORT_FIXTURE: &[u8] = &[
        0x01, 0x64, 0x00, 0x38, 0xff, 0x5e, 0x01, 0x00, 0x00, 0xe2, 0xff, 0x00, 0x00, //
        0x03, 0x02, 0x00, // right button down
    ];

    /// Law: both documented layouts, framed from a byte stream in any cut, give the same
    /// device counts, and through the axis map and the driver the same normalised action as the
    /// operator model's reading of those counts: x +100/350 → (0.286 − 0.05)/0.95, device y
    /// −200 → action +, device z +350 (pressed down) → action −1, ry −30 → action +.
    #[test]
    fn recorded_streams_of_both_layouts_give_the_expected_actions() {
        let driver = SpaceMouse::new(SpaceMouseConfig::default()).unwrap();
        let map = AxisMap::default();
        for (layout, bytes, presses) in [
            (HidLayout::TwoReports, TWO_REPORT_FIXTURE, [1, 0]),
            (HidLayout::OneReport, ONE_REPORT_FIXTURE, [0, 1]),
        ] {
            for cut in 0..=bytes.len() {
                let mut f = StreamFramer::new(layout);
                let mut st = DeviceState::default();
                for ev in f.push(&bytes[..cut]).unwrap() {
                    st.apply(ev);
                }
                for ev in f.push(&bytes[cut..]).unwrap() {
                    st.apply(ev);
                }
                f.finish().unwrap();
                assert_eq!(st.axes, [100, -200, 350, 0, -30, 0], "{layout:?} cut {cut}");
                assert_eq!(st.presses, presses);
                let a = driver.to_action(&map.map(&st.axes));
                let want = |c: f64| ((c / 350.0 - 0.05) / 0.95) as f32;
                assert_eq!(a[0], want(100.0));
                assert_eq!(a[1], want(200.0));
                assert_eq!(a[2], -1.0);
                assert_eq!(a[3], 0.0);
                assert_eq!(a[4], want(30.0));
                assert_eq!(a[5], 0.0);
            }
        }
    }

    /// Law: a packet read (hidraw: one report per read) tells the layout by its length.
    #[test]
    fn a_packet_tells_its_layout() {
        assert_eq!(
            parse_report(&TWO_REPORT_FIXTURE[..7]).unwrap(),
            HidEvent::Translation([100, -200, 350])
        );
        assert_eq!(
            parse_report(&ONE_REPORT_FIXTURE[..13]).unwrap(),
            HidEvent::SixAxes([100, -200, 350, 0, -30, 0])
        );
        // The Pro models' longer button report: the first 32 bits.
        assert_eq!(
            parse_report(&[3, 0x01, 0x00, 0x80, 0x01]).unwrap(),
            HidEvent::Buttons(0x0180_0001)
        );
    }

    /// Law: truncated reports, reports of a wrong length and unknown ids are errors naming the
    /// report; a stream cut inside a report is an error at its end.
    #[test]
    fn bad_reports_are_refused() {
        assert!(matches!(
            parse_report(&[1, 0, 0, 0]),
            Err(DeviceError::Truncated {
                report_id: Some(1),
                got: 4,
                want: 7
            })
        ));
        assert!(matches!(
            parse_report(&[1; 9]),
            Err(DeviceError::Truncated { want: 13, .. })
        ));
        assert!(matches!(
            parse_report(&[2; 13]),
            Err(DeviceError::BadLength { report_id: 2, .. })
        ));
        assert!(matches!(
            parse_report(&[3]),
            Err(DeviceError::Truncated { .. })
        ));
        assert!(matches!(
            parse_report(&[]),
            Err(DeviceError::Truncated { .. })
        ));
        assert!(matches!(
            parse_report(&[0x17, 80]),
            Err(DeviceError::UnknownReport(0x17))
        ));
        let mut f = StreamFramer::new(HidLayout::TwoReports);
        assert!(f.push(&TWO_REPORT_FIXTURE[..10]).unwrap().len() == 1);
        assert!(matches!(
            f.finish(),
            Err(DeviceError::Truncated {
                report_id: Some(2),
                got: 3,
                want: 7
            })
        ));
        let mut f = StreamFramer::new(HidLayout::OneReport);
        assert!(matches!(
            f.push(&[9, 0, 0]),
            Err(DeviceError::UnknownReport(9))
        ));
        let msg = DeviceError::UnknownReport(9).to_string();
        assert!(msg.contains("report id 9"), "{msg}");
    }

    #[test]
    fn bad_axis_maps_are_refused() {
        AxisMap::default().validate().unwrap();
        let mut m = AxisMap::default();
        m.source[1] = (0, 1);
        assert!(m.validate().is_err());
        m.source[1] = (1, 2);
        assert!(m.validate().is_err());
        m.source[1] = (6, 1);
        assert!(m.validate().is_err());
        assert!(HidLayout::parse("three").is_err());
    }

    proptest! {
        /// Law: encoding counts as either layout's reports and parsing them back is the
        /// identity, and the axis map's `unmap` inverts `map` (away from −32768).
        #[test]
        fn encode_parse_round_trip(c in proptest::array::uniform6(-32767i16..=32767), one in any::<bool>(), mask in any::<u16>()) {
            let layout = if one { HidLayout::OneReport } else { HidLayout::TwoReports };
            let mut bytes = encode_axes(layout, &c);
            bytes.extend(encode_buttons(mask));
            let mut st = DeviceState::default();
            for ev in StreamFramer::new(layout).push(&bytes).unwrap() {
                st.apply(ev);
            }
            prop_assert_eq!(st.axes, c);
            prop_assert_eq!(st.buttons, mask as u32);
            let map = AxisMap::default();
            prop_assert_eq!(map.unmap(&map.map(&c)), c);
        }
    }
}
