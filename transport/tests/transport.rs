//! Real servers over loopback TCP and in memory: TLS, mTLS, the token, deadlines, keepalive,
//! backoff. Certificates are made fresh by rcgen (see `common`).

mod common;

use std::time::{Duration, Instant};

use common::*;
use tonic::Code;
use tonic_health::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::{HealthCheckRequest, HealthCheckResponse};
use transport::{
    AuthChannel, ClientSecurity, ConnectError, ConnectOptions, Listen, ServeError, ServeOptions,
    ServerSecurity, Target, connect, in_memory,
};

/// A bound on anything that must not hang.
async fn within<T>(limit: Duration, what: &str, fut: impl Future<Output = T>) -> T {
    match tokio::time::timeout(limit, fut).await {
        Ok(v) => v,
        Err(_) => panic!("{what} did not finish within {limit:?}"),
    }
}

/// Asserts that less than `limit` has passed since `started`.
fn assert_quick(started: Instant, limit: Duration) {
    let elapsed = started.elapsed();
    assert!(elapsed < limit, "took {elapsed:?}, not under {limit:?}");
}

/// Connects with the short test timeouts (`fast_opts`); failing to connect fails the test.
async fn connect_ok(target: Target, sec: &ClientSecurity) -> AuthChannel {
    let shown = target.to_string();
    match connect(target, sec, fast_opts()).await {
        Ok(ch) => ch,
        Err(e) => panic!("connecting to {shown}: {e}"),
    }
}

/// A connect (with `fast_opts`) that must fail, and within 5 s.
async fn connect_err(target: Target, sec: &ClientSecurity, what: &str) -> ConnectError {
    within(
        Duration::from_secs(5),
        what,
        connect(target, sec, fast_opts()),
    )
    .await
    .expect_err(what)
}

/// `fast_opts`, but retrying with no attempt budget until `deadline`.
fn retrying_until(deadline: Duration) -> ConnectOptions {
    ConnectOptions {
        max_attempts: None,
        deadline,
        ..fast_opts()
    }
}

/// For a client that must not get through: where it was stopped, `connect: …` or `call: …`.
/// A call that succeeds fails the test.
async fn refusal(target: Target, sec: &ClientSecurity, opts: ConnectOptions, what: &str) -> String {
    match connect(target, sec, opts).await {
        Err(e) => format!("connect: {e}"),
        Ok(ch) => match put(ch).await {
            Err(status) => {
                assert_ne!(status.code(), Code::Ok);
                format!("call: {status}")
            }
            Ok(()) => panic!("{what}: the call got through"),
        },
    }
}

/// A health watch stream; it sets its own deadline, longer than the 2 s default.
async fn watch(ch: AuthChannel) -> tonic::Streaming<HealthCheckResponse> {
    let mut req = tonic::Request::new(HealthCheckRequest {
        service: String::new(),
    });
    req.set_timeout(Duration::from_secs(60));
    HealthClient::new(ch)
        .watch(req)
        .await
        .expect("watch")
        .into_inner()
}

#[tokio::test]
async fn plaintext_over_tcp() {
    let server = start_tcp(ServerSecurity::insecure()).await;
    let ch = connect_ok(Target::url(server.url("http")), &client_sec(None, None)).await;
    assert_eq!(check(ch.clone()).await.expect("health"), SERVING);
    put(ch).await.expect("put");
    assert_eq!(server.stored(), 1);
    server.stop().await.expect("clean stop");
}

#[tokio::test]
async fn tls_over_tcp_by_name_and_by_ip() {
    let p = pki();
    let server = start_tcp(server_sec(Some(server_tls(false)), None)).await;

    let by_name = client_sec(Some(client_tls(&p.ca, None)), None);
    let ch = connect_ok(Target::url(server.url("https")), &by_name).await;
    assert_eq!(check(ch.clone()).await.expect("health"), SERVING);
    put(ch).await.expect("put");

    // No domain: the name checked is the URL's host, here the IP SAN 127.0.0.1.
    let mut by_ip = client_tls(&p.ca, None);
    by_ip.domain = None;
    let by_ip = client_sec(Some(by_ip), None);
    let ch = connect_ok(Target::url(server.url("https")), &by_ip).await;
    put(ch).await.expect("put");
    assert_eq!(server.stored(), 2);
    server.stop().await.expect("clean stop");
}

#[tokio::test]
async fn tls_with_the_wrong_name_is_rejected() {
    let p = pki();
    let server = start_tcp(server_sec(Some(server_tls(false)), None)).await;
    let mut tls = client_tls(&p.ca, None);
    tls.domain = Some("replay.example".into());
    let tls = client_sec(Some(tls), None);
    let err = connect_err(Target::url(server.url("https")), &tls, "name mismatch").await;
    assert!(matches!(err, ConnectError::Tls { .. }), "{err}");
}

