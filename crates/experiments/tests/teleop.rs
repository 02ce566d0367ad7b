//! `resdock teleop` end to end without a device: a FIFO stands in for the hidraw node and
//! this test is the person at it — it reads each frame's observation from the live view's
//! WebSocket, asks the scripted expert what to command, and writes the HID reports a
//! SpaceMouse would send for that deflection. The attempt docks and is kept; the demos file
//! trains a DP with `train-dp` unchanged; a headless Chromium page on the live view reports
//! that it draws the robot and that it moves (skipped without Chromium unless
//! `RESDOCK_REQUIRE_BROWSER` is set); a device that disappears, an unknown report id and a
//! truncated report end later sittings with their errors and leave the demos file as it was.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
mod common;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::{chromium, HEADLESS_CHROMIUM};
use resdock_experiments::{ConfigSource, ExperimentConfig};
use resdock_task::teleop::hid::{encode_axes, encode_buttons, AxisMap, HidLayout};
use resdock_task::teleop::{SpaceMouse, SpaceMouseConfig};
use resdock_task::{expert_geometry, DockingEnv, ExpertParams, TeleopExpert};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_resdock")
}

/// A running `resdock teleop` and its log lines so far.
struct Sitting {
    child: Child,
    log: Arc<Mutex<Vec<String>>>,
}

