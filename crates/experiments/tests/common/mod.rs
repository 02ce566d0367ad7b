//! What the pipeline tests share: comparing two run directories result file by result file,
//! leaving out what measures the machine (wall-clock and CPU time, memory).
#![allow(dead_code)]

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// Every file under `root`, as a path relative to it.
pub fn files(root: &Path) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(root).unwrap().to_string_lossy().into_owned());
            }
        }
    }
    out
}

/// A JSON summary without its wall-clock and CPU-time fields.
pub fn summary(path: &Path) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    if let Some(o) = v.as_object_mut() {
        o.remove("seconds");
        o.remove("cpu_seconds");
        o.remove("env_steps_this_call");
    }
    v
}

/// A PPO `metrics.csv` without its wall-clock columns (`charts/sps`, `time/*`).
pub fn metrics(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| header[i] != "charts/sps" && !header[i].starts_with("time/"))
        .collect();
    text.lines()
        .map(|l| {
            keep.iter()
                .map(|&i| l.split(',').nth(i).unwrap_or(""))
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// Compares two run directories file by file; returns what differs.
/// A report page without its `<section id="cost">` (wall-clock time and memory).
pub fn without_cost(p: &Path) -> String {
    let html = std::fs::read_to_string(p).unwrap();
    match (html.find("<section id=\"cost\">"), html.find("</section>")) {
        (Some(i), Some(j)) if i < j => format!("{}{}", &html[..i], &html[j..]),
        _ => html,
    }
}

pub fn differences(a: &Path, b: &Path) -> Vec<String> {
    let (fa, fb) = (files(a), files(b));
    let mut diff: Vec<String> = fa
        .symmetric_difference(&fb)
        .map(|f| {
            format!(
                "{f}: only in {}",
                if fa.contains(f) {
                    "the first run"
                } else {
                    "the second run"
                }
            )
        })
        .collect();
    for f in fa.intersection(&fb) {
        let (pa, pb) = (a.join(f), b.join(f));
        let name = f.rsplit('/').next().unwrap_or(f);
        let same = if name == "timings.csv" || f.ends_with("report/cost.md") {
            // Wall-clock time and memory per stage.
            true
        } else if f.ends_with("report/index.html") {
            // The same page but its cost table (wall-clock time).
            without_cost(&pa) == without_cost(&pb)
        } else if name == "summary.json" || f.ends_with("demos/report.json") {
            summary(&pa) == summary(&pb)
        } else if name == "metrics.csv" {
            metrics(&pa) == metrics(&pb)
        } else {
            std::fs::read(&pa).unwrap() == std::fs::read(&pb).unwrap()
        };
        if !same {
            diff.push(format!("{f}: differs"));
        }
    }
    diff
}

/// Chromium: `$RESDOCK_CHROMIUM`, else `chromium` / `chromium-browser` / `google-chrome` on the
/// PATH.
pub fn chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("RESDOCK_CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .flat_map(|d| ["chromium", "chromium-browser", "google-chrome"].map(|n| d.join(n)))
        .find(|p| p.is_file())
}

/// Headless Chromium drawing WebGL in software (SwiftShader), quietly, as root in a container.
pub const HEADLESS_CHROMIUM: [&str; 8] = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
];
