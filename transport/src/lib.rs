//! How every hwr service is served and every client connects.
//!
//! # Layout
//! - [`security`]: the settings — [`ServerSecurity`] / [`ClientSecurity`], their TLS parts
//!   ([`ServerTls`], [`ClientTls`]) and the bearer token ([`Secret`]); loaded from files or
//!   `$HWR_TOKEN`.
//! - [`server`]: [`serve`] — any tonic `Routes` on a [`Listen`] (TCP or in memory), with TLS /
//!   mTLS, the token check on every call, keepalive, graceful shutdown with a grace period, and a
//!   loud warning when a non-loopback address has no token; [`serve_health`] — a plaintext,
//!   health-only port for Kubernetes' `grpc:` probes, which can send neither TLS nor a token.
//! - [`client`]: [`connect`] — a [`Target`] (URL or in memory) to an [`AuthChannel`], with
//!   connect timeout, default per-call deadline, keepalive, and the first connection retried with
//!   capped exponential backoff.
//! - [`auth`]: the token on the wire — [`AuthLayer`] (server, constant-time compare,
//!   `Unauthenticated` before the service sees the call) and [`CallDefaults`] (client).
//! - [`memory`]: the in-memory transport ([`in_memory`]) for whole-system tests.
//! - [`shutdown`]: [`Shutdown`], the one stop flag of a process, and [`termination_signal`], the
//!   one place SIGINT and SIGTERM are heard.
//! - [`backoff`]: [`Backoff`], capped exponential with jitter, for anything that reconnects.
//! - [`error`]: typed errors.
//!
//! # Architecture invariants
//! - **Every call is checked.** With a token set, a call without the right token is answered
//!   `Unauthenticated` by [`AuthLayer`] and never reaches the service. The only exemption is
//!   `grpc.health.v1.Health` when [`ServerSecurity::exempt_health`] is on (the default), because
//!   Kubernetes' gRPC probes can't send headers.
//! - **Every call has a deadline.** [`CallDefaults`] gives calls without one
//!   [`ConnectOptions::request_timeout`]; streams set their own, longer one.
//! - **No client waits forever on a dead peer.** Each connect attempt is bounded, the whole
//!   [`connect`] is bounded by [`ConnectOptions::deadline`], and HTTP/2 keepalive on both ends
//!   closes connections whose peer stops answering.
//! - TCP and in-memory differ only below the byte stream: TLS and the token work the same on both.
//!
//! # Example
//! ```no_run
//! # async fn f(routes: tonic::service::Routes) -> Result<(), Box<dyn std::error::Error>> {
//! use transport::*;
//! let (listener, connector) = in_memory();
//! tokio::spawn(async move {
//!     let security = ServerSecurity::insecure();
//!     serve(routes, Listen::InMemory(listener), &security, std::future::pending()).await
//! });
//! let channel = connect(Target::InMemory(connector), &ClientSecurity::insecure(),
//!     ConnectOptions::default()).await?;
//! # Ok(()) }
//! ```

pub mod auth;
pub mod backoff;
pub mod client;
pub mod error;
pub mod memory;
pub mod security;
pub mod server;
pub mod shutdown;

pub use auth::{AuthLayer, CallDefaults, HEALTH_PATH_PREFIX};
pub use backoff::{Backoff, BackoffConfig};
pub use client::{AuthChannel, ConnectOptions, Target, connect};
pub use error::{ConnectError, LoadError, ServeError, error_chain};
pub use memory::{InMemoryConnector, InMemoryListener, in_memory};
pub use security::{
    ClientSecurity, ClientSecurityPaths, ClientTls, Pem, Secret, ServerSecurity,
    ServerSecurityPaths, ServerTls, TOKEN_ENV,
};
pub use server::{Listen, ServeOptions, exposure_warnings, serve, serve_health, serve_with};
pub use shutdown::{Shutdown, TerminationSignal, termination_signal, triggered};
pub use tonic::transport::Channel;
