//! End-to-end laws of the docking MDP with the real rapier scene in the loop.

use nalgebra::Isometry3;
use resdock_env::{check_env_with, CheckConfig, Env, EpisodeDataset};
use resdock_task::{
    collect_demos, expert_geometry, run_operator_episode, DockingConfig, DockingEnv, ExpertParams,
    InitialState, ObservationFrame, TeleopExpert,
};

fn seated() -> InitialState {
    InitialState {
        start_in_goal: Isometry3::identity(),
        base_offset: Isometry3::identity(),
    }
}

/// The MDP layer's generic checks (seeded determinism, finite observations in the space, sampled
/// actions accepted, terminated/truncated consistency) pass on the docking env.
#[test]
fn check_env_passes() -> anyhow::Result<()> {
    let mut env = DockingEnv::new(DockingConfig::with_overrides(
        "[episode]\ntime_limit = 15\n",
    )?)?;
    let report = check_env_with(&mut env, &CheckConfig { seed: 3, steps: 40 })?;
    assert!(report.truncated >= 2, "{report:?}");
    Ok(())
}

/// Law (eq. 7, physics in the loop): starting seated with zero actions, the predicate holds every
/// step, the reward is 0 for the first K−1 steps and 1 (with termination) on the K-th.
#[test]
fn hold_reward_pays_on_the_k_th_seated_step() -> anyhow::Result<()> {
    let cfg = DockingConfig::default();
    let k = cfg.reward.hold_steps;
    let mut env = DockingEnv::new(cfg)?;
    env.reset_to(seated())?;
    for t in 1..k {
        let s = env.step(&[0.0; 6])?;
        assert_eq!(
            (s.reward, s.terminated, s.info.metrics.hold_count),
            (0.0, false, t),
            "step {t}: {:?}",
            s.info
        );
    }
    let s = env.step(&[0.0; 6])?;
    assert_eq!(
        (s.reward, s.terminated, s.truncated),
        (1.0, true, false),
        "{:?}",
        s.info
    );
    Ok(())
}

/// Law (eq. 7): leaving the tolerance resets the hold count; the reward comes only K steps after
/// the return.
#[test]
fn leaving_tolerance_resets_the_count() -> anyhow::Result<()> {
    let cfg = DockingConfig::default();
    let k = cfg.reward.hold_steps;
    let mut env = DockingEnv::new(cfg)?;
    env.reset_to(seated())?;
    for _ in 0..3 {
        assert!(!env.step(&[0.0; 6])?.terminated);
    }
    // Back off 5 mm along the insertion axis (world +z is "out of the base").
    let s = env.step(&[0.0, 0.0, 0.5, 0.0, 0.0, 0.0])?;
    assert_eq!(s.info.metrics.hold_count, 0, "{:?}", s.info.metrics);
    let s = env.step(&[0.0, 0.0, -0.5, 0.0, 0.0, 0.0])?;
    let mut count = s.info.metrics.hold_count;
    let mut steps = 1;
    while count < k {
        let s = env.step(&[0.0; 6])?;
        assert_eq!(s.terminated, s.info.metrics.hold_count >= k);
        assert_eq!(
            s.info.metrics.hold_count,
            count + 1,
            "count must grow by one per in-tolerance step"
        );
        count = s.info.metrics.hold_count;
        steps += 1;
        assert!(steps < 40, "never re-seated: {:?}", s.info.metrics);
    }
    Ok(())
}

/// Law: the scripted teleoperation expert succeeds in ≥ 95 % of randomised episodes.
#[test]
fn expert_succeeds_on_95_percent_of_40_episodes() -> anyhow::Result<()> {
    let mut env = DockingEnv::new(DockingConfig::default())?;
    let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
    let mut ok = 0;
    let mut lengths = Vec::new();
    for seed in 0..40u64 {
        let ep = run_operator_episode(&mut env, &mut expert, 10_000 + seed)?;
        ok += ep.success as usize;
        lengths.push(ep.length);
    }
    let mean = lengths.iter().sum::<usize>() as f64 / lengths.len() as f64;
    eprintln!("expert: {ok}/40 successes, mean length {mean:.1} steps");
    assert!(
        ok >= 38,
        "expert succeeded in only {ok}/40 (lengths {lengths:?})"
    );
    Ok(())
}

