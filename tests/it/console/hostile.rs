//! Hostile clients against the real nodes: without a token the console serves nothing, not
//! its page, its status or a socket, and 32 idle tokenless connections do not keep the
//! operator's page out; a socket with the watch token watches but moves and stops nothing; clearing an e-stop takes the controlling page and its confirmation;
//! an oversized message, malformed and protocol-breaking frames and a flood are answered or
//! closed while the controlling page goes on driving; a page of another origin in a real
//! Chromium cannot open the socket at all.

use std::time::Duration;

use atmas_operator::{ConsoleToken, InputConfig};
use atmas_proto::keys::Keys;
use atmas_proto::msg::{ControlMode, NodeKind};
use serde_json::json;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::Message;

use super::client::{Client, hand};
use super::{Rig, settled, until_state};
use crate::harness::*;
use crate::webdriver::Browser;

/// Moves the hand 12 cm towards the shelf with the clutch held, over a second and a half, the
/// way a page sends it (50 times a second), then lets go.
async fn push_forward(driver: &Client) {
    for i in 0..=75 {
        let x = 0.12 * f64::from(i) / 75.0;
        driver.send(hand([x, 0.0, 0.0], true)).await;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    driver.send(hand([0.12, 0.0, 0.0], false)).await;
}

/// The status code of the answer to `request` (its first line and headers) sent to the
/// console at `port`.
async fn answer(port: u16, request: &str) -> u16 {
    answer_head(port, request).await.0
}

/// The status code and the head of the answer to `request`.
async fn answer_head(port: u16, request: &str) -> (u16, String) {
    let mut tcp = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .expect("the console listens");
    tcp.write_all(request.as_bytes()).await.expect("sent");
    let mut head = vec![0u8; 512];
    let n = tokio::time::timeout(PATIENCE, tcp.read(&mut head))
        .await
        .expect("an answer")
        .expect("read");
    let text = String::from_utf8_lossy(&head[..n]).into_owned();
    let code = text
        .split_whitespace()
        .nth(1)
        .and_then(|code| code.parse().ok())
        .unwrap_or_else(|| panic!("no status line: {text:?}"));
    (code, text)
}

/// A WebSocket upgrade of `/ws` with `extra` headers.
fn upgrade(port: u16, extra: &str) -> String {
    format!(
        "GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n{extra}\r\n"
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_token_nothing_is_served_and_the_watch_token_only_watches() {
    let mut rig = Rig::start("watch-only").await;
    let port = rig.port;
    // No token, a wrong one, or the token in the socket's address: refused before the
    // upgrade, and no page slot taken.
    let get = |path: &str| format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n");
    assert_eq!(answer(port, &get("/")).await, 401);
    assert_eq!(answer(port, &get("/status")).await, 401);
    assert_eq!(
        answer(port, &get(&format!("/?token={}", "0".repeat(64)))).await,
        401
    );
    assert_eq!(answer(port, &upgrade(port, "")).await, 401);
    let in_the_address = upgrade(port, "").replace("/ws ", &format!("/ws?token={} ", rig.token));
    assert_eq!(answer(port, &in_the_address).await, 401);
    let forged = format!("Authorization: Bearer {}\r\n", "0".repeat(64));
    assert_eq!(answer(port, &upgrade(port, &forged)).await, 401);
    // The printed address starts a session: a cookie only the console's own requests carry,
    // and a redirect to an address without the token.
    let opened = get(&format!("/?token={}", rig.watch));
    let (code, head) = answer_head(port, &opened).await;
    assert_eq!(code, 303, "{head}");
    let head = head.to_ascii_lowercase();
    assert!(head.contains("location: /\r\n"), "{head}");
    for attribute in ["set-cookie: atmas_console=", "httponly", "samesite=strict"] {
        assert!(head.contains(attribute), "{attribute} in {head}");
    }
    let mut watcher = Client::open(port, &rig.watch).await;
    for page in [&mut watcher] {
        page.error("watch_only").await;
        let s = page
            .status("the robot's state, to watch", |s| !s["state"].is_null())
            .await;
        assert_eq!(s["access"], "watch", "{s}");
        assert_eq!(s["control"], "free", "{s}");
    }
    let before = settled(&mut rig.states).await;
    let attempts = [
        json!({ "type": "control", "take": true }),
        hand([0.0, 0.0, 0.0], true),
        hand([0.1, 0.1, 0.1], true),
        json!({ "type": "autonomy", "action": "grant" }),
        json!({ "type": "autonomy", "action": "estop" }),
        json!({ "type": "autonomy", "action": "clear_estop" }),
        json!({ "type": "confirm_clear_estop", "challenge": "00" }),
    ];
    for page in [&mut watcher] {
        for attempt in &attempts {
            page.send(attempt.clone()).await;
            let refused = page.error("watch_only").await;
            assert!(
                refused["message"]
                    .as_str()
                    .is_some_and(|m| m.contains("token")),
                "{refused}"
            );
        }
    }
    // Nothing reached the robot: it did not move and was never stopped.
    let after = settled(&mut rig.states).await;
    let moved = (0..3)
        .map(|i| (after.ee.position[i] - before.ee.position[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(moved < 1e-3, "the tool moved {moved} m");
    assert_ne!(after.mode, ControlMode::EStop);
    assert_eq!(after.refusals.count, before.refusals.count);
    let s = watcher.status("control still free", |_| true).await;
    assert_eq!(s["control"], "free", "{s}");
    let h = rig
        .health
        .until(
            NodeKind::Operator,
            "operator-1",
            "watch-only refusals",
            |h| h.counter("console.refused.watch_only") >= attempts.len() as u64,
        )
        .await;
    assert_eq!(h.counter("teleop.sent"), 0);
    assert_eq!(h.counter("autonomy.sent"), 0);
    assert!(h.counter("console.ws.token_invalid") >= 1);
    assert!(h.counter("console.http.unauthenticated") >= 5);
    assert_eq!(h.counter("console.ws.over_cap"), 0);
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clearing_an_estop_takes_the_controlling_page_and_its_confirmation() {
    let mut rig = Rig::start("clear").await;
    let mut driver = Client::open(rig.port, &rig.token).await;
    let mut other = Client::open(rig.port, &rig.token).await;
    driver.take_control().await;

    // Any page with the token stops the robot, whoever drives.
    other
        .send(json!({ "type": "autonomy", "action": "estop" }))
        .await;
    until_state(&mut rig.states, "the e-stop", |s| {
        s.mode == ControlMode::EStop
    })
    .await;

    // The other page may not clear it, asking or confirming.
    other
        .send(json!({ "type": "autonomy", "action": "clear_estop" }))
        .await;
    other.error("clear_needs_control").await;
    other
        .send(json!({ "type": "confirm_clear_estop", "challenge": "deadbeef" }))
        .await;
    other.error("no_clear_pending").await;

    // The controlling page asks and is given a challenge; nobody else can answer it, and a
    // wrong answer spends it.
    driver
        .send(json!({ "type": "autonomy", "action": "clear_estop" }))
        .await;
    let asked = driver
        .until("a challenge", |v| v["type"] == "confirm_clear_estop")
        .await;
    let challenge = asked["challenge"].as_str().expect("a challenge").to_owned();
    other
        .send(json!({ "type": "confirm_clear_estop", "challenge": challenge }))
        .await;
    other.error("no_clear_pending").await;
    driver
        .send(json!({ "type": "confirm_clear_estop", "challenge": "0".repeat(32) }))
        .await;
    driver.error("no_clear_pending").await;
    driver
        .send(json!({ "type": "confirm_clear_estop", "challenge": challenge }))
        .await;
    driver.error("no_clear_pending").await;
    let still = until_state(&mut rig.states, "a state", |_| true).await;
    assert_eq!(
        still.mode,
        ControlMode::EStop,
        "cleared without confirmation"
    );

    // Asked again and confirmed in time, it clears.
    driver
        .send(json!({ "type": "autonomy", "action": "clear_estop" }))
        .await;
    let asked = driver
        .until("a challenge", |v| v["type"] == "confirm_clear_estop")
        .await;
    driver
        .send(json!({ "type": "confirm_clear_estop", "challenge": asked["challenge"] }))
        .await;
    driver
        .until("the clear confirmed", |v| v["type"] == "estop_cleared")
        .await;
    until_state(&mut rig.states, "the e-stop cleared", |s| {
        s.mode != ControlMode::EStop
    })
    .await;
    let h = rig
        .health
        .until(NodeKind::Operator, "operator-1", "the clear counted", |h| {
            h.counter("console.estop_clear.sent") == 1
        })
        .await;
    assert_eq!(h.counter("console.estop_clear.asked"), 2);
    assert!(h.counter("console.refused.clear_needs_control") >= 1);
    assert!(h.counter("console.refused.no_clear_pending") >= 4);
    rig.stop().await;
}

/// Opens the console's socket by hand and sends `frame` as it is: what no WebSocket library
/// would send. Returns once the console has closed the connection.
async fn raw_frame(port: u16, token: &str, frame: &[u8]) {
    let mut tcp = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .expect("connect");
    let request = format!(
        "GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
         Authorization: Bearer {token}\r\n\r\n"
    );
    tcp.write_all(request.as_bytes()).await.expect("send");
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        let n = tcp.read(&mut byte).await.expect("read the handshake");
        assert!(n == 1, "the console closed during the handshake");
        head.push(byte[0]);
    }
    assert!(
        head.starts_with(b"HTTP/1.1 101"),
        "{}",
        String::from_utf8_lossy(&head)
    );
    tcp.write_all(frame).await.expect("send the frame");
    let mut sink = vec![0u8; 64 * 1024];
    tokio::time::timeout(PATIENCE, async {
        loop {
            match tcp.read(&mut sink).await {
                Ok(0) | Err(_) => return,
                Ok(_) => {}
            }
        }
    })
    .await
    .expect("the console closes a socket that breaks the protocol");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_frames_and_a_flood_are_answered_or_closed_while_the_driver_drives() {
    let mut rig = Rig::start("hostile").await;
    let mut driver = Client::open(rig.port, &rig.token).await;
    driver.take_control().await;
    let x0 = settled(&mut rig.states).await.ee.position[0];
    let port = rig.port;
    let token = rig.token.clone();
    let attacks = async move {
        // Over the 16 KiB limit: the socket is closed as too big.
        let mut big = Client::open(port, &token).await;
        big.send_raw(Message::Text("x".repeat(20 * 1024).into()))
            .await;
        // The server closes it with 1009; the code itself may be lost when the close meets
        // the rest of the unread message (the kernel then resets the connection), but the
        // socket ends either way.
        let code = big.closed().await;
        assert!(matches!(code, Some(1009) | None), "closed with {code:?}");
        // Malformed: answered, and the socket stays open and usable.
        let mut odd = Client::open(port, &token).await;
        odd.send_raw(Message::Text("{not json".into())).await;
        odd.error("malformed").await;
        odd.send(json!({ "type": "hand", "position": [0, 0] }))
            .await;
        odd.error("malformed").await;
        odd.send(json!({ "type": "warp", "to": "mars" })).await;
        odd.error("malformed").await;
        odd.send_raw(Message::Binary(vec![0xff; 64].into())).await;
        odd.error("binary").await;
        odd.send(json!({ "type": "control", "take": true })).await;
        odd.error("other_has_control").await;
        odd.drain();
        odd.status("a status after all that", |_| true).await;
        // Unmasked, and of a reserved opcode: the connection is dropped.
        raw_frame(port, &token, &[0x81, 0x02, b'h', b'i']).await;
        raw_frame(port, &token, &[0x83, 0x80, 1, 2, 3, 4]).await;
        // A flood from one page: the excess is dropped and the page told.
        let mut flood = Client::open(port, &token).await;
        flood.beat(false).await;
        for _ in 0..2000 {
            flood
                .send_raw(Message::Text(r#"{"type":"heartbeat"}"#.into()))
                .await;
        }
        let told = flood.error("rate_limited").await;
        assert!(
            told["message"]
                .as_str()
                .is_some_and(|m| m.contains("dropped")),
            "{told}"
        );
    };
    // The driver drives through all of it.
    let (_, ()) = tokio::join!(attacks, push_forward(&driver));
    let mut moved = settled(&mut rig.states).await.ee.position[0] - x0;
    // A page starved of time on a loaded machine may lose a push to the deadman: pushes are
    // tried again, the attacks having been made during the first.
    for _ in 0..4 {
        if moved > 0.05 {
            break;
        }
        push_forward(&driver).await;
        moved = settled(&mut rig.states).await.ee.position[0] - x0;
    }
    assert!(moved > 0.05, "the driver's push moved the tool {moved} m");
    let s = driver.status("control kept", |_| true).await;
    assert_eq!(s["control"], "you", "{s}");
    let h = rig
        .health
        .until(
            NodeKind::Operator,
            "operator-1",
            "the attacks counted",
            |h| {
                h.counter("console.ws.oversized") >= 1
                    && h.counter("console.ws.broken") >= 2
                    && h.counter("console.input.rate_limited") > 0
            },
        )
        .await;
    assert!(h.counter("console.refused.malformed") >= 3);
    assert!(h.counter("console.refused.binary") >= 1);
    rig.stop().await;
}

/// Serves `page` to every request on `listener`: another site's page.
async fn serve_page(listener: tokio::net::TcpListener, page: String) {
    loop {
        let Ok((mut tcp, _)) = listener.accept().await else {
            return;
        };
        let page = page.clone();
        tokio::spawn(async move {
            let mut request = vec![0u8; 4096];
            let _ = tcp.read(&mut request).await;
            let response = format!(
                "HTTP/1.1 200 OK\r\nContent-Type: text/html\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{page}",
                page.len()
            );
            let _ = tcp.write_all(response.as_bytes()).await;
        });
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_page_of_another_origin_cannot_open_the_socket_in_a_real_browser() {
    let site = unique_site("origin");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(2).await;
    let (_, _, mut operator) = configs(&site, dir.path());
    let port = free_port();
    operator.input = InputConfig::Console;
    operator.console.listen = format!("127.0.0.1:{port}");
    let token = ConsoleToken::generate().expect("a token");
    operator.console.token = Some(token.clone());
    let mut health = HealthWatch::new(&s[1], &keys).await;
    let operator = spawn(&s[0], |s, stop| atmas_operator::run(s, operator, stop));

    // Another site's page, on another port (another origin), that even knows the token.
    let evil = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let evil_port = evil.local_addr().expect("an address").port();
    let page = format!(
        r#"<!doctype html><title>waiting</title><script>
const ws = new WebSocket("ws://127.0.0.1:{port}/ws?token={token}");
ws.onopen = () => {{ document.title = "opened"; ws.send(JSON.stringify({{ type: "control", take: true }})); }};
ws.onerror = () => {{ if (document.title === "waiting") document.title = "refused"; }};
</script>"#,
        token = token.as_str()
    );
    let server = tokio::spawn(serve_page(evil, page));
    let browser = Browser::start().await;
    let b = &browser;
    // The console answers; once it does, the foreign page's attempt means something.
    eventually("the console serving", || async move {
        tokio::net::TcpStream::connect(("127.0.0.1", port))
            .await
            .ok()
    })
    .await;
    browser
        .goto(&format!("http://127.0.0.1:{evil_port}/"))
        .await;
    let outcome = eventually("the foreign page's socket settled", || async move {
        let title = b.run("return document.title;").await;
        let title = title.as_str().unwrap_or_default().to_owned();
        (title != "waiting").then_some(title)
    })
    .await;
    assert_eq!(
        outcome, "refused",
        "a foreign page opened the console's socket"
    );
    health
        .until(
            NodeKind::Operator,
            "operator-1",
            "the refusal counted",
            |h| h.counter("console.ws.foreign_origin") >= 1 && h.counter("console.pages") == 0,
        )
        .await;

    // Tokenless connections, 32 of them, half asking for the socket and half saying nothing,
    // held open: none takes a page slot, and the operator's page still opens and drives.
    let mut idle = Vec::new();
    for i in 0..32 {
        let mut tcp = tokio::net::TcpStream::connect(("127.0.0.1", port))
            .await
            .expect("the console listens");
        if i % 2 == 0 {
            tcp.write_all(upgrade(port, "").as_bytes())
                .await
                .expect("sent");
        }
        idle.push(tcp);
    }
    // The console's own page, opened at the printed address: the console takes the token,
    // sets the session's cookie (out of the page's reach) and sends the browser to an address
    // without it.
    browser
        .goto(&format!(
            "http://127.0.0.1:{port}/?token={}",
            token.as_str()
        ))
        .await;
    eventually("the page connected with its session", || async move {
        (b.text("access").await == "drive").then_some(())
    })
    .await;
    let kept = b
        .run(r#"return [location.href, document.cookie, sessionStorage.length];"#)
        .await;
    assert_eq!(kept[0], format!("http://127.0.0.1:{port}/"), "{kept}");
    assert_eq!(kept[1], "", "the session cookie is HttpOnly: {kept}");
    assert_eq!(kept[2], 0, "{kept}");
    // Opened again in the tab without the token in the address, the session still drives.
    browser.goto(&format!("http://127.0.0.1:{port}/")).await;
    eventually("the page connected again with its session", || async move {
        (b.text("access").await == "drive").then_some(())
    })
    .await;
    drop(idle);
    super::take_control(b).await;
    browser.quit().await;
    server.abort();
    operator.stop().await;
}