impl Sitting {
    fn start(run: &Path, fifo: &Path, extra: &[&str]) -> Self {
        let mut child = Command::new(bin())
            .args([
                "teleop",
                "--operator",
                "ci",
                "--stream-layout",
                "two-reports",
            ])
            .arg("--run-dir")
            .arg(run)
            .arg("--device")
            .arg(fifo)
            .args(extra)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let log = Arc::new(Mutex::new(Vec::new()));
        let (err, l) = (child.stderr.take().unwrap(), log.clone());
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                eprintln!("[teleop] {line}");
                l.lock().unwrap().push(line);
            }
        });
        Self { child, log }
    }

    /// Waits for a log line containing `needle` and returns it.
    fn wait_for(&mut self, needle: &str, secs: u64) -> String {
        let t0 = Instant::now();
        loop {
            if let Some(l) = self.log.lock().unwrap().iter().find(|l| l.contains(needle)) {
                return l.clone();
            }
            if let Ok(Some(st)) = self.child.try_wait() {
                std::thread::sleep(Duration::from_millis(200));
                panic!(
                    "teleop exited ({st}) before `{needle}`: {:?}",
                    self.log.lock().unwrap()
                );
            }
            assert!(t0.elapsed().as_secs() < secs, "no `{needle}` in {secs} s");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn finish(mut self, secs: u64) -> (bool, Vec<String>) {
        let t0 = Instant::now();
        let st = loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                break st;
            }
            if t0.elapsed().as_secs() > secs {
                let _ = self.child.kill();
                panic!("teleop did not end in {secs} s");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        std::thread::sleep(Duration::from_millis(200));
        let log = self.log.lock().unwrap().clone();
        (st.success(), log)
    }
}

fn press(dev: &mut File) {
    dev.write_all(&encode_buttons(1)).unwrap();
    dev.write_all(&encode_buttons(0)).unwrap();
}

/// The FIFO opened read-write by the test: it never blocks, and holds the writing end.
fn open_fifo(path: &Path) -> File {
    let _ = std::fs::remove_file(path);
    let ok = Command::new("mkfifo").arg(path).status().unwrap();
    assert!(ok.success());
    OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .unwrap()
}

#[test]
fn a_person_at_a_fake_device_records_a_demo_that_trains_a_dp() {
    let tmp = std::env::temp_dir().join(format!("resdock-teleop-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let run = tmp.join("run");
    let fifo_path = tmp.join("hidraw-fake");
    let mut dev = open_fifo(&fifo_path);
    let cfg = ExperimentConfig::load(&ConfigSource {
        quick: true,
        ..Default::default()
    })
    .unwrap();
    let env = DockingEnv::new(cfg.task.clone()).unwrap();
    let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
    let driver = SpaceMouse::new(SpaceMouseConfig::default()).unwrap();
    let map = AxisMap::default();

    let mut s = Sitting::start(
        &run,
        &fifo_path,
        &["--quick", "--port", "0", "--stop-after-kept", "1"],
    );
    let line = s.wait_for("live view at http://", 120);
    let url = line
        .split("live view at ")
        .nth(1)
        .unwrap()
        .trim()
        .to_string();
    let port: u16 = url
        .trim_start_matches("http://127.0.0.1:")
        .trim_end_matches('/')
        .parse()
        .unwrap();
    let browser = chromium();
    if browser.is_none() && std::env::var_os("RESDOCK_REQUIRE_BROWSER").is_some() {
        panic!("RESDOCK_REQUIRE_BROWSER is set but no chromium was found");
    }
    let mut chrome = browser.as_ref().map(|b| {
        let profile = tmp.join("chrome-profile");
        Command::new(b)
            .args(HEADLESS_CHROMIUM)
            .args(["--remote-debugging-port=0", "--window-size=1000,900"])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg(format!("{url}?report=15"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    });
    if chrome.is_some() {
        s.wait_for("1 viewer(s) connected", 120);
    } else {
        eprintln!(
            "\n!!!!!!!! SKIPPED: no chromium: the live view's browser check did not run !!!!!!!!\n"
        );
    }
    let (mut ws, _) = tungstenite::connect(format!("ws://127.0.0.1:{port}/ws")).unwrap();
    press(&mut dev);
    // The person: every observation answered with the expert's command as HID reports.
    let mut steps = 0;
    loop {
        let msg = ws.read().unwrap();
        let tungstenite::Message::Text(t) = msg else {
            continue;
        };
        let v: serde_json::Value = serde_json::from_str(&t).unwrap();
        let obs: Option<Vec<f32>> = v
            .get("obs")
            .map(|o| serde_json::from_value(o.clone()).unwrap());
        match v["type"].as_str().unwrap() {
            "start" => expert.reset(v["episode"]["seed"].as_u64().unwrap()),
            "frame" => steps += 1,
            "kept" => break,
            other => panic!("attempt ended `{other}` after {steps} steps: {t}"),
        }
        if let Some(obs) = obs {
            let a = expert.act(&obs);
            let defl: [f64; 6] = std::array::from_fn(|k| driver.deflection_for(a[k] as f64));
            let counts = map.unmap(&driver.reading_of(&defl));
            dev.write_all(&encode_axes(HidLayout::TwoReports, &counts))
                .unwrap();
        }
        assert!(steps < 400, "the attempt did not end");
    }
    drop(ws);
    let (ok, log) = s.finish(60);
    assert!(ok, "{log:?}");
    assert!(log
        .iter()
        .any(|l| l.contains("docked in") && l.contains("kept (1 demonstrations")));
    if let Some(c) = chrome.as_mut() {
        let _ = c.kill();
        let report = log
            .iter()
            .find_map(|l| l.split("viewer says ").nth(1))
            .unwrap_or_else(|| panic!("the browser sent no report: {log:?}"));
        let r: serde_json::Value = serde_json::from_str(report).unwrap();
        let (first, last, diff) = (
            r["robot_pixels_first"].as_u64().unwrap(),
            r["robot_pixels_last"].as_u64().unwrap(),
            r["differing"].as_u64().unwrap(),
        );
        assert!(first > 3000 && last > 3000, "robot pixels {first} → {last}");
        assert!(
            diff > 500,
            "the robot did not move on screen ({diff} pixels differ)"
        );
    }

    // The demos file: one real demonstration, which trains a DP with train-dp as it is.
    let demos = run.join("demos/demos.safetensors");
    let ds = resdock_env::EpisodeDataset::load(&demos).unwrap();
    assert_eq!(ds.num_episodes(), 1);
    assert_eq!(ds.metadata()["episode_labels"], "real:ci");
    assert_eq!(ds.episode(0).unwrap().1.len(), 6 * steps);
    let stats: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("demos/demo_stats.json")).unwrap()).unwrap();
    assert_eq!(stats["tiers"]["real:ci"]["num_demos"], 1);
    let out = Command::new(bin())
        .arg("train-dp")
        .arg("--run-dir")
        .arg(&run)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(run.join("dp/policy.safetensors").exists());
    let before = std::fs::read(&demos).unwrap();

    // The trained DP drives and the person corrects it (right button held) until the device
    // disappears mid-attempt: the error names it, the corrections made so far are in their own
    // file, the demonstrations file is as it was.
    let mut s = Sitting::start(&run, &fifo_path, &["--no-view", "--policy", "dp"]);
    s.wait_for("left button", 60);
    press(&mut dev);
    s.wait_for("attempt 1: start pose", 30);
    dev.write_all(&encode_buttons(2)).unwrap();
    dev.write_all(&encode_axes(HidLayout::TwoReports, &[60, 0, 0, 0, 0, 0]))
        .unwrap();
    std::thread::sleep(Duration::from_millis(600));
    drop(dev);
    let (ok, log) = s.finish(30);
    assert!(!ok);
    let err = log.last().unwrap();
    assert!(
        err.contains("disconnected") && err.contains("hidraw-fake"),
        "{err}"
    );
    assert!(
        log.iter()
            .any(|l| l.contains("attempt 1") && l.contains("discarded")),
        "{log:?}"
    );
    assert_eq!(std::fs::read(&demos).unwrap(), before);
    let corr =
        resdock_env::EpisodeDataset::load(&run.join("demos/corrections.safetensors")).unwrap();
    assert_eq!(corr.num_episodes(), 1);
    assert!(
        corr.num_steps() >= 2,
        "{} corrected steps",
        corr.num_steps()
    );

    // An unknown report id, then a report cut short by the end of the stream.
    for (bytes, want) in [
        (&[0x17u8, 80][..], "unknown HID report id 23"),
        (&[1u8, 0, 0][..], "truncated HID report"),
    ] {
        let mut dev = open_fifo(&fifo_path);
        let s = Sitting::start(&run, &fifo_path, &["--no-view"]);
        std::thread::sleep(Duration::from_millis(300));
        dev.write_all(bytes).unwrap();
        std::thread::sleep(Duration::from_millis(300));
        drop(dev);
        let (ok, log) = s.finish(60);
        assert!(!ok);
        assert!(log.last().unwrap().contains(want), "{log:?}");
        assert_eq!(std::fs::read(&demos).unwrap(), before);
    }
    let _ = std::fs::remove_dir_all(&tmp);
}
