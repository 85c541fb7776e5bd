//! `atmas up`: all three nodes in one process on one machine, and a once-a-second line of what
//! flows between them.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::Context;
use atmas_proto::bus::{self, Subscription};
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{IntentUpdate, NodeHealth, NodeKind, RobotState};
use tokio::task::JoinSet;
use tokio_util::sync::CancellationToken;

use crate::config::ConfigFile;

pub(crate) async fn run(file: ConfigFile) -> anyhow::Result<()> {
    let site = file.edge.site.clone();
    if file.cloud.site != site || file.operator.site != site {
        anyhow::bail!(
            "`up` runs one site, but the config names sites {:?}, {:?} and {:?}",
            file.edge.site,
            file.cloud.site,
            file.operator.site
        );
    }
    // One session serves all three nodes: Zenoh delivers a session's own publications to its own
    // subscribers, and other machines can still join on the cloud's endpoint.
    let session = bus::open(&file.zenoh(NodeKind::Cloud))
        .await
        .context("opening the zenoh session")?;
    let stop = CancellationToken::new();
    let mut nodes = JoinSet::new();
    let (s, t) = (session.clone(), stop.clone());
    nodes.spawn(async move {
        atmas_cloud::run(s, file.cloud, t.cancelled_owned())
            .await
            .context("cloud node")
    });
    let (s, t) = (session.clone(), stop.clone());
    nodes.spawn(async move {
        atmas_edge::run(s, file.edge, t.cancelled_owned())
            .await
            .context("edge node")
    });
    let (s, t) = (session.clone(), stop.clone());
    nodes.spawn(async move {
        atmas_operator::run(s, file.operator, t.cancelled_owned())
            .await
            .context("operator node")
    });

    let keys = Keys::new(&site)?;
    let monitor = monitor(&session, &keys, stop.clone());
    let mut failure = None;
    tokio::select! {
        () = crate::stop_signal() => {}
        r = monitor => if let Err(e) = r { failure = Some(e) },
        Some(r) = nodes.join_next() => failure = flatten(r).err(),
    }
    stop.cancel();
    while let Some(r) = nodes.join_next().await {
        if let Err(e) = flatten(r) {
            failure.get_or_insert(e);
        }
    }
    bus::close(&session, crate::CLOSE_TIMEOUT).await;
    failure.map_or(Ok(()), Err)
}

fn flatten(r: Result<anyhow::Result<()>, tokio::task::JoinError>) -> anyhow::Result<()> {
    r.context("node task")?
}

/// Prints, once a second, each robot's latest state and each node's health.
async fn monitor(
    session: &zenoh::Session,
    keys: &Keys,
    stop: CancellationToken,
) -> anyhow::Result<()> {
    let mut states =
        Subscription::<RobotState>::declare(session, keys.every_robot(Topic::State), 4096).await?;
    let mut health = Subscription::<NodeHealth>::declare(session, keys.every_health(), 256).await?;
    let mut intents =
        Subscription::<IntentUpdate>::declare(session, keys.every_robot(Topic::Intent), 4096)
            .await?;
    let mut beliefs: BTreeMap<String, IntentUpdate> = BTreeMap::new();
    let started = Instant::now();
    let mut robots: BTreeMap<String, RobotState> = BTreeMap::new();
    let mut nodes: BTreeMap<(u8, String), NodeHealth> = BTreeMap::new();
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            () = stop.cancelled() => return Ok(()),
            Some(d) = states.recv() => { robots.insert(d.msg.robot.clone(), d.msg); }
            Some(d) = health.recv() => { nodes.insert((d.msg.kind as u8, d.msg.id.clone()), d.msg); }
            Some(d) = intents.recv() => { beliefs.insert(d.msg.robot.clone(), d.msg); }
            _ = tick.tick() => {
                let mut line = format!("[{:>6.1} s]", started.elapsed().as_secs_f64());
                for s in robots.values() {
                    let [x, y, z] = s.ee.position;
                    line += &format!(
                        " {} #{} {:?} ee=({x:.3},{y:.3},{z:.3})",
                        s.robot, s.seq, s.mode
                    );
                    if let Some(i) = beliefs.get(&s.robot) {
                        let p: Vec<String> = i
                            .beliefs
                            .iter()
                            .map(|b| format!("{}:{:.2}", b.goal, b.probability))
                            .collect();
                        line += &format!(
                            " goal {} ({:.0} %) [{}] lib v{}",
                            i.predicted.map_or("-".into(), |g| g.to_string()),
                            i.confidence * 100.0,
                            p.join(" "),
                            i.library_version
                        );
                    }
                    line += " |";
                }
                for h in nodes.values() {
                    line += &format!(" {}", summary(h));
                }
                println!("{line}");
            }
        }
    }
}

fn summary(h: &NodeHealth) -> String {
    match h.kind {
        NodeKind::Edge => format!(
            "edge {}: {} states, teleop {} ok/{} refused;",
            h.id,
            h.counter("state.published"),
            h.counter("teleop.accepted"),
            h.counter_sum("teleop.rejected."),
        ),
        NodeKind::Cloud => format!(
            "cloud {}: {} robot(s) alive, {} states;",
            h.id,
            h.counter("robots.alive"),
            h.counter("state.received")
        ),
        NodeKind::Operator => format!(
            "operator {}: {} teleop sent, {} robot(s) seen;",
            h.id,
            h.counter("teleop.sent"),
            h.counter("robots.known")
        ),
    }
}
