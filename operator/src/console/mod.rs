//! The operator console: a web page the operator node serves over HTTP, with one WebSocket per
//! open page.
//!
//! Down the socket go the composited camera frames (binary: eye, pair number, then the JPEG)
//! and a status message ten times a second; up it come the page's input (hand poses with a
//! clutch, autonomy requests, taking and releasing control), a heartbeat ten times a second,
//! and a note of each frame it displayed, which closes the glass-to-glass latency loop on the
//! node's own clock. Every input is checked before anything moves: a malformed or
//! out-of-range message is answered with an error and dropped.
//!
//! Who may connect and drive is [`access`]'s: the console answers only its own host names,
//! opens sockets only for its own origin (or configured ones), serves nothing to a client
//! without a token (a session cookie, or a bearer token), lets only a page with the station's
//! token drive, switch or stop, and one with the watch token watch; [`session`] bounds what
//! each page may send.
//!
//! A person is only there while their page is: the station sends the edge heartbeats while a
//! page holds control and has sent its own heartbeat within [`PAGE_HEARTBEAT_WITHIN`], so a
//! closed, crashed or frozen tab stops them and the edge holds a pick it was supervising.

pub(crate) mod access;
mod session;
mod tls;

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use atmas_proto::msg::{
    Autonomy, AutonomyAction, CameraFrame, CommandKind, CommandRefusal, ControlMode, Eye,
    HoldReason, LatchState, Method, RefusalReason, RobotState,
};
use atmas_proto::time::now_ns;
use axum::Router;
use axum::body::Bytes;
use axum::extract::ws::WebSocketUpgrade;
use axum::extract::{RawQuery, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::middleware::Next;
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use serde_json::json;
use tokio::sync::{broadcast, mpsc};

use crate::Error;
use crate::command::Commands;
use crate::config::ConsoleConfig;
use crate::markers::{self, MarkerStyle, PathShown};
use crate::seen::{Seen, SeenRx};
use crate::study::person::Desk;
use access::{Access, Role, SESSION_COOKIE, token_param};
use session::{Challenge, Page, Slot, page_session};

const PAGE: &str = include_str!("../../console/index.html");

/// Frames kept for matching a page's "displayed" note to the frame's capture time.
const RECENT_FRAMES: usize = 128;
/// Latency samples the percentiles are taken over.
const LATENCY_WINDOW: usize = 600;
/// Farthest from the tracking origin a console hand may be, m: the page integrates key and
/// stick motion, and a hand kilometres away is a bug in it, not an intent.
const HAND_RANGE_M: f64 = 5.0;
/// A page that holds control counts as its operator being there while its last heartbeat is
/// younger than this: three of its 100 ms beats, so one late timer does not drop a pick, and
/// with the edge's 200 ms deadline a closed tab holds the arm within half a second.
pub(crate) const PAGE_HEARTBEAT_WITHIN: Duration = Duration::from_millis(300);

/// Who may drive the robot from the console.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Driver {
    /// A person at one of the pages, once they take control.
    Person,
    /// A simulated participant or a script: pages watch, and may only stop the robot.
    Simulated,
}

/// Counts the console keeps for health reports.
#[derive(Debug, Default)]
struct Counts {
    pages: AtomicU64,
    frames_composited: AtomicU64,
    frames_skipped: AtomicU64,
    frames_undecodable: AtomicU64,
    inputs_rejected: AtomicU64,
    hands_sent: AtomicU64,
    page_heartbeats: AtomicU64,
    /// Requests refused for a `Host` that is not one of the console's names.
    bad_host: AtomicU64,
    /// Socket upgrades refused for a foreign `Origin`.
    foreign_origin: AtomicU64,
    /// Socket upgrades refused because `max_pages` were open.
    over_cap: AtomicU64,
    /// Addresses opened with a token that is not one of the console's.
    token_invalid: AtomicU64,
    /// Requests for the page, its status or a socket without a session or token, refused.
    unauthenticated: AtomicU64,
    /// Sockets closed for a message over `max_message_bytes`.
    oversized: AtomicU64,
    /// Sockets closed for breaking the WebSocket protocol.
    broken: AtomicU64,
    /// Sockets closed, and control released, for going quiet.
    idle_closed: AtomicU64,
    /// Messages dropped over a page's rate.
    rate_limited: AtomicU64,
    /// Replies not sent to a page that does not read them.
    replies_dropped: AtomicU64,
    /// E-stop clears asked for, and confirmed and sent.
    clear_asked: AtomicU64,
    clear_done: AtomicU64,
}

