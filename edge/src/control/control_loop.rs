//! The control loop on a thread of its own, ticking to absolute deadlines, with a watchdog
//! thread beside it.
//!
//! Nothing on the loop waits for the network: Zenoh's receive threads push commands into
//! bounded lock-free queues ([`Inbox`]), the loop drains them at the start of each tick, and
//! what it produces (states, paths, scenes, camera snapshots, pick checks, counters) goes out
//! through another ([`Outbox`]) that the node's Tokio side publishes from. An e-stop does not
//! queue at all: it rings a doorbell the loop reads every tick, after the queues, so no flood
//! of other commands can delay or drop it.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;

use atmas_proto::health::counter;
use atmas_proto::msg::{
    AutonomyRequest, Counter, EdgePath, GoalId, Heartbeat, IntentUpdate, PathSource, RefusalReason,
    RobotState, Scene, TeleopCommand,
};
use atmas_proto::time::now_ns;
use crossbeam_queue::ArrayQueue;

use crate::control::controller::{CheckedPick, Controller, GateCounts, PickCheck};
use crate::control::loop_log::LoopLog;
use crate::control::rt;
use crate::driver::{Driver, HoldSwitch};
use crate::kinematics::geometry::Solid;
use crate::sim::world::World;

/// Loop deadlines missed in a row before the watchdog holds the arm.
const WATCHDOG_MISSES: u64 = 5;
/// How often the path is published while it keeps its source, s.
const PATH_PERIOD_S: f64 = 1.0 / 30.0;

/// What the loop is handed besides commands.
#[derive(Debug)]
pub(crate) enum Control {
    /// A grant's pick came back from its check.
    Checked(CheckedPick),
    /// A new trial on this freshly built driver.
    Reset(Box<dyn Driver>),
    /// The latch file holds this stop now.
    Latched(u64),
}

/// Commands for the loop, filled from Zenoh's threads.
#[derive(Debug)]
pub(crate) struct Inbox {
    pub(crate) teleop: ArrayQueue<TeleopCommand>,
    pub(crate) autonomy: ArrayQueue<AutonomyRequest>,
    pub(crate) heartbeats: ArrayQueue<Heartbeat>,
    pub(crate) intents: ArrayQueue<IntentUpdate>,
    pub(crate) control: ArrayQueue<Control>,
    /// E-stops heard since the loop last looked.
    estops: AtomicU64,
    /// A state could not be published since the loop last looked.
    publish_failed: AtomicBool,
    stop: AtomicBool,
}

impl Inbox {
    pub(crate) fn new() -> Self {
        Self {
            teleop: ArrayQueue::new(1024),
            autonomy: ArrayQueue::new(64),
            heartbeats: ArrayQueue::new(64),
            intents: ArrayQueue::new(64),
            control: ArrayQueue::new(8),
            estops: AtomicU64::new(0),
            publish_failed: AtomicBool::new(false),
            stop: AtomicBool::new(false),
        }
    }

    /// Rings the e-stop doorbell: the next tick stops the arm.
    pub(crate) fn estop(&self) {
        self.estops.fetch_add(1, Ordering::SeqCst);
    }

    /// Says a state could not be published: the next tick holds the arm.
    pub(crate) fn publish_failed(&self) {
        self.publish_failed.store(true, Ordering::SeqCst);
    }
}

/// What the camera sees at one instant.
#[derive(Debug)]
pub(crate) struct Snapshot {
    pub(crate) scene: Scene,
    pub(crate) arm: Vec<(usize, Solid)>,
    pub(crate) stamp_ns: u64,
}

/// What the loop hands the node to publish or act on.
#[derive(Debug)]
pub(crate) enum Output {
    State(RobotState),
    Path(EdgePath),
    Scene(Scene),
    Snapshot(Snapshot),
    Check(Box<PickCheck>),
    /// A reset was carried out (the first state of the new trial is above this sequence
    /// number) or refused.
    ResetDone(Result<u64, RefusalReason>),
    Counters(Vec<Counter>),
    /// A driver the loop let go of, to be dropped off it (its drop may do I/O).
    Retired(Box<dyn Driver>),
}

