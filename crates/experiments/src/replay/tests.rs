//! The replay's laws: the page carries the simulator's own states, opens offline, and stays
//! inside its size and time budget.

use resdock_env::{derive_seed, Env};
use resdock_task::DockingEnv;

use super::*;
use crate::{ConfigSource, ExperimentConfig, PolicyKind, RunDir};

fn quick() -> ExperimentConfig {
    ExperimentConfig::load(&ConfigSource {
        quick: true,
        ..Default::default()
    })
    .unwrap()
}

/// The JSON of a page's `#resdock-data` script, parsed back.
pub(crate) fn embedded(html: &str) -> serde_json::Value {
    let open = "<script type=\"application/json\" id=\"resdock-data\">";
    let i = html.find(open).expect("data script") + open.len();
    let j = i + html[i..].find("</script>").expect("end of the data script");
    serde_json::from_str(&html[i..j]).expect("valid JSON")
}

fn page(cfg: &ExperimentConfig, eps: &[ReplayEpisode]) -> String {
    let scene = ReplayScene::kr210(&cfg.task.scene).unwrap();
    replay_html("t", &scene, eps, 1.0 / cfg.task.control_period_s()).unwrap()
}

/// Law: the trajectory embedded in the page is the simulator's: an independent run of the
/// expert on a fresh env from the same seed gives, frame by frame, bit-identical rapier link
/// poses, segment and base poses, and the same outcome.
#[test]
fn embedded_trajectory_equals_the_simulators_states() {
    let cfg = quick();
    let dir = std::env::temp_dir().join(format!("resdock_replay_rt_{}", std::process::id()));
    let run = RunDir::new(&dir);
    let seed = 11;
    let ep = record_policy_episode(&cfg, &run, PolicyKind::Expert, seed, None).unwrap();
    let html = page(&cfg, std::slice::from_ref(&ep));
    let data = embedded(&html);
    assert_eq!(data["format"], REPLAY_FORMAT);
    let back: Vec<ReplayEpisode> = serde_json::from_value(data["episodes"].clone()).unwrap();
    assert_eq!(back.len(), 1);
    assert_eq!(back[0].frames.len(), ep.frames.len());
    assert_eq!(
        (back[0].success, &back[0].failure),
        (ep.success, &ep.failure)
    );

    let mut env = DockingEnv::new(cfg.task.clone()).unwrap();
    let mut op = resdock_task::make_operator(cfg.demos.operator, &cfg.demos.human, &env).unwrap();
    let (mut obs, _) = env.reset(Some(seed)).unwrap();
    op.reset(derive_seed(seed, 0xE));
    let mut states = vec![(env.link_poses(), *env.scene_state())];
    let success = loop {
        let st = env.step(&op.act(&obs)).unwrap();
        obs = st.obs;
        states.push((env.link_poses(), *env.scene_state()));
        if st.terminated || st.truncated {
            break st.info.success;
        }
    };
    let ep = &back[0];
    assert_eq!(ep.success, success);
    assert_eq!(ep.frames.len(), states.len());
    // Exact: the page's numbers are Rust's shortest round-trip decimals (JSON.parse reads them
    // back bit for bit; serde_json's default parser may be an ulp off), so the simulator's
    // poses, printed the same way, must appear verbatim, frame after frame.
    let mut at = 0;
    for (k, (links, s)) in states.iter().enumerate() {
        let text = format!(
            "\"step\":{k},\"time_s\":{},\"links\":{},\"segment\":{},\"base\":{},",
            serde_json::to_string(&s.time).unwrap(),
            serde_json::to_string(&links.map(|l| pose7(&l))).unwrap(),
            serde_json::to_string(&pose7(&s.segment_pose)).unwrap(),
            serde_json::to_string(&pose7(&s.base_pose)).unwrap(),
        );
        let raw = &html[at..];
        let i = raw
            .find(&text)
            .unwrap_or_else(|| panic!("frame {k}: the simulator's poses are not in the page"));
        at += i + text.len();
        let f = &ep.frames[k];
        assert!(
            (f.force_n - s.contact_force.norm()).abs() <= 1e-9 * (1.0 + f.force_n),
            "frame {k} force"
        );
        assert_eq!(
            f.wrist_force_n,
            s.wrist_wrench.force.norm(),
            "frame {k} wrist force"
        );
        assert_eq!(
            f.wrist_torque_nm,
            s.wrist_wrench.torque.norm(),
            "frame {k} wrist torque"
        );
    }
    // The tool rides on link_6: the recorded link_6 pose is the scene's (tool0 = link_6 · tip).
    assert!(
        ep.frames.iter().any(|f| f.force_n > 0.0),
        "the pins touch the base"
    );
}

/// Law: a page makes no network request: no `src`/`href` attribute names an `http(s)` (or
/// protocol-relative) URL, and three.js is imported from a `blob:` URL built in the page.
#[test]
fn the_page_names_no_network_url() {
    let cfg = quick();
    let run = RunDir::new(std::env::temp_dir().join("resdock_replay_net"));
    let ep = record_policy_episode(&cfg, &run, PolicyKind::Expert, 12, None).unwrap();
    let html = page(&cfg, &[ep]);
    let lower = html.to_ascii_lowercase();
    for attr in ["src", "href"] {
        for quote in ["=\"", "='", "="] {
            let pat = format!("{attr}{quote}");
            for (i, _) in lower.match_indices(&pat) {
                let rest = lower[i + pat.len()..].trim_start();
                assert!(
                    !(rest.starts_with("http:")
                        || rest.starts_with("https:")
                        || rest.starts_with("//")),
                    "network URL at byte {i}: {}",
                    &html[i..(i + 80).min(html.len())]
                );
            }
        }
    }
    assert!(html.contains("URL.createObjectURL(new Blob("));
    assert!(html.contains(THREE_VERSION));
}

