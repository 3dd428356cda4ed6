//! `hwr plot`: learning curves (success rate against learner updates) from run folders, like the
//! report's Fig. 6/7. Several runs on one plot compare strategies.

use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow, bail};
use clap::Args;
use plotters::prelude::*;

use crate::render::{FONT, png_root};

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

/// One curve per level: (level, learner step, success fraction).
pub struct Curve {
    /// Legend text; `None` leaves the curve out of the legend (e.g. a further seed).
    pub label: Option<String>,
    /// `None`: the next colour of plotters' palette.
    pub color: Option<RGBColor>,
    pub points: Vec<(env::Level, u64, f64)>,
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
            points.push((l.level, e.learner_step, l.success));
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
            .flat_map(|c| c.points.iter().map(|p| p.0))
            .collect(),
    };
    levels.sort_by_key(|l| l.name());
    levels.dedup();
    if levels
        .iter()
        .all(|l| !curves.iter().any(|c| c.points.iter().any(|p| p.0 == *l)))
    {
        bail!("no run has evaluations on the requested level");
    }
    draw_curves(&args.out, args.size, &levels, &curves)?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

/// Draws `curves` into a PNG at `out`, one panel of `size` per level (success % against
/// learner updates). `hwr plot` and `hwr campaign report` (Fig. 6/7) draw with it.
pub fn draw_curves(
    out: &Path,
    size: (u32, u32),
    levels: &[env::Level],
    curves: &[Curve],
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
        .flat_map(|c| c.points.iter().map(|p| p.1))
        .max()
        .unwrap_or(1)
        .max(1);
    let err = |e: &dyn std::fmt::Display| anyhow!("drawing {}: {e}", out.display());
    for (panel, level) in panels.iter().zip(levels) {
        let mut chart = ChartBuilder::on(panel)
            .caption(
                format!("success on {} test workspaces", level.name()),
                (FONT, 20),
            )
            .margin(12)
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
            let pts: Vec<(u64, f64)> = c
                .points
                .iter()
                .filter(|p| p.0 == *level)
                .map(|p| (p.1, 100.0 * p.2))
                .collect();
            if pts.is_empty() {
                continue;
            }
            let line = chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                .map_err(|e| err(&e))?;
            if let Some(label) = &c.label {
                line.label(label.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
            }
            chart
                .draw_series(pts.into_iter().map(|p| Circle::new(p, 3, color.filled())))
                .map_err(|e| err(&e))?;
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
