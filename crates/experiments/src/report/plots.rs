//! The report's figures as SVG and PNG: Fig. 4 (success against env steps per PPO stage) and
//! the DP's success against training epochs, drawn with plotters and an embedded font.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::config::PpoStage;
use crate::error::{write_atomic, ExperimentError, Result};
use crate::policy_kind::{stage_label, PolicyKind};
use crate::runfiles::curve::CurvePoint;

fn stage_color(s: PpoStage) -> RGBColor {
    match s {
        PpoStage::Residual => RGBColor(31, 119, 180),
        PpoStage::Chunk => RGBColor(255, 127, 14),
        PpoStage::Scratch => RGBColor(127, 127, 127),
    }
}

/// The label and colour of a learner's Fig. 4 curve.
fn curve_style(p: PolicyKind) -> (&'static str, RGBColor) {
    match (p.stage(), p) {
        (Some(s), _) => (stage_label(s), stage_color(s)),
        (None, PolicyKind::SacChunk) => (
            "SAC-chunk (off-policy chunk residual)",
            RGBColor(44, 160, 44),
        ),
        (None, PolicyKind::Dsrl) => ("DSRL (SAC on the DP's noise)", RGBColor(214, 39, 40)),
        (None, _) => (
            "TD3 (off-policy per-step residual)",
            RGBColor(148, 103, 189),
        ),
    }
}

/// One line (with its 95 % band) of a success-rate plot.
struct Series<'a> {
    label: &'a str,
    color: RGBColor,
    points: &'a [CurvePoint],
}

/// What a success-rate plot shows: `stem` names the files (`<stem>.svg`, `<stem>.png`).
struct PlotSpec<'a> {
    stem: &'a str,
    title: &'a str,
    x_desc: &'a str,
    /// The y axis, naming the band drawn around each line.
    y_desc: &'a str,
}

/// The font the PNG's text is rasterised with (DejaVu Sans Mono, `assets/fonts/`, Bitstream
/// Vera licence): embedded, so a machine without system fonts draws the same figure.
const FONT: &[u8] = include_bytes!("../../../../assets/fonts/DejaVuSansMono.ttf");

/// Registers [`FONT`] as plotters' "sans-serif" once per process.
pub(crate) fn register_font() -> std::result::Result<(), String> {
    static DONE: std::sync::OnceLock<std::result::Result<(), String>> = std::sync::OnceLock::new();
    DONE.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .map_err(|_| "the embedded font does not parse".to_string())
    })
    .clone()
}