/// The loop's output queue, and a socket it rings the Tokio side through.
///
/// The bell is a byte written to a non-blocking socket: the kernel wakes the reader, and the
/// loop never takes a lock a thread of normal priority could be holding (waking a Tokio task
/// directly goes through the scheduler's mutex).
#[derive(Debug)]
pub(crate) struct Outbox {
    queue: ArrayQueue<Output>,
    dropped: AtomicU64,
    bell: std::os::unix::net::UnixStream,
    /// The loop thread's log, written out by the Tokio side.
    pub(crate) log: Arc<LoopLog>,
}

/// The Tokio side's end of the [`Outbox`] bell.
#[derive(Debug)]
pub(crate) struct Bell(tokio::net::UnixStream);

impl Bell {
    /// Waits until the loop rang, and silences the rings so far.
    pub(crate) async fn rung(&mut self) {
        if self.0.readable().await.is_err() {
            // The loop's end is gone: nothing more will come.
            std::future::pending::<()>().await;
        }
        let mut rings = [0u8; 256];
        while let Ok(n) = self.0.try_read(&mut rings) {
            if n < rings.len() {
                break;
            }
        }
    }
}

impl Outbox {
    /// The outbox and its bell's Tokio end; call within a Tokio runtime.
    pub(crate) fn new() -> std::io::Result<(Self, Bell)> {
        let (bell, listener) = std::os::unix::net::UnixStream::pair()?;
        bell.set_nonblocking(true)?;
        listener.set_nonblocking(true)?;
        let outbox = Self {
            queue: ArrayQueue::new(1024),
            dropped: AtomicU64::new(0),
            bell,
            log: LoopLog::new(),
        };
        Ok((outbox, Bell(tokio::net::UnixStream::from_std(listener)?)))
    }

    fn ring(&self) {
        use std::io::Write;
        // A full socket means the reader has rings waiting already.
        let _ = (&self.bell).write(&[1]);
    }

    fn push(&self, out: Output) {
        if self.queue.push(out).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Hands `driver` to the Tokio side to drop; back if the queue is full, for the loop to
    /// keep until there is room rather than drop it itself.
    fn retire(&self, driver: Box<dyn Driver>) -> Option<Box<dyn Driver>> {
        match self.queue.push(Output::Retired(driver)) {
            Ok(()) => None,
            Err(Output::Retired(driver)) => Some(driver),
            Err(_) => None,
        }
    }

    pub(crate) fn pop(&self) -> Option<Output> {
        self.queue.pop()
    }
}

/// How the loop runs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LoopSettings {
    pub(crate) rate_hz: f64,
    /// Camera snapshots per second, if a camera runs.
    pub(crate) camera_hz: Option<f64>,
    pub(crate) health_period_s: f64,
    /// FIFO priority to ask for, 0 for none.
    pub(crate) priority: i32,
    /// Lock the process's memory when running real-time.
    pub(crate) lock_memory: bool,
}

/// Microsecond durations in a fixed histogram: 1 µs buckets up to 1 ms, 100 µs buckets up to
/// 100 ms, the rest in the last, and the exact maximum. Recording is constant time and
/// allocates nothing, so the loop keeps its timing for any length of report period.
#[derive(Debug)]
struct Histogram {
    counts: Box<[u32; HISTOGRAM_BUCKETS]>,
    total: u64,
    max_us: u64,
}

const FINE_US: u64 = 1_000;
const COARSE_US: u64 = 100;
const HISTOGRAM_BUCKETS: usize = FINE_US as usize + 990;

impl Default for Histogram {
    fn default() -> Self {
        Self {
            counts: Box::new([0; HISTOGRAM_BUCKETS]),
            total: 0,
            max_us: 0,
        }
    }
}

impl Histogram {
    fn record(&mut self, us: u64) {
        let bucket = if us < FINE_US {
            us as usize
        } else {
            (FINE_US + (us - FINE_US) / COARSE_US) as usize
        };
        let slot = &mut self.counts[bucket.min(HISTOGRAM_BUCKETS - 1)];
        *slot = slot.saturating_add(1);
        self.total += 1;
        self.max_us = self.max_us.max(us);
    }

    /// The `q` quantile: the lower edge of its bucket, µs; 0 when empty.
    fn quantile(&self, q: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        let wanted = ((self.total - 1) as f64 * q).round() as u64 + 1;
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += u64::from(c);
            if seen >= wanted {
                let i = i as u64;
                let at = if i < FINE_US {
                    i
                } else {
                    FINE_US + (i - FINE_US) * COARSE_US
                };
                return at.min(self.max_us);
            }
        }
        self.max_us
    }

    fn clear(&mut self) {
        self.counts.fill(0);
        self.total = 0;
        self.max_us = 0;
    }
}

