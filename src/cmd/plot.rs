//! `hwr plot`: learning curves (success rate against learner updates) from run folders, like the
//! report's Fig. 6/7. Several runs on one plot compare strategies. `--no-sl` adds, dashed, the
//! success on the episodes the report's box test calls straight-line infeasible.

use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow, bail};
use clap::Args;
use plotters::prelude::*;

use lab::render::{FONT, png_root};

#[derive(Args)]
pub struct PlotArgs {
    /// A run folder (holding evaluations.jsonl). Repeat to compare runs on one plot.
    #[arg(long = "run", required = true, value_name = "DIR")]
    pub runs: Vec<PathBuf>,
    /// The PNG to write.
    #[arg(long, value_name = "FILE.png")]
    pub out: PathBuf,
    /// Which test level's success to plot; default: every level in the runs, one panel each.
    #[arg(long)]
    pub level: Option<env::Level>,
    /// Also draw, dashed in the run's colour, the success on the episodes that no straight line
    /// solves by the report's clearance-box test (its "No SL" column, sl_box.success_no_sl).
    #[arg(long)]
    pub no_sl: bool,
    /// Picture size in pixels, WIDTHxHEIGHT.
    #[arg(long, default_value = "900x520", value_parser = parse_size)]
    pub size: (u32, u32),
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| format!("{s:?} is not WIDTHxHEIGHT, e.g. 900x520"))?;
    let p = |v: &str| {
        v.parse::<u32>()
            .ok()
            .filter(|v| (100..=8000).contains(v))
            .ok_or_else(|| format!("{v:?} must be a number of pixels in 100..=8000"))
    };
    Ok((p(w)?, p(h)?))
}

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

fn read_curve(dir: &Path) -> anyhow::Result<Curve> {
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

pub fn run(args: PlotArgs) -> anyhow::Result<()> {
    let curves = args
        .runs
        .iter()
        .map(|d| read_curve(d))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut levels: Vec<env::Level> = match args.level {
        Some(l) => vec![l],
        None => curves
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.level))
            .collect(),
    };
    // In the order the runs evaluate them (the config's `eval.levels`, e.g. easy, medium, hard).
    let mut seen = std::collections::HashSet::new();
    levels.retain(|l| seen.insert(*l));
    if levels.iter().all(|l| {
        !curves
            .iter()
            .any(|c| c.points.iter().any(|p| p.level == *l))
    }) {
        bail!("no run has evaluations on the requested level");
    }
    draw_curves(&args.out, args.size, &levels, &curves, args.no_sl)?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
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
