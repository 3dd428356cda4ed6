//! Drawing with plotters, into PNG files.
//!
//! Layout: [`init_fonts`] registers the bundled DejaVu Sans (`assets/fonts`, plotters' `ab_glyph`
//! backend: no system fontconfig/freetype) as [`FONT`]; [`png_root`] opens a white PNG drawing
//! area; [`draw_episode`] draws one workspace panel like the report's Fig. 1 (obstacles, walls,
//! robot disk, goal, path) into any drawing area; [`render_panels`] puts panels side by side in
//! one PNG (Fig. 4: original and relabeled). Other plots (learning curves) reuse `init_fonts`
//! and `png_root`.

use std::path::Path;
use std::sync::OnceLock;

use anyhow::{Context, anyhow};
use env::grid::SIZE;
use env::{Grid, Outcome};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

/// The family name every drawing uses.
pub const FONT: &str = "sans-serif";
static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Registers the bundled font as [`FONT`] (normal and bold). Safe to call many times.
pub fn init_fonts() -> anyhow::Result<()> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        for style in [FontStyle::Normal, FontStyle::Bold] {
            plotters::style::register_font(FONT, style, DEJAVU_SANS)
                .map_err(|_| "the bundled DejaVu Sans font could not be read".to_string())?;
        }
        Ok(())
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

/// A white PNG drawing area of `size` pixels that is written to `path` when dropped or
/// `present`ed. Registers the fonts first.
pub fn png_root(
    path: &Path,
    size: (u32, u32),
) -> anyhow::Result<DrawingArea<BitMapBackend<'_>, Shift>> {
    init_fonts()?;
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("drawing: {e}"))?;
    Ok(root)
}

/// One panel: a workspace with a start, a goal and, optionally, a path.
pub struct Panel<'a> {
    pub title: String,
    pub grid: &'a Grid,
    pub start: [f64; 2],
    pub goal: [f64; 2],
    /// Start first, one position per step.
    pub path: &'a [[f64; 2]],
    pub outcome: Option<Outcome>,
}

const BACKGROUND: RGBColor = RGBColor(20, 24, 48);
const OBSTACLE: RGBColor = RGBColor(135, 206, 250);
const WALL: RGBColor = RGBColor(90, 90, 100);
const GOAL: RGBColor = RGBColor(60, 200, 80);
const PATH: RGBColor = RGBColor(255, 170, 40);
const HIT: RGBColor = RGBColor(240, 60, 60);

fn disk(c: [f64; 2], r: f64) -> Vec<(f64, f64)> {
    (0..48)
        .map(|i| {
            let t = i as f64 / 48.0 * std::f64::consts::TAU;
            (c[0] + r * t.cos(), c[1] + r * t.sin())
        })
        .collect()
}

/// Draws one panel into `area`. The view is the grid plus one ring of wall cells; y grows
/// downwards, so row 0 of `grid[y][x]` is at the top, as in an image.
pub fn draw_episode<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing: {e}");
    let lo = -1.5;
    let hi = SIZE as f64 + 0.5;
    // 18 px, or smaller where the title would not fit the width (a glyph is about 0.55 em).
    let width = f64::from(area.dim_in_pixel().0);
    let chars = panel.title.chars().count().max(1) as f64;
    let font_px = (width * 0.95 / (0.55 * chars)).clamp(8.0, 18.0);
    let chart = ChartBuilder::on(area)
        .caption(&panel.title, (FONT, font_px))
        .margin(8)
        .build_cartesian_2d(lo..hi, hi..lo)
        .map_err(err)?;
    let plot = chart.plotting_area();
    plot.fill(&WALL).map_err(err)?;
    plot.draw(&Rectangle::new(
        [(-0.5, -0.5), (SIZE as f64 - 0.5, SIZE as f64 - 0.5)],
        BACKGROUND.filled(),
    ))
    .map_err(err)?;
    for y in 0..SIZE {
        for x in 0..SIZE {
            if panel.grid.get(x, y) {
                let (x, y) = (x as f64, y as f64);
                plot.draw(&Rectangle::new(
                    [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)],
                    OBSTACLE.filled(),
                ))
                .map_err(err)?;
            }
        }
    }
    // Goal region (‖p − g‖ ≤ 1) and the robot's disk (radius 1) at the start.
    plot.draw(&Polygon::new(disk(panel.goal, 1.0), GOAL.filled()))
        .map_err(err)?;
    plot.draw(&Polygon::new(disk(panel.start, 1.0), WHITE.filled()))
        .map_err(err)?;
    if panel.path.len() > 1 {
        let pts: Vec<(f64, f64)> = panel.path.iter().map(|p| (p[0], p[1])).collect();
        plot.draw(&PathElement::new(pts.clone(), PATH.stroke_width(2)))
            .map_err(err)?;
        for p in &pts[1..] {
            plot.draw(&Circle::new(*p, 2, PATH.filled())).map_err(err)?;
        }
        let last = *panel.path.last().unwrap_or(&panel.start);
        let colour = match panel.outcome {
            Some(Outcome::Collision | Outcome::Wall) => HIT,
            Some(Outcome::Goal) => GOAL,
            _ => WHITE,
        };
        let mut ring = disk(last, 1.0);
        ring.push(ring[0]);
        plot.draw(&PathElement::new(ring, colour.stroke_width(2)))
            .map_err(err)?;
    }
    Ok(())
}

