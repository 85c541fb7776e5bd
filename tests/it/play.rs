//! `atmas play`: a recording's raw messages come back on their keys byte for byte; its
//! commands only when asked, and never onto a site with a live robot unless forced.

use std::path::{Path, PathBuf};
use std::time::Duration;

use atmas_proto::bus::{self, ZenohSettings};
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{
    AutonomyAction, AutonomyRequest, Heartbeat, Origin, Pose, ResetRequest, RobotState,
    TeleopCommand,
};
use atmas_proto::wire::{self, Message};
use tokio::sync::mpsc;
use zenoh::Session;

use crate::harness::*;

const ROBOT: &str = "panda-1";
/// The station that sent the recorded commands.
const STATION: &str = "station-1";
/// The message encoding of a recording's raw channels.
const RAW: &str = "atmas-postcard";
/// Every per-robot command topic: an edge acts on what arrives there.
const COMMANDS: [Topic; 4] = [
    Topic::Teleop,
    Topic::Autonomy,
    Topic::Heartbeat,
    Topic::Reset,
];

fn state(seq: u64) -> RobotState {
    robot_state(ROBOT)
        .seq(seq)
        .stamp_ns(seq * 1_000_000)
        .joints([0.1 * seq as f64])
        .build()
}

/// One recorded message: its key, channel encoding and bytes.
struct Recorded {
    key: String,
    encoding: &'static str,
    bytes: Vec<u8>,
}

fn raw(key: String, msg: &impl Message) -> Recorded {
    Recorded {
        key,
        encoding: RAW,
        bytes: wire::encode(msg).expect("encodes"),
    }
}

/// Writes `messages` to an MCAP file at `path` in their order, 10 ms apart, one channel per key
/// as the recorder does.
fn write_recording(path: &Path, messages: &[Recorded]) {
    let file = std::fs::File::create(path).expect("create");
    let mut writer = mcap::WriteOptions::new()
        .compression(None)
        .create(std::io::BufWriter::new(file))
        .expect("a writer");
    let mut channels = std::collections::HashMap::new();
    for (i, m) in messages.iter().enumerate() {
        let channel = *channels.entry(m.key.clone()).or_insert_with(|| {
            let schema = writer
                .add_schema("atmas.wire.recorded", m.encoding, &[])
                .expect("schema");
            writer
                .add_channel(schema, &m.key, m.encoding, &Default::default())
                .expect("channel")
        });
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: i as u32,
            log_time: 1_000_000_000 + i as u64 * 10_000_000,
            publish_time: 0,
        };
        writer
            .write_to_known_channel(&header, &m.bytes)
            .expect("write");
    }
    writer.finish().expect("finish");
}

/// Three states of one robot with every kind of command among them, the last message a state.
fn session_with_commands(keys: &Keys) -> Vec<Recorded> {
    let origin = Origin::new(STATION);
    let teleop = |seq| TeleopCommand {
        robot: ROBOT.into(),
        origin: origin.clone(),
        seq,
        stamp_ns: seq * 1_000_000,
        hand: Pose::at([0.0, 0.0, 1.0]),
        clutch: true,
        grip: false,
        view_age_ms: 0,
    };
    let heartbeat = |seq| Heartbeat {
        robot: ROBOT.into(),
        origin: origin.clone(),
        seq,
        stamp_ns: seq * 1_000_000,
    };
    let key = |topic| keys.robot(ROBOT, topic);
    let sent = |topic| keys.station(ROBOT, topic, STATION);
    vec![
        raw(key(Topic::State), &state(1)),
        raw(sent(Topic::Teleop), &teleop(1)),
        raw(sent(Topic::Heartbeat), &heartbeat(1)),
        raw(
            sent(Topic::Autonomy),
            &AutonomyRequest {
                robot: ROBOT.into(),
                origin: origin.clone(),
                seq: 2,
                stamp_ns: 2_000_000,
                action: AutonomyAction::Grant,
            },
        ),
        raw(key(Topic::State), &state(2)),
        // Reset is a queryable, but a recording can still hold a put on its key.
        raw(
            sent(Topic::Reset),
            &ResetRequest {
                robot: ROBOT.into(),
            },
        ),
        raw(sent(Topic::Teleop), &teleop(3)),
        raw(sent(Topic::Heartbeat), &heartbeat(2)),
        raw(key(Topic::State), &state(3)),
    ]
}