/// How late ticks start.
#[derive(Debug, Default)]
struct Timing {
    ticks: u64,
    /// Ticks that started after the next tick was due.
    misses: u64,
    /// Lateness of each tick's start since the last report.
    late: Histogram,
    /// How long each tick's work took since the last report.
    work: Histogram,
}

impl Timing {
    fn record(&mut self, late_ns: u64, period_ns: u64) {
        self.ticks += 1;
        if late_ns > period_ns {
            self.misses += 1;
        }
        self.late.record(late_ns / 1_000);
    }

    fn worked(&mut self, ns: u64) {
        self.work.record(ns / 1_000);
    }

    /// Counters for the ticks since the last report, then forgets their lateness.
    fn counters(&mut self) -> [Counter; 7] {
        let counters = [
            counter("control.ticks", self.ticks),
            counter("control.deadline_misses", self.misses),
            counter("control.late_us.p50", self.late.quantile(0.5)),
            counter("control.late_us.p99", self.late.quantile(0.99)),
            counter("control.late_us.max", self.late.max_us),
            counter("control.work_us.p99", self.work.quantile(0.99)),
            counter("control.work_us.max", self.work.max_us),
        ];
        self.late.clear();
        self.work.clear();
        counters
    }
}

/// The running loop and its watchdog.
#[derive(Debug)]
pub(crate) struct LoopHandle {
    /// Held open while the loop runs: the CPUs stay out of deep idle states, whose exit
    /// latency would come on top of every wake-up.
    _latency: Option<std::fs::File>,
    inbox: Arc<Inbox>,
    pulse: Arc<Pulse>,
    control: Option<JoinHandle<()>>,
    watchdog: Option<JoinHandle<()>>,
}

impl LoopHandle {
    /// Ticks the loop has finished: they stop going up when its thread stalls or dies.
    pub(crate) fn ticks(&self) -> u64 {
        self.pulse.ticks.load(Ordering::Relaxed)
    }

    /// Stops both threads and waits for them.
    pub(crate) fn stop(mut self) {
        self.inbox.stop.store(true, Ordering::SeqCst);
        for thread in [self.control.take(), self.watchdog.take()]
            .into_iter()
            .flatten()
        {
            if thread.join().is_err() {
                tracing::error!("an edge control thread panicked");
            }
        }
    }
}

impl Drop for LoopHandle {
    fn drop(&mut self) {
        self.inbox.stop.store(true, Ordering::SeqCst);
    }
}

/// What the loop and its watchdog share.
#[derive(Debug, Default)]
struct Pulse {
    /// Ticks finished.
    ticks: AtomicU64,
    /// Set by the watchdog when it held the arm; the loop reports and clears it.
    tripped: AtomicBool,
    /// The current driver's hold switch.
    hold: Mutex<Option<HoldSwitch>>,
}

