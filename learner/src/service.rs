//! The gRPC edge of the learner: weight broadcast, status and evaluation reports. The one file of
//! the learner that speaks the wire (`proto::learner::v1`): the state holds domain types.

use std::pin::Pin;
use std::sync::{Arc, Mutex};

use proto::learner::v1::learner_server::{Learner, LearnerServer};
use proto::learner::v1::{self, GetStatusRequest, ReportEvaluationResponse, WatchWeightsRequest};
use proto::learner::{EvaluationReport, LearnerStatus};
use tokio::sync::{mpsc, watch};
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::service::Routes;
use tonic::{Request, Response, Status};

use crate::hub::WeightsHub;

pub use proto::learner::MAX_MESSAGE_BYTES;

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
    evaluation: Arc<Mutex<Option<EvaluationReport>>>,
    /// The levels this run evaluates; an evaluation naming another is refused. None: any name.
    levels: Option<Arc<[String]>>,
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
            levels: None,
            closing,
            closing_tx: Arc::new(closing_tx),
        }
    }

    /// Accepts evaluations only of these levels (the run's `eval.levels`).
    pub fn with_levels(mut self, levels: impl IntoIterator<Item = impl Into<String>>) -> Self {
        self.levels = Some(levels.into_iter().map(Into::into).collect());
        self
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

    pub fn latest_evaluation(&self) -> Option<EvaluationReport> {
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

/// The learner's gRPC service, with its message limits.
type Server = LearnerServer<LearnerService>;

/// The learner as every mode serves it (`hwr learner`, `hwr train`, the tests): its gRPC
/// service and gRPC health on one listener, through `transport::serve` (the token check, TLS,
/// keepalive, the non-loopback warning). Health is NOT_SERVING until [`ready`](Self::ready)
/// (the learner has reached the replay server) and again once the stop signal fires; then the
/// weight streams end and the server drains.
pub struct LearnerEndpoint {
    state: LearnerState,
    health: tonic_health::server::HealthReporter,
    routes: Routes,
}

impl LearnerEndpoint {
    /// The endpoint over `state`, NOT_SERVING.
    pub async fn new(state: LearnerState) -> Self {
        let (health, health_svc) = tonic_health::server::health_reporter();
        health.set_not_serving::<Server>().await;
        health
            .set_service_status("", tonic_health::ServingStatus::NotServing)
            .await;
        let svc = LearnerServer::new(LearnerService::new(state.clone()))
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        let routes = Routes::new(health_svc).add_service(svc);
        LearnerEndpoint {
            state,
            health,
            routes,
        }
    }

    /// Health turns SERVING (the service itself answers from the start: `WatchWeights` waits
    /// for the first weights by itself).
    pub async fn ready(&self) {
        self.health.set_serving::<Server>().await;
        self.health
            .set_service_status("", tonic_health::ServingStatus::Serving)
            .await;
    }

    /// Another health service backed by the same statuses, e.g. for a plaintext probe-only port.
    pub fn health_service(
        &self,
    ) -> tonic_health::pb::health_server::HealthServer<tonic_health::server::HealthService> {
        tonic_health::pb::health_server::HealthServer::new(
            tonic_health::server::HealthService::from_health_reporter(self.health.clone()),
        )
    }

    /// Serves on `on` until `signal` resolves: health turns NOT_SERVING, the weight streams
    /// end, and in-flight calls finish. The one way the learner serves.
    pub async fn serve(
        &self,
        on: transport::Listen,
        security: &transport::ServerSecurity,
        signal: impl Future<Output = ()> + Send,
    ) -> Result<(), transport::ServeError> {
        let (health, state) = (self.health.clone(), self.state.clone());
        let signal = async move {
            signal.await;
            health.set_not_serving::<Server>().await;
            health
                .set_service_status("", tonic_health::ServingStatus::NotServing)
                .await;
            state.close_streams();
        };
        transport::serve(self.routes.clone(), on, security, signal).await
    }
}

/// Longest level name accepted.
pub const MAX_LEVEL_NAME_BYTES: usize = 64;
/// Most levels in one evaluation.
pub const MAX_LEVELS: usize = 16;
/// Most episodes per level in one evaluation.
pub const MAX_EPISODES: u32 = 10_000_000;

fn invalid(what: String) -> Status {
    Status::invalid_argument(format!("{what}; the evaluation was not stored"))
}

/// Is `fraction` the ratio of a whole count to `of` (what a fraction of `of` episodes must be)?
/// Returns the count.
fn whole_count(fraction: f64, of: u32) -> Option<u64> {
    let x = fraction * of as f64;
    let k = x.round();
    ((x - k).abs() <= 1e-6 * (of as f64).max(1.0)).then_some(k as u64)
}

/// Checks an evaluation against the run and against itself: known, distinct, bounded level
/// names; episode counts in range; every fraction finite, in [0, 1] and a ratio of whole
/// episodes; each straight-line split with feasible = feasible_episodes / episodes, a success on
/// each side exactly when that side has episodes, and the same total success; weights the
/// learner has published. (That both splits are there is the domain type's shape.)
fn check_evaluation(
    e: &EvaluationReport,
    levels: Option<&[String]>,
    published: u64,
) -> Result<(), Status> {
    if e.levels.is_empty() {
        return Err(invalid("evaluation has no levels".into()));
    }
    if e.levels.len() > MAX_LEVELS {
        return Err(invalid(format!(
            "evaluation has {} levels, more than {MAX_LEVELS}",
            e.levels.len()
        )));
    }
    if e.weights_version == 0 || e.weights_version > published {
        return Err(invalid(format!(
            "evaluation of weights version {}, but this learner has published versions 1..={published}",
            e.weights_version
        )));
    }
    for (i, l) in e.levels.iter().enumerate() {
        if l.level.is_empty() || l.level.len() > MAX_LEVEL_NAME_BYTES {
            return Err(invalid(format!(
                "level #{i} has a name of {} bytes (1..={MAX_LEVEL_NAME_BYTES})",
                l.level.len()
            )));
        }
        if let Some(known) = levels
            && !known.iter().any(|k| k == &l.level)
        {
            return Err(invalid(format!(
                "level {:?} is not one this run evaluates ({})",
                l.level,
                known.join(", ")
            )));
        }
        if e.levels[..i].iter().any(|o| o.level == l.level) {
            return Err(invalid(format!("level {} is reported twice", l.level)));
        }
        let n = l.episodes;
        if n == 0 || n > MAX_EPISODES {
            return Err(invalid(format!(
                "level {}: episodes = {n} is not in 1..={MAX_EPISODES}",
                l.level
            )));
        }
        let fraction = |name: &str, v: f64| -> Result<(), Status> {
            if v.is_finite() && (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(invalid(format!(
                    "level {}: {name} = {v} is not a fraction in [0, 1]",
                    l.level
                )))
            }
        };
        fraction("success", l.success)?;
        let Some(successes) = whole_count(l.success, n) else {
            return Err(invalid(format!(
                "level {}: success = {} is not a whole number of its {n} episodes",
                l.level, l.success
            )));
        };
        for (test, split) in [("sl_box", &l.sl_box), ("sl_physical", &l.sl_physical)] {
            let fe = split.feasible_episodes;
            if fe > n {
                return Err(invalid(format!(
                    "level {}: {test}.feasible_episodes = {fe} exceeds its {n} episodes",
                    l.level
                )));
            }
            fraction(&format!("{test}.feasible"), split.feasible)?;
            if whole_count(split.feasible, n) != Some(fe as u64) {
                return Err(invalid(format!(
                    "level {}: {test}.feasible = {} but feasible_episodes / episodes = {fe} / {n}",
                    l.level, split.feasible
                )));
            }
            let mut total = 0u64;
            for (side, v, count) in [
                ("success_sl", split.success_sl, fe),
                ("success_no_sl", split.success_no_sl, n - fe),
            ] {
                match (v, count) {
                    (None, 0) => {}
                    (Some(v), c) if c > 0 => {
                        fraction(&format!("{test}.{side}"), v)?;
                        let Some(k) = whole_count(v, c) else {
                            return Err(invalid(format!(
                                "level {}: {test}.{side} = {v} is not a whole number of its {c} \
                                 episodes",
                                l.level
                            )));
                        };
                        total += k;
                    }
                    (Some(v), _) => {
                        return Err(invalid(format!(
                            "level {}: {test}.{side} = {v}, but that side has no episodes",
                            l.level
                        )));
                    }
                    (None, c) => {
                        return Err(invalid(format!(
                            "level {}: {test}.{side} is missing, but that side has {c} episodes",
                            l.level
                        )));
                    }
                }
            }
            if total != successes {
                return Err(invalid(format!(
                    "level {}: {test} splits {total} successes, but success = {} is {successes} \
                     of {n} episodes",
                    l.level, l.success
                )));
            }
        }
        if !(l.mean_length.is_finite() && l.mean_length >= 0.0) {
            return Err(invalid(format!(
                "level {}: mean_length = {} is not a finite non-negative number",
                l.level, l.mean_length
            )));
        }
    }
    Ok(())
}

type WeightsStream = Pin<Box<dyn Stream<Item = Result<v1::Weights, Status>> + Send + 'static>>;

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
                    if tx.send(Ok(v1::Weights::from((*w).clone()))).await.is_err() {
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
    ) -> Result<Response<v1::LearnerStatus>, Status> {
        Ok(Response::new(self.state.status().into()))
    }

    async fn report_evaluation(
        &self,
        request: Request<v1::Evaluation>,
    ) -> Result<Response<ReportEvaluationResponse>, Status> {
        let e =
            EvaluationReport::try_from(request.into_inner()).map_err(|e| invalid(e.to_string()))?;
        check_evaluation(&e, self.state.levels.as_deref(), self.state.hub.version())?;
        tracing::info!(
            learner_step = e.learner_step,
            version = e.weights_version,
            is_final = e.is_final,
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
    use proto::learner::{LevelReport, SlSplit};

    fn level() -> LevelReport {
        // 10 episodes, 5 successes: 3 of the 4 straight-line feasible ones, 2 of the other 6.
        let split = SlSplit {
            feasible_episodes: 4,
            feasible: 0.4,
            success_sl: Some(0.75),
            success_no_sl: Some(2.0 / 6.0),
        };
        LevelReport {
            level: "medium".into(),
            episodes: 10,
            success: 0.5,
            mean_length: 12.0,
            sl_box: split,
            sl_physical: split,
        }
    }

    fn check(l: LevelReport) -> Result<(), Status> {
        check_evaluation(
            &EvaluationReport {
                learner_step: 1,
                weights_version: 1,
                levels: vec![l],
                is_final: false,
            },
            None,
            1,
        )
    }

    #[test]
    fn evaluation_reports_are_checked_per_straight_line_test() {
        check(level()).unwrap();
        let mut l = level();
        l.sl_box.success_no_sl = Some(1.5);
        let e = check(l).unwrap_err();
        assert!(e.message().contains("sl_box.success_no_sl = 1.5"), "{e:?}");
        let mut l = level();
        l.sl_box.feasible = f64::NAN;
        assert!(check(l).unwrap_err().message().contains("sl_box.feasible"));
        let mut l = level();
        l.sl_physical.feasible_episodes = 11;
        let e = check(l).unwrap_err();
        assert!(e.message().contains("exceeds its 10 episodes"), "{e:?}");
    }
}
