//! `hwr plot`: learning curves (success rate against learner updates) from run folders, like the
//! report's Fig. 6/7. Several runs on one plot compare strategies. `--no-sl` adds, dashed, the
//! success on the episodes the report's box test calls straight-line infeasible. The curves are
//! read and drawn by `lab::plot`.

use std::path::PathBuf;

use anyhow::bail;
use clap::Args;
use lab::plot::{draw_curves, read_curve};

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
