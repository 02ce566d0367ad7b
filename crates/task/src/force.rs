//! What an episode cost in force: the contact force between segment and base and the wrist
//! wrench, over the whole episode and over its seated steps.
//!
//! A [`ForceTracker`] is fed every physics substep's loads ([`ForceTracker::substep`]) and told
//! at the end of each control step whether that step was seated ([`ForceTracker::end_step`]);
//! [`ForceTracker::summary`] gives the episode's [`EpisodeForces`]. [`DockingEnv`](crate::DockingEnv)
//! runs one and reports the summary in the last step's
//! [`DockingMetrics::forces`](crate::DockingMetrics::forces).
//!
//! **Seated** is the failure taxonomy's seated phase: the tool within ε_p of the goal
//! (`‖p_ee − p_goal‖ < ε_p`) after the step. Its loads are those of the mating itself: the pads'
//! reaction while the arm still pushes, a pin pressed on its bore wall while the policy tries to
//! hold.

use serde::{Deserialize, Serialize};

/// The loads of one episode (N, N·m). Peaks and means run over the physics substeps (120 Hz),
/// so a contact spike between two control steps counts; the wrist values are the sensor's
/// full reading, the segment's weight included.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct EpisodeForces {
    /// Largest net contact force on the segment (N).
    pub peak_contact_force_n: f64,
    /// Mean net contact force over the episode's substeps (N).
    pub mean_contact_force_n: f64,
    /// Largest wrist force (N).
    pub peak_wrist_force_n: f64,
    /// Largest wrist torque about the flange (N·m).
    pub peak_wrist_torque_nm: f64,
    /// Control steps on which the tool was seated (within ε_p of the goal).
    pub seated_steps: u32,
    /// Largest contact force during the seated steps (N; NaN if never seated).
    pub peak_seated_force_n: f64,
    /// Mean contact force over the seated steps' substeps (N; NaN if never seated).
    pub mean_seated_force_n: f64,
}

impl EpisodeForces {
    /// The summary's names and values, in a fixed order: the columns of an evaluation file
    /// (`peak_contact_force_n`, `mean_contact_force_n`, `peak_wrist_force_n`,
    /// `peak_wrist_torque_nm`, `seated_steps`, `peak_seated_force_n`, `mean_seated_force_n`).
    pub fn named(&self) -> [(&'static str, f64); 7] {
        let v = [
            self.peak_contact_force_n,
            self.mean_contact_force_n,
            self.peak_wrist_force_n,
            self.peak_wrist_torque_nm,
            self.seated_steps as f64,
            self.peak_seated_force_n,
            self.mean_seated_force_n,
        ];
        std::array::from_fn(|k| (Self::NAMES[k], v[k]))
    }

    /// The names of [`Self::named`], in its order.
    pub const NAMES: [&'static str; 7] = [
        "peak_contact_force_n",
        "mean_contact_force_n",
        "peak_wrist_force_n",
        "peak_wrist_torque_nm",
        "seated_steps",
        "peak_seated_force_n",
        "mean_seated_force_n",
    ];
}

/// Running peak and sum of a load.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Acc {
    peak: f64,
    sum: f64,
    n: u64,
}

impl Acc {
    fn add(&mut self, v: f64) {
        self.peak = self.peak.max(v);
        self.sum += v;
        self.n += 1;
    }

    fn merge(&mut self, o: &Acc) {
        self.peak = self.peak.max(o.peak);
        self.sum += o.sum;
        self.n += o.n;
    }

    /// `(peak, mean)`, NaN for both when nothing was added.
    fn peak_mean(&self) -> (f64, f64) {
        if self.n == 0 {
            (f64::NAN, f64::NAN)
        } else {
            (self.peak, self.sum / self.n as f64)
        }
    }
}

/// Accumulates an episode's [`EpisodeForces`] (pure: the caller feeds the loads).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ForceTracker {
    contact: Acc,
    seated: Acc,
    step: Acc,
    wrist_force: f64,
    wrist_torque: f64,
    seated_steps: u32,
}

impl ForceTracker {
    /// A tracker at the start of an episode.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets the episode (call on reset).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Records one physics substep: the net contact force's norm (N) and the wrist force's and
    /// torque's norms (N, N·m).
    pub fn substep(&mut self, contact_n: f64, wrist_force_n: f64, wrist_torque_nm: f64) {
        self.step.add(contact_n);
        self.wrist_force = self.wrist_force.max(wrist_force_n);
        self.wrist_torque = self.wrist_torque.max(wrist_torque_nm);
    }

