//! The replay page: the vendored three.js, the viewer and the recording, inline.

use std::path::Path;

use serde::Serialize;

use super::episode::ReplayEpisode;
use super::scene::ReplayScene;
use crate::error::{write_atomic, ExperimentError, Result};

/// The vendored three.js build (`vendor/three/`, MIT licence).
const THREE_JS: &str = include_str!("../../../../vendor/three/three.module.min.js");
/// The three.js release inlined into every page.
pub const THREE_VERSION: &str = "0.166.1";
/// The viewer: scene, controls, panels (an ES module that imports three.js from a `blob:` URL).
const VIEWER_JS: &str = include_str!("viewer.js");
/// The page's style.
const VIEWER_CSS: &str = include_str!("viewer.css");
/// The format tag of the embedded JSON (`#resdock-data`).
pub const REPLAY_FORMAT: &str = "resdock-replay/1";

#[derive(Serialize)]
struct Data<'a> {
    format: &'static str,
    title: &'a str,
    three: &'static str,
    control_hz: f64,
    scene: &'a ReplayScene,
    episodes: &'a [ReplayEpisode],
    /// The WebSocket path of a live page (`resdock teleop`); absent for a recording.
    #[serde(skip_serializing_if = "Option::is_none")]
    live: Option<&'a str>,
}

/// Text placed inside a `<script>` element: it must not end the element or open an HTML
/// comment there.
fn check_script_text(what: &str, text: &str) -> Result<()> {
    let lower = text.to_ascii_lowercase();
    for bad in ["</script", "<!--"] {
        if lower.contains(bad) {
            return Err(ExperimentError::Replay {
                reason: format!("{what} contains `{bad}`, which would end the page's script"),
            });
        }
    }
    Ok(())
}

/// The page for `episodes` (the first drawn solid, the others as ghosts over it), titled
/// `title`. `control_hz` is the frames' rate.
///
/// Errors: no episode, an episode without frames, or text that cannot be embedded.
pub fn replay_html(
    title: &str,
    scene: &ReplayScene,
    episodes: &[ReplayEpisode],
    control_hz: f64,
) -> Result<String> {
    page(title, scene, episodes, control_hz, None)
}

/// The live page of `resdock teleop`: the same viewer, its episode arriving frame by frame
/// over the WebSocket at `ws_path` of the page's own host.
pub fn live_html(
    title: &str,
    scene: &ReplayScene,
    ws_path: &str,
    control_hz: f64,
) -> Result<String> {
    page(title, scene, &[], control_hz, Some(ws_path))
}

fn page(
    title: &str,
    scene: &ReplayScene,
    episodes: &[ReplayEpisode],
    control_hz: f64,
    live: Option<&str>,
) -> Result<String> {
    if episodes.is_empty() && live.is_none() {
        return Err(ExperimentError::Replay {
            reason: "no episode to replay".into(),
        });
    }
    if let Some(e) = episodes.iter().find(|e| e.frames.is_empty()) {
        return Err(ExperimentError::Replay {
            reason: format!("episode `{}` has no frames", e.label),
        });
    }
    let data = Data {
        format: REPLAY_FORMAT,
        title,
        three: THREE_VERSION,
        control_hz,
        scene,
        episodes,
        live,
    };
    // `</` cannot occur in the JSON (`<\/` is the same JSON string), so it cannot end the script.
    let json = serde_json::to_string(&data)
        .map_err(|e| ExperimentError::Replay {
            reason: format!("recording to JSON: {e}"),
        })?
        .replace("</", "<\\/")
        .replace("<!--", "<\\u0021--");
    check_script_text("three.js", THREE_JS)?;
    check_script_text("the viewer", VIEWER_JS)?;
    let esc = html_escape(title);
    Ok(format!(
        "<!doctype html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
<title>{esc}</title>\n<style>\n{VIEWER_CSS}</style>\n</head>\n<body>\n\
<header><h1>{esc}</h1><span id=\"status\">loading…</span></header>\n\
<main><div id=\"view\"></div>\n<div id=\"controls\"></div>\n<div id=\"panels\"></div></main>\n\
<footer>resdock replay · three.js r{THREE_VERSION} (MIT licence, © three.js authors), inlined · \
frames: one per 10 Hz control step, world poses from rapier</footer>\n\
<script type=\"text/plain\" id=\"three-src\">{THREE_JS}</script>\n\
<script type=\"application/json\" id=\"resdock-data\">{json}</script>\n\
<script type=\"module\">\n{VIEWER_JS}</script>\n</body>\n</html>\n"
    ))
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// [`replay_html`] written atomically to `path`.
pub fn write_replay(
    path: &Path,
    title: &str,
    scene: &ReplayScene,
    episodes: &[ReplayEpisode],
    control_hz: f64,
) -> Result<()> {
    let html = replay_html(title, scene, episodes, control_hz)?;
    write_atomic(path, html.as_bytes())
}
