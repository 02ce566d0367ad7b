//! `DockingEnv`: the 10 Hz docking MDP over the 120 Hz rapier scene.

use nalgebra::{Isometry3, Unit, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use resdock_env::{BoxSpace, Env, EnvError, Info, Step};
use resdock_kinematics::{kr210_model, DlsSolver, SerialChain};
use resdock_physics::{DockingScene, PhysicsError, ResetSpec, SceneState};

use crate::action::{apply_increment, bound_drift, ACTION_DIM};
use crate::config::{DockingConfig, RewardKind};
use crate::failure::{EpisodeTracker, FailureClass, FailureSample, FailureThresholds, PinTips};
use crate::force::{EpisodeForces, ForceTracker};
use crate::observation::{write_observation, ObservedState, OBS_DIM};
use crate::randomization::{InitialState, InitialStateSampler, UniformPreDocking};
use crate::reward::{ActionHoldReward, DenseReward, Reward, SuccessPredicate};
use crate::{Result, TaskError};

/// The task-specific metrics of a [`DockingEnv`] step (in `Info::metrics`).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DockingMetrics {
    /// Consecutive steps (including this one) on which the success predicate held.
    pub hold_count: u32,
    /// ‖p_ee − p_goal‖ after the step (m).
    pub position_error_m: f64,
    /// ∠(R_ee, R_goal) after the step (rad).
    pub angle_error_rad: f64,
    /// Remaining insertion distance of the segment (m; 0 when seated).
    pub seat_gap_m: f64,
    /// Lateral distance of the segment from the seat axis (m).
    pub lateral_error_m: f64,
    /// Norm of the net contact force on the segment at the last substep (N).
    pub contact_force_n: f64,
    /// Largest norm of the net contact force over the step's substeps (N).
    #[serde(default)]
    pub peak_contact_force_n: f64,
    /// Norm of the wrist force at the last substep (N; the segment's weight included).
    #[serde(default)]
    pub wrist_force_n: f64,
    /// Norm of the wrist torque about the flange at the last substep (N·m).
    #[serde(default)]
    pub wrist_torque_nm: f64,
    /// Deepest penetration during the step (m).
    pub max_penetration_m: f64,
    /// Action elements clipped into [-1, 1] on this step.
    pub clipped_actions: u32,
    /// Action elements clipped since the reset.
    pub clipped_actions_total: u32,
    /// Whether the commanded pose had to be pulled back onto the drift bound on this step.
    pub command_drift_limited: bool,
    /// Whether the step ended in a physics fault (the episode is then truncated).
    pub fault: bool,
    /// How the episode failed ([`FailureClass`]): set on the last step of a failed episode
    /// (truncated by the time limit or a fault), `None` on every other step and on success.
    #[serde(default)]
    pub failure: Option<FailureClass>,
    /// The episode's contact and wrist loads ([`EpisodeForces`]): set on its last step (success,
    /// time limit or fault), `None` on every other step.
    #[serde(default)]
    pub forces: Option<EpisodeForces>,
}

impl resdock_env::EpisodeLabel for DockingMetrics {
    /// The [`FailureClass::name`] of a failed episode's last step.
    fn episode_label(&self) -> Option<&'static str> {
        self.failure.map(FailureClass::name)
    }

    /// The [`EpisodeForces`] of the episode's last step, by their [`EpisodeForces::NAMES`].
    fn episode_measures(&self) -> Vec<(&'static str, f64)> {
        self.forces.map(|f| f.named().to_vec()).unwrap_or_default()
    }
}

