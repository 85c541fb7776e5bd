//! The control loop's log: its tracing events, formatted on the loop into a bounded lock-free
//! queue and written out by the node's Tokio side, so that the loop never waits on stderr (a
//! terminal or a pipe nobody reads blocks a write). A full queue drops the event, counted.
//! Each event is formatted into a fixed buffer in the queue's own slot: logging allocates
//! nothing on the loop, and a text longer than the buffer is cut.

use std::fmt::Write as _;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crossbeam_queue::ArrayQueue;
use tracing::field::{Field, Visit};
use tracing::level_filters::LevelFilter;
use tracing::span::{Attributes, Id, Record};
use tracing::{Event, Level, Metadata, Subscriber};

/// Events that wait to be written, at most.
const WAITING: usize = 256;

/// Bytes of an event's text that are kept, the cut mark included.
const LINE_BYTES: usize = 400;

/// What ends a text that was cut.
const CUT: &str = "…";

/// One event, formatted.
#[derive(Debug)]
pub(crate) struct Line {
    pub(crate) level: Level,
    pub(crate) target: &'static str,
    pub(crate) text: Text,
}

/// Text in a buffer of [`LINE_BYTES`]: formatting into it allocates nothing, and what does
/// not fit is cut at a character boundary and marked with [`CUT`].
#[derive(Clone, Copy)]
pub(crate) struct Text {
    bytes: [u8; LINE_BYTES],
    len: usize,
    cut: bool,
}

impl Default for Text {
    fn default() -> Self {
        Self {
            bytes: [0; LINE_BYTES],
            len: 0,
            cut: false,
        }
    }
}

impl Text {
    pub(crate) fn as_str(&self) -> &str {
        // Only whole characters are ever copied in.
        std::str::from_utf8(&self.bytes[..self.len]).unwrap_or_default()
    }

    fn push_str(&mut self, s: &str) {
        if self.cut {
            return;
        }
        // Room is kept for the mark, so that a cut text still ends in it.
        let room = LINE_BYTES - CUT.len() - self.len;
        let (taken, cut) = if s.len() <= room {
            (s, false)
        } else {
            let mut end = room;
            while !s.is_char_boundary(end) {
                end -= 1;
            }
            (&s[..end], true)
        };
        self.bytes[self.len..self.len + taken.len()].copy_from_slice(taken.as_bytes());
        self.len += taken.len();
        if cut {
            self.bytes[self.len..self.len + CUT.len()].copy_from_slice(CUT.as_bytes());
            self.len += CUT.len();
            self.cut = true;
        }
    }
}

impl std::fmt::Write for Text {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        self.push_str(s);
        Ok(())
    }
}

impl std::fmt::Debug for Text {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        std::fmt::Debug::fmt(self.as_str(), f)
    }
}

/// The queue between the loop and its writer.
#[derive(Debug)]
pub(crate) struct LoopLog {
    queue: ArrayQueue<Line>,
    dropped: AtomicU64,
}

impl LoopLog {
    pub(crate) fn new() -> Arc<Self> {
        Arc::new(Self {
            queue: ArrayQueue::new(WAITING),
            dropped: AtomicU64::new(0),
        })
    }

    /// The subscriber the loop's thread logs to, taking events up to `level` (the process's
    /// own subscriber's, `LevelFilter::current()`: its filter then decides what is written).
    pub(crate) fn subscriber(self: &Arc<Self>, level: LevelFilter) -> Collector {
        Collector {
            log: Arc::clone(self),
            level,
        }
    }

    /// Writes what waits, through the process's own subscriber.
    pub(crate) fn write_out(&self) {
        while let Some(line) = self.queue.pop() {
            let (from, text) = (line.target, line.text.as_str());
            match line.level {
                Level::ERROR => tracing::error!(target: "atmas_edge::loop", from, "{text}"),
                Level::WARN => tracing::warn!(target: "atmas_edge::loop", from, "{text}"),
                Level::INFO => tracing::info!(target: "atmas_edge::loop", from, "{text}"),
                Level::DEBUG => tracing::debug!(target: "atmas_edge::loop", from, "{text}"),
                Level::TRACE => tracing::trace!(target: "atmas_edge::loop", from, "{text}"),
            }
        }
    }

    /// Events dropped because the queue was full.
    pub(crate) fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// A subscriber that queues events instead of writing them; spans are not kept.
#[derive(Debug)]
pub(crate) struct Collector {
    log: Arc<LoopLog>,
    level: LevelFilter,
}

impl Subscriber for Collector {
    fn enabled(&self, metadata: &Metadata<'_>) -> bool {
        *metadata.level() <= self.level
    }

    fn max_level_hint(&self) -> Option<LevelFilter> {
        Some(self.level)
    }

    fn new_span(&self, _: &Attributes<'_>) -> Id {
        Id::from_u64(1)
    }

    fn record(&self, _: &Id, _: &Record<'_>) {}

    fn record_follows_from(&self, _: &Id, _: &Id) {}

    fn event(&self, event: &Event<'_>) {
        let mut fields = Fields::default();
        event.record(&mut fields);
        let Fields { mut text, rest } = fields;
        text.push_str(rest.as_str());
        let line = Line {
            level: *event.metadata().level(),
            target: event.metadata().target(),
            text,
        };
        if self.log.queue.push(line).is_err() {
            self.log.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn enter(&self, _: &Id) {}

    fn exit(&self, _: &Id) {}
}

/// An event's message, and its other fields as ` name=value`.
#[derive(Debug, Default)]
struct Fields {
    text: Text,
    rest: Text,
}

impl Visit for Fields {
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.text.push_str(value);
        } else {
            let _ = write!(self.rest, " {}={value}", field.name());
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.text, "{value:?}");
        } else {
            let _ = write!(self.rest, " {}={value:?}", field.name());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loops_events_wait_in_a_bounded_queue_with_their_fields() {
        let log = LoopLog::new();
        tracing::subscriber::with_default(log.subscriber(LevelFilter::INFO), || {
            tracing::debug!("not taken");
            for i in 0..WAITING + 10 {
                tracing::warn!(robot = %"panda-1", i, "driver fault: {}; holding", "stale");
            }
        });
        let first = log.queue.pop().expect("a line");
        assert_eq!(first.level, Level::WARN);
        assert_eq!(
            first.text.as_str(),
            "driver fault: stale; holding robot=panda-1 i=0"
        );
        assert_eq!(log.queue.len(), WAITING - 1);
        assert_eq!(log.dropped(), 10);
    }

    #[test]
    fn a_text_too_long_for_its_buffer_is_cut_between_characters_and_marked() {
        let mut text = Text::default();
        for _ in 0..LINE_BYTES {
            text.push_str("é");
        }
        let cut = text.as_str().to_owned();
        assert!(
            cut.ends_with(CUT) && cut.len() <= LINE_BYTES,
            "{} bytes",
            cut.len()
        );
        assert!(cut.trim_end_matches(CUT).chars().all(|c| c == 'é'));
        text.push_str("more");
        assert_eq!(text.as_str(), cut.as_str(), "nothing after the cut");
        let mut short = Text::default();
        short.push_str("ok");
        assert_eq!(short.as_str(), "ok");
    }
}
