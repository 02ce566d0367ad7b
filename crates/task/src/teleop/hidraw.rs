//! The SpaceMouse's device node: found by vendor id under `/sys/class/hidraw`, opened
//! non-blocking, read to its latest state at every control step.
//!
//! A `hidraw` node returns one whole report per read ([`Framing::Packets`], the layout told by
//! the report's length); a stand-in for it (a FIFO or a pty that a test or a recording writes)
//! is a byte stream, framed by a given layout ([`Framing::Stream`]).

use std::fs::File;
use std::io::{ErrorKind, Read};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use super::device_error::DeviceError;
use super::hid::{parse_report, DeviceState, HidLayout, StreamFramer, VENDOR_IDS};

/// A SpaceMouse found by [`find_spacemouse`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HidrawInfo {
    /// Its node (`/dev/hidrawN`).
    pub node: PathBuf,
    /// USB vendor id.
    pub vendor: u16,
    /// USB product id.
    pub product: u16,
    /// The model's name.
    pub name: &'static str,
    /// Its report layout.
    pub layout: HidLayout,
}

/// `HID_ID=0003:0000046D:0000C626` of a hidraw device's `uevent` → (vendor, product).
fn hid_id(uevent: &str) -> Option<(u16, u16)> {
    let id = uevent.lines().find_map(|l| l.strip_prefix("HID_ID="))?;
    let mut parts = id.split(':').skip(1);
    let v = u32::from_str_radix(parts.next()?, 16).ok()?;
    let p = u32::from_str_radix(parts.next()?, 16).ok()?;
    Some((u16::try_from(v).ok()?, u16::try_from(p).ok()?))
}

/// The first known SpaceMouse among the hidraw devices of `sysfs` (normally
/// `/sys/class/hidraw`), its node under `dev` (normally `/dev`), in node order.
pub fn find_spacemouse(sysfs: &Path, dev: &Path) -> Result<HidrawInfo, DeviceError> {
    let not_found = |seen| DeviceError::NotFound {
        searched: sysfs.to_path_buf(),
        seen,
    };
    let mut names: Vec<String> = match std::fs::read_dir(sysfs) {
        Ok(d) => d
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("hidraw"))
            .collect(),
        Err(_) => return Err(not_found(Vec::new())),
    };
    names.sort_by_key(|n| (n.len(), n.clone()));
    let mut seen = Vec::new();
    for n in names {
        let Ok(uevent) = std::fs::read_to_string(sysfs.join(&n).join("device/uevent")) else {
            continue;
        };
        let Some((vendor, product)) = hid_id(&uevent) else {
            continue;
        };
        seen.push(format!("{n} {vendor:04x}:{product:04x}"));
        if !VENDOR_IDS.contains(&vendor) {
            continue;
        }
        if let Some((name, layout)) = HidLayout::of_product(vendor, product) {
            return Ok(HidrawInfo {
                node: dev.join(&n),
                vendor,
                product,
                name,
                layout,
            });
        }
    }
    Err(not_found(seen))
}

/// How the node's bytes come.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Framing {
    /// One report per read (a hidraw node).
    Packets,
    /// A byte stream of reports of this layout (a FIFO, a pty, a recording).
    Stream(HidLayout),
}

/// An open SpaceMouse node and the state its reports have left.
#[derive(Debug)]
pub struct SpaceMouseDevice {
    path: PathBuf,
    file: File,
    framer: Option<StreamFramer>,
    state: DeviceState,
}