/// Starts the loop on `controller` and its watchdog.
pub(crate) fn spawn(
    mut controller: Controller,
    inbox: Arc<Inbox>,
    outbox: Arc<Outbox>,
    settings: LoopSettings,
) -> std::io::Result<LoopHandle> {
    let period_ns = (1e9 / settings.rate_hz) as u64;
    controller.set_period(period_ns as f64 * 1e-9);
    if settings.lock_memory && settings.priority > 0 {
        match rt::lock_memory() {
            Ok(()) => {
                tracing::info!("the process's memory is locked: no page of it is swapped out")
            }
            Err(e) => tracing::warn!(
                "lock_memory: mlockall was refused ({e}); grant CAP_IPC_LOCK or a memlock limit"
            ),
        }
    }
    let pulse = Arc::new(Pulse {
        hold: Mutex::new(controller.driver().hold_switch()),
        ..Pulse::default()
    });
    let control = std::thread::Builder::new()
        .name("edge-control".into())
        .spawn({
            let (inbox, pulse) = (Arc::clone(&inbox), Arc::clone(&pulse));
            move || {
                // Its events wait in a queue the Tokio side writes out: the loop does no I/O.
                let level = tracing::level_filters::LevelFilter::current();
                let _log = tracing::subscriber::set_default(outbox.log.subscriber(level));
                prepare_thread("control loop", settings.priority);
                Ticker {
                    controller,
                    inbox,
                    outbox,
                    pulse,
                    settings,
                    period_ns,
                    timing: Timing::default(),
                    path_seq: 0,
                    path_sent: None,
                    camera_due: 0,
                    health_due: 0,
                    hands: (None, 0),
                    retiring: Vec::with_capacity(RETIRING),
                }
                .run();
            }
        })?;
    let watchdog = std::thread::Builder::new()
        .name("edge-watchdog".into())
        .spawn({
            let (inbox, pulse) = (Arc::clone(&inbox), Arc::clone(&pulse));
            // Above the loop, so it runs even if the loop spins.
            let priority = if settings.priority > 0 {
                (settings.priority + 1).min(99)
            } else {
                0
            };
            move || {
                prepare_thread("control watchdog", priority);
                watch(&inbox, &pulse, period_ns);
            }
        })?;
    Ok(LoopHandle {
        _latency: (settings.priority > 0).then(low_latency).flatten(),
        inbox,
        pulse,
        control: Some(control),
        watchdog: Some(watchdog),
    })
}

/// Asks the kernel for no CPU idle-exit latency (`/dev/cpu_dma_latency`, PM QoS) for as long as
/// the returned file is open; `None` where that is not permitted.
fn low_latency() -> Option<std::fs::File> {
    use std::io::Write;
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .map_err(|e| tracing::info!("CPU idle states left as they are: /dev/cpu_dma_latency: {e}"))
        .ok()?;
    file.write_all(&0i32.to_ne_bytes())
        .map_err(|e| tracing::info!("CPU idle states left as they are: {e}"))
        .ok()?;
    Some(file)
}

fn prepare_thread(what: &str, priority: i32) {
    rt::tight_timer_slack();
    if priority > 0 {
        match rt::make_realtime(priority) {
            Ok(()) => tracing::info!(priority, "{what} runs at real-time FIFO priority"),
            Err(e) => tracing::info!(
                "{what} runs at normal priority: SCHED_FIFO {priority} was refused ({e}); grant CAP_SYS_NICE or an rtprio limit for it"
            ),
        }
    }
}

/// Holds the arm when the loop has not finished a tick for [`WATCHDOG_MISSES`] periods.
fn watch(inbox: &Inbox, pulse: &Pulse, period_ns: u64) {
    let mut seen = pulse.ticks.load(Ordering::SeqCst);
    let mut since = rt::monotonic_ns();
    let mut tripped = false;
    let mut trips: u64 = 0;
    let mut next = since + period_ns;
    while !inbox.stop.load(Ordering::SeqCst) {
        rt::sleep_until(next);
        next += period_ns;
        let now = rt::monotonic_ns();
        if now > next {
            next = now + period_ns;
        }
        let ticks = pulse.ticks.load(Ordering::SeqCst);
        if ticks != seen {
            (seen, since, tripped) = (ticks, now, false);
            continue;
        }
        if !tripped && now - since > WATCHDOG_MISSES * period_ns {
            tripped = true;
            trips += 1;
            let switch = pulse.hold.lock().unwrap_or_else(PoisonError::into_inner);
            if let Some(switch) = switch.as_ref() {
                switch.hold();
            }
            pulse.tripped.store(true, Ordering::SeqCst);
            if trips <= 10 || trips.is_power_of_two() {
                tracing::warn!(
                    trips,
                    "the control loop missed {WATCHDOG_MISSES} deadlines in a row: arm held"
                );
            }
        }
    }
}

/// The loop's own state.
struct Ticker {
    controller: Controller,
    inbox: Arc<Inbox>,
    outbox: Arc<Outbox>,
    pulse: Arc<Pulse>,
    settings: LoopSettings,
    period_ns: u64,
    timing: Timing,
    path_seq: u64,
    /// What the last path published was of, and when.
    path_sent: Option<(PathSource, u64)>,
    camera_due: u64,
    health_due: u64,
    /// Who holds what: the scene is published again when it changes.
    hands: (Option<GoalId>, usize),
    /// Drivers let go of that the output queue had no room for yet.
    retiring: Vec<Box<dyn Driver>>,
}