/// Law: doing nothing never docks (the start is ≥ 150 mm away).
#[test]
fn zero_action_never_succeeds() -> anyhow::Result<()> {
    let mut env = DockingEnv::new(DockingConfig::with_overrides(
        "[episode]\ntime_limit = 60\n",
    )?)?;
    for seed in 0..3 {
        env.reset(Some(seed))?;
        loop {
            let s = env.step(&[0.0; 6])?;
            assert!(!s.terminated && s.reward == 0.0);
            if s.truncated {
                break;
            }
        }
    }
    Ok(())
}

/// Runs the expert with the target it sees shifted by `bias` along world axis `axis` (0 = x,
/// 1 = y) and asserts that the segment never seats and that the base pushes back.
fn assert_biased_expert_is_blocked(bias: f64, episodes: &[(u64, usize)]) -> anyhow::Result<()> {
    let cfg = DockingConfig::with_overrides("[episode]\ntime_limit = 120\n")?;
    let mut env = DockingEnv::new(cfg)?;
    let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
    // Where the target's position shows: absolute in the world frame; in the goal-relative
    // frame a target shifted by +bias is a tool position relative to it shifted by −bias.
    let (offset, sign) = match env.config().observation.frame {
        ObservationFrame::World => (13, 1.0),
        ObservationFrame::GoalRelative => (0, -1.0),
    };
    for &(seed, world_axis) in episodes {
        let axis = offset + world_axis;
        let (mut obs, _) = env.reset(Some(seed))?;
        expert.reset(seed);
        let mut max_force: f64 = 0.0;
        let mut min_gap = f64::INFINITY;
        loop {
            // The expert sees the target shifted sideways (world x or y) by the bias.
            let mut seen = obs.clone();
            seen[axis] += (sign * bias) as f32;
            let s = env.step(&expert.act(&seen))?;
            max_force = max_force.max(s.info.metrics.contact_force_n);
            min_gap = min_gap.min(s.info.metrics.seat_gap_m);
            assert!(!s.terminated, "seated despite a {bias} m lateral bias");
            obs = s.obs;
            if s.truncated {
                break;
            }
        }
        assert!(
            min_gap > 0.5 * env.config().scene.insertion_depth,
            "the pins went in (gap {min_gap} m)"
        );
        assert!(
            max_force > 100.0,
            "no contact force while blocked ({max_force} N)"
        );
    }
    Ok(())
}

/// Law (contact matters): an expert that aims beside the bores by 1 mm more than the lead-in's
/// capture range (clearance + chamfer + pin edge radius = 2.75 mm by default) is stopped by the
/// base along either lateral axis: the segment never seats and the contact force is large.
///
/// The "3 × clearance" bias (3 mm) sits 0.25 mm past the nominal capture edge and is not
/// blocked here: the expert's accumulating command presses the rounded pin edge onto the bore
/// mouth until it slides in (measured on both axes), so the law is asserted where the geometry
/// leaves no doubt.
#[test]
fn lateral_bias_beyond_the_lead_in_fails() -> anyhow::Result<()> {
    let s = DockingConfig::default().scene;
    assert_biased_expert_is_blocked(
        s.clearance + s.chamfer + s.pin_edge_radius + 1e-3,
        &[(500, 0), (501, 1)],
    )
}

/// Law (lead-in): an aim error larger than the clearance but landing on the chamfer
/// (clearance + chamfer / 2) is guided in by the chamfer and the episode succeeds.
///
/// Errors near the capture range's edge, where the pin meets the bore mouth on its rounded edge,
/// are captured or jam on the rim depending on the pushing force — a marginal case, not asserted.
#[test]
fn lead_in_captures_an_error_on_the_chamfer() -> anyhow::Result<()> {
    let cfg = DockingConfig::with_overrides("[episode]\ntime_limit = 200\n")?;
    let bias = cfg.scene.clearance + 0.5 * cfg.scene.chamfer;
    let mut env = DockingEnv::new(cfg)?;
    let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
    let (mut obs, _) = env.reset(Some(500))?;
    expert.reset(0);
    loop {
        let mut seen = obs.clone();
        seen[14] += bias as f32;
        let s = env.step(&expert.act(&seen))?;
        obs = s.obs;
        if s.terminated || s.truncated {
            assert!(s.terminated, "not guided in: {:?}", s.info.metrics);
            return Ok(());
        }
    }
}

