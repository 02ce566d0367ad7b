//! The sitting's laws, driven by device states made from the scripted expert's commands (a
//! person who moves the puck exactly as the expert would command).

use resdock_env::EpisodeDataset;
use resdock_task::teleop::hid::{AxisMap, DeviceState};
use resdock_task::teleop::{SpaceMouse, SpaceMouseConfig};
use resdock_task::{expert_geometry, DockingConfig, DockingEnv, ExpertParams, TeleopExpert};

use super::{SessionSetup, TeleopEvent, TeleopSession};

fn setup(dir: &std::path::Path) -> SessionSetup {
    std::fs::create_dir_all(dir).unwrap();
    SessionSetup {
        task: DockingConfig::default(),
        demos: dir.join("demos.safetensors"),
        label: "real:tester".into(),
        seed: 99,
        first_attempt: 0,
        driver: SpaceMouse::new(SpaceMouseConfig::default()).unwrap(),
        axis_map: AxisMap::default(),
        describe: "kind = \"device\"".into(),
    }
}

/// The device counts a person pushes to command `a` (the driver's inverse, rounded to counts).
fn counts_for(a: &[f32; 6]) -> [i16; 6] {
    let driver = SpaceMouse::new(SpaceMouseConfig::default()).unwrap();
    let defl: [f64; 6] = std::array::from_fn(|k| driver.deflection_for(a[k] as f64));
    AxisMap::default().unmap(&driver.reading_of(&defl))
}

fn press(st: &mut DeviceState, button: usize) {
    st.presses[button] += 1;
}

