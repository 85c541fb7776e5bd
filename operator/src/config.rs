//! The operator's configuration (the `[operator]` table of a node config file).

use std::path::PathBuf;

use atmas_proto::msg::Method;
use atmas_ros2::Ros2Settings;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::console::access::ConsoleToken;
use crate::script::{HandScript, SHIPPED_HAND};
use crate::study::{SessionConfig, StudyConfig};
use crate::tracker::TrackerConfig;

/// How the operator node runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorConfig {
    /// Site worked in.
    pub site: String,
    /// This operator station's id.
    pub id: String,
    /// Robot driven.
    pub robot: String,
    /// Seconds between health reports.
    pub health_period_s: f64,
    /// The method a person at the console or a script works with (the simulated participant
    /// follows its study schedule instead).
    pub method: Method,
    /// The input device.
    pub input: InputConfig,
    /// The operator console, a web page.
    pub console: ConsoleConfig,
    /// The ROS 2 session a tracker's topics are reached in: a Zenoh session of its own,
    /// apart from `[zenoh]`'s, opened only for `input.kind = "tracker"`.
    pub ros2: Ros2Settings,
}

/// The operator console's web server.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConsoleConfig {
    /// Serve it.
    pub enabled: bool,
    /// Address to listen on; port 0 takes any free one.
    pub listen: String,
    /// The page warns, and the edge slows the arm, once the displayed view is older than
    /// this (capture to display), ms.
    pub stale_view_ms: u32,
    /// JPEG quality of the composited frames, 1–100.
    pub jpeg_quality: u8,
    /// Origins (`scheme://host[:port]`) whose pages may open the console's socket, besides
    /// the console's own (the origin whose host is the request's `Host`).
    pub allowed_origins: Vec<String>,
    /// Host names (`name` or `name:port`) the console answers to, besides the listen address
    /// and `localhost`, `127.0.0.1` and `[::1]` at its port: a name without a port matches it
    /// at any port, as a TLS-terminating proxy forwards it.
    pub allowed_hosts: Vec<String>,
    /// A file holding the station's console token (at least 32 URL-safe characters), for an
    /// address that stays the same across restarts; without one a random token is made at
    /// every start.
    pub token_file: Option<PathBuf>,
    /// The station's console token, set by a program that starts the node and prints the
    /// console's address itself; never read from or written to a config file.
    #[serde(skip)]
    pub token: Option<ConsoleToken>,
    /// The console's watch token, which lets a page watch and drive nothing; as `token`,
    /// set by a program that prints its address. A new random one at every start otherwise.
    #[serde(skip)]
    pub watch_token: Option<ConsoleToken>,
    /// Print the address with the watch token too (`--watch-token`); never from a file.
    #[serde(skip)]
    pub print_watch_url: bool,
    /// Serve plain HTTP on an address other than loopback: the token, the session cookie
    /// and the camera then cross the network readable. Off: such an address needs TLS.
    pub allow_plain_http: bool,
    /// Serve HTTPS with this certificate chain (PEM); `tls_key` is then needed too.
    pub tls_cert: Option<PathBuf>,
    /// The private key of `tls_cert` (PEM).
    pub tls_key: Option<PathBuf>,
    /// Console sockets open at once; the next is refused with 503.
    pub max_pages: usize,
    /// Largest WebSocket message (and frame) a page may send, bytes; a larger one closes its
    /// socket.
    pub max_message_bytes: usize,
    /// A page that has sent nothing, not even a pong, for this long loses control and its
    /// socket, ms.
    pub idle_timeout_ms: u32,
    /// Messages a page may send per second (and in one burst); the excess is dropped, counted
    /// and the page told.
    pub max_inputs_per_s: u32,
}

