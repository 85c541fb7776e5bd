//! The operator node on the bus.
//!
//! As every node: its [`Ports`] (typed, from the proto key table, each counted in the health
//! report where it is declared), its state [`Operator`] (what it has seen of the site, with no
//! I/O), and a pump loop between them. A failed event is counted and logged at a bounded rate;
//! only the shutdown or the configured input failing ends the node.

use std::collections::BTreeSet;
use std::future::Future;
use std::pin::Pin;
use std::time::Duration;

use atmas_proto::bus::{self, Delivery, Subscription};
use atmas_proto::health::{self, HealthReporter, counter};
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{
    CameraFrame, Counter, EdgePath, IntentUpdate, NodeHealth, NodeKind, Plan, RobotState, Scene,
    SceneRequest,
};
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::Instant;
use zenoh::Session;

use crate::Error;
use crate::command::{Commands, SentCounts};
use crate::config::{InputConfig, OperatorConfig};
use crate::console::{Console, Driver};
use crate::markers::MarkerStyle;
use crate::script::HandScript;
use crate::seen::{Seen, SeenRx, SeenTx};
use crate::study::person::{self, Desk, DeskTx};
use crate::study::simulated;

/// The left and right camera streams.
type Eyes = (Subscription<CameraFrame>, Subscription<CameraFrame>);

/// What the node takes from the bus, each registered with the health report as it is
/// declared. Only its own robot's: a station's certificate may see no other robot (the
/// site's access control refuses the whole subscription otherwise).
struct Ports {
    states: Subscription<RobotState>,
    intents: Subscription<IntentUpdate>,
    plans: Subscription<Plan>,
    paths: Subscription<EdgePath>,
    scenes: Subscription<Scene>,
    /// The robot's edge's health, for what is wrong on its ROS 2 side.
    edge_health: Subscription<NodeHealth>,
    /// Frames are only taken when someone may look at them.
    eyes: Option<Eyes>,
    health: HealthReporter,
}

impl Ports {
    async fn declare(
        session: &Session,
        keys: &Keys,
        config: &OperatorConfig,
        health: HealthReporter,
    ) -> Result<Self, Error> {
        let mut health = health;
        let robot = config.robot.as_str();
        let states = Subscription::declare(session, keys.port(robot, port::STATE), 4096).await?;
        let intents = Subscription::declare(session, keys.port(robot, port::INTENT), 256).await?;
        let plans = Subscription::declare(session, keys.port(robot, port::PLAN), 256).await?;
        let paths = Subscription::declare(session, keys.port(robot, port::PATH), 64).await?;
        let scenes = Subscription::declare(session, keys.port(robot, port::SCENE), 16).await?;
        let edge_health =
            Subscription::declare(session, keys.health_port(NodeKind::Edge, robot), 4).await?;
        let eyes = if config.console.enabled {
            let left = Subscription::declare(session, keys.port(robot, port::CAMERA_LEFT), 4);
            let right = Subscription::declare(session, keys.port(robot, port::CAMERA_RIGHT), 4);
            Some((
                health.track("camera.left", left.await?),
                health.track("camera.right", right.await?),
            ))
        } else {
            None
        };
        Ok(Self {
            states: health.track("state", states),
            intents: health.track("intent", intents),
            plans: health.track("plan", plans),
            paths: health.track("path", paths),
            scenes: health.track("scene", scenes),
            edge_health: health.track("edge_health", edge_health),
            eyes,
            health,
        })
    }
}

/// The node's state: the robots it has heard of. No I/O.
#[derive(Debug)]
struct Operator {
    keys: Keys,
    robot: String,
    known: BTreeSet<String>,
}

impl Operator {
    fn new(keys: Keys, robot: String) -> Self {
        Self {
            keys,
            robot,
            known: BTreeSet::new(),
        }
    }

