//! The gRPC edge of the learner: weight broadcast, status and evaluation reports.

use std::pin::Pin;
use std::sync::{Arc, Mutex};

use proto::learner::v1::learner_server::{Learner, LearnerServer};
use proto::learner::v1::{
    Evaluation, GetStatusRequest, LearnerStatus, ReportEvaluationResponse, WatchWeightsRequest,
    Weights,
};
use tokio::sync::{mpsc, watch};
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::service::Routes;
use tonic::{Request, Response, Status};

use crate::hub::WeightsHub;

/// Largest message the learner sends or accepts (actor weights are about 0.5 MB).
pub const MAX_MESSAGE_BYTES: usize = 16 * 1024 * 1024;

/// What the learner reports about itself; updated by the training loop, read by `GetStatus`.
#[derive(Clone, Debug, Default)]
pub struct Progress {
    pub learner_step: u64,
    pub target_updates: u64,
    pub finished: bool,
    pub updates_per_s: f64,
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub mean_q: f64,
}

/// State shared by the service and the training loop.
#[derive(Clone)]
pub struct LearnerState {
    pub hub: WeightsHub,
    progress: Arc<Mutex<Progress>>,
    evaluation: Arc<Mutex<Option<Evaluation>>>,
    closing: watch::Receiver<bool>,
    closing_tx: Arc<watch::Sender<bool>>,
}

impl Default for LearnerState {
    fn default() -> Self {
        Self::new()
    }
}

impl LearnerState {
    pub fn new() -> Self {
        let (closing_tx, closing) = watch::channel(false);
        LearnerState {
            hub: WeightsHub::new(),
            progress: Arc::new(Mutex::new(Progress::default())),
            evaluation: Arc::new(Mutex::new(None)),
            closing,
            closing_tx: Arc::new(closing_tx),
        }
    }

    pub fn set_progress(&self, f: impl FnOnce(&mut Progress)) {
        let mut p = self.progress.lock().unwrap_or_else(|e| e.into_inner());
        f(&mut p);
    }