impl Default for ConsoleConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            listen: "127.0.0.1:8080".into(),
            stale_view_ms: 250,
            jpeg_quality: 80,
            allowed_origins: Vec::new(),
            allowed_hosts: Vec::new(),
            token_file: None,
            token: None,
            watch_token: None,
            print_watch_url: false,
            allow_plain_http: false,
            tls_cert: None,
            tls_key: None,
            max_pages: 8,
            max_message_bytes: 16 * 1024,
            idle_timeout_ms: 1000,
            max_inputs_per_s: 200,
        }
    }
}

impl ConsoleConfig {
    /// The station's token: the one set, else the one in `token_file`, else a new random one.
    pub fn resolve_token(&self) -> Result<ConsoleToken, Error> {
        match (&self.token, &self.token_file) {
            (Some(token), _) => Ok(token.clone()),
            (None, Some(path)) => ConsoleToken::read(path),
            (None, None) => ConsoleToken::generate(),
        }
    }

    /// The watch token: the one set, else a new random one.
    pub fn resolve_watch_token(&self) -> Result<ConsoleToken, Error> {
        match &self.watch_token {
            Some(token) => Ok(token.clone()),
            None => ConsoleToken::generate(),
        }
    }

    /// Whether the console serves HTTPS.
    pub fn tls(&self) -> bool {
        self.tls_cert.is_some()
    }

    /// The address to open the console at, with its token: the listen address, or loopback
    /// when it listens on every interface.
    pub fn url(&self, addr: std::net::SocketAddr, token: &ConsoleToken) -> String {
        let scheme = if self.tls() { "https" } else { "http" };
        let ip = match addr.ip() {
            ip if ip.is_unspecified() => std::net::IpAddr::from([127, 0, 0, 1]),
            ip => ip,
        };
        let host = std::net::SocketAddr::new(ip, addr.port());
        format!("{scheme}://{host}/?token={}", token.as_str())
    }

    /// [`url`](Self::url) for the configured listen address, before the node binds it.
    pub fn listen_url(&self, token: &ConsoleToken) -> Result<String, Error> {
        let addr = self.listen.parse().map_err(|_| Error::Config {
            field: "console.listen",
            reason: format!("{:?} is not an address and port", self.listen),
        })?;
        Ok(self.url(addr, token))
    }

    fn validate(&self) -> Result<(), Error> {
        let bad = |field, reason: String| Err(Error::Config { field, reason });
        let Ok(listen) = self.listen.parse::<std::net::SocketAddr>() else {
            return bad(
                "console.listen",
                format!("{:?} is not an address and port", self.listen),
            );
        };
        if !listen.ip().is_loopback() && !self.tls() && !self.allow_plain_http {
            return bad(
                "console.listen",
                format!(
                    "{listen} is reachable from other machines: serve it over TLS (tls_cert, tls_key), or set allow_plain_http = true"
                ),
            );
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return bad(
                "console.jpeg_quality",
                format!("{} is outside 1–100", self.jpeg_quality),
            );
        }
        for origin in &self.allowed_origins {
            if let Err(reason) = crate::console::access::check_origin_entry(origin) {
                return bad("console.allowed_origins", format!("{origin:?}: {reason}"));
            }
        }
        for host in &self.allowed_hosts {
            if crate::console::access::split_host(host).is_none() {
                return bad(
                    "console.allowed_hosts",
                    format!("{host:?} is not a host name with an optional port"),
                );
            }
        }
        if self.tls_cert.is_some() != self.tls_key.is_some() {
            return bad(
                "console.tls_cert",
                "tls_cert and tls_key go together: set both or neither".into(),
            );
        }
        if self.max_pages == 0 || self.max_pages > 1024 {
            return bad(
                "console.max_pages",
                format!("{} is outside 1–1024", self.max_pages),
            );
        }
        if !(256..=1 << 20).contains(&self.max_message_bytes) {
            return bad(
                "console.max_message_bytes",
                format!("{} is outside 256 B–1 MiB", self.max_message_bytes),
            );
        }
        if !(100..=60_000).contains(&self.idle_timeout_ms) {
            return bad(
                "console.idle_timeout_ms",
                format!("{} is outside 100–60000 ms", self.idle_timeout_ms),
            );
        }
        if !(1..=10_000).contains(&self.max_inputs_per_s) {
            return bad(
                "console.max_inputs_per_s",
                format!("{} is outside 1–10000", self.max_inputs_per_s),
            );
        }
        Ok(())
    }
}

