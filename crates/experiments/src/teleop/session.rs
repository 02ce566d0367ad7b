//! One teleoperation sitting, one control step at a time: the device's state in, the docking
//! env stepped, the events out (what the live view shows and the log prints). Pure given the
//! device states: no clock, no I/O but the demonstrations file.

use std::path::PathBuf;

use resdock_env::{derive_seed, Env};
use resdock_task::teleop::hid::{AxisMap, DeviceState};
use resdock_task::teleop::SpaceMouse;
use resdock_task::{append_demo, DemoEpisode, DockingConfig, DockingEnv};
use serde::Serialize;

use super::corrections::{append_corrections, CorrectionSegment};
use crate::error::Result;
use crate::replay::{reset_frame, step_frame, tolerances, ReplayEpisode, ReplayFrame};

/// Button 0 (left) starts an attempt, or restarts one, at the next seeded start pose.
pub const START_BUTTON: usize = 0;
/// Button 1 (right) discards the attempt under way; with a policy driving, it is the
/// hold-to-correct button instead (a restart discards).
pub const DISCARD_BUTTON: usize = 1;

/// What happened on a control step.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum TeleopEvent {
    /// An attempt began: the episode so far (its reset frame) and the observation.
    Start {
        /// Attempt number in this run (0, 1, …).
        attempt: u64,
        /// The episode, its frames so far.
        episode: ReplayEpisode,
        /// The observation the person acts on.
        obs: Vec<f32>,
    },
    /// A control step of the attempt.
    Frame {
        /// Attempt number.
        attempt: u64,
        /// The state after the step.
        frame: Box<ReplayFrame>,
        /// The next observation.
        obs: Vec<f32>,
    },
    /// The attempt succeeded and was appended to the demonstrations file.
    Kept {
        /// Attempt number.
        attempt: u64,
        /// Its reset seed.
        seed: u64,
        /// Its control steps.
        steps: usize,
        /// Demonstrations in the file now.
        demos_in_file: usize,
    },
    /// The attempt ended without success (time limit, physics fault): not recorded.
    Failed {
        /// Attempt number.
        attempt: u64,
        /// Its reset seed.
        seed: u64,
        /// Its control steps.
        steps: usize,
        /// The failure class, if the task named one.
        failure: Option<String>,
    },
    /// An attempt a policy drove ended (docked or not); the person's corrections, if any, were
    /// appended to the corrections file.
    Assisted {
        /// Attempt number.
        attempt: u64,
        /// Its reset seed.
        seed: u64,
        /// Its control steps.
        steps: usize,
        /// Whether it docked.
        success: bool,
        /// Steps the person corrected.
        corrected_steps: usize,
        /// Correction segments in the file now (0: none written).
        segments_in_file: usize,
    },
    /// The person discarded the attempt (the discard button, or a restart): not recorded.
    Discarded {
        /// Attempt number.
        attempt: u64,
        /// Its reset seed.
        seed: u64,
        /// Its control steps.
        steps: usize,
    },
}

impl TeleopEvent {
    /// One line for the log (no frames: the live view shows those).
    pub fn log_line(&self) -> Option<String> {
        match self {
            TeleopEvent::Start { attempt, episode, .. } => Some(format!(
                "attempt {attempt}: start pose of seed {}",
                episode.seed
            )),
            TeleopEvent::Frame { .. } => None,
            TeleopEvent::Kept {
                attempt,
                seed,
                steps,
                demos_in_file,
            } => Some(format!(
                "attempt {attempt} (seed {seed}): docked in {steps} steps, kept ({demos_in_file} demonstrations in the file)"
            )),
            TeleopEvent::Failed {
                attempt,
                seed,
                steps,
                failure,
            } => Some(format!(
                "attempt {attempt} (seed {seed}): ended after {steps} steps without docking{}; not recorded",
                failure.as_ref().map(|f| format!(" ({f})")).unwrap_or_default()
            )),
            TeleopEvent::Assisted {
                attempt,
                seed,
                steps,
                success,
                corrected_steps,
                segments_in_file,
            } => Some(format!(
                "attempt {attempt} (seed {seed}): the policy {} in {steps} steps, {corrected_steps} of them corrected ({segments_in_file} correction segments in the file)",
                if *success { "docked" } else { "did not dock" }
            )),
            TeleopEvent::Discarded {
                attempt,
                seed,
                steps,
            } => Some(format!(
                "attempt {attempt} (seed {seed}): discarded after {steps} steps"
            )),
        }
    }
}

struct Attempt {
    index: u64,
    seed: u64,
    obs: Vec<f32>,
    episode: DemoEpisode,
    /// Corrected segments (with a policy driving); the last one may still be open.
    segments: Vec<CorrectionSegment>,
    correcting: bool,
}