    /// Ends a control step: its substeps join the episode's loads, and the seated loads when
    /// the step ended seated. Returns the step's peak contact force (N; 0 without substeps).
    pub fn end_step(&mut self, seated: bool) -> f64 {
        let step = std::mem::take(&mut self.step);
        self.contact.merge(&step);
        if seated {
            self.seated.merge(&step);
            self.seated_steps += 1;
        }
        step.peak
    }

    /// The episode so far. An episode without substeps (a fault on its first) has zero loads
    /// and no seated steps.
    pub fn summary(&self) -> EpisodeForces {
        let (peak, mean) = self.contact.peak_mean();
        let (peak_seated, mean_seated) = self.seated.peak_mean();
        EpisodeForces {
            peak_contact_force_n: if self.contact.n == 0 { 0.0 } else { peak },
            mean_contact_force_n: if self.contact.n == 0 { 0.0 } else { mean },
            peak_wrist_force_n: self.wrist_force,
            peak_wrist_torque_nm: self.wrist_torque,
            seated_steps: self.seated_steps,
            peak_seated_force_n: peak_seated,
            mean_seated_force_n: mean_seated,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Two steps of three substeps, the second seated: peaks and means by hand.
    #[test]
    fn peaks_and_means_by_hand() {
        let mut t = ForceTracker::new();
        for (c, f, tq) in [
            (0.0, 1470.0, 5.0),
            (100.0, 1500.0, 6.0),
            (50.0, 1480.0, 4.0),
        ] {
            t.substep(c, f, tq);
        }
        assert_eq!(t.end_step(false), 100.0);
        for (c, f, tq) in [
            (2000.0, 3000.0, 50.0),
            (1000.0, 2500.0, 40.0),
            (1200.0, 2600.0, 45.0),
        ] {
            t.substep(c, f, tq);
        }
        assert_eq!(t.end_step(true), 2000.0);
        let s = t.summary();
        assert_eq!(s.peak_contact_force_n, 2000.0);
        assert!((s.mean_contact_force_n - 4350.0 / 6.0).abs() < 1e-9);
        assert_eq!(s.peak_wrist_force_n, 3000.0);
        assert_eq!(s.peak_wrist_torque_nm, 50.0);
        assert_eq!(s.seated_steps, 1);
        assert_eq!(s.peak_seated_force_n, 2000.0);
        assert!((s.mean_seated_force_n - 1400.0).abs() < 1e-9);
    }

    /// Never seated: the seated loads are NaN, the others are not; after a reset all is zero.
    #[test]
    fn never_seated_is_nan_and_reset_forgets() {
        let mut t = ForceTracker::new();
        t.substep(10.0, 1470.0, 1.0);
        t.end_step(false);
        let s = t.summary();
        assert!(s.peak_seated_force_n.is_nan() && s.mean_seated_force_n.is_nan());
        assert_eq!(s.peak_contact_force_n, 10.0);
        t.reset();
        let z = t.summary();
        assert_eq!(z.peak_contact_force_n, 0.0);
        assert_eq!(z.mean_contact_force_n, 0.0);
        assert_eq!(z.seated_steps, 0);
        assert_eq!(EpisodeForces::NAMES, z.named().map(|(n, _)| n));
    }

    proptest! {
        /// The laws of the summary: mean ≤ peak, the seated peak ≤ the episode's peak, and the
        /// episode mean is the substep-weighted mean of the seated and the other steps.
        #[test]
        fn summary_laws(steps in proptest::collection::vec(
            (proptest::collection::vec(0.0..1e4f64, 1..12), any::<bool>()), 1..20)
        ) {
            let mut t = ForceTracker::new();
            let (mut all, mut seated) = (Vec::new(), Vec::new());
            for (subs, is_seated) in &steps {
                for &c in subs {
                    t.substep(c, c + 1470.0, 0.0);
                }
                t.end_step(*is_seated);
                all.extend(subs);
                if *is_seated {
                    seated.extend(subs);
                }
            }
            let s = t.summary();
            let mean = all.iter().sum::<f64>() / all.len() as f64;
            prop_assert!((s.mean_contact_force_n - mean).abs() < 1e-6 * (1.0 + mean));
            prop_assert!(s.mean_contact_force_n <= s.peak_contact_force_n + 1e-9);
            prop_assert_eq!(s.peak_wrist_force_n, s.peak_contact_force_n + 1470.0);
            if seated.is_empty() {
                prop_assert!(s.peak_seated_force_n.is_nan());
            } else {
                prop_assert!(s.peak_seated_force_n <= s.peak_contact_force_n);
                let m = seated.iter().sum::<f64>() / seated.len() as f64;
                prop_assert!((s.mean_seated_force_n - m).abs() < 1e-6 * (1.0 + m));
            }
        }
    }
}
