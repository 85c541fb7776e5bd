//! The console's door against hostile clients, on the operator node alone (a real bus, real
//! sockets): a `Host` that is not the console's, a foreign `Origin`, one socket too many, a
//! page that stops answering, and the console over its own TLS; and what the robot's edge
//! finds wrong on its ROS 2 side, on the page while it lasts.

use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use atmas_operator::{ConsoleConfig, ConsoleToken, InputConfig, OperatorConfig};
use atmas_proto::bus::{self, Subscription, ZenohSettings};
use atmas_proto::keys::{Keys, station_port};
use atmas_proto::msg::{NodeHealth, NodeKind};
use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::{self, Message};
use zenoh::Session;

const PATIENCE: Duration = Duration::from_secs(20);
const STATION: &str = "operator-1";
const TOKEN: &str = "console-tests-token-0123456789abcdefghijkl";
const WATCH: &str = "console-tests-watch-0123456789abcdefghijkl";
/// The station's token, as a client that is not a browser presents it.
const BEARER: &str = "Authorization: Bearer console-tests-token-0123456789abcdefghijkl\r\n";

fn unique_site(prefix: &str) -> String {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    format!(
        "{prefix}-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    )
}

fn free_port() -> u16 {
    atmas_testkit::free_port().expect("the loopback interface has free ports")
}

/// The operator node (a person at the console) on a loopback peer, with an observer peer.
struct Node {
    observer: Session,
    stop: oneshot::Sender<()>,
    task: JoinHandle<Result<(), atmas_operator::Error>>,
    keys: Keys,
    port: u16,
}

impl Node {
    async fn start(prefix: &str, console: ConsoleConfig) -> Self {
        let site = unique_site(prefix);
        let zport = free_port();
        let endpoint = format!("tcp/127.0.0.1:{zport}");
        let session = bus::open(&ZenohSettings::peer(vec![endpoint.clone()], Vec::new()))
            .await
            .expect("the node's session");
        let observer = bus::open(&ZenohSettings::peer(
            vec![format!("tcp/127.0.0.1:{}", free_port())],
            vec![endpoint],
        ))
        .await
        .expect("the observer's session");
        let port = free_port();
        let config = OperatorConfig {
            site: site.clone(),
            id: STATION.into(),
            health_period_s: 0.1,
            input: InputConfig::Console,
            console: ConsoleConfig {
                listen: format!("127.0.0.1:{port}"),
                token: Some(ConsoleToken::new(TOKEN).expect("a token")),
                watch_token: Some(ConsoleToken::new(WATCH).expect("a token")),
                ..console
            },
            ..OperatorConfig::default()
        };
        let (stop, stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(atmas_operator::run(session, config, async move {
            let _ = stopped.await;
        }));
        let node = Self {
            observer,
            stop,
            task,
            keys: Keys::new(&site).expect("a site"),
            port,
        };
        let deadline = Instant::now() + PATIENCE;
        while tokio::net::TcpStream::connect(("127.0.0.1", port))
            .await
            .is_err()
        {
            assert!(Instant::now() < deadline, "the console never listened");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        node
    }

    async fn health(&self) -> Subscription<NodeHealth> {
        Subscription::declare(
            &self.observer,
            self.keys.health_port(NodeKind::Operator, STATION),
            1024,
        )
        .await
        .expect("subscribe to health")
    }

    async fn stop(self) {
        let _ = self.stop.send(());
        let result = tokio::time::timeout(PATIENCE, self.task)
            .await
            .expect("the node stops when asked")
            .expect("the node did not panic");
        result.expect("the node ran without error");
    }
}

/// The first health report that satisfies `ok`.
async fn report(
    reports: &mut Subscription<NodeHealth>,
    what: &str,
    ok: impl Fn(&NodeHealth) -> bool,
) -> NodeHealth {
    tokio::time::timeout(PATIENCE, async {
        loop {
            let h = reports.recv().await.expect("health").msg;
            if ok(&h) {
                return h;
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("no health report with {what}"))
}

/// One HTTP/1.1 request over `io` with these headers; the response's status line and body.
async fn http<S: AsyncRead + AsyncWrite + Unpin>(
    mut io: S,
    path: &str,
    headers: &str,
) -> (String, String) {
    let request = format!("GET {path} HTTP/1.1\r\n{headers}Connection: close\r\n\r\n");
    io.write_all(request.as_bytes()).await.expect("send");
    let mut response = Vec::new();
    tokio::time::timeout(PATIENCE, io.read_to_end(&mut response))
        .await
        .expect("an answer")
        .ok();
    let text = String::from_utf8_lossy(&response).into_owned();
    let status = text.lines().next().unwrap_or_default().to_owned();
    (status, text)
}

async fn get(port: u16, path: &str, headers: &str) -> (String, String) {
    let tcp = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .expect("connect");
    http(tcp, path, headers).await
}

type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A socket to the console, with an `Origin` if given; the HTTP status of a refusal. A
/// `query` of `?token=T` presents `T` as a bearer token; none presents the watch token.
async fn open(port: u16, query: &str, origin: Option<&str>) -> Result<Socket, u16> {
    let mut request = format!("ws://127.0.0.1:{port}/ws")
        .into_client_request()
        .expect("a request");
    let token = query.strip_prefix("?token=").unwrap_or(WATCH);
    request.headers_mut().insert(
        "authorization",
        HeaderValue::from_str(&format!("Bearer {token}")).expect("a header"),
    );
    if let Some(origin) = origin {
        request
            .headers_mut()
            .insert("origin", HeaderValue::from_str(origin).expect("a header"));
    }
    match tokio_tungstenite::connect_async(request).await {
        Ok((socket, _)) => Ok(socket),
        Err(tungstenite::Error::Http(response)) => Err(response.status().as_u16()),
        Err(e) => panic!("the console's socket failed otherwise: {e}"),
    }
}

/// The next status message on `socket` that satisfies `ok`.
async fn status<S>(socket: &mut S, what: &str, ok: impl Fn(&Value) -> bool) -> Value
where
    S: futures_util::Stream<Item = Result<Message, tungstenite::Error>> + Unpin,
{
    tokio::time::timeout(PATIENCE, async {
        loop {
            match socket.next().await {
                Some(Ok(Message::Text(t))) => {
                    let v: Value = serde_json::from_str(t.as_str()).expect("JSON from the console");
                    if v["type"] == "status" && ok(&v) {
                        return v;
                    }
                }
                Some(Ok(_)) => {}
                other => panic!("the socket ended waiting for {what}: {other:?}"),
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("no status with {what}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn requests_for_other_hosts_and_from_other_origins_are_refused_before_the_upgrade() {
    let node = Node::start(
        "door",
        ConsoleConfig {
            allowed_hosts: vec!["station-1.local".into()],
            allowed_origins: vec!["https://headset.lab".into()],
            ..ConsoleConfig::default()
        },
    )
    .await;
    let port = node.port;
    let mut reports = node.health().await;
    // DNS rebinding: a name the console does not have, though it reached the console's address.
    for path in ["/", "/status", "/ws"] {
        let (line, _) = get(port, path, "Host: evil.example\r\n").await;
        assert!(line.starts_with("HTTP/1.1 403"), "{path}: {line}");
    }
    let (line, _) = get(port, "/", &format!("Host: evil.example:{port}\r\n")).await;
    assert!(line.starts_with("HTTP/1.1 403"), "{line}");
    for host in [
        format!("127.0.0.1:{port}"),
        format!("localhost:{port}"),
        "station-1.local".into(),
    ] {
        let (line, body) = get(port, "/", &format!("Host: {host}\r\n{BEARER}")).await;
        assert!(line.starts_with("HTTP/1.1 200"), "{host}: {line}");
        assert!(body.contains("ATMAS operator console"));
    }

    // A page of another origin is refused, with the token or without; the console's own
    // origin, a configured one and a client that is no browser are let in.
    let own = format!("http://127.0.0.1:{port}");
    let token = format!("?token={TOKEN}");
    assert_eq!(
        open(port, &token, Some("http://evil.example")).await.err(),
        Some(403)
    );
    assert_eq!(
        open(port, "", Some("http://evil.example")).await.err(),
        Some(403)
    );
    assert_eq!(open(port, &token, Some("null")).await.err(), Some(403));
    assert_eq!(
        open(port, &token, Some(&format!("http://localhost:{port}")))
            .await
            .err(),
        Some(403),
        "localhost is another origin than 127.0.0.1"
    );
    for origin in [Some(own.as_str()), Some("https://headset.lab"), None] {
        let mut socket = open(port, &token, origin).await.expect("let in");
        let s = status(&mut socket, "access", |_| true).await;
        assert_eq!(s["access"], "drive", "{origin:?}: {s}");
    }
    let h = report(&mut reports, "the refusals counted", |h| {
        h.counter("console.ws.foreign_origin") >= 4 && h.counter("console.http.bad_host") >= 4
    })
    .await;
    assert_eq!(h.counter("console.pages"), 3);
    node.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_socket_over_the_cap_is_refused_with_503() {
    let node = Node::start(
        "cap",
        ConsoleConfig {
            max_pages: 3,
            ..ConsoleConfig::default()
        },
    )
    .await;
    let port = node.port;
    let mut open_ones = Vec::new();
    for _ in 0..3 {
        let mut s = open(port, "", None).await.expect("under the cap");
        status(&mut s, "a status", |_| true).await;
        open_ones.push(s);
    }
    assert_eq!(open(port, "", None).await.err(), Some(503));
    assert_eq!(
        open(port, &format!("?token={TOKEN}"), None).await.err(),
        Some(503)
    );
    // A place freed is taken again.
    let mut closing = open_ones.pop().expect("a socket");
    closing.close(None).await.expect("close");
    while closing.next().await.is_some() {}
    let deadline = Instant::now() + PATIENCE;
    let mut again = loop {
        match open(port, "", None).await {
            Ok(s) => break s,
            Err(503) if Instant::now() < deadline => {
                tokio::time::sleep(Duration::from_millis(50)).await
            }
            Err(e) => panic!("refused with {e} once a place was free"),
        }
    };
    status(&mut again, "a status", |_| true).await;
    let mut reports = node.health().await;
    let h = report(&mut reports, "the refusals counted", |h| {
        h.counter("console.ws.over_cap") >= 2
    })
    .await;
    assert_eq!(h.counter("console.ws.open"), 3);
    node.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_page_that_stops_answering_loses_control_and_its_socket() {
    let node = Node::start("idle", ConsoleConfig::default()).await;
    let port = node.port;
    let mut beats = Subscription::declare(
        &node.observer,
        node.keys.to_robot("panda-1", station_port::HEARTBEAT),
        1024,
    )
    .await
    .expect("subscribe");
    let mut watcher = open(port, "", None).await.expect("a watcher");
    let mut driver = open(port, &format!("?token={TOKEN}"), None)
        .await
        .expect("a driver");
    driver
        .send(Message::Text(r#"{"type":"control","take":true}"#.into()))
        .await
        .expect("send");
    driver
        .send(Message::Text(r#"{"type":"heartbeat"}"#.into()))
        .await
        .expect("send");
    status(&mut driver, "control", |s| s["control"] == "you").await;
    tokio::time::timeout(PATIENCE, beats.recv())
        .await
        .expect("the station's heartbeats while the page holds control");
    // The driver's page freezes: it neither reads (so answers no ping) nor sends.
    status(&mut watcher, "control released", |s| s["control"] == "free").await;
    let mut reports = node.health().await;
    let counted = report(&mut reports, "the idle page counted", |h| {
        h.counter("console.ws.idle_closed") == 1
    });
    // The watcher keeps reading meanwhile, and so answers pings: left unread for a second it
    // would be closed as idle too, and the count would pass 1 between two reports.
    let watching = async {
        loop {
            match watcher.next().await {
                Some(Ok(_)) => {}
                other => panic!("the watcher's socket ended: {other:?}"),
            }
        }
    };
    tokio::select! {
        _ = counted => {}
        () = watching => {}
    }
    // When it comes back, its socket has been closed (as gone away).
    let ended = tokio::time::timeout(PATIENCE, async {
        loop {
            match driver.next().await {
                Some(Ok(Message::Close(frame))) => return frame.map(|f| u16::from(f.code)),
                Some(Ok(_)) => {}
                Some(Err(_)) | None => return None,
            }
        }
    })
    .await
    .expect("the socket ends");
    // Its close frame may be lost: the console has dropped the connection by then, and a
    // pong the page sends on reading a queued ping can draw a reset that discards the rest.
    assert!(
        ended.is_none_or(|code| code == 1001),
        "closed with {ended:?}"
    );
    // The watcher, which answers pings as it reads, is still served.
    status(&mut watcher, "still watching", |_| true).await;
    node.stop().await;
}

/// A certificate for 127.0.0.1 and localhost, and its key, as PEM files in `dir`.
fn certificate(dir: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf, Vec<u8>) {
    let rcgen::CertifiedKey { cert, signing_key } =
        rcgen::generate_simple_self_signed(vec!["127.0.0.1".to_owned(), "localhost".to_owned()])
            .expect("a certificate");
    let (cert_path, key_path) = (dir.join("console.crt"), dir.join("console.key"));
    std::fs::write(&cert_path, cert.pem()).expect("write the certificate");
    std::fs::write(&key_path, signing_key.serialize_pem()).expect("write the key");
    (cert_path, key_path, cert.der().to_vec())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_console_serves_https_and_wss_with_its_own_certificate() {
    let dir = tempfile::tempdir().expect("a directory");
    let (cert, key, der) = certificate(dir.path());
    let node = Node::start(
        "tls",
        ConsoleConfig {
            tls_cert: Some(cert),
            tls_key: Some(key),
            ..ConsoleConfig::default()
        },
    )
    .await;
    let port = node.port;
    let mut roots = rustls::RootCertStore::empty();
    roots.add(der.into()).expect("the certificate as a root");
    // The provider the console builds with; deprecated only for lacking post-quantum kx.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .expect("TLS versions")
        .with_root_certificates(roots)
        .with_no_client_auth();
    let connector = tokio_rustls::TlsConnector::from(Arc::new(config));
    let name = rustls::pki_types::ServerName::try_from("127.0.0.1").expect("a name");
    let tls = |connector: tokio_rustls::TlsConnector,
               name: rustls::pki_types::ServerName<'static>| async move {
        let tcp = tokio::net::TcpStream::connect(("127.0.0.1", port))
            .await
            .expect("connect");
        connector.connect(name, tcp).await.expect("a TLS handshake")
    };

    // HTTPS serves the page.
    let (status_line, body) = http(
        tls(connector.clone(), name.clone()).await,
        "/",
        &format!("Host: 127.0.0.1:{port}\r\n{BEARER}"),
    )
    .await;
    assert!(status_line.starts_with("HTTP/1.1 200"), "{status_line}");
    assert!(body.contains("ATMAS operator console"));
    // Plain HTTP on the TLS port gets no page.
    let (plain, _) = get(port, "/", &format!("Host: 127.0.0.1:{port}\r\n")).await;
    assert!(!plain.starts_with("HTTP/1.1 200"), "{plain}");

    // WSS carries the socket, the page's own https origin let in, and the token honoured.
    let mut request = format!("wss://127.0.0.1:{port}/ws")
        .into_client_request()
        .expect("a request");
    request.headers_mut().insert(
        "authorization",
        HeaderValue::from_str(&format!("Bearer {TOKEN}")).expect("a header"),
    );
    request.headers_mut().insert(
        "origin",
        HeaderValue::from_str(&format!("https://127.0.0.1:{port}")).expect("a header"),
    );
    let (mut socket, _) = tokio_tungstenite::client_async(request, tls(connector, name).await)
        .await
        .expect("a wss socket");
    let s = status(&mut socket, "a status over wss", |_| true).await;
    assert_eq!(s["access"], "drive", "{s}");
    socket
        .send(Message::Text(r#"{"type":"control","take":true}"#.into()))
        .await
        .expect("send");
    status(&mut socket, "control over wss", |s| s["control"] == "you").await;
    node.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn what_the_robots_edge_finds_wrong_on_its_ros2_side_is_on_the_page() {
    let node = Node::start("console-ros2", ConsoleConfig::default()).await;
    let edge_health = bus::Publisher::declare(
        &node.observer,
        node.keys.health_port(NodeKind::Edge, "panda-1"),
    )
    .await
    .expect("a publisher");
    let report = |counters: &[(&str, u64)]| NodeHealth {
        kind: NodeKind::Edge,
        id: "panda-1".into(),
        stamp_ns: atmas_proto::time::now_ns(),
        uptime_s: 1.0,
        counters: counters
            .iter()
            .map(|(name, value)| atmas_proto::health::counter(*name, *value))
            .collect(),
    };
    let mut socket = open(node.port, &format!("?token={TOKEN}"), None)
        .await
        .expect("let in");
    let hash = "the other side has another type hash (another ROS 2 distribution?)";
    let wrong = report(&[
        ("ros2.graph.problems", 4),
        ("ros2.graph./joint_states.other_hash", 4),
        ("driver.ros2.commands_sent", 0),
    ]);
    let shown = tokio::time::timeout(PATIENCE, async {
        loop {
            edge_health.put(&wrong).await.expect("put");
            let s = status(&mut socket, "a status", |_| true).await;
            if s["ros2"].as_array().is_some_and(|a| !a.is_empty()) {
                return s;
            }
        }
    })
    .await
    .expect("the page told");
    assert_eq!(
        shown["ros2"],
        serde_json::json!([format!("robot /joint_states: {hash}")])
    );
    // Once the edge's report has nothing wrong, neither has the page.
    let fine = report(&[("ros2.graph.problems", 4)]);
    tokio::time::timeout(PATIENCE, async {
        loop {
            edge_health.put(&fine).await.expect("put");
            let s = status(&mut socket, "a status", |_| true).await;
            if s["ros2"] == serde_json::json!([]) {
                return;
            }
        }
    })
    .await
    .expect("the problem cleared");
    node.stop().await;
}
