//! Learning curves: success against learner updates, one panel per test level, several curves
//! on one picture (`hwr plot`, and the report's Fig. 6 and Fig. 7, [`draw_figure`]). A curve is
//! read from a run folder's `evaluations.jsonl` ([`read_curve`]) or given by the report.

use std::path::Path;

use anyhow::{Context, anyhow, bail};
use plotters::prelude::*;

use crate::campaign::report::Figure;
use crate::render::{FONT, png_root};

/// One evaluation of one level: learner step, total success, and success on the episodes the
/// box test calls infeasible (when there are any).
pub struct Point {
    pub level: env::Level,
    pub step: u64,
    pub success: f64,
    pub no_sl: Option<f64>,
}

/// One curve (a run's, usually), all its levels.
pub struct Curve {
    /// Legend text; `None` leaves the curve out of the legend (e.g. a further seed).
    pub label: Option<String>,
    /// `None`: the next colour of plotters' palette.
    pub color: Option<RGBColor>,
    pub points: Vec<Point>,
}

/// A run folder's learning curve (its `evaluations.jsonl`), labelled with the folder's name.
pub fn read_curve(dir: &Path) -> anyhow::Result<Curve> {
    let path = dir.join(actor::evaluate::CURVE_FILE);
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "reading {} (is {} a run folder?)",
            path.display(),
            dir.display()
        )
    })?;
    let mut points = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let e: actor::Evaluation = serde_json::from_str(line)
            .with_context(|| format!("{} line {}: not an evaluation", path.display(), i + 1))?;
        for l in &e.levels {
            points.push(Point {
                level: l.level,
                step: e.learner_step,
                success: l.success,
                no_sl: l.sl_box.success_no_sl,
            });
        }
    }
    if points.is_empty() {
        bail!("{} holds no evaluations yet", path.display());
    }
    let label = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string());
    Ok(Curve {
        label: Some(label),
        color: None,
        points,
    })
}

/// Draws one of the report's figures into `path`: its curves, one panel per level, in the
/// report's colours (900×420 pixels a panel).
pub fn draw_figure(path: &Path, fig: &Figure) -> anyhow::Result<()> {
    let curves: Vec<Curve> = fig
        .series
        .iter()
        .map(|s| Curve {
            label: s.label.clone(),
            color: Some(RGBColor(s.rgb.0, s.rgb.1, s.rgb.2)),
            points: s
                .points
                .iter()
                .map(|&(level, step, success, no_sl)| Point {
                    level,
                    step,
                    success,
                    no_sl,
                })
                .collect(),
        })
        .collect();
    draw_curves(path, (900, 420), &fig.levels, &curves, false)
}

/// Draws `curves` into a PNG at `out`, one panel of `size` per level (success % against
/// learner updates; with `no_sl` also the box test's No-SL success, dashed). `hwr plot` and
/// `hwr campaign report` (Fig. 6/7) draw with it.
pub fn draw_curves(
    out: &Path,
    size: (u32, u32),
    levels: &[env::Level],
    curves: &[Curve],
    no_sl: bool,
) -> anyhow::Result<()> {
    if levels.is_empty() {
        bail!("{}: no level to draw", out.display());
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let (w, h) = size;
    let root = png_root(out, (w, h * levels.len() as u32))?;
    let panels = root.split_evenly((levels.len(), 1));
    let max_step = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.step))
        .max()
        .unwrap_or(1)
        .max(1);
    let err = |e: &dyn std::fmt::Display| anyhow!("drawing {}: {e}", out.display());
    let show_no_sl = no_sl;
    for (panel, level) in panels.iter().zip(levels) {
        let mut chart = ChartBuilder::on(panel)
            .caption(
                format!("success on {} test workspaces", level.name()),
                (FONT, 20),
            )
            .margin(12)
            // Room for the last tick label (e.g. 200000) at the right edge.
            .margin_right(36)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0u64..max_step, 0f64..100f64)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("learner updates")
            .y_desc("success %")
            .label_style((FONT, 13))
            .draw()
            .map_err(|e| err(&e))?;
        for (i, c) in curves.iter().enumerate() {
            let color = c
                .color
                .map_or(Palette99::pick(i).to_rgba(), |c| c.to_rgba());
            let mine = || c.points.iter().filter(|p| p.level == *level);
            let pts: Vec<(u64, f64)> = mine().map(|p| (p.step, 100.0 * p.success)).collect();
            if pts.is_empty() {
                continue;
            }
            let no_sl: Vec<(u64, f64)> = mine()
                .filter_map(|p| p.no_sl.map(|v| (p.step, 100.0 * v)))
                .collect();
            let line = chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                .map_err(|e| err(&e))?;
            if let Some(label) = &c.label {
                line.label(if show_no_sl {
                    format!("{label}: total")
                } else {
                    label.clone()
                })
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
            }
            chart
                .draw_series(pts.into_iter().map(|p| Circle::new(p, 3, color.filled())))
                .map_err(|e| err(&e))?;
            if show_no_sl && !no_sl.is_empty() {
                let dashed = chart
                    .draw_series(DashedLineSeries::new(
                        no_sl.clone(),
                        6,
                        4,
                        color.stroke_width(2),
                    ))
                    .map_err(|e| err(&e))?;
                if let Some(label) = &c.label {
                    dashed
                        .label(format!("{label}: no SL (box test)"))
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 7, y)], color.stroke_width(2))
                        });
                }
                chart
                    .draw_series(
                        no_sl
                            .into_iter()
                            .map(|p| Cross::new(p, 3, color.stroke_width(1))),
                    )
                    .map_err(|e| err(&e))?;
            }
        }
        chart
            .configure_series_labels()
            .label_font((FONT, 13))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
