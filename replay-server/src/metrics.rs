//! Prometheus text exposition (format 0.0.4), a server's ([`ReplayServer::metrics_text`]), and a
//! tiny HTTP/1 listener that serves it at `/metrics`. Rates (inserts/s, samples/s) are `rate()`
//! over the `_total` counters.

use std::convert::Infallible;
use std::fmt::Write;
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use bytes::Bytes;
use http_body_util::Full;
use hyper::{Request, Response, StatusCode};
use hyper_util::rt::TokioIo;
use proto::replay::TableInfo;
use tokio::net::TcpListener;

use crate::server::ReplayServer;

/// Renders every table's counters and gauges.
pub fn render(tables: &[TableInfo], uptime: Duration) -> String {
    let mut out = String::with_capacity(4096);
    let mut family = |name: &str, kind: &str, help: &str, rows: Vec<(String, f64)>| {
        let _ = writeln!(out, "# HELP {name} {help}");
        let _ = writeln!(out, "# TYPE {name} {kind}");
        for (labels, v) in rows {
            let _ = writeln!(out, "{name}{{{labels}}} {v}");
        }
    };
    let per = |f: &dyn Fn(&TableInfo) -> f64| -> Vec<(String, f64)> {
        tables
            .iter()
            .map(|t| (format!("table=\"{}\"", t.name), f(t)))
            .collect()
    };
    // Two rows per table, told apart by one more label (`kind`, `op`).
    type Value<'a> = &'a dyn Fn(&TableInfo) -> f64;
    let split = |label: &str, (a, fa): (&str, Value), (b, fb): (&str, Value)| {
        let mut rows = Vec::with_capacity(2 * tables.len());
        for t in tables {
            rows.push((format!("table=\"{}\",{label}=\"{a}\"", t.name), fa(t)));
            rows.push((format!("table=\"{}\",{label}=\"{b}\"", t.name), fb(t)));
        }
        rows
    };
    family(
        "hwr_replay_size",
        "gauge",
        "Transitions stored now.",
        per(&|t| t.size as f64),
    );
    family(
        "hwr_replay_capacity",
        "gauge",
        "Transitions the table can hold.",
        per(&|t| t.capacity as f64),
    );
    family(
        "hwr_replay_inserted_total",
        "counter",
        "Transitions inserted, by kind (real environment steps or hindsight-relabeled).",
        split(
            "kind",
            ("real", &|t| t.inserted_real as f64),
            ("hindsight", &|t| t.inserted_hindsight as f64),
        ),
    );
    family(
        "hwr_replay_sampled_total",
        "counter",
        "Transitions sampled (a batch of 256 counts 256).",
        per(&|t| t.sampled as f64),
    );
    family(
        "hwr_replay_evicted_total",
        "counter",
        "Transitions evicted (FIFO).",
        per(&|t| t.evicted as f64),
    );
    family(
        "hwr_replay_blocked_seconds_total",
        "counter",
        "Time calls spent waiting on the rate limiter (summed over calls).",
        split(
            "op",
            ("insert", &|t| t.insert_blocked_seconds),
            ("sample", &|t| t.sample_blocked_seconds),
        ),
    );
    family(
        "hwr_replay_rate_limiter_diff",
        "gauge",
        "real_inserted * samples_per_insert - sampled.",
        per(&|t| t.rate_limiter.diff),
    );
    family(
        "hwr_replay_waiting",
        "gauge",
        "Calls waiting on the rate limiter now.",
        split(
            "op",
            ("insert", &|t| t.rate_limiter.inserts_waiting as f64),
            ("sample", &|t| t.rate_limiter.samples_waiting as f64),
        ),
    );
    family(
        "hwr_replay_duplicates_total",
        "counter",
        "Batches a writer resent that were already stored (acknowledged, not stored again).",
        per(&|t| t.duplicates as f64),
    );
    family(
        "hwr_replay_checkpointed_inserts",
        "gauge",
        "Transitions inserted as of the newest durable checkpoint.",
        per(&|t| t.checkpointed_inserts as f64),
    );
    let _ = writeln!(
        out,
        "# HELP hwr_replay_uptime_seconds Seconds since the server started."
    );
    let _ = writeln!(out, "# TYPE hwr_replay_uptime_seconds gauge");
    let _ = writeln!(out, "hwr_replay_uptime_seconds {}", uptime.as_secs_f64());
    out
}

impl ReplayServer {
    /// Prometheus text exposition of every table's counters.
    pub fn metrics_text(&self) -> String {
        render(&self.info(), self.uptime())
    }
}

/// Serves `GET /metrics` on `listener` until `signal` resolves.
pub async fn serve_metrics(
    server: Arc<ReplayServer>,
    listener: TcpListener,
    signal: impl Future<Output = ()>,
) -> std::io::Result<()> {
    tokio::pin!(signal);
    loop {
        let (stream, _) = tokio::select! {
            _ = &mut signal => return Ok(()),
            r = listener.accept() => match r {
                Ok(s) => s,
                Err(e) => {
                    tracing::warn!(error = %e, "metrics accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        let server = server.clone();
        tokio::spawn(async move {
            let svc = hyper::service::service_fn(move |req: Request<hyper::body::Incoming>| {
                let server = server.clone();
                async move {
                    let resp = if req.uri().path() == "/metrics" {
                        Response::builder()
                            .header("content-type", "text/plain; version=0.0.4")
                            .body(Full::new(Bytes::from(server.metrics_text())))
                    } else {
                        Response::builder()
                            .status(StatusCode::NOT_FOUND)
                            .body(Full::new(Bytes::from_static(b"try /metrics\n")))
                    };
                    Ok::<_, Infallible>(
                        resp.unwrap_or_else(|_| Response::new(Full::new(Bytes::new()))),
                    )
                }
            });
            let conn = hyper::server::conn::http1::Builder::new()
                .timer(hyper_util::rt::TokioTimer::new())
                .header_read_timeout(Duration::from_secs(5))
                .serve_connection(TokioIo::new(stream), svc);
            if let Err(e) = tokio::time::timeout(Duration::from_secs(30), conn)
                .await
                .unwrap_or(Ok(()))
            {
                tracing::debug!(error = %e, "metrics connection ended");
            }
        });
    }
}
