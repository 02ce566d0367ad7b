//! Inverse kinematics: the [`IkSolver`] trait and the damped-least-squares solver [`DlsSolver`].

use nalgebra::{Cholesky, Isometry3, Matrix6, Matrix6xX, Vector6};

use crate::chain::SerialChain;
use crate::error::{KinematicsError, Result};
use crate::pose::{pose_error, pose_is_finite};

/// Outcome of a successful in-place solve: how many iterations and what residual remains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkStats {
    /// Iterations (Jacobian evaluations followed by a step) performed.
    pub iterations: usize,
    /// Final ‖p_target − p‖ (m).
    pub position_error: f64,
    /// Final rotation angle of R_target·Rᵀ (rad).
    pub rotation_error: f64,
}

/// A solved joint vector with its statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    /// Joint positions, base → tip (rad or m), within the joint limits.
    pub q: Vec<f64>,
    /// Iterations performed.
    pub iterations: usize,
    /// Final position error (m).
    pub position_error: f64,
    /// Final rotation error (rad).
    pub rotation_error: f64,
}

/// An inverse-kinematics solver for a [`SerialChain`].
///
/// One required method, [`solve_in_place`](Self::solve_in_place); [`solve`](Self::solve) is a
/// convenience that allocates the result.
pub trait IkSolver {
    /// Finds joint positions whose tip pose equals `target` (base frame).
    ///
    /// On entry `q` holds the seed; on success it holds the solution (within the joint limits).
    /// On error `q` is left exactly as it was.
    ///
    /// # Errors
    /// Argument errors ([`KinematicsError::DimensionMismatch`], [`KinematicsError::NonFiniteJoint`],
    /// [`KinematicsError::JointOutOfLimits`], [`KinematicsError::NonFiniteTarget`]) or
    /// [`KinematicsError::NotConverged`] with the residual.
    fn solve_in_place(
        &mut self,
        chain: &SerialChain,
        target: &Isometry3<f64>,
        q: &mut [f64],
    ) -> Result<IkStats>;

    /// Solves from `q_seed` and returns a new joint vector.
    ///
    /// # Errors
    /// As [`Self::solve_in_place`].
    fn solve(
        &mut self,
        chain: &SerialChain,
        q_seed: &[f64],
        target: &Isometry3<f64>,
    ) -> Result<IkSolution> {
        let mut q = q_seed.to_vec();
        let s = self.solve_in_place(chain, target, &mut q)?;
        Ok(IkSolution {
            q,
            iterations: s.iterations,
            position_error: s.position_error,
            rotation_error: s.rotation_error,
        })
    }
}

/// Parameters of the damped-least-squares solver. Use `..Default::default()`; as serde
/// (e.g. a TOML table) every field is optional and defaults as documented.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DlsOptions {
    /// Converged when ‖p_target − p‖ ≤ this (m). Default `1e-6`.
    pub position_tolerance: f64,
    /// Converged when the rotation error angle ≤ this (rad). Default `1e-6`.
    pub rotation_tolerance: f64,
    /// Iteration cap of [`IkSolver::solve_in_place`]. Default `100`.
    pub max_iterations: usize,
    /// Largest |Δq_i| per iteration (rad or m); a larger step is scaled down as a whole, keeping
    /// its direction. Default `0.2`.
    pub max_joint_step: f64,
    /// The position error used for one step is clipped to this length (m). Default `0.1`.
    pub max_position_error: f64,
    /// The rotation error used for one step is clipped to this angle (rad). Default `0.2`.
    pub max_rotation_error: f64,
    /// Damping λ far from singularities (m-or-rad scale). Default `1e-5` (practically
    /// Gauss–Newton, so convergence stays quadratic).
    pub damping_min: f64,
    /// Additional damping reached at an exact singularity. Default `0.05`; the step gain is then
    /// at most `1 / (2 λ)` = 10.
    pub damping_max: f64,
    /// Damping grows when the smallest singular value σ_min of J falls below this. Default `0.05`.
    pub singular_threshold: f64,
    /// Error norm ‖e‖ (m and rad mixed) at and above which the singularity damping is applied
    /// in full; below it the added λ² is scaled by `‖e‖ / damping_error_scale`, so damping fades
    /// with the error and convergence to a target near a singularity stays superlinear, while the
    /// step stays bounded (`‖Δq‖ ≤ ‖e‖ / (2λ)`, which tends to 0 with ‖e‖). Default `0.01`.
    pub damping_error_scale: f64,
}

