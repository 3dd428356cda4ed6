//! The bearer token on the wire, both ends.
//!
//! Server: [`AuthLayer`] wraps every route of a `tonic::transport::Server`. A call without
//! `authorization: Bearer <token>`, or with another token, is answered `Unauthenticated` right
//! there: the service never sees the request, so nothing it carries is stored. The token is
//! compared in constant time (`subtle`); only its length can leak through timing.
//!
//! Client: [`CallDefaults`] is a tonic interceptor that adds the header to every call, and a
//! default deadline (`grpc-timeout`) to every call that does not set its own.

use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;

use subtle::ConstantTimeEq;
use tonic::metadata::{AsciiMetadataValue, MetadataValue};
use tonic::service::Interceptor;
use tonic::{Request, Status};
use tower::{Layer, Service};

use crate::security::Secret;

/// The gRPC health service's path prefix (exempt from the token when configured so).
pub const HEALTH_PATH_PREFIX: &str = "/grpc.health.v1.Health/";

const AUTHORIZATION: &str = "authorization";

/// Checks the bearer token on every call. Without a token configured it lets everything through.
#[derive(Clone, Debug)]
pub struct AuthLayer {
    token: Option<Secret>,
    exempt_health: bool,
}

impl AuthLayer {
    /// Require `token` (when `Some`) on every call; `exempt_health` lets health checks through.
    pub fn new(token: Option<Secret>, exempt_health: bool) -> Self {
        Self {
            token,
            exempt_health,
        }
    }
}

impl<S> Layer<S> for AuthLayer {
    type Service = AuthService<S>;

    fn layer(&self, inner: S) -> Self::Service {
        AuthService {
            inner,
            token: self.token.clone(),
            exempt_health: self.exempt_health,
        }
    }
}

/// The service [`AuthLayer`] makes.
#[derive(Clone, Debug)]
pub struct AuthService<S> {
    inner: S,
    token: Option<Secret>,
    exempt_health: bool,
}

/// Why a call was turned away.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// No `authorization` header.
    Missing,
    /// A header that is not `Bearer <token>`.
    Malformed,
    /// The wrong token.
    Wrong,
}

impl Rejection {
    fn message(self) -> &'static str {
        match self {
            Rejection::Missing => "missing bearer token (authorization: Bearer <token>)",
            Rejection::Malformed => "malformed authorization header; expected \"Bearer <token>\"",
            Rejection::Wrong => "invalid bearer token",
        }
    }
}

/// Checks an `authorization` header value against the expected token.
pub fn check_bearer(header: Option<&[u8]>, expected: &Secret) -> Result<(), Rejection> {
    let header = header.ok_or(Rejection::Missing)?;
    let (scheme, token) = match header.iter().position(|&b| b == b' ') {
        Some(i) => (&header[..i], &header[i + 1..]),
        None => return Err(Rejection::Malformed),
    };
    if !scheme.eq_ignore_ascii_case(b"bearer") {
        return Err(Rejection::Malformed);
    }
    if bool::from(token.ct_eq(expected.expose().as_bytes())) {
        Ok(())
    } else {
        Err(Rejection::Wrong)
    }
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send + 'static>>;

impl<S, B> Service<http::Request<B>> for AuthService<S>
where
    S: Service<http::Request<B>, Response = http::Response<tonic::body::Body>>,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = BoxFuture<Result<Self::Response, Self::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<B>) -> Self::Future {
        if let Some(expected) = &self.token {
            let exempt = self.exempt_health && req.uri().path().starts_with(HEALTH_PATH_PREFIX);
            if !exempt {
                let header = req.headers().get(AUTHORIZATION).map(|v| v.as_bytes());
                if let Err(why) = check_bearer(header, expected) {
                    tracing::debug!(path = req.uri().path(), reason = ?why, "call rejected");
                    // The request (and its body) is dropped here, unread.
                    let response = Status::unauthenticated(why.message()).into_http();
                    return Box::pin(std::future::ready(Ok(response)));
                }
            }
        }
        Box::pin(self.inner.call(req))
    }
}