/// The displayed-frame latencies, capture to display, and per-eye display rate.
#[derive(Debug, Default)]
struct Latency {
    samples_ms: VecDeque<f64>,
    shown: [VecDeque<Instant>; 2],
}

impl Latency {
    fn record(&mut self, eye: Eye, ms: f64) {
        if self.samples_ms.len() == LATENCY_WINDOW {
            self.samples_ms.pop_front();
        }
        self.samples_ms.push_back(ms);
        let shown = &mut self.shown[eye.index()];
        let now = Instant::now();
        shown.push_back(now);
        while shown
            .front()
            .is_some_and(|t| now.duration_since(*t) > Duration::from_secs(1))
        {
            shown.pop_front();
        }
    }

    /// p50, p95, p99 in ms, if any frame was displayed.
    fn percentiles(&self) -> Option<[f64; 3]> {
        let mut v: Vec<f64> = self.samples_ms.iter().copied().collect();
        atmas_proto::stats::percentiles(&mut v, [0.5, 0.95, 0.99])
    }

    /// Frames displayed in the last second, per eye.
    fn fps(&self) -> [usize; 2] {
        let now = Instant::now();
        self.shown.each_ref().map(|s| {
            s.iter()
                .filter(|t| now.duration_since(**t) <= Duration::from_secs(1))
                .count()
        })
    }
}

/// What the server's handlers share.
#[derive(Debug)]
struct Hub {
    config: ConsoleConfig,
    driver: Driver,
    seen: SeenRx,
    commands: Commands,
    frames: broadcast::Sender<Bytes>,
    /// The page that drives, if one does.
    control: Mutex<Option<u64>>,
    /// When each open page last sent its heartbeat.
    beats: Mutex<HashMap<u64, Instant>>,
    next_page: AtomicU64,
    /// (eye, pair, capture time) of the frames recently sent.
    recent: Mutex<VecDeque<(Eye, u64, u64)>>,
    latency: Mutex<Latency>,
    counts: Counts,
    /// Refused messages by reason.
    refusals: Mutex<BTreeMap<&'static str, u64>>,
    access: Access,
    /// Sockets open.
    open: AtomicUsize,
    /// The e-stop clear waiting for its page's confirmation.
    clear: Mutex<Option<Challenge>>,
    /// The study session run from this console, if one is.
    desk: Option<Desk>,
}

/// Locks `m`, recovering the data if a handler panicked while holding it: every value kept
/// behind these locks stays consistent between statements.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Hub {
    fn new(
        config: ConsoleConfig,
        access: Access,
        driver: Driver,
        seen: SeenRx,
        commands: Commands,
        desk: Option<Desk>,
    ) -> Self {
        let (frames, _) = broadcast::channel(8);
        Self {
            access,
            config,
            driver,
            seen,
            commands,
            frames,
            control: Mutex::new(None),
            beats: Mutex::new(HashMap::new()),
            next_page: AtomicU64::new(1),
            recent: Mutex::new(VecDeque::with_capacity(RECENT_FRAMES)),
            latency: Mutex::new(Latency::default()),
            counts: Counts::default(),
            refusals: Mutex::new(BTreeMap::new()),
            open: AtomicUsize::new(0),
            clear: Mutex::new(None),
            desk,
        }
    }

    /// Whether a person is at the console: a page holds control and its heartbeat is fresh.
    fn person_present(&self) -> bool {
        let Some(holder) = *lock(&self.control) else {
            return false;
        };
        lock(&self.beats)
            .get(&holder)
            .is_some_and(|at| at.elapsed() < PAGE_HEARTBEAT_WITHIN)
    }

    /// Whether the page in control may move the arm: always, but in a study session only
    /// while a trial runs.
    fn trial_runs(&self) -> bool {
        self.desk.as_ref().is_none_or(Desk::trial_running)
    }

    /// Counts a refused message.
    fn refused(&self, code: &'static str) {
        self.counts.inputs_rejected.fetch_add(1, Ordering::Relaxed);
        *lock(&self.refusals).entry(code).or_default() += 1;
    }

    /// Forgets page `id`: its heartbeat, its pending e-stop clear and control if it had it.
    /// Whether it had control.
    fn release(&self, id: u64) -> bool {
        lock(&self.beats).remove(&id);
        lock(&self.clear).take_if(|c| c.page == id);
        let mut control = lock(&self.control);
        let had = *control == Some(id);
        if had {
            *control = None;
        }
        had
    }
}

