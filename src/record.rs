//! Recording a site's bus to MCAP and serving it live to Foxglove.
//!
//! Every sample under `atmas/<site>/**` is written twice over: once as it came (one channel per
//! key, the wire bytes untouched, so a replay can put them back on the bus bit-exactly), and once
//! translated into Foxglove's well-known schemas (images, transforms, a 3D scene, JSON for the
//! goal probabilities and trial results) that Foxglove and other MCAP viewers show without a
//! plug-in. The live view serves the translated channels over Foxglove's WebSocket protocol.
//!
//! The file is written with the `mcap` crate rather than the Foxglove SDK's MCAP sink because the
//! sink sets every message's publish time to its log time, and the raw channels keep each
//! message's own stamp there.

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use atmas_proto::bus;
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{
    AutonomyRequest, CameraFrame, Encoding, Eye, IntentUpdate, MAX_PAYLOAD_BYTES, NodeHealth,
    NodeKind, Plan, RobotState, Scene, SceneRequest, TeleopCommand, TrialResult,
};
use atmas_proto::time::now_ns;
use atmas_proto::wire::{self, Message, WIRE_VERSION};
use foxglove::messages as fg;
use foxglove::{Encode, Schema};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::sample::SampleKind;

use crate::config::ConfigFile;

/// Samples waiting to be written; beyond this a slow disk drops samples (counted) rather than
/// stall Zenoh's delivery thread or grow without bound.
const QUEUE: usize = 8192;
/// Bytes of samples waiting to be written, at most: a few seconds of both eyes' frames at
/// their largest, and a bound on the memory a slow disk or a flood of large payloads can take
/// whatever their count.
const QUEUE_BYTES: usize = 64 * 1024 * 1024;
/// The tool and plan markers are redrawn at most this often: the state comes at the control
/// rate, far faster than a viewer draws.
const MARKER_PERIOD_NS: u64 = 1_000_000_000 / 30;
/// Message encoding of the raw channels: the wire format of `atmas_proto::wire`.
pub(crate) const RAW_ENCODING: &str = "atmas-postcard";

/// What to record to and serve on.
#[derive(Debug, Clone, Default)]
pub(crate) struct RecordOptions {
    /// The MCAP file to write.
    pub(crate) out: Option<PathBuf>,
    /// Serve the Foxglove channels live on this loopback port (0: any free port).
    pub(crate) foxglove: Option<u16>,
}

impl RecordOptions {
    fn wanted(&self) -> bool {
        self.out.is_some() || self.foxglove.is_some()
    }
}

/// Counts of what the recorder saw and wrote.
#[derive(Debug, Default)]
pub(crate) struct RecordStats {
    received: AtomicU64,
    dropped: AtomicU64,
    dropped_bytes: AtomicU64,
    oversized: AtomicU64,
    queued_bytes_peak: AtomicU64,
    raw: AtomicU64,
    foxglove: AtomicU64,
    malformed: AtomicU64,
    state: AtomicU64,
    camera: AtomicU64,
    intent: AtomicU64,
    scene: AtomicU64,
    plan: AtomicU64,
    trial: AtomicU64,
}

impl RecordStats {
    /// The counts as one JSON object.
    pub(crate) fn to_json(&self) -> serde_json::Value {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        serde_json::json!({
            "received": get(&self.received),
            "dropped": get(&self.dropped),
            "dropped_bytes": get(&self.dropped_bytes),
            "oversized": get(&self.oversized),
            "queued_bytes_peak": get(&self.queued_bytes_peak),
            "raw": get(&self.raw),
            "foxglove": get(&self.foxglove),
            "malformed": get(&self.malformed),
            "state": get(&self.state),
            "camera": get(&self.camera),
            "intent": get(&self.intent),
            "scene": get(&self.scene),
            "plan": get(&self.plan),
            "trial": get(&self.trial),
        })
    }
}

fn bump(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

/// The writer's queue, bounded in samples ([`QUEUE`]) and in bytes: a sample that would take
/// it past either is dropped and counted, before its payload is copied.
#[derive(Debug, Clone)]
struct Queue {
    tx: mpsc::Sender<Raw>,
    /// Payload bytes sent and not yet written.
    queued: Arc<AtomicUsize>,
    limit: usize,
    stats: Arc<RecordStats>,
}

impl Queue {
    fn new(limit: usize, stats: Arc<RecordStats>) -> (Self, mpsc::Receiver<Raw>) {
        let (tx, rx) = mpsc::channel(QUEUE);
        let queue = Self {
            tx,
            queued: Arc::new(AtomicUsize::new(0)),
            limit,
            stats,
        };
        (queue, rx)
    }

    /// Queues the sample `make` builds, of `len` payload bytes, if there is room for it;
    /// `make` runs only then.
    fn offer(&self, len: usize, make: impl FnOnce() -> Raw) -> bool {
        let reserved = self
            .queued
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |q| {
                q.checked_add(len).filter(|&n| n <= self.limit)
            });
        let sent = match reserved {
            Ok(before) => {
                self.stats
                    .queued_bytes_peak
                    .fetch_max((before + len) as u64, Ordering::Relaxed);
                let sent = self.tx.try_send(make()).is_ok();
                if !sent {
                    self.release(len);
                }
                sent
            }
            Err(_) => false,
        };
        if !sent {
            bump(&self.stats.dropped);
            self.stats
                .dropped_bytes
                .fetch_add(len as u64, Ordering::Relaxed);
        }
        sent
    }

    /// Gives back the room of a written sample.
    fn release(&self, len: usize) {
        self.queued.fetch_sub(len, Ordering::AcqRel);
    }
}

/// A sample as it came off the bus.
#[derive(Debug)]
struct Raw {
    key: String,
    bytes: Vec<u8>,
    log_ns: u64,
}

/// A running recorder; [`Recorder::finish`] closes the file.
#[derive(Debug)]
pub(crate) struct Recorder {
    stop: CancellationToken,
    task: JoinHandle<anyhow::Result<()>>,
    subscriber: zenoh::pubsub::Subscriber<()>,
    stats: Arc<RecordStats>,
    port: Option<u16>,
}