/// What a client adds to every call: the bearer token, and a default deadline.
///
/// The deadline goes out as `grpc-timeout`, which both the client's channel and the server
/// enforce. A call that sets its own (`request.set_timeout(..)`) keeps it: long-lived streams
/// (an actor's `Insert`, `WatchWeights`) set a long one and rely on HTTP/2 keepalive to notice
/// a dead peer. (`Endpoint::timeout` is not used: it caps every call, streams included, and can't
/// be raised per call.)
#[derive(Clone, Debug, Default)]
pub struct CallDefaults {
    authorization: Option<AsciiMetadataValue>,
    timeout: Option<Duration>,
}

impl CallDefaults {
    /// Send `token` (when `Some`) and give calls without a deadline `timeout` (when `Some`).
    pub fn new(token: Option<&Secret>, timeout: Option<Duration>) -> Self {
        let authorization = token.and_then(|t| {
            // A `Secret` is visible ASCII, so this always parses.
            let mut v: AsciiMetadataValue =
                MetadataValue::try_from(format!("Bearer {}", t.expose())).ok()?;
            v.set_sensitive(true);
            Some(v)
        });
        Self {
            authorization,
            timeout,
        }
    }
}

impl Interceptor for CallDefaults {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.authorization {
            req.metadata_mut().insert(AUTHORIZATION, v.clone());
        }
        if let Some(t) = self.timeout
            && !req.metadata().contains_key("grpc-timeout")
        {
            req.set_timeout(t);
        }
        Ok(req)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn secret(s: &str) -> Secret {
        Secret::new(s).expect("valid token")
    }

    #[test]
    fn bearer_check_accepts_only_the_exact_token() {
        let t = secret("abc");
        assert_eq!(check_bearer(Some(b"Bearer abc"), &t), Ok(()));
        assert_eq!(check_bearer(Some(b"bearer abc"), &t), Ok(()));
        assert_eq!(check_bearer(Some(b"Bearer abd"), &t), Err(Rejection::Wrong));
        assert_eq!(check_bearer(Some(b"Bearer ab"), &t), Err(Rejection::Wrong));
        assert_eq!(
            check_bearer(Some(b"Bearer abcd"), &t),
            Err(Rejection::Wrong)
        );
        assert_eq!(check_bearer(Some(b"Bearer "), &t), Err(Rejection::Wrong));
        assert_eq!(
            check_bearer(Some(b"Basic abc"), &t),
            Err(Rejection::Malformed)
        );
        assert_eq!(check_bearer(Some(b"abc"), &t), Err(Rejection::Malformed));
        assert_eq!(check_bearer(None, &t), Err(Rejection::Missing));
    }

    #[test]
    fn call_defaults_add_token_and_default_deadline_but_keep_an_explicit_one() {
        let t = secret("tok");
        let mut d = CallDefaults::new(Some(&t), Some(Duration::from_secs(3)));
        let req = d.call(Request::new(())).expect("intercepted");
        assert_eq!(
            req.metadata()
                .get("authorization")
                .and_then(|v| v.to_str().ok()),
            Some("Bearer tok")
        );
        assert_eq!(
            req.metadata()
                .get("grpc-timeout")
                .and_then(|v| v.to_str().ok()),
            Some("3000000u")
        );

        let mut own = Request::new(());
        own.set_timeout(Duration::from_secs(3600));
        let req = d.call(own).expect("intercepted");
        let own_timeout = req
            .metadata()
            .get("grpc-timeout")
            .and_then(|v| v.to_str().ok());
        assert_ne!(own_timeout, Some("3000000u"));
        assert!(own_timeout.is_some());
    }

    #[test]
    fn call_defaults_without_settings_add_nothing() {
        let mut d = CallDefaults::new(None, None);
        let req = d.call(Request::new(())).expect("intercepted");
        assert!(req.metadata().is_empty());
    }
}