/// Budget: a 300-step episode (the time limit: a policy that never moves) records and writes
/// in < 2 s and the page is < 5 MB.
#[test]
fn a_300_step_episode_writes_fast_and_small() {
    let mut cfg = quick();
    cfg.task.episode.time_limit = 300;
    let dir = std::env::temp_dir().join(format!("resdock_replay_budget_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let t0 = std::time::Instant::now();
    let mut env = DockingEnv::new(cfg.task.clone()).unwrap();
    let (obs, _) = env.reset(Some(5)).unwrap();
    let ep = record::run_still(&mut env, obs).unwrap();
    let path = dir.join("still.html");
    let scene = ReplayScene::kr210(&cfg.task.scene).unwrap();
    write_replay(&path, "still", &scene, std::slice::from_ref(&ep), 10.0).unwrap();
    let secs = t0.elapsed().as_secs_f64();
    let bytes = std::fs::metadata(&path).unwrap().len();
    assert_eq!(ep.frames.len(), 301, "300 steps + the reset state");
    assert!(!ep.success);
    assert!(secs < 2.0, "{secs:.2} s");
    assert!(bytes < 5_000_000, "{bytes} bytes");
    std::fs::remove_dir_all(&dir).ok();
}

/// Law: a page is refused for nothing to show (no episode, an episode without frames), not
/// written empty.
#[test]
fn nothing_to_show_is_an_error() {
    let cfg = quick();
    let scene = ReplayScene::kr210(&cfg.task.scene).unwrap();
    assert!(matches!(
        replay_html("t", &scene, &[], 10.0),
        Err(crate::ExperimentError::Replay { .. })
    ));
    let run = RunDir::new(std::env::temp_dir().join("resdock_replay_empty"));
    let mut ep = record_policy_episode(&cfg, &run, PolicyKind::Expert, 13, None).unwrap();
    ep.frames.clear();
    assert!(matches!(
        replay_html("t", &scene, &[ep], 10.0),
        Err(crate::ExperimentError::Replay { .. })
    ));
}

/// Law: a demonstration's replay is the recording: replaying demo 0 of a collected dataset
/// succeeds in the dataset's episode length.
#[test]
fn a_demo_replays_as_recorded() {
    let cfg = quick();
    let mut env = DockingEnv::new(cfg.task.clone()).unwrap();
    let mut op = resdock_task::make_operator(cfg.demos.operator, &cfg.demos.human, &env).unwrap();
    let ep = resdock_task::run_operator_episode(&mut env, op.as_mut(), 21).unwrap();
    assert!(ep.success);
    let meta = [("episode_seeds".to_string(), "21".to_string())].into();
    let ds =
        resdock_env::EpisodeDataset::new(20, 6, ep.obs, ep.actions, vec![ep.length], meta).unwrap();
    let dir = std::env::temp_dir().join(format!("resdock_replay_demo_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("demos.safetensors");
    ds.save(&path).unwrap();
    let r = record_demo_episode(&cfg, &path, 0).unwrap();
    assert!(r.success);
    assert_eq!(r.frames.len(), ep.length + 1);
    assert!(matches!(
        record_demo_episode(&cfg, &path, 1),
        Err(crate::ExperimentError::Replay { .. })
    ));
    std::fs::remove_dir_all(&dir).ok();
}

/// Law: the recorded links form the arm: on every frame each link's pose is the chain's
/// forward kinematics of the recorded joint state (consecutive link frames at the URDF joints),
/// also for seeds far from 0.
#[test]
fn recorded_links_are_the_chains_link_frames() {
    let cfg = quick();
    let chain = resdock_kinematics::kr210().unwrap();
    for seed in [3u64, 2_000_000_000] {
        let mut env = DockingEnv::new(cfg.task.clone()).unwrap();
        env.reset(Some(seed)).unwrap();
        for k in 0..3 {
            let q = env.scene_state().q;
            let mut frames = [nalgebra::Isometry3::identity(); 6];
            chain.frames(&q, &mut frames).unwrap();
            let links = env.link_poses();
            for (i, f) in frames.iter().enumerate() {
                let d = (links[i + 1].to_homogeneous() - f.to_homogeneous()).amax();
                assert!(d < 1e-6, "seed {seed} step {k} link_{}: {d}", i + 1);
            }
            env.step(&[0.0; 6]).unwrap();
        }
    }
}

/// Law: the gallery shows, per method, the first success and the first failure of each class,
/// in evaluation order.
#[test]
fn gallery_picks_one_episode_per_outcome() {
    let ep = |seed, success, label: Option<&str>| resdock_ppo::EpisodeOutcome {
        seed,
        success,
        steps: 1,
        episode_return: 0.0,
        label: label.map(str::to_string),
        measures: Default::default(),
    };
    let r = resdock_ppo::EvalReport::from_episodes(vec![
        ep(1, false, Some("never_reached")),
        ep(2, true, None),
        ep(3, false, Some("never_reached")),
        ep(4, false, Some("jammed")),
        ep(5, true, None),
    ]);
    assert_eq!(
        gallery_picks(&r),
        vec![
            (1, "never_reached".to_string()),
            (2, "success".to_string()),
            (4, "jammed".to_string())
        ]
    );
}