/// The docking MDP (paper §2.1, §3.1): the 20-D observation of
/// [`observation`](crate::observation), the 6-D normalised pose-increment action of
/// [`action`](crate::action), DLS tracking to joint targets, 12 physics substeps per step,
/// the action-hold reward (terminates on success) and a time limit / physics fault (truncates).
///
/// The commanded tool pose **accumulates** the increments (it is not re-anchored to the
/// measured pose each step: re-anchoring would throw away the arm's tracking lag and leave a
/// steady-state sag), and is bounded to within `max_command_drift_*` of the measured pose so a
/// blocked arm cannot wind up. The joint targets are the previous targets moved by
/// `ik_iterations` damped-least-squares steps toward the commanded pose.
///
/// An [`EpisodeTracker`] follows every episode (the pin tips, the tool's position error, the
/// contact force, the hold count) and classifies a failed one on its last step
/// ([`DockingMetrics::failure`]).
pub struct DockingEnv {
    cfg: DockingConfig,
    scene: DockingScene,
    chain: SerialChain,
    solver: DlsSolver,
    reward: Box<dyn Reward>,
    sampler: Box<dyn InitialStateSampler>,
    obs_space: BoxSpace,
    act_space: BoxSpace,
    rng: ChaCha8Rng,
    /// Joint configuration of the nominal goal pose (IK seed for resets).
    q_goal: [f64; 6],
    nominal_goal: Isometry3<f64>,
    q_target: [f64; 6],
    command: Isometry3<f64>,
    episode_step: u32,
    clipped_total: u32,
    needs_reset: bool,
    last_state: SceneState,
    initial: InitialState,
    tracker: EpisodeTracker,
    forces: ForceTracker,
    wrench_sensor: crate::wrench_sensor::WrenchSensor,
    admittance: crate::admittance::Admittance,
}

impl std::fmt::Debug for DockingEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DockingEnv")
            .field("episode_step", &self.episode_step)
            .finish_non_exhaustive()
    }
}

impl DockingEnv {
    /// Builds the env for a configuration (the KR210 from the kinematics layer).
    pub fn new(cfg: DockingConfig) -> Result<Self> {
        cfg.validate()?;
        let model = kr210_model()?;
        let scene = DockingScene::new(&model, cfg.scene.clone())?;
        let chain = scene.chain().clone();
        let predicate = SuccessPredicate {
            position_tolerance: cfg.reward.position_tolerance_m,
            orientation_tolerance: cfg.orientation_tolerance_rad(),
        };
        let hold = ActionHoldReward::new(predicate, cfg.reward.hold_steps);
        let reward: Box<dyn Reward> = match cfg.reward.kind {
            RewardKind::ActionHold => Box::new(hold),
            RewardKind::Dense => Box::new(DenseReward::new(hold)),
        };
        let sampler = Box::new(UniformPreDocking::new(
            cfg.randomization.clone(),
            Self::insertion_axis(),
        ));
        let nominal_goal = scene.goal_ee_pose_for(&resdock_physics::nominal_base_pose(&cfg.scene));
        let mut solver = DlsSolver::default();
        let q_goal = crate::ik::solve_pose(
            &mut solver,
            &chain,
            &resdock_kinematics::KR210_HOME,
            &nominal_goal,
        )?;
        let obs_space = BoxSpace::uniform(
            crate::observation::observation_dim(&cfg.observation),
            f32::NEG_INFINITY,
            f32::INFINITY,
        )?;
        let wrench_sensor =
            crate::wrench_sensor::WrenchSensor::new(cfg.observation.wrench_sensor.clone());
        let admittance = crate::admittance::Admittance::new(cfg.control.admittance.clone());
        let act_space = BoxSpace::uniform(ACTION_DIM, -1.0, 1.0)?;
        let last_state = scene.state();
        let tracker = EpisodeTracker::new(FailureThresholds::for_task(&cfg));
        let mut env = Self {
            cfg,
            scene,
            chain,
            solver,
            reward,
            sampler,
            obs_space,
            act_space,
            rng: ChaCha8Rng::seed_from_u64(0),
            q_goal,
            nominal_goal,
            q_target: [0.0; 6],
            command: Isometry3::identity(),
            episode_step: 0,
            clipped_total: 0,
            needs_reset: true,
            last_state,
            initial: InitialState {
                start_in_goal: Isometry3::identity(),
                base_offset: Isometry3::identity(),
            },
            tracker,
            forces: ForceTracker::new(),
            wrench_sensor,
            admittance,
        };
        env.q_target = env.q_goal;
        Ok(env)
    }

    /// The insertion direction in the goal (seated tool) frame: the tool's +z axis (the scene's
    /// base frame has z into the base and the seated tool frame is only translated from it).
    pub fn insertion_axis() -> Unit<Vector3<f64>> {
        Vector3::z_axis()
    }

    /// Replaces the reward (for ablations).
    pub fn set_reward(&mut self, reward: Box<dyn Reward>) {
        self.reward = reward;
    }