#[tokio::test]
async fn mtls_accepts_a_client_certificate_and_rejects_clients_without_one() {
    let p = pki();
    let server = start_tcp(server_sec(Some(server_tls(true)), None)).await;

    let with_cert = client_sec(
        Some(client_tls(&p.ca, Some((&p.client_cert, &p.client_key)))),
        None,
    );
    let ch = connect_ok(Target::url(server.url("https")), &with_cert).await;
    put(ch).await.expect("put with a client certificate");
    assert_eq!(server.stored(), 1);

    // In TLS 1.3 the client may finish its side of the handshake before the server checks the
    // certificate, so the refusal shows either at connect or on the first call. Either way it
    // must be a clean, quick error, and nothing is stored.
    let refused = |sec: ClientSecurity| {
        let url = server.url("https");
        async move {
            within(Duration::from_secs(5), "mTLS refusal", async {
                let what = "a client without a valid certificate";
                refusal(Target::url(url), &sec, fast_opts(), what).await
            })
            .await
        }
    };
    let no_cert = refused(client_sec(Some(client_tls(&p.ca, None)), None)).await;
    let foreign_cert = refused(client_sec(
        Some(client_tls(
            &p.ca,
            Some((&p.other_client_cert, &p.other_client_key)),
        )),
        None,
    ))
    .await;
    eprintln!("no cert: {no_cert}\nforeign cert: {foreign_cert}");
    assert!(no_cert.to_lowercase().contains("certificate"), "{no_cert}");
    let foreign = foreign_cert.to_lowercase();
    assert!(
        foreign.contains("unknownca") || foreign.contains("certificate"),
        "{foreign_cert}"
    );
    assert_eq!(server.stored(), 1);
    server.stop().await.expect("clean stop");
}

#[tokio::test]
async fn a_server_from_another_ca_is_rejected_without_retrying() {
    let p = pki();
    let server = start_tcp(server_sec(Some(server_tls(false)), None)).await;
    let started = Instant::now();
    let err = connect(
        Target::url(server.url("https")),
        &client_sec(Some(client_tls(&p.other_ca, None)), None),
        retrying_until(Duration::from_secs(20)),
    )
    .await
    .expect_err("unknown CA must fail");
    assert!(matches!(err, ConnectError::Tls { .. }), "{err}");
    assert!(
        err.to_string().to_lowercase().contains("certificate"),
        "the error should say why: {err}"
    );
    // Not retried until the 20 s deadline: a certificate error won't fix itself.
    assert_quick(started, Duration::from_secs(2));
    assert_eq!(server.stored(), 0);
}

#[tokio::test]
async fn plaintext_client_to_a_tls_server_fails_cleanly() {
    let server = start_tcp(server_sec(Some(server_tls(false)), None)).await;
    let outcome = within(Duration::from_secs(5), "plaintext to TLS", async {
        let target = Target::url(server.url("http"));
        let what = "a plaintext call to a TLS server";
        refusal(target, &client_sec(None, None), fast_opts(), what).await
    })
    .await;
    eprintln!("{outcome}");
    assert_eq!(server.stored(), 0);
    // The server survives the garbage and still serves TLS clients.
    let tls = client_sec(Some(client_tls(&pki().ca, None)), None);
    let ch = connect_ok(Target::url(server.url("https")), &tls).await;
    put(ch).await.expect("put");
}

#[tokio::test]
async fn tls_client_to_a_plaintext_server_fails_cleanly() {
    let server = start_tcp(ServerSecurity::insecure()).await;
    let tls = client_sec(Some(client_tls(&pki().ca, None)), None);
    let err = connect_err(Target::url(server.url("https")), &tls, "TLS to plaintext").await;
    eprintln!("{err}");
}

#[tokio::test]
async fn the_token_is_checked_on_every_call_and_rejected_data_is_not_stored() {
    let server = start_tcp(server_sec(None, Some("right-token"))).await;
    let url = server.url("http");
    let call = |tok: Option<&'static str>| {
        let url = url.clone();
        // It connects whatever the token: the token is checked per call.
        async move { put(connect_ok(Target::url(url), &client_sec(None, tok)).await).await }
    };

    call(Some("right-token")).await.expect("right token passes");
    assert_eq!(server.stored(), 1);

    let wrong = call(Some("wrong-token")).await.expect_err("wrong token");
    assert_eq!(wrong.code(), Code::Unauthenticated, "{wrong}");
    let prefix = call(Some("right-toke"))
        .await
        .expect_err("a prefix of the token");
    assert_eq!(prefix.code(), Code::Unauthenticated, "{prefix}");
    let missing = call(None).await.expect_err("no token");
    assert_eq!(missing.code(), Code::Unauthenticated, "{missing}");
    assert!(missing.message().contains("missing"), "{missing}");

    assert_eq!(server.stored(), 1, "a rejected call reached the service");
    server.stop().await.expect("clean stop");
}

