//! What can go wrong between the SpaceMouse and the recorder: one line each, naming the device
//! node and, where permissions are the cause, the udev rule that fixes it.

use std::path::PathBuf;

/// The udev rule that lets the logged-in user read 3Dconnexion hidraw nodes (file
/// `/etc/udev/rules.d/99-spacemouse.rules`; then `sudo udevadm control --reload && sudo udevadm
/// trigger`, or replug the device).
pub const UDEV_RULE: &str =
    r#"KERNEL=="hidraw*", ATTRS{idVendor}=="256f|046d", MODE="0660", TAG+="uaccess""#;

/// A SpaceMouse reading or device error.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// A report shorter than its id's layout.
    #[error("truncated HID report{}: {got} bytes, {want} expected", report_id.map(|i| format!(" (report id {i})")).unwrap_or_default())]
    Truncated {
        /// The report's id, if any byte came.
        report_id: Option<u8>,
        /// Bytes received.
        got: usize,
        /// Bytes the layout asks for.
        want: usize,
    },
    /// A report longer than any layout of its id.
    #[error("HID report id {report_id} has {got} bytes, which no known SpaceMouse layout sends")]
    BadLength {
        /// The report's id.
        report_id: u8,
        /// Its length.
        got: usize,
    },
    /// A report id other than 1 (axes), 2 (rotation) or 3 (buttons).
    #[error(
        "unknown HID report id {0} (a SpaceMouse sends 1, 2 and 3): is this node a SpaceMouse?"
    )]
    UnknownReport(u8),
    /// The layout's name is not one of the two.
    #[error("unknown HID layout `{0}`: expected `two-reports` or `one-report`")]
    BadLayout(String),
    /// An axis map that does not use each device axis once with sign ±1.
    #[error("axis map {0} must use each device axis 0–5 once, with sign 1 or -1")]
    BadAxisMap(String),
    /// Discovery found no known SpaceMouse.
    #[error("no SpaceMouse found under {searched} (vendor 046d or 256f, a known product): plug it in, or give its node with --device{}", if seen.is_empty() { String::new() } else { format!("; hidraw devices seen: {}", seen.join(", ")) })]
    NotFound {
        /// The sysfs directory searched.
        searched: PathBuf,
        /// What was there (`node vendor:product`).
        seen: Vec<String>,
    },
    /// The node does not exist.
    #[error("device node {} does not exist: is the SpaceMouse plugged in? (`ls /dev/hidraw*`)", path.display())]
    Absent {
        /// The node.
        path: PathBuf,
    },
    /// The node exists but this user may not read it.
    #[error("permission denied on {}: add the udev rule `{UDEV_RULE}` to /etc/udev/rules.d/99-spacemouse.rules, then `sudo udevadm control --reload && sudo udevadm trigger`", path.display())]
    Permission {
        /// The node.
        path: PathBuf,
    },
    /// The device went away while being read (unplugged, or the writer of a stream closed it).
    #[error("device {} disconnected ({reason}); what was recorded before is kept", path.display())]
    Disconnected {
        /// The node.
        path: PathBuf,
        /// What the read said.
        reason: String,
    },
    /// Another I/O failure on the node.
    #[error("reading {}: {source}", path.display())]
    Io {
        /// The node.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}
