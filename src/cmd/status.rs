//! `hwr status`: a peek at a running replay server (its tables' counters) and learner (its
//! step, progress and latest evaluation).
use anyhow::{Context, bail};
use clap::Args;
use learner_client::LearnerClient;
use replay_client::ReplayClient;
use serde::Serialize;

use crate::cmd::roles::PeerFlags;

/// Flags of `hwr status`.
#[derive(Args, Debug)]
pub struct StatusArgs {
    /// The replay server's URL; its tables' counters (Info).
    #[arg(long, value_name = "URL", env = "HWR_REPLAY")]
    pub replay: Option<String>,
    /// The learner's URL; its step, progress and latest evaluation (GetStatus).
    #[arg(long, value_name = "URL", env = "HWR_LEARNER")]
    pub learner: Option<String>,
    #[command(flatten)]
    pub peers: PeerFlags,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize, Default)]
struct StatusOut {
    #[serde(skip_serializing_if = "Option::is_none")]
    replay: Option<Vec<TableOut>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    learner: Option<LearnerOut>,
}

#[derive(Serialize)]
struct TableOut {
    name: String,
    size: u64,
    capacity: u64,
    inserted_real: u64,
    inserted_hindsight: u64,
    sampled: u64,
}

#[derive(Serialize)]
struct LearnerOut {
    learner_step: u64,
    target_updates: u64,
    weights_version: u64,
    finished: bool,
    updates_per_s: f64,
    latest_success: Option<Vec<(String, f64)>>,
}

pub fn run_status(args: StatusArgs) -> anyhow::Result<()> {
    if args.replay.is_none() && args.learner.is_none() {
        bail!("give --replay URL and/or --learner URL");
    }
    let sec = args.peers.security()?;
    let out = hwr::runtime()?.block_on(async {
        let mut out = StatusOut::default();
        if let Some(url) = &args.replay {
            let ch = args.peers.connect("--replay", url, &sec).await?;
            let tables = ReplayClient::new(ch)
                .info(None)
                .await
                .with_context(|| format!("Info from {url}"))?;
            out.replay = Some(
                tables
                    .into_iter()
                    .map(|t| TableOut {
                        name: t.name,
                        size: t.size,
                        capacity: t.capacity,
                        inserted_real: t.inserted_real,
                        inserted_hindsight: t.inserted_hindsight,
                        sampled: t.sampled,
                    })
                    .collect(),
            );
        }
        if let Some(url) = &args.learner {
            let ch = args.peers.connect("--learner", url, &sec).await?;
            let s = LearnerClient::new(ch)
                .status()
                .await
                .with_context(|| format!("GetStatus from {url}"))?;
            out.learner = Some(LearnerOut {
                learner_step: s.learner_step,
                target_updates: s.target_updates,
                weights_version: s.weights_version,
                finished: s.finished,
                updates_per_s: s.updates_per_s,
                latest_success: s
                    .latest_evaluation
                    .map(|e| e.levels.into_iter().map(|l| (l.level, l.success)).collect()),
            });
        }
        anyhow::Ok(out)
    })?;
    if args.json {
        return crate::cmd::print_json(&out);
    }
    if let Some(tables) = &out.replay {
        for t in tables {
            println!(
                "replay table {}: {} / {} stored, {} real + {} hindsight inserted, {} sampled",
                t.name, t.size, t.capacity, t.inserted_real, t.inserted_hindsight, t.sampled
            );
        }
    }
    if let Some(l) = &out.learner {
        println!(
            "learner: step {} / {}{}, weights v{}, {:.1} updates/s",
            l.learner_step,
            l.target_updates,
            if l.finished { " (finished)" } else { "" },
            l.weights_version,
            l.updates_per_s
        );
        if let Some(s) = &l.latest_success {
            let parts: Vec<String> = s
                .iter()
                .map(|(n, v)| format!("{n} {:.1}%", 100.0 * v))
                .collect();
            println!("latest evaluation: {}", parts.join(", "));
        }
    }
    Ok(())
}
