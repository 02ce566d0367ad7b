//! The sitting in real time: the device read and the env stepped at the control rate, every
//! event to the log and the live view.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use resdock_env::Env;
use resdock_task::teleop::hid::{AxisMap, HidLayout};
use resdock_task::teleop::{find_spacemouse, Framing, SpaceMouse, SpaceMouseDevice};
use serde::{Deserialize, Serialize};

use super::live::LiveServer;
use super::session::{Assist, SessionSetup, TeleopEvent, TeleopSession};
use crate::config::{seed_index, ExperimentConfig};
use crate::error::{io_err, write_json, ExperimentError, Result};
use crate::policies::load_policy;
use crate::policy_kind::PolicyKind;
use crate::progress::Reporter;
use crate::replay::{live_html, ReplayScene};
use crate::rundir::RunDir;
use crate::stages::check_disjoint;

/// How `resdock teleop` runs.
#[derive(Debug, Clone)]
pub struct TeleopOptions {
    /// The device node (`None`: the first known SpaceMouse under `/sys/class/hidraw`).
    pub device: Option<PathBuf>,
    /// A byte stream's layout (a FIFO or pty standing in for the device); `None`: a hidraw
    /// node, one report per read.
    pub stream_layout: Option<HidLayout>,
    /// The live view's port on 127.0.0.1 (0: any free one); `None`: no live view.
    pub port: Option<u16>,
    /// Who operates (the demos' label is `real:<operator>`).
    pub operator: String,
    /// Control steps per second (default: the task's control rate, 10 Hz).
    pub rate_hz: Option<f64>,
    /// Stop once this many attempts were kept in this sitting.
    pub stop_after_kept: Option<usize>,
    /// A policy of the run drives each attempt and the person corrects it (hold the right
    /// button); `None`: the person drives alone.
    pub policy: Option<PolicyKind>,
}

/// What a sitting did (`demos/teleop.json` holds the next attempt's number).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeleopSummary {
    /// The next attempt's number (a later sitting starts there: new start poses).
    pub next_attempt: u64,
    /// Attempts kept in this sitting.
    pub kept: usize,
}

fn teleop_state(run: &RunDir) -> PathBuf {
    run.root().join("demos").join("teleop.json")
}