impl Default for DlsOptions {
    fn default() -> Self {
        Self {
            position_tolerance: 1e-6,
            rotation_tolerance: 1e-6,
            max_iterations: 100,
            max_joint_step: 0.2,
            max_position_error: 0.1,
            max_rotation_error: 0.2,
            damping_min: 1e-5,
            damping_max: 0.05,
            singular_threshold: 0.05,
            damping_error_scale: 0.01,
        }
    }
}

impl DlsOptions {
    /// Checks every option's range.
    ///
    /// # Errors
    /// [`KinematicsError::InvalidOption`] naming the first bad option.
    pub fn validate(&self) -> Result<()> {
        let positive: [(&'static str, f64); 8] = [
            ("damping_error_scale", self.damping_error_scale),
            ("position_tolerance", self.position_tolerance),
            ("rotation_tolerance", self.rotation_tolerance),
            ("max_joint_step", self.max_joint_step),
            ("max_position_error", self.max_position_error),
            ("max_rotation_error", self.max_rotation_error),
            ("damping_min", self.damping_min),
            ("singular_threshold", self.singular_threshold),
        ];
        for (option, value) in positive {
            // Infinity is allowed for step and clip limits (no limit); NaN and ≤ 0 are not.
            if value.is_nan() || value <= 0.0 {
                return Err(KinematicsError::InvalidOption {
                    option,
                    value,
                    reason: "must be > 0",
                });
            }
        }
        for (option, value) in [
            ("damping_min", self.damping_min),
            ("singular_threshold", self.singular_threshold),
            ("damping_error_scale", self.damping_error_scale),
        ] {
            if !value.is_finite() {
                return Err(KinematicsError::InvalidOption {
                    option,
                    value,
                    reason: "must be finite",
                });
            }
        }
        if !(self.damping_max.is_finite() && self.damping_max >= 0.0) {
            return Err(KinematicsError::InvalidOption {
                option: "damping_max",
                value: self.damping_max,
                reason: "must be finite and ≥ 0",
            });
        }
        Ok(())
    }
}

/// What one [`DlsSolver::dls_step`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DlsStep {
    /// Position error at the input `q`, before the step (m).
    pub position_error: f64,
    /// Rotation error at the input `q`, before the step (rad).
    pub rotation_error: f64,
    /// Damping λ used (see [`DlsOptions`]).
    pub damping: f64,
    /// Estimated smallest singular value of J at the input `q`.
    pub sigma_min: f64,
    /// Factor (≤ 1) by which the raw step was shrunk to respect `max_joint_step`.
    pub step_scale: f64,
    /// Number of joints whose new value was projected onto a limit.
    pub limited_joints: usize,
}

/// Damped-least-squares IK: `Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`, with `e` the [`pose_error`].
///
/// Damping grows near singularities: with σ_min the smallest singular value of `J` (estimated by
/// inverse iteration on the Cholesky factor of `J Jᵀ`),
/// `λ² = λ_min² + (1 − (σ_min/σ_ε)²)·min(1, ‖e‖/e_λ)·λ_max²` when `σ_min < σ_ε`, else `λ_min²`
/// (`e_λ` = [`DlsOptions::damping_error_scale`]). Each step is
/// clipped in task space (`max_position_error`, `max_rotation_error`) and joint space
/// (`max_joint_step`), then projected onto the joint limits. A step that increases the error is
/// undone and retried at half length.
///
/// The solver owns only scratch buffers (sized on first use; no allocation afterwards for a
/// chain of the same size), so one solver serves one thread.
#[derive(Debug, Clone)]
pub struct DlsSolver {
    /// Parameters.
    pub options: DlsOptions,
    jac: Matrix6xX<f64>,
    work: Vec<f64>,
    prev: Vec<f64>,
    best: Vec<f64>,
}

impl Default for DlsSolver {
    fn default() -> Self {
        Self::new(DlsOptions::default())
    }
}

/// Result of the 6×6 damped solve.
struct Damped {
    y: Vector6<f64>,
    lambda: f64,
    sigma_min: f64,
}