#[tokio::test]
async fn health_is_exempt_from_the_token_unless_configured_otherwise() {
    let exempt = start_tcp(server_sec(None, Some("tok"))).await;
    let ch = connect_ok(Target::url(exempt.url("http")), &client_sec(None, None)).await;
    assert_eq!(
        check(ch.clone()).await.expect("health without token"),
        SERVING
    );
    let status = put(ch).await.expect_err("the store still needs the token");
    assert_eq!(status.code(), Code::Unauthenticated);

    let mut strict = server_sec(None, Some("tok"));
    strict.exempt_health = false;
    let strict = start_tcp(strict).await;
    let ch = connect_ok(Target::url(strict.url("http")), &client_sec(None, None)).await;
    let status = check(ch).await.expect_err("health needs the token now");
    assert_eq!(status.code(), Code::Unauthenticated);
    let with_token = client_sec(None, Some("tok"));
    let ch = connect_ok(Target::url(strict.url("http")), &with_token).await;
    assert_eq!(check(ch).await.expect("health with token"), SERVING);
}

#[tokio::test]
async fn token_over_mtls_both_checked() {
    let p = pki();
    let server = start_tcp(server_sec(Some(server_tls(true)), Some("tok"))).await;
    let tls = client_tls(&p.ca, Some((&p.client_cert, &p.client_key)));
    let right = client_sec(Some(tls.clone()), Some("tok"));
    let ch = connect_ok(Target::url(server.url("https")), &right).await;
    put(ch).await.expect("cert and token");
    let wrong = client_sec(Some(tls), Some("nope"));
    let ch = connect_ok(Target::url(server.url("https")), &wrong).await;
    assert_eq!(
        put(ch).await.expect_err("cert but wrong token").code(),
        Code::Unauthenticated
    );
    assert_eq!(server.stored(), 1);
}

#[tokio::test]
async fn in_memory_without_and_with_token() {
    let (listener, connector) = in_memory();
    let server = start(Listen::InMemory(listener), ServerSecurity::insecure()).await;
    let ch = connect_ok(Target::InMemory(connector.clone()), &client_sec(None, None)).await;
    assert_eq!(check(ch.clone()).await.expect("health"), SERVING);
    put(ch).await.expect("put");
    assert_eq!(server.stored(), 1);
    server.stop().await.expect("clean stop");

    let (listener, connector) = in_memory();
    let server = start(Listen::InMemory(listener), server_sec(None, Some("tok"))).await;
    let call = |tok| {
        let target = Target::InMemory(connector.clone());
        async move { put(connect_ok(target, &client_sec(None, tok)).await).await }
    };
    call(Some("tok")).await.expect("right token");
    for (tok, what) in [(Some("bad"), "wrong"), (None, "none")] {
        let status = call(tok).await.expect_err(what);
        assert_eq!(status.code(), Code::Unauthenticated, "{status}");
    }
    assert_eq!(server.stored(), 1);
}

#[tokio::test]
async fn in_memory_with_mtls() {
    let p = pki();
    let (listener, connector) = in_memory();
    let server = start(
        Listen::InMemory(listener),
        server_sec(Some(server_tls(true)), Some("tok")),
    )
    .await;
    let tls = client_tls(&p.ca, Some((&p.client_cert, &p.client_key)));
    let ch = connect_ok(
        Target::InMemory(connector.clone()),
        &client_sec(Some(tls), Some("tok")),
    )
    .await;
    put(ch).await.expect("put");
    let wrong_ca = client_sec(Some(client_tls(&p.other_ca, None)), Some("tok"));
    let err = connect_err(Target::InMemory(connector), &wrong_ca, "wrong CA in memory").await;
    assert!(matches!(err, ConnectError::Tls { .. }), "{err}");
    assert_eq!(server.stored(), 1);
}

#[tokio::test]
async fn a_dropped_in_memory_server_fails_fast() {
    let (listener, connector) = in_memory();
    drop(listener);
    let opts = retrying_until(Duration::from_secs(20));
    let started = Instant::now();
    let err = connect(Target::InMemory(connector), &client_sec(None, None), opts)
        .await
        .expect_err("nobody listens");
    assert!(matches!(err, ConnectError::InMemoryClosed { .. }), "{err}");
    assert_quick(started, Duration::from_secs(1));
}

