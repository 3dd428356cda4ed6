//! One way to stop: a [`Shutdown`] that anyone may trigger and every task can wait on (the
//! broadcast half of mini-redis's `shutdown.rs`; the drain half is [`serve`](crate::serve)'s grace
//! period), and [`termination_signal`], the only place a process listens for SIGINT and SIGTERM.
//! Every role, `hwr train` and the supervisor use these (`clippy.toml` refuses
//! `tokio::signal::ctrl_c` elsewhere).

use std::future::Future;
use std::io;
use std::sync::Arc;

use tokio::sync::watch;

/// Which signal asked the process to stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TerminationSignal {
    /// SIGINT (Ctrl-C in a terminal).
    Interrupt,
    /// SIGTERM.
    Terminate,
}

impl TerminationSignal {
    pub fn name(self) -> &'static str {
        match self {
            TerminationSignal::Interrupt => "Ctrl-C (SIGINT)",
            TerminationSignal::Terminate => "SIGTERM",
        }
    }
}

/// Installs SIGINT and SIGTERM handlers now, so a signal that arrives during start-up is not
/// lost, and returns a future that resolves on the first of them. Call it inside a tokio runtime.
pub fn termination_signal() -> io::Result<impl Future<Output = TerminationSignal> + Send + 'static>
{
    use tokio::signal::unix::{SignalKind, signal};
    #[allow(clippy::disallowed_methods)] // the one place a process hears SIGINT and SIGTERM
    let (mut interrupt, mut terminate) = (
        signal(SignalKind::interrupt())?,
        signal(SignalKind::terminate())?,
    );
    Ok(async move {
        tokio::select! {
            _ = interrupt.recv() => TerminationSignal::Interrupt,
            _ = terminate.recv() => TerminationSignal::Terminate,
        }
    })
}

/// A stop flag shared by every task of a process: cloned freely, triggered once (later triggers
/// change nothing), awaited by any number of tasks, including ones that start waiting after it
/// was triggered.
#[derive(Clone, Debug)]
pub struct Shutdown {
    tx: Arc<watch::Sender<bool>>,
    rx: watch::Receiver<bool>,
}

impl Default for Shutdown {
    fn default() -> Self {
        Self::new()
    }
}

impl Shutdown {
    pub fn new() -> Self {
        let (tx, rx) = watch::channel(false);
        Shutdown {
            tx: Arc::new(tx),
            rx,
        }
    }

    /// A shutdown triggered by the first SIGINT or SIGTERM (logged), with handlers installed now.
    pub fn on_signals() -> io::Result<Self> {
        let signal = termination_signal()?;
        let s = Self::new();
        let trigger = s.clone();
        tokio::spawn(async move {
            let got = signal.await;
            tracing::info!("{} received; stopping", got.name());
            trigger.trigger();
        });
        Ok(s)
    }

    /// Starts the shutdown. Idempotent.
    pub fn trigger(&self) {
        self.tx.send_replace(true);
    }

    pub fn is_triggered(&self) -> bool {
        *self.rx.borrow()
    }

    /// Resolves once the shutdown has been triggered (at once if it already was).
    pub fn wait(&self) -> impl Future<Output = ()> + Send + 'static {
        let rx = self.rx.clone();
        triggered(rx)
    }

    /// The flag as a watch, for APIs that take one (`true` = stop).
    pub fn receiver(&self) -> watch::Receiver<bool> {
        self.rx.clone()
    }
}

/// Resolves once `rx` holds `true`, or its sender is gone (nothing can start the work again).
/// The one wait on a stop watch: roles, servers and `hwr train` use it.
pub async fn triggered(mut rx: watch::Receiver<bool>) {
    let _ = rx.wait_for(|stop| *stop).await;
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[tokio::test]
    async fn every_waiter_wakes_including_late_ones_and_triggers_are_idempotent() {
        let s = Shutdown::new();
        assert!(!s.is_triggered());
        let early = tokio::spawn(s.wait());
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert!(!early.is_finished(), "nothing triggered yet");
        s.clone().trigger();
        s.trigger();
        tokio::time::timeout(Duration::from_secs(5), early)
            .await
            .expect("the early waiter wakes")
            .unwrap();
        assert!(s.is_triggered());
        tokio::time::timeout(Duration::from_secs(5), s.wait())
            .await
            .expect("a late waiter returns at once");
        assert!(*s.receiver().borrow());
    }

    #[tokio::test]
    async fn a_dropped_sender_releases_waiters() {
        let (tx, rx) = watch::channel(false);
        let w = tokio::spawn(triggered(rx));
        drop(tx);
        tokio::time::timeout(Duration::from_secs(5), w)
            .await
            .expect("released")
            .unwrap();
    }
}