/// Draws `panels` side by side into one PNG at `path`, each `panel_size` pixels.
pub fn render_panels(path: &Path, panels: &[Panel], panel_size: (u32, u32)) -> anyhow::Result<()> {
    let n = panels.len().max(1);
    let root = png_root(path, (panel_size.0 * n as u32, panel_size.1))?;
    let areas = root.split_evenly((1, n));
    for (area, panel) in areas.iter().zip(panels) {
        draw_episode(area, panel)?;
    }
    root.present()
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))
        .with_context(|| format!("rendering {}", path.display()))?;
    Ok(())
}

/// The frames of a rollout movie of `ep`: one per position (steps + 1), each the workspace, the
/// goal, the path so far and the robot's disk where it is; the last one shows the outcome.
/// `caption` heads every frame; the last frame's title ends with `verdict`.
pub fn movie_frames<'a>(ep: &'a env::Episode, caption: &str, verdict: &str) -> Vec<Panel<'a>> {
    let n = ep.positions.len();
    (0..n)
        .map(|k| {
            let last = k + 1 == n;
            Panel {
                title: if last {
                    format!(
                        "{caption}: {} after {} steps{verdict}",
                        ep.outcome,
                        ep.len()
                    )
                } else {
                    format!("{caption}: step {k}/{}", ep.len())
                },
                grid: &ep.grid,
                start: ep.start,
                goal: ep.goal,
                path: &ep.positions[..=k],
                outcome: last.then_some(ep.outcome),
            }
        })
        .collect()
}

/// Writes the episodes' frames ([`movie_frames`]) one after another as an animated GIF at
/// `path`, each `size` pixels, `delay_ms` apart. Returns the number of frames written.
pub fn render_gif(
    path: &Path,
    episodes: &[Vec<Panel>],
    size: (u32, u32),
    delay_ms: u32,
) -> anyhow::Result<usize> {
    init_fonts()?;
    let root = BitMapBackend::gif(path, size, delay_ms)
        .map_err(|e| anyhow!("creating {}: {e}", path.display()))?
        .into_drawing_area();
    let err = |e: DrawingAreaErrorKind<_>| anyhow!("writing {}: {e:?}", path.display());
    let mut frames = 0;
    for frames_of_one in episodes {
        for panel in frames_of_one {
            root.fill(&WHITE).map_err(err)?;
            draw_episode(&root, panel)?;
            root.present().map_err(err)?;
            frames += 1;
        }
    }
    Ok(frames)
}

/// Rows of (original | the CAE's reconstruction probability) for `hwr cae eval --render`, like
/// the report's Fig. 2.
pub fn reconstructions(
    cae: &model::Cae,
    rows: &[(&str, env::Grid)],
    path: &std::path::Path,
) -> anyhow::Result<()> {
    use plotters::prelude::*;
    let grids: Vec<env::Grid> = rows.iter().map(|r| r.1).collect();
    let probs = cae.reconstruct(&grids)?;
    let probs: Vec<f32> = Vec::<f32>::try_from(&probs.reshape([-1]))?;
    let (cell, pad, label) = (6i32, 12i32, 120i32);
    let side = 32 * cell;
    let width = (label + 2 * side + 3 * pad) as u32;
    let height = (rows.len() as i32 * (side + pad) + pad + 20) as u32;
    let root = png_root(path, (width, height))?;
    let font = (FONT, 16).into_font();
    let err = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("drawing: {e:?}");
    root.draw(&Text::new("original", (label + pad, 4), font.clone()))
        .map_err(err)?;
    root.draw(&Text::new(
        "reconstruction",
        (label + 2 * pad + side, 4),
        font.clone(),
    ))
    .map_err(err)?;
    for (r, (name, grid)) in rows.iter().enumerate() {
        let y0 = 20 + pad + r as i32 * (side + pad);
        root.draw(&Text::new(
            name.to_string(),
            (8, y0 + side / 2),
            font.clone(),
        ))
        .map_err(err)?;
        for y in 0..32 {
            for x in 0..32 {
                let v = if grid.get(x, y) { 0u8 } else { 255 };
                let p = probs[r * 1024 + y * 32 + x];
                let q = (255.0 * (1.0 - p.clamp(0.0, 1.0))) as u8;
                for (k, shade) in [(0, v), (1, q)] {
                    let x0 = label + pad + k * (side + pad) + x as i32 * cell;
                    let yy = y0 + y as i32 * cell;
                    root.draw(&Rectangle::new(
                        [(x0, yy), (x0 + cell, yy + cell)],
                        RGBColor(shade, shade, shade).filled(),
                    ))
                    .map_err(err)?;
                }
            }
        }
        for k in 0..2 {
            let x0 = label + pad + k * (side + pad);
            root.draw(&Rectangle::new(
                [(x0 - 1, y0 - 1), (x0 + side + 1, y0 + side + 1)],
                RGBColor(120, 120, 120).stroke_width(1),
            ))
            .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}