/// Law: a collected dataset survives a save/load round trip exactly, and a truncated file is a
/// typed error.
#[test]
fn demo_dataset_round_trip_and_truncation() -> anyhow::Result<()> {
    let (ds, report) = collect_demos(
        &DockingConfig::default(),
        &mut TeleopExpert::new(
            ExpertParams::default(),
            expert_geometry(&DockingEnv::new(DockingConfig::default())?),
        ),
        2,
        3,
        |_, _| {},
    )?;
    assert_eq!(ds.num_episodes(), 2);
    assert_eq!(report.successes, 2);
    let dir = std::env::temp_dir().join(format!("resdock-task-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("demos.safetensors");
    ds.save(&path)?;
    let back = EpisodeDataset::load(&path)?;
    assert_eq!(back.obs(), ds.obs());
    assert_eq!(back.actions(), ds.actions());
    assert_eq!(back.episode_ends(), ds.episode_ends());
    assert_eq!(back.metadata(), ds.metadata());
    let bytes = std::fs::read(&path)?;
    std::fs::write(&path, &bytes[..bytes.len() / 2])?;
    assert!(EpisodeDataset::load(&path).is_err());
    std::fs::remove_dir_all(&dir)?;
    // Open-loop replay of a recorded episode is exact (deterministic physics).
    let rep = resdock_task::replay_episode(&DockingConfig::default(), &ds, 1, 1e-9)?;
    assert_eq!(rep.diverged_at, None, "{rep:?}");
    assert!(rep.success);
    Ok(())
}

/// Law: the recorded label is the commanded (noisy) action — the SpaceMouse driver's output for
/// the operator's reading at that step, not the operator's intention — and the same seed gives
/// the same demonstrations bit for bit.
#[test]
fn human_demos_record_the_commanded_action_and_are_deterministic() -> anyhow::Result<()> {
    use resdock_env::derive_seed;
    use resdock_task::teleop::{HumanConfig, HumanOperator, Operator};
    let cfg = DockingConfig::default();
    let env = DockingEnv::new(cfg.clone())?;
    let mut op = HumanOperator::new(HumanConfig::default(), expert_geometry(&env))?;
    let (ds, report) = collect_demos(&cfg, &mut op, 2, 11, |_, _| {})?;
    let (again, _) = collect_demos(
        &cfg,
        &mut HumanOperator::new(HumanConfig::default(), expert_geometry(&env))?,
        2,
        11,
        |_, _| {},
    )?;
    assert_eq!(ds.obs(), again.obs());
    assert_eq!(ds.actions(), again.actions());
    assert_eq!(ds.metadata(), again.metadata());
    assert_eq!(report.episode_labels.len(), 2);
    // Re-run the first kept episode by hand and compare the label with the device output.
    let mut env = DockingEnv::new(cfg)?;
    let seed = report.episode_seeds[0];
    let (mut obs, _) = env.reset(Some(seed))?;
    op.reset(derive_seed(seed, 0xE));
    let range = ds.episode_range(0)?;
    let mut differs = 0;
    for t in range {
        let a = op.act(&obs);
        assert_eq!(a, op.device().to_action(&op.last_reading()), "step {t}");
        assert_eq!(
            &a[..],
            &ds.actions()[t * 6..(t + 1) * 6],
            "step {t}: the label is what was sent"
        );
        let intent = op.last_intent();
        differs += (0..6).any(|k| (intent[k] - a[k] as f64).abs() > 1e-3) as usize;
        let s = env.step(&a)?;
        obs = s.obs;
    }
    assert!(
        differs > 0,
        "noise, deadband and leakage make the label differ from the intention"
    );
    Ok(())
}

/// Law: the human operator model docks most of the time within the time limit.
#[test]
fn the_human_operator_mostly_succeeds() -> anyhow::Result<()> {
    use resdock_task::teleop::{HumanConfig, HumanOperator};
    let mut env = DockingEnv::new(DockingConfig::default())?;
    let mut op = HumanOperator::new(HumanConfig::default(), expert_geometry(&env))?;
    let mut ok = 0;
    for seed in 0..12u64 {
        ok += run_operator_episode(&mut env, &mut op, 20_000 + seed)?.success as usize;
    }
    assert!(ok >= 9, "the human model succeeded in only {ok}/12");
    Ok(())
}

/// Law: the episode's loads are reported on its last step only; its peaks bound every step's,
/// its mean lies between 0 and its peak; an expert's docking episode is seated at least the
/// K_hold steps that ended it, with the pads' reaction on the seated steps (≥ 5 % of the weight),
/// and the wrist reads at least the weight on every step.
#[test]
fn episode_forces_summarise_the_steps() -> anyhow::Result<()> {
    let cfg = DockingConfig::default();
    let weight = cfg.scene.segment_mass * cfg.scene.gravity;
    let k = cfg.reward.hold_steps;
    let mut env = DockingEnv::new(cfg)?;
    let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
    for seed in [10_000u64, 10_001] {
        let mut obs = env.reset(Some(seed))?.0;
        resdock_task::teleop::Operator::reset(&mut expert, seed);
        let (mut step_peak, mut wrist_min) = (0.0f64, f64::INFINITY);
        let last = loop {
            let s = env.step(&resdock_task::teleop::Operator::act(&mut expert, &obs))?;
            obs = s.obs.clone();
            let m = s.info.metrics;
            step_peak = step_peak.max(m.peak_contact_force_n);
            wrist_min = wrist_min.min(m.wrist_force_n);
            assert!(m.peak_contact_force_n >= m.contact_force_n);
            if s.done() {
                break s;
            }
            assert!(m.forces.is_none(), "forces before the last step: {m:?}");
        };
        assert!(last.info.success, "seed {seed}: the expert docks");
        let f = last.info.metrics.forces.expect("forces on the last step");
        assert_eq!(f.peak_contact_force_n, step_peak);
        assert!(f.mean_contact_force_n > 0.0 && f.mean_contact_force_n < f.peak_contact_force_n);
        assert!(f.peak_wrist_force_n >= weight && f.peak_wrist_torque_nm > 0.0);
        assert!(
            wrist_min > 0.9 * weight,
            "wrist {wrist_min} N below the weight {weight} N"
        );
        assert!(f.seated_steps >= k, "{f:?}");
        assert!(f.peak_seated_force_n <= f.peak_contact_force_n);
        assert!(f.mean_seated_force_n > 0.05 * weight, "{f:?}");
        eprintln!("seed {seed}: {f:?}");
    }
    Ok(())
}

/// Law: with the force limit enforced below the pads' seating reaction, the expert's docking is
/// stopped at the limit (truncated, class `over_force`, no success, no reward), and the episode
/// up to that step is the one without a limit, step for step.
#[test]
fn an_enforced_force_limit_stops_the_episode() -> anyhow::Result<()> {
    let free = DockingConfig::default();
    let limited =
        DockingConfig::with_overrides("[safety]\nenforce = true\nforce_limit_n = 2000.0\n")?;
    let limit = limited.safety.force_limit_n;
    let (mut a, mut b) = (DockingEnv::new(free)?, DockingEnv::new(limited)?);
    let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&a));
    let seed = 10_000u64;
    let (mut oa, _) = a.reset(Some(seed))?;
    let (ob, _) = b.reset(Some(seed))?;
    assert_eq!(oa, ob);
    resdock_task::teleop::Operator::reset(&mut expert, seed);
    loop {
        let act = resdock_task::teleop::Operator::act(&mut expert, &oa);
        let (sa, sb) = (a.step(&act)?, b.step(&act)?);
        assert_eq!(sa.obs, sb.obs);
        let over = sa.info.metrics.peak_contact_force_n > limit;
        if over {
            assert!(sb.truncated && !sb.terminated && !sb.info.success && sb.reward == 0.0);
            assert_eq!(
                sb.info.metrics.failure,
                Some(resdock_task::FailureClass::OverForce)
            );
            return Ok(());
        }
        assert!(
            !sb.done() || sa.done(),
            "stopped below the limit: {:?}",
            sb.info
        );
        assert!(
            !sa.done(),
            "the expert's episode ended without exceeding {limit} N"
        );
        oa = sa.obs;
    }
}