/// Law: the start button begins an attempt at the seed stream's start pose; driven by the
/// expert's commands through the device, the attempt docks (the task's predicate and hold),
/// and the demonstrations file then holds it: its actions are the driver's outputs that were
/// executed, its seed and label recorded; the discard button and a restart drop an attempt
/// without touching the file; a button press before the sitting does not count.
#[test]
fn a_person_docking_through_the_device_is_recorded() {
    let dir = std::env::temp_dir().join(format!("resdock-teleop-session-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let s = setup(&dir);
    let demos = s.demos.clone();
    let mut dev = DeviceState::default();
    press(&mut dev, 0);
    let mut session = TeleopSession::new(s, &dev).unwrap();
    assert!(
        session.tick(&dev).unwrap().is_empty(),
        "an earlier press starts nothing"
    );

    // Start, two steps, discard: nothing recorded.
    press(&mut dev, 0);
    let ev = session.tick(&dev).unwrap();
    assert!(
        matches!(&ev[..], [TeleopEvent::Start { attempt: 0, .. }]),
        "{ev:?}"
    );
    dev.axes = [100, 0, 0, 0, 0, 0];
    assert!(matches!(
        &session.tick(&dev).unwrap()[..],
        [TeleopEvent::Frame { .. }]
    ));
    session.tick(&dev).unwrap();
    press(&mut dev, 1);
    let ev = session.tick(&dev).unwrap();
    assert!(
        matches!(
            &ev[..],
            [TeleopEvent::Discarded {
                attempt: 0,
                steps: 2,
                ..
            }]
        ),
        "{ev:?}"
    );
    assert!(!demos.exists());
    assert!(
        session.tick(&dev).unwrap().is_empty(),
        "no attempt, no step"
    );

    // Start attempt 1, restart it at once (attempt 2), then dock with the expert's commands.
    press(&mut dev, 0);
    session.tick(&dev).unwrap();
    press(&mut dev, 0);
    let ev = session.tick(&dev).unwrap();
    let (seed, mut obs) = match &ev[..] {
        [TeleopEvent::Discarded { attempt: 1, .. }, TeleopEvent::Start {
            attempt: 2,
            episode,
            obs,
        }] => (episode.seed, obs.clone()),
        other => panic!("{other:?}"),
    };
    assert_eq!(seed, session.attempt_seed(2));
    let env = DockingEnv::new(DockingConfig::default()).unwrap();
    let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
    expert.reset(seed);
    let driver = SpaceMouse::new(SpaceMouseConfig::default()).unwrap();
    let mut executed = Vec::new();
    let kept = loop {
        let a = expert.act(&obs);
        dev.axes = counts_for(&a);
        executed.extend(driver.to_action(&AxisMap::default().map(&dev.axes)));
        let ev = session.tick(&dev).unwrap();
        match &ev[..] {
            [TeleopEvent::Frame { obs: o, .. }] => obs = o.clone(),
            [TeleopEvent::Frame { .. }, k @ TeleopEvent::Kept { .. }] => break k.clone(),
            other => panic!("the expert's attempt did not dock: {other:?}"),
        }
        assert!(executed.len() < 6 * 400, "no end");
    };
    let TeleopEvent::Kept {
        attempt,
        seed: s2,
        steps,
        demos_in_file,
    } = kept
    else {
        unreachable!()
    };
    assert_eq!((attempt, s2, demos_in_file), (2, seed, 1));
    assert_eq!(session.kept(), 1);
    let ds = EpisodeDataset::load(&demos).unwrap();
    assert_eq!(ds.num_episodes(), 1);
    let (_, acts) = ds.episode(0).unwrap();
    assert_eq!(acts.len(), 6 * steps);
    assert_eq!(acts, &executed[..]);
    assert_eq!(ds.metadata()["episode_seeds"], seed.to_string());
    assert_eq!(ds.metadata()["episode_labels"], "real:tester");
    // The recorded demonstration replays open loop to success (the physics is deterministic).
    let r = resdock_task::replay_episode(&DockingConfig::default(), &ds, 0, 1e-9).unwrap();
    assert!(r.success && r.diverged_at.is_none(), "{r:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A policy that commands rest on every step (the arm holds its pose).
struct Still;

impl resdock_residual::EvalPolicy for Still {
    fn reset(&mut self, _obs: &[f32]) -> resdock_residual::Result<()> {
        Ok(())
    }
    fn act(
        &mut self,
        _obs: &[f32],
        _active: &[bool],
        actions: &mut [f32],
    ) -> resdock_residual::Result<()> {
        actions.fill(0.0);
        Ok(())
    }
    fn observe(
        &mut self,
        _obs: &[f32],
        _active: &[bool],
        _reset: &[bool],
    ) -> resdock_residual::Result<()> {
        Ok(())
    }
    fn reset_env(&mut self, _env: usize, _obs: &[f32]) -> resdock_residual::Result<()> {
        Ok(())
    }
}

/// Law: with a policy driving, the right button is hold-to-correct: while it is held the
/// executed action is the policy's plus the person's, and those steps (only those) go to the
/// corrections file, one segment per hold; released, the policy's action is executed (here:
/// rest, so the tool stays put); the demonstrations file is not touched. A person who holds it
/// throughout and commands as the expert docks the segment through a still policy.
#[test]
fn hold_to_correct_adds_the_person_to_the_policy_and_records_only_that() {
    let dir = std::env::temp_dir().join(format!("resdock-teleop-assist-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let s = setup(&dir);
    let demos = s.demos.clone();
    let corrections = dir.join("corrections.safetensors");
    let mut dev = DeviceState::default();
    let mut session = TeleopSession::new(s, &dev)
        .unwrap()
        .with_assist(super::Assist {
            name: "still".into(),
            policy: Box::new(Still),
            corrections: corrections.clone(),
        });
    press(&mut dev, 0);
    let ev = session.tick(&dev).unwrap();
    let (seed, mut obs) = match &ev[..] {
        [TeleopEvent::Start { episode, obs, .. }] => (episode.seed, obs.clone()),
        other => panic!("{other:?}"),
    };
    let env = DockingEnv::new(DockingConfig::default()).unwrap();
    let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
    expert.reset(seed);
    // Two steps pushing the puck without the button: the policy's rest is executed.
    dev.axes = [300, 0, 0, 0, 0, 0];
    for _ in 0..2 {
        let ev = session.tick(&dev).unwrap();
        let [TeleopEvent::Frame { frame, obs: o, .. }] = &ev[..] else {
            panic!("{ev:?}")
        };
        assert_eq!(frame.action, [0.0; 6]);
        obs = o.clone();
    }
    // Then held throughout, commanding as the expert.
    dev.buttons |= 1 << super::DISCARD_BUTTON;
    let mut steps = 0;
    let end = loop {
        let a = expert.act(&obs);
        dev.axes = counts_for(&a);
        let ev = session.tick(&dev).unwrap();
        steps += 1;
        match &ev[..] {
            [TeleopEvent::Frame { obs: o, frame, .. }] => {
                assert!(
                    frame.residual.iter().any(|r| *r != 0.0) || a.iter().all(|x| x.abs() < 0.06)
                );
                obs = o.clone();
            }
            [TeleopEvent::Frame { .. }, e @ TeleopEvent::Assisted { .. }] => break e.clone(),
            other => panic!("{other:?}"),
        }
        assert!(steps < 400);
    };
    let TeleopEvent::Assisted {
        success,
        corrected_steps,
        segments_in_file,
        steps: total,
        ..
    } = end
    else {
        unreachable!()
    };
    assert!(success);
    assert_eq!(
        (corrected_steps, segments_in_file, total),
        (steps, 1, steps + 2)
    );
    assert!(
        !demos.exists(),
        "an assisted attempt is not a demonstration"
    );
    let ds = EpisodeDataset::load(&corrections).unwrap();
    assert_eq!(ds.num_episodes(), 1);
    assert_eq!(ds.episode(0).unwrap().1.len(), 6 * steps);
    let segs: Vec<serde_json::Value> = serde_json::from_str(&ds.metadata()["segments"]).unwrap();
    assert_eq!(segs[0]["first_step"], 2);
    assert_eq!(segs[0]["policy"], "still");
    assert_eq!(segs[0]["attempt_success"], true);

    // Two short holds in the next attempt, then a restart: two more segments.
    press(&mut dev, 0);
    session.tick(&dev).unwrap();
    for held in [true, true, false, true, false] {
        if held {
            dev.buttons |= 2;
        } else {
            dev.buttons &= !2;
        }
        session.tick(&dev).unwrap();
    }
    press(&mut dev, 0);
    let ev = session.tick(&dev).unwrap();
    assert!(
        matches!(ev[0], TeleopEvent::Discarded { steps: 5, .. }),
        "{ev:?}"
    );
    let ds = EpisodeDataset::load(&corrections).unwrap();
    assert_eq!(ds.episode_ends(), &[steps, steps + 2, steps + 3]);
    let _ = std::fs::remove_dir_all(&dir);
}
