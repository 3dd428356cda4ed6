//! Connecting: one function for every client, to a URL or in memory.
//!
//! [`connect`] builds the endpoint (TLS, keepalive, connect timeout), makes the first
//! connection with capped exponential backoff until an attempt budget or an overall deadline
//! runs out, and returns an [`AuthChannel`]: a `Channel` whose every call carries the token and
//! a default deadline ([`CallDefaults`]). Wrap it with a generated client:
//! `FooClient::new(channel)`.
//!
//! After the first connection, tonic's `Channel` reconnects by itself on the next call when the
//! connection drops; the call that found it dropped fails with `Unavailable`. Long-lived streams
//! re-open themselves with a [`Backoff`].

use std::fmt;
use std::time::Duration;

use hyper_util::rt::TokioIo;
use tokio::time::Instant;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity, Uri};

use crate::auth::CallDefaults;
use crate::backoff::{Backoff, BackoffConfig};
use crate::error::{ConnectError, error_chain};
use crate::memory::{InMemoryClosed, InMemoryConnector};
use crate::security::ClientSecurity;

/// A channel that adds the token and the default deadline to every call.
pub type AuthChannel = InterceptedService<Channel, CallDefaults>;

/// What a client connects to.
#[derive(Clone, Debug)]
pub enum Target {
    /// `http://host:port` (plaintext) or `https://host:port` (TLS).
    Url(String),
    /// The client end of [`in_memory`](crate::in_memory).
    InMemory(InMemoryConnector),
}

impl Target {
    /// A URL target.
    pub fn url(url: impl Into<String>) -> Self {
        Self::Url(url.into())
    }
}

impl From<InMemoryConnector> for Target {
    fn from(c: InMemoryConnector) -> Self {
        Self::InMemory(c)
    }
}

impl fmt::Display for Target {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Target::Url(u) => f.write_str(u),
            Target::InMemory(_) => f.write_str("in-memory server"),
        }
    }
}

/// Client tuning.
#[derive(Debug, Clone, Copy)]
pub struct ConnectOptions {
    /// One connection attempt (TCP, TLS, HTTP/2) must finish within this.
    pub connect_timeout: Duration,
    /// The deadline given to every call that doesn't set its own. `None`: calls without their own
    /// deadline have none (don't).
    pub request_timeout: Option<Duration>,
    /// How often the connection is pinged (HTTP/2 PING), idle or not.
    pub keepalive_interval: Duration,
    /// A ping not answered within this closes the connection, failing its calls.
    pub keepalive_timeout: Duration,
    /// Waits between failed first-connection attempts.
    pub backoff: BackoffConfig,
    /// Give up after this many attempts. `None`: only the deadline limits them.
    pub max_attempts: Option<u32>,
    /// Give up when this much time has passed since `connect` was called.
    pub deadline: Duration,
}

impl Default for ConnectOptions {
    /// 5 s per attempt, 30 s default call deadline, ping every 10 s (20 s to answer), backoff
    /// 100 ms..5 s, give up after 60 s.
    fn default() -> Self {
        Self {
            connect_timeout: Duration::from_secs(5),
            request_timeout: Some(Duration::from_secs(30)),
            keepalive_interval: Duration::from_secs(10),
            keepalive_timeout: Duration::from_secs(20),
            backoff: BackoffConfig::default(),
            max_attempts: None,
            deadline: Duration::from_secs(60),
        }
    }
}

/// Connects to `target`, retrying with capped exponential backoff. See the module header.
///
/// Not retried, because they would fail the same way: a bad URL or settings
/// ([`ConnectError::Config`]), a failed TLS handshake ([`ConnectError::Tls`]), a dropped
/// in-memory server ([`ConnectError::InMemoryClosed`]).
pub async fn connect(
    target: Target,
    security: &ClientSecurity,
    opts: ConnectOptions,
) -> Result<AuthChannel, ConnectError> {
    let endpoint = endpoint(&target, security, &opts)?;
    let defaults = CallDefaults::new(security.token.as_ref(), opts.request_timeout);

    let start = Instant::now();
    let end = start + opts.deadline;
    let mut backoff = Backoff::new(opts.backoff);
    let mut attempts = 0u32;
    loop {
        attempts += 1;
        let budget = end
            .saturating_duration_since(Instant::now())
            .min(opts.connect_timeout);
        let detail = match tokio::time::timeout(budget, attempt(&endpoint, &target)).await {
            Ok(Ok(channel)) => {
                tracing::debug!(%target, attempts, "connected");
                return Ok(InterceptedService::new(channel, defaults));
            }
            Ok(Err(e)) => {
                let detail = error_chain(&e);
                match classify(&e) {
                    Failure::Transient => detail,
                    Failure::Tls => {
                        return Err(ConnectError::Tls {
                            target: target.to_string(),
                            detail,
                        });
                    }
                    Failure::InMemoryClosed => {
                        return Err(ConnectError::InMemoryClosed {
                            target: target.to_string(),
                        });
                    }
                }
            }
            Err(_) => format!("attempt timed out after {budget:.1?}"),
        };

        let delay = backoff.next_delay();
        let out_of_attempts = opts.max_attempts.is_some_and(|m| attempts >= m);
        if out_of_attempts || Instant::now() + delay >= end {
            return Err(ConnectError::GaveUp {
                target: target.to_string(),
                attempts,
                elapsed: start.elapsed(),
                detail,
            });
        }
        tracing::debug!(%target, attempts, ?delay, error = %detail, "connect failed; retrying");
        tokio::time::sleep(delay).await;
    }
}