/// The running console.
#[derive(Debug)]
pub(crate) struct Console {
    addr: SocketAddr,
    url: String,
    watch_url: String,
    hub: Arc<Hub>,
    compose: mpsc::Sender<CameraFrame>,
    server: tokio::task::JoinHandle<()>,
    compositor: tokio::task::JoinHandle<()>,
    /// A person's heartbeats, when a person drives from here.
    heartbeats: Option<tokio::task::JoinHandle<()>>,
}

impl Console {
    /// Binds the console's address and starts serving it.
    pub(crate) async fn start(
        config: ConsoleConfig,
        driver: Driver,
        seen: SeenRx,
        commands: Commands,
        style: MarkerStyle,
        desk: Option<Desk>,
    ) -> Result<Self, Error> {
        let token = config.resolve_token()?;
        let watch = config.resolve_watch_token()?;
        let tls = match (&config.tls_cert, &config.tls_key) {
            (Some(cert), Some(key)) => Some(tls::server_config(cert, key)?),
            _ => None,
        };
        let listener = tokio::net::TcpListener::bind(&config.listen)
            .await
            .map_err(|source| Error::Listen {
                address: config.listen.clone(),
                source,
            })?;
        let addr = listener.local_addr().map_err(|source| Error::Listen {
            address: config.listen.clone(),
            source,
        })?;
        let url = config.url(addr, &token);
        let watch_url = config.url(addr, &watch);
        let access = Access::new(&config, addr, token, watch);
        let hub = Arc::new(Hub::new(config, access, driver, seen, commands, desk));
        let app = Router::new()
            .route("/", get(page))
            .route("/ws", get(socket))
            .route("/status", get(status_json))
            .layer(axum::middleware::from_fn_with_state(
                Arc::clone(&hub),
                check_host,
            ))
            .with_state(Arc::clone(&hub));
        let server = match tls {
            None => tokio::spawn(async move {
                if let Err(e) = axum::serve(listener, app).await {
                    tracing::error!("the console server stopped: {e}");
                }
            }),
            Some(config) => {
                let listener = tls::TlsListener::new(listener, config)?;
                tokio::spawn(async move {
                    if let Err(e) = axum::serve(listener, app).await {
                        tracing::error!("the console server stopped: {e}");
                    }
                })
            }
        };
        // Two frames in flight at most (one per eye); more would only queue staleness.
        let (compose, rx) = mpsc::channel(2);
        let compositor = tokio::spawn(composite(Arc::clone(&hub), rx, style));
        // A simulated operator's heartbeats come with its input, not from here.
        let heartbeats = (driver == Driver::Person).then(|| {
            let hub = Arc::clone(&hub);
            tokio::spawn(async move { hub.commands.beat(|| hub.person_present()).await })
        });
        Ok(Self {
            addr,
            url,
            watch_url,
            hub,
            compose,
            server,
            compositor,
            heartbeats,
        })
    }

    /// Where the console is served.
    pub(crate) fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The address to watch it at, with the watch token.
    pub(crate) fn watch_url(&self) -> &str {
        &self.watch_url
    }