/// A policy that drives while the person may correct it (`--policy`).
pub struct Assist<'a> {
    /// Its name (`dp`, `resi`, …).
    pub name: String,
    /// The policy, as Table 1 evaluates it, for one env.
    pub policy: Box<dyn resdock_residual::EvalPolicy + 'a>,
    /// Where the corrections go (`demos/corrections.safetensors`).
    pub corrections: PathBuf,
}

/// The sitting's settings.
#[derive(Debug, Clone)]
pub struct SessionSetup {
    /// The run's task.
    pub task: DockingConfig,
    /// The demonstrations file appended to.
    pub demos: PathBuf,
    /// The label of this person's demonstrations (`real:<operator id>`).
    pub label: String,
    /// The seed stream of the start poses: attempt `k` resets from `derive_seed(seed, k)`.
    pub seed: u64,
    /// The first attempt's number (a later sitting goes on where the last one stopped).
    pub first_attempt: u64,
    /// The device's driver map (the operator model's).
    pub driver: SpaceMouse,
    /// The device's axes to the action's.
    pub axis_map: AxisMap,
    /// What the demonstrations file records as its operator.
    pub describe: String,
}

/// A teleoperation sitting (see the module docs).
pub struct TeleopSession<'a> {
    setup: SessionSetup,
    assist: Option<Assist<'a>>,
    env: DockingEnv,
    next_attempt: u64,
    presses: [u64; 2],
    attempt: Option<Attempt>,
    /// Attempts of this label since the last kept one (the file's attempt count).
    attempts_since_kept: usize,
    kept: usize,
    stats: Option<resdock_task::teleop::DemoStatsReport>,
}

impl<'a> TeleopSession<'a> {
    /// A sitting with no attempt under way; `device` is the device's state now (presses made
    /// before the sitting do not count).
    pub fn new(setup: SessionSetup, device: &DeviceState) -> Result<Self> {
        setup
            .axis_map
            .validate()
            .map_err(resdock_task::TaskError::from)?;
        Ok(Self {
            assist: None,
            env: DockingEnv::new(setup.task.clone())?,
            next_attempt: setup.first_attempt,
            presses: device.presses,
            attempt: None,
            attempts_since_kept: 0,
            kept: 0,
            stats: None,
            setup,
        })
    }

    /// A policy drives each attempt; the discard button becomes hold-to-correct.
    pub fn with_assist(mut self, assist: Assist<'a>) -> Self {
        self.assist = Some(assist);
        self
    }

    /// The next attempt's number.
    pub fn next_attempt(&self) -> u64 {
        self.next_attempt
    }

    /// Demonstrations kept in this sitting.
    pub fn kept(&self) -> usize {
        self.kept
    }

    /// The demonstrations file's statistics after the last kept attempt (per label: this
    /// person's `real:<id>` beside the modelled operators' tiers).
    pub fn stats(&self) -> Option<&resdock_task::teleop::DemoStatsReport> {
        self.stats.as_ref()
    }

    /// Whether an attempt is under way.
    pub fn in_attempt(&self) -> bool {
        self.attempt.is_some()
    }

    /// The reset seed of attempt `k`.
    pub fn attempt_seed(&self, k: u64) -> u64 {
        derive_seed(self.setup.seed, k)
    }

    fn discard(&mut self, out: &mut Vec<TeleopEvent>) -> Result<()> {
        if let Some(a) = self.attempt.take() {
            let steps = a.episode.length;
            let (attempt, seed) = (a.index, a.seed);
            self.save_corrections(a, false)?;
            out.push(TeleopEvent::Discarded {
                attempt,
                seed,
                steps,
            });
        }
        Ok(())
    }

    /// Appends an ended attempt's corrections; returns (corrected steps, segments in file).
    fn save_corrections(&mut self, a: Attempt, success: bool) -> Result<(usize, usize)> {
        let Some(assist) = &self.assist else {
            return Ok((0, 0));
        };
        let mut segs = a.segments;
        for s in &mut segs {
            s.attempt_success = success;
        }
        let steps = segs.iter().map(|s| s.human.len()).sum();
        if segs.is_empty() {
            return Ok((0, 0));
        }
        let n = append_corrections(&assist.corrections, &self.setup.task, &segs)?;
        Ok((steps, n))
    }

    /// Ends the sitting: an attempt under way is discarded (its corrections, if a policy drove,
    /// are kept).
    pub fn end(&mut self) -> Result<Vec<TeleopEvent>> {
        let mut out = Vec::new();
        self.discard(&mut out)?;
        Ok(out)
    }

