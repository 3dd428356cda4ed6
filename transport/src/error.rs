//! The crate's errors.

use std::error::Error as StdError;
use std::path::PathBuf;
use std::time::Duration;

/// Loading security material (files, environment).
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// A file could not be read.
    #[error("could not read the {what} {path}: {source}")]
    Read {
        /// What the file was meant to be.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A file has no PEM block in it.
    #[error("the {what} {path} is not a PEM file (no \"-----BEGIN \" line)")]
    NotPem {
        /// What the file was meant to be.
        what: &'static str,
        /// The file.
        path: PathBuf,
    },
    /// A token that can't be used.
    #[error("bad token: {0}")]
    BadToken(String),
    /// Flags that only make sense together were given alone.
    #[error("incomplete TLS settings: {0}")]
    Incomplete(&'static str),
}

/// Serving failed.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The TLS settings were refused (bad certificate or key PEM, mismatched key, ...).
    #[error("the server's TLS settings were refused ({origin}): {detail}")]
    Tls {
        /// Which files.
        origin: String,
        /// The error chain, rendered.
        detail: String,
    },
    /// The listener could not tell its address.
    #[error("could not read the listener's address: {0}")]
    Listener(#[source] std::io::Error),
    /// The server stopped with an error.
    #[error("the server failed: {detail}")]
    Serve {
        /// The error chain, rendered.
        detail: String,
        /// The error.
        #[source]
        source: tonic::transport::Error,
    },
}

/// Connecting failed.
#[derive(Debug, thiserror::Error)]
pub enum ConnectError {
    /// The target or the settings don't fit together (bad URL, `https://` without TLS
    /// settings, TLS settings the client refused, ...). Not retried.
    #[error("cannot connect to {target}: {reason}")]
    Config {
        /// The target.
        target: String,
        /// What is wrong.
        reason: String,
    },
    /// The peer answered, but the TLS handshake failed: a certificate from an unknown CA, the
    /// wrong name, a missing client certificate, or a peer that doesn't speak TLS. Not retried:
    /// it would fail the same way again.
    #[error("TLS with {target} failed: {detail}")]
    Tls {
        /// The target.
        target: String,
        /// The error chain, rendered.
        detail: String,
    },
    /// The in-memory server was dropped; it won't come back.
    #[error("the in-memory server for {target} is gone")]
    InMemoryClosed {
        /// The target.
        target: String,
    },
    /// Every attempt failed and the attempt budget or the overall deadline ran out.
    #[error(
        "could not connect to {target}: {attempts} attempt(s) over {elapsed:.1?} failed; last error: {detail}"
    )]
    GaveUp {
        /// The target.
        target: String,
        /// How many attempts were made.
        attempts: u32,
        /// How long it took.
        elapsed: Duration,
        /// The last attempt's error chain, rendered.
        detail: String,
    },
}

/// Renders an error and all its sources as `a: b: c` (tonic's own `Display` says only
/// "transport error").
pub fn error_chain(err: &(dyn StdError + 'static)) -> String {
    let mut out = err.to_string();
    let mut source = err.source();
    while let Some(s) = source {
        let text = s.to_string();
        if !out.ends_with(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        source = s.source();
    }
    out
}
