//! The operator node on a real bus, in this process on a loopback Zenoh peer, watched from
//! another: the heartbeats that tell the edge its operator is there (ten a second while a
//! script or the simulated participant runs; from a console only while a live page holds
//! control), and the path its console draws into the frames (the robot's own legs while it
//! picks, the cloud's plan otherwise) with the status the page shows.

use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use atmas_operator::markers::{Image, MarkerStyle};
use atmas_operator::{ConsoleConfig, ConsoleToken, InputConfig, OperatorConfig, StudyConfig};
use atmas_proto::bus::{self, Publisher, Subscription, ZenohSettings};
use atmas_proto::camera::project;
use atmas_proto::keys::{Keys, port, station_port};
use atmas_proto::layout::{READY, default_camera, shelf_goals};
use atmas_proto::minjerk::MinJerk;
use atmas_proto::msg::{
    Autonomy, CameraFrame, CommandKind, CommandRefusal, ControlMode, Cuboid, EdgePath, Encoding,
    Eye, GoalBelief, GoalId, Gripper, Heartbeat, HoldReason, IntentUpdate, Method, NodeHealth,
    NodeKind, PathSource, PickPhase, Plan, Pose, RefusalReason, Refusals, RobotState, Scene,
};
use atmas_proto::time::now_ns;
use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::task::JoinHandle;
use tokio_tungstenite::tungstenite::Message;
use zenoh::Session;

/// How long any awaited condition may take on a loaded two-core machine.
const PATIENCE: Duration = Duration::from_secs(20);
const ROBOT: &str = "panda-1";
const STATION: &str = "operator-1";
const GREY: [u8; 3] = [128, 128, 128];
const BOX: GoalId = 1;
const BOTTLE: GoalId = 2;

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

/// Two loopback peers, the second connected to the first: the node's and the observer's.
async fn pair() -> (Session, Session) {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let node = bus::open(&ZenohSettings::peer(vec![endpoint.clone()], Vec::new()))
        .await
        .expect("open the node's session");
    let observer = bus::open(&ZenohSettings::peer(
        vec![format!("tcp/127.0.0.1:{}", free_port())],
        vec![endpoint],
    ))
    .await
    .expect("open the observer's session");
    (node, observer)
}

/// The node running as a task.
struct Node {
    stop: oneshot::Sender<()>,
    task: JoinHandle<Result<(), atmas_operator::Error>>,
}