/// Law: `[observation] wrench = true` appends the sensor's 6 entries and changes nothing else —
/// the first 20 entries equal the 20-D env's step for step (no sensor noise, so the streams
/// agree); at the reset (at rest, no contact) the force entries are the segment's weight in the
/// tool frame over the sensor's range.
#[test]
fn the_wrench_observation_appends_six_entries() -> anyhow::Result<()> {
    let plain = DockingConfig::default();
    let with = DockingConfig::with_overrides("[observation]\nwrench = true\n")?;
    let range = with.observation.wrench_sensor.force_range_n;
    let weight = with.scene.segment_mass * with.scene.gravity;
    let (mut a, mut b) = (DockingEnv::new(plain)?, DockingEnv::new(with)?);
    assert_eq!(b.observation_space().dim(), 26);
    let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&a));
    let (mut oa, _) = a.reset(Some(11))?;
    let (ob, _) = b.reset(Some(11))?;
    assert_eq!(ob.len(), 26);
    assert_eq!(&ob[..20], &oa[..]);
    let f = nalgebra::Vector3::new(ob[20] as f64, ob[21] as f64, ob[22] as f64) * range;
    assert!(
        (f.norm() - weight).abs() < 1e-3 * weight,
        "{f:?} vs {weight}"
    );
    resdock_task::teleop::Operator::reset(&mut expert, 11);
    for _ in 0..60 {
        let act = resdock_task::teleop::Operator::act(&mut expert, &oa);
        let (sa, sb) = (a.step(&act)?, b.step(&act)?);
        assert_eq!(&sb.obs[..20], &sa.obs[..]);
        assert!(sb.obs[20..].iter().all(|x| x.is_finite()));
        let done = sa.done();
        oa = sa.obs;
        if done {
            break;
        }
    }
    Ok(())
}