/// A site to play onto: one listening session with the site's cloud (whose registry the
/// player asks), a player config that connects to it, and every put under the site's root
/// as it arrives, but the cloud's own.
struct Site {
    keys: Keys,
    dir: tempfile::TempDir,
    session: Session,
    config: PathBuf,
    heard: mpsc::UnboundedReceiver<(String, Vec<u8>)>,
    cloud: Option<Running>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl Site {
    async fn new() -> Self {
        Self::open(true).await
    }

    async fn open(with_cloud: bool) -> Self {
        let keys = Keys::new(&unique_site("play")).expect("valid site");
        let dir = tempfile::tempdir().expect("temp dir");
        let port = free_port();
        let session = bus::open(&ZenohSettings::peer(vec![endpoint(port)], vec![]))
            .await
            .expect("session");
        let (tx, heard) = mpsc::unbounded_channel();
        let cloud_keys = keys.clone();
        // What the cloud writes itself: its health, its library, and what it infers from
        // played states.
        let by_cloud = move |key: &str| {
            let site = cloud_keys.site();
            key.starts_with(&format!("atmas/{site}/health/"))
                || key.starts_with(&format!("atmas/{site}/library/"))
                || cloud_keys.robot_of(key).is_some_and(|robot| {
                    [Topic::Intent, Topic::Plan, Topic::Trace]
                        .into_iter()
                        .any(|t| cloud_keys.robot(robot, t) == key)
                })
        };
        let subscriber = session
            .declare_subscriber(format!("atmas/{}/**", keys.site()))
            .callback(move |sample| {
                if by_cloud(sample.key_expr().as_str()) {
                    return;
                }
                let _ = tx.send((
                    sample.key_expr().as_str().to_owned(),
                    sample.payload().to_bytes().into_owned(),
                ));
            })
            .await
            .expect("subscribe to the site");
        let config = dir.path().join("play.toml");
        std::fs::write(
            &config,
            format!("[zenoh]\nconnect = [{:?}]\n", endpoint(port)),
        )
        .expect("config");
        let cloud = with_cloud.then(|| {
            let (_, cloud, _) = configs(keys.site(), dir.path());
            spawn(&session, |s, stop| atmas_cloud::run(s, cloud, stop))
        });
        if with_cloud {
            eventually("the cloud's registry answering", || {
                registry(&session, &keys)
            })
            .await;
        }
        Self {
            keys,
            dir,
            session,
            config,
            heard,
            cloud,
            _subscriber: subscriber,
        }
    }

    /// Writes `messages` as a recording in the site's directory.
    fn recording(&self, name: &str, messages: &[Recorded]) -> PathBuf {
        let path = self.dir.path().join(name);
        write_recording(&path, messages);
        path
    }

    /// `atmas play FILE --config … --speed 5 EXTRA…`: its printed output, and whether it
    /// succeeded.
    async fn play(&self, recording: &Path, extra: &[&str]) -> (bool, String) {
        let mut args = vec![
            "play".to_owned(),
            recording.display().to_string(),
            "--config".into(),
            self.config.display().to_string(),
            "--speed".into(),
            "5".into(),
        ];
        args.extend(extra.iter().map(|&a| a.to_owned()));
        let out = tokio::task::spawn_blocking(move || {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            atmas(&args)
        })
        .await
        .expect("play ran");
        let printed = String::from_utf8_lossy(&out.stdout).into_owned()
            + &String::from_utf8_lossy(&out.stderr);
        (out.status.success(), printed)
    }

    /// The next `n` puts heard on the site, in their order.
    async fn next(&mut self, n: usize) -> Vec<(String, Vec<u8>)> {
        let mut got = Vec::with_capacity(n);
        while got.len() < n {
            let put = tokio::time::timeout(PATIENCE, self.heard.recv())
                .await
                .unwrap_or_else(|_| panic!("only {} of {n} puts arrived: {got:?}", got.len()))
                .expect("the subscription is open");
            got.push(put);
        }
        got
    }

    /// The keys of every put heard so far and not yet taken.
    fn rest(&mut self) -> Vec<String> {
        std::iter::from_fn(|| self.heard.try_recv().ok())
            .map(|(key, _)| key)
            .collect()
    }

    async fn close(self) {
        if let Some(cloud) = self.cloud {
            cloud.stop().await;
        }
        bus::close(&self.session, Duration::from_secs(1)).await;
    }
}

/// The recorded messages on keys other than the command topics'.
fn without_commands(keys: &Keys, messages: &[Recorded]) -> Vec<(String, Vec<u8>)> {
    messages
        .iter()
        .filter(|m| {
            !COMMANDS
                .iter()
                .any(|&t| keys.station(ROBOT, t, STATION) == m.key)
        })
        .map(|m| (m.key.clone(), m.bytes.clone()))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn play_puts_the_raw_messages_back_in_order() {
    let mut site = Site::new().await;
    let key = site.keys.robot(ROBOT, Topic::State);
    let mut messages = Vec::new();
    for i in 1..=3 {
        messages.push(raw(key.clone(), &state(i)));
        // A Foxglove-side channel with another encoding is not played.
        messages.push(Recorded {
            key: format!("/{ROBOT}/intent"),
            encoding: "json",
            bytes: b"{}".to_vec(),
        });
    }
    let recording = site.recording("run.mcap", &messages);
    let (ok, printed) = site.play(&recording, &[]).await;
    assert!(ok, "{printed}");
    assert!(printed.contains("played 3 messages on 1 keys"), "{printed}");
    assert!(
        !printed.contains("left out"),
        "nothing to leave out: {printed}"
    );
    let got = site.next(3).await;
    for (i, (k, bytes)) in got.iter().enumerate() {
        assert_eq!(k, &key);
        let msg: RobotState = wire::decode(bytes).expect("a state");
        assert_eq!(msg, state(i as u64 + 1), "in order, as recorded");
        assert_eq!(bytes, &messages[2 * i].bytes, "byte for byte");
    }
    site.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn play_leaves_every_command_out_unless_asked() {
    let mut site = Site::new().await;
    // A robot live on another site is no reason to refuse this one.
    let elsewhere = Keys::new(&unique_site("play-elsewhere")).expect("valid site");
    let _other_robot = site
        .session
        .liveliness()
        .declare_token(elsewhere.robot(ROBOT, Topic::Alive))
        .await
        .expect("token");
    let messages = session_with_commands(&site.keys);
    let recording = site.recording("run.mcap", &messages);

    let (ok, printed) = site.play(&recording, &[]).await;
    assert!(ok, "{printed}");
    assert!(printed.contains("played 3 messages on 1 keys"), "{printed}");
    assert!(
        printed
            .contains("left out 6 messages on 4 command keys (autonomy, heartbeat, reset, teleop)")
            && printed.contains("--include-commands"),
        "{printed}"
    );
    // The last recorded message is a state, and the player sends in order over one link:
    // once it is here, any command played before it would be here too.
    let states = without_commands(&site.keys, &messages);
    assert_eq!(site.next(states.len()).await, states);
    assert_eq!(site.rest(), Vec::<String>::new(), "nothing else was played");

    let (ok, printed) = site.play(&recording, &["--include-commands"]).await;
    assert!(ok, "{printed}");
    assert!(printed.contains("played 9 messages on 5 keys"), "{printed}");
    assert!(!printed.contains("left out"), "{printed}");
    let everything: Vec<(String, Vec<u8>)> = messages
        .iter()
        .map(|m| (m.key.clone(), m.bytes.clone()))
        .collect();
    assert_eq!(
        site.next(everything.len()).await,
        everything,
        "every command, in order, byte for byte"
    );

    // A recording of nothing but commands has nothing to play by default.
    let only_commands: Vec<Recorded> = messages
        .into_iter()
        .filter(|m| !m.key.ends_with("/state"))
        .collect();
    let recording = site.recording("commands.mcap", &only_commands);
    let (ok, printed) = site.play(&recording, &[]).await;
    assert!(!ok, "nothing to play should fail: {printed}");
    assert!(
        printed.contains("holds only commands") && printed.contains("--include-commands"),
        "{printed}"
    );
    site.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn play_refuses_a_site_with_a_live_robot_unless_forced() {
    let mut site = Site::new().await;
    let messages = session_with_commands(&site.keys);
    let recording = site.recording("run.mcap", &messages);
    let _robot = site
        .session
        .liveliness()
        .declare_token(site.keys.robot("panda-7", Topic::Alive))
        .await
        .expect("token");

    let (ok, printed) = site.play(&recording, &[]).await;
    assert!(!ok, "a live robot should stop the play: {printed}");
    assert!(
        printed.contains("live robot(s) panda-7") && printed.contains("--force"),
        "names the robot and the flag: {printed}"
    );
    assert!(!printed.contains("played"), "{printed}");
    // The refusal comes before any publisher is declared; a moment for a stray put to land.
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(site.rest(), Vec::<String>::new(), "nothing was played");

    let (ok, printed) = site.play(&recording, &["--force"]).await;
    assert!(ok, "{printed}");
    assert!(printed.contains("played 3 messages on 1 keys"), "{printed}");
    // Forced onto a live robot, its commands are still left out.
    let states = without_commands(&site.keys, &messages);
    assert_eq!(site.next(states.len()).await, states);
    assert_eq!(site.rest(), Vec::<String>::new());
    site.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn play_refuses_a_site_whose_registry_does_not_answer_unless_forced() {
    // Reached, but with no cloud: a deployed site's access control would leave the
    // liveliness query unanswered the same way, so silence must not read as "no robot".
    let mut site = Site::open(false).await;
    let key = site.keys.robot(ROBOT, Topic::State);
    let recording = site.recording("run.mcap", &[raw(key.clone(), &state(1))]);
    let (ok, printed) = site.play(&recording, &[]).await;
    assert!(!ok, "no registry should stop the play: {printed}");
    assert!(
        printed.contains(&format!("the registry of site {}", site.keys.site()))
            && printed.contains("--force"),
        "{printed}"
    );
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(site.rest(), Vec::<String>::new(), "nothing was played");
    let (ok, printed) = site.play(&recording, &["--force"]).await;
    assert!(ok, "{printed}");
    assert_eq!(site.next(1).await[0].0, key);
    site.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn play_refuses_when_it_cannot_tell_who_is_live() {
    let dir = tempfile::tempdir().expect("temp dir");
    let keys = Keys::new(&unique_site("play-nobody")).expect("valid site");
    let recording = dir.path().join("run.mcap");
    write_recording(
        &recording,
        &[raw(keys.robot(ROBOT, Topic::State), &state(1))],
    );
    // Nobody listens on a port that was free a moment ago.
    let config = dir.path().join("play.toml");
    std::fs::write(
        &config,
        format!("[zenoh]\nconnect = [{:?}]\n", endpoint(free_port())),
    )
    .expect("config");
    let file = recording.display().to_string();
    let config = config.display().to_string();
    let (refused, forced) = tokio::task::spawn_blocking(move || {
        let args = ["play", file.as_str(), "--config", config.as_str()];
        let refused = failing(&args);
        let forced = ok(&[&args[..], &["--force"]].concat());
        (refused, forced)
    })
    .await
    .expect("play ran");
    assert!(
        refused.contains("reached no Zenoh router or peer") && refused.contains("--force"),
        "{refused}"
    );
    assert!(forced.contains("played 1 messages on 1 keys"), "{forced}");
}
