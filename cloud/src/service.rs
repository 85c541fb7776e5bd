//! The motion-library service: demonstrations in, checked and stored durably before they are
//! acknowledged; learning off the request path; versions out.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use atmas_proto::bus::Request;
use atmas_proto::msg::{
    DemoReceipt, Demonstration, Goal, LibraryVersion, LibraryVersions, MotionLibrary,
};
use atmas_proto::time::now_ns;
use tokio::sync::{mpsc, watch};

use crate::Error;
use crate::dmp::check_demo;
use crate::library::{LearnSettings, learn};
use crate::quota::Quotas;
use crate::reach::ReachModel;
use crate::store::Store;

/// Why a demonstration is refused before it reaches the store, if it is.
pub(crate) fn refusal(goals: &[Goal], demo: &Demonstration) -> Option<String> {
    if !goals.iter().any(|g| g.id == demo.goal) {
        let known: Vec<String> = goals.iter().map(|g| g.id.to_string()).collect();
        return Some(format!(
            "demonstration {}: unknown goal {} (the task's goals are {})",
            demo.id,
            demo.goal,
            known.join(", ")
        ));
    }
    check_demo(&demo.id, &demo.samples)
        .err()
        .map(|e| e.to_string())
}

/// Runs blocking store work off the async runtime.
pub(crate) async fn blocking<T: Send + 'static>(
    work: impl FnOnce() -> Result<T, Error> + Send + 'static,
) -> Result<T, Error> {
    tokio::task::spawn_blocking(work)
        .await
        .map_err(|e| Error::Store(format!("store task failed: {e}")))?
}

/// Learns a new version from every stored demonstration, stores it and makes it current
/// (at startup, before anything else can change the library).
pub(crate) fn learn_version(
    store: &Store,
    task: &str,
    settings: &LearnSettings,
) -> Result<MotionLibrary, Error> {
    let demos = store.demos()?;
    let version = store.next_version()?;
    let library = learn(task, version, now_ns(), &demos, settings)?;
    store.add_version(&library)?;
    Ok(library)
}

/// Opens the store and makes sure it has a current library: an empty store is seeded with
/// generated demonstrations first.
pub(crate) fn prepare(
    store: &Store,
    task: &str,
    goals: &[Goal],
    per_goal: usize,
    seed: u64,
    settings: &LearnSettings,
) -> Result<MotionLibrary, Error> {
    if store.demo_count(None)? == 0 {
        let demos = ReachModel::new(seed).demonstrations(goals, per_goal);
        store.add_demos(&demos)?;
        tracing::info!(
            count = demos.len(),
            seed,
            "the store was empty: seeded it with generated human-reach demonstrations"
        );
    }
    match store.current()? {
        Some(library) => Ok(library),
        None => {
            let library = learn_version(store, task, settings)?;
            tracing::info!(
                version = library.version,
                "learned the first library version"
            );
            Ok(library)
        }
    }
}

/// Whether demonstrations were acknowledged after the newest version was learned (a stop
/// between the acknowledgement and the learning): then learning is due. A current version older
/// than the newest is a deliberate rollback, which a restart must not undo.
pub(crate) fn learning_due(store: &Store, current: &MotionLibrary) -> Result<bool, Error> {
    if store.next_version()? != current.version + 1 {
        return Ok(false);
    }
    Ok(store.demo_count(None)? != current.demos.len() as u64)
}

/// A version the learner stored, and the rollbacks made when it read the demonstrations.
#[derive(Debug)]
pub(crate) struct Learned {
    pub(crate) library: MotionLibrary,
    pub(crate) rollbacks: u64,
}

/// Learns from the store as it is now, if no rollback came after the demonstrations that asked
/// for it (whose newest was stored after `rollbacks` rollbacks), and stores the version unless
/// a rollback comes while it learns.
///
/// The rule between the two: a rollback supersedes learning asked for before it. The
/// demonstrations stay stored and are learned, with every other, when a demonstration arrives
/// after the rollback; learning under way when the rollback comes is discarded, never stored.
fn learn_since(
    store: &Store,
    task: &str,
    settings: &LearnSettings,
    rollbacks: u64,
) -> Result<Learned, Error> {
    let snapshot = store.snapshot()?;
    if snapshot.rollbacks != rollbacks {
        return Err(Error::Superseded {
            version: snapshot.next_version,
        });
    }
    let library = learn(
        task,
        snapshot.next_version,
        now_ns(),
        &snapshot.demos,
        settings,
    )?;
    store.add_learned(&library, snapshot.rollbacks)?;
    Ok(Learned {
        library,
        rollbacks: snapshot.rollbacks,
    })
}

/// The learner: after each wake-up (and a pause for more demonstrations) learns a new version
/// and sends it on. A wake-up carries the rollbacks made when its demonstration was stored.
/// Runs until `wake`'s sender is gone.
pub(crate) async fn learner(
    store: Arc<Store>,
    task: String,
    settings: LearnSettings,
    delay: Duration,
    mut wake: watch::Receiver<u64>,
    learned: mpsc::Sender<Learned>,
    superseded: Arc<AtomicU64>,
) {
    while wake.changed().await.is_ok() {
        // Gather the wake-ups of `delay`; a closed channel is a shutdown, which ends the learner
        // at once (what it leaves unlearned, the next start learns: `learning_due`).
        let deadline = tokio::time::Instant::now() + delay;
        loop {
            match tokio::time::timeout_at(deadline, wake.changed()).await {
                Err(_) => break,
                Ok(Ok(())) => {}
                Ok(Err(_)) => return,
            }
        }
        let rollbacks = *wake.borrow_and_update();
        let (store, task) = (Arc::clone(&store), task.clone());
        match blocking(move || learn_since(&store, &task, &settings, rollbacks)).await {
            Ok(l) => {
                tracing::info!(
                    version = l.library.version,
                    demos = l.library.demos.len(),
                    "learned a new library version"
                );
                if learned.send(l).await.is_err() {
                    return;
                }
            }
            Err(e @ Error::Superseded { .. }) => {
                superseded.fetch_add(1, Ordering::Relaxed);
                tracing::info!("{e}; the next demonstration learns again");
            }
            Err(e) => tracing::error!("learning failed: {e}"),
        }
    }
}

