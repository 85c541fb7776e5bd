//! The operator console in a real headless Chromium (Debian's, through chromedriver): the page
//! loads and shows frames, a held key, a mouse drag and a gamepad stick move the robot, the
//! switch reaches the edge, the e-stop stops it, bad input is answered with an error, a
//! second console waits its turn, and the station's heartbeats live only as long as the page
//! that holds control.

mod client;
mod hostile;

use std::time::Duration;

use atmas_operator::{ConsoleToken, InputConfig, OperatorConfig};
use atmas_proto::bus::Subscription;
use atmas_proto::keys::{Keys, port, station_port};
use atmas_proto::msg::{
    Autonomy, ControlMode, Heartbeat, HoldReason, Method, NodeKind, RobotState,
};
use atmas_proto::time::now_ns;

use crate::harness::*;
use crate::webdriver::Browser;

/// Waits for a state of the robot that satisfies `ok`; a timeout names the last state seen.
pub(crate) async fn until_state(
    states: &mut Subscription<RobotState>,
    what: &str,
    ok: impl Fn(&RobotState) -> bool,
) -> RobotState {
    let mut last = None;
    let found = tokio::time::timeout(PATIENCE, async {
        loop {
            let s = states.recv().await.expect("state stream").msg;
            if ok(&s) {
                return s;
            }
            last = Some(s);
        }
    })
    .await;
    found.unwrap_or_else(|_| {
        let last = last.as_ref().map(|s| (s.mode, s.ee.position, &s.autonomy));
        panic!("timed out waiting for {what}; last state (mode, tool, autonomy): {last:?}")
    })
}

/// The state once the arm has come to rest (two states 50 ms apart within 1 mm).
pub(crate) async fn settled(states: &mut Subscription<RobotState>) -> RobotState {
    settled_noting_holds(states).await.0
}

