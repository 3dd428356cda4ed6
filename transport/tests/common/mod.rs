//! Test fixtures: certificates made with rcgen, a health service plus a recording "store"
//! service, a server runner, and a TCP proxy that can go silent.

#![allow(dead_code)]

use std::convert::Infallible;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::task::{Context, Poll};
use std::time::Duration;

use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DnType, ExtendedKeyUsagePurpose, IsCa,
    KeyPair, KeyUsagePurpose,
};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tonic::server::NamedService;
use tonic::service::Routes;
use tonic::{Request, Response, Status};
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::{HealthCheckRequest, HealthCheckResponse};
use tonic_health::server::HealthReporter;
use tonic_prost::ProstCodec;
use transport::{
    AuthChannel, ClientSecurity, ClientTls, ConnectOptions, Listen, Pem, Secret, ServeError,
    ServeOptions, ServerSecurity, ServerTls,
};

pub struct Pki {
    pub ca: Pem,
    pub server_cert: Pem,
    pub server_key: Pem,
    pub client_cert: Pem,
    pub client_key: Pem,
    /// A CA that signed nothing the server or client use.
    pub other_ca: Pem,
    /// A client certificate from `other_ca`.
    pub other_client_cert: Pem,
    pub other_client_key: Pem,
}

fn ca(name: &str) -> CertifiedIssuer<'static, KeyPair> {
    let mut p = CertificateParams::new(Vec::<String>::new()).expect("params");
    p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    p.distinguished_name.push(DnType::CommonName, name);
    p.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    CertifiedIssuer::self_signed(p, KeyPair::generate().expect("key")).expect("CA")
}

fn leaf(
    issuer: &CertifiedIssuer<'static, KeyPair>,
    sans: &[&str],
    usage: ExtendedKeyUsagePurpose,
    name: &str,
) -> (Pem, Pem) {
    let mut p = CertificateParams::new(sans.iter().map(|s| s.to_string()).collect::<Vec<_>>())
        .expect("params");
    p.distinguished_name.push(DnType::CommonName, name);
    p.extended_key_usages = vec![usage];
    let key = KeyPair::generate().expect("key");
    let cert = p.signed_by(&key, issuer).expect("sign");
    (
        Pem::new(cert.pem(), format!("{name}.crt")),
        Pem::new(key.serialize_pem(), format!("{name}.key")),
    )
}

pub fn pki() -> &'static Pki {
    static PKI: OnceLock<Pki> = OnceLock::new();
    PKI.get_or_init(|| {
        let root = ca("hwr test CA");
        let other = ca("unrelated CA");
        let (server_cert, server_key) = leaf(
            &root,
            &["localhost", "127.0.0.1"],
            ExtendedKeyUsagePurpose::ServerAuth,
            "server",
        );
        let (client_cert, client_key) = leaf(
            &root,
            &["actor-1"],
            ExtendedKeyUsagePurpose::ClientAuth,
            "client",
        );
        let (other_client_cert, other_client_key) = leaf(
            &other,
            &["intruder"],
            ExtendedKeyUsagePurpose::ClientAuth,
            "other-client",
        );
        Pki {
            ca: Pem::new(root.pem(), "ca.crt"),
            server_cert,
            server_key,
            client_cert,
            client_key,
            other_ca: Pem::new(other.pem(), "other-ca.crt"),
            other_client_cert,
            other_client_key,
        }
    })
}

pub fn server_tls(mtls: bool) -> ServerTls {
    let p = pki();
    ServerTls {
        cert_pem: p.server_cert.clone(),
        key_pem: p.server_key.clone(),
        client_ca_pem: mtls.then(|| p.ca.clone()),
    }
}

pub fn client_tls(ca: &Pem, identity: Option<(&Pem, &Pem)>) -> ClientTls {
    ClientTls {
        ca_pem: ca.clone(),
        domain: Some("localhost".into()),
        identity: identity.map(|(c, k)| (c.clone(), k.clone())),
    }
}

pub fn token(s: &str) -> Secret {
    Secret::new(s).expect("valid token")
}

pub fn server_sec(tls: Option<ServerTls>, tok: Option<&str>) -> ServerSecurity {
    ServerSecurity {
        tls,
        token: tok.map(token),
        ..ServerSecurity::default()
    }
}

pub fn client_sec(tls: Option<ClientTls>, tok: Option<&str>) -> ClientSecurity {
    ClientSecurity {
        tls,
        token: tok.map(token),
    }
}

/// Short timeouts so failures show in well under a second.
pub fn fast_opts() -> ConnectOptions {
    ConnectOptions {
        connect_timeout: Duration::from_millis(500),
        request_timeout: Some(Duration::from_secs(2)),
        keepalive_interval: Duration::from_millis(300),
        keepalive_timeout: Duration::from_millis(300),
        backoff: transport::BackoffConfig {
            base: Duration::from_millis(20),
            cap: Duration::from_millis(200),
        },
        max_attempts: Some(3),
        deadline: Duration::from_secs(3),
    }
}

/// A gRPC service `hwr.test.Store` whose every call counts as one stored item. Proves that a
/// rejected call never reached the service.
#[derive(Clone, Default)]
pub struct Store {
    pub stored: Arc<AtomicUsize>,
}

impl NamedService for Store {
    const NAME: &'static str = "hwr.test.Store";
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send + 'static>>;

struct Put(Arc<AtomicUsize>);

impl tonic::server::UnaryService<HealthCheckRequest> for Put {
    type Response = HealthCheckResponse;
    type Future = std::future::Ready<Result<Response<HealthCheckResponse>, Status>>;

