//! Real servers over loopback TCP and in memory: TLS, mTLS, the token, deadlines, keepalive,
//! backoff. Certificates are made fresh by rcgen (see `common`).

mod common;

use std::time::{Duration, Instant};

use common::*;
use tonic::Code;
use tonic_health::ServingStatus;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_client::HealthClient;
use transport::{
    ConnectError, ConnectOptions, Listen, ServeError, ServeOptions, ServerSecurity, Target,
    connect, in_memory,
};

/// A bound on anything that must not hang.
async fn within<T>(limit: Duration, what: &str, fut: impl Future<Output = T>) -> T {
    match tokio::time::timeout(limit, fut).await {
        Ok(v) => v,
        Err(_) => panic!("{what} did not finish within {limit:?}"),
    }
}

#[tokio::test]
async fn plaintext_over_tcp() {
    let server = start_tcp(ServerSecurity::insecure()).await;
    let ch = connect(
        Target::url(server.url("http")),
        &client_sec(None, None),
        fast_opts(),
    )
    .await
    .expect("connects");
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
    let ch = connect(Target::url(server.url("https")), &by_name, fast_opts())
        .await
        .expect("TLS connects with domain=localhost");
    assert_eq!(check(ch.clone()).await.expect("health"), SERVING);
    put(ch).await.expect("put");

    // No domain: the name checked is the URL's host, here the IP SAN 127.0.0.1.
    let mut by_ip = client_tls(&p.ca, None);
    by_ip.domain = None;
    let ch = connect(
        Target::url(server.url("https")),
        &client_sec(Some(by_ip), None),
        fast_opts(),
    )
    .await
    .expect("TLS connects to the IP SAN");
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
    let err = within(Duration::from_secs(5), "connect", async {
        connect(
            Target::url(server.url("https")),
            &client_sec(Some(tls), None),
            fast_opts(),
        )
        .await
    })
    .await
    .expect_err("name mismatch must fail");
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
    let ch = connect(Target::url(server.url("https")), &with_cert, fast_opts())
        .await
        .expect("mTLS connects");
    put(ch).await.expect("put with a client certificate");
    assert_eq!(server.stored(), 1);

    // In TLS 1.3 the client may finish its side of the handshake before the server checks the
    // certificate, so the refusal shows either at connect or on the first call. Either way it
    // must be a clean, quick error, and nothing is stored.
    let refused = |sec: transport::ClientSecurity| {
        let url = server.url("https");
        async move {
            within(Duration::from_secs(5), "mTLS refusal", async {
                match connect(Target::url(url), &sec, fast_opts()).await {
                    Err(e) => format!("connect: {e}"),
                    Ok(ch) => match put(ch).await {
                        Err(status) => format!("call: {status}"),
                        Ok(()) => panic!("a client without a valid certificate got through"),
                    },
                }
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
    let mut opts = fast_opts();
    opts.max_attempts = None;
    opts.deadline = Duration::from_secs(20);
    let started = Instant::now();
    let err = connect(
        Target::url(server.url("https")),
        &client_sec(Some(client_tls(&p.other_ca, None)), None),
        opts,
    )
    .await
    .expect_err("unknown CA must fail");
    assert!(matches!(err, ConnectError::Tls { .. }), "{err}");
    assert!(
        err.to_string().to_lowercase().contains("certificate"),
        "the error should say why: {err}"
    );
    // Not retried until the 20 s deadline: a certificate error won't fix itself.
    assert!(
        started.elapsed() < Duration::from_secs(2),
        "{:?}",
        started.elapsed()
    );
    assert_eq!(server.stored(), 0);
}

#[tokio::test]
async fn plaintext_client_to_a_tls_server_fails_cleanly() {
    let server = start_tcp(server_sec(Some(server_tls(false)), None)).await;
    let outcome = within(Duration::from_secs(5), "plaintext to TLS", async {
        match connect(
            Target::url(server.url("http")),
            &client_sec(None, None),
            fast_opts(),
        )
        .await
        {
            Err(e) => format!("connect: {e}"),
            Ok(ch) => match put(ch).await {
                Err(status) => {
                    assert_ne!(status.code(), Code::Ok);
                    format!("call: {status}")
                }
                Ok(()) => panic!("a plaintext call reached a TLS server"),
            },
        }
    })
    .await;
    eprintln!("{outcome}");
    assert_eq!(server.stored(), 0);
    // The server survives the garbage and still serves TLS clients.
    let ch = connect(
        Target::url(server.url("https")),
        &client_sec(Some(client_tls(&pki().ca, None)), None),
        fast_opts(),
    )
    .await
    .expect("TLS still works");
    put(ch).await.expect("put");
}

#[tokio::test]
async fn tls_client_to_a_plaintext_server_fails_cleanly() {
    let server = start_tcp(ServerSecurity::insecure()).await;
    let err = within(Duration::from_secs(5), "TLS to plaintext", async {
        connect(
            Target::url(server.url("https")),
            &client_sec(Some(client_tls(&pki().ca, None)), None),
            fast_opts(),
        )
        .await
    })
    .await
    .expect_err("TLS to a plaintext server must fail");
    eprintln!("{err}");
}

#[tokio::test]
async fn the_token_is_checked_on_every_call_and_rejected_data_is_not_stored() {
    let server = start_tcp(server_sec(None, Some("right-token"))).await;
    let url = server.url("http");
    let call = |tok: Option<&'static str>| {
        let url = url.clone();
        async move {
            let ch = connect(Target::url(url), &client_sec(None, tok), fast_opts())
                .await
                .expect("connects (the token is checked per call)");
            put(ch).await
        }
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
    let ch = connect(
        Target::url(exempt.url("http")),
        &client_sec(None, None),
        fast_opts(),
    )
    .await
    .expect("connects");
    assert_eq!(
        check(ch.clone()).await.expect("health without token"),
        SERVING
    );
    let status = put(ch).await.expect_err("the store still needs the token");
    assert_eq!(status.code(), Code::Unauthenticated);

    let mut strict = server_sec(None, Some("tok"));
    strict.exempt_health = false;
    let strict = start_tcp(strict).await;
    let ch = connect(
        Target::url(strict.url("http")),
        &client_sec(None, None),
        fast_opts(),
    )
    .await
    .expect("connects");
    let status = check(ch).await.expect_err("health needs the token now");
    assert_eq!(status.code(), Code::Unauthenticated);
    let ch = connect(
        Target::url(strict.url("http")),
        &client_sec(None, Some("tok")),
        fast_opts(),
    )
    .await
    .expect("connects");
    assert_eq!(check(ch).await.expect("health with token"), SERVING);
}

#[tokio::test]
async fn token_over_mtls_both_checked() {
    let p = pki();
    let server = start_tcp(server_sec(Some(server_tls(true)), Some("tok"))).await;
    let tls = client_tls(&p.ca, Some((&p.client_cert, &p.client_key)));
    let ch = connect(
        Target::url(server.url("https")),
        &client_sec(Some(tls.clone()), Some("tok")),
        fast_opts(),
    )
    .await
    .expect("connects");
    put(ch).await.expect("cert and token");
    let ch = connect(
        Target::url(server.url("https")),
        &client_sec(Some(tls), Some("nope")),
        fast_opts(),
    )
    .await
    .expect("connects");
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
    let ch = connect(
        Target::InMemory(connector.clone()),
        &client_sec(None, None),
        fast_opts(),
    )
    .await
    .expect("in-memory connects");
    assert_eq!(check(ch.clone()).await.expect("health"), SERVING);
    put(ch).await.expect("put");
    assert_eq!(server.stored(), 1);
    server.stop().await.expect("clean stop");

    let (listener, connector) = in_memory();
    let server = start(Listen::InMemory(listener), server_sec(None, Some("tok"))).await;
    let good = connect(
        Target::InMemory(connector.clone()),
        &client_sec(None, Some("tok")),
        fast_opts(),
    )
    .await
    .expect("connects");
    put(good).await.expect("right token");
    let bad = connect(
        Target::InMemory(connector.clone()),
        &client_sec(None, Some("bad")),
        fast_opts(),
    )
    .await
    .expect("connects");
    assert_eq!(
        put(bad).await.expect_err("wrong").code(),
        Code::Unauthenticated
    );
    let none = connect(
        Target::InMemory(connector),
        &client_sec(None, None),
        fast_opts(),
    )
    .await
    .expect("connects");
    assert_eq!(
        put(none).await.expect_err("none").code(),
        Code::Unauthenticated
    );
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
    let ch = connect(
        Target::InMemory(connector.clone()),
        &client_sec(Some(tls), Some("tok")),
        fast_opts(),
    )
    .await
    .expect("in-memory mTLS connects");
    put(ch).await.expect("put");
    let err = connect(
        Target::InMemory(connector),
        &client_sec(Some(client_tls(&p.other_ca, None)), Some("tok")),
        fast_opts(),
    )
    .await
    .expect_err("wrong CA in memory");
    assert!(matches!(err, ConnectError::Tls { .. }), "{err}");
    assert_eq!(server.stored(), 1);
}

#[tokio::test]
async fn a_dropped_in_memory_server_fails_fast() {
    let (listener, connector) = in_memory();
    drop(listener);
    let mut opts = fast_opts();
    opts.max_attempts = None;
    opts.deadline = Duration::from_secs(20);
    let started = Instant::now();
    let err = connect(Target::InMemory(connector), &client_sec(None, None), opts)
        .await
        .expect_err("nobody listens");
    assert!(matches!(err, ConnectError::InMemoryClosed { .. }), "{err}");
    assert!(started.elapsed() < Duration::from_secs(1));
}

#[tokio::test]
async fn a_dead_address_gives_up_within_the_deadline() {
    let dead = free_port().await;
    let mut opts = fast_opts();
    opts.max_attempts = None;
    opts.deadline = Duration::from_millis(800);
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
    let mut opts = fast_opts();
    opts.max_attempts = None;
    opts.deadline = Duration::from_millis(1200);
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
    assert!(
        started.elapsed() < Duration::from_millis(2500),
        "{:?}",
        started.elapsed()
    );

    // Plaintext: whether connect or the call notices first, the call's deadline bounds it.
    let started = Instant::now();
    let outcome = within(
        Duration::from_secs(5),
        "plaintext to a silent peer",
        async {
            match connect(
                Target::url(format!("http://{silent}")),
                &client_sec(None, None),
                opts,
            )
            .await
            {
                Err(e) => format!("connect: {e}"),
                Ok(ch) => format!("call: {}", put(ch).await.expect_err("no answer")),
            }
        },
    )
    .await;
    eprintln!("{outcome}");
    assert!(
        started.elapsed() < Duration::from_millis(4000),
        "{:?}",
        started.elapsed()
    );
}

#[tokio::test]
async fn backoff_retries_until_a_late_server_comes_up() {
    let addr = free_port().await;
    let mut opts = fast_opts();
    opts.max_attempts = None;
    opts.deadline = Duration::from_secs(10);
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
    let ch = connect(
        Target::url(format!("http://{proxy}")),
        &client_sec(None, None),
        fast_opts(),
    )
    .await
    .expect("connects through the proxy");

    // A long-lived stream sets its own deadline, longer than the 2 s default.
    let mut req = tonic::Request::new(HealthCheckRequest {
        service: String::new(),
    });
    req.set_timeout(Duration::from_secs(60));
    let mut stream = HealthClient::new(ch)
        .watch(req)
        .await
        .expect("watch")
        .into_inner();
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
    assert!(
        started.elapsed() < Duration::from_secs(3),
        "{:?}",
        started.elapsed()
    );
}

#[tokio::test]
async fn shutdown_stops_even_with_an_open_stream() {
    let listen = Listen::bind("127.0.0.1:0".parse().expect("addr"))
        .await
        .expect("bind");
    let opts = ServeOptions {
        drain_grace: Duration::from_millis(300),
        ..ServeOptions::default()
    };
    let server = start_with(listen, ServerSecurity::insecure(), opts).await;
    let ch = connect(
        Target::url(server.url("http")),
        &client_sec(None, None),
        fast_opts(),
    )
    .await
    .expect("connects");
    let mut req = tonic::Request::new(HealthCheckRequest {
        service: String::new(),
    });
    req.set_timeout(Duration::from_secs(60));
    let mut stream = HealthClient::new(ch)
        .watch(req)
        .await
        .expect("watch")
        .into_inner();
    stream.message().await.expect("first");
    let started = Instant::now();
    within(Duration::from_secs(3), "shutdown", server.stop())
        .await
        .expect("clean stop");
    assert!(started.elapsed() < Duration::from_secs(2));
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
    let listen = Listen::bind("127.0.0.1:0".parse().expect("addr"))
        .await
        .expect("bind");
    let server = start(listen, server_sec(Some(tls), None)).await;
    let err = within(Duration::from_secs(3), "serve to fail", server.join())
        .await
        .expect_err("bad TLS material");
    assert!(matches!(err, ServeError::Tls { .. }), "{err}");
}

#[tokio::test]
async fn mismatched_scheme_and_tls_settings_are_config_errors() {
    let tls = client_sec(Some(client_tls(&pki().ca, None)), None);
    let err = connect(
        Target::url("http://127.0.0.1:1"),
        &tls,
        ConnectOptions::default(),
    )
    .await
    .expect_err("http with TLS");
    assert!(matches!(err, ConnectError::Config { .. }), "{err}");
    let err = connect(
        Target::url("https://127.0.0.1:1"),
        &client_sec(None, None),
        ConnectOptions::default(),
    )
    .await
    .expect_err("https without TLS");
    assert!(matches!(err, ConnectError::Config { .. }), "{err}");
    let err = connect(
        Target::url("ftp://127.0.0.1:1"),
        &client_sec(None, None),
        ConnectOptions::default(),
    )
    .await
    .expect_err("ftp");
    assert!(matches!(err, ConnectError::Config { .. }), "{err}");
    let (_l, c) = in_memory();
    let mut no_domain = client_tls(&pki().ca, None);
    no_domain.domain = None;
    let err = connect(
        Target::InMemory(c),
        &client_sec(Some(no_domain), None),
        ConnectOptions::default(),
    )
    .await
    .expect_err("in-memory TLS needs a domain");
    assert!(matches!(err, ConnectError::Config { .. }), "{err}");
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
    let probe_listener = Listen::bind("127.0.0.1:0".parse().expect("addr"))
        .await
        .expect("bind");
    let probe_addr = probe_listener.local_addr().expect("tcp");
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let probe = tokio::spawn(transport::serve_health(health, probe_listener, async {
        let _ = stop_rx.await;
    }));

    let plain = connect(
        Target::url(format!("http://{probe_addr}")),
        &client_sec(None, None),
        fast_opts(),
    )
    .await
    .expect("probe port connects in plaintext");
    assert_eq!(check(plain.clone()).await.expect("probe check"), SERVING);
    reporter
        .set_service_status("", ServingStatus::NotServing)
        .await;
    assert_ne!(check(plain.clone()).await.expect("probe check"), SERVING);
    let other = put(plain).await.expect_err("only health on the probe port");
    assert_eq!(other.code(), Code::Unimplemented, "{other}");

    // The main port still wants its certificate and token for health too.
    let tls = client_tls(&p.ca, Some((&p.client_cert, &p.client_key)));
    let ch = connect(
        Target::url(main.url("https")),
        &client_sec(Some(tls), None),
        fast_opts(),
    )
    .await
    .expect("connects");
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