    /// The address to open it at, with the station's token.
    pub(crate) fn url(&self) -> &str {
        &self.url
    }

    /// Offers a camera frame for compositing; dropped and counted while the compositor is
    /// busy, so the view shows the newest frame rather than a queue of old ones.
    pub(crate) fn frame(&self, frame: CameraFrame) {
        if self.compose.try_send(frame).is_err() {
            self.hub
                .counts
                .frames_skipped
                .fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Counters for the node's health report.
    pub(crate) fn counters(&self) -> Vec<atmas_proto::msg::Counter> {
        use atmas_proto::health::counter;
        let c = &self.hub.counts;
        let mut out = vec![
            counter("console.pages", c.pages.load(Ordering::Relaxed)),
            counter(
                "console.frames_composited",
                c.frames_composited.load(Ordering::Relaxed),
            ),
            counter(
                "console.frames_skipped",
                c.frames_skipped.load(Ordering::Relaxed),
            ),
            counter(
                "console.frames_undecodable",
                c.frames_undecodable.load(Ordering::Relaxed),
            ),
            counter(
                "console.inputs_rejected",
                c.inputs_rejected.load(Ordering::Relaxed),
            ),
            counter("console.hands_sent", c.hands_sent.load(Ordering::Relaxed)),
            counter(
                "console.page_heartbeats",
                c.page_heartbeats.load(Ordering::Relaxed),
            ),
        ];
        for (name, n) in [
            ("console.http.bad_host", &c.bad_host),
            ("console.ws.foreign_origin", &c.foreign_origin),
            ("console.ws.over_cap", &c.over_cap),
            ("console.ws.token_invalid", &c.token_invalid),
            ("console.http.unauthenticated", &c.unauthenticated),
            ("console.ws.oversized", &c.oversized),
            ("console.ws.broken", &c.broken),
            ("console.ws.idle_closed", &c.idle_closed),
            ("console.input.rate_limited", &c.rate_limited),
            ("console.replies_dropped", &c.replies_dropped),
            ("console.estop_clear.asked", &c.clear_asked),
            ("console.estop_clear.sent", &c.clear_done),
        ] {
            out.push(counter(name, n.load(Ordering::Relaxed)));
        }
        out.push(counter(
            "console.ws.open",
            self.hub.open.load(Ordering::Relaxed) as u64,
        ));
        for (code, n) in lock(&self.hub.refusals).iter() {
            out.push(counter(format!("console.refused.{code}"), *n));
        }
        let latency = lock(&self.hub.latency);
        if let Some([p50, p95, p99]) = latency.percentiles() {
            // Whole microseconds: counters are integers.
            for (name, ms) in [("p50", p50), ("p95", p95), ("p99", p99)] {
                out.push(counter(
                    format!("console.latency_us.{name}"),
                    (ms * 1e3) as u64,
                ));
            }
        }
        let [left, right] = latency.fps();
        out.push(counter("console.fps.left", left as u64));
        out.push(counter("console.fps.right", right as u64));
        out
    }

    /// Stops serving.
    pub(crate) fn stop(self) {
        self.server.abort();
        self.compositor.abort();
        if let Some(task) = self.heartbeats {
            task.abort();
        }
    }
}

/// Composites each offered frame and hands it to every page.
async fn composite(hub: Arc<Hub>, mut rx: mpsc::Receiver<CameraFrame>, style: MarkerStyle) {
    let style = Arc::new(style);
    while let Some(frame) = rx.recv().await {
        let seen = hub.seen.borrow().clone();
        let quality = hub.config.jpeg_quality;
        let style = Arc::clone(&style);
        let done = tokio::task::spawn_blocking(move || -> Result<CameraFrame, Error> {
            match seen.overlay(now_ns()) {
                Some((overlay, _)) => markers::compose_path(&frame, &overlay, &style, quality),
                // FTW shows the camera as it is, and so does a view with no scene to draw in;
                // the frame is still decoded, so that a broken one is skipped here rather
                // than shown as a broken image.
                None => markers::Image::decode(&frame).map(|_| frame),
            }
        })
        .await;
        let frame = match done {
            Ok(Ok(frame)) => frame,
            Ok(Err(e)) => {
                tracing::debug!("frame not composited: {e}");
                hub.counts
                    .frames_undecodable
                    .fetch_add(1, Ordering::Relaxed);
                continue;
            }
            Err(_) => {
                tracing::error!("the compositor panicked; the console shows no more frames");
                return;
            }
        };
        hub.counts.frames_composited.fetch_add(1, Ordering::Relaxed);
        {
            let mut recent = lock(&hub.recent);
            if recent.len() == RECENT_FRAMES {
                recent.pop_front();
            }
            recent.push_back((frame.eye, frame.seq, frame.stamp_ns));
        }
        let mut bytes = Vec::with_capacity(frame.data.len() + 9);
        bytes.push(frame.eye.index() as u8);
        bytes.extend_from_slice(&frame.seq.to_le_bytes());
        bytes.extend_from_slice(&frame.data);
        // No page open is not an error.
        let _ = hub.frames.send(Bytes::from(bytes));
    }
}

/// The page, for a client with a session; opened with a token (the printed address), a new
/// session's cookie and a redirect to the address without it.
async fn page(
    State(hub): State<Arc<Hub>>,
    headers: HeaderMap,
    RawQuery(query): RawQuery,
) -> Response {
    let Some(given) = token_param(query.as_deref()) else {
        return match hub.access.role(&headers) {
            Some(_) => ([(header::CACHE_CONTROL, "no-store")], Html(PAGE)).into_response(),
            None => unauthenticated(&hub),
        };
    };
    let Some(role) = hub.access.token_role(given) else {
        hub.counts.token_invalid.fetch_add(1, Ordering::Relaxed);
        return (
            StatusCode::UNAUTHORIZED,
            "that is not this console's token: open the address the operator node printed\n",
        )
            .into_response();
    };
    let id = match hub.access.open_session(role) {
        Ok(id) => id,
        Err(e) => {
            tracing::warn!("console session: {e}");
            return (
                StatusCode::INTERNAL_SERVER_ERROR,
                "no session could be made\n",
            )
                .into_response();
        }
    };
    let secure = if hub.config.tls() { "; Secure" } else { "" };
    let cookie = format!(
        "{SESSION_COOKIE}={}; HttpOnly; SameSite=Strict; Path=/{secure}",
        id.as_str()
    );
    (
        StatusCode::SEE_OTHER,
        [
            (header::LOCATION, "/".to_owned()),
            (header::SET_COOKIE, cookie),
            (header::CACHE_CONTROL, "no-store".to_owned()),
            (header::REFERRER_POLICY, "no-referrer".to_owned()),
        ],
    )
        .into_response()
}

/// The answer to a client that presented no session and no token.
fn unauthenticated(hub: &Hub) -> Response {
    hub.counts.unauthenticated.fetch_add(1, Ordering::Relaxed);
    (
        StatusCode::UNAUTHORIZED,
        "open the console at the address the operator node printed, with its token\n",
    )
        .into_response()
}

async fn status_json(State(hub): State<Arc<Hub>>, headers: HeaderMap) -> Response {
    if hub.access.role(&headers).is_none() {
        return unauthenticated(&hub);
    }
    axum::Json(status(&hub, None, None, false)).into_response()
}

/// Refuses, before any handler, a request whose `Host` is not one of the console's names:
/// a page of a name that an attacker rebinds to this address sends that name.
async fn check_host(State(hub): State<Arc<Hub>>, request: Request, next: Next) -> Response {
    let host = request
        .headers()
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .or_else(|| request.uri().authority().map(|a| a.as_str()));
    if !host.is_some_and(|h| hub.access.host_allowed(h)) {
        hub.counts.bad_host.fetch_add(1, Ordering::Relaxed);
        return (
            StatusCode::FORBIDDEN,
            "the console answers only to its own host names (see allowed_hosts)\n",
        )
            .into_response();
    }
    next.run(request).await
}

/// Opens a page's socket: refused (403) for a foreign origin, (401) without a session or
/// token and (503) when `max_pages` are open, before the upgrade; a page with the watch
/// token gets a socket that watches.
async fn socket(State(hub): State<Arc<Hub>>, headers: HeaderMap, ws: WebSocketUpgrade) -> Response {
    // Browsers always send an Origin with a WebSocket; a client without one is no page
    // another site could have opened, and still needs the token to drive.
    if let Some(origin) = headers.get(header::ORIGIN) {
        let host = headers
            .get(header::HOST)
            .and_then(|h| h.to_str().ok())
            .unwrap_or_default();
        let allowed = origin
            .to_str()
            .is_ok_and(|o| hub.access.origin_allowed(o, host));
        if !allowed {
            hub.counts.foreign_origin.fetch_add(1, Ordering::Relaxed);
            return (
                StatusCode::FORBIDDEN,
                "pages of this origin may not open the console's socket (see allowed_origins)\n",
            )
                .into_response();
        }
    }
    // Before a slot is taken: a client without a token holds none, and gets no frame.
    let Some(role) = hub.access.role(&headers) else {
        return unauthenticated(&hub);
    };
    let Some(slot) = Slot::take(&hub) else {
        hub.counts.over_cap.fetch_add(1, Ordering::Relaxed);
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            "the console has as many pages open as it takes (max_pages)\n",
        )
            .into_response();
    };
    let authenticated = role == Role::Drive;
    let max = hub.config.max_message_bytes;
    ws.max_message_size(max)
        .max_frame_size(max)
        .on_upgrade(move |socket| page_session(socket, hub, slot, authenticated))
}

/// The status a page shows, for page `id` when given.
fn status(
    hub: &Hub,
    id: Option<u64>,
    page: Option<&Page>,
    authenticated: bool,
) -> serde_json::Value {
    let seen = hub.seen.borrow();
    let now = Instant::now();
    let age_ms = |at: Instant| now.duration_since(at).as_secs_f64() * 1e3;
    let state_age = seen
        .state
        .as_ref()
        .map(|s| now_ns().saturating_sub(s.stamp_ns) as f64 * 1e-6);
    let names = |goal: u32| {
        seen.scene
            .as_ref()
            .and_then(|s| s.goals.iter().find(|g| g.id == goal))
            .map_or_else(|| format!("goal {goal}"), |g| g.name.clone())
    };
    // FTW is the condition without assistance: the page is told nothing the cloud predicts.
    let assisted = seen.method.is_some_and(Method::shows_markers);
    let intent = seen.intent.as_ref().filter(|_| assisted);
    let beliefs: Vec<serde_json::Value> = intent
        .map(|(_, i)| {
            i.beliefs
                .iter()
                .map(|b| json!({ "goal": b.goal, "name": names(b.goal), "p": b.probability }))
                .collect()
        })
        .unwrap_or_default();
    let control = match (hub.driver, *lock(&hub.control), id) {
        (Driver::Simulated, _, _) => "simulated",
        (Driver::Person, None, _) => "free",
        (Driver::Person, Some(holder), Some(me)) if holder == me => "you",
        (Driver::Person, Some(_), _) => "other",
    };
    let latency = lock(&hub.latency);
    let view_age = page.and_then(Page::view_age_ms);
    let path = seen.overlay(now_ns()).and_then(|(_, shown)| shown);
    json!({
        "type": "status",
        "robot": hub.commands.robot(),
        "method": seen.method.map(Method::as_str),
        "control": control,
        "access": if authenticated { "drive" } else { "watch" },
        "state": seen.state.as_ref().map(robot_json),
        "predicted": intent.and_then(|(_, i)| i.predicted),
        "confidence": intent.map(|(_, i)| i.confidence),
        "beliefs": beliefs,
        "library_version": intent.map(|(_, i)| i.library_version),
        "path": path.map(PathShown::as_str),
        "link": {
            "state_age_ms": state_age,
            "intent_age_ms": intent.map(|(at, _)| age_ms(*at)),
            "plan_age_ms": seen.plan.as_ref().filter(|_| assisted).map(|(at, _)| age_ms(*at)),
            "path_age_ms": seen.path.as_ref().map(|(at, _)| age_ms(*at)),
        },
        "latency_ms": latency.percentiles().map(|[p50, p95, p99]| json!({ "p50": p50, "p95": p95, "p99": p99 })),
        "fps": latency.fps(),
        "view_age_ms": view_age,
        "stale_view_ms": hub.config.stale_view_ms,
        "stale": view_age.is_some_and(|a| a > u64::from(hub.config.stale_view_ms)),
        "study": hub.desk.as_ref().map(Desk::json),
        "ros2": ros2_problems(&seen),
    })
}

/// What is wrong on the ROS 2 side, the robot's first, for the page to show.
fn ros2_problems(seen: &Seen) -> Vec<String> {
    let robot = seen.ros2_robot.iter().map(|p| format!("robot {p}"));
    let station = seen.ros2_station.iter().map(|p| format!("station {p}"));
    robot.chain(station).collect()
}

/// The mode's name in the status, and what the page shows for it.
fn mode_texts(mode: ControlMode) -> (&'static str, &'static str) {
    match mode {
        ControlMode::Idle => ("idle", "idle"),
        ControlMode::Replay => ("replay", "replaying a recording"),
        ControlMode::Teleop => ("teleop", "following the hand"),
        ControlMode::Autonomous => ("autonomous", "picking on its own"),
        ControlMode::Hold(why) => ("hold", hold_text(why)),
        ControlMode::EStop => ("e-stop", "emergency-stopped"),
    }
}

/// Why the arm holds, for the operator.
fn hold_text(why: HoldReason) -> &'static str {
    match why {
        HoldReason::Deadman => "held: no operator input (deadman)",
        HoldReason::SupervisorLost => "held: supervising operator lost",
        HoldReason::IkFailed => "held: no safe step towards the target",
        HoldReason::Overrun => "held: control tick overran",
        HoldReason::DriverFault => "held: driver fault",
        HoldReason::Watchdog => "held: control loop watchdog",
        HoldReason::PublishFailed => "held: the robot's state could not be sent",
    }
}

