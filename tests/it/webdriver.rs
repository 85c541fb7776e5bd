//! Just enough of the W3C WebDriver protocol to drive Debian's headless Chromium through
//! chromedriver: a session, navigation, elements, key and pointer actions, scripts, and
//! scripts injected ahead of a page's own (through chromedriver's pass-through to the DevTools
//! protocol).

use std::os::unix::process::CommandExt;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::harness::{PATIENCE, free_port};

/// A chromedriver process and one browser session in it; both end on drop, the browser too
/// when a failing test never quits it.
pub(crate) struct Browser {
    driver: Child,
    port: u16,
    session: String,
    _profile: tempfile::TempDir,
}

impl Browser {
    /// Starts chromedriver and a headless Chromium. Fails the test if either is missing:
    /// `.ci/run` installs them (Debian's `chromium` and `chromium-driver`).
    pub(crate) async fn start() -> Self {
        let port = free_port();
        let driver = Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            // Its own process group, which its browser joins: killing the group on drop ends a
            // browser that would outlive a failed test, busy with its page.
            .process_group(0)
            .spawn()
            .expect("chromedriver runs (apt-get install chromium chromium-driver)");
        let deadline = Instant::now() + PATIENCE;
        while TcpStream::connect(("127.0.0.1", port)).await.is_err() {
            assert!(Instant::now() < deadline, "chromedriver did not listen");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let profile = tempfile::tempdir().expect("a browser profile directory");
        let mut browser = Self {
            driver,
            port,
            session: String::new(),
            _profile: profile,
        };
        // The flags keep a sandboxed, offline machine's Chromium from stalling on the
        // network and on the sandbox, which root cannot use.
        let args = [
            "--headless=new".to_owned(),
            "--no-sandbox".into(),
            "--disable-gpu".into(),
            // Chromium 137 and later give WebGL (the console's WebXR layer) no software
            // fallback unless asked: a GPU-less machine needs SwiftShader through ANGLE.
            "--use-angle=swiftshader".into(),
            "--enable-unsafe-swiftshader".into(),
            "--disable-quic".into(),
            "--no-first-run".into(),
            "--disable-background-networking".into(),
            "--disable-component-update".into(),
            "--disable-sync".into(),
            "--disable-dev-shm-usage".into(),
            "--window-size=1280,800".into(),
            format!("--user-data-dir={}", browser._profile.path().display()),
        ];
        let created = browser
            .call(
                "POST",
                "/session",
                json!({ "capabilities": { "alwaysMatch": {
                    "browserName": "chrome",
                    "goog:chromeOptions": { "binary": "/usr/bin/chromium", "args": args },
                }}}),
            )
            .await;
        browser.session = created["sessionId"]
            .as_str()
            .expect("a session id")
            .to_owned();
        browser
    }

    /// One WebDriver command; a hung browser fails the test instead of stalling it.
    async fn call(&self, method: &str, path: &str, body: Value) -> Value {
        tokio::time::timeout(PATIENCE, self.exchange(method, path, body))
            .await
            .unwrap_or_else(|_| panic!("chromedriver did not answer {method} {path}"))
    }

    async fn exchange(&self, method: &str, path: &str, body: Value) -> Value {
        let body = if method == "GET" {
            String::new()
        } else {
            body.to_string()
        };
        let request = format!(
            "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            self.port,
            body.len()
        );
        let mut stream = TcpStream::connect(("127.0.0.1", self.port))
            .await
            .expect("connect to chromedriver");
        stream
            .write_all(request.as_bytes())
            .await
            .expect("send to chromedriver");
        // chromedriver may keep the connection open: read the head, then Content-Length bytes.
        let mut response = Vec::new();
        let mut chunk = [0u8; 8192];
        let (head, body) = loop {
            let n = stream
                .read(&mut chunk)
                .await
                .expect("read from chromedriver");
            assert!(n > 0, "chromedriver closed the connection mid-response");
            response.extend_from_slice(&chunk[..n]);
            let Some(end) = response.windows(4).position(|w| w == b"\r\n\r\n") else {
                continue;
            };
            let head = String::from_utf8_lossy(&response[..end]).into_owned();
            let length = head
                .lines()
                .find_map(|l| {
                    let (name, value) = l.split_once(':')?;
                    name.eq_ignore_ascii_case("content-length")
                        .then(|| value.trim().parse::<usize>().ok())?
                })
                .unwrap_or(0);
            while response.len() < end + 4 + length {
                let n = stream
                    .read(&mut chunk)
                    .await
                    .expect("read from chromedriver");
                assert!(n > 0, "chromedriver closed the connection mid-body");
                response.extend_from_slice(&chunk[..n]);
            }
            let body = String::from_utf8_lossy(&response[end + 4..end + 4 + length]).into_owned();
            break (head, body);
        };
        let value: Value = serde_json::from_str(&body).unwrap_or_else(|e| {
            panic!("chromedriver answered {head}: {e}: {body}");
        });
        let value = value["value"].clone();
        assert!(
            head.starts_with("HTTP/1.1 200"),
            "WebDriver {method} {path} failed: {value}"
        );
        value
    }

    fn at(&self, path: &str) -> String {
        format!("/session/{}{path}", self.session)
    }

    pub(crate) async fn goto(&self, url: &str) {
        self.call("POST", &self.at("/url"), json!({ "url": url }))
            .await;
    }

    /// Runs `source` in every document this session loads from now on, before the
    /// document's own scripts: how a test gives a page devices the browser does not have.
    pub(crate) async fn on_new_document(&self, source: &str) {
        self.call(
            "POST",
            &self.at("/goog/cdp/execute"),
            json!({
                "cmd": "Page.addScriptToEvaluateOnNewDocument",
                "params": { "source": source },
            }),
        )
        .await;
    }

    /// The element with this id.
    pub(crate) async fn element(&self, id: &str) -> String {
        let found = self
            .call(
                "POST",
                &self.at("/element"),
                json!({ "using": "css selector", "value": format!("#{id}") }),
            )
            .await;
        found
            .as_object()
            .and_then(|o| o.values().next())
            .and_then(Value::as_str)
            .expect("an element reference")
            .to_owned()
    }

    pub(crate) async fn text(&self, id: &str) -> String {
        let element = self.element(id).await;
        self.call(
            "GET",
            &self.at(&format!("/element/{element}/text")),
            json!({}),
        )
        .await
        .as_str()
        .unwrap_or_default()
        .to_owned()
    }

    pub(crate) async fn click(&self, id: &str) {
        let element = self.element(id).await;
        self.call(
            "POST",
            &self.at(&format!("/element/{element}/click")),
            json!({}),
        )
        .await;
    }

    /// Presses `key` and holds it for `hold` before letting go, as a person would.
    pub(crate) async fn hold_key(&self, key: &str, hold: Duration) {
        let actions = json!({ "actions": [{
            "type": "key", "id": "keyboard",
            "actions": [
                { "type": "keyDown", "value": key },
                { "type": "pause", "duration": hold.as_millis() as u64 },
                { "type": "keyUp", "value": key },
            ],
        }]});
        self.call("POST", &self.at("/actions"), actions).await;
    }

    /// Drags the mouse from the middle of element `id` by (`dx`, `dy`) pixels over `over`.
    pub(crate) async fn drag(&self, id: &str, dx: i64, dy: i64, over: Duration) {
        let element = self.element(id).await;
        let origin = json!({ "element-6066-11e4-a52e-4f735466cecf": element });
        let actions = json!({ "actions": [{
            "type": "pointer", "id": "mouse", "parameters": { "pointerType": "mouse" },
            "actions": [
                { "type": "pointerMove", "origin": origin, "x": 0, "y": 0, "duration": 0 },
                { "type": "pointerDown", "button": 0 },
                { "type": "pointerMove", "origin": "pointer", "x": dx, "y": dy,
                  "duration": over.as_millis() as u64 },
                { "type": "pointerUp", "button": 0 },
            ],
        }]});
        self.call("POST", &self.at("/actions"), actions).await;
    }

    /// Runs `script` in the page and returns its value.
    pub(crate) async fn run(&self, script: &str) -> Value {
        self.call(
            "POST",
            &self.at("/execute/sync"),
            json!({ "script": script, "args": [] }),
        )
        .await
    }

    /// Runs `script` in the page; it calls `arguments[arguments.length - 1]` with its result.
    pub(crate) async fn run_async(&self, script: &str) -> Value {
        self.call(
            "POST",
            &self.at("/execute/async"),
            json!({ "script": script, "args": [] }),
        )
        .await
    }
}

impl Browser {
    /// Ends the browser session, then chromedriver.
    pub(crate) async fn quit(self) {
        self.call("DELETE", &self.at(""), json!({})).await;
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-KILL", "--", &format!("-{}", self.driver.id())])
            .stderr(Stdio::null())
            .status();
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}
