//! Security settings: TLS material and the bearer token, for servers and for clients.
//!
//! These are plain data. They are built from files (`--tls-cert`, `--tls-key`,
//! `--tls-client-ca`, `--tls-ca`, `--token-file`) or the environment (`HWR_TOKEN`); the CLI and
//! the TOML config map onto the constructors here. [`serve`](crate::serve) and
//! [`connect`](crate::connect) turn them into tonic/rustls configuration.

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::error::LoadError;

/// The environment variable a token may be read from.
pub const TOKEN_ENV: &str = "HWR_TOKEN";

/// A shared bearer token. Its `Debug` output never shows the value.
///
/// A token is 1 to 4096 visible ASCII characters (no spaces), so it always fits in an
/// `authorization: Bearer <token>` header.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(Arc<str>);

impl Secret {
    /// The longest token accepted.
    pub const MAX_LEN: usize = 4096;

    /// Checks and wraps a token.
    pub fn new(token: impl Into<String>) -> Result<Self, LoadError> {
        let token: String = token.into();
        if token.is_empty() {
            return Err(LoadError::BadToken("the token is empty".into()));
        }
        if token.len() > Self::MAX_LEN {
            return Err(LoadError::BadToken(format!(
                "the token is {} bytes long, more than {}",
                token.len(),
                Self::MAX_LEN
            )));
        }
        if let Some(pos) = token.bytes().position(|b| !b.is_ascii_graphic()) {
            return Err(LoadError::BadToken(format!(
                "the token has a character that is not visible ASCII at byte {pos} \
                 (spaces and control characters can't go in an authorization header)"
            )));
        }
        Ok(Self(token.into()))
    }

    /// Reads a token from a file. Surrounding whitespace (a trailing newline) is trimmed.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, LoadError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| LoadError::Read {
            what: "token file",
            path: path.to_path_buf(),
            source,
        })?;
        Self::new(text.trim()).map_err(|e| match e {
            LoadError::BadToken(why) => LoadError::BadToken(format!("{}: {why}", path.display())),
            other => other,
        })
    }

    /// Reads a token from the environment variable `var` ([`TOKEN_ENV`] by convention).
    /// `Ok(None)` when it is unset or empty.
    pub fn from_env(var: &str) -> Result<Option<Self>, LoadError> {
        match std::env::var(var) {
            Ok(v) if v.trim().is_empty() => Ok(None),
            Ok(v) => Self::new(v.trim()).map(Some),
            Err(std::env::VarError::NotPresent) => Ok(None),
            Err(std::env::VarError::NotUnicode(_)) => {
                Err(LoadError::BadToken(format!("${var} is not valid Unicode")))
            }
        }
    }

    /// The token itself. Handle with care: don't log it.
    pub fn expose(&self) -> &str {
        &self.0
    }
}

impl fmt::Debug for Secret {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Secret(<redacted>)")
    }
}

/// A PEM file's bytes, remembered with where they came from for error messages.
#[derive(Clone, PartialEq, Eq)]
pub struct Pem {
    bytes: Arc<[u8]>,
    origin: Arc<str>,
}

impl Pem {
    /// PEM text held in memory; `origin` names it in errors.
    pub fn new(bytes: impl Into<Vec<u8>>, origin: impl Into<String>) -> Self {
        let origin: String = origin.into();
        Self {
            bytes: bytes.into().into(),
            origin: origin.into(),
        }
    }

    /// Reads a PEM file. Checks only that it looks like PEM; rustls checks the contents when the
    /// server starts or the client connects.
    pub fn from_file(what: &'static str, path: impl AsRef<Path>) -> Result<Self, LoadError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| LoadError::Read {
            what,
            path: path.to_path_buf(),
            source,
        })?;
        if !bytes.windows(11).any(|w| w == b"-----BEGIN ") {
            return Err(LoadError::NotPem {
                what,
                path: path.to_path_buf(),
            });
        }
        Ok(Self::new(bytes, path.display().to_string()))
    }

    /// The raw bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.bytes
    }

    /// Where the bytes came from (a path, or what `new` was told).
    pub fn origin(&self) -> &str {
        &self.origin
    }
}

impl fmt::Debug for Pem {
    // Key material never goes into logs: show only where it came from.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Pem({})", self.origin)
    }
}

/// A server's TLS identity, and the CA that client certificates must chain to (mTLS).
#[derive(Debug, Clone)]
pub struct ServerTls {
    /// The server's certificate chain.
    pub cert_pem: Pem,
    /// The server's private key.
    pub key_pem: Pem,
    /// When set, every client must present a certificate signed by this CA (mTLS).
    pub client_ca_pem: Option<Pem>,
}