impl Ticker {
    fn run(mut self) {
        let start = rt::monotonic_ns();
        let mut next = start + self.period_ns;
        let mut last = start;
        self.health_due = start + (self.settings.health_period_s * 1e9) as u64;
        self.scene();
        while !self.inbox.stop.load(Ordering::SeqCst) {
            rt::sleep_until(next);
            let woke = rt::monotonic_ns();
            self.timing
                .record(woke.saturating_sub(next), self.period_ns);
            let dt = woke.saturating_sub(last) as f64 * 1e-9;
            last = woke;
            self.tick(dt, woke);
            self.pulse.ticks.fetch_add(1, Ordering::SeqCst);
            self.outbox.ring();
            next += self.period_ns;
            let done = rt::monotonic_ns();
            self.timing.worked(done.saturating_sub(woke));
            if done > next {
                // Deadlines that passed while this tick ran are skipped, keeping the phase.
                next += (done - next).div_ceil(self.period_ns) * self.period_ns;
            }
        }
        // Nothing ticks the arm from here on: it is left holding where it is.
        self.controller.halt();
        if let Some(switch) = self.controller.driver().hold_switch() {
            switch.hold();
        }
    }

    fn tick(&mut self, dt: f64, mono_ns: u64) {
        let now = now_ns();
        let c = &mut self.controller;
        // The doorbell first: nothing queued this tick is taken before a stop that rang. A
        // clear queued before it names an earlier stop and is refused as stale.
        for _ in 0..self.inbox.estops.swap(0, Ordering::SeqCst) {
            c.estop(now);
        }
        // Each queue is drained at most its capacity a tick: a sender that refills it as fast
        // as it is read cannot hold the tick. The node's word comes before the stations': a
        // clear that arrives with the news that its stop is written is taken, and a command
        // that arrives with a reset is for the new trial.
        let mut reset = false;
        for control in drain(&self.inbox.control) {
            match control {
                Control::Checked(outcome) => c.checked(outcome),
                Control::Latched(id) => c.latch_written(id),
                Control::Reset(driver) => {
                    let hold = driver.hold_switch();
                    let (done, retired) = c.reset(driver);
                    self.retiring.push(retired);
                    let done = done.map(|()| c.seq());
                    if done.is_ok() {
                        *self
                            .pulse
                            .hold
                            .lock()
                            .unwrap_or_else(PoisonError::into_inner) = hold;
                        reset = true;
                    }
                    self.outbox.push(Output::ResetDone(done));
                }
            }
        }
        for cmd in drain(&self.inbox.teleop) {
            if let Err(why) = c.teleop(&cmd, now) {
                tracing::debug!(seq = cmd.seq, station = %cmd.origin.station, "teleop refused: {}", why.as_str());
            }
        }
        for req in drain(&self.inbox.autonomy) {
            match c.autonomy(&req, now) {
                Ok(check) => {
                    tracing::info!(action = ?req.action, station = %req.origin.station, "autonomy request");
                    if let Some(check) = check {
                        self.outbox.push(Output::Check(Box::new(check)));
                    }
                }
                Err(why) => tracing::warn!(
                    seq = req.seq, station = %req.origin.station, action = ?req.action,
                    "autonomy request refused: {}", why.as_str()
                ),
            }
        }
        for beat in drain(&self.inbox.heartbeats) {
            if let Err(why) = c.heartbeat(&beat, now) {
                tracing::debug!(seq = beat.seq, station = %beat.origin.station, "heartbeat refused: {}", why.as_str());
            }
        }
        for update in drain(&self.inbox.intents) {
            c.intent(update);
        }
        // Handed off once there is room. The pump asks for one reset at a time and is what a
        // full queue waits on, so one waits here at the most.
        while let Some(driver) = self.retiring.pop() {
            if let Some(back) = self.outbox.retire(driver) {
                self.retiring.push(back);
                break;
            }
        }
        if self.inbox.publish_failed.swap(false, Ordering::SeqCst) {
            c.publish_failed();
        }
        if self.pulse.tripped.swap(false, Ordering::SeqCst) {
            c.watchdog_tripped();
            if let Some(switch) = self
                .pulse
                .hold
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .as_ref()
            {
                switch.release();
            }
        }
        let state = c.tick(dt, now);
        if let Some(check) = c.take_check() {
            self.outbox.push(Output::Check(Box::new(check)));
        }
        let hands = (
            state.gripper.holding,
            state.world.as_ref().map_or(0, |w| w.in_bin.len()),
        );
        self.outbox.push(Output::State(state));
        if reset || hands != self.hands {
            self.hands = hands;
            self.scene();
        }
        self.path(now);
        if let Some(hz) = self.settings.camera_hz
            && mono_ns >= self.camera_due
        {
            self.camera_due = mono_ns + (1e9 / hz) as u64;
            self.snapshot(now);
        }
        if mono_ns >= self.health_due {
            self.health_due = mono_ns + (self.settings.health_period_s * 1e9) as u64;
            self.counters();
        }
    }

