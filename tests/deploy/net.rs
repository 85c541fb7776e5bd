//! Machines as network namespaces on one bridge, as `ip netns` and veth pairs make them.
//!
//! The test process stays in the root namespace, on the bridge too: it is one more host on
//! the site's network, from which the tests connect with whichever machine's certificate
//! they act as.

use std::net::Ipv4Addr;
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};

/// One namespace: a machine.
#[derive(Debug, Clone)]
pub(crate) struct Host {
    /// The namespace's name.
    pub(crate) ns: String,
    /// Its address on the bridge.
    pub(crate) ip: Ipv4Addr,
    /// The root-side end of its veth pair: down cuts the machine off.
    link: String,
}

/// A bridge and the namespaces on it; all of it is deleted on drop.
#[derive(Debug)]
pub(crate) struct Net {
    tag: String,
    subnet: u8,
    bridge: String,
    hosts: Vec<Host>,
}

/// Runs `ip` with `args`, panicking with its output on failure: a test network that cannot
/// be built is a broken test machine, not a result.
fn ip(args: &[&str]) {
    let out = Command::new("ip")
        .args(args)
        .output()
        .expect("running ip (iproute2)");
    assert!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

impl Net {
    /// A fresh bridge with the test process on it at `.254`.
    pub(crate) fn new() -> Self {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let tag = format!("{}{n}", std::process::id() % 100_000);
        // A subnet per network, so two runs on one machine do not share addresses.
        let subnet = ((std::process::id() * 7 + n * 31) % 200 + 20) as u8;
        let bridge = format!("atb{tag}");
        ip(&["link", "add", &bridge, "type", "bridge"]);
        let net = Self {
            tag,
            subnet,
            bridge,
            hosts: Vec::new(),
        };
        ip(&[
            "addr",
            "add",
            &format!("10.213.{}.254/24", net.subnet),
            "dev",
            &net.bridge,
        ]);
        ip(&["link", "set", &net.bridge, "up"]);
        net
    }

    /// Adds a machine named `name`.
    pub(crate) fn host(&mut self, name: &str) -> Host {
        let index = self.hosts.len() + 1;
        let ns = format!("atmas-{}-{name}", self.tag);
        let link = format!("atv{}h{index}", self.tag);
        let inner = format!("atv{}i{index}", self.tag);
        let addr = Ipv4Addr::new(10, 213, self.subnet, index as u8);
        ip(&["netns", "add", &ns]);
        ip(&["link", "add", &link, "type", "veth", "peer", "name", &inner]);
        ip(&["link", "set", &inner, "netns", &ns]);
        ip(&["link", "set", &link, "master", &self.bridge]);
        ip(&["link", "set", &link, "up"]);
        let within = |args: &[&str]| {
            let mut all = vec!["netns", "exec", &ns, "ip"];
            all.extend_from_slice(args);
            ip(&all);
        };
        within(&["link", "set", "lo", "up"]);
        within(&["addr", "add", &format!("{addr}/24"), "dev", &inner]);
        within(&["link", "set", &inner, "up"]);
        let host = Host { ns, ip: addr, link };
        self.hosts.push(host.clone());
        host
    }

    /// Cuts `host` off the network: its packets go nowhere until [`Net::heal`].
    pub(crate) fn cut(&self, host: &Host) {
        ip(&["link", "set", &host.link, "down"]);
    }

    /// Puts `host` back on the network.
    pub(crate) fn heal(&self, host: &Host) {
        ip(&["link", "set", &host.link, "up"]);
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        // Best effort: a leftover namespace is noise, not a failure of the test that ran.
        for h in &self.hosts {
            // Deleting a namespace deletes its veth pair too.
            let _ = Command::new("ip").args(["netns", "del", &h.ns]).status();
        }
        let _ = Command::new("ip")
            .args(["link", "del", &self.bridge])
            .status();
    }
}

impl Host {
    /// A command run on this machine.
    pub(crate) fn command(&self, program: &str) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ns, program]);
        c
    }
}