impl Default for OperatorConfig {
    fn default() -> Self {
        Self {
            site: "lab".into(),
            id: "operator-1".into(),
            robot: "panda-1".into(),
            health_period_s: 1.0,
            method: Method::Va,
            input: InputConfig::default(),
            console: ConsoleConfig::default(),
            ros2: Ros2Settings::default(),
        }
    }
}

/// Which input device drives the robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum InputConfig {
    /// No input: watch only.
    None,
    /// Scripted hand poses from a CSV file.
    Script {
        /// The script; the shipped one when absent.
        #[serde(default)]
        file: Option<PathBuf>,
        /// Start over at the end.
        #[serde(default = "yes")]
        looped: bool,
    },
    /// The simulated participant, running study trials.
    Participant(StudyConfig),
    /// A person at the operator console.
    Console,
    /// A person at the operator console, running a study session's trials.
    Session(SessionConfig),
    /// A hand tracked through ROS 2: a pose topic and a Joy topic's buttons.
    Tracker(TrackerConfig),
}

fn yes() -> bool {
    true
}

impl Default for InputConfig {
    fn default() -> Self {
        InputConfig::Participant(StudyConfig::default())
    }
}

impl InputConfig {
    /// Loads the hand script, if the input is one.
    pub fn script(&self) -> Result<Option<(HandScript, bool)>, Error> {
        match self {
            InputConfig::None
            | InputConfig::Participant(_)
            | InputConfig::Console
            | InputConfig::Session(_)
            | InputConfig::Tracker(_) => Ok(None),
            InputConfig::Script { file, looped } => {
                let (path, text) = match file {
                    None => (
                        PathBuf::from("<shipped hand script>"),
                        SHIPPED_HAND.to_owned(),
                    ),
                    Some(path) => {
                        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
                            path: path.clone(),
                            source,
                        })?;
                        (path.clone(), text)
                    }
                };
                let script =
                    HandScript::from_csv(&text).map_err(|source| Error::Script { path, source })?;
                Ok(Some((script, *looped)))
            }
        }
    }
}

impl OperatorConfig {
    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<(), Error> {
        atmas_proto::health::validate_node(&self.site, "id", &self.id, self.health_period_s)?;
        atmas_proto::validate::id("robot", &self.robot)?;
        match &self.input {
            InputConfig::Participant(study) => study.validate()?,
            InputConfig::Session(session) => {
                session.validate()?;
                if !self.console.enabled {
                    return Err(Error::Config {
                        field: "console.enabled",
                        reason: "a study session is run from the console".into(),
                    });
                }
            }
            InputConfig::Tracker(tracker) => {
                tracker.validate()?;
                self.ros2.validate()?;
            }
            InputConfig::None | InputConfig::Script { .. } | InputConfig::Console => {}
        }
        self.console.validate()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_console_reachable_from_other_machines_needs_tls_or_says_plain_http_will_do() {
        let open = ConsoleConfig {
            listen: "0.0.0.0:8080".into(),
            ..ConsoleConfig::default()
        };
        match open.validate() {
            Err(Error::Config { field, reason }) => {
                assert_eq!(field, "console.listen");
                assert!(reason.contains("allow_plain_http"), "{reason}");
            }
            other => panic!("expected a refusal, got {other:?}"),
        }
        let plain = ConsoleConfig {
            allow_plain_http: true,
            ..open.clone()
        };
        assert!(plain.validate().is_ok());
        let tls = ConsoleConfig {
            tls_cert: Some("console.crt".into()),
            tls_key: Some("console.key".into()),
            ..open
        };
        assert!(tls.validate().is_ok());
        assert!(ConsoleConfig::default().validate().is_ok(), "loopback");
    }
}