    pub fn progress(&self) -> Progress {
        self.progress
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    pub fn latest_evaluation(&self) -> Option<Evaluation> {
        self.evaluation
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Ends every open `WatchWeights` stream, so that a graceful server shutdown can finish.
    pub fn close_streams(&self) {
        self.closing_tx.send_replace(true);
    }

    pub fn status(&self) -> LearnerStatus {
        let p = self.progress();
        LearnerStatus {
            learner_step: p.learner_step,
            target_updates: p.target_updates,
            weights_version: self.hub.version(),
            finished: p.finished,
            updates_per_s: p.updates_per_s,
            critic_loss: p.critic_loss,
            actor_loss: p.actor_loss,
            mean_q: p.mean_q,
            latest_evaluation: self.latest_evaluation(),
        }
    }
}

/// The tonic service.
#[derive(Clone)]
pub struct LearnerService {
    state: LearnerState,
}

impl LearnerService {
    pub fn new(state: LearnerState) -> Self {
        LearnerService { state }
    }
}

/// The learner service plus gRPC health, ready for `transport::serve`.
pub fn routes(state: LearnerState) -> Routes {
    let (reporter, health) = tonic_health::server::health_reporter();
    // Serving from the start: WatchWeights waits for the first weights by itself.
    let r = reporter.clone();
    tokio::spawn(async move {
        r.set_serving::<LearnerServer<LearnerService>>().await;
    });
    let svc = LearnerServer::new(LearnerService::new(state))
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    Routes::new(health).add_service(svc)
}

fn check_evaluation(e: &Evaluation) -> Result<(), Status> {
    if e.levels.is_empty() {
        return Err(Status::invalid_argument("evaluation has no levels"));
    }
    for l in &e.levels {
        if l.level.is_empty() {
            return Err(Status::invalid_argument(
                "evaluation level has an empty name",
            ));
        }
        let mut fractions = vec![("success".to_string(), l.success)];
        for (test, split) in [("sl_box", &l.sl_box), ("sl_physical", &l.sl_physical)] {
            let Some(split) = split else {
                return Err(Status::invalid_argument(format!(
                    "level {}: {test} is missing",
                    l.level
                )));
            };
            if split.feasible_episodes > l.episodes {
                return Err(Status::invalid_argument(format!(
                    "level {}: {test}.feasible_episodes = {} exceeds its {} episodes",
                    l.level, split.feasible_episodes, l.episodes
                )));
            }
            fractions.push((format!("{test}.feasible"), split.feasible));
            fractions.extend(split.success_sl.map(|v| (format!("{test}.success_sl"), v)));
            fractions.extend(
                split
                    .success_no_sl
                    .map(|v| (format!("{test}.success_no_sl"), v)),
            );
        }
        for (name, v) in fractions {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(Status::invalid_argument(format!(
                    "level {}: {name} = {v} is not a fraction in [0, 1]",
                    l.level
                )));
            }
        }
        if !(l.mean_length.is_finite() && l.mean_length >= 0.0) {
            return Err(Status::invalid_argument(format!(
                "level {}: mean_length = {} is not a finite non-negative number",
                l.level, l.mean_length
            )));
        }
    }
    Ok(())
}

type WeightsStream = Pin<Box<dyn Stream<Item = Result<Weights, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl Learner for LearnerService {
    type WatchWeightsStream = WeightsStream;

    async fn watch_weights(
        &self,
        request: Request<WatchWeightsRequest>,
    ) -> Result<Response<Self::WatchWeightsStream>, Status> {
        let min_version = request.into_inner().min_version;
        let mut rx = self.state.hub.subscribe();
        let mut closing = self.state.closing.clone();
        // Capacity 1: while a send waits on a slow watcher, newer versions replace each other in
        // the hub, and the watcher gets the newest next.
        let (tx, out) = mpsc::channel(1);
        tokio::spawn(async move {
            let mut sent = 0u64;
            loop {
                let newest = rx.borrow_and_update().clone();
                if let Some(w) = newest
                    && w.version >= min_version
                    && w.version > sent
                {
                    sent = w.version;
                    if tx.send(Ok((*w).clone())).await.is_err() {
                        return;
                    }
                    continue;
                }
                tokio::select! {
                    changed = rx.changed() => if changed.is_err() { return },
                    _ = async { let _ = closing.wait_for(|c| *c).await; } => {
                        let _ = tx.send(Err(Status::unavailable("the learner is shutting down"))).await;
                        return;
                    }
                    _ = tx.closed() => return,
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(out))))
    }

    async fn get_status(
        &self,
        _request: Request<GetStatusRequest>,
    ) -> Result<Response<LearnerStatus>, Status> {
        Ok(Response::new(self.state.status()))
    }

    async fn report_evaluation(
        &self,
        request: Request<Evaluation>,
    ) -> Result<Response<ReportEvaluationResponse>, Status> {
        let e = request.into_inner();
        check_evaluation(&e)?;
        tracing::info!(
            learner_step = e.learner_step,
            version = e.weights_version,
            is_final = e.r#final,
            success = ?e.levels.iter().map(|l| (l.level.as_str(), l.success)).collect::<Vec<_>>(),
            "evaluation reported"
        );
        *self
            .state
            .evaluation
            .lock()
            .unwrap_or_else(|p| p.into_inner()) = Some(e);
        Ok(Response::new(ReportEvaluationResponse {}))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::learner::v1::{LevelResult, SlSplit};

    fn level() -> LevelResult {
        let split = SlSplit {
            feasible_episodes: 3,
            feasible: 0.3,
            success_sl: Some(0.9),
            success_no_sl: None,
        };
        LevelResult {
            level: "medium".into(),
            episodes: 10,
            success: 0.5,
            mean_length: 12.0,
            sl_box: Some(split),
            sl_physical: Some(split),
        }
    }

    fn check(l: LevelResult) -> Result<(), Status> {
        check_evaluation(&Evaluation {
            learner_step: 1,
            weights_version: 1,
            levels: vec![l],
            r#final: false,
        })
    }

    #[test]
    fn evaluation_reports_are_checked_per_straight_line_test() {
        check(level()).unwrap();
        let mut l = level();
        l.sl_physical = None;
        let e = check(l).unwrap_err();
        assert!(e.message().contains("sl_physical is missing"), "{e:?}");
        let mut l = level();
        l.sl_box.as_mut().unwrap().success_no_sl = Some(1.5);
        let e = check(l).unwrap_err();
        assert!(e.message().contains("sl_box.success_no_sl = 1.5"), "{e:?}");
        let mut l = level();
        l.sl_box.as_mut().unwrap().feasible = f64::NAN;
        assert!(check(l).unwrap_err().message().contains("sl_box.feasible"));
        let mut l = level();
        l.sl_physical.as_mut().unwrap().feasible_episodes = 11;
        let e = check(l).unwrap_err();
        assert!(e.message().contains("exceeds its 10 episodes"), "{e:?}");
    }
}
