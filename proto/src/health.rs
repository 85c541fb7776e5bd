//! The periodic health report every node publishes on `atmas/<site>/health/<node>/<id>`.

use std::fmt::Display;
use std::sync::Arc;
use std::time::{Duration, Instant};

use zenoh::Session;

use crate::Error;
use crate::bus::{Listener, Publisher, Queryable, Subscription, SubscriptionStats};
use crate::keys::Keys;
use crate::msg::{Counter, MAX_COUNTERS, NodeHealth, NodeKind};
use crate::time::now_ns;
use crate::wire::Message;

/// A port whose receive counts (valid, refused by class, overflowed) go into every health
/// report of its node.
pub trait Counted {
    /// The port's receive counts.
    fn receive_stats(&self) -> Arc<SubscriptionStats>;
}

impl<M: Message> Counted for Subscription<M> {
    fn receive_stats(&self) -> Arc<SubscriptionStats> {
        self.stats()
    }
}

impl<M: Message> Counted for Listener<M> {
    fn receive_stats(&self) -> Arc<SubscriptionStats> {
        self.stats()
    }
}

impl<Req: Message, Rep: Message> Counted for Queryable<Req, Rep> {
    fn receive_stats(&self) -> Arc<SubscriptionStats> {
        self.stats()
    }
}

/// Publishes one node's [`NodeHealth`]: the counters the node passes in, then those of every
/// port [tracked](Self::track) when it was declared, so no node lists its ports by hand.
#[derive(Debug)]
pub struct HealthReporter {
    publisher: Publisher<NodeHealth>,
    kind: NodeKind,
    id: String,
    started: Instant,
    ports: Vec<(&'static str, Arc<SubscriptionStats>)>,
    failed: Failures,
}

impl HealthReporter {
    /// Declares the health publisher of node `kind` named `id`.
    pub async fn declare(
        session: &Session,
        keys: &Keys,
        kind: NodeKind,
        id: &str,
    ) -> Result<Self, Error> {
        crate::validate::id("id", id)?;
        Ok(Self {
            publisher: Publisher::declare(session, keys.health_port(kind, id)).await?,
            kind,
            id: id.to_owned(),
            started: Instant::now(),
            ports: Vec::new(),
            failed: Failures::new("health publish"),
        })
    }

    /// Reports `port`'s receive counts as `<prefix>.received`, `<prefix>.rejected.*`, ... in
    /// every report from now on, and hands the port back.
    pub fn track<P: Counted>(&mut self, prefix: &'static str, port: P) -> P {
        self.ports.push((prefix, port.receive_stats()));
        port
    }

    /// `own` followed by every tracked port's counters.
    pub fn counters(&self, mut own: Vec<Counter>) -> Vec<Counter> {
        for (prefix, stats) in &self.ports {
            own.extend(stats.counters(prefix));
        }
        own
    }

    /// Publishes `counters` as the node's current health, exactly as given.
    pub async fn publish(&self, counters: Vec<Counter>) -> Result<(), Error> {
        let report = NodeHealth {
            kind: self.kind,
            id: self.id.clone(),
            stamp_ns: now_ns(),
            uptime_s: self.started.elapsed().as_secs_f64(),
            counters,
        };
        self.publisher.put(&report).await
    }

    /// Publishes `own` and the tracked ports' counters, as many as a report holds. A failed
    /// report is counted and logged at a bounded rate: a node must not stop for want of a
    /// health report.
    pub async fn report(&mut self, own: Vec<Counter>) {
        let counters = fit(self.counters(own));
        if let Err(e) = self.publish(counters).await {
            self.failed.note(&e);
        }
    }

    /// Reports that failed so far.
    pub fn failed(&self) -> u64 {
        self.failed.count()
    }
}

/// `counters`, cut to what one report holds: past [`MAX_COUNTERS`] the report would be refused
/// whole and the node would report nothing at all, so the last ones make way for
/// `health.truncated`, how many were left out. The node's own come first and are kept.
fn fit(mut counters: Vec<Counter>) -> Vec<Counter> {
    if counters.len() > MAX_COUNTERS {
        let kept = MAX_COUNTERS - 1;
        let dropped = counters.len() - kept;
        counters.truncate(kept);
        counters.push(counter("health.truncated", dropped as u64));
    }
    counters
}

/// The clock of a node's periodic health reports: every `period_s` seconds (validated by
/// [`validate_node`]), skipping the ticks a busy node missed rather than bursting them.
pub fn interval(period_s: f64) -> tokio::time::Interval {
    let mut report = tokio::time::interval(Duration::from_secs_f64(period_s));
    report.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    report
}

/// Shortest period between health reports, in seconds: shorter would flood the site.
pub const MIN_PERIOD_S: f64 = 0.01;

/// Checks the settings every node shares, the same way for each: its `site`, its own id
/// (`id_field` names it: `id` or `robot`), and `health_period_s`, at least [`MIN_PERIOD_S`].
pub fn validate_node(
    site: &str,
    id_field: &'static str,
    id: &str,
    health_period_s: f64,
) -> Result<(), Error> {
    crate::validate::id("site", site)?;
    crate::validate::id(id_field, id)?;
    if health_period_s.is_finite() && health_period_s >= MIN_PERIOD_S {
        Ok(())
    } else {
        Err(Error::Invalid {
            field: "health_period_s",
            reason: format!("{health_period_s} is not a period of at least {MIN_PERIOD_S} s"),
        })
    }
}

/// Failed events of one kind (a publish, a reply, a robot joining): counted, and logged at
/// most once per [`Failures::LOG_EVERY`] with how many went unlogged since, so a broken link
/// neither floods the log nor ends the node.
#[derive(Debug)]
pub struct Failures {
    what: &'static str,
    count: u64,
    unlogged: u64,
    logged_at: Option<Instant>,
}

impl Failures {
    /// Shortest time between two log lines of one kind.
    pub const LOG_EVERY: Duration = Duration::from_secs(1);

