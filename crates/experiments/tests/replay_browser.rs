//! A real browser looks at a replay: headless Chromium (SwiftShader WebGL) screenshots
//! `episode.html?frame=N` and the test checks that the KR210 is drawn (enough robot-orange
//! pixels in the view) and that two frames give different pictures. The same check must say
//! "no robot" for a page whose recording is empty and for a page whose viewer script is broken.
//!
//! Chromium is `$RESDOCK_CHROMIUM`, else `chromium` / `chromium-browser` / `google-chrome` on
//! the PATH. Without one the test is skipped with a loud message, unless
//! `RESDOCK_REQUIRE_BROWSER` is set (CI sets it), where a missing browser fails it.

mod common;

use std::path::Path;
use std::process::Command;

use common::{chromium, HEADLESS_CHROMIUM};

use resdock_experiments::replay::{record_policy_episode, replay_html, ReplayScene};
use resdock_experiments::{ConfigSource, ExperimentConfig, PolicyKind, RunDir};

const W: u32 = 1000;
const H: u32 = 900;

/// A screenshot of `page?query`, decoded to RGBA rows.
fn screenshot(browser: &Path, page: &Path, query: &str, tmp: &Path, name: &str) -> Vec<u8> {
    let png_path = tmp.join(format!("{name}.png"));
    let profile = tmp.join(format!("profile_{name}"));
    let url = format!("file://{}?{query}", page.display());
    let out = Command::new(browser)
        .args(HEADLESS_CHROMIUM)
        .args([
            "--disable-sync",
            "--hide-scrollbars",
            "--virtual-time-budget=10000",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--window-size={W},{H}"))
        .arg(format!("--screenshot={}", png_path.display()))
        .arg(&url)
        .output()
        .expect("start chromium");
    assert!(
        png_path.exists(),
        "chromium wrote no screenshot for {url}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let dec = png::Decoder::new(std::fs::File::open(&png_path).unwrap());
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (W, H));
    let px = info.color_type.samples();
    buf.chunks(px)
        .flat_map(|c| [c[0], c[1], c[2], 255])
        .collect()
}

/// Robot-orange pixels (the viewer's KUKA orange #ff6a00, lit and shaded) in the 3-D view
/// (the page's top 60 %).
fn robot_pixels(rgba: &[u8]) -> usize {
    let rows = (H as usize * 6) / 10;
    rgba[..rows * W as usize * 4]
        .chunks(4)
        .filter(|p| {
            let (r, g, b) = (p[0] as i32, p[1] as i32, p[2] as i32);
            r > 120 && r - g > 60 && g - b > 10 && b < 90
        })
        .count()
}

/// Pixels of the 3-D view that differ between two screenshots.
fn differing(a: &[u8], b: &[u8]) -> usize {
    let rows = (H as usize * 6) / 10;
    let n = rows * W as usize * 4;
    a[..n]
        .chunks(4)
        .zip(b[..n].chunks(4))
        .filter(|(p, q)| p.iter().zip(q.iter()).any(|(x, y)| x.abs_diff(*y) > 24))
        .count()
}

/// Law: the robot is drawn and moves; an empty recording or a broken viewer draws no robot.
#[test]
fn a_browser_sees_the_robot_dock() {
    let Some(browser) = chromium() else {
        if std::env::var_os("RESDOCK_REQUIRE_BROWSER").is_some() {
            panic!("RESDOCK_REQUIRE_BROWSER is set but no chromium was found (set RESDOCK_CHROMIUM or install chromium)");
        }
        eprintln!("\n\n!!!!!!!! SKIPPED: no chromium on the PATH: the replay's browser test did not run (install chromium, or set RESDOCK_REQUIRE_BROWSER=1 to make this a failure) !!!!!!!!\n");
        return;
    };
    let tmp = std::env::temp_dir().join(format!("resdock_replay_browser_{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    let cfg = ExperimentConfig::load(&ConfigSource {
        quick: true,
        ..Default::default()
    })
    .unwrap();
    let ep = record_policy_episode(&cfg, &RunDir::new(&tmp), PolicyKind::Expert, 3, None).unwrap();
    let last = ep.frames.len() - 1;
    let scene = ReplayScene::kr210(&cfg.task.scene).unwrap();
    let html = replay_html("browser test", &scene, std::slice::from_ref(&ep), 10.0).unwrap();
    let good = tmp.join("episode.html");
    std::fs::write(&good, &html).unwrap();

    let first = screenshot(&browser, &good, "frame=0", &tmp, "first");
    let end = screenshot(&browser, &good, &format!("frame={last}"), &tmp, "last");
    let (n0, n1) = (robot_pixels(&first), robot_pixels(&end));
    assert!(
        n0 > 3000 && n1 > 3000,
        "robot pixels: frame 0 {n0}, frame {last} {n1}"
    );
    let d = differing(&first, &end);
    eprintln!("robot pixels: frame 0 {n0}, frame {last} {n1}; differing pixels {d}");
    assert!(d > 1500, "frames 0 and {last} differ in only {d} pixels");

    // The same check on a page with an empty recording: no robot.
    let empty_json = {
        let open = "<script type=\"application/json\" id=\"resdock-data\">";
        let i = html.find(open).unwrap() + open.len();
        let j = i + html[i..].find("</script>").unwrap();
        let mut data: serde_json::Value = serde_json::from_str(&html[i..j]).unwrap();
        data["episodes"][0]["frames"] = serde_json::json!([]);
        format!("{}{}{}", &html[..i], data, &html[j..])
    };
    let empty = tmp.join("empty.html");
    std::fs::write(&empty, empty_json).unwrap();
    let e = robot_pixels(&screenshot(&browser, &empty, "frame=0", &tmp, "empty"));
    eprintln!("robot pixels with an empty recording: {e}");
    assert!(e < 100, "an empty recording still shows {e} robot pixels");

    // And on a page whose viewer script is broken (a syntax error).
    let broken_html = html.replacen(
        "const THREE = await import(threeUrl);",
        "const THREE = await import(threeUrl;",
        1,
    );
    assert_ne!(broken_html, html, "the viewer has the line the test breaks");
    let broken = tmp.join("broken.html");
    std::fs::write(&broken, broken_html).unwrap();
    let b = robot_pixels(&screenshot(&browser, &broken, "frame=0", &tmp, "broken"));
    eprintln!("robot pixels with a broken viewer: {b}");
    assert!(b < 100, "a broken viewer still shows {b} robot pixels");
    std::fs::remove_dir_all(&tmp).ok();
}
