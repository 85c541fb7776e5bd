//! One page's WebSocket: what it may send, what it is told, and the bounds on both.
//!
//! A page is assumed hostile until it shows the station's token: without it, it may watch
//! (frames, status) and say which frame it displayed, nothing else. Whatever it is, its
//! messages are bounded in size (a larger one closes the socket) and rate (the excess is
//! dropped and the page told), and a page that falls silent, not even answering pings, loses
//! control and its socket after the idle timeout. Writing to the page runs in a task of its
//! own, so a page that stops reading cannot keep the node from noticing that it went quiet.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use atmas_proto::msg::{AutonomyAction, Eye, Likert, Method, Pose};
use atmas_proto::rate::Bucket;
use atmas_proto::time::now_ns;
use axum::body::Bytes;
use axum::extract::ws::{CloseFrame, Message, WebSocket};
use futures_util::stream::SplitSink;
use futures_util::{SinkExt, StreamExt};
use serde::Deserialize;
use serde_json::json;
use tokio::sync::{broadcast, mpsc};

use super::{Driver, HAND_RANGE_M, Hub, lock, status};
use crate::study::person::{Desk, DeskRefusal};

/// How long a page has to confirm an e-stop clear it asked for.
pub(crate) const CLEAR_CONFIRM_WITHIN: Duration = Duration::from_secs(5);
/// Messages queued for a page that reads slowly; more are dropped (it is sent the newest
/// status ten times a second anyway).
const OUTBOX: usize = 32;
/// How long a closing page's writer may take to flush its last words.
const FAREWELL_WITHIN: Duration = Duration::from_millis(500);
/// How often a page is told again that its messages are being dropped.
const RATE_NOTICE_EVERY: Duration = Duration::from_secs(1);
/// WebSocket close code for a message too big (RFC 6455, 7.4.1).
const CLOSE_TOO_BIG: u16 = 1009;
/// WebSocket close code for a page going away (here: gone quiet).
const CLOSE_GOING_AWAY: u16 = 1001;

/// An open socket's claim on one of the console's `max_pages` places, given back when the
/// socket closes or its upgrade fails.
#[derive(Debug)]
pub(crate) struct Slot(Arc<Hub>);

impl Slot {
    /// A place, if one is free.
    pub(crate) fn take(hub: &Arc<Hub>) -> Option<Self> {
        let max = hub.config.max_pages;
        hub.open
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
                (n < max).then_some(n + 1)
            })
            .ok()
            .map(|_| Self(Arc::clone(hub)))
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.open.fetch_sub(1, Ordering::AcqRel);
    }
}

/// One open page.
#[derive(Debug, Default)]
pub(crate) struct Page {
    /// Capture time of the newest frame it displayed.
    shown_capture_ns: Option<u64>,
}

impl Page {
    pub(crate) fn view_age_ms(&self) -> Option<u64> {
        self.shown_capture_ns
            .map(|c| now_ns().saturating_sub(c) / 1_000_000)
    }
}

/// Why the socket ended.
enum End {
    Closed,
    Idle,
    TooBig,
    Broken,
}