    /// No failures yet of `what`.
    pub const fn new(what: &'static str) -> Self {
        Self {
            what,
            count: 0,
            unlogged: 0,
            logged_at: None,
        }
    }

    /// Counts one failure, logging it unless one was logged less than [`Self::LOG_EVERY`] ago.
    pub fn note(&mut self, error: &dyn Display) {
        self.note_at(Instant::now(), error);
    }

    /// [`Self::note`] at `now`; `true` if it was logged.
    fn note_at(&mut self, now: Instant, error: &dyn Display) -> bool {
        self.count += 1;
        if self
            .logged_at
            .is_some_and(|t| now.saturating_duration_since(t) < Self::LOG_EVERY)
        {
            self.unlogged += 1;
            return false;
        }
        let (what, count, unlogged) = (self.what, self.count, self.unlogged);
        tracing::warn!("{what} failed (#{count}, {unlogged} more since the last report): {error}");
        self.unlogged = 0;
        self.logged_at = Some(now);
        true
    }

    /// Failures so far.
    pub fn count(&self) -> u64 {
        self.count
    }
}

/// Declares a struct of `u64` counts, each field beside the name its health counter is
/// reported under, and its `counters()`: a name is written once, so a count cannot be left out
/// of the report or reported under another field's name.
///
/// ```
/// atmas_proto::counts! {
///     /// What a node did.
///     pub struct Done {
///         /// Messages sent.
///         sent => "messages.sent",
///     }
/// }
///
/// let done = Done { sent: 3 };
/// assert_eq!(done.counters().collect::<Vec<_>>(), [atmas_proto::health::counter("messages.sent", 3)]);
/// ```
#[macro_export]
macro_rules! counts {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $( $(#[$field_meta:meta])* $field:ident => $key:literal ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
        $vis struct $name {
            $( $(#[$field_meta])* $vis $field: u64, )*
        }

        impl $name {
            /// Every count, under the name it is reported by.
            $vis fn counters(&self) -> impl Iterator<Item = $crate::msg::Counter> + use<> {
                [$( $crate::health::counter($key, self.$field) ),*].into_iter()
            }
        }
    };
}

/// Builds a counter.
pub fn counter(name: impl Into<String>, value: u64) -> Counter {
    Counter {
        name: name.into(),
        value,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_report_with_more_counters_than_it_holds_keeps_the_first_and_says_how_many_went() {
        let many = |n: usize| (0..n).map(|i| counter(format!("c{i}"), i as u64)).collect();
        let full: Vec<Counter> = many(MAX_COUNTERS);
        assert_eq!(fit(full.clone()), full, "a full report is sent whole");
        let over = fit(many(MAX_COUNTERS + 5));
        assert_eq!(over.len(), MAX_COUNTERS);
        assert_eq!(
            over[MAX_COUNTERS - 2],
            counter(format!("c{}", MAX_COUNTERS - 2), (MAX_COUNTERS - 2) as u64)
        );
        assert_eq!(over[MAX_COUNTERS - 1], counter("health.truncated", 6));
        let report = NodeHealth {
            kind: NodeKind::Edge,
            id: "r".into(),
            stamp_ns: 1,
            uptime_s: 1.0,
            counters: over,
        };
        assert!(crate::wire::encode(&report).is_ok(), "it fits a report");
    }

    #[test]
    fn failures_are_all_counted_but_logged_once_a_second() {
        let mut f = Failures::new("publish");
        let t0 = Instant::now();
        assert!(f.note_at(t0, &"down"));
        assert!(!f.note_at(t0 + Duration::from_millis(10), &"down"));
        assert!(!f.note_at(t0 + Duration::from_millis(999), &"down"));
        assert_eq!(f.unlogged, 2);
        assert!(f.note_at(t0 + Duration::from_secs(1), &"down"));
        assert_eq!(f.unlogged, 0);
        assert_eq!(f.count(), 4);
    }

    #[test]
    fn node_settings_are_checked_alike() {
        assert!(validate_node("lab", "id", "c1", 1.0).is_ok());
        assert!(validate_node("lab", "id", "c1", MIN_PERIOD_S).is_ok());
        for bad in [0.0, 0.005, -1.0, f64::NAN, f64::INFINITY] {
            let err = validate_node("lab", "id", "c1", bad).expect_err("refused");
            assert!(
                matches!(
                    err,
                    Error::Invalid {
                        field: "health_period_s",
                        ..
                    }
                ),
                "{bad}: {err}"
            );
        }
        assert!(validate_node("a/b", "id", "c1", 1.0).is_err());
        assert!(matches!(
            validate_node("lab", "robot", "*", 1.0),
            Err(Error::Invalid { field: "robot", .. })
        ));
    }
}
