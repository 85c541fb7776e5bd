//! A console page as a test drives one: a WebSocket kept read in a task of its own (so that it
//! answers the console's pings), beating ten times a second while told to, sending what it is
//! given and handing on every text message, and a synthetic `{"type": "closed"}` when the
//! console closes it.

use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tokio_tungstenite::tungstenite::Message;

use crate::harness::PATIENCE;

enum Do {
    Send(Message),
    Beat(bool),
}

pub(crate) struct Client {
    to: mpsc::Sender<Do>,
    texts: mpsc::Receiver<Value>,
    task: JoinHandle<()>,
}

impl Drop for Client {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl Client {
    /// Opens a page's socket on the console at `port` with `token` (the station's, or the
    /// watch token) as a bearer token, as a client that is not a browser does; it beats.
    pub(crate) async fn open(port: u16, token: &str) -> Self {
        let deadline = tokio::time::Instant::now() + PATIENCE;
        let socket = loop {
            match tokio_tungstenite::connect_async(crate::harness::console_socket(port, token))
                .await
            {
                Ok((socket, _)) => break socket,
                Err(e) => {
                    assert!(
                        tokio::time::Instant::now() < deadline,
                        "the console takes no page: {e}"
                    );
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            }
        };
        let (to, mut todo) = mpsc::channel::<Do>(4096);
        let (text_tx, texts) = mpsc::channel(4096);
        let task = tokio::spawn(async move {
            let (mut sink, mut stream) = socket.split();
            let mut tick = tokio::time::interval(Duration::from_millis(100));
            let mut beating = true;
            let closed = loop {
                tokio::select! {
                    _ = tick.tick() => {
                        if beating && sink.send(Message::Text(r#"{"type":"heartbeat"}"#.into())).await.is_err() {
                            break json!({ "type": "closed", "code": null });
                        }
                    }
                    order = todo.recv() => match order {
                        Some(Do::Send(m)) => {
                            if sink.send(m).await.is_err() {
                                break json!({ "type": "closed", "code": null });
                            }
                        }
                        Some(Do::Beat(on)) => beating = on,
                        None => return,
                    },
                    message = stream.next() => match message {
                        Some(Ok(Message::Text(text))) => {
                            if let Ok(v) = serde_json::from_str::<Value>(text.as_str()) {
                                // A test that does not read them lets them go.
                                let _ = text_tx.try_send(v);
                            }
                        }
                        Some(Ok(Message::Close(frame))) => {
                            break json!({ "type": "closed", "code": frame.map(|f| u16::from(f.code)) });
                        }
                        Some(Ok(_)) => {}
                        Some(Err(_)) | None => break json!({ "type": "closed", "code": null }),
                    },
                }
            };
            let _ = text_tx.send(closed).await;
        });
        Self { to, texts, task }
    }

    async fn order(&self, what: Do) {
        // A page the console closed takes no more orders; the test sees it closed.
        let _ = self.to.send(what).await;
    }

    /// Sends `message` as JSON text.
    pub(crate) async fn send(&self, message: Value) {
        self.order(Do::Send(Message::Text(message.to_string().into())))
            .await;
    }

    /// Sends a WebSocket message as it is.
    pub(crate) async fn send_raw(&self, message: Message) {
        self.order(Do::Send(message)).await;
    }

    pub(crate) async fn beat(&self, on: bool) {
        self.order(Do::Beat(on)).await;
    }

    /// The first message from now on that satisfies `ok`; a timeout names the last one seen.
    pub(crate) async fn until(&mut self, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
        let mut last = Value::Null;
        let found = tokio::time::timeout(PATIENCE, async {
            loop {
                let v = self.texts.recv().await?;
                if ok(&v) {
                    return Some(v);
                }
                last = v;
            }
        })
        .await;
        match found {
            Ok(Some(v)) => v,
            _ => panic!("no message with {what}; the last: {last}"),
        }
    }

    /// Forgets what came so far.
    pub(crate) fn drain(&mut self) {
        while self.texts.try_recv().is_ok() {}
    }

    /// The next error the console answers with `code`.
    pub(crate) async fn error(&mut self, code: &str) -> Value {
        self.until(&format!("error {code}"), |v| {
            v["type"] == "error" && v["code"] == code
        })
        .await
    }

    /// The next status that satisfies `ok`.
    pub(crate) async fn status(&mut self, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
        self.until(what, |v| v["type"] == "status" && ok(v)).await
    }

    /// Takes control of the robot and waits for the console to say so.
    pub(crate) async fn take_control(&mut self) {
        self.send(json!({ "type": "control", "take": true })).await;
        self.status("control", |s| s["control"] == "you").await;
    }

    /// The console's close of this socket: its close code, if it sent one.
    pub(crate) async fn closed(&mut self) -> Option<u64> {
        self.until("the socket closed", |v| v["type"] == "closed")
            .await["code"]
            .as_u64()
    }
}

/// A hand message: at `position`, clutch and gripper as given.
pub(crate) fn hand(position: [f64; 3], clutch: bool) -> Value {
    json!({
        "type": "hand",
        "position": position,
        "orientation": [0.0, 0.0, 0.0, 1.0],
        "clutch": clutch,
        "grip": false,
    })
}