    /// Takes a state: one from a robot other than the one its key names is ignored. The
    /// state to show if it is of this node's robot.
    fn state(&mut self, d: Delivery<RobotState>) -> Option<RobotState> {
        match self.keys.robot_of(d.key.as_str()) {
            Some(r) if r == d.msg.robot => {
                if !self.known.contains(r) {
                    self.known.insert(r.to_owned());
                }
                (r == self.robot).then_some(d.msg)
            }
            _ => None,
        }
    }

    /// Whether what `robot` sent (an edge path) is of this node's robot.
    fn ours(&self, robot: &str) -> bool {
        robot == self.robot
    }

    /// The node's own counters, with what its commands sent.
    fn counters(&self, sent: SentCounts) -> Vec<Counter> {
        vec![
            counter("robots.known", self.known.len() as u64),
            counter("teleop.sent", sent.teleop),
            counter("autonomy.sent", sent.requests),
            counter("heartbeat.sent", sent.heartbeats),
            counter("heartbeat.failed", sent.heartbeat_failures),
        ]
    }
}

/// Runs the operator node on `session` until `shutdown` resolves.
///
/// It watches its robot (state, inference, plan, the edge's path, scene, camera), serves the
/// console, and drives the robot from the configured input: a scripted hand, the simulated
/// participant's study trials, or a person at the console. Heartbeats tell the edge its
/// operator is there: ten a second for as long as a scripted or simulated input runs, and for
/// a person while a console page holds control and shows it is alive.
pub async fn run(
    session: Session,
    config: OperatorConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), Error> {
    run_until(session, config, Box::pin(shutdown)).await
}

/// The node itself, not generic: compiled once here, not again in every crate that runs one.
async fn run_until(
    session: Session,
    config: OperatorConfig,
    shutdown: Pin<Box<dyn Future<Output = ()> + Send>>,
) -> Result<(), Error> {
    config.validate()?;
    let keys = Keys::new(&config.site)?;
    let robot = config.robot.as_str();
    let health = HealthReporter::declare(&session, &keys, NodeKind::Operator, &config.id).await?;
    let ports = Ports::declare(&session, &keys, &config, health).await?;
    let commands = Commands::declare(&session, &keys, robot, &config.id).await?;
    let (seen_tx, seen_rx) = watch::channel(Seen {
        method: Some(config.method),
        ..Seen::default()
    });
    // A study session's console and its trials share a desk.
    let (desk, desk_tx) = match &config.input {
        InputConfig::Session(s) => {
            let (desk, tx) = person::desk(&config.id, s);
            (Some(desk), Some(tx))
        }
        _ => (None, None),
    };
    let console = start_console(&config, &seen_rx, &commands, desk).await?;
    // A tracker's topics are on the station's ROS 2 network, reached apart from the site's bus.
    let ros2 = match &config.input {
        InputConfig::Tracker(_) => Some(atmas_ros2::Context::open(&config.ros2).await?),
        _ => None,
    };
    let wiring = Wiring {
        session: &session,
        ros2: ros2.as_ref(),
        keys: &keys,
        config: &config,
        commands: &commands,
        seen_rx: &seen_rx,
        seen_tx: &seen_tx,
    };
    let input = start_input(&wiring, desk_tx)?;
    ask_scene(&session, &keys, robot, &seen_tx);
    tracing::info!(id = %config.id, %robot, "operator running");
    let mut pump = Pump {
        state: Operator::new(keys, robot.to_owned()),
        ports,
        commands,
        seen: seen_tx,
        console,
        input,
        ros2,
    };
    let outcome = pump
        .run(shutdown, health::interval(config.health_period_s))
        .await;
    if let Some(task) = pump.input.take() {
        task.abort();
    }
    if let Some(console) = pump.console.take() {
        console.stop();
    }
    if let Some(context) = pump.ros2.take() {
        context.close().await;
    }
    tracing::info!(id = %config.id, "operator stopped");
    outcome
}