    /// Replaces the initial-state sampler (for ablations and scripted tests).
    pub fn set_sampler(&mut self, sampler: Box<dyn InitialStateSampler>) {
        self.sampler = sampler;
    }

    /// The resolved configuration.
    pub fn config(&self) -> &DockingConfig {
        &self.cfg
    }

    /// The scene state after the last step (for diagnostics and traces).
    pub fn scene_state(&self) -> &SceneState {
        &self.last_state
    }

    /// World poses of the arm's rigid bodies after the last step, as rapier holds them
    /// (`base_link`, `link_1` … `link_6`; [`DockingScene::link_poses`]).
    pub fn link_poses(&self) -> [Isometry3<f64>; 7] {
        self.scene.link_poses()
    }

    /// The initial configuration the current episode started from.
    pub fn initial_state(&self) -> &InitialState {
        &self.initial
    }

    /// The nominal goal tool pose (base without offset).
    pub fn nominal_goal(&self) -> &Isometry3<f64> {
        &self.nominal_goal
    }

    fn observe(&mut self) -> Vec<f32> {
        let s = &self.last_state;
        let o = ObservedState {
            ee_pose: s.ee_pose,
            ee_linvel: s.ee_linvel,
            ee_angvel: s.ee_angvel,
            goal_pose: s.goal_ee_pose,
        };
        let mut out = [0.0f32; OBS_DIM];
        write_observation(&o, &self.cfg.observation, &mut self.rng, &mut out);
        let mut obs = out.to_vec();
        if self.cfg.observation.wrench {
            let w = s.wrist_wrench_tool().to_array();
            obs.extend_from_slice(&self.wrench_sensor.read(&w, &mut self.rng));
        }
        obs
    }

    fn metrics(
        &self,
        out: &crate::reward::RewardOutcome,
        clipped: u32,
        limited: bool,
        fault: bool,
        pen: f64,
    ) -> DockingMetrics {
        let s = &self.last_state;
        let w = &s.wrist_wrench;
        DockingMetrics {
            hold_count: out.hold_count,
            position_error_m: out.error.position,
            angle_error_rad: out.error.angle,
            seat_gap_m: s.seat_gap(),
            lateral_error_m: s.lateral_error(),
            contact_force_n: s.contact_force.norm(),
            peak_contact_force_n: 0.0,
            wrist_force_n: w.force.norm(),
            wrist_torque_nm: w.torque.norm(),
            max_penetration_m: pen,
            clipped_actions: clipped,
            clipped_actions_total: self.clipped_total,
            command_drift_limited: limited,
            fault,
            failure: None,
            forces: None,
        }
    }

    /// Starts an episode from an explicit initial configuration (the sampler is bypassed).
    pub fn reset_to(&mut self, initial: InitialState) -> Result<Vec<f32>> {
        let start = self.nominal_goal * initial.start_in_goal;
        let q = crate::ik::solve_pose(&mut self.solver, &self.chain, &self.q_goal, &start)?;
        self.scene.reset(&ResetSpec {
            q,
            base_offset: initial.base_offset,
        })?;
        self.initial = initial;
        self.q_target = q;
        self.last_state = self.scene.state();
        self.command = self.last_state.ee_pose;
        self.episode_step = 0;
        self.clipped_total = 0;
        self.reward.reset();
        self.tracker.reset();
        self.forces.reset();
        self.wrench_sensor.reset();
        self.admittance.reset();
        self.needs_reset = false;
        Ok(self.observe())
    }

