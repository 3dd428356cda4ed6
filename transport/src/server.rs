//! Serving: one function for every service, over TCP or in memory.
//!
//! [`serve`] takes the service's `Routes`, where to listen, the security settings and a
//! shutdown future. It puts the token check ([`AuthLayer`]) in front of every route, TLS (and
//! mTLS) under them, turns on HTTP/2 keepalive so dead clients are dropped, and on shutdown stops
//! accepting, lets open calls finish for a grace period, then returns.

use std::io;
use std::net::SocketAddr;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio_stream::StreamExt as _;
use tokio_stream::wrappers::ReceiverStream;
use tonic::service::Routes;
use tonic::transport::server::TcpIncoming;
use tonic::transport::{Certificate, Identity, Server, ServerTlsConfig};
use tonic_health::pb::health_server::{Health, HealthServer};

use crate::auth::AuthLayer;
use crate::error::{ServeError, error_chain};
use crate::memory::InMemoryListener;
use crate::security::{ServerSecurity, ServerTls};

/// Where a server listens.
#[derive(Debug)]
pub enum Listen {
    /// A bound TCP listener (bind port 0 and read [`Listen::local_addr`] for a free port).
    Tcp(TcpListener),
    /// The server end of [`in_memory`](crate::in_memory).
    InMemory(InMemoryListener),
}

impl Listen {
    /// Binds a TCP listener on `addr`.
    pub async fn bind(addr: SocketAddr) -> io::Result<Self> {
        Ok(Self::Tcp(TcpListener::bind(addr).await?))
    }

    /// The bound address, for TCP.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        match self {
            Listen::Tcp(l) => l.local_addr().ok(),
            Listen::InMemory(_) => None,
        }
    }
}

impl From<TcpListener> for Listen {
    fn from(l: TcpListener) -> Self {
        Self::Tcp(l)
    }
}

impl From<InMemoryListener> for Listen {
    fn from(l: InMemoryListener) -> Self {
        Self::InMemory(l)
    }
}

/// Server tuning. `Default` is what every role uses.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// How often an idle connection is pinged (HTTP/2 PING).
    pub keepalive_interval: Duration,
    /// A connection whose ping is not answered within this is closed.
    pub keepalive_timeout: Duration,
    /// A TLS handshake must finish within this.
    pub tls_handshake_timeout: Duration,
    /// After shutdown, how long open calls (streams) may go on before `serve` returns anyway.
    pub drain_grace: Duration,
    /// HTTP/2 flow-control windows a client may fill before it must wait for the server to
    /// read: per stream and per connection. Large enough that a replay server's insert and
    /// sample streams (hundreds of KB per batch) never wait on a window update.
    pub stream_window: u32,
    pub connection_window: u32,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self {
            keepalive_interval: Duration::from_secs(10),
            keepalive_timeout: Duration::from_secs(20),
            tls_handshake_timeout: Duration::from_secs(10),
            drain_grace: Duration::from_secs(5),
            stream_window: 4 << 20,
            connection_window: 16 << 20,
        }
    }
}

/// Serves `routes` on `on` with [`ServeOptions::default`] until `shutdown` completes.
pub async fn serve(
    routes: Routes,
    on: Listen,
    security: &ServerSecurity,
    shutdown: impl Future<Output = ()>,
) -> Result<(), ServeError> {
    serve_with(routes, on, security, shutdown, &ServeOptions::default()).await
}

/// [`serve`] with explicit options.
pub async fn serve_with(
    routes: Routes,
    on: Listen,
    security: &ServerSecurity,
    shutdown: impl Future<Output = ()>,
    options: &ServeOptions,
) -> Result<(), ServeError> {
    serve_inner(routes, on, security, shutdown, options, Kind::Full).await
}

/// Serves only the gRPC health service, in plaintext and without a token, for probes that can
/// do neither: Kubernetes' native `grpc:` probes speak neither TLS nor headers. Give it a clone
/// of the `HealthServer` the main port serves, so both report the same statuses.
///
/// The type admits nothing but `grpc.health.v1.Health`, and that says only whether services are
/// serving, so the non-loopback warning does not apply.
pub async fn serve_health<T: Health>(
    health: HealthServer<T>,
    on: Listen,
    shutdown: impl Future<Output = ()>,
) -> Result<(), ServeError> {
    serve_inner(
        Routes::new(health),
        on,
        &ServerSecurity::insecure(),
        shutdown,
        &ServeOptions::default(),
        Kind::HealthOnly,
    )
    .await
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    Full,
    HealthOnly,
}