/// Starts the console if it is enabled, for a person or to watch a simulated input.
async fn start_console(
    config: &OperatorConfig,
    seen: &SeenRx,
    commands: &Commands,
    desk: Option<Desk>,
) -> Result<Option<Console>, Error> {
    if !config.console.enabled {
        return Ok(None);
    }
    let driver = match config.input {
        InputConfig::Console | InputConfig::Session(_) => Driver::Person,
        _ => Driver::Simulated,
    };
    let console = Console::start(
        config.console.clone(),
        driver,
        seen.clone(),
        commands.clone(),
        MarkerStyle::default(),
        desk,
    )
    .await?;
    // As Jupyter does: whoever starts the node opens this address, token and all. It goes to
    // standard output once and never into the log; a program that made the token itself
    // (`atmas up`) printed it already.
    tracing::info!(addr = %console.addr(), "console serving");
    if config.console.token.is_none() {
        println!("console: {}  (open it in a browser)", console.url());
    }
    if config.console.print_watch_url && config.console.watch_token.is_none() {
        println!("watch: {}  (watches only)", console.watch_url());
    }
    Ok(Some(console))
}

/// A late joiner asks for the scene instead of waiting for the edge to publish it again; a
/// scene that arrived meanwhile is newer and stays.
fn ask_scene(session: &Session, keys: &Keys, robot: &str, seen: &SeenTx) {
    let (session, service, tx) = (session.clone(), keys.scene_service(robot), seen.clone());
    tokio::spawn(async move {
        let asked = bus::query(&session, &service, &SceneRequest {}, Duration::from_secs(2));
        if let Ok(scene) = asked.await {
            tx.send_if_modified(|s| {
                let fresh = s.scene.is_none();
                if fresh {
                    s.scene = Some(scene);
                }
                fresh
            });
        }
    });
}

/// Moves what the ports take into what the console and the input see, until the shutdown.
struct Pump {
    state: Operator,
    ports: Ports,
    commands: Commands,
    seen: SeenTx,
    console: Option<Console>,
    input: Option<InputTask>,
    /// The station's ROS 2 session, if its input speaks ROS 2.
    ros2: Option<atmas_ros2::Context>,
}

impl Pump {
    async fn run(
        &mut self,
        shutdown: impl Future<Output = ()>,
        mut report: tokio::time::Interval,
    ) -> Result<(), Error> {
        tokio::pin!(shutdown);
        loop {
            let p = &mut self.ports;
            let seen = &self.seen;
            let now = std::time::Instant::now;
            tokio::select! {
                () = &mut shutdown => return Ok(()),
                Some(d) = p.states.recv() => {
                    if let Some(state) = self.state.state(d) {
                        seen.send_modify(|s| s.state = Some(state));
                    }
                }
                Some(d) = p.intents.recv() => seen.send_modify(|s| s.intent = Some((now(), d.msg))),
                Some(d) = p.plans.recv() => seen.send_modify(|s| s.plan = Some((now(), d.msg))),
                Some(d) = p.paths.recv() => {
                    if self.state.ours(&d.msg.robot) {
                        seen.send_modify(|s| s.path = Some((now(), d.msg)));
                    }
                }
                Some(d) = p.scenes.recv() => seen.send_modify(|s| s.scene = Some(d.msg)),
                Some(d) = p.edge_health.recv() => {
                    let problems = ros2_problems(d.msg.counters.iter().map(|c| c.name.as_str()));
                    seen.send_if_modified(|s| replace(&mut s.ros2_robot, problems));
                }
                Some(d) = next_frame(&mut p.eyes) => {
                    if let Some(console) = &self.console {
                        console.frame(d);
                    }
                }
                result = wait(&mut self.input), if self.input.is_some() => {
                    self.input = None;
                    match result {
                        // A finished study leaves the console watching.
                        Ok(()) => tracing::info!("input finished"),
                        // The configured operator is gone: the node has nothing to drive by.
                        Err(e) => return Err(e),
                    }
                }
                _ = report.tick() => self.report().await,
            }
        }
    }

