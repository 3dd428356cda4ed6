//! Helpers shared by the whole-system tests: in-memory replay and learner services, channels.

#![allow(dead_code)]

use std::sync::Arc;

use replay_server::{ReplayConfig, ReplayServer};
use tokio::sync::watch;
use transport::{ClientSecurity, ConnectOptions, Listen, ServerSecurity, Target};

/// A replay server on an in-memory listener; it serves until the sender is set to true.
pub async fn in_memory_replay(
    cfg: ReplayConfig,
) -> (
    Arc<ReplayServer>,
    transport::InMemoryConnector,
    watch::Sender<bool>,
) {
    let server = Arc::new(ReplayServer::new(cfg).await.unwrap());
    let (listener, connector) = transport::in_memory();
    let (stop_tx, mut stop_rx) = watch::channel(false);
    let routes = server.routes();
    tokio::spawn(async move {
        let stop = async move {
            let _ = stop_rx.wait_for(|v| *v).await;
        };
        transport::serve(
            routes,
            Listen::InMemory(listener),
            &ServerSecurity::insecure(),
            stop,
        )
        .await
    });
    (server, connector, stop_tx)
}

/// A learner service that never publishes weights: actors connected to it act randomly, as in
/// the warm-up.
pub fn silent_learner() -> transport::InMemoryConnector {
    let state = learner::LearnerState::new();
    let (listener, connector) = transport::in_memory();
    let routes = learner::routes(state);
    tokio::spawn(async move {
        transport::serve(
            routes,
            Listen::InMemory(listener),
            &ServerSecurity::insecure(),
            std::future::pending(),
        )
        .await
    });
    connector
}

pub async fn channel(c: &transport::InMemoryConnector) -> transport::AuthChannel {
    transport::connect(
        Target::InMemory(c.clone()),
        &ClientSecurity::insecure(),
        ConnectOptions::default(),
    )
    .await
    .unwrap()
}

/// Trains a tiny CAE (64 workspaces, one epoch) into `dir/cae.safetensors` with the `hwr`
/// binary, for tests that start real processes.
pub fn tiny_cae(dir: &std::path::Path) -> std::path::PathBuf {
    let out = dir.join("cae.safetensors");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_hwr"))
        .args(["cae", "train", "--workspaces", "64", "--epochs", "1"])
        .args(["--batch", "32", "--threads", "1", "--out"])
        .arg(&out)
        .output()
        .expect("run hwr cae train");
    assert!(
        o.status.success(),
        "hwr cae train failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    out
}
