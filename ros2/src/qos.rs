//! QoS as rmw_zenoh encodes it in a liveliness token: each policy's rmw number, left empty
//! where it is rmw_zenoh's default (reliable, volatile, keep last 42, no deadline, lifespan or
//! lease, automatic liveliness).

/// How samples are delivered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Reliability {
    /// Resent until received (rmw 1).
    #[default]
    Reliable,
    /// Sent once (rmw 2): what sensor streams use.
    BestEffort,
}

/// How many samples a reader keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum History {
    /// The newest `n` (rmw 1).
    KeepLast(u32),
    /// All (rmw 2).
    KeepAll,
}

/// The depth rmw_zenoh takes when none is given.
const DEFAULT_DEPTH: u32 = 42;

/// A publisher's or subscription's QoS. Durability is always volatile: ATMAS keeps no history
/// for late joiners, and takes none.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Delivery.
    pub reliability: Reliability,
    /// Depth.
    pub history: History,
}

impl Qos {
    /// rclcpp's `QoS(depth)`: reliable, volatile, keep last `depth`.
    pub fn reliable(depth: u32) -> Self {
        Self {
            reliability: Reliability::Reliable,
            history: History::KeepLast(depth),
        }
    }

    /// rclcpp's `SensorDataQoS()`: best effort, keep last 5.
    pub fn sensor_data() -> Self {
        Self {
            reliability: Reliability::BestEffort,
            history: History::KeepLast(5),
        }
    }

    /// The token's QoS chunk: `<rel>:<dur>:<hist>,<depth>:<deadline>:<lifespan>:<liveliness>`.
    pub fn keyexpr(&self) -> String {
        let reliability = match self.reliability {
            Reliability::Reliable => "",
            Reliability::BestEffort => "2",
        };
        let (kind, depth) = match self.history {
            // Depth 0 is rmw's "system default", which rmw_zenoh takes as its own default.
            History::KeepLast(0 | DEFAULT_DEPTH) => (String::new(), String::new()),
            History::KeepLast(n) => (String::new(), n.to_string()),
            History::KeepAll => ("2".to_owned(), String::new()),
        };
        format!("{reliability}::{kind},{depth}:,:,:,,")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn qos_is_written_as_rmw_zenoh_writes_it() {
        assert_eq!(Qos::reliable(10).keyexpr(), "::,10:,:,:,,");
        assert_eq!(Qos::reliable(7).keyexpr(), "::,7:,:,:,,");
        assert_eq!(Qos::reliable(42).keyexpr(), "::,:,:,:,,");
        assert_eq!(Qos::reliable(0).keyexpr(), "::,:,:,:,,");
        assert_eq!(Qos::sensor_data().keyexpr(), "2::,5:,:,:,,");
        let all = Qos {
            reliability: Reliability::Reliable,
            history: History::KeepAll,
        };
        assert_eq!(all.keyexpr(), "::2,:,:,:,,");
    }
}