    async fn report(&mut self) {
        let mut counters = self.state.counters(self.commands.sent());
        if let Some(console) = &self.console {
            counters.extend(console.counters());
        }
        if let Some(context) = &self.ros2 {
            let graph = context.graph().counters();
            let problems = ros2_problems(graph.iter().map(|(name, _)| name.as_str()));
            self.seen
                .send_if_modified(|s| replace(&mut s.ros2_station, problems));
            counters.extend(graph.into_iter().map(|(name, v)| counter(name, v)));
        }
        self.ports.health.report(counters).await;
    }
}

/// The most problems shown, each at most this long: whatever sends a health report on the
/// robot's key cannot flood the console's pages.
const ROS2_PROBLEMS: usize = 8;
const ROS2_PROBLEM_LEN: usize = 160;

/// What the ROS 2 graph counters among `names` say is wrong, in words.
fn ros2_problems<'a>(names: impl Iterator<Item = &'a str>) -> Vec<String> {
    names
        .filter_map(atmas_ros2::graph::problem)
        .take(ROS2_PROBLEMS)
        .map(|mut p| {
            if p.len() > ROS2_PROBLEM_LEN {
                let cut = (0..=ROS2_PROBLEM_LEN)
                    .rev()
                    .find(|&i| p.is_char_boundary(i))
                    .unwrap_or(0);
                p.truncate(cut);
                p.push('…');
            }
            p
        })
        .collect()
}

/// Puts `new` in `old`'s place; whether that changed it.
fn replace(old: &mut Vec<String>, new: Vec<String>) -> bool {
    let changed = *old != new;
    *old = new;
    changed
}

type InputTask = JoinHandle<Result<(), Error>>;

/// What an input task is started with.
struct Wiring<'a> {
    session: &'a Session,
    ros2: Option<&'a atmas_ros2::Context>,
    keys: &'a Keys,
    config: &'a OperatorConfig,
    commands: &'a Commands,
    seen_rx: &'a SeenRx,
    seen_tx: &'a SeenTx,
}

/// Starts the configured input device as a task. A scripted or simulated operator is there
/// for as long as its input runs, so the task sends heartbeats throughout; a person's
/// heartbeats are the console's, in a study session too.
fn start_input(w: &Wiring<'_>, desk: Option<DeskTx>) -> Result<Option<InputTask>, Error> {
    let (session, keys, id, commands, mut seen, tx) = (
        w.session.clone(),
        w.keys.clone(),
        w.config.id.clone(),
        w.commands.clone(),
        w.seen_rx.clone(),
        w.seen_tx.clone(),
    );
    Ok(match &w.config.input {
        InputConfig::None | InputConfig::Console => None,
        InputConfig::Script { .. } => {
            let Some((script, looped)) = w.config.input.script()? else {
                return Ok(None);
            };
            Some(tokio::spawn(with_heartbeats(
                commands.clone(),
                play(script, looped, commands),
            )))
        }
        InputConfig::Participant(study) => {
            let study = study.clone();
            Some(tokio::spawn(async move {
                let trials =
                    simulated::run(&session, &keys, &id, &study, &commands, &mut seen, &tx);
                with_heartbeats(commands.clone(), trials).await
            }))
        }
        InputConfig::Tracker(tracker) => {
            let Some(context) = w.ros2.cloned() else {
                return Err(Error::Stopped("its tracker has no ROS 2 session"));
            };
            let tracker = tracker.clone();
            let node_name = format!("atmas_station_{}", id.replace('-', "_"));
            Some(tokio::spawn(async move {
                crate::tracker::run(&context, &node_name, &tracker, &commands).await
            }))
        }
        InputConfig::Session(config) => {
            let Some(desk) = desk else {
                return Err(Error::Stopped("its study session has no desk"));
            };
            let config = config.clone();
            Some(tokio::spawn(async move {
                person::run(
                    &session, &keys, &id, &config, &commands, &mut seen, &tx, desk,
                )
                .await
            }))
        }
    })
}

