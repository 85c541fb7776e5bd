//! The recorder: every sample of a site, off the bus into the MCAP file and the live view.
//!
//! Zenoh's delivery thread only copies a sample into a queue bounded in count and in bytes; a
//! task of its own translates and writes, so a slow disk drops samples (counted) instead of
//! stalling the bus.

use std::collections::HashSet;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

use atmas_proto::bus;
use atmas_proto::keys::Keys;
use atmas_proto::msg::{MAX_PAYLOAD_BYTES, SceneRequest};
use atmas_proto::time::now_ns;
use atmas_proto::wire;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::sample::SampleKind;

use crate::file::McapFile;
use crate::live::Live;
use crate::translate::Translate;
use crate::{Error, Result};

/// Samples waiting to be written; beyond this a slow disk drops samples (counted) rather than
/// stall Zenoh's delivery thread or grow without bound.
const QUEUE: usize = 8192;
/// Bytes of samples waiting to be written, at most: a few seconds of both eyes' frames at
/// their largest, and a bound on the memory a slow disk or a flood of large payloads can take
/// whatever their count.
const QUEUE_BYTES: usize = 64 * 1024 * 1024;
/// Message encoding of the raw channels: the wire format of `atmas_proto::wire`.
pub const RAW_ENCODING: &str = "atmas-postcard";

/// What to record to and serve on.
#[derive(Debug, Clone, Default)]
pub struct RecordOptions {
    /// The MCAP file to write.
    pub out: Option<PathBuf>,
    /// Serve the Foxglove channels live on this loopback port (0: any free port).
    pub foxglove: Option<u16>,
    /// The web origins whose pages may open the live view besides Foxglove's own app
    /// ([`FOXGLOVE_APP`](crate::FOXGLOVE_APP)); clients that are not browsers send none and
    /// are let in.
    pub foxglove_origins: Vec<String>,
}

impl RecordOptions {
    fn wanted(&self) -> bool {
        self.out.is_some() || self.foxglove.is_some()
    }
}

/// Counts of what the recorder saw and wrote.
#[derive(Debug, Default)]
pub struct RecordStats {
    pub(crate) received: AtomicU64,
    pub(crate) dropped: AtomicU64,
    pub(crate) dropped_bytes: AtomicU64,
    pub(crate) oversized: AtomicU64,
    pub(crate) queued_bytes_peak: AtomicU64,
    pub(crate) raw: AtomicU64,
    pub(crate) foxglove: AtomicU64,
    pub(crate) malformed: AtomicU64,
    pub(crate) state: AtomicU64,
    pub(crate) camera: AtomicU64,
    pub(crate) intent: AtomicU64,
    pub(crate) scene: AtomicU64,
    pub(crate) plan: AtomicU64,
    pub(crate) trial: AtomicU64,
}

impl RecordStats {
    /// The counts as one JSON object.
    pub fn to_json(&self) -> serde_json::Value {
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

pub(crate) fn bump(c: &AtomicU64) {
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
pub(crate) struct Raw {
    pub(crate) key: String,
    pub(crate) bytes: Vec<u8>,
    pub(crate) log_ns: u64,
}

/// A running recorder; [`Recorder::finish`] closes the file.
#[derive(Debug)]
pub struct Recorder {
    stop: CancellationToken,
    task: JoinHandle<Result<()>>,
    subscriber: zenoh::pubsub::Subscriber<()>,
    stats: Arc<RecordStats>,
    port: Option<u16>,
}

impl Recorder {
    /// Starts recording site `site` on `session`; `None` when `options` ask for nothing.
    pub async fn start_if(
        session: &Session,
        site: &str,
        options: &RecordOptions,
    ) -> Result<Option<Self>> {
        if !options.wanted() {
            return Ok(None);
        }
        Self::start(session, site, options).await.map(Some)
    }

    /// Starts recording site `site` on `session`.
    pub async fn start(session: &Session, site: &str, options: &RecordOptions) -> Result<Self> {
        let keys = Keys::new(site)?;
        let file = match &options.out {
            Some(path) => Some(McapFile::create(path)?),
            None => None,
        };
        let live = match options.foxglove {
            Some(port) => {
                let mut origins = vec![crate::FOXGLOVE_APP.to_owned()];
                origins.extend(options.foxglove_origins.iter().cloned());
                Some(Live::start(port, &origins).await?)
            }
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
            .map_err(Error::Subscribe)?;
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
    pub fn foxglove_port(&self) -> Option<u16> {
        self.port
    }

    /// The counts so far.
    pub fn stats(&self) -> Arc<RecordStats> {
        Arc::clone(&self.stats)
    }

    /// Stops listening, writes what is queued, closes the file and the live view.
    pub async fn finish(self) -> Result<Arc<RecordStats>> {
        if let Err(e) = self.subscriber.undeclare().await {
            tracing::warn!("undeclaring the recorder's subscriber: {e}");
        }
        self.stop.cancel();
        self.task.await??;
        Ok(self.stats)
    }
}

/// The task that owns the outputs.
struct Writer {
    keys: Keys,
    session: Session,
    queue: Queue,
    file: Option<McapFile>,
    live: Option<Live>,
    stats: Arc<RecordStats>,
    translate: Translate,
    /// Robots whose scene was asked for.
    asked: HashSet<String>,
}

impl Writer {
    async fn run(mut self, mut rx: mpsc::Receiver<Raw>, stop: CancellationToken) -> Result<()> {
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
    fn write(&mut self, raw: Raw) -> Result<()> {
        let len = raw.bytes.len();
        let written = self.write_one(raw);
        self.queue.release(len);
        written
    }

    fn write_one(&mut self, raw: Raw) -> Result<()> {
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
        let service = self.keys.scene_service(robot);
        let key = service.as_str().to_owned();
        let (session, queue) = (self.session.clone(), self.queue.clone());
        tokio::spawn(async move {
            let reply =
                bus::query(&session, &service, &SceneRequest {}, Duration::from_secs(2)).await;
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

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(len: usize) -> Raw {
        Raw {
            key: "atmas/s/x".into(),
            bytes: vec![7; len],
            log_ns: 0,
        }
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
