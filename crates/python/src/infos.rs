//! The docking task's step infos as numpy arrays: one array per field, `[num_envs]` each.

use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use resdock_env::Info;
use resdock_task::DockingMetrics;

/// The info keys, in the order the dict holds them (the Python side documents them).
pub(crate) const INFO_KEYS: [&str; 17] = [
    "success",
    "episode_step",
    "hold_count",
    "position_error_m",
    "angle_error_rad",
    "seat_gap_m",
    "lateral_error_m",
    "contact_force_n",
    "peak_contact_force_n",
    "wrist_force_n",
    "wrist_torque_nm",
    "max_penetration_m",
    "clipped_actions",
    "clipped_actions_total",
    "command_drift_limited",
    "fault",
    "failure",
];

/// `{key: array [n]}` for `infos` (bools as `bool`, counters as `int64`, measures as
/// `float64`; `failure` is a list of the failure-class names, `""` where none).
pub(crate) fn infos_dict<'py>(
    py: Python<'py>,
    infos: &[Info<DockingMetrics>],
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let b =
        |f: &dyn Fn(&Info<DockingMetrics>) -> bool| -> Vec<bool> { infos.iter().map(f).collect() };
    let i = |f: &dyn Fn(&Info<DockingMetrics>) -> u32| -> Vec<i64> {
        infos.iter().map(|x| f(x) as i64).collect()
    };
    let x =
        |f: &dyn Fn(&Info<DockingMetrics>) -> f64| -> Vec<f64> { infos.iter().map(f).collect() };
    d.set_item("success", b(&|m| m.success).into_pyarray(py))?;
    d.set_item("episode_step", i(&|m| m.episode_step).into_pyarray(py))?;
    d.set_item("hold_count", i(&|m| m.metrics.hold_count).into_pyarray(py))?;
    d.set_item(
        "position_error_m",
        x(&|m| m.metrics.position_error_m).into_pyarray(py),
    )?;
    d.set_item(
        "angle_error_rad",
        x(&|m| m.metrics.angle_error_rad).into_pyarray(py),
    )?;
    d.set_item("seat_gap_m", x(&|m| m.metrics.seat_gap_m).into_pyarray(py))?;
    d.set_item(
        "lateral_error_m",
        x(&|m| m.metrics.lateral_error_m).into_pyarray(py),
    )?;
    d.set_item(
        "contact_force_n",
        x(&|m| m.metrics.contact_force_n).into_pyarray(py),
    )?;
    d.set_item(
        "peak_contact_force_n",
        x(&|m| m.metrics.peak_contact_force_n).into_pyarray(py),
    )?;
    d.set_item(
        "wrist_force_n",
        x(&|m| m.metrics.wrist_force_n).into_pyarray(py),
    )?;
    d.set_item(
        "wrist_torque_nm",
        x(&|m| m.metrics.wrist_torque_nm).into_pyarray(py),
    )?;
    d.set_item(
        "max_penetration_m",
        x(&|m| m.metrics.max_penetration_m).into_pyarray(py),
    )?;
    d.set_item(
        "clipped_actions",
        i(&|m| m.metrics.clipped_actions).into_pyarray(py),
    )?;
    d.set_item(
        "clipped_actions_total",
        i(&|m| m.metrics.clipped_actions_total).into_pyarray(py),
    )?;
    d.set_item(
        "command_drift_limited",
        b(&|m| m.metrics.command_drift_limited).into_pyarray(py),
    )?;
    d.set_item("fault", b(&|m| m.metrics.fault).into_pyarray(py))?;
    let names: Vec<&str> = infos
        .iter()
        .map(|m| m.metrics.failure.map_or("", |f| f.name()))
        .collect();
    d.set_item("failure", PyList::new(py, names)?)?;
    debug_assert_eq!(d.len(), INFO_KEYS.len());
    Ok(d)
}
