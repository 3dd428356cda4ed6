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
            color: s.rgb.map(|(r, g, b)| RGBColor(r, g, b)),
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
    // The legend: one row per labelled series, as wide as its longest label.
    let labels: Vec<String> = curves
        .iter()
        .filter_map(|c| c.label.clone())
        .flat_map(|l| {
            if show_no_sl {
                vec![format!("{l}: total"), format!("{l}: no SL (box test)")]
            } else {
                vec![l]
            }
        })
        .collect();
    let legend = LegendBox {
        rows: labels.len(),
        chars: labels.iter().map(|l| l.chars().count()).max().unwrap_or(0),
        plot_px: (w.saturating_sub(98), h.saturating_sub(96)),
    };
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
        let drawn: Vec<(u64, f64)> = curves
            .iter()
            .flat_map(|c| {
                let mine = || c.points.iter().filter(|p| p.level == *level);
                let total: Vec<(u64, f64)> = mine().map(|p| (p.step, 100.0 * p.success)).collect();
                let no_sl: Vec<(u64, f64)> = mine()
                    .filter(|_| show_no_sl)
                    .filter_map(|p| p.no_sl.map(|v| (p.step, 100.0 * v)))
                    .collect();
                let mut out: Vec<(u64, f64)> = along(&total).collect();
                out.extend(along(&no_sl));
                out
            })
            .collect();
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
            .position(legend.emptiest_corner(&drawn, max_step))
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// A series' points and points along the lines between them.
fn along(pts: &[(u64, f64)]) -> impl Iterator<Item = (u64, f64)> + '_ {
    pts.iter()
        .copied()
        .chain(pts.windows(2).flat_map(|w| between(w[0], w[1])))
}

/// Points along the segment from `a` to `b` (ends excluded), so that a line crossing a corner
/// counts there even between two evaluations.
fn between(a: (u64, f64), b: (u64, f64)) -> impl Iterator<Item = (u64, f64)> {
    const STEPS: u32 = 8;
    (1..STEPS).map(move |i| {
        let t = f64::from(i) / f64::from(STEPS);
        (
            (a.0 as f64 + t * (b.0 as f64 - a.0 as f64)) as u64,
            a.1 + t * (b.1 - a.1),
        )
    })
}

/// The size of a panel's legend, to place it where it hides the least.
struct LegendBox {
    rows: usize,
    /// The longest label, in characters.
    chars: usize,
    /// The plotting area of a panel, pixels (width, height), roughly.
    plot_px: (u32, u32),
}

impl LegendBox {
    /// The corner whose legend-sized box holds the fewest of `drawn` (success %, against updates
    /// up to `max_step`); lower right first on a tie, then upper left, upper right, lower left.
    fn emptiest_corner(&self, drawn: &[(u64, f64)], max_step: u64) -> SeriesLabelPosition {
        let (pw, ph) = (
            f64::from(self.plot_px.0.max(1)),
            f64::from(self.plot_px.1.max(1)),
        );
        // plotters' legend: 13 px text, about 7 px a character, a 30 px sample and margins;
        // about 19 px a row.
        let w = ((self.chars as f64 * 7.0 + 40.0) / pw).min(1.0) * max_step as f64;
        let h = ((self.rows as f64 * 19.0 + 10.0) / ph).min(1.0) * 100.0;
        let right = |x: u64| x as f64 >= max_step as f64 - w;
        let left = |x: u64| x as f64 <= w;
        let corners: [(SeriesLabelPosition, bool, bool); 4] = [
            (SeriesLabelPosition::LowerRight, true, false),
            (SeriesLabelPosition::UpperLeft, false, true),
            (SeriesLabelPosition::UpperRight, true, true),
            (SeriesLabelPosition::LowerLeft, false, false),
        ];
        let covered = |is_right: bool, is_upper: bool| {
            drawn
                .iter()
                .filter(|&&(x, y)| {
                    (if is_right { right(x) } else { left(x) })
                        && (if is_upper { y >= 100.0 - h } else { y <= h })
                })
                .count()
        };
        let mut best = (SeriesLabelPosition::LowerRight, usize::MAX);
        for (pos, is_right, is_upper) in corners {
            let n = covered(is_right, is_upper);
            if n < best.1 {
                best = (pos, n);
            }
        }
        best.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn corner(drawn: &[(u64, f64)]) -> String {
        let legend = LegendBox {
            rows: 3,
            chars: 14,
            plot_px: (800, 400),
        };
        format!("{:?}", legend.emptiest_corner(drawn, 100_000))
    }

    #[test]
    fn the_legend_goes_where_the_curves_leave_room() {
        // Curves that rise to the top right: lower right is free.
        let rising: Vec<(u64, f64)> = (0..=10).map(|i| (i * 10_000, i as f64 * 9.0)).collect();
        assert_eq!(corner(&rising), "LowerRight");
        // A curve that stalls near 0 fills the lower corners; upper left is the next choice.
        let mut stalled = rising.clone();
        stalled.extend((0..=10).map(|i| (i * 10_000, 4.0)));
        assert_eq!(corner(&stalled), "UpperLeft");
        // A curve falling from the top left and one stalled near 0: only upper right is free.
        let falling: Vec<(u64, f64)> = (0..=10)
            .map(|i| (i * 10_000, 95.0 - i as f64 * 9.0))
            .chain((0..=10).map(|i| (i * 10_000, 2.0)))
            .collect();
        assert_eq!(corner(&falling), "UpperRight");
        // Nothing drawn: the default corner.
        assert_eq!(corner(&[]), "LowerRight");
        // The points between two evaluations, ends excluded, in order along the segment.
        let pts: Vec<(u64, f64)> = between((0, 0.0), (100_000, 100.0)).collect();
        assert_eq!(pts.len(), 7);
        assert!(pts.windows(2).all(|w| w[0].0 < w[1].0 && w[0].1 < w[1].1));
    }
}