/// As [`settled`], and whether any state on the way held the arm for lost operator input
/// (the deadman), which forgets the clutch's anchor and with it any motion not yet made.
pub(crate) async fn settled_noting_holds(
    states: &mut Subscription<RobotState>,
) -> (RobotState, bool) {
    let deadman = |s: &RobotState| s.mode == ControlMode::Hold(HoldReason::Deadman);
    let mut before = until_state(states, "a state", |_| true).await;
    let mut held = deadman(&before);
    loop {
        tokio::time::sleep(Duration::from_millis(50)).await;
        while let Some(s) = states.try_recv() {
            held |= deadman(&s.msg);
        }
        let now = until_state(states, "a state", |_| true).await;
        held |= deadman(&now);
        let moved = (0..3)
            .map(|i| (now.ee.position[i] - before.ee.position[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        if moved < 1e-3 {
            return (now, held);
        }
        before = now;
    }
}

/// Makes `gesture` until the arm comes to rest at a tool position that satisfies `moved`. A
/// page starved of time on a loaded machine may take a whole key press or drag in one go and
/// send none of it: what is tested is where a gesture moves the arm, not that every one
/// arrives.
pub(crate) async fn repeated_until<F, Fut>(
    states: &mut Subscription<RobotState>,
    what: &str,
    mut gesture: F,
    moved: impl Fn([f64; 3]) -> bool,
) where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = ()>,
{
    let mut at = None;
    for _ in 0..5 {
        gesture().await;
        let now = settled(states).await.ee.position;
        if moved(now) {
            return;
        }
        at = Some(now);
    }
    panic!("{what}: five tries left the tool at {at:?}");
}

/// One site's cloud, edge (camera on) and operator (console input, VA) in this process, and
/// an observer of the robot's state and the nodes' health.
pub(crate) struct Rig {
    /// The console's page, with the station's token.
    pub(crate) url: String,
    /// The console's port.
    pub(crate) port: u16,
    /// The station's console token.
    pub(crate) token: String,
    /// The console's watch token.
    pub(crate) watch: String,
    pub(crate) states: Subscription<RobotState>,
    pub(crate) health: HealthWatch,
    /// Operator, edge, cloud: the order they stop in.
    nodes: Vec<Running>,
    _mesh: Vec<zenoh::Session>,
    _dir: tempfile::TempDir,
    _turn: tokio::sync::MutexGuard<'static, ()>,
}

/// One rig at a time: each renders stereo frames in a debug build and drives a headless
/// Chromium, and two side by side on two cores starve the pages of the time to send their
/// input, which the edge's deadman then takes for an operator gone.
static TURN: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

impl Rig {
    /// Starts the nodes and waits for the robot's first state.
    pub(crate) async fn start(prefix: &str) -> Self {
        Self::start_with(prefix, |_| {}).await
    }

    /// As [`Rig::start`], with the operator's settings changed by `tweak` first.
    pub(crate) async fn start_with(prefix: &str, tweak: impl FnOnce(&mut OperatorConfig)) -> Self {
        let turn = TURN.lock().await;
        let site = unique_site(prefix);
        let keys = Keys::new(&site).expect("valid site");
        let dir = tempfile::tempdir().expect("temp dir");
        let s = mesh(4).await;
        let (mut edge, cloud, mut operator) = configs(&site, dir.path());
        edge.camera.enabled = true;
        let port = free_port();
        operator.input = InputConfig::Console;
        operator.method = Method::Va;
        operator.console.listen = format!("127.0.0.1:{port}");
        let token = ConsoleToken::generate().expect("a token");
        operator.console.token = Some(token.clone());
        let watch = ConsoleToken::generate().expect("a token");
        operator.console.watch_token = Some(watch.clone());
        tweak(&mut operator);
        let observer = &s[3];
        let health = HealthWatch::new(observer, &keys).await;
        let mut states = Subscription::declare(observer, keys.port("panda-1", port::STATE), 4096)
            .await
            .expect("subscribe");
        let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, cloud, stop));
        let edge = spawn(&s[1], |s, stop| atmas_edge::run(s, edge, stop));
        let operator = spawn(&s[2], |s, stop| atmas_operator::run(s, operator, stop));
        until_state(&mut states, "the robot", |_| true).await;
        Self {
            url: format!("http://127.0.0.1:{port}/?token={}", token.as_str()),
            port,
            token: token.as_str().to_owned(),
            watch: watch.as_str().to_owned(),
            states,
            health,
            nodes: vec![operator, edge, cloud],
            _mesh: s,
            _dir: dir,
            _turn: turn,
        }
    }

    pub(crate) async fn stop(self) {
        for node in self.nodes {
            node.stop().await;
        }
    }
}

/// Waits for the page to have shown some frames.
pub(crate) async fn frames_shown(b: &Browser) {
    eventually("frames shown in the page", || async move {
        b.text("frames")
            .await
            .parse::<u64>()
            .ok()
            .filter(|&n| n >= 10)
    })
    .await;
}

/// Takes control of the robot from the page, with its key.
pub(crate) async fn take_control(b: &Browser) {
    b.hold_key("c", Duration::from_millis(50)).await;
    eventually("control of the robot", || async move {
        (b.text("control").await == "you").then_some(())
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_console_drives_the_robot_in_a_real_browser() {
    let mut rig = Rig::start("console").await;
    let browser = Browser::start().await;
    browser.goto(&rig.url).await;
    let b = &browser;
    frames_shown(b).await;

    // A key takes control, and a held key moves the robot towards the shelf.
    take_control(b).await;
    let x0 = settled(&mut rig.states).await.ee.position[0];
    repeated_until(
        &mut rig.states,
        "the arm moving towards the shelf",
        || b.hold_key("w", Duration::from_millis(1000)),
        |p| p[0] > x0 + 0.05,
    )
    .await;

    // Dragging the mouse to the right on the view moves the arm to its right (−y).
    let y0 = settled(&mut rig.states).await.ee.position[1];
    repeated_until(
        &mut rig.states,
        "the arm following the mouse",
        || b.drag("view", 200, 0, Duration::from_millis(800)),
        |p| p[1] < y0 - 0.03,
    )
    .await;

    // A gamepad's left stick pushed forward moves the arm towards the shelf. Headless Chromium
    // has no gamepads, so the page's Gamepad API is given one: what is tested is the page's
    // mapping of sticks to hand motion.
    let before = settled(&mut rig.states).await;
    b.run("navigator.getGamepads = () => [{ index: 0, axes: [0, -1, 0, 0], buttons: [] }];")
        .await;
    let x0 = before.ee.position[0];
    until_state(&mut rig.states, "the arm following the stick", |s| {
        s.ee.position[0] > x0 + 0.03
    })
    .await;
    b.run("navigator.getGamepads = () => [];").await;

    // The switch reaches the edge: with no confident prediction it answers with a refusal.
    b.click("switch").await;
    let refused = until_state(&mut rig.states, "the edge answering the switch", |s| {
        !matches!(s.autonomy, Autonomy::Off)
    })
    .await;
    assert!(
        matches!(
            refused.autonomy,
            Autonomy::Refused { .. } | Autonomy::Executing { .. }
        ),
        "{:?}",
        refused.autonomy
    );

    // Bad input is answered with an error and moves nothing: malformed JSON, a hand
    // kilometres away; and a second console cannot take control until the first lets go.
    let report = b
        .run_async(
            r#"
const done = arguments[arguments.length - 1];
const errors = [];
ws.send(JSON.stringify({ type: "hand", position: [1e6, 0, 0], orientation: [0, 0, 0, 1], clutch: true, grip: false }));
await new Promise((r) => setTimeout(r, 300));
const pageError = document.getElementById("error").textContent;
const second = new WebSocket(socketUrl);
let released = false, took = false;
second.onmessage = (e) => {
  if (typeof e.data !== "string") return;
  const m = JSON.parse(e.data);
  if (m.type === "error") {
    errors.push(m.message);
    if (!released && m.message.includes("another console")) {
      released = true;
      toggleControl();
      setTimeout(() => second.send(JSON.stringify({ type: "control", take: true })), 500);
    }
  } else if (m.type === "status" && released && m.control === "you" && !took) {
    took = true;
    second.close();
    setTimeout(() => done({ errors, took, pageError }), 200);
  }
};
second.onopen = () => {
  second.send("{not json");
  second.send(JSON.stringify({ type: "control", take: true }));
};
setTimeout(() => done({ errors, took, pageError }), 8000);
"#,
        )
        .await;
    let errors: Vec<String> = report["errors"]
        .as_array()
        .expect("errors")
        .iter()
        .filter_map(|e| e.as_str().map(str::to_owned))
        .collect();
    assert!(errors.iter().any(|e| e.contains("malformed")), "{errors:?}");
    assert!(
        errors
            .iter()
            .any(|e| e.contains("another console has control")),
        "{errors:?}"
    );
    assert!(
        report["took"].as_bool().unwrap_or(false),
        "the second console took control once the first released it: {report}"
    );
    assert!(
        report["pageError"]
            .as_str()
            .is_some_and(|e| e.contains("outside")),
        "the out-of-range hand is refused: {report}"
    );
    rig.health
        .until(
            NodeKind::Operator,
            "operator-1",
            "rejected inputs counted",
            |h| h.counter("console.inputs_rejected") >= 3,
        )
        .await;

    // The e-stop stops it, whoever has control.
    b.click("estop").await;
    let stopped = until_state(&mut rig.states, "the emergency stop", |s| {
        s.mode == ControlMode::EStop
    })
    .await;
    let first = stopped.estop.expect("the stop in the state").id;

    // A stop pressed while the page is disconnected is kept, shown as not yet sent, and sent
    // first on reconnect: a new stop.
    let banner = b
        .run("ws.close(); estop(); return document.getElementById('banner').textContent;")
        .await;
    assert!(
        banner.as_str().is_some_and(|t| t.contains("NOT YET SENT")),
        "the page shows the stop is not yet sent: {banner}"
    );
    until_state(
        &mut rig.states,
        "the stop pressed while disconnected",
        |s| s.estop.is_some_and(|e| e.id > first),
    )
    .await;

    // Latency from capture to display is measured and shown.
    eventually("glass-to-glass latency in the page", || async move {
        let shown = b.text("latency").await;
        shown.contains("ms").then_some(())
    })
    .await;
    browser.quit().await;
    rig.stop().await;
}

/// When each heartbeat arrives within `window`, Unix ns, the clock a page's `Date.now()` reads.
async fn beats_during(beats: &mut Subscription<Heartbeat>, window: Duration) -> Vec<u64> {
    let end = tokio::time::Instant::now() + window;
    let mut at = Vec::new();
    while let Ok(Some(_)) = tokio::time::timeout_at(end, beats.recv()).await {
        at.push(now_ns());
    }
    at
}

/// How long after `from_ns` the last of `beats` came, if any came after it.
fn late(beats: &[u64], from_ns: u64) -> Duration {
    Duration::from_nanos(beats.last().map_or(0, |&b| b.saturating_sub(from_ns)))
}

/// The page's own heartbeat carries the station's: none while it watches, a steady flow once
/// it takes control, none within half a second of its script freezing or of the tab going,
/// so that the edge holds a pick nobody supervises. Only the operator node runs: the page
/// needs no robot to beat.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_heartbeats_live_as_long_as_the_page_holding_control() {
    let site = unique_site("console-beats");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(2).await;
    let (_, _, mut operator) = configs(&site, dir.path());
    let port = free_port();
    operator.input = InputConfig::Console;
    operator.console.listen = format!("127.0.0.1:{port}");
    let token = ConsoleToken::generate().expect("a token");
    operator.console.token = Some(token.clone());
    let mut beats = Subscription::declare(
        &s[1],
        keys.to_robot("panda-1", station_port::HEARTBEAT),
        1024,
    )
    .await
    .expect("subscribe");
    let operator = spawn(&s[0], |s, stop| atmas_operator::run(s, operator, stop));
    let browser = Browser::start().await;
    browser
        .goto(&format!(
            "http://127.0.0.1:{port}/?token={}",
            token.as_str()
        ))
        .await;
    let b = &browser;
    eventually("the page watching", || async move {
        (b.text("control").await == "free").then_some(())
    })
    .await;
    let watching = beats_during(&mut beats, Duration::from_millis(600)).await;
    assert!(
        watching.is_empty(),
        "{} heartbeats while the page only watches",
        watching.len()
    );

    take_control(b).await;
    let flowing = beats_during(&mut beats, Duration::from_secs(1)).await;
    assert!(
        flowing.len() >= 5,
        "{} heartbeats in the second after taking control",
        flowing.len()
    );

    // A script stuck for 1.5 s: the page's timers stop, and so do the heartbeats.
    let (froze_ms, during) = tokio::join!(
        b.run("const t = Date.now(); while (Date.now() - t < 1500) {} return t;"),
        beats_during(&mut beats, Duration::from_millis(1500)),
    );
    let froze_ns = froze_ms.as_u64().expect("the page's clock") * 1_000_000;
    let stuck = late(&during, froze_ns);
    assert!(
        stuck < Duration::from_millis(500),
        "heartbeats {stuck:?} into a frozen page"
    );
    // A page dropped for its silence does not take control back by itself: its operator does.
    if b.text("control").await != "you" {
        take_control(b).await;
    }
    tokio::time::timeout(PATIENCE, beats.recv())
        .await
        .expect("heartbeats once the page runs again");

    // The tab goes: they stop within half a second.
    b.goto("about:blank").await;
    let gone = now_ns();
    let after = beats_during(&mut beats, Duration::from_secs(1)).await;
    let closed = late(&after, gone);
    assert!(
        closed < Duration::from_millis(500),
        "heartbeats {closed:?} after the page closed"
    );
    browser.quit().await;
    operator.stop().await;
}