impl DlsSolver {
    /// A solver with the given options (checked at each solve).
    pub fn new(options: DlsOptions) -> Self {
        Self {
            options,
            jac: Matrix6xX::zeros(0),
            work: Vec::new(),
            prev: Vec::new(),
            best: Vec::new(),
        }
    }

    fn ensure_size(&mut self, n: usize) {
        if self.jac.ncols() != n {
            self.jac = Matrix6xX::zeros(n);
            self.work = vec![0.0; n];
            self.prev = vec![0.0; n];
            self.best = vec![0.0; n];
        }
    }

    fn check_target(target: &Isometry3<f64>) -> Result<()> {
        if pose_is_finite(target) {
            Ok(())
        } else {
            Err(KinematicsError::NonFiniteTarget)
        }
    }

    /// Clips the error's position and rotation parts to the per-step limits.
    fn clip_error(&self, mut e: Vector6<f64>) -> Vector6<f64> {
        let o = &self.options;
        let np = e.fixed_rows::<3>(0).norm();
        if np > o.max_position_error {
            e.fixed_rows_mut::<3>(0)
                .scale_mut(o.max_position_error / np);
        }
        let nr = e.fixed_rows::<3>(3).norm();
        if nr > o.max_rotation_error {
            e.fixed_rows_mut::<3>(3)
                .scale_mut(o.max_rotation_error / nr);
        }
        e
    }

    /// Solves `(J Jᵀ + λ² I) y = e` with the singularity-dependent λ for the Jacobian in scratch.
    fn damped_solve(&self, e: &Vector6<f64>) -> Damped {
        let o = &self.options;
        let mut jjt = Matrix6::<f64>::zeros();
        for c in self.jac.column_iter() {
            let c: Vector6<f64> = c.into_owned();
            jjt.ger(1.0, &c, &c, 1.0);
        }
        let lmin2 = o.damping_min * o.damping_min;
        let mut a = jjt;
        for i in 0..6 {
            a[(i, i)] += lmin2;
        }
        // σ_min² of J = smallest eigenvalue of J Jᵀ; inverse iteration from a fixed start
        // vector, the Rayleigh quotient bounds it from above.
        let chol_min = Cholesky::new(a);
        let sigma_min = match &chol_min {
            Some(ch) => {
                let mut x = Vector6::new(1.0, 0.9, 0.8, 0.7, 0.6, 0.5).normalize();
                for _ in 0..4 {
                    ch.solve_mut(&mut x);
                    let n = x.norm();
                    if !(n.is_finite() && n > 0.0) {
                        break;
                    }
                    x /= n;
                }
                let rq = x.dot(&(jjt * x));
                rq.max(0.0).sqrt()
            }
            None => 0.0,
        };
        let mut lambda2 = lmin2;
        if sigma_min < o.singular_threshold {
            let r = sigma_min / o.singular_threshold;
            let fade = (e.norm() / o.damping_error_scale).min(1.0);
            lambda2 += (1.0 - r * r) * fade * o.damping_max * o.damping_max;
        }
        let chol = if lambda2 == lmin2 {
            chol_min // far from singularities: reuse the factor of J Jᵀ + λ_min² I
        } else {
            let mut a = jjt;
            for i in 0..6 {
                a[(i, i)] += lambda2;
            }
            Cholesky::new(a)
        };
        let y = match chol {
            Some(ch) => ch.solve(e),
            // Only possible when λ² underflows against a singular JJᵀ: fall back to a
            // gradient step Δq = Jᵀ e scaled by 1/λ_max², which is always bounded.
            None => e / (o.damping_max * o.damping_max).max(lmin2),
        };
        Damped {
            y,
            lambda: lambda2.sqrt(),
            sigma_min,
        }
    }

