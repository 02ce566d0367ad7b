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
