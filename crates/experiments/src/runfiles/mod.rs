//! A run's files, each file's writer and reader side by side: the evaluation CSVs, the success
//! curves, and the CSV reading they share. (`timings.csv` is [`crate::rundir`]'s, beside the run
//! layout.)

pub(crate) mod csv;
pub(crate) mod curve;
pub(crate) mod eval;
#[cfg(test)]
mod tests;

pub use curve::{read_curve_csv, read_dp_curve_csv, CurvePoint};
pub use eval::read_eval_csv;