impl Recorder {
    /// Starts recording site `site` on `session`; `None` when `options` ask for nothing.
    pub(crate) async fn start_if(
        session: &Session,
        site: &str,
        options: &RecordOptions,
    ) -> anyhow::Result<Option<Self>> {
        if !options.wanted() {
            return Ok(None);
        }
        Self::start(session, site, options).await.map(Some)
    }

    /// Starts recording site `site` on `session`.
    pub(crate) async fn start(
        session: &Session,
        site: &str,
        options: &RecordOptions,
    ) -> anyhow::Result<Self> {
        let keys = Keys::new(site)?;
        let file = match &options.out {
            Some(path) => Some(McapOut::create(path)?),
            None => None,
        };
        let live = match options.foxglove {
            Some(port) => Some(Live::start(port).await?),
            None => None,
        };
        let port = live.as_ref().map(|l| l.port);
        let stats = Arc::new(RecordStats::default());
        let (queue, rx) = Queue::new(QUEUE_BYTES, Arc::clone(&stats));
        let counting = Arc::clone(&stats);
        let samples = queue.clone();
        // The site's root: every key of `keys` lives under it.
        let subscriber = session
            .declare_subscriber(format!("atmas/{}/**", keys.site()))
            .callback(move |sample| {
                if sample.kind() != SampleKind::Put {
                    return;
                }
                bump(&counting.received);
                let len = sample.payload().len();
                // No message of any kind is that long; its bytes are not worth a copy.
                if len > MAX_PAYLOAD_BYTES {
                    bump(&counting.oversized);
                    return;
                }
                samples.offer(len, || Raw {
                    key: sample.key_expr().as_str().to_owned(),
                    bytes: sample.payload().to_bytes().into_owned(),
                    log_ns: now_ns(),
                });
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to the site: {e}"))?;
        let stop = CancellationToken::new();
        let writer = Writer {
            keys,
            session: session.clone(),
            queue,
            file,
            live,
            stats: Arc::clone(&stats),
            translate: Translate::default(),
            asked: HashSet::new(),
        };
        let task = tokio::spawn(writer.run(rx, stop.clone()));
        Ok(Self {
            stop,
            task,
            subscriber,
            stats,
            port,
        })
    }

    /// The live view's port, when serving one.
    pub(crate) fn foxglove_port(&self) -> Option<u16> {
        self.port
    }

    /// The counts so far.
    pub(crate) fn stats(&self) -> Arc<RecordStats> {
        Arc::clone(&self.stats)
    }

    /// Stops listening, writes what is queued, closes the file and the live view.
    pub(crate) async fn finish(self) -> anyhow::Result<Arc<RecordStats>> {
        if let Err(e) = self.subscriber.undeclare().await {
            tracing::warn!("undeclaring the recorder's subscriber: {e}");
        }
        self.stop.cancel();
        self.task.await.context("recorder task")??;
        Ok(self.stats)
    }
}

/// The task that owns the outputs.
struct Writer {
    keys: Keys,
    session: Session,
    queue: Queue,
    file: Option<McapOut>,
    live: Option<Live>,
    stats: Arc<RecordStats>,
    translate: Translate,
    /// Robots whose scene was asked for.
    asked: HashSet<String>,
}

impl Writer {
    async fn run(
        mut self,
        mut rx: mpsc::Receiver<Raw>,
        stop: CancellationToken,
    ) -> anyhow::Result<()> {
        let result = loop {
            tokio::select! {
                () = stop.cancelled() => break Ok(()),
                Some(raw) = rx.recv() => if let Err(e) = self.write(raw) { break Err(e) },
            }
        };
        // Written before the stop are in the queue still.
        let result = result.and_then(|()| {
            while let Ok(raw) = rx.try_recv() {
                self.write(raw)?;
            }
            Ok(())
        });
        let closed = match self.file.take() {
            Some(file) => file.finish(),
            None => Ok(()),
        };
        if let Some(live) = self.live.take() {
            live.server.stop().wait().await;
        }
        result.and(closed)
    }

    /// Writes `raw`, then gives its room in the queue back: its bytes are gone with it.
    fn write(&mut self, raw: Raw) -> anyhow::Result<()> {
        let len = raw.bytes.len();
        let written = self.write_one(raw);
        self.queue.release(len);
        written
    }

    fn write_one(&mut self, raw: Raw) -> anyhow::Result<()> {
        if let Some(robot) = self.keys.robot_of(&raw.key)
            && !self.asked.contains(robot)
        {
            self.asked.insert(robot.to_owned());
            self.ask_scene(robot);
        }
        let converted = self.translate.convert(&raw, &self.stats);
        if let Some(file) = &mut self.file {
            file.raw(&raw, converted.stamp_ns.unwrap_or(raw.log_ns))?;
            bump(&self.stats.raw);
        }
        for out in &converted.out {
            if let Some(file) = &mut self.file {
                file.foxglove(out, raw.log_ns)?;
            }
            if let Some(live) = &mut self.live {
                live.log(out, raw.log_ns)?;
            }
            bump(&self.stats.foxglove);
        }
        Ok(())
    }

    /// The edge publishes its scene when it changes; a recorder that joins later asks for it.
    fn ask_scene(&self, robot: &str) {
        let key = self.keys.robot(robot, Topic::Scene);
        let (session, queue) = (self.session.clone(), self.queue.clone());
        tokio::spawn(async move {
            let reply = bus::query::<SceneRequest, Scene>(
                &session,
                &key,
                &SceneRequest {},
                Duration::from_secs(2),
            )
            .await;
            // Re-encoding gives the bytes the edge sent: postcard's encoding is canonical.
            if let Ok(bytes) = reply.and_then(|scene| wire::encode(&scene)) {
                queue.offer(bytes.len(), || Raw {
                    key,
                    bytes,
                    log_ns: now_ns(),
                });
            }
        });
    }
}

/// One translated message.
#[derive(Debug)]
struct Out {
    topic: String,
    schema: Schema,
    encoding: String,
    data: Vec<u8>,
    publish_ns: u64,
}

fn protobuf<T: Encode>(topic: String, msg: &T, publish_ns: u64) -> Option<Out> {
    let mut data = Vec::with_capacity(msg.encoded_len().unwrap_or(256));
    msg.encode(&mut data).ok()?;
    Some(Out {
        topic,
        schema: T::get_schema()?,
        encoding: T::get_message_encoding(),
        data,
        publish_ns,
    })
}

fn json(topic: String, schema: Schema, value: &serde_json::Value, publish_ns: u64) -> Option<Out> {
    Some(Out {
        topic,
        schema,
        encoding: "json".into(),
        data: serde_json::to_vec(value).ok()?,
        publish_ns,
    })
}

/// What one sample became.
#[derive(Debug, Default)]
struct Converted {
    /// The message's own time, where it carries one.
    stamp_ns: Option<u64>,
    out: Vec<Out>,
}

/// The state the translation keeps per robot: the latest plan, when markers were last drawn.
#[derive(Debug, Default)]
struct Translate {
    plans: HashMap<String, Plan>,
    markers_ns: HashMap<String, u64>,
}

impl Translate {
    fn convert(&mut self, raw: &Raw, stats: &RecordStats) -> Converted {
        let [version, kind, ..] = raw.bytes[..] else {
            bump(&stats.malformed);
            return Converted::default();
        };
        if version != WIRE_VERSION {
            bump(&stats.malformed);
            return Converted::default();
        }
        let bytes = &raw.bytes[..];
        let result = match kind {
            RobotState::KIND => decode(bytes).map(|m| {
                bump(&stats.state);
                self.state(&m)
            }),
            CameraFrame::KIND => decode(bytes).map(|m| {
                bump(&stats.camera);
                camera(&m)
            }),
            IntentUpdate::KIND => decode(bytes).map(|m| {
                bump(&stats.intent);
                intent(&m, raw.log_ns)
            }),
            Scene::KIND => decode(bytes).map(|m| {
                bump(&stats.scene);
                scene(&m, raw.log_ns)
            }),
            Plan::KIND => decode(bytes).map(|m| {
                bump(&stats.plan);
                self.plan(m, raw.log_ns)
            }),
            TrialResult::KIND => decode(bytes).map(|m| {
                bump(&stats.trial);
                trial(&m, raw.log_ns)
            }),
            TeleopCommand::KIND => decode::<TeleopCommand>(bytes).map(|m| stamped(m.stamp_ns)),
            AutonomyRequest::KIND => decode::<AutonomyRequest>(bytes).map(|m| stamped(m.stamp_ns)),
            NodeHealth::KIND => decode::<NodeHealth>(bytes).map(|m| stamped(m.stamp_ns)),
            _ => Ok(Converted::default()),
        };
        result.unwrap_or_else(|e| {
            tracing::debug!("recorder: {}: {e}", raw.key);
            bump(&stats.malformed);
            Converted::default()
        })
    }

    fn state(&mut self, s: &RobotState) -> Converted {
        let mut out = Vec::new();
        let tf = fg::FrameTransform {
            timestamp: Some(timestamp(s.stamp_ns)),
            parent_frame_id: base_frame(&s.robot),
            child_frame_id: format!("{}/tool", s.robot),
            translation: Some(vector(s.ee.position)),
            rotation: Some(quaternion(s.ee.orientation)),
        };
        out.extend(protobuf("/tf".into(), &tf, s.stamp_ns));
        let last = self.markers_ns.entry(s.robot.clone()).or_insert(0);
        if s.stamp_ns.saturating_sub(*last) >= MARKER_PERIOD_NS {
            *last = s.stamp_ns;
            let mut entities = vec![entity(&s.robot, "tool", s.stamp_ns, |e| {
                e.spheres.push(fg::SpherePrimitive {
                    pose: Some(pose_at(s.ee.position)),
                    size: Some(vector([0.04; 3])),
                    color: Some(color(0.95, 0.6, 0.1, 0.9)),
                });
            })];
            if let Some(plan) = self.plans.get(&s.robot) {
                entities.push(plan_entity(plan, s.stamp_ns));
            }
            let update = fg::SceneUpdate {
                deletions: vec![],
                entities,
            };
            out.extend(protobuf(markers_topic(&s.robot), &update, s.stamp_ns));
        }
        Converted {
            stamp_ns: Some(s.stamp_ns),
            out,
        }
    }

    fn plan(&mut self, plan: Plan, log_ns: u64) -> Converted {
        let update = fg::SceneUpdate {
            deletions: vec![],
            entities: vec![plan_entity(&plan, log_ns)],
        };
        let out = protobuf(markers_topic(&plan.robot), &update, log_ns);
        self.plans.insert(plan.robot.clone(), plan);
        Converted {
            stamp_ns: None,
            out: out.into_iter().collect(),
        }
    }
}

fn decode<M: Message>(bytes: &[u8]) -> Result<M, atmas_proto::Error> {
    wire::decode(bytes)
}

fn stamped(stamp_ns: u64) -> Converted {
    Converted {
        stamp_ns: Some(stamp_ns),
        out: vec![],
    }
}

fn camera(f: &CameraFrame) -> Converted {
    let eye = match f.eye {
        Eye::Left => "left",
        Eye::Right => "right",
    };
    // Foxglove shows compressed images only; raw RGB frames stay on the raw channel.
    let out = match f.encoding {
        Encoding::Jpeg => protobuf(
            format!("/{}/camera/{eye}", f.robot),
            &fg::CompressedImage {
                timestamp: Some(timestamp(f.stamp_ns)),
                frame_id: format!("{}/camera_{eye}", f.robot),
                data: f.data.clone().into(),
                format: "jpeg".into(),
            },
            f.stamp_ns,
        ),
        Encoding::Rgb8 => None,
    };
    Converted {
        stamp_ns: Some(f.stamp_ns),
        out: out.into_iter().collect(),
    }
}

fn scene(s: &Scene, log_ns: u64) -> Converted {
    let cube = |center: [f64; 3], size: [f64; 3], c: fg::Color| fg::CubePrimitive {
        pose: Some(pose_at(center)),
        size: Some(vector(size)),
        color: Some(c),
    };
    let twice = |h: [f64; 3]| h.map(|x| 2.0 * x);
    let shelf = entity(&s.robot, "shelf", log_ns, |e| {
        e.cubes.extend(
            s.shelf
                .iter()
                .map(|c| cube(c.center, twice(c.half_extents), color(0.55, 0.4, 0.25, 1.0))),
        );
    });
    let items = entity(&s.robot, "items", log_ns, |e| {
        for g in &s.goals {
            e.cubes.push(fg::CubePrimitive {
                pose: Some(pose(g.pose.position, g.pose.orientation)),
                size: Some(vector(g.size)),
                color: Some(color(0.2, 0.5, 0.9, 1.0)),
            });
            e.texts.push(fg::TextPrimitive {
                pose: Some(pose_at([
                    g.pose.position[0],
                    g.pose.position[1],
                    g.pose.position[2] + g.size[2] * 0.5 + 0.03,
                ])),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Some(color(1.0, 1.0, 1.0, 1.0)),
                text: format!("{} {}", g.id, g.name),
            });
        }
    });
    let bin = entity(&s.robot, "bin", log_ns, |e| {
        e.cubes.push(cube(
            s.bin.center,
            twice(s.bin.half_extents),
            color(0.3, 0.3, 0.3, 0.6),
        ));
    });
    let mut out: Vec<Out> = protobuf(
        format!("/{}/scene", s.robot),
        &fg::SceneUpdate {
            deletions: vec![],
            entities: vec![shelf, items, bin],
        },
        log_ns,
    )
    .into_iter()
    .collect();
    // The cameras' frames, so a 3D panel can place the images.
    let cam = &s.camera;
    let left = fg::FrameTransform {
        timestamp: Some(timestamp(log_ns)),
        parent_frame_id: base_frame(&s.robot),
        child_frame_id: format!("{}/camera_left", s.robot),
        translation: Some(vector(cam.pose.position)),
        rotation: Some(quaternion(cam.pose.orientation)),
    };
    let right = fg::FrameTransform {
        timestamp: Some(timestamp(log_ns)),
        parent_frame_id: format!("{}/camera_left", s.robot),
        child_frame_id: format!("{}/camera_right", s.robot),
        translation: Some(vector([cam.baseline_m, 0.0, 0.0])),
        rotation: Some(quaternion([0.0, 0.0, 0.0, 1.0])),
    };
    out.extend(protobuf("/tf".into(), &left, log_ns));
    out.extend(protobuf("/tf".into(), &right, log_ns));
    Converted {
        stamp_ns: None,
        out,
    }
}

fn plan_entity(plan: &Plan, stamp_ns: u64) -> fg::SceneEntity {
    entity(&plan.robot, "plan", stamp_ns, |e| {
        e.lines.push(fg::LinePrimitive {
            r#type: fg::line_primitive::Type::LineStrip as i32,
            pose: Some(pose_at([0.0; 3])),
            thickness: 4.0,
            scale_invariant: true,
            points: (0..=16)
                .map(|i| point(plan.segment.position_at_phase(f64::from(i) / 16.0)))
                .collect(),
            color: Some(color(0.1, 0.9, 0.3, 1.0)),
            colors: vec![],
            indices: vec![],
        });
    })
}

fn intent(i: &IntentUpdate, log_ns: u64) -> Converted {
    let probability: serde_json::Map<String, serde_json::Value> = i
        .beliefs
        .iter()
        .map(|b| (format!("goal_{}", b.goal), b.probability.into()))
        .collect();
    let mut value = serde_json::json!({
        "robot": i.robot,
        "seq": i.seq,
        "state_seq": i.state_seq,
        "state_stamp_ns": i.state_stamp_ns,
        "library_version": i.library_version,
        "predicted": i.predicted,
        "confidence": i.confidence,
        "probability": probability,
        "beliefs": i.beliefs.iter().map(|b| serde_json::json!({
            "goal": b.goal, "probability": b.probability, "cost": b.cost,
        })).collect::<Vec<_>>(),
    });
    drop_nulls(&mut value);
    let out = json(
        format!("/{}/intent", i.robot),
        json_schema("atmas.IntentUpdate", INTENT_SCHEMA),
        &value,
        log_ns,
    );
    Converted {
        stamp_ns: None,
        out: out.into_iter().collect(),
    }
}

fn trial(t: &TrialResult, log_ns: u64) -> Converted {
    let out = serde_json::to_value(t).ok().and_then(|mut value| {
        drop_nulls(&mut value);
        json(
            "/trials".into(),
            json_schema("atmas.TrialResult", TRIAL_SCHEMA),
            &value,
            log_ns,
        )
    });
    Converted {
        stamp_ns: None,
        out: out.into_iter().collect(),
    }
}

/// Foxglove reads a JSON schema into the fields its panels offer, and refuses the whole channel
/// at a type it does not know, such as `"null"` or a list of types: a field with no value is left
/// out instead.
fn drop_nulls(value: &mut serde_json::Value) {
    if let serde_json::Value::Object(map) = value {
        map.retain(|_, v| !v.is_null());
    }
}

// Foxglove also needs every object's `properties`, even where the keys vary
// (`additionalProperties` alone makes it refuse the channel).
const INTENT_SCHEMA: &str = r#"{
  "title": "atmas.IntentUpdate",
  "description": "The cloud's goal posterior for one robot; probability is keyed goal_<id>",
  "type": "object",
  "properties": {
    "robot": {"type": "string"},
    "seq": {"type": "integer"},
    "state_seq": {"type": "integer"},
    "state_stamp_ns": {"type": "integer"},
    "library_version": {"type": "integer"},
    "predicted": {"type": "integer", "description": "absent while no goal is predicted"},
    "confidence": {"type": "number"},
    "probability": {"type": "object", "properties": {}, "additionalProperties": {"type": "number"}},
    "beliefs": {"type": "array", "items": {"type": "object", "properties": {
      "goal": {"type": "integer"}, "probability": {"type": "number"}, "cost": {"type": "number"}
    }}}
  }
}"#;

const TRIAL_SCHEMA: &str = r#"{
  "title": "atmas.TrialResult",
  "description": "One finished study trial",
  "type": "object",
  "properties": {
    "operator": {"type": "string"},
    "robot": {"type": "string"},
    "trial": {"type": "integer"},
    "method": {"type": "string", "enum": ["ftw", "ftm", "va"]},
    "target": {"type": "integer"},
    "target_name": {"type": "string"},
    "duration_s": {"type": "number"},
    "collisions": {"type": "integer"},
    "success": {"type": "boolean"},
    "predicted_at_half": {"type": "boolean", "description": "absent when no prediction had arrived by half the reach"},
    "changed_mind": {"type": "boolean"},
    "autonomous": {"type": "boolean"}
  }
}"#;

