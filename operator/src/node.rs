//! The operator node on the bus.

use std::future::Future;
use std::time::Duration;

use atmas_proto::bus::{self, Publisher, Subscription};
use atmas_proto::health::{Failures, HealthReporter, counter};
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{CameraFrame, NodeKind, Scene, SceneRequest};
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::{Instant, MissedTickBehavior};
use zenoh::Session;

use crate::Error;
use crate::command::Commands;
use crate::config::{InputConfig, OperatorConfig};
use crate::console::{Console, Driver};
use crate::markers::MarkerStyle;
use crate::script::HandScript;
use crate::seen::{Seen, SeenRx, SeenTx};
use crate::study;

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
    shutdown: impl Future<Output = ()>,
) -> Result<(), Error> {
    config.validate()?;
    let keys = Keys::new(&config.site)?;
    let robot = config.robot.as_str();
    // Only its own robot's: a station's certificate may see no other robot (the site's access
    // control refuses the whole subscription otherwise).
    let mut states = Subscription::declare(&session, keys.port(robot, port::STATE), 4096).await?;
    let mut intents = Subscription::declare(&session, keys.port(robot, port::INTENT), 256).await?;
    let mut plans = Subscription::declare(&session, keys.port(robot, port::PLAN), 256).await?;
    let mut paths = Subscription::declare(&session, keys.port(robot, port::PATH), 64).await?;
    let mut scenes = Subscription::declare(&session, keys.port(robot, port::SCENE), 16).await?;
    let commands = Commands::new(
        robot.to_owned(),
        &config.id,
        Publisher::declare(&session, keys.port(robot, port::TELEOP)).await?,
        Publisher::declare_urgent(&session, keys.port(robot, port::AUTONOMY)).await?,
        Publisher::declare_urgent(&session, keys.port(robot, port::HEARTBEAT)).await?,
    );
    let health = HealthReporter::declare(&session, &keys, NodeKind::Operator, &config.id).await?;
    let (seen_tx, seen_rx) = watch::channel(Seen {
        method: Some(config.method),
        ..Seen::default()
    });

    let console = if config.console.enabled {
        let driver = match config.input {
            InputConfig::Console => Driver::Person,
            _ => Driver::Simulated,
        };
        let console = Console::start(
            config.console.clone(),
            driver,
            seen_rx.clone(),
            commands.clone(),
            MarkerStyle::default(),
        )
        .await?;
        // As Jupyter does: whoever starts the node opens this address, token and all.
        tracing::info!(addr = %console.addr(), "console: {}", console.url());
        Some(console)
    } else {
        None
    };
    // Frames are only taken when someone may look at them.
    let mut eyes = match &console {
        Some(_) => Some((
            Subscription::declare(&session, keys.port(robot, port::CAMERA_LEFT), 4).await?,
            Subscription::declare(&session, keys.port(robot, port::CAMERA_RIGHT), 4).await?,
        )),
        None => None,
    };
    let mut input = start_input(&session, &keys, &config, &commands, &seen_rx, &seen_tx)?;
    // A late joiner asks for the scene instead of waiting for the edge to publish it again.
    {
        let (session, key, tx) = (session.clone(), keys.scene_service(robot), seen_tx.clone());
        tokio::spawn(async move {
            if let Ok(scene) = bus::query::<SceneRequest, Scene>(
                &session,
                &key,
                &SceneRequest {},
                Duration::from_secs(2),
            )
            .await
            {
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
    tracing::info!(id = %config.id, %robot, "operator running");

    let mut known = std::collections::BTreeSet::new();
    let mut health_failed = Failures::new("health publish");
    let mut report = tokio::time::interval(Duration::from_secs_f64(config.health_period_s));
    report.set_missed_tick_behavior(MissedTickBehavior::Skip);
    tokio::pin!(shutdown);
    let outcome = loop {
        tokio::select! {
            () = &mut shutdown => break Ok(()),
            Some(d) = states.recv() => {
                match keys.robot_of(d.key.as_str()) {
                    Some(r) if r == d.msg.robot => {
                        if !known.contains(r) {
                            known.insert(r.to_owned());
                        }
                        if r == robot {
                            seen_tx.send_modify(|s| s.state = Some(d.msg));
                        }
                    }
                    _ => {}
                }
            }
            Some(d) = intents.recv() => {
                seen_tx.send_modify(|s| s.intent = Some((std::time::Instant::now(), d.msg)));
            }
            Some(d) = plans.recv() => {
                seen_tx.send_modify(|s| s.plan = Some((std::time::Instant::now(), d.msg)));
            }
            Some(d) = paths.recv() => {
                if d.msg.robot == robot {
                    seen_tx.send_modify(|s| s.path = Some((std::time::Instant::now(), d.msg)));
                }
            }
            Some(d) = scenes.recv() => {
                seen_tx.send_modify(|s| s.scene = Some(d.msg));
            }
            Some(d) = next_frame(&mut eyes) => {
                if let Some(console) = &console {
                    console.frame(d);
                }
            }
            result = wait(&mut input), if input.is_some() => {
                input = None;
                match result {
                    // A finished study leaves the console watching.
                    Ok(()) => tracing::info!("input finished"),
                    Err(e) => break Err(e),
                }
            }
            _ = report.tick() => {
                let sent = commands.sent();
                let mut counters = vec![
                    counter("robots.known", known.len() as u64),
                    counter("teleop.sent", sent.teleop),
                    counter("autonomy.sent", sent.requests),
                    counter("heartbeat.sent", sent.heartbeats),
                    counter("heartbeat.failed", sent.heartbeat_failures),
                ];
                counters.extend(states.stats().counters("state"));
                counters.extend(intents.stats().counters("intent"));
                counters.extend(plans.stats().counters("plan"));
                counters.extend(paths.stats().counters("path"));
                counters.extend(scenes.stats().counters("scene"));
                if let Some((left, right)) = &eyes {
                    counters.extend(left.stats().counters("camera.left"));
                    counters.extend(right.stats().counters("camera.right"));
                }
                if let Some(console) = &console {
                    counters.extend(console.counters());
                }
                if let Err(e) = health.publish(counters).await {
                    health_failed.note(&e);
                }
            }
        }
    };
    if let Some(task) = input {
        task.abort();
    }
    if let Some(console) = console {
        console.stop();
    }
    tracing::info!(id = %config.id, "operator stopped");
    outcome
}

type InputTask = JoinHandle<Result<(), Error>>;

/// Starts the configured input device as a task. A scripted or simulated operator is there
/// for as long as its input runs, so the task sends heartbeats throughout; a person's
/// heartbeats are the console's.
fn start_input(
    session: &Session,
    keys: &Keys,
    config: &OperatorConfig,
    commands: &Commands,
    seen_rx: &SeenRx,
    seen_tx: &SeenTx,
) -> Result<Option<InputTask>, Error> {
    Ok(match &config.input {
        InputConfig::None | InputConfig::Console => None,
        InputConfig::Script { .. } => {
            let Some((script, looped)) = config.input.script()? else {
                return Ok(None);
            };
            Some(tokio::spawn(with_heartbeats(
                commands.clone(),
                play(script, looped, commands.clone()),
            )))
        }
        InputConfig::Participant(study) => {
            let (session, keys, id, study, commands, mut seen, tx) = (
                session.clone(),
                keys.clone(),
                config.id.clone(),
                study.clone(),
                commands.clone(),
                seen_rx.clone(),
                seen_tx.clone(),
            );
            Some(tokio::spawn(async move {
                let trials = study::run(&session, &keys, &id, &study, &commands, &mut seen, &tx);
                with_heartbeats(commands.clone(), trials).await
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