// The one `Server::builder` of the codebase (clippy.toml refuses it everywhere else).
#[allow(clippy::disallowed_methods)]
async fn serve_inner(
    routes: Routes,
    on: Listen,
    security: &ServerSecurity,
    shutdown: impl Future<Output = ()>,
    options: &ServeOptions,
    kind: Kind,
) -> Result<(), ServeError> {
    let mut builder = Server::builder()
        .http2_keepalive_interval(Some(options.keepalive_interval))
        .http2_keepalive_timeout(Some(options.keepalive_timeout))
        .initial_stream_window_size(Some(options.stream_window))
        .initial_connection_window_size(Some(options.connection_window));
    if let Some(tls) = &security.tls {
        builder = builder
            .tls_config(server_tls_config(tls, options))
            .map_err(|e| ServeError::Tls {
                origin: format!("{} / {}", tls.cert_pem.origin(), tls.key_pem.origin()),
                detail: error_chain(&e),
            })?;
    }
    let mut server = builder.layer(AuthLayer::new(
        security.token.clone(),
        security.exempt_health,
    ));
    let router = server.add_routes(routes);

    // The grace period starts when `shutdown` completes.
    let (fired_tx, fired_rx) = tokio::sync::oneshot::channel::<()>();
    let signal = async move {
        shutdown.await;
        let _ = fired_tx.send(());
    };
    let grace = options.drain_grace;
    let grace_over = async move {
        match fired_rx.await {
            Ok(()) => tokio::time::sleep(grace).await,
            Err(_) => std::future::pending().await,
        }
    };

    let tls = if kind == Kind::HealthOnly {
        "plaintext, health only"
    } else if security.tls.is_some() {
        if security
            .tls
            .as_ref()
            .is_some_and(|t| t.client_ca_pem.is_some())
        {
            "mTLS"
        } else {
            "TLS"
        }
    } else {
        "plaintext"
    };
    let token = security.token.is_some();
    let result = match on {
        Listen::Tcp(listener) => {
            let addr = listener.local_addr().map_err(ServeError::Listener)?;
            let warnings = match kind {
                Kind::Full => exposure_warnings(addr, security),
                Kind::HealthOnly => Vec::new(),
            };
            for line in warnings {
                tracing::warn!(%addr, "{line}");
                eprintln!("WARNING: {line}");
            }
            tracing::info!(%addr, tls, token, "serving");
            let incoming = TcpIncoming::from(listener)
                .with_nodelay(Some(true))
                .with_keepalive(Some(Duration::from_secs(60)));
            tokio::select! {
                r = router.serve_with_incoming_shutdown(incoming, signal) => r,
                () = grace_over => {
                    tracing::warn!(%addr, ?grace, "calls still open after the shutdown grace period; leaving them");
                    Ok(())
                }
            }
        }
        Listen::InMemory(listener) => {
            tracing::debug!(tls, token, "serving in memory");
            let incoming = ReceiverStream::new(listener.rx).map(Ok::<_, io::Error>);
            tokio::select! {
                r = router.serve_with_incoming_shutdown(incoming, signal) => r,
                () = grace_over => Ok(()),
            }
        }
    };
    result.map_err(|source| ServeError::Serve {
        detail: error_chain(&source),
        source,
    })
}

fn server_tls_config(tls: &ServerTls, options: &ServeOptions) -> ServerTlsConfig {
    let mut config = ServerTlsConfig::new()
        .identity(Identity::from_pem(
            tls.cert_pem.bytes(),
            tls.key_pem.bytes(),
        ))
        .timeout(options.tls_handshake_timeout);
    if let Some(ca) = &tls.client_ca_pem {
        config = config
            .client_ca_root(Certificate::from_pem(ca.bytes()))
            .client_auth_optional(false);
    }
    config
}

/// The warnings for serving on `addr` with `security`: loud when a non-loopback address has no
/// token, milder when the token would travel in cleartext.
pub fn exposure_warnings(addr: SocketAddr, security: &ServerSecurity) -> Vec<String> {
    let loopback = addr.ip().to_canonical().is_loopback();
    let mut out = Vec::new();
    if loopback {
        return out;
    }
    if security.token.is_none() {
        out.push(format!(
            "SECURITY: serving on {addr}, which is not a loopback address, WITHOUT A TOKEN: \
             anyone who can reach it can call every RPC. Set --token-file or ${}.",
            crate::security::TOKEN_ENV
        ));
    } else if security.tls.is_none() {
        out.push(format!(
            "SECURITY: serving on {addr} without TLS: the token travels in cleartext. \
             Set --tls-cert and --tls-key."
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::security::Secret;

    fn with_token() -> ServerSecurity {
        ServerSecurity {
            token: Some(Secret::new("t").expect("valid")),
            ..ServerSecurity::default()
        }
    }

    #[test]
    fn loopback_never_warns() {
        for a in ["127.0.0.1:1", "[::1]:1", "[::ffff:127.0.0.1]:1"] {
            let addr: SocketAddr = a.parse().expect("addr");
            assert!(
                exposure_warnings(addr, &ServerSecurity::insecure()).is_empty(),
                "{a}"
            );
        }
    }

    #[test]
    fn any_or_external_address_without_token_warns_loudly() {
        for a in ["0.0.0.0:50051", "[::]:50051", "10.1.2.3:50051"] {
            let addr: SocketAddr = a.parse().expect("addr");
            let w = exposure_warnings(addr, &ServerSecurity::insecure());
            assert_eq!(w.len(), 1, "{a}");
            assert!(w[0].contains("WITHOUT A TOKEN"), "{}", w[0]);
        }
    }

    #[test]
    fn token_without_tls_on_external_address_warns_about_cleartext() {
        let addr: SocketAddr = "0.0.0.0:1".parse().expect("addr");
        let w = exposure_warnings(addr, &with_token());
        assert_eq!(w.len(), 1);
        assert!(w[0].contains("cleartext"));
    }
}