fn json_schema(name: &str, text: &'static str) -> Schema {
    Schema::new(name, "jsonschema", text.as_bytes())
}

fn base_frame(robot: &str) -> String {
    format!("{robot}/base")
}

fn markers_topic(robot: &str) -> String {
    format!("/{robot}/markers")
}

fn entity(
    robot: &str,
    id: &str,
    stamp_ns: u64,
    fill: impl FnOnce(&mut fg::SceneEntity),
) -> fg::SceneEntity {
    let mut e = fg::SceneEntity {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: base_frame(robot),
        id: id.into(),
        ..fg::SceneEntity::default()
    };
    fill(&mut e);
    e
}

fn timestamp(ns: u64) -> fg::Timestamp {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    // Below 10⁹, so it fits.
    let nsec = (ns % 1_000_000_000) as u32;
    fg::Timestamp::new(sec, nsec)
}

fn vector([x, y, z]: [f64; 3]) -> fg::Vector3 {
    fg::Vector3 { x, y, z }
}

fn point([x, y, z]: [f64; 3]) -> fg::Point3 {
    fg::Point3 { x, y, z }
}

fn quaternion([x, y, z, w]: [f64; 4]) -> fg::Quaternion {
    fg::Quaternion { x, y, z, w }
}

fn pose(position: [f64; 3], orientation: [f64; 4]) -> fg::Pose {
    fg::Pose {
        position: Some(vector(position)),
        orientation: Some(quaternion(orientation)),
    }
}