impl Node {
    fn start(session: &Session, config: OperatorConfig) -> Self {
        let (stop, stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(atmas_operator::run(session.clone(), config, async move {
            let _ = stopped.await;
        }));
        Self { stop, task }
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

/// The console token of the tests' station.
const TOKEN: &str = "node-tests-console-token-0123456789abcdef";

/// A config for `site` with health ten times a second, the console on `console` if given.
fn config(site: &str, input: InputConfig, console: Option<u16>) -> OperatorConfig {
    OperatorConfig {
        site: site.into(),
        id: STATION.into(),
        robot: ROBOT.into(),
        health_period_s: 0.1,
        method: Method::Va,
        input,
        console: ConsoleConfig {
            enabled: console.is_some(),
            listen: format!("127.0.0.1:{}", console.unwrap_or(0)),
            token: Some(ConsoleToken::new(TOKEN).expect("a token")),
            ..ConsoleConfig::default()
        },
        ..OperatorConfig::default()
    }
}

async fn heartbeats(observer: &Session, keys: &Keys) -> Subscription<Heartbeat> {
    Subscription::declare(
        observer,
        keys.to_robot(ROBOT, station_port::HEARTBEAT),
        1024,
    )
    .await
    .expect("subscribe to heartbeats")
}

async fn health(observer: &Session, keys: &Keys) -> Subscription<NodeHealth> {
    Subscription::declare(
        observer,
        keys.health_port(NodeKind::Operator, STATION),
        1024,
    )
    .await
    .expect("subscribe to health")
}

/// The first health report satisfying `ok`.
async fn report(
    health: &mut Subscription<NodeHealth>,
    ok: impl Fn(&NodeHealth) -> bool,
) -> NodeHealth {
    tokio::time::timeout(PATIENCE, async {
        loop {
            let h = health.recv().await.expect("health stream").msg;
            if ok(&h) {
                return h;
            }
        }
    })
    .await
    .expect("a health report in time")
}

/// The next heartbeat, within [`PATIENCE`].
async fn next_beat(beats: &mut Subscription<Heartbeat>, what: &str) -> (Instant, Heartbeat) {
    let beat = tokio::time::timeout(PATIENCE, beats.recv())
        .await
        .unwrap_or_else(|_| panic!("no heartbeat: {what}"))
        .expect("heartbeat stream");
    (Instant::now(), beat.msg)
}

/// Every heartbeat that arrives within `window`, with when.
async fn beats_during(
    beats: &mut Subscription<Heartbeat>,
    window: Duration,
) -> Vec<(Instant, Heartbeat)> {
    let end = tokio::time::Instant::now() + window;
    let mut got = Vec::new();
    while let Ok(Some(d)) = tokio::time::timeout_at(end, beats.recv()).await {
        got.push((Instant::now(), d.msg));
    }
    got
}

/// Drops what arrived so far.
fn drain(beats: &mut Subscription<Heartbeat>) {
    while beats.try_recv().is_some() {}
}

/// Heartbeats of this station for this robot, in one sequence without gaps, ten a second.
fn about_ten_hertz(first: &Heartbeat, beats: &[(Instant, Heartbeat)], window: Duration) {
    for (_, b) in beats {
        assert_eq!(
            (b.robot.as_str(), b.origin.station.as_str()),
            (ROBOT, STATION)
        );
        assert_eq!(b.origin, first.origin, "one session");
    }
    let seqs: Vec<u64> = std::iter::once(first.seq)
        .chain(beats.iter().map(|(_, b)| b.seq))
        .collect();
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "consecutive sequence numbers: {seqs:?}"
    );
    let rate = beats.len() as f64 / window.as_secs_f64();
    assert!(
        (7.0..=13.0).contains(&rate),
        "{rate:.1} heartbeats a second"
    );
    let mut gaps: Vec<f64> = beats
        .windows(2)
        .map(|w| w[1].0.duration_since(w[0].0).as_secs_f64())
        .collect();
    gaps.sort_by(f64::total_cmp);
    let median = gaps[gaps.len() / 2];
    assert!(
        (0.07..=0.13).contains(&median),
        "a heartbeat every {median:.3} s"
    );
}

/// The node with `input` and no console sends heartbeats ten times a second, counted in its
/// health.
async fn beats_at_ten_hertz(input: InputConfig) {
    let site = unique_site("beats");
    let keys = Keys::new(&site).expect("valid site");
    let (node_session, observer) = pair().await;
    let mut beats = heartbeats(&observer, &keys).await;
    let mut reports = health(&observer, &keys).await;
    let node = Node::start(&node_session, config(&site, input, None));
    let (_, first) = next_beat(&mut beats, "from the running input").await;
    let window = Duration::from_secs(2);
    let got = beats_during(&mut beats, window).await;
    about_ten_hertz(&first, &got, window);
    let counted = report(&mut reports, |h| {
        h.counter("heartbeat.sent") >= got.len() as u64
    })
    .await;
    assert_eq!(counted.counter("heartbeat.failed"), 0);
    node.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_scripted_hand_sends_heartbeats_ten_times_a_second() {
    beats_at_ten_hertz(InputConfig::Script {
        file: None,
        looped: true,
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_simulated_participant_sends_heartbeats_ten_times_a_second() {
    // No robot answers: the participant waits for one, and is there all the same.
    beats_at_ten_hertz(InputConfig::Participant(StudyConfig::default())).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_finished_script_sends_no_more_heartbeats() {
    let site = unique_site("script-ends");
    let keys = Keys::new(&site).expect("valid site");
    let file = std::env::temp_dir().join(format!("{site}-hand.csv"));
    std::fs::write(&file, "t,x,y,z\n0,0,0,0\n0.5,0,0,0.01\n").expect("write the script");
    let (node_session, observer) = pair().await;
    let mut beats = heartbeats(&observer, &keys).await;
    let input = InputConfig::Script {
        file: Some(file.clone()),
        looped: false,
    };
    let node = Node::start(&node_session, config(&site, input, None));
    let (started, _) = next_beat(&mut beats, "while the script plays").await;
    let got = beats_during(&mut beats, Duration::from_secs(2)).await;
    let last = got.last().map_or(started, |(at, _)| *at);
    assert!(
        last.duration_since(started) < Duration::from_secs(1),
        "heartbeats went on {:?} after the half-second script started",
        last.duration_since(started)
    );
    // The node itself goes on, watching.
    node.stop().await;
    let _ = std::fs::remove_file(file);
}

/// What the test does with its console page.
enum PageDo {
    Send(String),
    Beat(bool),
    Close,
}

/// A console page: a WebSocket to the console that beats ten times a second while told to,
/// sends what it is given and hands on every status it receives; binary frames go to
/// `frames` as (eye, pair, JPEG) when asked for.
struct Page {
    to: mpsc::Sender<PageDo>,
    statuses: mpsc::Receiver<Value>,
    frames: mpsc::Receiver<(Eye, u64, Vec<u8>)>,
    task: JoinHandle<()>,
}

impl Page {
    async fn open(port: u16) -> Self {
        use tokio_tungstenite::tungstenite::client::IntoClientRequest;
        let deadline = Instant::now() + PATIENCE;
        let socket = loop {
            let mut request = format!("ws://127.0.0.1:{port}/ws")
                .into_client_request()
                .expect("a request");
            request.headers_mut().insert(
                "authorization",
                format!("Bearer {TOKEN}").parse().expect("a header"),
            );
            match tokio_tungstenite::connect_async(request).await {
                Ok((socket, _)) => break socket,
                Err(e) => {
                    assert!(Instant::now() < deadline, "the console takes no page: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            }
        };
        let (to, mut todo) = mpsc::channel::<PageDo>(16);
        let (status_tx, statuses) = mpsc::channel(1024);
        let (frame_tx, frames) = mpsc::channel(64);
        let task = tokio::spawn(async move {
            let (mut sink, mut stream) = socket.split();
            let mut tick = tokio::time::interval(Duration::from_millis(100));
            let mut beating = true;
            loop {
                tokio::select! {
                    _ = tick.tick() => {
                        if beating && sink.send(Message::Text(r#"{"type":"heartbeat"}"#.into())).await.is_err() {
                            break;
                        }
                    }
                    order = todo.recv() => match order {
                        Some(PageDo::Send(text)) => {
                            if sink.send(Message::Text(text.into())).await.is_err() {
                                break;
                            }
                        }
                        Some(PageDo::Beat(on)) => beating = on,
                        Some(PageDo::Close) | None => {
                            let _ = sink.close().await;
                            break;
                        }
                    },
                    message = stream.next() => match message {
                        Some(Ok(Message::Text(text))) => {
                            if let Ok(v) = serde_json::from_str::<Value>(text.as_str()) {
                                // A test that does not read them lets them go.
                                let _ = status_tx.try_send(v);
                            }
                        }
                        Some(Ok(Message::Binary(bytes))) if bytes.len() > 9 => {
                            let eye = if bytes[0] == 0 { Eye::Left } else { Eye::Right };
                            let mut pair = [0u8; 8];
                            pair.copy_from_slice(&bytes[1..9]);
                            let _ = frame_tx.try_send((eye, u64::from_le_bytes(pair), bytes[9..].to_vec()));
                        }
                        Some(Ok(_)) => {}
                        Some(Err(_)) | None => break,
                    },
                }
            }
        });
        Self {
            to,
            statuses,
            frames,
            task,
        }
    }

    async fn tell(&self, what: PageDo) {
        self.to.send(what).await.expect("the page is open");
    }

    /// The first status from now that satisfies `ok`.
    async fn status_where(&mut self, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
        while self.statuses.try_recv().is_ok() {}
        let mut last = Value::Null;
        let found = tokio::time::timeout(PATIENCE, async {
            loop {
                let s = self.statuses.recv().await.expect("the page is open");
                if s["type"] == "status" && ok(&s) {
                    return s;
                }
                last = s;
            }
        })
        .await;
        found.unwrap_or_else(|_| panic!("no status with {what}; the last: {last}"))
    }

    /// A frame of each eye composited after this call, decoded.
    async fn fresh_pair(&mut self) -> [Image; 2] {
        // Frames in flight may have been composited before what the test just saw.
        while self.frames.try_recv().is_ok() {}
        let mut skipped = [0; 2];
        let mut out: [Option<Image>; 2] = [None, None];
        tokio::time::timeout(PATIENCE, async {
            while out.iter().any(Option::is_none) {
                let (eye, seq, jpeg) = self.frames.recv().await.expect("the page is open");
                let i = usize::from(eye == Eye::Right);
                skipped[i] += 1;
                if skipped[i] <= 2 {
                    continue;
                }
                let frame = CameraFrame {
                    robot: ROBOT.into(),
                    eye,
                    seq,
                    stamp_ns: 0,
                    encoding: Encoding::Jpeg,
                    width: 640,
                    height: 480,
                    data: jpeg,
                };
                out[i] = Some(Image::decode(&frame).expect("the console's frame decodes"));
            }
        })
        .await
        .expect("frames of both eyes");
        out.map(|i| i.expect("both eyes"))
    }

    async fn close(self) {
        let _ = self.to.send(PageDo::Close).await;
        let _ = tokio::time::timeout(PATIENCE, self.task).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_console_sends_heartbeats_only_while_a_live_page_holds_control() {
    let site = unique_site("console-beats");
    let keys = Keys::new(&site).expect("valid site");
    let (node_session, observer) = pair().await;
    let mut beats = heartbeats(&observer, &keys).await;
    let mut reports = health(&observer, &keys).await;
    let port = free_port();
    let node = Node::start(
        &node_session,
        config(&site, InputConfig::Console, Some(port)),
    );
    // Running and heard on the bus, so that silence is the node's, not the link's.
    report(&mut reports, |_| true).await;

    // Nobody at the console.
    let none = beats_during(&mut beats, Duration::from_secs(1)).await;
    assert!(
        none.is_empty(),
        "{} heartbeats with no page open",
        none.len()
    );

    // A live page that does not hold control: a watcher, not the operator.
    let mut page = Page::open(port).await;
    page.status_where("control free", |s| s["control"] == "free")
        .await;
    let watching = beats_during(&mut beats, Duration::from_millis(800)).await;
    assert!(
        watching.is_empty(),
        "{} heartbeats for a watching page",
        watching.len()
    );

    // It takes control: heartbeats flow.
    page.tell(PageDo::Send(r#"{"type":"control","take":true}"#.into()))
        .await;
    page.status_where("control taken", |s| s["control"] == "you")
        .await;
    let (_, first) = next_beat(&mut beats, "once the live page holds control").await;
    let window = Duration::from_secs(2);
    let got = beats_during(&mut beats, window).await;
    about_ten_hertz(&first, &got, window);

    // The tab freezes (its socket open, its timers stopped): they stop within half a second.
    page.tell(PageDo::Beat(false)).await;
    let frozen = Instant::now();
    let after = beats_during(&mut beats, Duration::from_millis(1200)).await;
    if let Some((last, _)) = after.last() {
        let late = last.duration_since(frozen);
        assert!(
            late < Duration::from_millis(500),
            "heartbeats went on {late:?} after the page froze"
        );
    }
    // It thaws: they come back.
    page.tell(PageDo::Beat(true)).await;
    next_beat(&mut beats, "once the page beats again").await;

    // The tab closes: they stop within half a second, and stay stopped.
    page.close().await;
    let closed = Instant::now();
    let after = beats_during(&mut beats, Duration::from_millis(1200)).await;
    if let Some((last, _)) = after.last() {
        let late = last.duration_since(closed);
        assert!(
            late < Duration::from_millis(500),
            "heartbeats went on {late:?} after the page closed"
        );
    }
    drain(&mut beats);
    let h = report(&mut reports, |h| h.counter("heartbeat.sent") > 0).await;
    assert!(h.counter("console.page_heartbeats") > 0);
    assert_eq!(h.counter("heartbeat.failed"), 0);
    node.stop().await;
}

fn goal(id: GoalId) -> [f64; 3] {
    shelf_goals()
        .into_iter()
        .find(|g| g.id == id)
        .expect("a shelf item")
        .pose
        .position
}

fn scene() -> Scene {
    Scene {
        robot: ROBOT.into(),
        goals: shelf_goals(),
        shelf: Vec::new(),
        bin: Cuboid {
            center: [0.3, -0.5, 0.1],
            half_extents: [0.1, 0.1, 0.1],
        },
        camera: default_camera(),
    }
}

/// A pick of the bottle, its legs starting `start_ns`: pre-grasp, grasp, lift, over the bin.
fn pick(start_ns: u64) -> Vec<MinJerk> {
    let bottle = goal(BOTTLE);
    let points = [
        READY,
        [bottle[0] - 0.12, bottle[1], bottle[2]],
        bottle,
        [bottle[0], bottle[1], bottle[2] + 0.06],
        [0.3, -0.5, 0.3],
    ];
    points
        .windows(2)
        .enumerate()
        .map(|(i, w)| MinJerk {
            start: w[0],
            end: w[1],
            duration_s: 1.0,
            start_ns: start_ns + i as u64 * 1_000_000_000,
        })
        .collect()
}

fn state(seq: u64, mode: ControlMode, refusals: Refusals) -> RobotState {
    RobotState {
        robot: ROBOT.into(),
        seq,
        stamp_ns: now_ns(),
        joints: Vec::new(),
        ee: Pose::at(READY),
        gripper: Gripper {
            opening: 1.0,
            holding: None,
        },
        mode,
        autonomy: match mode {
            ControlMode::Autonomous => Autonomy::Executing {
                goal: BOTTLE,
                phase: PickPhase::Approach,
            },
            _ => Autonomy::Off,
        },
        teleop_seq: 0,
        refusals,
        world: None,
        estop: None,
        control: None,
    }
}

fn near(a: Option<[u8; 3]>, b: [u8; 3]) -> bool {
    a.is_some_and(|a| a.iter().zip(&b).all(|(x, y)| x.abs_diff(*y) <= 40))
}

/// The sample points of the far half of a straight reach, by the markers' rule.
fn far_half(from: [f64; 3], to: [f64; 3]) -> Vec<[f64; 3]> {
    let length = (0..3)
        .map(|i| (to[i] - from[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    let n = (length / 0.04).ceil().clamp(1.0, 12.0) as usize;
    (n / 2..=n)
        .map(|k| {
            let f = k as f64 / n as f64;
            std::array::from_fn(|i| from[i] + (to[i] - from[i]) * f)
        })
        .collect()
}

/// Publishes, ten times a second, what the edge and the cloud would: the robot's state (its
/// mode and refusals as `modes` says), scene, the edge's pick `legs`, the cloud's plan to the
/// box and its prediction of the box, and a grey stereo pair.
async fn stand_in(
    observer: Session,
    keys: Keys,
    legs: Vec<MinJerk>,
    cloud: MinJerk,
    mut modes: watch::Receiver<(ControlMode, Refusals)>,
) -> Result<std::convert::Infallible, atmas_proto::Error> {
    let states = Publisher::declare(&observer, keys.port(ROBOT, port::STATE)).await?;
    let scenes = Publisher::declare(&observer, keys.port(ROBOT, port::SCENE)).await?;
    let plans = Publisher::declare(&observer, keys.port(ROBOT, port::PLAN)).await?;
    let intents = Publisher::declare(&observer, keys.port(ROBOT, port::INTENT)).await?;
    let paths = Publisher::declare(&observer, keys.port(ROBOT, port::PATH)).await?;
    let left = Publisher::declare(&observer, keys.port(ROBOT, port::CAMERA_LEFT)).await?;
    let right = Publisher::declare(&observer, keys.port(ROBOT, port::CAMERA_RIGHT)).await?;
    let jpeg = Image::filled(640, 480, GREY)
        .encode_jpeg(90)
        .expect("a grey frame encodes");
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let mut seq = 0u64;
    loop {
        tick.tick().await;
        seq += 1;
        let (mode, refusals) = modes.borrow_and_update().clone();
        states.put(&state(seq, mode, refusals)).await?;
        scenes.put(&scene()).await?;
        plans
            .put(&Plan {
                robot: ROBOT.into(),
                seq,
                goal: BOX,
                library_version: 1,
                segment: cloud,
            })
            .await?;
        intents
            .put(&IntentUpdate {
                robot: ROBOT.into(),
                seq,
                state_seq: seq,
                state_stamp_ns: now_ns(),
                library_version: 1,
                beliefs: vec![GoalBelief {
                    goal: BOX,
                    probability: 0.9,
                    cost: 0.1,
                }],
                predicted: Some(BOX),
                confidence: 0.9,
            })
            .await?;
        paths
            .put(&EdgePath {
                robot: ROBOT.into(),
                seq,
                stamp_ns: now_ns(),
                source: PathSource::Pick { goal: BOTTLE },
                segments: legs.clone(),
            })
            .await?;
        for (eye, publisher) in [(Eye::Left, &left), (Eye::Right, &right)] {
            publisher
                .put(&CameraFrame {
                    robot: ROBOT.into(),
                    eye,
                    seq,
                    stamp_ns: now_ns(),
                    encoding: Encoding::Jpeg,
                    width: 640,
                    height: 480,
                    data: jpeg.clone(),
                })
                .await?;
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_console_draws_the_robots_legs_while_it_picks_and_the_cloud_plan_otherwise() {
    let site = unique_site("console-path");
    let keys = Keys::new(&site).expect("valid site");
    let (node_session, observer) = pair().await;
    let port = free_port();
    let node = Node::start(&node_session, config(&site, InputConfig::None, Some(port)));

    // What the edge and the cloud would publish, ten times a second. The paths start in an
    // hour, so that all of them remains whenever a frame is drawn.
    let later = now_ns() + 3_600_000_000_000;
    let legs = pick(later);
    let cloud = MinJerk {
        start: READY,
        end: goal(BOX),
        duration_s: 2.0,
        start_ns: later,
    };
    let (mode_tx, modes) = watch::channel((ControlMode::Autonomous, Refusals::default()));
    let publishing = tokio::spawn(stand_in(
        observer.clone(),
        keys.clone(),
        legs.clone(),
        cloud,
        modes,
    ));
    let camera = default_camera();
    let style = MarkerStyle::default();
    let px = |eye, p| project(&camera, eye, p).expect("in front");
    let mut page = Page::open(port).await;

    // The robot picks: its legs are drawn, each leg's end marked; the cloud's reach to the
    // box is not.
    page.status_where("the robot's path shown", |s| s["path"] == "robot")
        .await;
    let images = page.fresh_pair().await;
    for (eye, image) in [Eye::Left, Eye::Right].into_iter().zip(&images) {
        for leg in &legs {
            assert!(
                near(image.pixel_at(px(eye, leg.end)), style.high_colour),
                "{eye:?}: the robot's leg end {:?} shows {:?}",
                leg.end,
                image.pixel_at(px(eye, leg.end))
            );
        }
        for p in far_half(READY, goal(BOX)) {
            assert!(
                near(image.pixel_at(px(eye, p)), GREY),
                "{eye:?}: the cloud's plan drawn at {p:?} while the robot picks"
            );
        }
    }

    // The operator drives: the cloud's plan is drawn, the robot's legs are not.
    mode_tx.send_replace((ControlMode::Teleop, Refusals::default()));
    page.status_where("the cloud's path shown", |s| s["path"] == "cloud")
        .await;
    let images = page.fresh_pair().await;
    for (eye, image) in [Eye::Left, Eye::Right].into_iter().zip(&images) {
        for p in far_half(READY, goal(BOX)) {
            assert!(
                near(image.pixel_at(px(eye, p)), style.high_colour),
                "{eye:?}: the cloud's plan at {p:?} shows {:?}",
                image.pixel_at(px(eye, p))
            );
        }
        for leg in &legs[1..] {
            assert!(
                near(image.pixel_at(px(eye, leg.end)), GREY),
                "{eye:?}: the robot's leg end {:?} drawn while the operator drives",
                leg.end
            );
        }
    }

    // Held for a lost supervisor, with a refused command: the status says both in words.
    let refusals = Refusals {
        count: 3,
        last: Some(CommandRefusal {
            command: CommandKind::Teleop,
            station: "station-1".into(),
            seq: 17,
            reason: RefusalReason::EStopped,
        }),
    };
    mode_tx.send_replace((ControlMode::Hold(HoldReason::SupervisorLost), refusals));
    let s = page
        .status_where("the hold", |s| s["state"]["mode"] == "hold")
        .await;
    let robot = &s["state"];
    assert_eq!(robot["hold"], "supervisor_lost");
    assert_eq!(robot["mode_text"], "held: supervising operator lost");
    assert_eq!(robot["refusals"]["count"], 3);
    assert_eq!(
        robot["refusals"]["last"]["text"],
        "teleop from station-1 refused: robot is emergency-stopped"
    );
    // Not autonomous: the cloud's guidance, as before.
    assert_eq!(s["path"], "cloud");

    page.close().await;
    publishing.abort();
    node.stop().await;
}
