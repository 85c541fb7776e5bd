//! A token bucket: how often something may pass, for senders that may be hostile or merely too
//! fast.
//!
//! ```
//! use std::time::{Duration, Instant};
//! use atmas_proto::rate::Bucket;
//!
//! let start = Instant::now();
//! let mut bucket = Bucket::new(10.0, 2.0);
//! // Two at once, then one per tenth of a second.
//! assert!(bucket.take(start) && bucket.take(start));
//! assert!(!bucket.take(start));
//! assert!(bucket.take(start + Duration::from_millis(100)));
//! ```

use std::time::Instant;

/// At most `rate` a second on average, and `depth` at once after a pause. It starts full.
#[derive(Debug, Clone)]
pub struct Bucket {
    rate: f64,
    depth: f64,
    tokens: f64,
    at: Option<Instant>,
}

impl Bucket {
    /// A full bucket refilling at `rate` a second up to `depth`.
    pub fn new(rate: f64, depth: f64) -> Self {
        Self {
            rate,
            depth,
            tokens: depth,
            at: None,
        }
    }

    /// Whether one may pass at `now`; if so, it is counted.
    pub fn take(&mut self, now: Instant) -> bool {
        if let Some(at) = self.at {
            let refill = now.saturating_duration_since(at).as_secs_f64() * self.rate;
            self.tokens = (self.tokens + refill).min(self.depth);
        }
        self.at = Some(now);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}