fn pose_at(position: [f64; 3]) -> fg::Pose {
    pose(position, [0.0, 0.0, 0.0, 1.0])
}

fn color(r: f64, g: f64, b: f64, a: f64) -> fg::Color {
    fg::Color { r, g, b, a }
}

/// The name of a message kind, for the raw channels' schemas.
fn kind_name(kind: u8) -> Option<&'static str> {
    macro_rules! names {
        ($($t:ident),* $(,)?) => {
            match kind {
                $(k if k == <atmas_proto::msg::$t as Message>::KIND => Some(<atmas_proto::msg::$t as Message>::NAME),)*
                _ => None,
            }
        };
    }
    names!(
        RobotState,
        TeleopCommand,
        AutonomyRequest,
        IntentUpdate,
        Plan,
        Scene,
        CameraFrame,
        Demonstration,
        MotionLibrary,
        NodeHealth,
        TrialResult,
        Heartbeat,
        EdgePath,
    )
}

/// The MCAP file.
struct McapOut {
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    sequence: HashMap<u16, u32>,
}

impl McapOut {
    fn create(path: &Path) -> anyhow::Result<Self> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        // JPEG frames are most of the bytes and do not compress: chunks stay uncompressed.
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .create(BufWriter::new(file))
            .with_context(|| format!("starting {}", path.display()))?;
        Ok(Self {
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: HashMap::new(),
        })
    }

    fn schema(&mut self, name: &str, encoding: &str, data: &[u8]) -> anyhow::Result<u16> {
        if let Some(&id) = self.schemas.get(name) {
            return Ok(id);
        }
        let id = self.writer.add_schema(name, encoding, data)?;
        self.schemas.insert(name.to_owned(), id);
        Ok(id)
    }

    fn channel(
        &mut self,
        topic: &str,
        schema: u16,
        encoding: &str,
        metadata: &[(&str, String)],
    ) -> anyhow::Result<u16> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let metadata = metadata
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect();
        let id = self
            .writer
            .add_channel(schema, topic, encoding, &metadata)?;
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    fn message(
        &mut self,
        channel: u16,
        log_ns: u64,
        publish_ns: u64,
        data: &[u8],
    ) -> anyhow::Result<()> {
        let sequence = self.sequence.entry(channel).or_insert(0);
        *sequence = sequence.wrapping_add(1);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: *sequence,
                log_time: log_ns,
                publish_time: publish_ns,
            },
            data,
        )?;
        Ok(())
    }

    fn raw(&mut self, raw: &Raw, publish_ns: u64) -> anyhow::Result<()> {
        let channel = match self.channels.get(&raw.key) {
            Some(&id) => id,
            None => {
                // A key carries one message type: the first sample names the channel's schema.
                let name = match raw.bytes[..] {
                    [v, k, ..] => kind_name(k).map_or_else(
                        || format!("atmas.wire.v{v}.kind{k}"),
                        |n| format!("atmas.wire.v{v}.{n}"),
                    ),
                    _ => "atmas.wire.unknown".to_owned(),
                };
                let text = format!(
                    "ATMAS wire format (atmas_proto::wire): [version, kind, postcard body]; \
                     this build writes version {WIRE_VERSION}. Schema {name}."
                );
                let schema = self.schema(&name, RAW_ENCODING, text.as_bytes())?;
                self.channel(
                    &raw.key,
                    schema,
                    RAW_ENCODING,
                    &[("wire_version", WIRE_VERSION.to_string())],
                )?
            }
        };
        self.message(channel, raw.log_ns, publish_ns, &raw.bytes)
    }

    fn foxglove(&mut self, out: &Out, log_ns: u64) -> anyhow::Result<()> {
        let channel = match self.channels.get(&out.topic) {
            Some(&id) => id,
            None => {
                let schema =
                    self.schema(&out.schema.name, &out.schema.encoding, &out.schema.data)?;
                self.channel(&out.topic, schema, &out.encoding, &[])?
            }
        };
        self.message(channel, log_ns, out.publish_ns, &out.data)
    }

    fn finish(mut self) -> anyhow::Result<()> {
        self.writer.finish().context("finishing the MCAP file")?;
        let mut file = self.writer.into_inner();
        file.flush().context("writing the MCAP file")?;
        Ok(())
    }
}

