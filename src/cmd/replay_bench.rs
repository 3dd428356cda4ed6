//! `hwr bench replay`: the replay server's insert and sample throughput over loopback TCP, with
//! Reverb's quoted figures beside ours (`replay_server::bench` measures; this file prints).

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use replay_server::config::parse_duration;

/// `hwr bench replay`: a real server and clients over loopback TCP in this process.
#[derive(Args, Debug)]
pub struct BenchReplayArgs {
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Transitions to insert (the table's capacity, so the RSS figure is at this fill).
    #[arg(long, default_value_t = 1_000_000)]
    pub transitions: usize,
    /// Concurrent insert streams, each on its own connection (actors).
    #[arg(long, default_value_t = 4)]
    pub streams: usize,
    /// Transitions per insert batch (one episode).
    #[arg(long, default_value_t = 50)]
    pub episode: usize,
    /// Unacknowledged batches each insert stream keeps in flight.
    #[arg(long, default_value_t = 16)]
    pub window: usize,
    /// Sample batch size.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Concurrent sample streams, each on its own connection (learners / loader threads).
    #[arg(long, default_value_t = 2)]
    pub sample_streams: usize,
    /// Batches each sample stream keeps in flight.
    #[arg(long, default_value_t = 8)]
    pub in_flight: usize,
    /// How long to measure sampling.
    #[arg(long, default_value = "3s", value_parser = parse_duration)]
    pub sample_for: Duration,
    #[arg(long, default_value_t = 20)]
    pub obs_dim: usize,
    #[arg(long, default_value_t = 2)]
    pub act_dim: usize,
    /// Insert rounds, each once with the write-ahead log on and once off; medians are printed.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Folder for the log-on runs' logs (a temporary folder inside, removed afterwards)
    /// [default: the system's temporary folder]. Put it on the disk the server would use.
    #[arg(long, value_name = "DIR")]
    pub wal_dir: Option<PathBuf>,
}

/// Reverb's figures through its Python client, measured earlier on this machine and quoted from
/// issue 5. They are the peer's numbers, not a result of this run.
const REVERB_INSERT_PER_S: f64 = 6_000.0;
const REVERB_SAMPLE_PER_S: f64 = 22_000.0;
const PEER: &str =
    "Reverb via its Python client on this machine, quoted from issue 5 (not measured by this run)";

#[derive(serde::Serialize)]
struct BenchReplayOutput {
    #[serde(flatten)]
    ours: replay_server::bench::BenchReport,
    reverb_insert_per_s: f64,
    reverb_sample_per_s: f64,
    peer: &'static str,
}

pub fn run(args: BenchReplayArgs) -> anyhow::Result<()> {
    let opts = replay_server::bench::BenchOptions {
        transitions: args.transitions,
        streams: args.streams,
        episode: args.episode,
        window: args.window,
        batch: args.batch,
        sample_streams: args.sample_streams,
        in_flight: args.in_flight,
        sample_for: args.sample_for,
        obs_dim: args.obs_dim,
        act_dim: args.act_dim,
        rounds: args.rounds,
        wal_dir: args.wal_dir,
    };
    let ours = hwr::runtime()?.block_on(replay_server::bench::run(opts))?;
    let result = BenchReplayOutput {
        ours,
        reverb_insert_per_s: REVERB_INSERT_PER_S,
        reverb_sample_per_s: REVERB_SAMPLE_PER_S,
        peer: PEER,
    };
    if args.json {
        return crate::cmd::print_json(&result);
    }
    let (r, o) = (&result.ours, &result);
    println!(
        "replay server over loopback TCP ({} insert streams x {}-transition episodes, {} sample streams x batch {} x {} in flight)",
        r.streams, r.episode, r.sample_streams, r.batch, r.in_flight
    );
    println!(
        "{:<28}{:>16}{:>16}{:>12}",
        "", "hwr", "Reverb (peer)", "goal"
    );
    println!(
        "{:<28}{:>16.0}{:>16.0}{:>12}",
        "inserted transitions/s", r.insert_per_s, o.reverb_insert_per_s, ">= 1000000"
    );
    println!(
        "{:<28}{:>16.0}{:>16}{:>12}",
        "  same, log off", r.insert_per_s_no_wal, "", ""
    );
    println!(
        "{:<28}{:>16.0}{:>16.0}{:>12}",
        "sampled transitions/s", r.sample_per_s, o.reverb_sample_per_s, ">= 1000000"
    );
    println!(
        "{:<28}{:>16}{:>16}{:>12}",
        format!("RSS MB at {} stored", r.transitions),
        r.rss_mb_at_1m.map_or("n/a".into(), |v| format!("{v:.0}")),
        "",
        "<= 300"
    );
    let runs = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.0}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!(
        "(inserts: medians of {} rounds; log on: {}; log off: {}. Log on = acknowledged only once \
         fsynced, in {}: {:.0} batches per fsync on average (group commit), {:.1} log bytes per \
         transition. Batches are actor-shaped: a failed episode and its hindsight copy.)",
        r.rounds,
        runs(&r.insert_per_s_runs),
        runs(&r.insert_per_s_no_wal_runs),
        r.wal_dir,
        r.batches_per_fsync,
        r.wal_bytes_per_transition
    );
    println!(
        "(RSS before the server started: {} MB, so the server added {} MB; table payload {:.0} MB. \
         Peer: {})",
        r.rss_mb_before_server
            .map_or("n/a".into(), |v| format!("{v:.0}")),
        r.rss_mb_growth.map_or("n/a".into(), |v| format!("{v:.0}")),
        r.table_mb,
        o.peer
    );
    Ok(())
}