impl SpaceMouseDevice {
    /// Opens `path` for non-blocking reads. A missing node and a node this user may not read
    /// are their own errors (the latter names the udev rule).
    pub fn open(path: &Path, framing: Framing) -> Result<Self, DeviceError> {
        let file = std::fs::OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_NONBLOCK)
            .open(path)
            .map_err(|e| match e.kind() {
                ErrorKind::NotFound => DeviceError::Absent {
                    path: path.to_path_buf(),
                },
                ErrorKind::PermissionDenied => DeviceError::Permission {
                    path: path.to_path_buf(),
                },
                _ => DeviceError::Io {
                    path: path.to_path_buf(),
                    source: e,
                },
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
            framer: match framing {
                Framing::Packets => None,
                Framing::Stream(l) => Some(StreamFramer::new(l)),
            },
            state: DeviceState::default(),
        })
    }

    /// The node.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The state the reports read so far have left.
    pub fn state(&self) -> &DeviceState {
        &self.state
    }

    /// Reads every report waiting on the node (none waiting is not an error: the puck at rest
    /// sends nothing) and returns the state they leave. The end of the stream or a vanished
    /// device is [`DeviceError::Disconnected`]; a malformed report is its own error.
    pub fn poll(&mut self) -> Result<&DeviceState, DeviceError> {
        let mut buf = [0u8; 64];
        loop {
            match self.file.read(&mut buf) {
                Ok(0) => {
                    if let Some(f) = &self.framer {
                        f.finish()?;
                    }
                    return Err(self.disconnected("end of stream".into()));
                }
                Ok(n) => match &mut self.framer {
                    None => self.state.apply(parse_report(&buf[..n])?),
                    Some(f) => {
                        for ev in f.push(&buf[..n])? {
                            self.state.apply(ev);
                        }
                    }
                },
                Err(e) if e.kind() == ErrorKind::WouldBlock => return Ok(&self.state),
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                // hidraw answers EIO once its device is gone, ENODEV on some kernels.
                Err(e) if matches!(e.raw_os_error(), Some(5) | Some(19)) => {
                    return Err(self.disconnected(e.to_string()))
                }
                Err(e) => {
                    return Err(DeviceError::Io {
                        path: self.path.clone(),
                        source: e,
                    })
                }
            }
        }
    }

    fn disconnected(&self, reason: String) -> DeviceError {
        DeviceError::Disconnected {
            path: self.path.clone(),
            reason,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::teleop::hid::{encode_axes, encode_buttons};
    use std::io::Write;

    fn tmpdir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("resdock-hidraw-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// Law: discovery reads sysfs's `HID_ID`, skips other vendors and Logitech's other
    /// products, names the model and its layout, and lists what it saw when nothing matches.
    #[test]
    fn discovery_finds_the_first_known_model() {
        let d = tmpdir("sysfs");
        let add = |n: &str, id: &str| {
            let p = d.join(n).join("device");
            std::fs::create_dir_all(&p).unwrap();
            std::fs::write(
                p.join("uevent"),
                format!("DRIVER=hid-generic\nHID_ID={id}\n"),
            )
            .unwrap();
        };
        add("hidraw0", "0003:0000046D:0000C52B"); // a Logitech receiver, not a SpaceMouse
        add("hidraw1", "0003:00001234:00005678");
        let e = find_spacemouse(&d, Path::new("/dev")).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("hidraw0 046d:c52b") && msg.contains("--device"),
            "{msg}"
        );
        add("hidraw10", "0003:0000256F:0000C62E");
        add("hidraw2", "0003:0000256F:0000C635");
        let found = find_spacemouse(&d, Path::new("/dev")).unwrap();
        assert_eq!(found.node, Path::new("/dev/hidraw2"));
        assert_eq!(found.name, "SpaceMouse Compact");
        assert_eq!(found.layout, HidLayout::TwoReports);
        assert!(matches!(
            find_spacemouse(&d.join("none"), Path::new("/dev")),
            Err(DeviceError::NotFound { .. })
        ));
    }

    /// Law: an absent node and an unreadable one are their own errors, the latter naming the
    /// udev rule; a stream that ends is a disconnection, one that ends inside a report a
    /// truncation; reports already read stay in the state.
    #[test]
    fn open_and_read_errors_name_the_node() {
        let d = tmpdir("open");
        let absent = d.join("hidraw9");
        let e = SpaceMouseDevice::open(&absent, Framing::Packets).unwrap_err();
        assert!(matches!(e, DeviceError::Absent { .. }), "{e}");
        assert!(e.to_string().contains("hidraw9"));
        let e = DeviceError::Permission { path: absent };
        assert!(e.to_string().contains("udevadm") && e.to_string().contains("256f"));

        let f = d.join("stream");
        let mut bytes = encode_axes(HidLayout::TwoReports, &[1, 2, 3, 4, 5, 6]);
        bytes.extend(encode_buttons(1));
        std::fs::File::create(&f)
            .unwrap()
            .write_all(&bytes)
            .unwrap();
        let mut dev = SpaceMouseDevice::open(&f, Framing::Stream(HidLayout::TwoReports)).unwrap();
        let e = dev.poll().unwrap_err();
        assert!(matches!(e, DeviceError::Disconnected { .. }), "{e}");
        assert_eq!(dev.state().axes, [1, 2, 3, 4, 5, 6]);
        assert_eq!(dev.state().presses, [1, 0]);

        bytes.extend([1, 0, 0]);
        std::fs::write(&f, &bytes).unwrap();
        let mut dev = SpaceMouseDevice::open(&f, Framing::Stream(HidLayout::TwoReports)).unwrap();
        assert!(matches!(
            dev.poll(),
            Err(DeviceError::Truncated {
                report_id: Some(1),
                ..
            })
        ));
    }
}