    /// One DLS update from `q` (scratch Jacobian already evaluated there) towards the error
    /// `e`: writes `q + Δq` (clipped and projected) into `out`.
    fn step_into(
        &self,
        chain: &SerialChain,
        q: &[f64],
        e: &Vector6<f64>,
        scale: f64,
        out: &mut [f64],
    ) -> DlsStep {
        let ec = self.clip_error(*e);
        let d = self.damped_solve(&ec);
        // Δq = Jᵀ y, scaled so that max |Δq_i| ≤ max_joint_step.
        let mut max_abs: f64 = 0.0;
        for (i, c) in self.jac.column_iter().enumerate() {
            let dq = c.dot(&d.y);
            out[i] = dq;
            max_abs = max_abs.max(dq.abs());
        }
        let mut step_scale = scale;
        if max_abs * scale > self.options.max_joint_step {
            step_scale = self.options.max_joint_step / max_abs;
        }
        let (lo, hi) = (chain.lower_limits(), chain.upper_limits());
        let mut limited = 0;
        for i in 0..out.len() {
            let v = q[i] + step_scale * out[i];
            let p = v.clamp(lo[i], hi[i]);
            if p != v {
                limited += 1;
            }
            out[i] = p;
        }
        DlsStep {
            position_error: e.fixed_rows::<3>(0).norm(),
            rotation_error: e.fixed_rows::<3>(3).norm(),
            damping: d.lambda,
            sigma_min: d.sigma_min,
            step_scale,
            limited_joints: limited,
        }
    }

    /// One damped-least-squares step for per-control-step tracking: from the measured joint
    /// positions `q` towards the commanded tip pose `target` (base frame), writes the next joint
    /// targets into `q_next` (always within the joint limits).
    ///
    /// `q` may lie slightly outside the limits (a drive's overshoot); only finiteness and length
    /// are checked. Neither `q` nor the solver's options change.
    ///
    /// # Errors
    /// [`KinematicsError::DimensionMismatch`], [`KinematicsError::NonFiniteJoint`],
    /// [`KinematicsError::NonFiniteTarget`] or [`KinematicsError::InvalidOption`]; `q_next` is
    /// untouched on error.
    pub fn dls_step(
        &mut self,
        chain: &SerialChain,
        q: &[f64],
        target: &Isometry3<f64>,
        q_next: &mut [f64],
    ) -> Result<DlsStep> {
        self.options.validate()?;
        chain.check_joints(q)?;
        Self::check_target(target)?;
        if q_next.len() != chain.dof() {
            return Err(KinematicsError::DimensionMismatch {
                what: "output joint vector",
                expected: chain.dof(),
                found: q_next.len(),
            });
        }
        self.ensure_size(chain.dof());
        let tip = chain.jacobian_unchecked(q, &mut self.jac);
        let e = pose_error(&tip, target);
        Ok(self.step_into(chain, q, &e, 1.0, q_next))
    }
}