    /// Starts attempt `next_attempt` (what the start button does).
    pub fn start(&mut self) -> Result<TeleopEvent> {
        let index = self.next_attempt;
        let seed = self.attempt_seed(index);
        self.next_attempt += 1;
        self.attempts_since_kept += 1;
        let (obs, _) = self.env.reset(Some(seed))?;
        if let Some(a) = &mut self.assist {
            a.policy.reset(&obs)?;
        }
        let episode = ReplayEpisode {
            label: format!("{} · attempt {index} · seed {seed}", self.setup.label),
            policy: self
                .assist
                .as_ref()
                .map_or("teleop".into(), |a| format!("{} + teleop", a.name)),
            seed,
            success: false,
            failure: None,
            failure_phase: None,
            tolerances: tolerances(&self.setup.task),
            frames: vec![reset_frame(&self.env)],
        };
        self.attempt = Some(Attempt {
            index,
            seed,
            obs: obs.clone(),
            episode: DemoEpisode {
                obs: Vec::new(),
                actions: Vec::new(),
                success: false,
                length: 0,
                label: "real",
            },
            segments: Vec::new(),
            correcting: false,
        });
        Ok(TeleopEvent::Start {
            attempt: index,
            episode,
            obs,
        })
    }

    /// One control step: the buttons pressed since the last step (start, or discard), then,
    /// with an attempt under way, the device's command applied to the env. A successful
    /// attempt is appended to the demonstrations file before this returns.
    pub fn tick(&mut self, device: &DeviceState) -> Result<Vec<TeleopEvent>> {
        let mut out = Vec::new();
        let pressed = |k: usize| device.presses[k] > self.presses[k];
        let (start, discard) = (pressed(START_BUTTON), pressed(DISCARD_BUTTON));
        self.presses = device.presses;
        let assisted = self.assist.is_some();
        if (discard && !assisted) || start {
            self.discard(&mut out)?;
        }
        if start {
            out.push(self.start()?);
            return Ok(out);
        }
        let Some(a) = self.attempt.as_mut() else {
            return Ok(out);
        };
        let human = self
            .setup
            .driver
            .to_action(&self.setup.axis_map.map(&device.axes));
        let mut action = human;
        let mut residual = [0.0f32; 6];
        if let Some(assist) = &mut self.assist {
            let mut p = [0.0f32; 6];
            assist.policy.act(&a.obs, &[true], &mut p)?;
            let held = device.buttons & (1 << DISCARD_BUTTON) != 0;
            if held {
                if !a.correcting {
                    a.segments.push(CorrectionSegment {
                        attempt: a.index,
                        seed: a.seed,
                        first_step: a.episode.length,
                        policy: assist.name.clone(),
                        attempt_success: false,
                        human: Vec::new(),
                        obs: Vec::new(),
                        actions: Vec::new(),
                    });
                }
                action = std::array::from_fn(|k| (p[k] + human[k]).clamp(-1.0, 1.0));
                residual = std::array::from_fn(|k| action[k] - p[k]);
                let seg = a.segments.last_mut().expect("a segment is open");
                seg.human.push(human);
                seg.obs
                    .extend_from_slice(&a.obs[..resdock_task::observation::OBS_DIM]);
                seg.actions.extend_from_slice(&action);
            } else {
                action = p;
            }
            a.correcting = held;
        }
        let st = self.env.step(&action)?;
        if let Some(assist) = &mut self.assist {
            assist
                .policy
                .observe(&st.obs, &[true], &[st.terminated || st.truncated])?;
        }
        a.episode.obs.extend_from_slice(&a.obs);
        a.episode.actions.extend_from_slice(&action);
        a.episode.length += 1;
        a.obs = st.obs.clone();
        let frame = step_frame(&self.env, a.episode.length, &st, action, residual);
        out.push(TeleopEvent::Frame {
            attempt: a.index,
            frame: Box::new(frame),
            obs: st.obs.clone(),
        });
        if st.terminated || st.truncated {
            let a = self.attempt.take().expect("an attempt under way");
            if self.assist.is_some() {
                let (attempt, seed, steps) = (a.index, a.seed, a.episode.length);
                let (corrected_steps, segments_in_file) =
                    self.save_corrections(a, st.terminated)?;
                out.push(TeleopEvent::Assisted {
                    attempt,
                    seed,
                    steps,
                    success: st.terminated,
                    corrected_steps,
                    segments_in_file,
                });
            } else if st.terminated {
                let mut ep = a.episode;
                ep.success = true;
                let rep = append_demo(
                    &self.setup.demos,
                    &self.setup.task,
                    &ep,
                    a.seed,
                    &self.setup.label,
                    self.attempts_since_kept,
                    &self.setup.describe,
                )?;
                self.attempts_since_kept = 0;
                self.kept += 1;
                self.stats = Some(rep.stats);
                out.push(TeleopEvent::Kept {
                    attempt: a.index,
                    seed: a.seed,
                    steps: ep.length,
                    demos_in_file: rep.episodes,
                });
            } else {
                out.push(TeleopEvent::Failed {
                    attempt: a.index,
                    seed: a.seed,
                    steps: a.episode.length,
                    failure: st.info.metrics.failure.map(|f| f.name().to_string()),
                });
            }
        }
        Ok(out)
    }
}
