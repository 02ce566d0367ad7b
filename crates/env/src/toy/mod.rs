//! Cheap toy envs for the learners' tests: [`PointReach`] and [`BiasedReach`].

mod biased_reach;
mod point_reach;

pub use biased_reach::{BiasedReach, BiasedReachConfig, BiasedReachExpert};
pub use point_reach::{PointReach, PointReachConfig, PointReachMetrics};