fn endpoint(
    target: &Target,
    security: &ClientSecurity,
    opts: &ConnectOptions,
) -> Result<Endpoint, ConnectError> {
    let config_error = |reason: String| ConnectError::Config {
        target: target.to_string(),
        reason,
    };
    let endpoint = match target {
        Target::Url(url) => {
            let endpoint = Endpoint::from_shared(url.clone())
                .map_err(|e| config_error(format!("not a URL: {e}")))?;
            match (endpoint.uri().scheme_str(), &security.tls) {
                (Some("https"), Some(_)) | (Some("http"), None) => {}
                (Some("https"), None) => {
                    return Err(config_error(
                        "an https:// target needs TLS settings (--tls-ca)".into(),
                    ));
                }
                (Some("http"), Some(_)) => {
                    return Err(config_error(
                        "TLS settings were given for a plaintext http:// target; use https://"
                            .into(),
                    ));
                }
                _ => {
                    return Err(config_error(
                        "the URL must start with http:// or https://".into(),
                    ));
                }
            }
            if endpoint.uri().host().is_none() {
                return Err(config_error("the URL has no host".into()));
            }
            endpoint
        }
        Target::InMemory(_) => {
            if security.tls.as_ref().is_some_and(|t| t.domain.is_none()) {
                return Err(config_error(
                    "TLS to an in-memory server needs the server's name (ClientTls::domain)".into(),
                ));
            }
            let scheme = if security.tls.is_some() {
                "https"
            } else {
                "http"
            };
            Endpoint::from_shared(format!("{scheme}://in-memory.invalid"))
                .map_err(|e| config_error(e.to_string()))?
        }
    };
    let mut endpoint = endpoint
        .connect_timeout(opts.connect_timeout)
        .http2_keep_alive_interval(opts.keepalive_interval)
        .keep_alive_timeout(opts.keepalive_timeout)
        .keep_alive_while_idle(true)
        .tcp_nodelay(true)
        .tcp_keepalive(Some(Duration::from_secs(60)));
    if let Some(tls) = &security.tls {
        let mut config = ClientTlsConfig::new()
            .ca_certificate(Certificate::from_pem(tls.ca_pem.bytes()))
            .timeout(opts.connect_timeout);
        if let Some(domain) = &tls.domain {
            config = config.domain_name(domain.clone());
        }
        if let Some((cert, key)) = &tls.identity {
            config = config.identity(Identity::from_pem(cert.bytes(), key.bytes()));
        }
        endpoint = endpoint.tls_config(config).map_err(|e| {
            config_error(format!(
                "the TLS settings ({}) were refused: {}",
                tls.ca_pem.origin(),
                error_chain(&e)
            ))
        })?;
    }
    Ok(endpoint)
}

async fn attempt(endpoint: &Endpoint, target: &Target) -> Result<Channel, tonic::transport::Error> {
    match target {
        Target::Url(_) => endpoint.connect().await,
        Target::InMemory(connector) => {
            let connector = connector.clone();
            endpoint
                .connect_with_connector(tower::service_fn(move |_: Uri| {
                    let connector = connector.clone();
                    async move { connector.open().await.map(TokioIo::new) }
                }))
                .await
        }
    }
}

enum Failure {
    Transient,
    Tls,
    InMemoryClosed,
}

/// rustls (through tokio-rustls) reports handshake failures as `io::ErrorKind::InvalidData`.
fn classify(err: &(dyn std::error::Error + 'static)) -> Failure {
    let mut cur = Some(err);
    while let Some(e) = cur {
        if e.downcast_ref::<InMemoryClosed>().is_some() {
            return Failure::InMemoryClosed;
        }
        if let Some(io) = e.downcast_ref::<std::io::Error>()
            && io.kind() == std::io::ErrorKind::InvalidData
        {
            return Failure::Tls;
        }
        cur = e.source();
    }
    Failure::Transient
}
