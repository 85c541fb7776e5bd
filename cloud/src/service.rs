//! The motion-library service: demonstrations in, checked and stored durably before they are
//! acknowledged; learning off the request path; versions out.

use std::sync::Arc;
use std::time::Duration;

use atmas_proto::msg::{Demonstration, Goal, LibraryVersion, LibraryVersions, MotionLibrary};
use atmas_proto::time::now_ns;
use tokio::sync::mpsc;

use crate::Error;
use crate::dmp::check_demo;
use crate::library::{LearnSettings, learn};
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

/// Learns a new version from every stored demonstration, stores it and makes it current.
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

/// The learner: after each wake-up (and a pause for more demonstrations) learns a new version
/// and sends it on. Runs until `wake` closes.
pub(crate) async fn learner(
    store: Arc<Store>,
    task: String,
    settings: LearnSettings,
    delay: Duration,
    mut wake: mpsc::Receiver<()>,
    learned: mpsc::Sender<MotionLibrary>,
) {
    while wake.recv().await.is_some() {
        // Gather the wake-ups of `delay`; a closed channel is a shutdown, which ends the learner
        // at once (what it leaves unlearned, the next start learns: `learning_due`).
        let deadline = tokio::time::Instant::now() + delay;
        loop {
            match tokio::time::timeout_at(deadline, wake.recv()).await {
                Err(_) => break,
                Ok(Some(())) => {}
                Ok(None) => return,
            }
        }
        let (store, task) = (Arc::clone(&store), task.clone());
        match blocking(move || learn_version(&store, &task, &settings)).await {
            Ok(library) => {
                tracing::info!(
                    version = library.version,
                    demos = library.demos.len(),
                    "learned a new library version"
                );
                if learned.send(library).await.is_err() {
                    return;
                }
            }
            Err(e) => tracing::error!("learning failed: {e}"),
        }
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