/// One demonstration for the store writer, with the query to answer if it came as one.
#[derive(Debug)]
pub(crate) struct Job {
    /// Who sent it, as its key names them ([`Keys::demos_sender`]): whose quota it counts
    /// against.
    ///
    /// [`Keys::demos_sender`]: atmas_proto::keys::Keys::demos_sender
    pub(crate) sender: String,
    pub(crate) sent: Sent,
}

/// How a demonstration came.
#[derive(Debug)]
pub(crate) enum Sent {
    /// As a query: answered with the receipt or the refusal.
    Query(Request<Demonstration, DemoReceipt>),
    /// As a plain put: nobody to answer.
    Put(Demonstration),
}

impl Job {
    pub(crate) fn demo(&self) -> &Demonstration {
        match &self.sent {
            Sent::Query(r) => &r.body,
            Sent::Put(d) => d,
        }
    }

    /// Answers the query, if any, with `answer`.
    pub(crate) async fn answer(self, answer: Result<DemoReceipt, Error>) {
        if let Sent::Query(request) = self.sent {
            let sent = match answer {
                Ok(receipt) => request.reply(&receipt).await,
                Err(e) => request.refuse(e.to_string()).await,
            };
            if let Err(e) = sent {
                tracing::warn!("reply failed: {e}");
            }
        }
    }
}

/// What the demonstration path counts, shared by the node's loop and the writer.
#[derive(Debug, Default)]
pub(crate) struct DemoCounts {
    pub(crate) stored: AtomicU64,
    pub(crate) retried: AtomicU64,
    pub(crate) invalid: AtomicU64,
    pub(crate) duplicate: AtomicU64,
    pub(crate) store_failed: AtomicU64,
    pub(crate) busy: AtomicU64,
    pub(crate) quota_rate: AtomicU64,
    pub(crate) quota_pending: AtomicU64,
    pub(crate) quota_operators: AtomicU64,
}

impl DemoCounts {
    pub(crate) fn bump(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }

    /// Every demonstration refused, for whatever reason.
    pub(crate) fn refused(&self) -> u64 {
        [
            &self.invalid,
            &self.duplicate,
            &self.store_failed,
            &self.busy,
            &self.quota_rate,
            &self.quota_pending,
            &self.quota_operators,
        ]
        .iter()
        .map(|c| c.load(Ordering::Relaxed))
        .sum()
    }
}

/// The single store writer: checks and durably stores the queued demonstrations one at a time,
/// acknowledging each only after its commit, and wakes the learner for each new one. Runs until
/// the queue's sender is gone and the queue is empty.
pub(crate) async fn writer(
    store: Arc<Store>,
    goals: Vec<Goal>,
    mut jobs: mpsc::Receiver<Job>,
    quotas: Arc<Mutex<Quotas>>,
    counts: Arc<DemoCounts>,
    wake: watch::Sender<u64>,
) {
    while let Some(job) = jobs.recv().await {
        let store = Arc::clone(&store);
        let (id, sender) = (job.demo().id.clone(), job.sender.clone());
        // Released before the answer, so that a sender waiting for it and sending the next at
        // once finds its place free.
        let release = || {
            quotas
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .release(&sender, false)
        };
        let checked = match refusal(&goals, job.demo()) {
            // The reason names the demonstration.
            Some(reason) => Err((job, Error::Refused(reason))),
            None => Ok(job),
        };
        let (job, result) = match checked {
            Err((job, e)) => (job, Err(e)),
            Ok(job) => match tokio::task::spawn_blocking(move || {
                let result = store.add_demo(job.demo());
                (job, result)
            })
            .await
            {
                Ok(done) => done,
                Err(e) => {
                    // The query went down with the task: nothing left to answer.
                    tracing::error!("store task failed: {e}");
                    DemoCounts::bump(&counts.store_failed);
                    release();
                    continue;
                }
            },
        };
        let answer = match result {
            Ok(added) => {
                if added.new {
                    DemoCounts::bump(&counts.stored);
                    wake.send_modify(|r| *r = (*r).max(added.rollbacks));
                } else {
                    DemoCounts::bump(&counts.retried);
                }
                Ok(DemoReceipt {
                    id,
                    stored_for_goal: added.stored_for_goal,
                })
            }
            Err(e) => {
                match &e {
                    Error::Refused(_) => DemoCounts::bump(&counts.invalid),
                    Error::DuplicateDemo(_) | Error::ReceiptUnknown(_) => {
                        DemoCounts::bump(&counts.duplicate)
                    }
                    _ => DemoCounts::bump(&counts.store_failed),
                }
                tracing::warn!("demonstration {id} refused: {e}");
                Err(e)
            }
        };
        release();
        job.answer(answer).await;
    }
}

/// The version list as the protocol reports it.
pub(crate) fn versions(store: &Store) -> Result<LibraryVersions, Error> {
    Ok(LibraryVersions {
        current: store.current_version()?,
        versions: store
            .versions()?
            .into_iter()
            .map(|v| LibraryVersion {
                version: v.version,
                created_ns: v.created_ns,
                demos: v.demos as u64,
            })
            .collect(),
    })
}
