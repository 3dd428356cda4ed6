//! `hwr movie`: test episodes of a trained policy as an animated GIF.

use std::path::PathBuf;

use anyhow::bail;
use clap::Args;
use env::Level;
use hwr::offline::{self, Workspaces};

/// Flags of `hwr movie`.
#[derive(Args, Debug)]
#[command(after_long_help = "\
Flies the first --count test episodes of --level (the evaluator's episodes: eval.seed and the
[world] settings of the config) with the policy, deterministic, and draws them one after another
into an animated GIF: the workspace, the goal, the robot's disk and the path so far, one frame a
step (steps + 1 frames an episode), the last frame with the outcome and the two straight-line
verdicts (the report's box test and the physical one).

Examples:
  hwr movie --policy results/report/medium-rp/policy.safetensors --level hard --count 3 --out rp.gif
  hwr movie --checkpoint runs/empty-sl --level medium --count 4 --out sl.gif --stale-position")]
pub struct MovieArgs {
    /// A shipped policy file (e.g. results/<campaign>/<run>/policy.safetensors).
    #[arg(long, value_name = "FILE", conflicts_with = "checkpoint")]
    pub policy: Option<PathBuf>,
    /// A learner checkpoint, a checkpoints/ folder or a run folder (its newest checkpoint).
    #[arg(long, value_name = "DIR")]
    pub checkpoint: Option<PathBuf>,
    /// The experiment's TOML file [default: the config.toml beside or above the source].
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Test level: empty, train, medium, easy or hard.
    #[arg(long)]
    pub level: Level,
    /// Episodes to draw (the first of the test episodes).
    #[arg(long, default_value_t = 3)]
    pub count: usize,
    /// The authors' test loop (the policy acts on its position of one step earlier).
    #[arg(long)]
    pub stale_position: bool,
    /// Milliseconds between frames.
    #[arg(long, default_value_t = 150)]
    pub frame_ms: u32,
    /// Frame width in pixels, 200 to 1600 (the height follows: 13 to 14). A GIF keeps every frame
    /// whole, so its size grows with the area: about 7.5 KB a frame at 520.
    #[arg(long, default_value_t = 520)]
    pub width: u32,
    /// Output GIF.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: MovieArgs) -> anyhow::Result<()> {
    if args.count == 0 || args.count > 100 {
        bail!("--count must be 1 to 100, got {}", args.count);
    }
    if args.frame_ms < 10 {
        bail!("--frame-ms must be at least 10 (GIF delays are in hundredths of a second)");
    }
    if !(200..=1600).contains(&args.width) {
        bail!("--width must be 200 to 1600 pixels, got {}", args.width);
    }
    crate::cmd::world::check_out_path(&args.out)?;
    let req = offline::Request {
        source: offline::Source::from_flags(args.checkpoint.as_deref(), args.policy.as_deref())?,
        config: args.config.clone(),
        level: args.level,
        episodes: Some(args.count),
        sigma: 0.0,
        workspaces: Workspaces::Test,
        latents_of: None,
        stale_position: args.stale_position,
    };
    let o = offline::evaluate(&req)?;
    let yes = |b: bool| if b { "yes" } else { "no" };
    let frames: Vec<Vec<lab::render::Panel>> = o
        .episodes
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let verdict = format!(
                " (SL box {}, physical {})",
                yes(e.sl_box),
                yes(e.sl_physical)
            );
            lab::render::movie_frames(&e.episode, &format!("{} {i}", args.level), &verdict)
        })
        .collect();
    let size = (args.width, args.width * 14 / 13);
    let n = lab::render::render_gif(&args.out, &frames, size, args.frame_ms)?;
    println!(
        "{} episodes ({} goals), {n} frames written to {}",
        o.episodes.len(),
        o.episodes.iter().filter(|e| e.episode.is_success()).count(),
        args.out.display()
    );
    Ok(())
}