/// The hold reason's name in the status.
fn hold_name(why: HoldReason) -> &'static str {
    match why {
        HoldReason::Deadman => "deadman",
        HoldReason::SupervisorLost => "supervisor_lost",
        HoldReason::IkFailed => "ik_failed",
        HoldReason::Overrun => "overrun",
        HoldReason::DriverFault => "driver_fault",
        HoldReason::Watchdog => "watchdog",
        HoldReason::PublishFailed => "publish_failed",
    }
}

/// What was refused, for the operator.
fn command_text(command: CommandKind) -> &'static str {
    match command {
        CommandKind::Teleop => "teleop",
        CommandKind::Autonomy(AutonomyAction::Grant) => "hand-over to the robot",
        CommandKind::Autonomy(AutonomyAction::Revoke) => "take-back",
        CommandKind::Autonomy(AutonomyAction::EStop) => "e-stop",
        CommandKind::Autonomy(AutonomyAction::ClearEStop { .. }) => "e-stop clear",
        CommandKind::Autonomy(AutonomyAction::Release) => "release of control",
        CommandKind::Heartbeat => "heartbeat",
    }
}

/// Why it was refused, for the operator.
fn refusal_text(reason: RefusalReason) -> &'static str {
    match reason {
        RefusalReason::WrongRobot => "it names another robot",
        RefusalReason::StaleSeq => "it is out of order (a later command was already taken)",
        RefusalReason::SeqJump => "its sequence number jumps too far ahead",
        RefusalReason::TooOld => "it arrived too late",
        RefusalReason::FromFuture => "it is stamped ahead of the robot's clock",
        RefusalReason::OutsideWorkspace => "the hand is far outside the workspace",
        RefusalReason::EStopped => "robot is emergency-stopped",
        RefusalReason::BeforeHold => "it was sent before the robot stopped for lost input",
        RefusalReason::StaleClear => "it names an earlier stop, not the one holding the robot",
        RefusalReason::NotInControl => "another station is in control",
        RefusalReason::AwaitPress => "release the clutch and press it again first",
        RefusalReason::NotLatched => "the stop is not in the latch file yet",
        // A reason added to the protocol later still shows, by its name.
        _ => reason.as_str(),
    }
}