impl IkSolver for DlsSolver {
    fn solve_in_place(
        &mut self,
        chain: &SerialChain,
        target: &Isometry3<f64>,
        q: &mut [f64],
    ) -> Result<IkStats> {
        self.options.validate()?;
        chain.check_limits(q)?;
        Self::check_target(target)?;
        let n = chain.dof();
        self.ensure_size(n);
        let o = self.options;
        // Scratch vectors are moved out so that `self` can be borrowed while they are written.
        let mut work = std::mem::take(&mut self.work);
        let mut prev = std::mem::take(&mut self.prev);
        let mut best = std::mem::take(&mut self.best);
        work.copy_from_slice(q);
        let mut scale = 1.0;
        let mut prev_cost = f64::INFINITY;
        let mut best_err = (f64::INFINITY, f64::INFINITY);
        let mut result = None;
        for iter in 0..=o.max_iterations {
            let tip = chain.jacobian_unchecked(&work, &mut self.jac);
            let e = pose_error(&tip, target);
            let (ep, er) = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm());
            if ep <= o.position_tolerance && er <= o.rotation_tolerance {
                q.copy_from_slice(&work);
                result = Some(Ok(IkStats {
                    iterations: iter,
                    position_error: ep,
                    rotation_error: er,
                }));
                break;
            }
            let cost = ep + er;
            if cost < best_err.0 + best_err.1 {
                best_err = (ep, er);
                best.copy_from_slice(&work);
            }
            if iter == o.max_iterations {
                break;
            }
            if cost > prev_cost && scale > 1e-3 {
                // The last step made things worse: undo it and retry at half length.
                work.copy_from_slice(&prev);
                scale *= 0.5;
                prev_cost = f64::INFINITY;
                continue;
            }
            prev_cost = cost;
            prev.copy_from_slice(&work);
            self.step_into(chain, &prev, &e, scale, &mut work);
            scale = (scale * 2.0).min(1.0);
        }
        self.work = work;
        self.prev = prev;
        self.best = best;
        result.unwrap_or(Err(KinematicsError::NotConverged {
            iterations: o.max_iterations,
            position_error: best_err.0,
            rotation_error: best_err.1,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kr210::{kr210, KR210_HOME};
    use crate::pose::apply_increment;
    use nalgebra::{Matrix6, Vector3};
    use proptest::prelude::*;
    use proptest::test_runner::{Config, RngSeed};

    fn config(cases: u32, seed: u64) -> Config {
        Config {
            cases,
            rng_seed: RngSeed::Fixed(seed),
            ..Config::default()
        }
    }

    /// Joint vectors 0.15 rad inside the KR210 limits.
    fn kr210_q() -> Vec<std::ops::Range<f64>> {
        let c = kr210().unwrap();
        c.lower_limits()
            .iter()
            .zip(c.upper_limits())
            .map(|(&lo, &hi)| lo + 0.15..hi - 0.15)
            .collect()
    }

    fn unit(v: [f64; 3]) -> Option<Vector3<f64>> {
        let v = Vector3::from(v);
        (v.norm() > 0.1).then(|| v.normalize())
    }

    /// A seed whose tool pose is (to first order) 5 cm and 5° away from FK(q):
    /// δq = J(q)⁻¹ [0.05·u; 5°·w]. `None` near singularities or when it leaves the limits.
    fn seed_near(q: &[f64], u: Vector3<f64>, w: Vector3<f64>) -> Option<Vec<f64>> {
        let chain = kr210().unwrap();
        let mut j = Matrix6::zeros();
        chain.jacobian(q, &mut j).unwrap();
        let mut d = Vector6::zeros();
        d.fixed_rows_mut::<3>(0).copy_from(&(u * 0.05));
        d.fixed_rows_mut::<3>(3).copy_from(&(w * 5f64.to_radians()));
        let dq = j.lu().solve(&d)?;
        if dq.amax() > 0.6 {
            return None;
        }
        let seed: Vec<f64> = q.iter().zip(dq.iter()).map(|(a, b)| a + b).collect();
        chain.within_limits(&seed).then_some(seed)
    }

    proptest! {
        #![proptest_config(config(200, 3))]

        /// IK round trip: for reachable targets T = FK(q), DLS from a seed 5 cm / 5° away
        /// converges to 1e-6 m and 1e-6 rad, and the solution lies within the joint limits.
        #[test]
        fn dls_round_trip_from_nearby_seed(
            q in kr210_q(),
            u in prop::array::uniform3(-1.0f64..1.0),
            w in prop::array::uniform3(-1.0f64..1.0),
        ) {
            let (Some(u), Some(w)) = (unit(u), unit(w)) else { return Err(TestCaseError::reject("short direction")) };
            let Some(seed) = seed_near(&q, u, w) else { return Err(TestCaseError::reject("singular")) };
            let chain = kr210().unwrap();
            let target = chain.tip_pose(&q).unwrap();
            let e0 = pose_error(&chain.tip_pose(&seed).unwrap(), &target);
            prop_assert!(e0.fixed_rows::<3>(0).norm() > 0.02, "seed too close: {e0}");
            let sol = DlsSolver::default().solve(&chain, &seed, &target)
                .map_err(|e| TestCaseError::fail(format!("{e} (q = {q:?})")))?;
            prop_assert!(sol.position_error <= 1e-6 && sol.rotation_error <= 1e-6);
            prop_assert!(chain.within_limits(&sol.q), "{:?}", sol.q);
            // Independent check of the reported residual.
            let e = pose_error(&chain.tip_pose(&sol.q).unwrap(), &target);
            prop_assert!(e.fixed_rows::<3>(0).norm() <= 1e-6 && e.fixed_rows::<3>(3).norm() <= 1e-6);
            prop_assert!(sol.iterations < 30, "{} iterations", sol.iterations);
        }

        /// One DLS step is a damped Gauss–Newton step: from a 1 mm / 1 mrad offset the
        /// remaining error is second order (≤ 1 % of the initial error).
        #[test]
        fn dls_step_contracts_quadratically(
            q in kr210_q(),
            d in prop::array::uniform6(-1e-3f64..1e-3),
        ) {
            let chain = kr210().unwrap();
            let mut j = Matrix6::zeros();
            let tip = chain.jacobian(&q, &mut j).unwrap();
            let sv = j.singular_values();
            prop_assume!(sv.min() > 0.1);
            let delta = Vector6::from_column_slice(&d);
            let target = apply_increment(&tip, &delta);
            let mut solver = DlsSolver::default();
            let mut next = [0.0; 6];
            let step = solver.dls_step(&chain, &q, &target, &mut next).unwrap();
            prop_assert!((step.position_error - delta.fixed_rows::<3>(0).norm()).abs() < 1e-12);
            let e1 = pose_error(&chain.tip_pose(&next).unwrap(), &target);
            prop_assert!(e1.norm() <= 1e-2 * delta.norm(), "{} -> {}", delta.norm(), e1.norm());
        }
    }

    /// Near a singularity (wrist straight, q5 = 0, where axes 4 and 6 align) the damped step
    /// stays bounded, ‖Δq‖ ≤ ‖e‖ / (2λ) with λ grown towards λ_max, while the undamped
    /// least-squares step blows up. A target at a singular configuration is still reached.
    #[test]
    fn damped_step_is_bounded_at_wrist_singularity() {
        let chain = kr210().unwrap();
        let unclipped = DlsOptions {
            max_joint_step: f64::INFINITY,
            max_position_error: f64::INFINITY,
            max_rotation_error: f64::INFINITY,
            ..DlsOptions::default()
        };
        let undamped = DlsOptions {
            damping_min: 1e-12,
            damping_max: 0.0,
            ..unclipped
        };
        for q5 in [0.0, 1e-6, 1e-3] {
            let mut q = [0.3, -1.2, 1.0, 0.4, q5, -0.2];
            q[4] = q5;
            let tip = chain.tip_pose(&q).unwrap();
            for k in 0..6 {
                let mut delta = Vector6::zeros();
                delta[k] = unclipped.damping_error_scale; // full damping at this error size
                let target = apply_increment(&tip, &delta);
                let mut next = [0.0; 6];
                let s = DlsSolver::new(unclipped)
                    .dls_step(&chain, &q, &target, &mut next)
                    .unwrap();
                let dq: f64 = next
                    .iter()
                    .zip(&q)
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum::<f64>()
                    .sqrt();
                assert!(s.sigma_min < 0.01, "σ_min {} at q5 = {q5}", s.sigma_min);
                assert!(s.damping > 0.9 * unclipped.damping_max, "λ {}", s.damping);
                assert!(
                    dq <= delta.norm() / (2.0 * s.damping) * (1.0 + 1e-9),
                    "|Δq| {dq}"
                );
                assert!(dq < 0.11, "|Δq| {dq} for a 1 cm / 10 mrad error");
                // Without damping the same error excites the singular direction.
                if q5 == 1e-6 && k >= 3 {
                    let mut raw = [0.0; 6];
                    DlsSolver::new(undamped)
                        .dls_step(&chain, &q, &target, &mut raw)
                        .unwrap();
                    let dq_raw: f64 = raw
                        .iter()
                        .zip(&q)
                        .map(|(a, b)| (a - b) * (a - b))
                        .sum::<f64>()
                        .sqrt();
                    assert!(dq_raw > 100.0 * dq, "undamped {dq_raw} vs damped {dq}");
                }
            }
        }
    }

    /// Targets at (or next to) the wrist singularity are reached: damping fades with the error.
    #[test]
    fn converges_to_targets_at_the_singularity() {
        let chain = kr210().unwrap();
        for q5 in [0.0, 0.01, 0.03] {
            let q_true = [0.4, -1.4, 1.3, 0.5, q5, -0.3];
            let target = chain.tip_pose(&q_true).unwrap();
            let seed = [0.45, -1.35, 1.25, 0.45, q5 + 0.05, -0.25];
            let sol = DlsSolver::default().solve(&chain, &seed, &target).unwrap();
            assert!(sol.position_error <= 1e-6 && sol.rotation_error <= 1e-6);
            assert!(
                sol.iterations < 50,
                "q5 = {q5}: {} iterations",
                sol.iterations
            );
        }
    }

    /// Failure leaves the caller's joints untouched and reports the residual.
    #[test]
    fn unreachable_target_is_not_converged_and_leaves_q() {
        let chain = kr210().unwrap();
        let target = Isometry3::translation(10.0, 0.0, 1.0); // beyond the 2.7 m reach
        let mut q = KR210_HOME;
        let before = q;
        let err = DlsSolver::default()
            .solve_in_place(&chain, &target, &mut q)
            .unwrap_err();
        assert_eq!(q, before);
        match err {
            KinematicsError::NotConverged {
                iterations,
                position_error,
                ..
            } => {
                assert_eq!(iterations, 100);
                assert!(
                    position_error > 7.0 && position_error < 9.0,
                    "{position_error}"
                );
            }
            e => panic!("unexpected {e:?}"),
        }
    }

    /// Bad arguments are typed errors, and nothing is written.
    #[test]
    fn bad_arguments_are_typed_errors() {
        let chain = kr210().unwrap();
        let target = chain.tip_pose(&KR210_HOME).unwrap();
        let mut solver = DlsSolver::default();
        let mut q = KR210_HOME;
        q[1] = 0.0; // above joint_2's −5° limit
        let before = q;
        assert!(matches!(
            solver.solve_in_place(&chain, &target, &mut q),
            Err(KinematicsError::JointOutOfLimits { ref joint, .. }) if joint == "joint_2"
        ));
        assert_eq!(q, before);
        let mut bad = target;
        bad.translation.vector.x = f64::NAN;
        let mut q = KR210_HOME;
        assert_eq!(
            solver.solve_in_place(&chain, &bad, &mut q),
            Err(KinematicsError::NonFiniteTarget)
        );
        let mut out = [7.0; 6];
        assert_eq!(
            solver.dls_step(&chain, &KR210_HOME, &bad, &mut out),
            Err(KinematicsError::NonFiniteTarget)
        );
        assert_eq!(out, [7.0; 6]);
        let mut short = [0.0; 5];
        assert!(matches!(
            solver.dls_step(&chain, &KR210_HOME, &target, &mut short),
            Err(KinematicsError::DimensionMismatch {
                expected: 6,
                found: 5,
                ..
            })
        ));
        let mut s = DlsSolver::new(DlsOptions {
            position_tolerance: -1.0,
            ..DlsOptions::default()
        });
        assert!(matches!(
            s.solve_in_place(&chain, &target, &mut q),
            Err(KinematicsError::InvalidOption {
                option: "position_tolerance",
                ..
            })
        ));
        let mut s = DlsSolver::new(DlsOptions {
            damping_max: f64::NAN,
            ..DlsOptions::default()
        });
        assert!(matches!(
            s.solve_in_place(&chain, &target, &mut q),
            Err(KinematicsError::InvalidOption {
                option: "damping_max",
                ..
            })
        ));
    }

    /// Joint-limit handling: a target only reachable beyond a limit ends at the limit, never past.
    #[test]
    fn steps_are_projected_onto_limits() {
        let chain = kr210().unwrap();
        let upper2 = chain.upper_limits()[1];
        let mut q_out = KR210_HOME;
        q_out[1] = upper2 + 0.3; // beyond joint_2's limit
        let target = chain.tip_pose(&q_out).unwrap();
        let mut q = KR210_HOME;
        q[1] = upper2 - 0.01;
        let mut solver = DlsSolver::default();
        for _ in 0..20 {
            let mut next = [0.0; 6];
            solver.dls_step(&chain, &q, &target, &mut next).unwrap();
            assert!(chain.within_limits(&next), "{next:?}");
            q = next;
        }
        let r = solver.solve(&chain, &KR210_HOME, &target);
        if let Ok(sol) = r {
            assert!(chain.within_limits(&sol.q));
        }
    }

    /// Same inputs, same outputs: a reused solver gives bit-identical results to a fresh one.
    #[test]
    fn solves_are_deterministic() {
        let chain = kr210().unwrap();
        let target = chain.tip_pose(&[0.2, -1.3, 1.2, 0.3, 0.5, -0.4]).unwrap();
        let seed = [0.25, -1.25, 1.15, 0.35, 0.45, -0.35];
        let mut reused = DlsSolver::default();
        let _ = reused.solve(&chain, &KR210_HOME, &chain.tip_pose(&KR210_HOME).unwrap());
        let a = reused.solve(&chain, &seed, &target).unwrap();
        let b = DlsSolver::default().solve(&chain, &seed, &target).unwrap();
        assert_eq!(a, b);
    }
}