impl ServerTls {
    /// Loads `--tls-cert`, `--tls-key` and the optional `--tls-client-ca`.
    pub fn from_files(
        cert: impl AsRef<Path>,
        key: impl AsRef<Path>,
        client_ca: Option<&Path>,
    ) -> Result<Self, LoadError> {
        Ok(Self {
            cert_pem: Pem::from_file("TLS certificate", cert)?,
            key_pem: Pem::from_file("TLS key", key)?,
            client_ca_pem: client_ca
                .map(|p| Pem::from_file("TLS client CA", p))
                .transpose()?,
        })
    }
}

/// What a client trusts, which name it expects, and the certificate it shows (mTLS).
#[derive(Debug, Clone)]
pub struct ClientTls {
    /// The CA the server's certificate must chain to. Only this CA is trusted: no system roots.
    pub ca_pem: Pem,
    /// The name the server's certificate must carry. `None`: the target URL's host.
    /// Required for in-memory targets.
    pub domain: Option<String>,
    /// The client's certificate and key, for servers that require mTLS.
    pub identity: Option<(Pem, Pem)>,
}

impl ClientTls {
    /// Loads `--tls-ca` and, for mTLS, `--tls-cert` / `--tls-key`.
    pub fn from_files(
        ca: impl AsRef<Path>,
        domain: Option<String>,
        identity: Option<(&Path, &Path)>,
    ) -> Result<Self, LoadError> {
        Ok(Self {
            ca_pem: Pem::from_file("TLS CA", ca)?,
            domain,
            identity: identity
                .map(|(c, k)| {
                    Ok::<_, LoadError>((
                        Pem::from_file("TLS client certificate", c)?,
                        Pem::from_file("TLS client key", k)?,
                    ))
                })
                .transpose()?,
        })
    }
}

/// How a server protects itself. `Default`: plaintext, no token.
#[derive(Debug, Clone)]
pub struct ServerSecurity {
    /// TLS, optionally with required client certificates. `None`: plaintext.
    pub tls: Option<ServerTls>,
    /// When set, every call must carry `authorization: Bearer <token>`, except health checks
    /// when `exempt_health` is set.
    pub token: Option<Secret>,
    /// Let `grpc.health.v1.Health` calls through without a token (default: `true`).
    ///
    /// Kubernetes' native gRPC probes and most load balancers can't send headers. The health
    /// service says only whether a service is serving, and still goes through TLS (and mTLS)
    /// when that is on.
    pub exempt_health: bool,
}

impl Default for ServerSecurity {
    fn default() -> Self {
        Self {
            tls: None,
            token: None,
            exempt_health: true,
        }
    }
}

impl ServerSecurity {
    /// Plaintext, no token: for tests and loopback-only development.
    pub fn insecure() -> Self {
        Self::default()
    }

    /// Builds the server settings from the CLI's file paths. `token_file` wins over
    /// `$HWR_TOKEN`; with neither there is no token.
    pub fn from_paths(paths: &ServerSecurityPaths) -> Result<Self, LoadError> {
        let tls = match (&paths.tls_cert, &paths.tls_key) {
            (Some(cert), Some(key)) => Some(ServerTls::from_files(
                cert,
                key,
                paths.tls_client_ca.as_deref(),
            )?),
            (None, None) if paths.tls_client_ca.is_some() => {
                return Err(LoadError::Incomplete(
                    "--tls-client-ca needs --tls-cert and --tls-key",
                ));
            }
            (None, None) => None,
            _ => {
                return Err(LoadError::Incomplete(
                    "--tls-cert and --tls-key go together",
                ));
            }
        };
        Ok(Self {
            tls,
            token: load_token(paths.token_file.as_deref())?,
            exempt_health: true,
        })
    }
}

/// How a client proves itself and what it trusts. `Default`: plaintext, no token.
#[derive(Debug, Clone, Default)]
pub struct ClientSecurity {
    /// TLS. Required for `https://` targets; must be `None` for `http://` ones.
    pub tls: Option<ClientTls>,
    /// Sent as `authorization: Bearer <token>` on every call.
    pub token: Option<Secret>,
}

impl ClientSecurity {
    /// Plaintext, no token.
    pub fn insecure() -> Self {
        Self::default()
    }

