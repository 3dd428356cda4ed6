//! Following the learner's weight broadcast in the background.

use learner_client::{LearnerClient, Weights};
use tokio::sync::watch;
use transport::{Backoff, BackoffConfig};

/// Watches the learner's weights until `stop` turns true, reconnecting with capped backoff when
/// the stream breaks, and asking only for versions newer than the one it holds. Each new
/// version replaces the previous one in `tx`: readers always see the newest.
pub async fn watch_weights(
    mut learner: LearnerClient,
    tx: watch::Sender<Option<Weights>>,
    mut stop: watch::Receiver<bool>,
) {
    let mut backoff = Backoff::new(BackoffConfig::default());
    loop {
        if *stop.borrow() {
            return;
        }
        let have = tx.borrow().as_ref().map_or(0, |w| w.version);
        let opened = tokio::select! {
            r = learner.watch_weights(have + 1) => r,
            _ = stop.changed() => return,
        };
        let mut stream = match opened {
            Ok(s) => s,
            Err(e) => {
                tracing::debug!(error = %e, "cannot watch weights yet; retrying");
                backoff.wait().await;
                continue;
            }
        };
        loop {
            let msg = tokio::select! {
                m = stream.next() => m,
                _ = stop.changed() => return,
            };
            match msg {
                Ok(Some(w)) => {
                    backoff.reset();
                    if w.version > tx.borrow().as_ref().map_or(0, |c| c.version) {
                        tracing::debug!(version = w.version, step = w.learner_step, "new weights");
                        tx.send_replace(Some(w));
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::debug!(error = %e, "weights stream broke; reconnecting");
                    backoff.wait().await;
                    break;
                }
            }
        }
    }
}