/// The Foxglove live view.
struct Live {
    context: Arc<foxglove::Context>,
    server: foxglove::WebSocketServerHandle,
    channels: HashMap<String, Arc<foxglove::RawChannel>>,
    port: u16,
}

impl Live {
    async fn start(port: u16) -> anyhow::Result<Self> {
        let context = foxglove::Context::new();
        let server = context
            .websocket_server()
            .name("atmas")
            .bind("127.0.0.1", port)
            .start()
            .await
            .with_context(|| format!("starting the Foxglove server on 127.0.0.1:{port}"))?;
        let port = server.port();
        Ok(Self {
            context,
            server,
            channels: HashMap::new(),
            port,
        })
    }

    fn log(&mut self, out: &Out, log_ns: u64) -> anyhow::Result<()> {
        let channel = match self.channels.get(&out.topic) {
            Some(c) => c,
            None => {
                let c = self
                    .context
                    .channel_builder(out.topic.clone())
                    .message_encoding(out.encoding.clone())
                    .schema(out.schema.clone())
                    .build_raw()
                    .with_context(|| format!("Foxglove channel {}", out.topic))?;
                self.channels.entry(out.topic.clone()).or_insert(c)
            }
        };
        channel.log_with_meta(&out.data, foxglove::PartialMetadata::with_log_time(log_ns));
        Ok(())
    }
}

