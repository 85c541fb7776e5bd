//! Robots coming and going, as their liveliness tokens say: at most one change waits per
//! robot, its latest.
//!
//! A robot that flaps its token while the node is busy queues one change, not one per flap:
//! the queue holds a robot at most once, so it is bounded by the robots of the site, and a
//! robot's token that went and came back before the node looked is simply present.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::MAX_ROBOTS;
use tokio::sync::Notify;
use zenoh::Session;
use zenoh::sample::SampleKind;

use crate::Error;

/// Robots' presence changes, from a liveliness subscriber with history.
#[derive(Debug)]
pub(crate) struct Presence {
    shared: Arc<Shared>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

#[derive(Debug, Default)]
struct Shared {
    changes: Mutex<Changes>,
    waiting: Notify,
    /// Changes of robots beyond [`MAX_ROBOTS`] waiting at once: not queued.
    dropped: AtomicU64,
}

impl Shared {
    fn changes(&self) -> MutexGuard<'_, Changes> {
        self.changes.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl Presence {
    /// Subscribes to every robot's token, those already present included.
    pub(crate) async fn declare(session: &Session, keys: &Keys) -> Result<Self, Error> {
        let shared = Arc::new(Shared::default());
        let noting = Arc::clone(&shared);
        let keys = keys.clone();
        // History delivers the tokens of robots up before this node all at once, while the
        // subscriber is being declared: the callback must never wait, and does not.
        let subscriber = session
            .liveliness()
            .declare_subscriber(keys.every_robot(Topic::Alive))
            .history(true)
            .callback(move |sample| {
                let Some(robot) = keys.robot_of(sample.key_expr().as_str()) else {
                    return;
                };
                if noting.changes().note(robot, sample.kind(), MAX_ROBOTS) {
                    noting.waiting.notify_one();
                } else {
                    noting.dropped.fetch_add(1, Ordering::Relaxed);
                }
            })
            .await
            .map_err(atmas_proto::Error::from)?;
        Ok(Self {
            shared,
            _subscriber: subscriber,
        })
    }

    /// The next robot whose token changed, and whether it is there now. Cancel-safe: a
    /// change is taken only when this returns it.
    pub(crate) async fn next(&self) -> (String, SampleKind) {
        loop {
            if let Some(change) = self.shared.changes().next() {
                return change;
            }
            self.shared.waiting.notified().await;
        }
    }

    /// Changes not queued because more robots than a site has were waiting.
    pub(crate) fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }
}

/// Every robot's latest change not yet taken, in the order robots first changed.
#[derive(Debug, Default)]
struct Changes {
    latest: HashMap<Box<str>, SampleKind>,
    order: VecDeque<Box<str>>,
}

impl Changes {
    /// Notes `robot`'s token as `kind`; `false` if it was not, `most` robots waiting already.
    fn note(&mut self, robot: &str, kind: SampleKind, most: usize) -> bool {
        if let Some(latest) = self.latest.get_mut(robot) {
            *latest = kind;
            return true;
        }
        if self.latest.len() >= most {
            return false;
        }
        self.latest.insert(robot.into(), kind);
        self.order.push_back(robot.into());
        true
    }

    fn next(&mut self) -> Option<(String, SampleKind)> {
        let robot = self.order.pop_front()?;
        let kind = self.latest.remove(&robot)?;
        Some((robot.into(), kind))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flapping_token_waits_once_as_its_latest_change() {
        let mut c = Changes::default();
        assert!(c.note("flap", SampleKind::Put, 8));
        assert!(c.note("steady", SampleKind::Put, 8));
        for _ in 0..1_000 {
            assert!(c.note("flap", SampleKind::Delete, 8));
            assert!(c.note("flap", SampleKind::Put, 8));
        }
        assert!(c.note("flap", SampleKind::Delete, 8));
        assert_eq!(c.next(), Some(("flap".into(), SampleKind::Delete)));
        assert_eq!(c.next(), Some(("steady".into(), SampleKind::Put)));
        assert_eq!(c.next(), None);
        assert!(c.latest.is_empty());
    }

    #[test]
    fn no_more_robots_wait_than_the_bound() {
        let mut c = Changes::default();
        assert!(c.note("a", SampleKind::Put, 2));
        assert!(c.note("b", SampleKind::Put, 2));
        assert!(!c.note("c", SampleKind::Put, 2), "a third robot");
        assert!(c.note("a", SampleKind::Delete, 2), "a waiting one changes");
        assert_eq!(c.next(), Some(("a".into(), SampleKind::Delete)));
        assert!(c.note("c", SampleKind::Put, 2), "room again");
    }
}