#[tokio::test]
async fn a_dead_address_gives_up_within_the_deadline() {
    let dead = free_port().await;
    let opts = retrying_until(Duration::from_millis(800));
    let started = Instant::now();
    let err = within(Duration::from_secs(5), "connect to a dead port", async {
        connect(
            Target::url(format!("http://{dead}")),
            &client_sec(None, None),
            opts,
        )
        .await
    })
    .await
    .expect_err("nothing listens");
    let elapsed = started.elapsed();
    match &err {
        ConnectError::GaveUp { attempts, .. } => assert!(*attempts > 1, "{err}"),
        other => panic!("expected GaveUp, got {other}"),
    }
    assert!(elapsed <= Duration::from_millis(2000), "{elapsed:?}");
    assert!(err.to_string().contains("refused"), "{err}");
}

#[tokio::test]
async fn the_attempt_budget_is_respected() {
    let dead = free_port().await;
    let mut opts = fast_opts();
    opts.max_attempts = Some(2);
    opts.deadline = Duration::from_secs(30);
    let err = connect(
        Target::url(format!("http://{dead}")),
        &client_sec(None, None),
        opts,
    )
    .await
    .expect_err("nothing listens");
    assert!(
        matches!(err, ConnectError::GaveUp { attempts: 2, .. }),
        "{err}"
    );
}

#[tokio::test]
async fn a_peer_that_accepts_but_never_answers_is_bounded() {
    let silent = silent_server().await;
    let mut opts = retrying_until(Duration::from_millis(1200));
    opts.request_timeout = Some(Duration::from_millis(500));

    // TLS: the handshake never finishes; each attempt times out, then connect gives up.
    let started = Instant::now();
    let tls = client_sec(Some(client_tls(&pki().ca, None)), None);
    let err = within(Duration::from_secs(5), "TLS to a silent peer", async {
        connect(Target::url(format!("https://{silent}")), &tls, opts).await
    })
    .await
    .expect_err("a silent peer can't complete TLS");
    assert!(matches!(err, ConnectError::GaveUp { .. }), "{err}");
    assert_quick(started, Duration::from_millis(2500));

    // Plaintext: whether connect or the call notices first, the call's deadline bounds it.
    let started = Instant::now();
    let outcome = within(
        Duration::from_secs(5),
        "plaintext to a silent peer",
        async {
            let target = Target::url(format!("http://{silent}"));
            refusal(target, &client_sec(None, None), opts, "no answer").await
        },
    )
    .await;
    eprintln!("{outcome}");
    assert_quick(started, Duration::from_millis(4000));
}

#[tokio::test]
async fn backoff_retries_until_a_late_server_comes_up() {
    let addr = free_port().await;
    let opts = retrying_until(Duration::from_secs(10));
    let client = tokio::spawn(async move {
        let started = Instant::now();
        let ch = connect(
            Target::url(format!("http://{addr}")),
            &client_sec(None, Some("tok")),
            opts,
        )
        .await;
        (ch, started.elapsed())
    });
    tokio::time::sleep(Duration::from_millis(600)).await;
    let listen = Listen::bind(addr).await.expect("rebind the port");
    let server = start(listen, server_sec(None, Some("tok"))).await;
    let (ch, elapsed) = within(Duration::from_secs(10), "late connect", client)
        .await
        .expect("client task");
    let ch = ch.expect("connects once the server is up");
    assert!(elapsed >= Duration::from_millis(600), "{elapsed:?}");
    put(ch).await.expect("put");
    assert_eq!(server.stored(), 1);
}

#[tokio::test]
async fn a_frozen_peer_is_noticed_by_keepalive_on_an_open_stream() {
    let server = start_tcp(ServerSecurity::insecure()).await;
    let (proxy, frozen) = freezable_proxy(server.addr.expect("tcp")).await;
    let through_proxy = Target::url(format!("http://{proxy}"));
    let ch = connect_ok(through_proxy, &client_sec(None, None)).await;

    let mut stream = watch(ch).await;
    assert_eq!(
        stream.message().await.expect("first").map(|m| m.status),
        Some(SERVING)
    );

    // It outlives the default request deadline (2 s).
    tokio::time::sleep(Duration::from_millis(2300)).await;
    server
        .health
        .set_service_status("", ServingStatus::NotServing)
        .await;
    let next = within(Duration::from_secs(2), "stream update", stream.message())
        .await
        .expect("stream still open")
        .map(|m| m.status);
    assert_ne!(next, Some(SERVING));

    // Now the peer goes silent without closing: keepalive (300 ms + 300 ms) must end the stream.
    frozen.store(true, std::sync::atomic::Ordering::SeqCst);
    let started = Instant::now();
    let end = within(
        Duration::from_secs(5),
        "keepalive to notice",
        stream.message(),
    )
    .await;
    assert!(
        end.is_err(),
        "expected an error once the peer froze, got {end:?}"
    );
    assert_quick(started, Duration::from_secs(3));
}

