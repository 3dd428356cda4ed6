//! The wall time of a campaign run's current attempt, kept up to date in its attempts file while
//! the run goes on, so that a campaign killed with SIGKILL still accounts for the time it ran.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::Attempts;

/// Rewrites the attempts file every `every` with the last attempt's wall time, until dropped.
pub struct Heartbeat {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Heartbeat {
    /// Starts beating into `path`; `attempts` is the file's content, its last attempt the
    /// current one, which began at `started`.
    pub fn start(path: PathBuf, mut attempts: Attempts, started: Instant, every: Duration) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut last = Instant::now();
            while !flag.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(200).min(every));
                if last.elapsed() >= every {
                    last = Instant::now();
                    if let Some(a) = attempts.attempts.last_mut() {
                        a.wall_s = started.elapsed().as_secs_f64();
                    }
                    if let Err(e) = system::files::write_json(&path, &attempts) {
                        tracing::warn!(error = %e, "could not record the attempt's wall time");
                    }
                }
            }
        });
        Heartbeat {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Heartbeat {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