    fn call(&mut self, _req: Request<HealthCheckRequest>) -> Self::Future {
        self.0.fetch_add(1, Ordering::SeqCst);
        std::future::ready(Ok(Response::new(HealthCheckResponse { status: 1 })))
    }
}

impl tower::Service<http::Request<tonic::body::Body>> for Store {
    type Response = http::Response<tonic::body::Body>;
    type Error = Infallible;
    type Future = BoxFuture<Result<Self::Response, Infallible>>;

    fn poll_ready(&mut self, _cx: &mut Context<'_>) -> Poll<Result<(), Infallible>> {
        Poll::Ready(Ok(()))
    }

    fn call(&mut self, req: http::Request<tonic::body::Body>) -> Self::Future {
        let stored = self.stored.clone();
        Box::pin(async move {
            let mut grpc = tonic::server::Grpc::new(ProstCodec::default());
            Ok(grpc.unary(Put(stored), req).await)
        })
    }
}

/// Calls `hwr.test.Store/Put` once.
pub async fn put(channel: AuthChannel) -> Result<(), Status> {
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready()
        .await
        .map_err(|e| Status::unavailable(transport::error_chain(&e)))?;
    grpc.unary::<HealthCheckRequest, HealthCheckResponse, _>(
        Request::new(HealthCheckRequest {
            service: "item".into(),
        }),
        http::uri::PathAndQuery::from_static("/hwr.test.Store/Put"),
        ProstCodec::default(),
    )
    .await
    .map(|_| ())
}

/// Calls `grpc.health.v1.Health/Check` for the whole server.
pub async fn check(channel: AuthChannel) -> Result<i32, Status> {
    HealthClient::new(channel)
        .check(HealthCheckRequest {
            service: String::new(),
        })
        .await
        .map(|r| r.into_inner().status)
}

pub struct Running {
    pub addr: Option<SocketAddr>,
    pub store: Store,
    pub health: HealthReporter,
    stop: Option<oneshot::Sender<()>>,
    task: JoinHandle<Result<(), ServeError>>,
}

impl Running {
    pub fn url(&self, scheme: &str) -> String {
        format!("{scheme}://{}", self.addr.expect("a TCP server"))
    }

    pub fn stored(&self) -> usize {
        self.store.stored.load(Ordering::SeqCst)
    }

    /// Stops the server and returns what `serve` returned.
    pub async fn stop(mut self) -> Result<(), ServeError> {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        (&mut self.task).await.expect("server task")
    }

    /// Waits for `serve` to return on its own (it failed).
    pub async fn join(self) -> Result<(), ServeError> {
        self.task.await.expect("server task")
    }
}

pub async fn start(listen: Listen, security: ServerSecurity) -> Running {
    start_with(listen, security, ServeOptions::default()).await
}

pub async fn start_with(listen: Listen, security: ServerSecurity, opts: ServeOptions) -> Running {
    let addr = listen.local_addr();
    let (health, health_service) = tonic_health::server::health_reporter();
    let store = Store::default();
    let routes = Routes::new(health_service).add_service(store.clone());
    let (tx, rx) = oneshot::channel::<()>();
    let task = tokio::spawn(async move {
        transport::serve_with(
            routes,
            listen,
            &security,
            async {
                let _ = rx.await;
            },
            &opts,
        )
        .await
    });
    Running {
        addr,
        store,
        health,
        stop: Some(tx),
        task,
    }
}

/// A listener on a free loopback port.
pub async fn bind_loopback() -> Listen {
    Listen::bind("127.0.0.1:0".parse().expect("addr"))
        .await
        .expect("bind")
}

pub async fn start_tcp(security: ServerSecurity) -> Running {
    start(bind_loopback().await, security).await
}

/// A loopback port that nothing listens on (bound, then released).
pub async fn free_port() -> SocketAddr {
    let l = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    l.local_addr().expect("addr")
}

/// A TCP proxy to `upstream` that goes silent, keeping its sockets open, once `freeze` is set:
/// the peer looks alive to TCP but never answers again.
pub async fn freezable_proxy(upstream: SocketAddr) -> (SocketAddr, Arc<AtomicBool>) {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    let frozen = Arc::new(AtomicBool::new(false));
    let f = frozen.clone();
    tokio::spawn(async move {
        while let Ok((down, _)) = listener.accept().await {
            let Ok(up) = TcpStream::connect(upstream).await else {
                continue;
            };
            let (dr, dw) = down.into_split();
            let (ur, uw) = up.into_split();
            tokio::spawn(pump(dr, uw, f.clone()));
            tokio::spawn(pump(ur, dw, f.clone()));
        }
    });
    (addr, frozen)
}

async fn pump(
    mut from: tokio::net::tcp::OwnedReadHalf,
    mut to: tokio::net::tcp::OwnedWriteHalf,
    frozen: Arc<AtomicBool>,
) {
    let mut buf = vec![0u8; 16 * 1024];
    loop {
        let n = match from.read(&mut buf).await {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        if frozen.load(Ordering::SeqCst) {
            // Hold both halves open, forward nothing, for the rest of the test.
            tokio::time::sleep(Duration::from_secs(120)).await;
            return;
        }
        if to.write_all(&buf[..n]).await.is_err() {
            return;
        }
    }
}

/// A TCP server that accepts connections and never says a word.
pub async fn silent_server() -> SocketAddr {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(async move {
        let mut held = Vec::new();
        while let Ok((s, _)) = listener.accept().await {
            held.push(s);
        }
    });
    addr
}

pub const SERVING: i32 = tonic_health::pb::health_check_response::ServingStatus::Serving as i32;