    /// Builds the client settings from the CLI's file paths. `token_file` wins over
    /// `$HWR_TOKEN`.
    pub fn from_paths(paths: &ClientSecurityPaths) -> Result<Self, LoadError> {
        let identity = match (&paths.tls_cert, &paths.tls_key) {
            (Some(c), Some(k)) => Some((c.as_path(), k.as_path())),
            (None, None) => None,
            _ => {
                return Err(LoadError::Incomplete(
                    "--tls-cert and --tls-key go together",
                ));
            }
        };
        let tls = match &paths.tls_ca {
            Some(ca) => Some(ClientTls::from_files(
                ca,
                paths.tls_domain.clone(),
                identity,
            )?),
            None if identity.is_some() => {
                return Err(LoadError::Incomplete(
                    "a client certificate (--tls-cert/--tls-key) needs --tls-ca",
                ));
            }
            None => None,
        };
        Ok(Self {
            tls,
            token: load_token(paths.token_file.as_deref())?,
        })
    }
}

/// The server-side flags, as paths (what `clap`/TOML produce).
#[derive(Debug, Clone, Default)]
pub struct ServerSecurityPaths {
    /// `--tls-cert`
    pub tls_cert: Option<PathBuf>,
    /// `--tls-key`
    pub tls_key: Option<PathBuf>,
    /// `--tls-client-ca` (turns on mTLS)
    pub tls_client_ca: Option<PathBuf>,
    /// `--token-file` (else `$HWR_TOKEN`)
    pub token_file: Option<PathBuf>,
}

/// The client-side flags, as paths.
#[derive(Debug, Clone, Default)]
pub struct ClientSecurityPaths {
    /// `--tls-ca` (turns on TLS)
    pub tls_ca: Option<PathBuf>,
    /// `--tls-domain` (else the target's host)
    pub tls_domain: Option<String>,
    /// `--tls-cert` (client certificate for mTLS)
    pub tls_cert: Option<PathBuf>,
    /// `--tls-key`
    pub tls_key: Option<PathBuf>,
    /// `--token-file` (else `$HWR_TOKEN`)
    pub token_file: Option<PathBuf>,
}

fn load_token(file: Option<&Path>) -> Result<Option<Secret>, LoadError> {
    match file {
        Some(path) => Secret::from_file(path).map(Some),
        None => Secret::from_env(TOKEN_ENV),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn secret_rejects_empty_spaces_and_control_chars() {
        assert!(Secret::new("").is_err());
        assert!(Secret::new("two words").is_err());
        assert!(Secret::new("tab\there").is_err());
        assert!(Secret::new("x".repeat(Secret::MAX_LEN + 1)).is_err());
        assert_eq!(
            Secret::new("s3cr3t-._~+/=").expect("valid").expose(),
            "s3cr3t-._~+/="
        );
    }

    #[test]
    fn secret_debug_is_redacted() {
        let s = Secret::new("hunter2").expect("valid");
        assert_eq!(format!("{s:?}"), "Secret(<redacted>)");
    }

    #[test]
    fn secret_from_file_trims_the_newline() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("token");
        #[allow(clippy::disallowed_methods)] // a test fixture, written directly
        std::fs::write(&path, "abc123\n").expect("write");
        assert_eq!(Secret::from_file(&path).expect("loads").expose(), "abc123");
        #[allow(clippy::disallowed_methods)] // a test fixture, written directly
        std::fs::write(&path, "\n").expect("write");
        let err = Secret::from_file(&path)
            .expect_err("empty token")
            .to_string();
        assert!(err.contains("empty"), "{err}");
    }

    #[test]
    fn missing_files_are_named_in_the_error() {
        let err = ServerTls::from_files("/nonexistent/cert.pem", "/nonexistent/key.pem", None)
            .expect_err("missing file")
            .to_string();
        assert!(err.contains("/nonexistent/cert.pem"), "{err}");
    }

    #[test]
    fn non_pem_files_are_rejected_on_load() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("cert.pem");
        #[allow(clippy::disallowed_methods)] // a test fixture, written directly
        std::fs::write(&path, "not a certificate").expect("write");
        let err = Pem::from_file("TLS certificate", &path).expect_err("not PEM");
        assert!(matches!(err, LoadError::NotPem { .. }), "{err:?}");
    }

    #[test]
    fn half_given_tls_flags_are_rejected() {
        let paths = ServerSecurityPaths {
            tls_cert: Some("/c.pem".into()),
            ..Default::default()
        };
        assert!(matches!(
            ServerSecurity::from_paths(&paths),
            Err(LoadError::Incomplete(_))
        ));
        let paths = ClientSecurityPaths {
            tls_cert: Some("/c.pem".into()),
            tls_key: Some("/k.pem".into()),
            ..Default::default()
        };
        assert!(matches!(
            ClientSecurity::from_paths(&paths),
            Err(LoadError::Incomplete(_))
        ));
    }
}