    fn scene(&mut self) {
        let robot = self.controller.robot().to_owned();
        let scene = match self.controller.driver().arm() {
            Some(arm) => arm.world().scene(),
            // A replay records a reach to the default shelf; that is the scene it plays in.
            None => World::shelf(&robot).scene(),
        };
        self.outbox.push(Output::Scene(scene));
    }

    fn path(&mut self, now: u64) {
        let path = self.controller.path(now);
        let due = match self.path_sent {
            Some((source, at)) => {
                source != path.source
                    || (path.source != PathSource::Idle
                        && now.saturating_sub(at) as f64 * 1e-9 >= PATH_PERIOD_S)
            }
            None => true,
        };
        if !due {
            return;
        }
        self.path_sent = Some((path.source, now));
        self.path_seq += 1;
        self.outbox.push(Output::Path(EdgePath {
            robot: self.controller.robot().to_owned(),
            seq: self.path_seq,
            stamp_ns: now,
            source: path.source,
            segments: path.segments,
        }));
    }

    fn snapshot(&mut self, now: u64) {
        if let Some(arm) = self.controller.driver().arm() {
            let mut bodies = Vec::new();
            if arm.chain().bodies(arm.joints(), &mut bodies).is_ok() {
                self.outbox.push(Output::Snapshot(Snapshot {
                    scene: arm.world().scene(),
                    arm: bodies,
                    stamp_ns: now,
                }));
            }
        }
    }

    fn counters(&mut self) {
        let c = &self.controller;
        let mut counters: Vec<Counter> = self.timing.counters().into();
        counters.extend(gate_counters("teleop", c.teleop_counts()));
        counters.extend(gate_counters("autonomy", c.request_counts()));
        counters.extend(gate_counters("heartbeat", c.heartbeat_counts()));
        counters.extend(c.counts().counters());
        counters.extend(c.driver_counters());
        counters.push(counter(
            "control.outputs_dropped",
            self.outbox.dropped.load(Ordering::Relaxed),
        ));
        counters.push(counter("control.log_dropped", self.outbox.log.dropped()));
        self.outbox.push(Output::Counters(counters));
    }
}

/// Drivers the loop has room for, without allocating, while the output queue is full.
const RETIRING: usize = 4;

/// What `queue` holds now, at most its capacity of it.
fn drain<T>(queue: &ArrayQueue<T>) -> impl Iterator<Item = T> + '_ {
    (0..queue.capacity()).map_while(|_| queue.pop())
}

fn gate_counters(topic: &str, c: GateCounts) -> Vec<Counter> {
    std::iter::once(counter(format!("{topic}.accepted"), c.accepted))
        .chain(RefusalReason::ALL.iter().map(|&why| {
            counter(
                format!("{topic}.rejected.{}", why.as_str()),
                c.refused_for(why),
            )
        }))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_timing_histogram_gives_the_percentiles_and_the_maximum_without_growing() {
        let mut h = Histogram::default();
        assert_eq!((h.quantile(0.5), h.max_us), (0, 0));
        for us in 1..=100 {
            h.record(us);
        }
        h.record(25_049);
        assert_eq!(h.quantile(0.5), 51);
        assert_eq!(h.quantile(0.99), 100);
        assert_eq!(h.quantile(1.0), 25_000, "a coarse bucket's lower edge");
        assert_eq!(h.max_us, 25_049);
        h.record(u64::MAX);
        assert_eq!(h.max_us, u64::MAX, "the last bucket takes anything");
        h.clear();
        assert_eq!(h.quantile(0.99), 0);
    }
}