/// `atmas record`: records a running system.
#[derive(Debug, clap::Args)]
pub(crate) struct RecordArgs {
    /// The MCAP file to write.
    #[arg(long, required_unless_present = "foxglove")]
    out: Option<PathBuf>,
    /// TOML config file: its `[zenoh]` table (as the operator's) and `[operator] site`.
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Stop after this many seconds (default: at Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
    /// Also serve the Foxglove channels live on this loopback port (0: any free port).
    #[arg(long)]
    foxglove: Option<u16>,
}

/// Runs `atmas record`: one JSON line of counts a second, and the totals at the end.
pub(crate) async fn run(args: RecordArgs) -> anyhow::Result<()> {
    let file = ConfigFile::load(args.config.as_deref())?;
    let session = bus::open(&file.zenoh(NodeKind::Operator))
        .await
        .context("opening the zenoh session")?;
    let options = RecordOptions {
        out: args.out,
        foxglove: args.foxglove,
    };
    let recorder = Recorder::start(&session, &file.operator.site, &options).await?;
    if let Some(port) = recorder.foxglove_port() {
        println!("foxglove live view: ws://127.0.0.1:{port}");
    }
    let stats = recorder.stats();
    let started = Instant::now();
    let limit = args
        .seconds
        .filter(|s| s.is_finite() && *s >= 0.0)
        .map(Duration::from_secs_f64);
    let deadline = async {
        match limit {
            Some(d) => tokio::time::sleep(d).await,
            None => std::future::pending().await,
        }
    };
    let progress = async {
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        tick.tick().await;
        loop {
            tick.tick().await;
            println!(
                "{}",
                serde_json::json!({ "t_s": started.elapsed().as_secs_f64(), "recorded": stats.to_json() })
            );
        }
    };
    tokio::select! {
        () = crate::stop_signal() => {}
        () = deadline => {}
        () = progress => {}
    }
    let result = recorder.finish().await;
    bus::close(&session, crate::CLOSE_TIMEOUT).await;
    let stats = result?;
    println!(
        "{}",
        serde_json::json!({ "t_s": started.elapsed().as_secs_f64(), "done": stats.to_json() })
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use atmas_proto::minjerk::MinJerk;
    use foxglove::Decode;

    use super::*;

    fn raw(len: usize) -> Raw {
        Raw {
            key: "atmas/s/x".into(),
            bytes: vec![7; len],
            log_ns: 0,
        }
    }

    /// What translating `msg`, logged at `log_ns`, gives, and the counts it leaves.
    fn translate<M: Message>(
        t: &mut Translate,
        msg: &M,
        log_ns: u64,
    ) -> (Converted, serde_json::Value) {
        let stats = RecordStats::default();
        let raw = Raw {
            key: "atmas/s/robot/panda-1/x".into(),
            bytes: wire::encode(msg).expect("a valid message encodes"),
            log_ns,
        };
        let converted = t.convert(&raw, &stats);
        (converted, stats.to_json())
    }

    fn topics(c: &Converted) -> Vec<&str> {
        c.out.iter().map(|o| o.topic.as_str()).collect()
    }

    fn json_of(out: &Out) -> serde_json::Value {
        assert_eq!(
            (out.encoding.as_str(), out.schema.encoding.as_str()),
            ("json", "jsonschema")
        );
        serde_json::from_slice(&out.data).expect("JSON")
    }

    const AT_5S: u64 = 5_000_000_000;

    #[test]
    fn a_state_is_the_tool_transform_and_its_markers_at_most_thirty_times_a_second() {
        let mut t = Translate::default();
        let state = |seq, stamp_ns| {
            atmas_testkit::robot_state("panda-1")
                .seq(seq)
                .stamp_ns(stamp_ns)
                .ee_at([0.4, -0.1, 0.5])
                .build()
        };
        let (c, stats) = translate(&mut t, &state(1, AT_5S + 250), 7);
        assert_eq!(stats["state"], 1);
        assert_eq!(c.stamp_ns, Some(AT_5S + 250));
        assert_eq!(topics(&c), ["/tf", "/panda-1/markers"]);
        let out = &c.out[0];
        assert_eq!(out.schema.name, "foxglove.FrameTransform");
        assert_eq!(out.encoding, "protobuf");
        assert_eq!(
            out.publish_ns,
            AT_5S + 250,
            "published at the state's own time"
        );
        let tf = fg::FrameTransform::decode(&out.data[..]).expect("a transform");
        assert_eq!(tf.timestamp, Some(fg::Timestamp::new(5, 250)));
        assert_eq!(tf.parent_frame_id, "panda-1/base");
        assert_eq!(tf.child_frame_id, "panda-1/tool");
        assert_eq!(tf.translation, Some(vector([0.4, -0.1, 0.5])));
        assert_eq!(tf.rotation, Some(quaternion([0.0, 0.0, 0.0, 1.0])));
        let update = fg::SceneUpdate::decode(&c.out[1].data[..]).expect("a scene update");
        assert_eq!(c.out[1].schema.name, "foxglove.SceneUpdate");
        let [tool] = &update.entities[..] else {
            panic!("the tool alone while there is no plan: {update:?}");
        };
        assert_eq!(
            (tool.id.as_str(), tool.frame_id.as_str()),
            ("tool", "panda-1/base")
        );
        assert_eq!(tool.spheres.len(), 1);
        assert_eq!(tool.spheres[0].pose, Some(pose_at([0.4, -0.1, 0.5])));

        // Sooner than a 30 Hz frame later only the transform moves.
        let soon = state(2, AT_5S + 250 + MARKER_PERIOD_NS - 1);
        assert_eq!(topics(&translate(&mut t, &soon, 8).0), ["/tf"]);
        let later = state(3, AT_5S + 250 + MARKER_PERIOD_NS);
        assert_eq!(
            topics(&translate(&mut t, &later, 9).0),
            ["/tf", "/panda-1/markers"]
        );
    }

    #[test]
    fn a_plan_is_a_line_on_the_markers_and_stays_with_the_robot_s_later_markers() {
        let mut t = Translate::default();
        let plan = Plan {
            robot: "panda-1".into(),
            seq: 1,
            goal: 2,
            library_version: 3,
            segment: MinJerk {
                start: [0.25, 0.0, 0.5],
                end: [0.5, 0.125, 0.25],
                duration_s: 2.0,
                start_ns: AT_5S,
            },
        };
        let (c, stats) = translate(&mut t, &plan, AT_5S + 9);
        assert_eq!(stats["plan"], 1);
        assert_eq!(c.stamp_ns, None, "a plan has no stamp of its own");
        assert_eq!(topics(&c), ["/panda-1/markers"]);
        assert_eq!(c.out[0].publish_ns, AT_5S + 9);
        let update = fg::SceneUpdate::decode(&c.out[0].data[..]).expect("a scene update");
        let [line_entity] = &update.entities[..] else {
            panic!("one entity: {update:?}");
        };
        assert_eq!(line_entity.id, "plan");
        assert_eq!(line_entity.timestamp, Some(fg::Timestamp::new(5, 9)));
        let [line] = &line_entity.lines[..] else {
            panic!("one line: {line_entity:?}");
        };
        assert_eq!(line.r#type, fg::line_primitive::Type::LineStrip as i32);
        assert_eq!(line.points.len(), 17);
        assert_eq!(line.points[0], point([0.25, 0.0, 0.5]));
        assert_eq!(line.points[16], point([0.5, 0.125, 0.25]));

        let state = atmas_testkit::robot_state("panda-1")
            .stamp_ns(AT_5S)
            .build();
        let (c, _) = translate(&mut t, &state, AT_5S);
        let update = fg::SceneUpdate::decode(&c.out[1].data[..]).expect("a scene update");
        let ids: Vec<&str> = update.entities.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ids, ["tool", "plan"]);
    }

    #[test]
    fn a_jpeg_frame_is_a_compressed_image_and_a_raw_one_stays_raw() {
        let mut t = Translate::default();
        let frame = CameraFrame {
            robot: "panda-1".into(),
            eye: Eye::Right,
            seq: 4,
            stamp_ns: AT_5S + 1,
            encoding: Encoding::Jpeg,
            width: 2,
            height: 1,
            data: vec![0xff, 0xd8, 0xff, 0xd9],
        };
        let (c, stats) = translate(&mut t, &frame, 3);
        assert_eq!(stats["camera"], 1);
        assert_eq!(c.stamp_ns, Some(AT_5S + 1));
        assert_eq!(topics(&c), ["/panda-1/camera/right"]);
        assert_eq!(c.out[0].schema.name, "foxglove.CompressedImage");
        let image = fg::CompressedImage::decode(&c.out[0].data[..]).expect("an image");
        assert_eq!(image.timestamp, Some(fg::Timestamp::new(5, 1)));
        assert_eq!(image.frame_id, "panda-1/camera_right");
        assert_eq!(image.format, "jpeg");
        assert_eq!(&image.data[..], &frame.data[..]);

        let rgb = CameraFrame {
            encoding: Encoding::Rgb8,
            data: vec![0; 6],
            ..frame
        };
        let (c, stats) = translate(&mut t, &rgb, 3);
        assert_eq!(stats["camera"], 1);
        assert!(c.out.is_empty(), "Foxglove shows compressed images only");
        assert_eq!(c.stamp_ns, Some(AT_5S + 1));
    }

    #[test]
    fn an_intent_is_json_keyed_by_goal_without_nulls() {
        let mut t = Translate::default();
        let intent = IntentUpdate {
            robot: "panda-1".into(),
            seq: 8,
            state_seq: 7,
            state_stamp_ns: 6,
            library_version: 2,
            beliefs: vec![
                atmas_proto::msg::GoalBelief {
                    goal: 1,
                    probability: 0.75,
                    cost: 0.5,
                },
                atmas_proto::msg::GoalBelief {
                    goal: 3,
                    probability: 0.25,
                    cost: 1.5,
                },
            ],
            predicted: None,
            confidence: 0.5,
        };
        let (c, stats) = translate(&mut t, &intent, AT_5S);
        assert_eq!(stats["intent"], 1);
        assert_eq!(topics(&c), ["/panda-1/intent"]);
        assert_eq!(c.out[0].schema.name, "atmas.IntentUpdate");
        assert_eq!(c.out[0].publish_ns, AT_5S);
        let schema: serde_json::Value =
            serde_json::from_slice(&c.out[0].schema.data).expect("the schema is JSON");
        assert_eq!(schema["title"], "atmas.IntentUpdate");
        assert_eq!(
            json_of(&c.out[0]),
            serde_json::json!({
                "robot": "panda-1",
                "seq": 8,
                "state_seq": 7,
                "state_stamp_ns": 6,
                "library_version": 2,
                "confidence": 0.5,
                "probability": {"goal_1": 0.75, "goal_3": 0.25},
                "beliefs": [
                    {"goal": 1, "probability": 0.75, "cost": 0.5},
                    {"goal": 3, "probability": 0.25, "cost": 1.5},
                ],
            }),
            "no `predicted` while none is"
        );
        let predicted = IntentUpdate {
            predicted: Some(1),
            ..intent
        };
        assert_eq!(
            json_of(&translate(&mut t, &predicted, 0).0.out[0])["predicted"],
            1
        );
    }

    #[test]
    fn a_trial_is_json_on_one_topic_for_every_robot() {
        let mut t = Translate::default();
        let trial = TrialResult {
            operator: "operator-1".into(),
            robot: "panda-1".into(),
            trial: 2,
            method: atmas_proto::msg::Method::Va,
            target: 3,
            target_name: "bottle".into(),
            duration_s: 4.5,
            collisions: 1,
            success: true,
            predicted_at_half: None,
            changed_mind: false,
            autonomous: true,
        };
        let (c, stats) = translate(&mut t, &trial, AT_5S);
        assert_eq!(stats["trial"], 1);
        assert_eq!(topics(&c), ["/trials"]);
        assert_eq!(c.out[0].schema.name, "atmas.TrialResult");
        assert_eq!(
            json_of(&c.out[0]),
            serde_json::json!({
                "operator": "operator-1",
                "robot": "panda-1",
                "trial": 2,
                "method": "va",
                "target": 3,
                "target_name": "bottle",
                "duration_s": 4.5,
                "collisions": 1,
                "success": true,
                "changed_mind": false,
                "autonomous": true,
            })
        );
    }

    #[test]
    fn a_scene_is_the_shelf_the_items_the_bin_and_the_camera_frames() {
        let mut t = Translate::default();
        let goals = atmas_proto::layout::shelf_goals();
        let camera = atmas_proto::layout::default_camera();
        let cuboid = |center: [f64; 3]| atmas_proto::msg::Cuboid {
            center,
            half_extents: [0.1, 0.2, 0.3],
        };
        let scene = Scene {
            robot: "panda-1".into(),
            goals: goals.clone(),
            shelf: vec![cuboid([0.5, 0.0, 0.1])],
            bin: cuboid([0.0, 0.4, 0.0]),
            camera,
        };
        let (c, stats) = translate(&mut t, &scene, AT_5S);
        assert_eq!(stats["scene"], 1);
        assert_eq!(topics(&c), ["/panda-1/scene", "/tf", "/tf"]);
        let update = fg::SceneUpdate::decode(&c.out[0].data[..]).expect("a scene update");
        let ids: Vec<&str> = update.entities.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ids, ["shelf", "items", "bin"]);
        let shelf = &update.entities[0].cubes[0];
        assert_eq!(shelf.pose, Some(pose_at([0.5, 0.0, 0.1])));
        assert_eq!(shelf.size, Some(vector([0.2, 0.4, 0.6])), "full extents");
        let items = &update.entities[1];
        assert_eq!(
            (items.cubes.len(), items.texts.len()),
            (goals.len(), goals.len())
        );
        let g = &goals[0];
        assert_eq!(
            items.cubes[0].pose,
            Some(pose(g.pose.position, g.pose.orientation))
        );
        assert_eq!(items.cubes[0].size, Some(vector(g.size)));
        assert_eq!(items.texts[0].text, format!("{} {}", g.id, g.name));
        assert_eq!(
            update.entities[2].cubes[0].pose,
            Some(pose_at([0.0, 0.4, 0.0]))
        );
        let left = fg::FrameTransform::decode(&c.out[1].data[..]).expect("a transform");
        assert_eq!(
            (left.parent_frame_id.as_str(), left.child_frame_id.as_str()),
            ("panda-1/base", "panda-1/camera_left")
        );
        assert_eq!(left.translation, Some(vector(camera.pose.position)));
        assert_eq!(left.rotation, Some(quaternion(camera.pose.orientation)));
        let right = fg::FrameTransform::decode(&c.out[2].data[..]).expect("a transform");
        assert_eq!(
            (
                right.parent_frame_id.as_str(),
                right.child_frame_id.as_str()
            ),
            ("panda-1/camera_left", "panda-1/camera_right")
        );
        assert_eq!(
            right.translation,
            Some(vector([camera.baseline_m, 0.0, 0.0]))
        );
    }

    #[test]
    fn a_sample_of_another_version_or_broken_is_counted_and_left_out() {
        let mut t = Translate::default();
        let stats = RecordStats::default();
        let state = atmas_testkit::robot_state("panda-1").build();
        let mut bytes = wire::encode(&state).expect("encodes");
        bytes[0] = WIRE_VERSION.wrapping_add(1);
        let sample = |bytes: Vec<u8>| Raw {
            key: "atmas/s/robot/panda-1/state".into(),
            bytes,
            log_ns: 0,
        };
        assert!(t.convert(&sample(bytes), &stats).out.is_empty());
        assert!(
            t.convert(&sample(vec![WIRE_VERSION, RobotState::KIND, 0xff]), &stats)
                .out
                .is_empty()
        );
        assert!(t.convert(&sample(vec![]), &stats).out.is_empty());
        let counts = stats.to_json();
        assert_eq!(
            (counts["malformed"].as_u64(), counts["state"].as_u64()),
            (Some(3), Some(0))
        );
    }

    #[tokio::test]
    async fn the_queue_is_bounded_in_bytes_and_counts_what_it_drops() {
        let stats = Arc::new(RecordStats::default());
        let (queue, mut rx) = Queue::new(1000, Arc::clone(&stats));
        assert!(queue.offer(600, || raw(600)));
        // The writer has not caught up: a second one would pass the bound, and is not even built.
        assert!(!queue.offer(600, || panic!("a dropped sample is not copied")));
        assert!(queue.offer(400, || raw(400)));
        assert!(!queue.offer(1, || raw(1)));
        let counts = stats.to_json();
        assert_eq!(counts["dropped"], 2);
        assert_eq!(counts["dropped_bytes"], 601);
        assert_eq!(counts["queued_bytes_peak"], 1000);

        // Written samples give their room back.
        let first = rx.recv().await.expect("queued");
        queue.release(first.bytes.len());
        assert!(queue.offer(600, || raw(600)));
        assert_eq!(stats.to_json()["dropped"], 2);
        assert_eq!(stats.to_json()["queued_bytes_peak"], 1000);
    }

    #[tokio::test]
    async fn a_full_channel_gives_its_reservation_back() {
        let stats = Arc::new(RecordStats::default());
        let (queue, _rx) = Queue::new(usize::MAX, Arc::clone(&stats));
        for _ in 0..QUEUE {
            assert!(queue.offer(1, || raw(1)));
        }
        assert!(!queue.offer(5, || raw(5)));
        assert_eq!(queue.queued.load(Ordering::Acquire), QUEUE);
        assert_eq!(stats.to_json()["dropped"], 1);
    }
}
