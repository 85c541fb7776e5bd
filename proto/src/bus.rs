//! A small typed layer over Zenoh: publishers, subscriptions and query/queryable pairs that
//! speak [`Message`]s.
//!
//! Decoding happens in Zenoh's delivery callback, so a subscription never stops on bad input:
//! a payload that fails to decode or validate is counted in its [`SubscriptionStats`], logged,
//! and dropped, and the next one is delivered as usual. Every receive path checks a payload's
//! length against its kind's [`Message::MAX_BYTES`] first, before its bytes are gathered into
//! one buffer (a large payload arrives in fragments), so an oversized one costs nothing more
//! than Zenoh already spent on it.

use std::marker::PhantomData;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use tokio::sync::mpsc;
use zenoh::Session;
use zenoh::bytes::ZBytes;
use zenoh::key_expr::KeyExpr;
use zenoh::query::Query;

use crate::keys::{Key, Service};
use crate::msg::{NodeKind, Refusal};
use crate::wire::{self, Message};
use crate::{Error, Rejection};

/// Loopback port each node listens on by default, so that nodes started on one machine find one
/// another without multicast.
pub const fn default_port(kind: NodeKind) -> u16 {
    match kind {
        NodeKind::Cloud => 7450,
        NodeKind::Edge => 7448,
        NodeKind::Operator => 7449,
    }
}

/// Largest message a default session reassembles (`transport/link/rx/max_message_size`): the
/// largest valid payload ([`crate::msg::MAX_PAYLOAD_BYTES`]) and room for Zenoh's own headers
/// (key, extensions) to spare, rounded to MiB. Zenoh's default, 1 GiB, would let any peer make
/// a node buffer a gigabyte before a single check runs.
pub const MAX_MESSAGE_SIZE: usize =
    (crate::msg::MAX_PAYLOAD_BYTES + 64 * 1024).div_ceil(1 << 20) * (1 << 20);

/// How a session joins Zenoh: as a peer of the others, a client of a router, or the router.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Connects to the endpoints it is given and listens for others (the single-machine
    /// default).
    #[default]
    Peer,
    /// Reaches everything through the router it connects to, and listens on nothing.
    Client,
    /// Routes for the clients and peers that connect to it.
    Router,
}

impl Mode {
    /// Its name in a Zenoh configuration.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// A session's mutual TLS: the CA the other side's certificate must be signed by, and this
/// side's certificate and key, presented on the links it opens and accepts. Paths in a config
/// file are relative to that file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsFiles {
    /// The CA certificate (PEM) the other side's certificate is checked against.
    pub root_ca_certificate: PathBuf,
    /// This side's certificate (PEM).
    pub certificate: PathBuf,
    /// This side's private key (PEM).
    pub private_key: PathBuf,
}

impl TlsFiles {
    /// The same files, a relative path taken from `dir`.
    pub fn relative_to(&self, dir: &Path) -> Self {
        Self {
            root_ca_certificate: dir.join(&self.root_ca_certificate),
            certificate: dir.join(&self.certificate),
            private_key: dir.join(&self.private_key),
        }
    }
}