pub(crate) async fn page_session(
    socket: WebSocket,
    hub: Arc<Hub>,
    slot: Slot,
    authenticated: bool,
) {
    let _slot = slot;
    let id = hub.next_page.fetch_add(1, Ordering::Relaxed);
    hub.counts.pages.fetch_add(1, Ordering::Relaxed);
    tracing::info!(page = id, authenticated, "console page opened");
    let (sink, mut stream) = socket.split();
    let (out, outbox) = mpsc::channel(OUTBOX);
    let mut writer = tokio::spawn(write_page(sink, outbox, hub.frames.subscribe()));
    let tell = |reply: serde_json::Value| {
        if out
            .try_send(Message::Text(reply.to_string().into()))
            .is_err()
        {
            hub.counts.replies_dropped.fetch_add(1, Ordering::Relaxed);
        }
    };
    if !authenticated {
        tell(json!({
            "type": "error",
            "code": "watch_only",
            "message": "this page has no valid console token: it may watch, not drive or stop \
                        (open the address the operator node printed)",
        }));
    }
    let idle = Duration::from_millis(u64::from(hub.config.idle_timeout_ms));
    let mut status_tick = tokio::time::interval(Duration::from_millis(100));
    let mut ping = tokio::time::interval(idle / 4);
    let mut heard = Instant::now();
    let mut limiter = Limiter::new(hub.config.max_inputs_per_s, authenticated);
    let mut page = Page::default();
    let mut writer_done = false;
    let end = loop {
        tokio::select! {
            message = stream.next() => {
                let text = match Heard::of(message, id) {
                    Heard::Text(text) => Some(text),
                    Heard::Binary => None,
                    Heard::Control => {
                        heard = Instant::now();
                        continue;
                    }
                    Heard::End(end) => break end,
                };
                heard = Instant::now();
                let text = text.as_ref().map(|t| t.as_str());
                if let Some(reply) = answer(&hub, id, authenticated, &mut page, &mut limiter, text).await {
                    tell(reply);
                }
            }
            () = tokio::time::sleep_until((heard + idle).into()) => break End::Idle,
            _ = ping.tick() => {
                let _ = out.try_send(Message::Ping(Bytes::new()));
            }
            _ = status_tick.tick() => {
                let s = status(&hub, Some(id), Some(&page), authenticated).to_string();
                // A page too slow to take its status gets the next one.
                let _ = out.try_send(Message::Text(s.into()));
            }
            _ = &mut writer => {
                writer_done = true;
                break End::Closed;
            }
        }
    };
    // Control goes first: a page gone quiet must not hold it while its farewell drains.
    let released = hub.release(id);
    for message in farewell(&hub, end) {
        let reply = matches!(message, Message::Text(_));
        if out.try_send(message).is_err() && reply {
            hub.counts.replies_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
    drop(out);
    if !writer_done
        && tokio::time::timeout(FAREWELL_WITHIN, &mut writer)
            .await
            .is_err()
    {
        writer.abort();
    }
    tracing::info!(page = id, released, "console page closed");
}

/// Acts on one message of page `id` (`None`: not text) within its rate: what the page is
/// told, if anything.
async fn answer(
    hub: &Hub,
    id: u64,
    authenticated: bool,
    page: &mut Page,
    limiter: &mut Limiter,
    text: Option<&str>,
) -> Option<serde_json::Value> {
    if let Admission::Drop { notice } = limiter.admit(text) {
        hub.counts.rate_limited.fetch_add(1, Ordering::Relaxed);
        return notice.then(|| limiter.notice(hub.config.max_inputs_per_s));
    }
    let outcome = match text {
        Some(text) => input(hub, id, authenticated, page, text).await,
        None => Err(Refusal::Binary),
    };
    match outcome {
        Ok(reply) => reply,
        Err(refusal) => {
            hub.refused(refusal.code());
            Some(json!({
                "type": "error",
                "code": refusal.code(),
                "message": refusal.to_string(),
            }))
        }
    }
}

/// What the socket brought.
enum Heard {
    Text(axum::extract::ws::Utf8Bytes),
    Binary,
    /// A ping or a pong: the page is alive, nothing to act on.
    Control,
    End(End),
}

impl Heard {
    fn of(message: Option<Result<Message, axum::Error>>, id: u64) -> Self {
        match message {
            Some(Ok(Message::Text(text))) => Self::Text(text),
            Some(Ok(Message::Binary(_))) => Self::Binary,
            Some(Ok(Message::Ping(_) | Message::Pong(_))) => Self::Control,
            Some(Ok(Message::Close(_))) | None => Self::End(End::Closed),
            Some(Err(e)) => {
                tracing::debug!(page = id, "console socket: {e}");
                Self::End(if too_big(&e) {
                    End::TooBig
                } else {
                    End::Broken
                })
            }
        }
    }
}

/// Counts how the socket ended; what the page is told last, if anything.
fn farewell(hub: &Hub, end: End) -> Vec<Message> {
    let close = |code, reason: &str| {
        Message::Close(Some(CloseFrame {
            code,
            reason: reason.into(),
        }))
    };
    match end {
        End::Closed => Vec::new(),
        End::Broken => {
            hub.counts.broken.fetch_add(1, Ordering::Relaxed);
            Vec::new()
        }
        End::Idle => {
            hub.counts.idle_closed.fetch_add(1, Ordering::Relaxed);
            // A page gone quiet reads nothing more; the close frame is for its socket.
            vec![close(
                CLOSE_GOING_AWAY,
                "nothing heard from the page: control released",
            )]
        }
        End::TooBig => {
            hub.counts.oversized.fetch_add(1, Ordering::Relaxed);
            let why = json!({
                "type": "error",
                "code": "too_big",
                "message": format!(
                    "a message was larger than {} bytes; the socket is closed",
                    hub.config.max_message_bytes
                ),
            });
            vec![
                Message::Text(why.to_string().into()),
                close(CLOSE_TOO_BIG, "message too big"),
            ]
        }
    }
}

/// Whether a page's message is acted on.
#[derive(Debug, PartialEq, Eq)]
enum Admission {
    Act,
    /// Over the page's rate: dropped, and with `notice` the page is due a word about it.
    Drop {
        notice: bool,
    },
}

/// A page's rate limit. The excess is dropped, except an e-stop from a page that may stop:
/// its stop always goes through, however many messages came before it. A watch-only page's
/// stop would only be refused, so past the limit it is dropped like the rest.
#[derive(Debug)]
struct Limiter {
    bucket: Bucket,
    may_stop: bool,
    dropped: u64,
    noticed: Option<Instant>,
}

impl Limiter {
    fn new(per_s: u32, may_stop: bool) -> Self {
        Self {
            // A second's worth at once.
            bucket: Bucket::new(f64::from(per_s), f64::from(per_s)),
            may_stop,
            dropped: 0,
            noticed: None,
        }
    }

    /// Whether to act on a message (`None`: not text).
    fn admit(&mut self, text: Option<&str>) -> Admission {
        if self.bucket.take(Instant::now()) || (self.may_stop && text.is_some_and(is_stop)) {
            return Admission::Act;
        }
        self.dropped += 1;
        let notice = self
            .noticed
            .is_none_or(|at| at.elapsed() >= RATE_NOTICE_EVERY);
        if notice {
            self.noticed = Some(Instant::now());
        }
        Admission::Drop { notice }
    }

    /// What the page is told of its dropped messages.
    fn notice(&self, per_s: u32) -> serde_json::Value {
        json!({
            "type": "error",
            "code": "rate_limited",
            "message": format!(
                "too many messages: {} dropped so far (at most {per_s} a second)",
                self.dropped
            ),
        })
    }
}

/// Whether a page's text is the e-stop.
fn is_stop(text: &str) -> bool {
    matches!(
        serde_json::from_str(text),
        Ok(Input::Autonomy {
            action: Switch::Estop
        })
    )
}

/// Whether the socket failed on a message over `max_message_bytes`. axum's error hides
/// tungstenite's type (of a version of its own), not its text: "Space limit exceeded".
fn too_big(e: &axum::Error) -> bool {
    e.to_string().contains("Space limit exceeded")
}

/// Sends the page its frames and what the session has for it, until the session is done.
async fn write_page(
    mut sink: SplitSink<WebSocket, Message>,
    mut outbox: mpsc::Receiver<Message>,
    mut frames: broadcast::Receiver<Bytes>,
) {
    loop {
        let message = tokio::select! {
            biased;
            m = outbox.recv() => match m {
                Some(m) => m,
                None => break,
            },
            f = frames.recv() => match f {
                Ok(bytes) => Message::Binary(bytes),
                // A slow page skips frames; it never holds the others back.
                Err(broadcast::error::RecvError::Lagged(_)) => continue,
                Err(broadcast::error::RecvError::Closed) => break,
            },
        };
        let closing = matches!(message, Message::Close(_));
        if sink.send(message).await.is_err() || closing {
            break;
        }
    }
    let _ = sink.close().await;
}

/// Why a page's message was not acted on, as the page is told.
#[derive(Debug, thiserror::Error)]
pub(crate) enum Refusal {
    #[error("malformed console input: {0}")]
    Malformed(String),
    #[error("the console takes JSON text messages only")]
    Binary,
    #[error("this page has no valid console token: it may watch, not drive, switch or stop")]
    WatchOnly,
    #[error("the simulated operator is driving; this console can only watch and stop the robot")]
    Simulated,
    #[error("another console has control; it must release it first")]
    OtherHasControl,
    #[error("this console does not have control; take it first")]
    NoControl,
    #[error("only the page in control may clear the e-stop; take control first")]
    ClearNeedsControl,
    #[error("no e-stop clear is waiting for this page's confirmation; ask again")]
    NoClearPending,
    #[error("the confirmation came too late; ask again")]
    ClearExpired,
    #[error("the robot is not emergency-stopped: there is no stop to clear")]
    NotStopped,
    #[error("{0}")]
    OutOfRange(String),
    #[error("the autonomy switch is for VA; this session uses {0}")]
    NotVa(&'static str),
    #[error("frame {seq} of the {eye:?} eye was not sent")]
    UnknownFrame { eye: Eye, seq: u64 },
    #[error("the command could not be sent: {0}")]
    Send(String),
    #[error("this console runs no study session")]
    NoStudy,
    #[error("no trial is running: start the next trial first")]
    BetweenTrials,
    #[error("{0}")]
    Study(#[from] DeskRefusal),
}

impl Refusal {
    /// Its name in the page's error and in the health counters.
    pub(crate) fn code(&self) -> &'static str {
        match self {
            Refusal::Malformed(_) => "malformed",
            Refusal::Binary => "binary",
            Refusal::WatchOnly => "watch_only",
            Refusal::Simulated => "simulated",
            Refusal::OtherHasControl => "other_has_control",
            Refusal::NoControl => "no_control",
            Refusal::ClearNeedsControl => "clear_needs_control",
            Refusal::NoClearPending => "no_clear_pending",
            Refusal::ClearExpired => "clear_expired",
            Refusal::NotStopped => "not_stopped",
            Refusal::OutOfRange(_) => "out_of_range",
            Refusal::NotVa(_) => "not_va",
            Refusal::UnknownFrame { .. } => "unknown_frame",
            Refusal::Send(_) => "send_failed",
            Refusal::NoStudy => "no_study",
            Refusal::BetweenTrials => "between_trials",
            Refusal::Study(_) => "study_not_now",
        }
    }
}

/// What a page may send.
#[derive(Debug, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
enum Input {
    /// The hand pose its keyboard, mouse, gamepad or XR controller produced.
    Hand {
        position: [f64; 3],
        orientation: [f64; 4],
        clutch: bool,
        grip: bool,
    },
    /// The autonomy switch, the e-stop, and asking to clear it.
    Autonomy { action: Switch },
    /// Confirms the e-stop clear this page asked for, with the challenge it was given.
    ConfirmClearEstop { challenge: String },
    /// Take (true) or release (false) control of the robot.
    Control { take: bool },
    /// The page displayed frame `seq` of `eye`.
    Shown { eye: EyeName, seq: u64 },
    /// The page is alive: it sends this ten times a second, whatever its operator does.
    Heartbeat,
    /// The participant starts the study session's trial `trial`.
    StudyStart { trial: u32 },
    /// The participant's answers to trial `trial`'s questions, each 1 to 7.
    StudyAnswers { trial: u32, q1: u8, q2: u8, q3: u8 },
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "snake_case")]
enum Switch {
    Grant,
    Revoke,
    Estop,
    ClearEstop,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "snake_case")]
enum EyeName {
    Left,
    Right,
}

/// An e-stop clear asked for and not yet confirmed.
#[derive(Debug)]
pub(crate) struct Challenge {
    pub(crate) page: u64,
    nonce: String,
    until: Instant,
    /// The stop the page was shown when it asked: the clear names it.
    stop: u64,
}

/// Acts on one message from page `id`: a reply for the page, if it gets one, or why not.
async fn input(
    hub: &Hub,
    id: u64,
    authenticated: bool,
    page: &mut Page,
    text: &str,
) -> Result<Option<serde_json::Value>, Refusal> {
    let message: Input =
        serde_json::from_str(text).map_err(|e| Refusal::Malformed(e.to_string()))?;
    let has_control = || *lock(&hub.control) == Some(id);
    match message {
        Input::Heartbeat => {
            lock(&hub.beats).insert(id, Instant::now());
            hub.counts.page_heartbeats.fetch_add(1, Ordering::Relaxed);
            return Ok(None);
        }
        Input::Shown { eye, seq } => {
            let eye = match eye {
                EyeName::Left => Eye::Left,
                EyeName::Right => Eye::Right,
            };
            let capture = lock(&hub.recent)
                .iter()
                .rev()
                .find(|(e, s, _)| *e == eye && *s == seq)
                .map(|&(_, _, c)| c);
            let Some(capture) = capture else {
                return Err(Refusal::UnknownFrame { eye, seq });
            };
            if page.shown_capture_ns.is_none_or(|c| capture > c) {
                page.shown_capture_ns = Some(capture);
            }
            let ms = now_ns().saturating_sub(capture) as f64 * 1e-6;
            lock(&hub.latency).record(eye, ms);
            return Ok(None);
        }
        _ if !authenticated => return Err(Refusal::WatchOnly),
        _ => {}
    }
    match message {
        Input::Heartbeat | Input::Shown { .. } => Ok(None),
        Input::Control { take } => {
            if hub.driver == Driver::Simulated {
                return Err(Refusal::Simulated);
            }
            let released = {
                let mut control = lock(&hub.control);
                match (take, *control) {
                    (true, None) => *control = Some(id),
                    (true, Some(holder)) if holder == id => {}
                    (true, Some(_)) => return Err(Refusal::OtherHasControl),
                    (false, Some(holder)) if holder == id => *control = None,
                    (false, _) => return Ok(None),
                }
                control.is_none()
            };
            if released {
                // Giving up the console gives up the robot: another station may take it.
                hub.commands
                    .request(AutonomyAction::Release)
                    .await
                    .map_err(|e| Refusal::Send(e.to_string()))?;
            }
            Ok(None)
        }
        Input::Hand {
            position,
            orientation,
            clutch,
            grip,
        } => {
            if !has_control() {
                return Err(Refusal::NoControl);
            }
            let pose = Pose {
                position,
                orientation,
            };
            if !hub.trial_runs() {
                return Err(Refusal::BetweenTrials);
            }
            hand(hub, page, pose, clutch, grip).await
        }
        Input::ConfirmClearEstop { challenge } => confirm_clear(hub, id, &challenge).await,
        Input::Autonomy { action } => switch(hub, id, action, has_control()).await,
        Input::StudyStart { trial } => {
            let desk = study_desk(hub, has_control())?;
            desk.start(trial)?;
            Ok(None)
        }
        Input::StudyAnswers { trial, q1, q2, q3 } => {
            let desk = study_desk(hub, has_control())?;
            let answers = Likert { q1, q2, q3 };
            answers
                .validate()
                .map_err(|e| Refusal::OutOfRange(e.to_string()))?;
            desk.answer(trial, answers)?;
            Ok(None)
        }
    }
}

/// The study session's desk, for the page in control: the participant's.
fn study_desk(hub: &Hub, has_control: bool) -> Result<&Desk, Refusal> {
    let desk = hub.desk.as_ref().ok_or(Refusal::NoStudy)?;
    if !has_control {
        return Err(Refusal::NoControl);
    }
    Ok(desk)
}

/// The page in control sends a hand pose: within reach of the mapping, and a valid pose.
async fn hand(
    hub: &Hub,
    page: &Page,
    pose: Pose,
    clutch: bool,
    grip: bool,
) -> Result<Option<serde_json::Value>, Refusal> {
    if let Some(v) = pose
        .position
        .iter()
        .find(|v| !(v.is_finite() && v.abs() <= HAND_RANGE_M))
    {
        return Err(Refusal::OutOfRange(format!(
            "hand position component {v} is outside ±{HAND_RANGE_M} m"
        )));
    }
    pose.validate("hand")
        .map_err(|e| Refusal::OutOfRange(e.to_string()))?;
    let age = page.view_age_ms().unwrap_or(0);
    hub.commands
        .hand(pose, clutch, grip, u32::try_from(age).unwrap_or(u32::MAX))
        .await
        .map_err(|e| Refusal::Send(e.to_string()))?;
    hub.counts.hands_sent.fetch_add(1, Ordering::Relaxed);
    Ok(None)
}

/// The autonomy switch and the e-stop from page `id`, which `has_control` or not.
async fn switch(
    hub: &Hub,
    id: u64,
    action: Switch,
    has_control: bool,
) -> Result<Option<serde_json::Value>, Refusal> {
    let action = match action {
        // Stopping is every authenticated page's right, whoever drives.
        Switch::Estop => AutonomyAction::EStop,
        Switch::ClearEstop => return ask_clear(hub, id),
        Switch::Grant | Switch::Revoke if !has_control => return Err(Refusal::NoControl),
        Switch::Grant if !hub.trial_runs() => {
            return Err(Refusal::BetweenTrials);
        }
        Switch::Grant => {
            let method = hub.seen.borrow().method;
            if !method.is_some_and(Method::may_switch) {
                return Err(Refusal::NotVa(method.map_or("no method", Method::as_str)));
            }
            AutonomyAction::Grant
        }
        Switch::Revoke => AutonomyAction::Revoke,
    };
    hub.commands
        .request(action)
        .await
        .map_err(|e| Refusal::Send(e.to_string()))?;
    Ok(None)
}

/// Page `id` asks to clear the e-stop: it is given a challenge to confirm.
fn ask_clear(hub: &Hub, id: u64) -> Result<Option<serde_json::Value>, Refusal> {
    // With a simulated operator no page has control: a page with the token supervises it,
    // and nobody else could clear the stop.
    if hub.driver == Driver::Person && *lock(&hub.control) != Some(id) {
        return Err(Refusal::ClearNeedsControl);
    }
    let stop = hub
        .seen
        .borrow()
        .state
        .as_ref()
        .and_then(|s| s.estop)
        .map(|e| e.id)
        .ok_or(Refusal::NotStopped)?;
    let nonce = nonce();
    *lock(&hub.clear) = Some(Challenge {
        page: id,
        nonce: nonce.clone(),
        until: Instant::now() + CLEAR_CONFIRM_WITHIN,
        stop,
    });
    hub.counts.clear_asked.fetch_add(1, Ordering::Relaxed);
    Ok(Some(json!({
        "type": "confirm_clear_estop",
        "challenge": nonce,
        "stop": stop.to_string(),
        "within_ms": CLEAR_CONFIRM_WITHIN.as_millis() as u64,
    })))
}

/// Page `id` confirms the e-stop clear it asked for: the robot is told, if the challenge is
/// the one it was given, in time, and it still has control.
async fn confirm_clear(
    hub: &Hub,
    id: u64,
    challenge: &str,
) -> Result<Option<serde_json::Value>, Refusal> {
    // Taken whatever the outcome: a challenge answers once.
    let pending = lock(&hub.clear).take_if(|c| c.page == id);
    let Some(pending) = pending.filter(|c| nonce_eq(&c.nonce, challenge)) else {
        return Err(Refusal::NoClearPending);
    };
    if Instant::now() > pending.until {
        return Err(Refusal::ClearExpired);
    }
    if hub.driver == Driver::Person && *lock(&hub.control) != Some(id) {
        return Err(Refusal::ClearNeedsControl);
    }
    hub.commands
        .request(AutonomyAction::ClearEStop { stop: pending.stop })
        .await
        .map_err(|e| Refusal::Send(e.to_string()))?;
    hub.counts.clear_done.fetch_add(1, Ordering::Relaxed);
    Ok(Some(json!({ "type": "estop_cleared" })))
}

/// A fresh e-stop clear challenge.
fn nonce() -> String {
    use rand::Rng;
    let bytes: [u8; 16] = rand::rng().random();
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn nonce_eq(a: &str, b: &str) -> bool {
    use subtle::ConstantTimeEq;
    bool::from(a.as_bytes().ct_eq(b.as_bytes()))
}

#[cfg(test)]
mod tests {
    //! The page's messages through [`input`], against a hub whose commands go out on a real
    //! (lone) Zenoh session and are read back from it.

    use super::*;
    use crate::command::Commands;
    use crate::config::ConsoleConfig;
    use crate::console::Driver;
    use crate::console::access::{Access, ConsoleToken};
    use crate::seen::{Seen, SeenTx};
    use atmas_proto::bus::{self, Subscription, ZenohSettings};
    use atmas_proto::keys::{Keys, station_port};
    use atmas_proto::msg::{AutonomyRequest, TeleopCommand};
    use serde_json::Value;
    use tokio::sync::watch;
    use zenoh::Session;

    const WAIT: Duration = Duration::from_secs(2);

    #[test]
    fn past_its_rate_a_watch_only_page_has_its_stop_dropped_too() {
        let mut limiter = Limiter::new(1, false);
        let stop = json!({"type": "autonomy", "action": "estop"}).to_string();
        assert_eq!(limiter.admit(Some(&stop)), Admission::Act);
        assert_eq!(limiter.admit(Some(&stop)), Admission::Drop { notice: true });
    }

    #[test]
    fn past_its_rate_a_page_is_dropped_and_told_once_a_second_but_its_stop_goes_through() {
        let mut limiter = Limiter::new(3, true);
        let hand = json!({"type": "hand", "position": [0.0, 0.0, 0.0],
            "orientation": [0.0, 0.0, 0.0, 1.0], "clutch": true, "grip": false})
        .to_string();
        let stop = json!({"type": "autonomy", "action": "estop"}).to_string();
        let grant = json!({"type": "autonomy", "action": "grant"}).to_string();
        for _ in 0..3 {
            assert_eq!(limiter.admit(Some(&hand)), Admission::Act);
        }
        assert_eq!(limiter.admit(Some(&hand)), Admission::Drop { notice: true });
        assert_eq!(
            limiter.admit(Some(&grant)),
            Admission::Drop { notice: false }
        );
        assert_eq!(limiter.admit(None), Admission::Drop { notice: false });
        for _ in 0..100 {
            assert_eq!(limiter.admit(Some(&stop)), Admission::Act);
        }
        assert_eq!(
            limiter.admit(Some("{\"type\": \"autonomy\", \"action\": \"est")),
            Admission::Drop { notice: false }
        );
        let notice = limiter.notice(3);
        assert_eq!(notice["code"], "rate_limited");
        assert_eq!(
            notice["message"],
            "too many messages: 4 dropped so far (at most 3 a second)"
        );
    }

    struct Rig {
        hub: Hub,
        teleop: Subscription<TeleopCommand>,
        autonomy: Subscription<AutonomyRequest>,
        seen: SeenTx,
        _session: Session,
    }

    impl Rig {
        async fn new(driver: Driver, method: Method) -> Self {
            Self::with_desk(driver, method, None).await
        }

        async fn with_desk(driver: Driver, method: Method, desk: Option<Desk>) -> Self {
            let session = bus::open(&ZenohSettings::default())
                .await
                .expect("a lone peer");
            let keys = Keys::new("unit").expect("a site");
            let teleop =
                Subscription::declare(&session, keys.to_robot("r1", station_port::TELEOP), 16)
                    .await
                    .expect("teleop subscription");
            let autonomy =
                Subscription::declare(&session, keys.to_robot("r1", station_port::AUTONOMY), 16)
                    .await
                    .expect("autonomy subscription");
            let commands = Commands::declare(&session, &keys, "r1", "s1")
                .await
                .expect("publishers");
            let config = ConsoleConfig::default();
            let token = ConsoleToken::generate().expect("a token");
            let bound = "127.0.0.1:8080".parse().expect("an address");
            let watch = ConsoleToken::generate().expect("a token");
            let access = Access::new(&config, bound, token, watch);
            let (seen, seen_rx) = watch::channel(Seen {
                method: Some(method),
                ..Seen::default()
            });
            Self {
                hub: Hub::new(config, access, driver, seen_rx, commands, desk),
                teleop,
                autonomy,
                seen,
                _session: session,
            }
        }

        /// Page `id`'s message `text`, as a page with the token sends it.
        async fn send(&self, id: u64, text: Value) -> Result<Option<Value>, Refusal> {
            input(&self.hub, id, true, &mut Page::default(), &text.to_string()).await
        }

        /// The robot's state shows the e-stop `id`.
        fn stopped(&self, id: u64) {
            let state = atmas_testkit::robot_state("r1").estop(id).build();
            self.seen.send_modify(|s| s.state = Some(state));
        }

        async fn next_request(&mut self) -> AutonomyAction {
            let d = tokio::time::timeout(WAIT, self.autonomy.recv())
                .await
                .expect("a request in time")
                .expect("the subscription is open");
            d.msg.action
        }
    }

    fn code(outcome: Result<Option<Value>, Refusal>) -> &'static str {
        match outcome {
            Ok(_) => "accepted",
            Err(refusal) => refusal.code(),
        }
    }

    fn hand(x: f64) -> Value {
        json!({
            "type": "hand",
            "position": [x, 0.0, 0.3],
            "orientation": [0.0, 0.0, 0.0, 1.0],
            "clutch": true,
            "grip": false,
        })
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 1)]
    async fn a_page_without_the_token_may_say_it_is_alive_and_what_it_showed_only() {
        let rig = Rig::new(Driver::Person, Method::Va).await;
        lock(&rig.hub.recent).push_back((Eye::Left, 7, now_ns()));
        let mut page = Page::default();
        let mut watch =
            async |text: Value| input(&rig.hub, 1, false, &mut page, &text.to_string()).await;
        assert_eq!(code(watch(json!({"type": "heartbeat"})).await), "accepted");
        let shown = json!({"type": "shown", "eye": "left", "seq": 7});
        assert_eq!(code(watch(shown).await), "accepted");
        let unknown = json!({"type": "shown", "eye": "right", "seq": 7});
        assert_eq!(code(watch(unknown).await), "unknown_frame");
        for message in [
            json!({"type": "control", "take": true}),
            hand(0.3),
            json!({"type": "autonomy", "action": "estop"}),
            json!({"type": "autonomy", "action": "clear_estop"}),
            json!({"type": "confirm_clear_estop", "challenge": "00"}),
        ] {
            assert_eq!(
                code(watch(message.clone()).await),
                "watch_only",
                "{message}"
            );
        }
        assert!(
            page.shown_capture_ns.is_some(),
            "the shown frame dates the view"
        );
        assert_eq!(*lock(&rig.hub.control), None);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 1)]
    async fn what_is_not_a_console_message_is_malformed() {
        let rig = Rig::new(Driver::Person, Method::Va).await;
        for text in [
            "not json",
            r#"{"type":"fly"}"#,
            r#"{"type":"hand","position":[0,0,0]}"#,
            r#"{"type":"control","take":true,"extra":1}"#,
            r#"{"type":"control","take":"yes"}"#,
            r#"{"type":"shown","eye":"middle","seq":1}"#,
        ] {
            let outcome = input(&rig.hub, 1, true, &mut Page::default(), text).await;
            assert_eq!(code(outcome), "malformed", "{text}");
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 1)]
    async fn only_the_page_in_control_drives_and_only_within_range() {
        let mut rig = Rig::new(Driver::Person, Method::Va).await;
        assert_eq!(code(rig.send(1, hand(0.3)).await), "no_control");
        let take = json!({"type": "control", "take": true});
        assert_eq!(code(rig.send(1, take.clone()).await), "accepted");
        assert_eq!(code(rig.send(2, take.clone()).await), "other_has_control");
        assert_eq!(code(rig.send(2, hand(0.3)).await), "no_control");

        assert_eq!(code(rig.send(1, hand(0.3)).await), "accepted");
        let sent = tokio::time::timeout(WAIT, rig.teleop.recv())
            .await
            .expect("a command in time")
            .expect("open");
        assert_eq!(sent.msg.hand.position, [0.3, 0.0, 0.3]);
        assert!(sent.msg.clutch && !sent.msg.grip);

        let far = hand(HAND_RANGE_M + 0.1);
        assert_eq!(code(rig.send(1, far).await), "out_of_range");
        let mut bent = hand(0.3);
        bent["orientation"] = json!([0.0, 0.0, 0.0, 0.0]);
        assert_eq!(code(rig.send(1, bent).await), "out_of_range");
        assert!(
            rig.teleop.try_recv().is_none(),
            "a refused hand is not sent"
        );

        let release = json!({"type": "control", "take": false});
        assert_eq!(code(rig.send(2, release.clone()).await), "accepted");
        assert_eq!(
            *lock(&rig.hub.control),
            Some(1),
            "another page cannot release it"
        );
        assert_eq!(code(rig.send(1, release).await), "accepted");
        assert_eq!(
            rig.next_request().await,
            AutonomyAction::Release,
            "the robot is given up with the console"
        );
        assert_eq!(code(rig.send(2, take).await), "accepted");
        assert_eq!(*lock(&rig.hub.control), Some(2));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 1)]
    async fn the_switch_is_for_va_and_the_page_in_control_but_the_stop_is_everyones() {
        let mut rig = Rig::new(Driver::Person, Method::Ftm).await;
        let grant = json!({"type": "autonomy", "action": "grant"});
        assert_eq!(code(rig.send(1, grant.clone()).await), "no_control");
        rig.send(1, json!({"type": "control", "take": true}))
            .await
            .expect("control");
        assert_eq!(code(rig.send(1, grant.clone()).await), "not_va");

        let estop = json!({"type": "autonomy", "action": "estop"});
        assert_eq!(code(rig.send(2, estop).await), "accepted");
        assert_eq!(rig.next_request().await, AutonomyAction::EStop);

        rig.seen.send_modify(|s| s.method = Some(Method::Va));
        assert_eq!(code(rig.send(1, grant).await), "accepted");
        assert_eq!(rig.next_request().await, AutonomyAction::Grant);
        let revoke = json!({"type": "autonomy", "action": "revoke"});
        assert_eq!(code(rig.send(2, revoke.clone()).await), "no_control");
        assert_eq!(code(rig.send(1, revoke).await), "accepted");
        assert_eq!(rig.next_request().await, AutonomyAction::Revoke);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 1)]
    async fn an_estop_is_cleared_by_the_page_in_control_confirming_its_own_challenge() {
        let mut rig = Rig::new(Driver::Person, Method::Va).await;
        let ask = json!({"type": "autonomy", "action": "clear_estop"});
        assert_eq!(code(rig.send(1, ask.clone()).await), "clear_needs_control");
        rig.send(1, json!({"type": "control", "take": true}))
            .await
            .expect("control");
        assert_eq!(code(rig.send(1, ask.clone()).await), "not_stopped");
        rig.stopped(42);
        let confirm =
            |challenge: &str| json!({"type": "confirm_clear_estop", "challenge": challenge});
        let challenge = |reply: Option<Value>| -> String {
            let reply = reply.expect("a challenge");
            assert_eq!(reply["type"], "confirm_clear_estop");
            reply["challenge"].as_str().expect("a string").to_owned()
        };

        let first = challenge(rig.send(1, ask.clone()).await.expect("asked"));
        assert_eq!(code(rig.send(2, confirm(&first)).await), "no_clear_pending");
        assert_eq!(
            code(rig.send(1, confirm("wrong")).await),
            "no_clear_pending"
        );
        assert_eq!(
            code(rig.send(1, confirm(&first)).await),
            "no_clear_pending",
            "a challenge answers once, even wrongly"
        );
        assert!(rig.autonomy.try_recv().is_none(), "nothing cleared yet");

        let reply = rig.send(1, ask).await.expect("asked again");
        assert_eq!(
            reply.as_ref().map(|r| r["stop"].clone()),
            Some(json!("42")),
            "the page is shown the stop it clears"
        );
        let second = challenge(reply);
        // A new stop comes while the page confirms: the clear still names the one shown.
        rig.stopped(43);
        let done = rig.send(1, confirm(&second)).await.expect("cleared");
        assert_eq!(done.expect("a reply")["type"], "estop_cleared");
        assert_eq!(
            rig.next_request().await,
            AutonomyAction::ClearEStop { stop: 42 }
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 1)]
    async fn without_assistance_the_page_is_told_nothing_predicted() {
        use atmas_proto::msg::{GoalBelief, IntentUpdate};
        let rig = Rig::new(Driver::Person, Method::Ftw).await;
        let belief = |goal, probability| GoalBelief {
            goal,
            probability,
            cost: 0.0,
        };
        let intent = IntentUpdate {
            robot: "r1".into(),
            seq: 1,
            state_seq: 1,
            state_stamp_ns: 0,
            library_version: 1,
            beliefs: vec![belief(1, 0.1), belief(2, 0.8), belief(3, 0.1)],
            predicted: Some(2),
            confidence: 0.8,
        };
        rig.seen
            .send_modify(|s| s.intent = Some((Instant::now(), intent)));
        let ftw = status(&rig.hub, Some(1), None, true);
        for field in ["predicted", "confidence", "library_version"] {
            assert!(ftw[field].is_null(), "FTW shows {field}: {ftw}");
        }
        assert_eq!(ftw["beliefs"], json!([]));
        assert!(ftw["link"]["intent_age_ms"].is_null());
        for method in [Method::Ftm, Method::Va] {
            rig.seen.send_modify(|s| s.method = Some(method));
            let shown = status(&rig.hub, Some(1), None, true);
            assert_eq!(shown["predicted"], 2, "{method:?}");
            assert_eq!(shown["beliefs"].as_array().map(Vec::len), Some(3));
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 1)]
    async fn with_a_simulated_operator_pages_supervise_they_do_not_drive() {
        let mut rig = Rig::new(Driver::Simulated, Method::Va).await;
        let take = json!({"type": "control", "take": true});
        assert_eq!(code(rig.send(1, take).await), "simulated");
        assert_eq!(code(rig.send(1, hand(0.3)).await), "no_control");
        let estop = json!({"type": "autonomy", "action": "estop"});
        assert_eq!(code(rig.send(1, estop).await), "accepted");
        assert_eq!(rig.next_request().await, AutonomyAction::EStop);
        rig.stopped(7);
        let ask = json!({"type": "autonomy", "action": "clear_estop"});
        let reply = rig
            .send(1, ask)
            .await
            .expect("any page with the token may clear");
        let nonce = reply.expect("a challenge")["challenge"]
            .as_str()
            .expect("a string")
            .to_owned();
        let confirm = json!({"type": "confirm_clear_estop", "challenge": nonce});
        assert_eq!(code(rig.send(1, confirm).await), "accepted");
        assert_eq!(
            rig.next_request().await,
            AutonomyAction::ClearEStop { stop: 7 }
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 1)]
    async fn in_a_study_session_the_page_in_control_starts_trials_answers_and_drives_only_in_one() {
        use crate::study::person::{Phase, desk};
        let (desk, tx) = desk("P07", &crate::SessionConfig::default());
        let mut rig = Rig::with_desk(Driver::Person, Method::Va, Some(desk)).await;
        let start = json!({"type": "study_start", "trial": 1});
        let answers =
            |q1: u8| json!({"type": "study_answers", "trial": 1, "q1": q1, "q2": 4, "q3": 7});
        assert_eq!(code(rig.send(1, start.clone()).await), "no_control");
        rig.send(1, json!({"type": "control", "take": true}))
            .await
            .expect("control");
        assert_eq!(code(rig.send(1, start.clone()).await), "study_not_now");
        tx.phase(Phase::Waiting { trial: 1 });
        assert_eq!(code(rig.send(1, hand(0.3)).await), "between_trials");
        let grant = json!({"type": "autonomy", "action": "grant"});
        assert_eq!(code(rig.send(1, grant.clone()).await), "between_trials");
        assert_eq!(code(rig.send(2, start.clone()).await), "no_control");
        assert_eq!(code(rig.send(1, start).await), "accepted");
        tx.phase(Phase::Running {
            trial: 1,
            since: Instant::now(),
        });
        assert_eq!(code(rig.send(1, hand(0.3)).await), "accepted");
        assert!(tokio::time::timeout(WAIT, rig.teleop.recv()).await.is_ok());
        assert_eq!(code(rig.send(1, grant).await), "accepted");
        assert_eq!(rig.next_request().await, AutonomyAction::Grant);
        assert_eq!(code(rig.send(1, answers(5)).await), "study_not_now");
        tx.phase(Phase::Questions { trial: 1 });
        assert_eq!(code(rig.send(1, answers(8)).await), "out_of_range");
        assert_eq!(code(rig.send(1, answers(0)).await), "out_of_range");
        assert_eq!(code(rig.send(1, answers(5)).await), "accepted");
        let estop = json!({"type": "autonomy", "action": "estop"});
        assert_eq!(code(rig.send(2, estop).await), "accepted", "a stop always");
        assert_eq!(rig.next_request().await, AutonomyAction::EStop);
        let shown = status(&rig.hub, Some(1), None, true);
        assert_eq!(shown["study"]["phase"], "questions");
        assert_eq!(shown["study"]["participant"], "P07");

        let plain = Rig::new(Driver::Person, Method::Va).await;
        plain
            .send(1, json!({"type": "control", "take": true}))
            .await
            .expect("control");
        let start = json!({"type": "study_start", "trial": 1});
        assert_eq!(code(plain.send(1, start).await), "no_study");
        assert_eq!(code(plain.send(1, hand(0.3)).await), "accepted");
        assert!(status(&plain.hub, Some(1), None, true)["study"].is_null());
    }
}
