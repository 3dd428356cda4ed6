//! The weight broadcast: newest wins.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use proto::learner::Weights;
use tokio::sync::watch;

/// Holds the newest published actor weights. Watchers see each new version as it is published,
/// or only the newest if they fall behind: a `watch` channel keeps one value, so nothing queues.
#[derive(Clone)]
pub struct WeightsHub {
    tx: Arc<watch::Sender<Option<Arc<Weights>>>>,
    /// Versions published from now on are above this ([`WeightsHub::continue_after`]).
    floor: Arc<AtomicU64>,
}

impl Default for WeightsHub {
    fn default() -> Self {
        Self::new()
    }
}

impl WeightsHub {
    pub fn new() -> Self {
        let (tx, _rx) = watch::channel(None);
        WeightsHub {
            tx: Arc::new(tx),
            floor: Arc::new(AtomicU64::new(0)),
        }
    }

    /// Numbers every later publication above `version`: a restarted learner continues after the
    /// highest version its previous process published, so watchers (which take only versions
    /// above the one they hold) accept its weights.
    pub fn continue_after(&self, version: u64) {
        self.floor.fetch_max(version, Ordering::SeqCst);
    }

    /// Publishes `actor` bytes as the next version and returns that version (1 first, or one
    /// above [`WeightsHub::continue_after`]'s).
    pub fn publish(&self, learner_step: u64, actor: Vec<u8>) -> u64 {
        let mut version = 0;
        let floor = self.floor.load(Ordering::SeqCst);
        self.tx.send_modify(|cur| {
            version = cur.as_ref().map_or(0, |w| w.version).max(floor) + 1;
            *cur = Some(Arc::new(Weights {
                version,
                learner_step,
                actor: actor.into(),
            }));
        });
        version
    }

    /// Publishes weights with a given version (used on resume, so versions keep increasing).
    pub fn publish_version(&self, version: u64, learner_step: u64, actor: Vec<u8>) {
        self.tx.send_replace(Some(Arc::new(Weights {
            version,
            learner_step,
            actor: actor.into(),
        })));
    }

    /// The newest weights, if any were published.
    pub fn latest(&self) -> Option<Arc<Weights>> {
        self.tx.borrow().clone()
    }

    /// The newest version (or [`WeightsHub::continue_after`]'s, if higher), 0 before the first
    /// publication.
    pub fn version(&self) -> u64 {
        let floor = self.floor.load(Ordering::SeqCst);
        self.tx
            .borrow()
            .as_ref()
            .map_or(0, |w| w.version)
            .max(floor)
    }

    pub fn subscribe(&self) -> watch::Receiver<Option<Arc<Weights>>> {
        self.tx.subscribe()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn versions_increase_and_slow_watchers_get_only_the_newest() {
        let hub = WeightsHub::new();
        let mut rx = hub.subscribe();
        assert_eq!(hub.version(), 0);
        assert_eq!(hub.publish(10, vec![1]), 1);
        assert_eq!(hub.publish(20, vec![2]), 2);
        assert_eq!(hub.publish(30, vec![3]), 3);
        // The watcher fell three versions behind: it sees one change, the newest.
        rx.changed().await.unwrap();
        let w = rx.borrow_and_update().clone().unwrap();
        assert_eq!(
            (w.version, w.learner_step, &w.actor[..]),
            (3, 30, &[3u8][..])
        );
        assert!(!rx.has_changed().unwrap());
    }

    #[test]
    fn a_continued_hub_numbers_above_the_previous_process() {
        let hub = WeightsHub::new();
        hub.continue_after(41);
        assert_eq!(
            hub.version(),
            41,
            "checkpoints record the floor before a publication"
        );
        assert_eq!(hub.publish(10, vec![1]), 42);
        // A lower floor (an older checkpoint's version) changes nothing.
        hub.continue_after(7);
        assert_eq!(hub.publish(20, vec![2]), 43);
        assert_eq!(hub.version(), 43);
    }
}
