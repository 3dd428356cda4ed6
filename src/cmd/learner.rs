//! `hwr learner`: the learner role as its own process. How a run ends is in `roles.rs`.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use hwr::files::write_json;
use replay_client::ReplayClient;
use tokio::sync::watch;

use crate::cmd::roles::{
    ClientFlags, ConnectFlags, ExperimentFlags, HealthFlag, ReplayFlag, ServerFlags, bind,
    client_security, connect_peer, spawn_health, stop_on_signal, unless_stopped,
};

/// Flags of `hwr learner`.
#[derive(Args, Debug)]
#[command(after_long_help = "\
The learner samples from the replay server, runs DDPG updates and serves WatchWeights, GetStatus
and ReportEvaluation. After learner.total_updates it publishes its final weights, reports
`finished` and keeps serving until SIGTERM/Ctrl-C, so that the evaluator and actors can still
fetch the final weights; then it writes a final checkpoint and exits 0.

Writes metrics.jsonl, checkpoints/step-*/ and learner.json (its summary) into --checkpoint-dir
(default <run-dir>/learner, as `hwr train` does).

Example:
  hwr learner --config configs/empty-sl.toml --listen 0.0.0.0:50052 \\
    --replay https://replay:50051 --tls-ca ca.pem --tls-cert learner.pem --tls-key learner.key \\
    --token-file token")]
pub struct LearnerArgs {
    #[command(flatten)]
    pub experiment: ExperimentFlags,
    /// Where to serve gRPC (WatchWeights, GetStatus, ReportEvaluation, health).
    #[arg(
        long,
        value_name = "ADDR",
        env = "HWR_LISTEN",
        default_value = "127.0.0.1:50052"
    )]
    pub listen: String,
    #[command(flatten)]
    pub health: HealthFlag,
    #[command(flatten)]
    pub replay: ReplayFlag,
    /// The learner's state folder: metrics.jsonl, checkpoints/, learner.json
    /// [default: <run-dir>/learner].
    #[arg(long, value_name = "DIR", env = "HWR_CHECKPOINT_DIR")]
    pub checkpoint_dir: Option<PathBuf>,
    /// Continue from the newest complete checkpoint in the state folder, if there is one.
    #[arg(long, env = "HWR_RESUME")]
    pub resume: bool,
    /// Override learner.total_updates.
    #[arg(long, value_name = "N")]
    pub total_updates: Option<u64>,
    #[command(flatten)]
    pub server: ServerFlags,
    #[command(flatten)]
    pub client: ClientFlags,
    #[command(flatten)]
    pub connect: ConnectFlags,
}

pub fn run_learner(args: LearnerArgs) -> anyhow::Result<()> {
    let (mut cfg, run_dir) = args.experiment.load()?;
    if let Some(n) = args.total_updates {
        cfg.learner.total_updates = n;
        cfg.validate()
            .map_err(anyhow::Error::msg)
            .context("--total-updates")?;
    }
    let dir = args
        .checkpoint_dir
        .clone()
        .unwrap_or_else(|| run_dir.join("learner"));
    let server_sec = args.server.security()?;
    let identity = args
        .server
        .tls_cert
        .as_deref()
        .zip(args.server.tls_key.as_deref());
    let client_sec = client_security(&args.client, args.server.token_file.as_deref(), identity)?;
    hwr::runtime()?.block_on(async move {
        let stop = stop_on_signal()?;
        let on = bind("--listen", &args.listen).await?;
        let state = learner::LearnerState::new()
            .with_levels(cfg.eval.levels.iter().map(|l| l.name()));
        let endpoint = std::sync::Arc::new(learner::LearnerEndpoint::new(state.clone()).await);
        let health_task =
            spawn_health(args.health.addr.as_deref(), endpoint.health_service(), stop.clone()).await?;
        let (serve_stop_tx, serve_stop_rx) = watch::channel(false);
        let server = tokio::spawn({
            let (endpoint, rx) = (endpoint.clone(), serve_stop_rx);
            async move { endpoint.serve(on, &server_sec, transport::triggered(rx)).await }
        });

        let connecting = connect_peer("--replay", &args.replay.url, &client_sec, &args.connect);
        let Some(replay) = unless_stopped(connecting, &stop).await else {
            return Ok(());
        };
        let replay = replay?;
        let replay = ReplayClient::new(replay);
        endpoint.ready().await;
        tracing::info!(dir = %dir.display(), total_updates = cfg.learner.total_updates, "learner running");

        let summary = learner::run(
            cfg.learner.clone(),
            cfg.ddpg.clone(),
            replay,
            state.clone(),
            learner::train::RunOptions {
                dir: dir.clone(),
                resume: args.resume,
                events: Some(tensorboard::role_dir(&run_dir, "learner")),
            },
            transport::triggered(stop.clone()),
        )
        .await;
        let summary = match summary {
            Ok(s) => s,
            Err(e) => {
                let _ = serve_stop_tx.send(true);
                return Err(e).context("the learner failed");
            }
        };
        write_json(&dir.join("learner.json"), &summary)?;
        tracing::info!(step = summary.learner_step, updates_per_s = format!("{:.1}", summary.updates_per_s),
            finished = summary.finished, "learner done with its updates");
        if summary.finished && !*stop.borrow() {
            tracing::info!("final weights published; serving them until SIGTERM/Ctrl-C");
            transport::triggered(stop.clone()).await;
        }
        let _ = serve_stop_tx.send(true);
        match server.await {
            Ok(r) => r.context("serving the learner")?,
            Err(e) => bail!("the learner's server task failed: {e}"),
        }
        if let Some(h) = health_task {
            let _ = h.await;
        }
        Ok(())
    })
}
