//! Loopback ports for listeners that a test names before it starts them.
//!
//! A port found free by binding port 0 and closing it is also free for the kernel to hand out
//! again before the test binds it: as the next port-0 bind of a parallel test, or as the source
//! port of any outgoing connection, which come from the same ephemeral range. So ports here
//! come from below that range, each given once per process, and are checked free before use.

use std::net::TcpListener;
use std::sync::atomic::{AtomicU32, Ordering};

use crate::Error;

/// The lowest port handed out; well above the registered services tests might meet.
const FIRST: u32 = 20_000;

/// A loopback port that no other caller in this process was given, outside the kernel's
/// ephemeral range, and free (TCP and UDP) a moment ago.
pub fn free_port() -> Result<u16, Error> {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let end = ephemeral_start().unwrap_or(32_768).max(FIRST + 1_000);
    let span = end - FIRST;
    // Processes started together (a test binary and the one after it) start apart.
    let offset = std::process::id().wrapping_mul(7_919) % span;
    for _ in 0..span {
        let port = FIRST + (offset + NEXT.fetch_add(1, Ordering::Relaxed)) % span;
        let Ok(port) = u16::try_from(port) else {
            continue;
        };
        let tcp = TcpListener::bind(("127.0.0.1", port)).is_ok();
        if tcp && std::net::UdpSocket::bind(("127.0.0.1", port)).is_ok() {
            return Ok(port);
        }
    }
    // Every port below the range is taken: the kernel's choice is the last resort.
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .map_err(Error::Port)
}

/// The first port of the kernel's ephemeral range, where Linux says.
fn ephemeral_start() -> Option<u32> {
    let range = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range").ok()?;
    range.split_whitespace().next()?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ports_are_not_handed_out_twice_and_sit_below_the_ephemeral_range() {
        let ports: Vec<u16> = (0..200).map(|_| free_port().expect("a port")).collect();
        let mut unique = ports.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), ports.len(), "a port given twice: {ports:?}");
        if let Some(start) = ephemeral_start() {
            assert!(
                ports
                    .iter()
                    .all(|&p| u32::from(p) < start.max(FIRST + 1_000))
            );
        }
        assert!(ports.iter().all(|&p| u32::from(p) >= FIRST));
    }
}
