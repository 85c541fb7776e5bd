//! The periodic health report every node publishes on `atmas/<site>/health/<node>/<id>`.

use std::time::Instant;

use zenoh::Session;

use crate::Error;
use crate::bus::Publisher;
use crate::keys::Keys;
use crate::msg::{Counter, NodeHealth, NodeKind};
use crate::time::now_ns;

/// Publishes one node's [`NodeHealth`].
#[derive(Debug)]
pub struct HealthReporter {
    publisher: Publisher<NodeHealth>,
    kind: NodeKind,
    id: String,
    started: Instant,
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
            publisher: Publisher::declare(session, keys.health(kind, id)).await?,
            kind,
            id: id.to_owned(),
            started: Instant::now(),
        })
    }

    /// Publishes `counters` as the node's current health.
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
}

/// Builds a counter.
pub fn counter(name: impl Into<String>, value: u64) -> Counter {
    Counter {
        name: name.into(),
        value,
    }
}
