//! Following the learner's weight broadcast in the background.

use std::time::Duration;

use proto::learner::v1::WatchWeightsRequest;
use proto::learner::v1::learner_client::LearnerClient;
use tokio::sync::watch;
use transport::{AuthChannel, Backoff, BackoffConfig};

/// The newest weights seen: version, learner step and `model::Policy` bytes.
#[derive(Clone, Debug)]
pub struct WeightsUpdate {
    pub version: u64,
    pub learner_step: u64,
    pub actor: bytes::Bytes,
}

/// Largest weights message accepted.
pub const MAX_WEIGHTS_BYTES: usize = 16 * 1024 * 1024;

/// Watches the learner's weights until `stop` turns true, reconnecting with capped backoff when
/// the stream breaks, and asking only for versions newer than the one it holds. Each new
/// version replaces the previous one in `tx`: readers always see the newest.
pub async fn watch_weights(
    learner: LearnerClient<AuthChannel>,
    tx: watch::Sender<Option<WeightsUpdate>>,
    mut stop: watch::Receiver<bool>,
) {
    let mut learner = learner.max_decoding_message_size(MAX_WEIGHTS_BYTES);
    let mut backoff = Backoff::new(BackoffConfig::default());
    loop {
        if *stop.borrow() {
            return;
        }
        let have = tx.borrow().as_ref().map_or(0, |w| w.version);
        let mut req = tonic::Request::new(WatchWeightsRequest {
            min_version: have + 1,
        });
        // A long-lived stream: its deadline is a day; keepalive notices a dead learner sooner.
        req.set_timeout(Duration::from_secs(24 * 3600));
        let opened = tokio::select! {
            r = learner.watch_weights(req) => r,
            _ = stop.changed() => return,
        };
        let mut stream = match opened {
            Ok(r) => r.into_inner(),
            Err(status) => {
                tracing::debug!(%status, "cannot watch weights yet; retrying");
                backoff.wait().await;
                continue;
            }
        };
        loop {
            let msg = tokio::select! {
                m = stream.message() => m,
                _ = stop.changed() => return,
            };
            match msg {
                Ok(Some(w)) => {
                    backoff.reset();
                    if w.version > tx.borrow().as_ref().map_or(0, |c| c.version) {
                        tracing::debug!(version = w.version, step = w.learner_step, "new weights");
                        tx.send_replace(Some(WeightsUpdate {
                            version: w.version,
                            learner_step: w.learner_step,
                            actor: w.actor,
                        }));
                    }
                }
                Ok(None) => break,
                Err(status) => {
                    tracing::debug!(%status, "weights stream broke; reconnecting");
                    backoff.wait().await;
                    break;
                }
            }
        }
    }
}