/// Runs a teleoperation sitting on `run` until Ctrl-C, `stop_after_kept`, or a device error
/// (returned after what was kept is safe in the demonstrations file).
pub fn run_teleop(
    cfg: &ExperimentConfig,
    run: &RunDir,
    opts: &TeleopOptions,
    rep: &Reporter,
) -> Result<TeleopSummary> {
    let op = opts.operator.trim();
    if op.is_empty() || op.contains([',', ' ']) {
        return Err(ExperimentError::Teleop {
            reason: format!("operator id `{op}` must be non-empty, without spaces or commas"),
        });
    }
    let (node, framing) = match (&opts.device, opts.stream_layout) {
        (Some(p), Some(l)) => (p.clone(), Framing::Stream(l)),
        (Some(p), None) => (p.clone(), Framing::Packets),
        (None, _) => {
            let found = find_spacemouse(Path::new("/sys/class/hidraw"), Path::new("/dev"))
                .map_err(resdock_task::TaskError::from)?;
            rep.summary(&format!(
                "teleop: {} ({:04x}:{:04x}) at {}",
                found.name,
                found.vendor,
                found.product,
                found.node.display()
            ));
            (found.node, Framing::Packets)
        }
    };
    let mut device =
        SpaceMouseDevice::open(&node, framing).map_err(resdock_task::TaskError::from)?;
    let driver = SpaceMouse::new(cfg.demos.human.device)?;
    let state_path = teleop_state(run);
    let first_attempt = match std::fs::read(&state_path) {
        Ok(b) => {
            serde_json::from_slice::<TeleopSummary>(&b)
                .map_err(|e| ExperimentError::Teleop {
                    reason: format!("{}: {e}", state_path.display()),
                })?
                .next_attempt
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
        Err(e) => return Err(io_err(&state_path)(e)),
    };
    let demos_dir = run.root().join("demos");
    std::fs::create_dir_all(&demos_dir).map_err(io_err(&demos_dir))?;
    let setup = SessionSetup {
        task: cfg.task.clone(),
        demos: run.demos(),
        label: format!("real:{op}"),
        seed: cfg.stage_seed(seed_index::TELEOP),
        first_attempt,
        driver,
        axis_map: AxisMap::default(),
        describe: format!(
            "kind = \"device\"\noperator = \"{op}\"\nnode = \"{}\"\n{}",
            node.display(),
            toml::to_string(driver.config()).unwrap_or_default()
        ),
    };
    let period = 1.0 / opts.rate_hz.unwrap_or(1.0 / cfg.task.control_period_s());
    if !(period.is_finite() && period > 0.0) {
        return Err(ExperimentError::Teleop {
            reason: format!("rate {:?} Hz must be positive", opts.rate_hz),
        });
    }
    let live = match opts.port {
        Some(port) => {
            let scene = ReplayScene::kr210(&cfg.task.scene)?;
            let page = live_html(
                &format!("resdock teleop · {}", run.root().display()),
                &scene,
                "/ws",
                1.0 / cfg.task.control_period_s(),
            )?;
            let s = LiveServer::bind(port, page)?;
            rep.summary(&format!("teleop: live view at http://{}/", s.addr()));
            Some(s)
        }
        None => None,
    };
    /// Lets the viewers receive the sitting's last events however it ends.
    struct CloseOnDrop(Option<LiveServer>);
    impl Drop for CloseOnDrop {
        fn drop(&mut self) {
            if let Some(l) = &self.0 {
                l.close(Duration::from_secs(2));
            }
        }
    }
    let live = CloseOnDrop(live);
    let live = &live.0;
    let mut loaded = match opts.policy {
        Some(p) => Some((p, load_policy(cfg, run, p, None)?)),
        None => None,
    };
    let space = resdock_task::DockingEnv::new(cfg.task.clone())?
        .action_space()
        .clone();
    let mut session = TeleopSession::new(setup, device.state())?;
    if let Some((p, l)) = loaded.as_mut() {
        session = session.with_assist(Assist {
            name: p.name().to_string(),
            policy: Box::new(l.composed(&space, 1)?),
            corrections: run.root().join("demos").join("corrections.safetensors"),
        });
        rep.summary(&format!(
            "teleop: {} drives; hold the right button to add your command to it",
            p.name()
        ));
    }
    rep.summary(&format!(
        "teleop: {} — left button: start an attempt, right button: {}; Ctrl-C ends",
        node.display(),
        if opts.policy.is_some() {
            "hold to correct"
        } else {
            "discard it"
        }
    ));
    let save = |session: &TeleopSession| -> Result<TeleopSummary> {
        let s = TeleopSummary {
            next_attempt: session.next_attempt(),
            kept: session.kept(),
        };
        write_json(&state_path, &s)?;
        Ok(s)
    };
    let log = |ev: &TeleopEvent| {
        if let Some(line) = ev.log_line() {
            rep.summary(&format!("teleop: {line}"));
        }
    };
    let start = Instant::now();
    let mut k: u64 = 0;
    let mut viewers = 0;
    loop {
        if crate::interrupt::stop_requested() {
            for ev in session.end()? {
                log(&ev);
            }
            return save(&session);
        }
        k += 1;
        let due = start + Duration::from_secs_f64(period * k as f64);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let st = match device.poll() {
            Ok(st) => *st,
            Err(e) => {
                for ev in session.end()? {
                    log(&ev);
                }
                save(&session)?;
                return Err(resdock_task::TaskError::from(e).into());
            }
        };
        for ev in session.tick(&st)? {
            if let TeleopEvent::Start { .. } = ev {
                check_disjoint(
                    cfg,
                    [session.attempt_seed(session.next_attempt() - 1)],
                    "teleop",
                )?;
                save(&session)?;
            }
            if let (TeleopEvent::Kept { .. }, Some(stats)) = (&ev, session.stats()) {
                write_json(&run.demo_stats(), stats)?;
            }
            log(&ev);
            if let Some(l) = live {
                let json = serde_json::to_string(&ev).map_err(|e| ExperimentError::Teleop {
                    reason: format!("event to JSON: {e}"),
                })?;
                l.send(json, matches!(ev, TeleopEvent::Start { .. }));
            }
        }
        if let Some(l) = live {
            let n = l.viewers();
            if n != viewers {
                rep.summary(&format!("teleop: {n} viewer(s) connected"));
                viewers = n;
            }
            for r in l.take_replies() {
                rep.summary(&format!("teleop: viewer says {r}"));
            }
        }
        if opts.stop_after_kept.is_some_and(|n| session.kept() >= n) && !session.in_attempt() {
            return save(&session);
        }
    }
}