/// How a node reaches Zenoh (the `[zenoh]` table of a node config).
///
/// With `config_file` set, that Zenoh JSON5 file is used as it is (client, peer or router mode,
/// endpoints, TLS, access control). Without it, the node joins in `mode` (a peer by default)
/// with multicast scouting off, listening and connecting on the given endpoints, over mutual
/// TLS when `tls` names the files, and reassembles no message larger than
/// [`MAX_MESSAGE_SIZE`].
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohSettings {
    /// A Zenoh configuration file; overrides everything else here.
    pub config_file: Option<PathBuf>,
    /// Peer, client or router.
    pub mode: Mode,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7450`; none for a client.
    pub listen: Vec<String>,
    /// Endpoints to connect to (a peer retries them until they answer).
    pub connect: Vec<String>,
    /// Mutual TLS, for `tls/` and `quic/` endpoints.
    pub tls: Option<TlsFiles>,
}

impl ZenohSettings {
    /// A peer listening on `listen` and connecting to `connect`.
    pub fn peer(listen: Vec<String>, connect: Vec<String>) -> Self {
        Self {
            listen,
            connect,
            ..Self::default()
        }
    }

    /// A Zenoh configuration file, used as it is.
    pub fn file(path: impl Into<PathBuf>) -> Self {
        Self {
            config_file: Some(path.into()),
            ..Self::default()
        }
    }

    /// The single-machine default of node `kind`: listen on its loopback port, connect to the
    /// other two nodes' ports.
    pub fn loopback(kind: NodeKind) -> Self {
        let endpoint = |k: NodeKind| format!("tcp/127.0.0.1:{}", default_port(k));
        let all = [NodeKind::Cloud, NodeKind::Edge, NodeKind::Operator];
        Self::peer(
            vec![endpoint(kind)],
            all.into_iter()
                .filter(|&k| k != kind)
                .map(endpoint)
                .collect(),
        )
    }

    /// The same settings, the files they name taken relative to `dir` (the directory of the
    /// config file that names them).
    pub fn relative_to(&self, dir: &Path) -> Self {
        Self {
            config_file: self.config_file.as_ref().map(|f| dir.join(f)),
            tls: self.tls.as_ref().map(|t| t.relative_to(dir)),
            ..self.clone()
        }
    }

    /// Checks what Zenoh would refuse later or take silently: an empty endpoint, a client
    /// that listens, or one with no router to connect to.
    pub fn validate(&self) -> Result<(), Error> {
        if self.config_file.is_some() {
            return Ok(());
        }
        if self
            .listen
            .iter()
            .chain(&self.connect)
            .any(|e| e.trim().is_empty())
        {
            return Err(Error::Config("an endpoint is empty".into()));
        }
        if self.mode == Mode::Client {
            if !self.listen.is_empty() {
                return Err(Error::Config(format!(
                    "a client listens on nothing, but listen = {:?}",
                    self.listen
                )));
            }
            if self.connect.is_empty() {
                return Err(Error::Config(
                    "a client needs a router to connect to, and connect is empty".into(),
                ));
            }
        }
        Ok(())
    }

    /// The Zenoh configuration these settings describe.
    pub fn to_config(&self) -> Result<zenoh::Config, Error> {
        if let Some(path) = &self.config_file {
            let mut config = zenoh::Config::from_file(path)
                .map_err(|e| Error::Config(format!("{}: {e}", path.display())))?;
            resolve_tls_paths(&mut config, path.parent().unwrap_or(Path::new("")))?;
            return Ok(config);
        }
        self.validate()?;
        let mut config = zenoh::Config::default();
        let set = |config: &mut zenoh::Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| Error::Config(format!("{key} = {value}: {e}")))
        };
        set(&mut config, "mode", format!("{:?}", self.mode.as_str()))?;
        set(&mut config, "scouting/multicast/enabled", "false".into())?;
        let listen = match self.mode {
            Mode::Client => Vec::new(),
            _ if self.listen.is_empty() => vec!["tcp/127.0.0.1:0".to_owned()],
            _ => self.listen.clone(),
        };
        set(&mut config, "listen/endpoints", json_list(&listen))?;
        set(&mut config, "connect/endpoints", json_list(&self.connect))?;
        set(
            &mut config,
            "transport/link/rx/max_message_size",
            MAX_MESSAGE_SIZE.to_string(),
        )?;
        if let Some(tls) = &self.tls {
            let file = |p: &PathBuf| format!("{:?}", p.display().to_string());
            let (cert, key) = (file(&tls.certificate), file(&tls.private_key));
            let tls_key = |name: &str| format!("transport/link/tls/{name}");
            set(
                &mut config,
                &tls_key("root_ca_certificate"),
                file(&tls.root_ca_certificate),
            )?;
            set(&mut config, &tls_key("enable_mtls"), "true".into())?;
            for side in ["connect", "listen"] {
                set(
                    &mut config,
                    &tls_key(&format!("{side}_certificate")),
                    cert.clone(),
                )?;
                set(
                    &mut config,
                    &tls_key(&format!("{side}_private_key")),
                    key.clone(),
                )?;
            }
        }
        Ok(config)
    }
}

/// Makes the TLS files a Zenoh file names relative to that file's directory, so a machine's
/// directory of keys and configs works wherever it is copied and whatever the working
/// directory (Zenoh itself would read them relative to the working directory).
fn resolve_tls_paths(config: &mut zenoh::Config, dir: &Path) -> Result<(), Error> {
    const FILES: [&str; 5] = [
        "root_ca_certificate",
        "listen_private_key",
        "listen_certificate",
        "connect_private_key",
        "connect_certificate",
    ];
    for name in FILES {
        let key = format!("transport/link/tls/{name}");
        let Ok(value) = config.get_json(&key) else {
            continue;
        };
        let Ok(Some(file)) = serde_json::from_str::<Option<PathBuf>>(&value) else {
            continue;
        };
        if file.is_relative() {
            let resolved = dir.join(file);
            let quoted = serde_json::to_string(&resolved.display().to_string())
                .map_err(|e| Error::Config(format!("{key}: {e}")))?;
            config
                .insert_json5(&key, &quoted)
                .map_err(|e| Error::Config(format!("{key} = {quoted}: {e}")))?;
        }
    }
    Ok(())
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// Opens a Zenoh session from `settings`.
pub async fn open(settings: &ZenohSettings) -> Result<Session, Error> {
    Ok(zenoh::open(settings.to_config()?).await?)
}

/// How often [`watch_routers`] looks at a session's routers: fine enough to time a
/// reconnection to a few tens of ms, and a lock taken for a moment costs nothing at that rate.
pub const ROUTER_POLL: Duration = Duration::from_millis(20);

/// Calls `changed` with the routers `session` has a link to, sorted, each time that set
/// changes (first with the set at the start), until the session is closed. Zenoh 1.x tells of
/// a transport opening or closing only through its unstable API, and what it keeps, the
/// routers a session is connected to, is read in the stable one: polled every
/// [`ROUTER_POLL`].
pub async fn watch_routers(session: Session, mut changed: impl FnMut(&[zenoh::session::ZenohId])) {
    let mut tick = tokio::time::interval(ROUTER_POLL);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut known = None;
    while !session.is_closed() {
        tick.tick().await;
        let mut now: Vec<_> = session.info().routers_zid().await.collect();
        now.sort_unstable();
        if known.as_ref() != Some(&now) {
            changed(&now);
            known = Some(now);
        }
    }
}

/// Logs each time `session` loses its link to its router and each time it has one again,
/// with the stamp ([`crate::time::now_ns`]) and how long it was without one, until the
/// session is closed. A session that never has a router (a peer, or the router itself) logs
/// nothing.
pub async fn log_router_link(session: Session) {
    let mut had: Vec<zenoh::session::ZenohId> = Vec::new();
    // Since when the session has been without a router, once it had one.
    let mut lost: Option<(u64, std::time::Instant)> = None;
    watch_routers(session, |routers| {
        let stamp_ns = crate::time::now_ns();
        if routers.is_empty() {
            if !had.is_empty() {
                tracing::warn!(stamp_ns, "the link to the router is lost");
                lost = Some((stamp_ns, std::time::Instant::now()));
            }
        } else if let Some((lost_ns, since)) = lost.take() {
            tracing::info!(
                router = %routers[0], stamp_ns, lost_ns, down_s = since.elapsed().as_secs_f64(),
                "the link to the router is back"
            );
        } else if !had.is_empty() && had != routers {
            // Gone and back between two looks: a router that restarted at once.
            tracing::info!(
                router = %routers[0], stamp_ns, lost_ns = stamp_ns, down_s = 0.0,
                "the link to the router is back"
            );
        }
        had = routers.to_vec();
    })
    .await;
}

/// Closes `session`, giving up after `timeout` so a stuck peer cannot hold a shutdown.
pub async fn close(session: &Session, timeout: Duration) {
    match tokio::time::timeout(timeout, session.close()).await {
        Ok(Ok(())) => {}
        Ok(Err(e)) => tracing::warn!("closing the zenoh session: {e}"),
        Err(_) => tracing::warn!("closing the zenoh session took over {timeout:?}; left it"),
    }
}

/// A publisher of one message type on one key.
#[derive(Debug)]
pub struct Publisher<M> {
    inner: zenoh::pubsub::Publisher<'static>,
    _message: PhantomData<fn(&M)>,
}

impl<M: Message> Publisher<M> {
    /// Declares a publisher of `M` on `key`.
    pub async fn declare(session: &Session, key: Key<M>) -> Result<Self, Error> {
        let inner = session.declare_publisher(key.into_string()).await?;
        Ok(Self {
            inner,
            _message: PhantomData,
        })
    }

    /// Declares a publisher of `M` on `key` for messages that must not wait or be lost: stops
    /// and autonomy requests. They go out at real-time priority, unbatched, and block rather
    /// than drop when the link is congested.
    pub async fn declare_urgent(session: &Session, key: Key<M>) -> Result<Self, Error> {
        let inner = session
            .declare_publisher(key.into_string())
            .priority(zenoh::qos::Priority::RealTime)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .express(true)
            .await?;
        Ok(Self {
            inner,
            _message: PhantomData,
        })
    }

    /// Validates, encodes and publishes `msg`.
    pub async fn put(&self, msg: &M) -> Result<(), Error> {
        self.inner.put(wire::encode(msg)?).await?;
        Ok(())
    }

    /// Whether some subscriber currently matches the key.
    pub async fn matched(&self) -> Result<bool, Error> {
        Ok(self.inner.matching_status().await?.matching())
    }

    /// Waits until some subscriber matches the key, up to `timeout`; `true` if one did.
    ///
    /// A put right after a remote subscriber is declared can be lost; wait here instead of
    /// sleeping.
    pub async fn wait_matched(&self, timeout: Duration) -> Result<bool, Error> {
        let listener = self.inner.matching_listener().await?;
        if self.matched().await? {
            return Ok(true);
        }
        let waited = tokio::time::timeout(timeout, async {
            while let Ok(status) = listener.recv_async().await {
                if status.matching() {
                    return true;
                }
            }
            false
        })
        .await;
        Ok(waited.unwrap_or(false))
    }

    /// The key published on.
    pub fn key(&self) -> &KeyExpr<'static> {
        self.inner.key_expr()
    }
}

/// A key declared to the session's routing table for as long as this value lives.
///
/// Zenoh keeps a sample's route cached only for keys its routing table holds. A sample on any
/// other key, say one robot's state arriving on a wildcard subscription, is matched afresh
/// against every key the table knows, and a node serving many robots knows a few keys per robot
/// (their liveliness tokens, its publishers to them): the routing cost of each sample grows with
/// the number of robots, and at a thousand robots the session's receive thread spends its time
/// matching keys instead of delivering samples. Declaring the key of each stream a node expects
/// makes routing its samples a table look-up. The declaration is local to the session: nothing
/// is sent to other nodes.
#[derive(Debug)]
pub struct DeclaredKey {
    // Zenoh undeclares a declared key expression when its last copy is dropped.
    _key: KeyExpr<'static>,
}

impl DeclaredKey {
    /// Declares `key`, the exact key samples will carry.
    pub async fn declare(session: &Session, key: String) -> Result<Self, Error> {
        Ok(Self {
            _key: session.declare_keyexpr(key).await?,
        })
    }
}

/// Counts of what a subscription or queryable received.
#[derive(Debug, Default)]
pub struct SubscriptionStats {
    received: AtomicU64,
    malformed: AtomicU64,
    version: AtomicU64,
    invalid: AtomicU64,
    oversized: AtomicU64,
    impostor: AtomicU64,
    overflow: AtomicU64,
    /// Whether the port carries stations' messages, the only ones that can be impostors.
    from_stations: bool,
}

impl SubscriptionStats {
    /// Counts for a port of `M`.
    fn of<M: Message>() -> Self {
        Self {
            from_stations: M::FROM_STATION,
            ..Self::default()
        }
    }

    /// Payloads that decoded and validated.
    pub fn received(&self) -> u64 {
        self.received.load(Ordering::Relaxed)
    }

    /// Payloads refused for `class`.
    pub fn rejected_as(&self, class: Rejection) -> u64 {
        match class {
            Rejection::Malformed => &self.malformed,
            Rejection::Version => &self.version,
            Rejection::Invalid => &self.invalid,
            Rejection::Oversized => &self.oversized,
            Rejection::Impostor => &self.impostor,
        }
        .load(Ordering::Relaxed)
    }

    /// Payloads refused for any reason.
    pub fn rejected(&self) -> u64 {
        Rejection::ALL
            .into_iter()
            .map(|c| self.rejected_as(c))
            .sum()
    }

    /// Valid messages dropped because the consumer fell behind.
    pub fn overflow(&self) -> u64 {
        self.overflow.load(Ordering::Relaxed)
    }

    /// Counters named `<prefix>.received`, `<prefix>.rejected.malformed`, ...,
    /// `<prefix>.rejected.oversized`, `<prefix>.rejected.impostor` (for stations' messages
    /// only: a health report has room for a bounded number) and `<prefix>.overflow`.
    pub fn counters(&self, prefix: &str) -> Vec<crate::msg::Counter> {
        let counter = |name: &str, value| crate::msg::Counter {
            name: format!("{prefix}.{name}"),
            value,
        };
        let mut out = vec![counter("received", self.received())];
        out.extend(
            Rejection::ALL
                .into_iter()
                .filter(|&c| c != Rejection::Impostor || self.from_stations)
                .map(|c| counter(&format!("rejected.{}", c.as_str()), self.rejected_as(c))),
        );
        out.push(counter("overflow", self.overflow()));
        out
    }

    /// Decodes `payload`, counting the outcome: its length is checked before its bytes are
    /// gathered, and a station's message must come on its own station's key. Logs refusals
    /// sparsely so a flood of garbage cannot flood the log.
    fn decode<M: Message>(&self, key: &str, payload: &ZBytes) -> Result<M, Error> {
        let decoded = wire::check_len::<M>(payload.len())
            .and_then(|()| wire::decode(&payload.to_bytes()))
            .and_then(|msg: M| match msg.station() {
                Some(claimed) if key.rsplit('/').next() != Some(claimed) => Err(Error::Impostor {
                    key: key.to_owned(),
                    claimed: claimed.to_owned(),
                }),
                _ => Ok(msg),
            });
        match &decoded {
            Ok(_) => {
                self.received.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => {
                let counter = match e.rejection() {
                    Some(Rejection::Version) => &self.version,
                    Some(Rejection::Invalid) => &self.invalid,
                    Some(Rejection::Oversized) => &self.oversized,
                    Some(Rejection::Impostor) => &self.impostor,
                    _ => &self.malformed,
                };
                let n = counter.fetch_add(1, Ordering::Relaxed) + 1;
                if n <= 10 || n.is_power_of_two() {
                    tracing::warn!("dropped payload #{n} on {key}: {e}");
                }
            }
        }
        decoded
    }
}

/// One decoded message and the key it arrived on.
#[derive(Debug, Clone)]
pub struct Delivery<M> {
    /// The key of the sample.
    pub key: KeyExpr<'static>,
    /// The message.
    pub msg: M,
}

/// A typed subscription: valid messages arrive in order through [`Subscription::recv`].
#[derive(Debug)]
pub struct Subscription<M> {
    rx: mpsc::Receiver<Delivery<M>>,
    stats: Arc<SubscriptionStats>,
    _inner: zenoh::pubsub::Subscriber<()>,
}

impl<M: Message> Subscription<M> {
    /// Subscribes to `M` on `key` (wildcards allowed), buffering up to `capacity` messages;
    /// messages beyond that are dropped and counted as overflow.
    pub async fn declare(session: &Session, key: Key<M>, capacity: usize) -> Result<Self, Error> {
        let (tx, rx) = mpsc::channel(capacity.max(1));
        let stats = Arc::new(SubscriptionStats::of::<M>());
        let counting = Arc::clone(&stats);
        let inner = session
            .declare_subscriber(key.into_string())
            .callback(move |sample| {
                let key = sample.key_expr().clone().into_owned();
                if let Ok(msg) = counting.decode::<M>(key.as_str(), sample.payload())
                    && tx.try_send(Delivery { key, msg }).is_err()
                {
                    counting.overflow.fetch_add(1, Ordering::Relaxed);
                }
            })
            .await?;
        Ok(Self {
            rx,
            stats,
            _inner: inner,
        })
    }

    /// The next valid message; `None` once the subscription is gone.
    pub async fn recv(&mut self) -> Option<Delivery<M>> {
        self.rx.recv().await
    }

    /// The next valid message if one is waiting.
    pub fn try_recv(&mut self) -> Option<Delivery<M>> {
        self.rx.try_recv().ok()
    }

    /// Its counters, shareable with a health reporter.
    pub fn stats(&self) -> Arc<SubscriptionStats> {
        Arc::clone(&self.stats)
    }
}

/// A subscription that hands each valid message to a callback on Zenoh's receive thread, for
/// consumers that are not Tokio tasks (a real-time loop's lock-free queues). The callback
/// returns `false` when it had to drop the message, which is counted as overflow.
#[derive(Debug)]
pub struct Listener<M> {
    stats: Arc<SubscriptionStats>,
    _inner: zenoh::pubsub::Subscriber<()>,
    _message: PhantomData<fn(M)>,
}

impl<M: Message> Listener<M> {
    /// Subscribes to `M` on `key` (wildcards allowed), calling `take` with each valid one.
    pub async fn declare(
        session: &Session,
        key: Key<M>,
        take: impl Fn(M) -> bool + Send + Sync + 'static,
    ) -> Result<Self, Error> {
        Self::declare_keyed(session, key, move |_, msg| take(msg)).await
    }

    /// As [`Listener::declare`], with the key each message arrived on, for a consumer that
    /// sorts messages by their sender's key.
    pub async fn declare_keyed(
        session: &Session,
        key: Key<M>,
        take: impl Fn(&KeyExpr<'static>, M) -> bool + Send + Sync + 'static,
    ) -> Result<Self, Error> {
        let stats = Arc::new(SubscriptionStats::of::<M>());
        let counting = Arc::clone(&stats);
        let inner = session
            .declare_subscriber(key.into_string())
            .callback(move |sample| {
                let key = sample.key_expr();
                if let Ok(msg) = counting.decode::<M>(key.as_str(), sample.payload())
                    && !take(key, msg)
                {
                    counting.overflow.fetch_add(1, Ordering::Relaxed);
                }
            })
            .await?;
        Ok(Self {
            stats,
            _inner: inner,
            _message: PhantomData,
        })
    }

    /// Its counters.
    pub fn stats(&self) -> Arc<SubscriptionStats> {
        Arc::clone(&self.stats)
    }
}

/// A query received by a [`Queryable`], already decoded, to be answered with a `Rep`.
#[derive(Debug)]
pub struct Request<Req, Rep> {
    /// The decoded request body.
    pub body: Req,
    query: Query,
    _reply: PhantomData<fn(Rep)>,
}

impl<Req, Rep: Message> Request<Req, Rep> {
    /// The key the query was sent on.
    pub fn key(&self) -> &str {
        self.query.key_expr().as_str()
    }

    /// Answers with `reply`.
    pub async fn reply(self, reply: &Rep) -> Result<(), Error> {
        let bytes = wire::encode(reply)?;
        self.query
            .reply(self.query.key_expr().clone(), bytes)
            .await?;
        Ok(())
    }

    /// Answers with a refusal giving `reason`.
    pub async fn refuse(self, reason: impl Into<String>) -> Result<(), Error> {
        refuse(&self.query, reason.into()).await
    }
}

async fn refuse(query: &Query, reason: String) -> Result<(), Error> {
    let bytes = wire::encode(&Refusal { reason })?;
    query.reply_err(bytes).await?;
    Ok(())
}

/// A typed queryable: requests that decode arrive through [`Queryable::recv`]; those that do
/// not are counted and refused with the decode error as the reason.
#[derive(Debug)]
pub struct Queryable<Req, Rep> {
    rx: mpsc::Receiver<Request<Req, Rep>>,
    stats: Arc<SubscriptionStats>,
    _inner: zenoh::query::Queryable<()>,
}

impl<Req: Message, Rep: Message> Queryable<Req, Rep> {
    /// Declares a queryable answering `service`, buffering up to `capacity` requests; requests
    /// beyond that are refused as "busy".
    pub async fn declare(
        session: &Session,
        service: Service<Req, Rep>,
        capacity: usize,
    ) -> Result<Self, Error> {
        let (tx, rx) = mpsc::channel(capacity.max(1));
        let stats = Arc::new(SubscriptionStats::of::<Req>());
        let counting = Arc::clone(&stats);
        let inner = session
            .declare_queryable(service.as_str().to_owned())
            .callback(move |query| {
                let empty = ZBytes::new();
                let payload = query.payload().unwrap_or(&empty);
                let key = query.key_expr().as_str().to_owned();
                let refusal = match counting.decode::<Req>(&key, payload) {
                    Ok(body) => match tx.try_send(Request {
                        body,
                        query,
                        _reply: PhantomData,
                    }) {
                        Ok(()) => return,
                        Err(e) => {
                            counting.overflow.fetch_add(1, Ordering::Relaxed);
                            let request = e.into_inner();
                            (request.query, "busy: too many requests waiting".to_owned())
                        }
                    },
                    Err(e) => (query, e.to_string()),
                };
                // The callback cannot await; answer from the runtime instead.
                let (query, reason) = refusal;
                tokio::spawn(async move {
                    if let Err(e) = refuse(&query, reason).await {
                        tracing::warn!("could not send a refusal: {e}");
                    }
                });
            })
            .await?;
        Ok(Self {
            rx,
            stats,
            _inner: inner,
        })
    }

    /// The next valid request; `None` once the queryable is gone.
    pub async fn recv(&mut self) -> Option<Request<Req, Rep>> {
        self.rx.recv().await
    }

    /// Its counters.
    pub fn stats(&self) -> Arc<SubscriptionStats> {
        Arc::clone(&self.stats)
    }
}

/// Sends `request` to the queryable of `service` and decodes its first answer.
///
/// A refusal comes back as [`Error::Refused`] with the replier's reason; silence as
/// [`Error::NoReply`].
pub async fn query<Req: Message, Rep: Message>(
    session: &Session,
    service: &Service<Req, Rep>,
    request: &Req,
    timeout: Duration,
) -> Result<Rep, Error> {
    let key = service.as_str();
    let replies = session
        .get(key)
        .payload(wire::encode(request)?)
        .timeout(timeout)
        .await?;
    let no_reply = || Error::NoReply {
        key: key.to_owned(),
        timeout,
    };
    let reply = tokio::time::timeout(timeout + Duration::from_millis(100), replies.recv_async())
        .await
        .map_err(|_| no_reply())?
        .map_err(|_| no_reply())?;
    match reply.into_result() {
        Ok(sample) => decode_payload(sample.payload()),
        Err(err) => {
            let refusal: Refusal = decode_payload(err.payload())?;
            Err(Error::Refused {
                reason: refusal.reason,
            })
        }
    }
}

/// Decodes a payload after checking its length, so an oversized reply is refused before its
/// fragments are gathered into one buffer.
fn decode_payload<M: Message>(payload: &ZBytes) -> Result<M, Error> {
    wire::check_len::<M>(payload.len())?;
    wire::decode(&payload.to_bytes())
}