/// Law: demonstrations collected with the wrench observation on hold the paper's 20-D
/// observation, the same as without it (the sensor adds no noise draw by default).
#[test]
fn demos_keep_the_twenty_dimensional_observation() -> anyhow::Result<()> {
    let plain = DockingConfig::default();
    let with = DockingConfig::with_overrides("[observation]\nwrench = true\n")?;
    let env = DockingEnv::new(plain.clone())?;
    let demo = |cfg: &DockingConfig| -> anyhow::Result<EpisodeDataset> {
        let mut op = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
        Ok(collect_demos(cfg, &mut op, 2, 5, |_, _| {})?.0)
    };
    let (a, b) = (demo(&plain)?, demo(&with)?);
    assert_eq!(b.obs_dim(), 20);
    assert_eq!(a.obs(), b.obs());
    assert_eq!(a.actions(), b.actions());
    Ok(())
}

/// Runs the expert on `seed` in `cfg`; returns every step's observation and the episode's loads.
fn expert_run(
    cfg: DockingConfig,
    seed: u64,
) -> anyhow::Result<(Vec<Vec<f32>>, bool, resdock_task::EpisodeForces)> {
    let mut env = DockingEnv::new(cfg)?;
    let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
    let (mut obs, _) = env.reset(Some(seed))?;
    resdock_task::teleop::Operator::reset(&mut expert, seed);
    let mut all = vec![obs.clone()];
    loop {
        let s = env.step(&resdock_task::teleop::Operator::act(&mut expert, &obs))?;
        obs = s.obs.clone();
        all.push(s.obs.clone());
        if s.done() {
            return Ok((
                all,
                s.info.success,
                s.info.metrics.forces.expect("last step"),
            ));
        }
    }
}

/// Law: the admittance layer with both groups rigid (infinite stiffness) is position control,
/// bit for bit (every observation of the expert's episode equal to `compliance = "none"`'s).
#[test]
fn rigid_admittance_is_position_control() -> anyhow::Result<()> {
    let rigid = DockingConfig::with_overrides(
        "[control]\ncompliance = \"admittance\"\n[control.admittance]\ntranslation = false\nrotation = false\n",
    )?;
    let (a, ok_a, fa) = expert_run(DockingConfig::default(), 10_002)?;
    let (b, ok_b, fb) = expert_run(rigid, 10_002)?;
    assert!(ok_a && ok_b);
    assert_eq!(a, b);
    assert_eq!(fa, fb);
    Ok(())
}

/// Law (physics in the loop): the default admittance yields to the seating push — the expert
/// still docks and its seated contact force falls to under half of position control's.
#[test]
fn admittance_lowers_the_seated_force() -> anyhow::Result<()> {
    let compliant = DockingConfig::with_overrides("[control]\ncompliance = \"admittance\"\n")?;
    for seed in [10_000u64, 10_001] {
        let (_, ok_a, fa) = expert_run(DockingConfig::default(), seed)?;
        let (_, ok_b, fb) = expert_run(compliant.clone(), seed)?;
        eprintln!("seed {seed}: position {fa:?}\n  admittance {fb:?}");
        assert!(
            ok_a && ok_b,
            "seed {seed}: the expert docks with either controller"
        );
        assert!(
            fb.mean_seated_force_n < fa.mean_seated_force_n / 2.0,
            "seed {seed}: seated {} N with admittance vs {} N",
            fb.mean_seated_force_n,
            fa.mean_seated_force_n
        );
    }
    Ok(())
}