    fn reset_impl(&mut self, seed: Option<u64>) -> Result<Vec<f32>> {
        if let Some(s) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(s);
        }
        const ATTEMPTS: u32 = 16;
        let mut last = String::new();
        for _ in 0..ATTEMPTS {
            let initial = self.sampler.sample(&mut self.rng);
            match self.reset_to(initial) {
                Ok(obs) => return Ok(obs),
                Err(
                    e @ (TaskError::Kinematics(_)
                    | TaskError::Physics(PhysicsError::OutOfLimits { .. })),
                ) => {
                    last = e.to_string();
                }
                Err(e) => return Err(e),
            }
        }
        Err(TaskError::UnreachableStart {
            attempts: ATTEMPTS,
            reason: last,
        })
    }

    fn step_impl(&mut self, action: &[f32]) -> Result<Step<DockingMetrics>> {
        if self.needs_reset {
            return Err(EnvError::NeedsReset {
                reason: "the episode ended or the env was never reset",
            }
            .into());
        }
        self.act_space.check("action", action)?;
        let mut a = [0.0f32; ACTION_DIM];
        a.copy_from_slice(action);
        let clipped = self.act_space.clip(&mut a) as u32;
        self.clipped_total += clipped;

        let c = &self.cfg.control;
        let cmd = apply_increment(&self.command, &a, c);
        let (cmd, limited) = bound_drift(
            &cmd,
            &self.last_state.ee_pose,
            c.max_command_drift_m,
            c.max_command_drift_rad,
        );
        self.command = cmd;
        let target = match c.compliance {
            crate::admittance::Compliance::None => self.command,
            crate::admittance::Compliance::Admittance => {
                let w = crate::admittance::external_wrench_tool(&self.last_state, &self.cfg.scene);
                self.admittance.update(&w, self.cfg.control_period_s());
                self.admittance
                    .target(&self.command, &self.last_state.ee_pose)
            }
        };
        crate::ik::track_pose(
            &mut self.solver,
            &self.chain,
            &mut self.q_target,
            &target,
            c.ik_iterations,
        )?;
        self.scene.set_joint_targets(&self.q_target)?;

        let mut fault = false;
        let mut pen = 0.0f64;
        for _ in 0..c.substeps {
            match self.scene.step() {
                Ok(()) => {
                    let w = self.scene.wrist_wrench();
                    self.forces.substep(
                        self.scene.contact_force().norm(),
                        w.force.norm(),
                        w.torque.norm(),
                    );
                }
                Err(PhysicsError::Fault { .. }) => {
                    fault = true;
                    break;
                }
                Err(e) => return Err(e.into()),
            }
            pen = pen.max(self.scene.max_penetration());
        }
        self.last_state = self.scene.state();
        self.episode_step += 1;
        let out = if fault {
            crate::reward::RewardOutcome::default()
        } else {
            self.reward
                .step(&self.last_state.ee_pose, &self.last_state.goal_ee_pose)
        };
        let seated = !fault && out.error.position < self.cfg.reward.position_tolerance_m;
        let step_peak = self.forces.end_step(seated);
        let safety = &self.cfg.safety;
        let over_force = safety.enforce && step_peak > safety.force_limit_n;
        let terminated = out.success && !over_force;
        let truncated = !terminated
            && (fault || over_force || self.episode_step >= self.cfg.episode.time_limit);
        self.needs_reset = terminated || truncated;
        let mut metrics = self.metrics(&out, clipped, limited, fault, pen);
        metrics.peak_contact_force_n = step_peak;
        self.tracker.observe(&FailureSample {
            pins: PinTips::of(&self.last_state.segment_in_base(), &self.cfg.scene),
            position_error_m: metrics.position_error_m,
            contact_force_n: metrics.contact_force_n,
            hold_count: metrics.hold_count,
            fault,
            over_force,
        });
        if self.needs_reset {
            metrics.failure = self.tracker.classify(terminated);
            metrics.forces = Some(self.forces.summary());
        }
        let obs = self.observe();
        Ok(Step {
            obs,
            reward: if over_force { 0.0 } else { out.reward },
            terminated,
            truncated,
            info: Info {
                success: terminated,
                episode_step: self.episode_step,
                metrics,
            },
        })
    }
}

impl Env for DockingEnv {
    type Metrics = DockingMetrics;

    fn observation_space(&self) -> &BoxSpace {
        &self.obs_space
    }

    fn action_space(&self) -> &BoxSpace {
        &self.act_space
    }

    fn reset(
        &mut self,
        seed: Option<u64>,
    ) -> resdock_env::Result<(Vec<f32>, Info<DockingMetrics>)> {
        let obs = self.reset_impl(seed).map_err(EnvError::backend)?;
        Ok((
            obs,
            Info {
                success: false,
                episode_step: 0,
                metrics: DockingMetrics::default(),
            },
        ))
    }

    fn step(&mut self, action: &[f32]) -> resdock_env::Result<Step<DockingMetrics>> {
        self.step_impl(action).map_err(|e| match e {
            TaskError::Env(e) => e,
            other => EnvError::backend(other),
        })
    }
}