#[tokio::test]
async fn shutdown_stops_even_with_an_open_stream() {
    let opts = ServeOptions {
        drain_grace: Duration::from_millis(300),
        ..ServeOptions::default()
    };
    let server = start_with(bind_loopback().await, ServerSecurity::insecure(), opts).await;
    let ch = connect_ok(Target::url(server.url("http")), &client_sec(None, None)).await;
    let mut stream = watch(ch).await;
    stream.message().await.expect("first");
    let started = Instant::now();
    within(Duration::from_secs(3), "shutdown", server.stop())
        .await
        .expect("clean stop");
    assert_quick(started, Duration::from_secs(2));
}

#[tokio::test]
async fn bad_server_key_material_is_an_error_not_a_panic() {
    let p = pki();
    let mut tls = server_tls(false);
    tls.key_pem = p.client_key.clone(); // a key that doesn't match the certificate
    tls.cert_pem = transport::Pem::new(
        "-----BEGIN CERTIFICATE-----\nAAAA\n-----END CERTIFICATE-----\n",
        "junk.crt",
    );
    let server = start(bind_loopback().await, server_sec(Some(tls), None)).await;
    let err = within(Duration::from_secs(3), "serve to fail", server.join())
        .await
        .expect_err("bad TLS material");
    assert!(matches!(err, ServeError::Tls { .. }), "{err}");
}

#[tokio::test]
async fn mismatched_scheme_and_tls_settings_are_config_errors() {
    let tls = client_sec(Some(client_tls(&pki().ca, None)), None);
    let (_l, c) = in_memory();
    let mut no_domain = client_tls(&pki().ca, None);
    no_domain.domain = None;
    let cases = [
        (Target::url("http://127.0.0.1:1"), tls, "http with TLS"),
        (
            Target::url("https://127.0.0.1:1"),
            client_sec(None, None),
            "https without TLS",
        ),
        (
            Target::url("ftp://127.0.0.1:1"),
            client_sec(None, None),
            "ftp",
        ),
        (
            Target::InMemory(c),
            client_sec(Some(no_domain), None),
            "in-memory TLS needs a domain",
        ),
    ];
    for (target, sec, what) in cases {
        let err = connect(target, &sec, ConnectOptions::default())
            .await
            .expect_err(what);
        assert!(matches!(err, ConnectError::Config { .. }), "{what}: {err}");
    }
}

#[tokio::test]
async fn the_health_only_port_answers_probes_in_plaintext_and_serves_nothing_else() {
    let p = pki();
    // The main port: mTLS and a token, health not exempt.
    let mut strict = server_sec(Some(server_tls(true)), Some("tok"));
    strict.exempt_health = false;
    let main = start_tcp(strict).await;

    // The probe port shares the main port's health statuses.
    let (reporter, health) = tonic_health::server::health_reporter();
    let probe_listener = bind_loopback().await;
    let probe_addr = probe_listener.local_addr().expect("tcp");
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let probe = tokio::spawn(transport::serve_health(health, probe_listener, async {
        let _ = stop_rx.await;
    }));

    let probe_url = Target::url(format!("http://{probe_addr}"));
    let plain = connect_ok(probe_url, &client_sec(None, None)).await;
    assert_eq!(check(plain.clone()).await.expect("probe check"), SERVING);
    reporter
        .set_service_status("", ServingStatus::NotServing)
        .await;
    assert_ne!(check(plain.clone()).await.expect("probe check"), SERVING);
    let other = put(plain).await.expect_err("only health on the probe port");
    assert_eq!(other.code(), Code::Unimplemented, "{other}");

    // The main port still wants its certificate and token for health too.
    let tls = client_tls(&p.ca, Some((&p.client_cert, &p.client_key)));
    let no_token = client_sec(Some(tls), None);
    let ch = connect_ok(Target::url(main.url("https")), &no_token).await;
    assert_eq!(
        check(ch).await.expect_err("no token").code(),
        Code::Unauthenticated
    );
    assert_eq!(main.stored(), 0);

    let _ = stop_tx.send(());
    within(Duration::from_secs(7), "probe port stop", probe)
        .await
        .expect("task")
        .expect("clean stop");
}