/// Runs `input` with heartbeats alongside, until it ends.
async fn with_heartbeats(
    commands: Commands,
    input: impl Future<Output = Result<(), Error>>,
) -> Result<(), Error> {
    tokio::select! {
        result = input => result,
        () = commands.beat(|| true) => Ok(()),
    }
}

async fn wait(task: &mut Option<InputTask>) -> Result<(), Error> {
    match task {
        Some(t) => match t.await {
            Ok(r) => r,
            Err(_) => Err(Error::Stopped("its input task panicked")),
        },
        None => std::future::pending().await,
    }
}

async fn next_frame(
    eyes: &mut Option<(Subscription<CameraFrame>, Subscription<CameraFrame>)>,
) -> Option<CameraFrame> {
    match eyes {
        Some((left, right)) => tokio::select! {
            Some(d) = left.recv() => Some(d.msg),
            Some(d) = right.recv() => Some(d.msg),
        },
        None => std::future::pending().await,
    }
}

/// Plays a hand script against the wall clock, looping if asked.
async fn play(script: HandScript, looped: bool, commands: Commands) -> Result<(), Error> {
    let samples = script.samples();
    let first = samples[0].t;
    let period = script.duration();
    let started = Instant::now();
    let mut lap = 0u32;
    loop {
        for sample in samples {
            let offset = f64::from(lap) * period + (sample.t - first);
            tokio::time::sleep_until(started + Duration::from_secs_f64(offset)).await;
            commands.hand(sample.hand, sample.clutch, false, 0).await?;
        }
        // A one-sample script has no period to loop over; it plays once.
        if !looped || period <= 0.0 {
            return Ok(());
        }
        lap += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ros2_problems_shown_are_bounded_in_number_and_length() {
        let long = format!("ros2.graph./{}.no_publisher", "t".repeat(500));
        let names: Vec<String> = (0..20)
            .map(|i| format!("ros2.graph./topic_{i}.no_publisher"))
            .chain([long])
            .collect();
        let shown = ros2_problems(names.iter().map(String::as_str));
        assert_eq!(shown.len(), ROS2_PROBLEMS);
        let one = ros2_problems(std::iter::once(names[20].as_str()));
        assert!(one[0].chars().count() <= ROS2_PROBLEM_LEN + 1, "{}", one[0]);
    }

    fn delivery(keys: &Keys, key_robot: &str, robot: &str) -> Delivery<RobotState> {
        let key = keys.port(key_robot, port::STATE).into_string();
        Delivery {
            key: zenoh::key_expr::KeyExpr::try_from(key).expect("a key"),
            msg: atmas_testkit::robot_state(robot).seq(1).build(),
        }
    }

    #[test]
    fn only_its_own_robots_true_states_are_shown() {
        let keys = Keys::new("lab").expect("valid site");
        let mut op = Operator::new(keys.clone(), "r1".into());
        assert!(
            op.state(delivery(&keys, "r1", "r2")).is_none(),
            "posing as another"
        );
        assert!(
            op.state(delivery(&keys, "r2", "r2")).is_none(),
            "another robot"
        );
        assert!(op.state(delivery(&keys, "r1", "r1")).is_some());
        assert!(op.state(delivery(&keys, "r1", "r1")).is_some());
        let sent = SentCounts {
            teleop: 3,
            requests: 0,
            heartbeats: 0,
            heartbeat_failures: 1,
        };
        let counters = op.counters(sent);
        assert!(
            counters.contains(&counter("robots.known", 2)),
            "{counters:?}"
        );
        assert!(counters.contains(&counter("teleop.sent", 3)));
        assert!(counters.contains(&counter("heartbeat.failed", 1)));
        assert!(op.ours("r1"));
        assert!(!op.ours("r2"));
    }
}
