//! `hwr render`: a generated workspace, or an episode and its relabeled copy, drawn into a PNG.

use std::path::PathBuf;

use anyhow::bail;
use clap::Args;
use env::measure::stream;
use env::relabel::mean_turn_angle;
use env::{Env, Episode, Level, Policy, run_episode};
use serde::Serialize;

use lab::render::{Panel, render_panels};

use super::{check_out_path, parse_line, read_lines};

#[derive(Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["level", "episodes"])))]
pub struct RenderArgs {
    /// Draw a generated workspace of this level (with --seed), with a start, goal and the
    /// straight-line path.
    #[arg(long, conflicts_with = "episodes")]
    pub level: Option<Level>,
    /// Workspace seed (with --level); the start and goal are drawn from it too.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Policy for the path drawn with --level: straight or random.
    #[arg(long, default_value = "straight")]
    pub policy: Policy,
    /// Draw an episode from this JSONL file (with --index). An original and its relabeled copy
    /// are drawn side by side.
    #[arg(long, requires = "index")]
    pub episodes: Option<PathBuf>,
    /// Line of --episodes to draw (0-based): an original (with its relabeled copy on the next
    /// line, if any) or a relabeled line (with its original).
    #[arg(long, requires = "episodes")]
    pub index: Option<usize>,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Print one JSON object describing what was drawn on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct Rendered {
    out: String,
    panels: Vec<String>,
}

fn title(ep: &Episode, what: &str) -> String {
    let mut t = format!("{what}: {}, {} steps, {}", ep.level, ep.len(), ep.outcome);
    if ep.strategy.is_none() {
        t.push_str(&format!(
            ", mean turn {:.2} rad",
            mean_turn_angle(&ep.actions)
        ));
    }
    t
}

pub fn render(args: RenderArgs) -> anyhow::Result<()> {
    check_out_path(&args.out)?;
    let episodes: Vec<(Episode, String)> = match (&args.level, &args.episodes, args.index) {
        (Some(level), _, _) => {
            let ws = level.generate(args.seed);
            let mut rng = stream(args.seed, 1);
            let mut env = Env::in_workspace(&ws, &mut rng)?;
            let ep = run_episode(&mut env, |e| args.policy.act(e, &mut rng))?;
            let t = format!(
                "{level} seed {}: {} {} steps, {}",
                args.seed,
                args.policy,
                ep.len(),
                ep.outcome
            );
            vec![(ep, t)]
        }
        (None, Some(path), Some(i)) => {
            let lines = read_lines(path)?;
            if i >= lines.len() {
                bail!(
                    "--index {i} is past the end of {} ({} lines)",
                    path.display(),
                    lines.len()
                );
            }
            let ep = parse_line(&lines, i, path)?;
            if let Some(j) = ep.relabeled_from {
                let j = j as usize;
                if j >= lines.len() {
                    bail!("line {i} says it was relabeled from line {j}, which does not exist");
                }
                let orig = parse_line(&lines, j, path)?;
                let t = title(&orig, &format!("original (line {j})"));
                let rt = format!(
                    "{} (line {i}): {} steps, {}",
                    ep.strategy.map_or("relabeled".into(), |s| s.to_string()),
                    ep.len(),
                    ep.outcome
                );
                vec![(orig, t), (ep, rt)]
            } else {
                let next = (i + 1 < lines.len())
                    .then(|| parse_line(&lines, i + 1, path))
                    .transpose()?;
                let t = title(&ep, &format!("line {i}"));
                match next {
                    Some(r) if r.relabeled_from == Some(i as u64) => {
                        let rt = format!(
                            "{} (line {}): {} steps, {}",
                            r.strategy.map_or("relabeled".into(), |s| s.to_string()),
                            i + 1,
                            r.len(),
                            r.outcome
                        );
                        vec![(ep, t), (r, rt)]
                    }
                    _ => vec![(ep, t)],
                }
            }
        }
        _ => bail!("give either --level (with --seed) or --episodes with --index"),
    };
    let panels: Vec<Panel> = episodes
        .iter()
        .map(|(ep, t)| Panel {
            title: t.clone(),
            grid: &ep.grid,
            start: ep.start,
            goal: ep.goal,
            path: &ep.positions,
            outcome: Some(ep.outcome),
        })
        .collect();
    render_panels(&args.out, &panels, (520, 560))?;
    let r = Rendered {
        out: args.out.display().to_string(),
        panels: episodes.into_iter().map(|(_, t)| t).collect(),
    };
    if args.json {
        return crate::cmd::print_json(&r);
    }
    for p in &r.panels {
        println!("{p}");
    }
    println!("written to {}", r.out);
    Ok(())
}
