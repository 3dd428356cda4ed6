//! Readiness over the standard gRPC health protocol (`grpc.health.v1.Health/Check`).

use std::error::Error as StdError;
use std::net::SocketAddr;
use std::time::Duration;

use tokio::time::{Instant, sleep, timeout};
use tonic::transport::Endpoint;
use tonic_health::ServingStatus;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_client::HealthClient;

/// The longest a single probe (connect + Check) may take.
const PROBE_TIMEOUT: Duration = Duration::from_secs(1);

/// Probes `addr` every `every` until `service` is `SERVING` or `deadline` passes. On timeout the
/// error is what the last probe saw (e.g. "connection refused", "status NOT_SERVING").
pub(crate) async fn wait_serving(
    addr: SocketAddr,
    service: &str,
    deadline: Instant,
    every: Duration,
) -> Result<(), String> {
    let mut last: Option<String> = None;
    loop {
        let remaining = deadline.saturating_duration_since(Instant::now());
        if remaining.is_zero() {
            return Err(last.unwrap_or_else(|| "no probe finished".to_string()));
        }
        let limit = remaining.min(PROBE_TIMEOUT);
        match timeout(limit, check(addr, service)).await {
            Ok(Ok(ServingStatus::Serving)) => return Ok(()),
            Ok(Ok(status)) => last = Some(format!("status {}", status_name(status))),
            Ok(Err(e)) => last = Some(e),
            // A probe cut short by the overall deadline says less than the one before it.
            Err(_) if limit < PROBE_TIMEOUT && last.is_some() => {}
            Err(_) => last = Some(format!("probe timed out after {limit:?}")),
        }
        let remaining = deadline.saturating_duration_since(Instant::now());
        sleep(every.min(remaining)).await;
    }
}

/// One `Check` call on a fresh connection.
async fn check(addr: SocketAddr, service: &str) -> Result<ServingStatus, String> {
    let endpoint = Endpoint::from_shared(format!("http://{addr}"))
        .map_err(|e| chain(&e))?
        .connect_timeout(PROBE_TIMEOUT)
        .timeout(PROBE_TIMEOUT);
    let channel = endpoint.connect().await.map_err(|e| chain(&e))?;
    let response = HealthClient::new(channel)
        .check(HealthCheckRequest {
            service: service.to_string(),
        })
        .await
        .map_err(|status| format!("{:?}: {}", status.code(), status.message()))?;
    let raw = response.into_inner().status;
    Ok(
        match tonic_health::pb::health_check_response::ServingStatus::try_from(raw) {
            Ok(tonic_health::pb::health_check_response::ServingStatus::Serving) => {
                ServingStatus::Serving
            }
            Ok(tonic_health::pb::health_check_response::ServingStatus::NotServing) => {
                ServingStatus::NotServing
            }
            _ => ServingStatus::Unknown,
        },
    )
}

fn status_name(status: ServingStatus) -> &'static str {
    match status {
        ServingStatus::Serving => "SERVING",
        ServingStatus::NotServing => "NOT_SERVING",
        ServingStatus::Unknown => "UNKNOWN",
    }
}

/// An error and its sources, "a: b: c" (tonic's transport error alone says only "transport error").
fn chain(error: &dyn StdError) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        let cause_text = cause.to_string();
        if !text.ends_with(&cause_text) {
            text.push_str(": ");
            text.push_str(&cause_text);
        }
        source = cause.source();
    }
    text
}