/// A refusal as the page shows it: "teleop from station-1 refused: robot is emergency-stopped".
fn refusal_json(r: &CommandRefusal) -> serde_json::Value {
    let command = command_text(r.command);
    json!({
        "command": command,
        "station": r.station,
        "seq": r.seq,
        "reason": r.reason.as_str(),
        "text": format!("{command} from {} refused: {}", r.station, refusal_text(r.reason)),
    })
}

fn robot_json(s: &RobotState) -> serde_json::Value {
    let (mode, mode_text) = mode_texts(s.mode);
    let hold = match s.mode {
        ControlMode::Hold(why) => Some(hold_name(why)),
        _ => None,
    };
    let autonomy = match &s.autonomy {
        Autonomy::Off => json!({ "state": "off" }),
        Autonomy::Executing { goal, phase } => {
            json!({ "state": "executing", "goal": goal, "phase": format!("{phase:?}").to_lowercase() })
        }
        Autonomy::Refused { reason } => json!({ "state": "refused", "reason": reason }),
    };
    json!({
        "seq": s.seq,
        "mode": mode,
        "mode_text": mode_text,
        "hold": hold,
        "autonomy": autonomy,
        "refusals": {
            "count": s.refusals.count,
            "last": s.refusals.last.as_ref().map(refusal_json),
        },
        "ee": s.ee.position,
        "holding": s.gripper.holding,
        "gripper": s.gripper.opening,
        "collisions": s.world.as_ref().map(|w| w.collisions),
        "in_bin": s.world.as_ref().map(|w| w.in_bin.clone()),
        // The id as text: it is Unix ns, past what a JavaScript number holds exactly.
        "estop": s.estop.map(|e| json!({
            "id": e.id.to_string(),
            "latch": match e.latch {
                LatchState::Memory => "memory",
                LatchState::Written => "written",
                LatchState::NotWritten => "not_written",
            },
        })),
        "in_control": s.control,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refusal_reads_as_what_from_whom_and_why() {
        let refusal = CommandRefusal {
            command: CommandKind::Teleop,
            station: "station-1".into(),
            seq: 12,
            reason: RefusalReason::EStopped,
        };
        let shown = refusal_json(&refusal);
        assert_eq!(
            shown["text"],
            "teleop from station-1 refused: robot is emergency-stopped"
        );
        assert_eq!(shown["reason"], "estopped");
        assert_eq!(shown["seq"], 12);
        let grant = CommandRefusal {
            command: CommandKind::Autonomy(AutonomyAction::Grant),
            reason: RefusalReason::TooOld,
            ..refusal
        };
        assert_eq!(
            refusal_json(&grant)["text"],
            "hand-over to the robot from station-1 refused: it arrived too late"
        );
    }

    #[test]
    fn every_hold_has_its_own_name_and_text() {
        let all = [
            HoldReason::Deadman,
            HoldReason::SupervisorLost,
            HoldReason::IkFailed,
            HoldReason::Overrun,
            HoldReason::DriverFault,
            HoldReason::Watchdog,
            HoldReason::PublishFailed,
        ];
        let names: std::collections::BTreeSet<_> = all.iter().map(|&w| hold_name(w)).collect();
        let texts: std::collections::BTreeSet<_> = all.iter().map(|&w| hold_text(w)).collect();
        assert_eq!((names.len(), texts.len()), (all.len(), all.len()));
        assert!(texts.iter().all(|t| t.starts_with("held: ")));
        assert_eq!(
            mode_texts(ControlMode::Hold(HoldReason::SupervisorLost)),
            ("hold", "held: supervising operator lost")
        );
        assert_eq!(hold_text(HoldReason::Overrun), "held: control tick overran");
    }
}