/// Draws success rate (with each point's band: the 95 % Wilson interval, or the min–max over
/// training seeds) against `env_steps` (the x value) on any backend, with title, axis labels
/// and legend.
fn draw_success<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    spec: &PlotSpec<'_>,
    series: &[Series<'_>],
) -> std::result::Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let xmax = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.env_steps))
        .fold(1.0f64, f64::max);
    let mut b = ChartBuilder::on(&root);
    b.margin(20);
    b.caption(spec.title, ("sans-serif", 20))
        .x_label_area_size(40)
        .y_label_area_size(50);
    let mut chart = b.build_cartesian_2d(0.0..xmax, 0.0..1.0).map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(spec.x_desc)
        .y_desc(spec.y_desc)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{:.0} %", 100.0 * y))
        .draw()
        .map_err(e)?;
    for s in series {
        let c = s.color;
        let mut band: Vec<(f64, f64)> = s.points.iter().map(|p| (p.env_steps, p.ci.1)).collect();
        band.extend(s.points.iter().rev().map(|p| (p.env_steps, p.ci.0)));
        chart
            .draw_series(std::iter::once(Polygon::new(band, c.mix(0.15).filled())))
            .map_err(e)?;
        let line = chart
            .draw_series(LineSeries::new(
                s.points.iter().map(|p| (p.env_steps, p.success)),
                c.stroke_width(2),
            ))
            .map_err(e)?;
        line.label(s.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(e)?;
    root.present().map_err(e)
}

/// Writes `<stem>.svg` and `<stem>.png`, the same plot (the PNG's text in the embedded font).
fn write_success_plot(
    dir: &Path,
    spec: &PlotSpec<'_>,
    series: &[Series<'_>],
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(crate::error::io_err(dir))?;
    let (w, h) = (900u32, 560u32);
    let svg_path = dir.join(format!("{}.svg", spec.stem));
    // Both backends lay text out with the registered font.
    register_font().map_err(|reason| ExperimentError::Plot {
        path: svg_path.clone(),
        reason,
    })?;
    let mut svg = String::new();
    draw_success(
        SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area(),
        spec,
        series,
    )
    .map_err(|reason| ExperimentError::Plot {
        path: svg_path.clone(),
        reason,
    })?;
    write_atomic(&svg_path, svg.as_bytes())?;
    let png_path = dir.join(format!("{}.png", spec.stem));
    let tmp = dir.join(format!("{}.tmp.png", spec.stem));
    {
        let area = BitMapBackend::new(&tmp, (w, h)).into_drawing_area();
        draw_success(area, spec, series).map_err(|reason| ExperimentError::Plot {
            path: png_path.clone(),
            reason,
        })?;
    }
    // As `write_atomic` does: the data on disk before the name points at it (plotters picks
    // the format from the extension, so the temp file keeps `.png`).
    std::fs::File::open(&tmp)
        .and_then(|f| f.sync_all())
        .map_err(crate::error::io_err(&tmp))?;
    std::fs::rename(&tmp, &png_path).map_err(crate::error::io_err(&png_path))?;
    Ok(vec![svg_path, png_path])
}

/// Writes `fig4.svg` and `fig4.png` (the same plot). `seeds` is the
/// number of training seeds behind each curve (> 1: mean with min–max band, else the
/// Wilson band of the single run).
pub fn write_fig4(
    dir: &Path,
    curves: &[(PpoStage, Vec<CurvePoint>)],
    seeds: usize,
) -> Result<Vec<PathBuf>> {
    let curves: Vec<_> = curves
        .iter()
        .map(|(s, c)| (PolicyKind::of_stage(*s), c.clone(), seeds))
        .collect();
    write_fig4_as(
        dir,
        "fig4",
        "Fig. 4 — evaluation success rate during PPO training",
        &curves,
    )
}

/// A Fig. 4 as `<stem>.svg|png` with `title`: each curve with the number of training seeds
/// behind it (> 1: mean with the min–max band over the seeds, else the Wilson band of the
/// single run).
pub(crate) fn write_fig4_as(
    dir: &Path,
    stem: &str,
    title: &str,
    curves: &[(PolicyKind, Vec<CurvePoint>, usize)],
) -> Result<Vec<PathBuf>> {
    let labels: Vec<String> = curves
        .iter()
        .map(|(s, _, seeds)| {
            if *seeds > 1 {
                format!("{} — mean, min–max over {seeds} seeds", curve_style(*s).0)
            } else {
                curve_style(*s).0.to_string()
            }
        })
        .collect();
    let series: Vec<Series<'_>> = curves
        .iter()
        .zip(&labels)
        .map(|((s, pts, _), l)| Series {
            label: l,
            color: curve_style(*s).1,
            points: pts,
        })
        .collect();
    let all_seeded = curves.iter().all(|(_, _, seeds)| *seeds > 1);
    let any_seeded = curves.iter().any(|(_, _, seeds)| *seeds > 1);
    let spec = PlotSpec {
        stem,
        title,
        x_desc: "env steps",
        y_desc: if all_seeded {
            "success rate (band: min–max over training seeds)"
        } else if any_seeded {
            "success rate (band: min–max over seeds, or 95 % Wilson for one seed)"
        } else {
            "success rate (95 % Wilson band)"
        },
    };
    write_success_plot(dir, &spec, &series)
}

/// Writes `dp_curve.svg|png`: the DP's held-out success rate against training epochs.
pub fn write_dp_curve(dir: &Path, points: &[CurvePoint]) -> Result<Vec<PathBuf>> {
    let series = [Series {
        label: "DP (IL-only)",
        color: RGBColor(44, 160, 44),
        points,
    }];
    let spec = PlotSpec {
        stem: "dp_curve",
        title: "DP success rate against training epochs (Fig. 4 held-out seeds)",
        x_desc: "training epochs",
        y_desc: "success rate (95 % Wilson band)",
    };
    write_success_plot(dir, &spec, &series)
}
