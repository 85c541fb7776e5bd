//! A site's deployment: its CA, one certificate per machine, and each machine's configs.
//!
//! Every machine gets a directory of its own (`cloud/`, `robot-<r>/`, `station-<s>/`, `admin/`,
//! `recorder/`) holding `atmas.toml`, `zenoh.json5`, the site's CA certificate and the machine's
//! key and certificate; the CA's key stays in `ca/`, off every machine. Copy a machine's
//! directory to it and run its node with `--config <dir>/atmas.toml`: paths inside are relative
//! to the files that name them.
//!
//! The router's access control gives each certificate (by common name) exactly the keys its
//! machine needs, each listed whole: Zenoh allows a message when *any* rule of the subject
//! includes its key, so one broad line would undo every narrow one beside it.
//!
//! With `--driver ros2` each robot drives a real arm through ROS 2: its `atmas.toml` names the
//! robot machine's Zenoh router as its ROS 2 session (`[edge.ros2]`), and `ros2-<r>/` holds
//! that router's config. On the edge's own machine it is rmw_zenohd's, listening on loopback
//! only (`ZENOH_ROUTER_CONFIG_URI`). On another machine it is `atmas ros2 router` in
//! rmw_zenohd's place (rmw_zenoh's Zenoh has no QUIC, and its TLS over TCP is the link this
//! deployment leaves out), listening on loopback for the machine's ROS nodes and on QUIC with
//! mutual TLS, its access control letting in nothing but those and the robot's certificate
//! (and that for topics only, no services), so no other machine reaches the arm's controller.
//!
//! The directory also keeps the site's spec (`site.toml`), from which [`SiteDir`] changes the
//! site over its life: a machine's certificate reissued or revoked, robots and stations added,
//! every certificate's expiry checked. Each node machine gets its systemd unit too.
//!
//! Links are QUIC, which carries the same mutual TLS: Zenoh 1.10's TLS-over-TCP link lets its
//! reader and writer share one rustls connection unsynchronised, and under traffic both ways
//! a node died of it about one site start in ten (RELIABILITY.md). QUIC keeps each direction
//! in a stream of its own.
//!
//! ```no_run
//! # fn example() -> Result<(), atmas_deploy::Error> {
//! use atmas_deploy::{Site, Spec};
//!
//! let spec = Spec {
//!     site: "store-17".into(),
//!     robots: vec!["panda-1".into()],
//!     stations: vec!["s1=panda-1".into()],
//!     cloud_addresses: vec!["cloud.store-17.example".into()],
//!     state_dir: "/var/lib/atmas".into(),
//!     driver: atmas_deploy::RobotDriver::Sim,
//!     ros2_connect: Vec::new(),
//!     revoked: Vec::new(),
//! };
//! let out = std::path::Path::new("store-17");
//! Site::new(&spec)?.write(out, 365)?;
//! # Ok(())
//! # }
//! ```

mod config;
mod error;
mod lifecycle;
mod unit;

pub use config::ConfigFile;
pub use error::Error;
pub use lifecycle::{CertificateStatus, EXPIRING_DAYS, Expiry, SiteDir};
pub use unit::{INSTALL_DIR, INSTALLED_BINARY};

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use atmas_proto::bus;
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{
    AutonomyRequest, CameraFrame, Demonstration, EdgePath, ExportRequest, Heartbeat, IntentUpdate,
    LibraryRequest, NodeHealth, NodeKind, Plan, Refusal, RegistryRequest, ResetDone, ResetRequest,
    RobotState, Scene, SceneRequest, TeleopCommand, TrialResult, TrialStart, TrialTrace,
    VersionsRequest,
};
use atmas_proto::wire::Message;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose, SanType,
};
use serde_json::{Value, json};

/// The port the cloud's router listens on (7447 is rmw_zenohd's).
pub const ROUTER_PORT: u16 = 7450;

/// How long a link may hear nothing from its other end before it is given up, ms, on every
/// machine: with Zenoh's 10 s the clients of a restarted router waited that long before they
/// looked for it (RELIABILITY.md). The arm does not wait for it: its own watchdogs hold it
/// after 175 ms. Both ends alike, because a router still holding the link of a client cut
/// off refuses that client's new one (one link per peer) until the old one expires: with the
/// clients' 10 s, a robot partitioned 2 s drove again 10.5 s after the heal.
const LEASE_MS: u64 = 1000;

/// How long a client's one attempt to reach its router may take, ms. QUIC resends the first
/// packet of an attempt made while the router was down after 1 s, then 3 s, 7 s (Zenoh's
/// 10 s waited for all of them): a router back 4 s after its kill was reached 3.8-4.0 s
/// later. Two seconds take the first resend and leave a slow WAN a few round trips.
const OPEN_TIMEOUT_MS: u64 = 2000;

/// A client's wait before its next attempt, the first and the longest, ms (doubling): kept
/// short, so that with [`OPEN_TIMEOUT_MS`] a router that is back is reached within 1.5 s.
const RETRY_INIT_MS: u64 = 250;
/// See [`RETRY_INIT_MS`].
const RETRY_MAX_MS: u64 = 500;

/// A robot machine's router config, in its directory.
const ROUTER_FILE: &str = "router.json5";

/// The administrator's name as a sender of demonstrations.
const ADMIN: &str = "admin";

/// The control-loop rate of every robot the site's configs run, Hz: each tick publishes a
/// state.
const ROBOT_RATE_HZ: f64 = 500.0;

/// How far over its node's own rate the router lets a stream run. Zenoh's downsampling
/// passes a message only if the last one it passed on the same rule and link came at least
/// 1/freq before: a strict minimum interval, not a budget, so a stream at its nominal rate
/// needs room for jitter, and twice the rate keeps every message of a steady stream.
const RATE_MARGIN: f64 = 2.0;

/// What a site is made of, as `atmas deploy certs` is told it; kept in the site's directory
/// (`site.toml`), from which the site grows and its machines are revoked.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Spec {
    /// The site's name (the first part of every key).
    pub site: String,
    /// The robots.
    pub robots: Vec<String>,
    /// The operator stations, each `name=robot` (a bare name drives the first robot).
    pub stations: Vec<String>,
    /// The names or IP addresses robots and stations reach the cloud at; the first is the one
    /// they connect to, all go into the cloud's certificate.
    pub cloud_addresses: Vec<String>,
    /// Where robots keep their e-stop latch and the cloud its store, on those machines.
    pub state_dir: PathBuf,
    /// What the robots drive.
    pub driver: RobotDriver,
    /// Where a robot's ROS 2 router (`rmw_zenohd`) is, `robot=endpoint` (a bare endpoint is
    /// the first robot's): `quic/<robot machine>:7447` on another machine; a robot not named
    /// has it on its own machine, at `tcp/127.0.0.1:7447`.
    pub ros2_connect: Vec<String>,
    /// The machines (by directory) whose certificates the site no longer lets in. A revoked
    /// name stays revoked: access control goes by the certificate's name, so reissuing it
    /// would let the lost certificate back in with the new one.
    #[serde(default)]
    pub revoked: Vec<String>,
}

/// What a site's robots drive.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RobotDriver {
    /// The simulator.
    #[default]
    Sim,
    /// A real arm under ros2_control, through ROS 2.
    Ros2,
}

/// The port a ROS 2 machine's router listens on, rmw_zenohd's.
const ROS2_PORT: u16 = 7447;

/// Where a robot's ROS 2 router is.
#[derive(Debug, Clone)]
struct RobotPc {
    robot: String,
    /// The endpoint the robot's edge connects to.
    endpoint: String,
    /// On another machine: its name or address (in its certificate) and port.
    remote: Option<(String, u16)>,
}

impl RobotPc {
    /// Its directory's name, and its certificate's common name before `.<site>`: no robot's
    /// or station's can be it (theirs start `robot-` and `station-`).
    fn dir(&self) -> String {
        format!("ros2-{}", self.robot)
    }

    /// `endpoint` for `robot`: a loopback `tcp/` one, or a `quic/` one on another machine.
    fn new(robot: &str, endpoint: &str) -> Result<Self, Error> {
        let bad = |reason: &str| Error::Ros2Connect {
            endpoint: endpoint.to_owned(),
            reason: reason.to_owned(),
        };
        let (protocol, address) = endpoint
            .split_once('/')
            .ok_or_else(|| bad("is not <protocol>/<host>:<port>"))?;
        let (host, port) = address.rsplit_once(':').ok_or_else(|| bad("has no port"))?;
        let port: u16 = port.parse().map_err(|_| bad("has no port number"))?;
        let host = host.trim_start_matches('[').trim_end_matches(']');
        let local = ["127.0.0.1", "localhost", "::1"].contains(&host);
        let remote = match (protocol, local) {
            ("tcp", true) => None,
            ("quic", false) => Some((host.to_owned(), port)),
            ("tcp", false) => {
                return Err(bad(
                    "crosses machines in the clear: anyone who reached it could drive the arm; \
                     use quic/ (mutual TLS with the robot's certificate)",
                ));
            }
            _ => {
                return Err(bad(
                    "is neither tcp/ on loopback nor quic/ to another machine",
                ));
            }
        };
        Ok(Self {
            robot: robot.to_owned(),
            endpoint: endpoint.to_owned(),
            remote,
        })
    }
}

/// What a machine is, for its access control and its node.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Role {
    Cloud,
    Robot(String),
    Station { id: String, robot: String },
    Admin,
    Recorder,
}

#[derive(Debug, Clone)]
struct Machine {
    /// Its directory's name, and its certificate's common name before `.<site>`.
    dir: String,
    role: Role,
}

impl Machine {
    fn common_name(&self, site: &str) -> String {
        format!("{}.{site}", self.dir)
    }

    fn command(&self, config: &Path) -> String {
        let node = match self.role {
            Role::Cloud => "atmas cloud",
            Role::Robot(_) => "atmas edge",
            Role::Station { .. } => "atmas operator",
            Role::Admin => "atmas motion versions",
            Role::Recorder => "atmas record --out site.mcap",
        };
        format!("{node} --config {}", config.display())
    }
}

/// A whole site's plan: its machines and where the cloud is.
#[derive(Debug, Clone)]
pub struct Site {
    /// What it was made from, as `site.toml` keeps it.
    spec: Spec,
    keys: Keys,
    machines: Vec<Machine>,
    cloud_addresses: Vec<String>,
    state_dir: PathBuf,
    /// The robots' ROS 2 routers, when they drive real arms.
    robot_pcs: Vec<RobotPc>,
}

impl Site {
    /// The plan for `spec`, checked whole.
    pub fn new(spec: &Spec) -> Result<Self, Error> {
        let args = spec;
        let keys = Keys::new(&args.site).map_err(|source| Error::Name {
            flag: "--site",
            source,
        })?;
        let mut machines = vec![Machine {
            dir: "cloud".into(),
            role: Role::Cloud,
        }];
        for robot in &args.robots {
            atmas_proto::validate::id("robot", robot).map_err(|source| Error::Name {
                flag: "--robots",
                source,
            })?;
            machines.push(Machine {
                dir: format!("robot-{robot}"),
                role: Role::Robot(robot.clone()),
            });
        }
        for station in &args.stations {
            let (id, robot) = match station.split_once('=') {
                Some((id, robot)) => (id, robot),
                None => (
                    station.as_str(),
                    args.robots.first().map_or("", String::as_str),
                ),
            };
            atmas_proto::validate::id("station", id).map_err(|source| Error::Name {
                flag: "--stations",
                source,
            })?;
            if !args.robots.iter().any(|r| r == robot) {
                return Err(Error::UnknownRobot {
                    station: id.into(),
                    robot: robot.into(),
                });
            }
            machines.push(Machine {
                dir: format!("station-{id}"),
                role: Role::Station {
                    id: id.into(),
                    robot: robot.into(),
                },
            });
        }
        machines.push(Machine {
            dir: ADMIN.into(),
            role: Role::Admin,
        });
        machines.push(Machine {
            dir: "recorder".into(),
            role: Role::Recorder,
        });
        let mut seen = std::collections::HashSet::new();
        if let Some(m) = machines.iter().find(|m| !seen.insert(m.dir.as_str())) {
            return Err(Error::DuplicateMachine(m.dir.clone()));
        }
        if args.cloud_addresses.is_empty() {
            return Err(Error::NoCloudAddress);
        }
        let robot_pcs = robot_pcs(args)?;
        for revoked in &args.revoked {
            if !machines.iter().any(|m| &m.dir == revoked) {
                return Err(Error::UnknownMachine {
                    machine: revoked.clone(),
                    known: machines.iter().map(|m| m.dir.clone()).collect(),
                });
            }
            revocable(revoked)?;
        }
        Ok(Self {
            spec: spec.clone(),
            keys,
            machines,
            cloud_addresses: args.cloud_addresses.clone(),
            state_dir: args.state_dir.clone(),
            robot_pcs,
        })
    }

    /// What the site is made of.
    pub fn spec(&self) -> &Spec {
        &self.spec
    }

    /// Whether `dir`'s certificate is one the site no longer lets in.
    fn is_revoked(&self, dir: &str) -> bool {
        self.spec.revoked.iter().any(|r| r == dir)
    }

    /// Every machine that holds a key and certificate of the site's CA, by directory: each
    /// node's machine, and each robot's ROS 2 machine that the edge reaches over QUIC.
    fn identities(&self) -> Vec<Identity> {
        let site = self.keys.site();
        let nodes = self.machines.iter().map(|m| Identity {
            dir: m.dir.clone(),
            common_name: m.common_name(site),
            addresses: match m.role {
                Role::Cloud => ("--cloud-address", self.cloud_addresses.clone()),
                _ => ("--cloud-address", Vec::new()),
            },
            server: m.role == Role::Cloud,
        });
        let pcs = self.robot_pcs.iter().filter_map(|pc| {
            let (host, _) = pc.remote.as_ref()?;
            Some(Identity {
                dir: pc.dir(),
                common_name: format!("{}.{site}", pc.dir()),
                addresses: ("--ros2-connect", vec![host.clone()]),
                server: true,
            })
        });
        nodes.chain(pcs).collect()
    }

    /// Every config file the site's machines get, by its path in the site's directory.
    fn files(&self) -> Vec<(PathBuf, String)> {
        let mut files = Vec::new();
        for m in &self.machines {
            let dir = Path::new(&m.dir);
            files.push((dir.join("zenoh.json5"), self.zenoh(m)));
            files.push((dir.join("atmas.toml"), self.node_config(m)));
            if let Some(unit) = self.unit(m) {
                files.push((dir.join(unit::file_name(&m.dir)), unit));
            }
        }
        for pc in &self.robot_pcs {
            files.push((Path::new(&pc.dir()).join(ROUTER_FILE), self.ros2_router(pc)));
        }
        files
    }

    /// Each machine's directory name and the command that runs its node once the site is
    /// written to `out`; for a robot's ROS 2 machine, its router's.
    pub fn commands(&self, out: &Path) -> Vec<(String, String)> {
        let nodes = self.machines.iter().map(|m| {
            (
                m.dir.clone(),
                m.command(&out.join(&m.dir).join("atmas.toml")),
            )
        });
        let routers = self.robot_pcs.iter().map(|pc| {
            let dir = out.join(pc.dir()).join(ROUTER_FILE);
            let command = match pc.remote {
                None => format!(
                    "ZENOH_ROUTER_CONFIG_URI={} ros2 run rmw_zenoh_cpp rmw_zenohd",
                    dir.display()
                ),
                Some(_) => format!("atmas ros2 router --config {}", dir.display()),
            };
            (pc.dir(), command)
        });
        nodes.chain(routers).collect()
    }

    /// Writes the CA and every machine's directory under `out`, which must not exist, and
    /// `out/site.toml`, from which [`SiteDir`] reissues, revokes and grows it. The machines'
    /// certificates are valid for `days`, the CA for ten times as long, so that machines are
    /// reissued many times over before the site needs a new CA (and every machine new trust).
    pub fn write(&self, out: &Path, days: u32) -> Result<(), Error> {
        if out.exists() {
            return Err(Error::Exists(out.to_owned()));
        }
        let ca = Authority::new(self.keys.site(), ca_days(days))?;
        let ca_dir = out.join("ca");
        create_dir(&ca_dir)?;
        write_file(&ca_dir.join("ca.pem"), &ca.cert_pem, false)?;
        write_file(
            &ca_dir.join("ca.key"),
            &ca.issuer.key().serialize_pem(),
            true,
        )?;
        for id in self.identities() {
            ca.issue(out, &id, days)?;
        }
        for (path, text) in self.files() {
            let path = out.join(path);
            if let Some(dir) = path.parent() {
                create_dir(dir)?;
            }
            write_file(&path, &text, false)?;
        }
        lifecycle::save(out, &self.spec, days)
    }

    /// The router config of a robot's ROS 2 machine: rmw_zenohd's routing settings, listening
    /// on loopback for the machine's own ROS nodes and, when the edge is elsewhere, on QUIC
    /// with mutual TLS for the robot's certificate only.
    fn ros2_router(&self, pc: &RobotPc) -> String {
        let local = format!("tcp/127.0.0.1:{ROS2_PORT}");
        let Some((host, port)) = &pc.remote else {
            let config = atmas_ros2::router::json(&[local]);
            let body = serde_json::to_string_pretty(&config).unwrap_or_default();
            return format!(
                "// The router of robot {r}'s machine, which runs its edge too: rmw_zenohd with \
                 this file listens on loopback\n// only, so no other machine reaches the arm's \
                 controller. Start it with\n//   ZENOH_ROUTER_CONFIG_URI=router.json5 ros2 run \
                 rmw_zenoh_cpp rmw_zenohd\n// Made by `atmas deploy certs --driver ros2`.\n{body}\n",
                r = pc.robot
            );
        };
        let any = if host.parse::<std::net::Ipv6Addr>().is_ok() {
            "[::]"
        } else {
            "0.0.0.0"
        };
        let mut config = atmas_ros2::router::json(&[local, format!("quic/{any}:{port}")]);
        config["transport"] = json!({
            "link": {
                "tls": {
                    "root_ca_certificate": "ca.pem",
                    "listen_private_key": "key.pem",
                    "listen_certificate": "cert.pem",
                    "enable_mtls": true,
                    "close_link_on_expiration": true,
                },
            },
        });
        config["access_control"] = self.ros2_access_control(pc);
        let body = serde_json::to_string_pretty(&config).unwrap_or_default();
        format!(
            "// The router of robot {r}'s machine, in rmw_zenohd's place: its ROS nodes reach it \
             on loopback (rmw_zenoh's\n// default session), the robot's edge over QUIC with \
             mutual TLS, which rmw_zenohd's Zenoh cannot serve.\n// Its access control lets \
             in nothing else: no other machine, not even one with another certificate of\n// \
             the site, publishes to the arm's controller; and the edge only topics and the \
             graph, no services.\n// Start it in this directory's stead of rmw_zenohd (TLS \
             files are relative to this file):\n//   atmas ros2 router --config router.json5\n\
             // Made by `atmas deploy certs --driver ros2`.\n{body}\n",
            r = pc.robot
        )
    }

    /// A remote robot machine's access control: its own ROS nodes (loopback TCP) anything;
    /// the robot's certificate (QUIC) the topics and the graph, not services or parameters.
    fn ros2_access_control(&self, pc: &RobotPc) -> Value {
        let robot = format!("robot-{}.{}", pc.robot, self.keys.site());
        let topics = [
            "put",
            "delete",
            "declare_subscriber",
            "liveliness_token",
            "liveliness_query",
            "declare_liveliness_subscriber",
        ];
        let services = ["query", "reply", "declare_queryable"];
        let all: Vec<&str> = topics.iter().chain(&services).copied().collect();
        let mut acl = json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": [
                {
                    "id": "everything",
                    "permission": "allow",
                    "flows": ["ingress", "egress"],
                    "messages": all,
                    "key_exprs": ["**"],
                },
                {
                    "id": "topics and the graph",
                    "permission": "allow",
                    "flows": ["ingress", "egress"],
                    "messages": topics,
                    "key_exprs": ["**"],
                },
            ],
            "subjects": [
                {
                    "id": "this machine's ROS nodes",
                    "interfaces": ["lo"],
                    "link_protocols": ["tcp"],
                },
                {
                    "id": "the robot's edge",
                    "cert_common_names": [robot],
                    "link_protocols": ["quic"],
                },
            ],
            "policies": [
                { "rules": ["everything"], "subjects": ["this machine's ROS nodes"] },
                { "rules": ["topics and the graph"], "subjects": ["the robot's edge"] },
            ],
        });
        if self.is_revoked(&format!("robot-{}", pc.robot)) {
            // Its ROS nodes keep the arm; the revoked certificate reaches it no more.
            for list in ["rules", "subjects", "policies"] {
                if let Some(entries) = acl[list].as_array_mut() {
                    entries.truncate(1);
                }
            }
        }
        acl
    }

    /// The machine's Zenoh file: the router for the cloud, a client of it for the rest.
    fn zenoh(&self, m: &Machine) -> String {
        let mut config = json!({
            "scouting": { "multicast": { "enabled": false } },
            "transport": {
                "link": {
                    "rx": { "max_message_size": bus::MAX_MESSAGE_SIZE },
                    "tls": {
                        "root_ca_certificate": "ca.pem",
                        "enable_mtls": true,
                        // A link outlives no certificate: one that expires (or is replaced
                        // by its reissue) ends the link, and the next one is checked anew.
                        "close_link_on_expiration": true,
                    },
                    "tx": { "lease": LEASE_MS },
                },
            },
        });
        let tls = &mut config["transport"]["link"]["tls"];
        let header = if m.role == Role::Cloud {
            tls["listen_private_key"] = "key.pem".into();
            tls["listen_certificate"] = "cert.pem".into();
            config["mode"] = "router".into();
            config["listen"] = json!({ "endpoints": [format!("quic/0.0.0.0:{ROUTER_PORT}")] });
            config["access_control"] = self.access_control();
            config["low_pass_filter"] = self.low_pass_filter();
            config["downsampling"] = self.downsampling();
            format!(
                "// The cloud server's Zenoh session, the router of site {site}: robots and \
                 stations connect to it\n// over QUIC with mutual TLS, and its access control gives \
                 each machine's certificate exactly its own keys.\n// Made by `atmas deploy \
                 certs`; paths are relative to this file.\n",
                site = self.keys.site()
            )
        } else {
            tls["connect_private_key"] = "key.pem".into();
            tls["connect_certificate"] = "cert.pem".into();
            config["mode"] = "client".into();
            // A node started before the router waits for it instead of exiting.
            config["connect"] = json!({
                "endpoints": [format!("quic/{}:{ROUTER_PORT}", self.cloud_addresses[0])],
                "timeout_ms": -1,
                "retry": {
                    "period_init_ms": RETRY_INIT_MS,
                    "period_max_ms": RETRY_MAX_MS,
                    "period_increase_factor": 2,
                },
            });
            config["transport"]["unicast"] = json!({ "open_timeout": OPEN_TIMEOUT_MS });
            format!(
                "// {dir}'s Zenoh session: a client of the cloud's router over QUIC with \
                 mutual TLS, which it retries until the\n// router answers. Made by `atmas deploy certs`; \
                 paths are relative to this file.\n",
                dir = m.dir
            )
        };
        let body = serde_json::to_string_pretty(&config).unwrap_or_default();
        format!("{header}{body}\n")
    }

    /// The router's access control: a subject, a rule set and a policy per machine.
    fn access_control(&self) -> Value {
        let mut rules = Vec::new();
        let mut subjects = Vec::new();
        let mut policies = Vec::new();
        for m in &self.machines {
            // The cloud's node is in the router's own session, which the rules do not
            // filter; a revoked machine's certificate is let in by no rule.
            if m.role == Role::Cloud || self.is_revoked(&m.dir) {
                continue;
            }
            let mut ids = Vec::new();
            for grant in self.grants(&m.role) {
                let id = format!("{}: {}", m.dir, grant.what);
                rules.push(json!({
                    "id": id,
                    "permission": "allow",
                    "flows": [grant.flow],
                    "messages": grant.messages,
                    "key_exprs": grant.keys,
                }));
                ids.push(id);
            }
            subjects.push(json!({
                "id": m.dir,
                "cert_common_names": [m.common_name(self.keys.site())],
            }));
            policies.push(json!({ "rules": ids, "subjects": [m.dir] }));
        }
        json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        })
    }

    /// The router's size limits on what clients send, per key: each kind's own bound
    /// ([`Message::MAX_BYTES`]), so an oversized payload dies at the router instead of
    /// crossing the site to be refused by every receiver. Zenoh applies the smallest limit
    /// whose keys match; anything else keeps the link's reassembly limit.
    fn low_pass_filter(&self) -> Value {
        fn limit(id: &str, messages: &[&str], keys: Vec<String>, size: usize) -> Value {
            json!({
                "id": id,
                "flows": ["ingress"],
                "messages": messages,
                "key_exprs": keys,
                "size_limit": size,
            })
        }
        fn put<M: Message>(id: &str, keys: Vec<String>) -> Value {
            limit(id, &["put"], keys, M::MAX_BYTES)
        }
        fn query<M: Message>(id: &str, keys: Vec<String>) -> Value {
            limit(id, &["query"], keys, M::MAX_BYTES)
        }
        // A query's answer is the reply or a refusal, whichever is longer.
        fn answer<M: Message>() -> usize {
            M::MAX_BYTES.max(Refusal::MAX_BYTES)
        }
        let k = &self.keys;
        let robot = |t| vec![k.robot("*", t)];
        let station = |t| vec![k.every_station("*", t)];
        let cameras = self.robot_keys("*", &[Topic::CameraLeft, Topic::CameraRight]);
        let scene = limit(
            "scene",
            &["put", "reply"],
            robot(Topic::Scene),
            answer::<Scene>(),
        );
        let reset = limit(
            "reset reply",
            &["reply"],
            station(Topic::Reset),
            answer::<ResetDone>(),
        );
        let demos = limit(
            "demonstrations",
            &["put", "query"],
            vec![k.demos("*", "*")],
            Demonstration::MAX_BYTES,
        );
        Value::Array(vec![
            put::<RobotState>("state", robot(Topic::State)),
            put::<TeleopCommand>("teleop", station(Topic::Teleop)),
            put::<AutonomyRequest>("autonomy", station(Topic::Autonomy)),
            put::<Heartbeat>("heartbeat", station(Topic::Heartbeat)),
            put::<EdgePath>("path", robot(Topic::Path)),
            put::<IntentUpdate>("intent", robot(Topic::Intent)),
            put::<Plan>("plan", robot(Topic::Plan)),
            put::<CameraFrame>("camera", cameras),
            scene,
            query::<SceneRequest>("scene query", robot(Topic::Scene)),
            query::<ResetRequest>("reset query", station(Topic::Reset)),
            reset,
            put::<NodeHealth>("health", vec![k.every_health()]),
            put::<TrialResult>("trial", vec![k.every_trial()]),
            put::<TrialStart>("trial start", robot(Topic::Trial)),
            put::<TrialTrace>("trace", robot(Topic::Trace)),
            query::<RegistryRequest>("registry query", vec![k.registry()]),
            demos,
            query::<LibraryRequest>("library query", vec![k.library("*")]),
            query::<VersionsRequest>("versions query", vec![k.versions("*")]),
            query::<ExportRequest>("export query", vec![k.export("*")]),
        ])
    }

    /// The router's rate limits on what each machine streams, a rule per machine's key: a
    /// machine flooding a stream is cut down to its node's rate, with a margin, before the
    /// router forwards it or the cloud reads it, so no other machine's traffic waits behind
    /// it. Only streams whose next message supersedes the last are limited; events (a path's
    /// change, a scene, a trial's start or end, an autonomy request and with it the e-stop,
    /// demonstrations and queries) are never dropped for coming close behind another.
    fn downsampling(&self) -> Value {
        let k = &self.keys;
        // The rates the nodes run at with the configs made here.
        let (edge, station) = (
            atmas_edge::EdgeConfig::default(),
            atmas_operator::OperatorConfig::default(),
        );
        let camera_hz = edge.camera.rate_hz;
        let teleop_hz = f64::from(station.console.max_inputs_per_s);
        let heartbeat_hz = 1.0 / atmas_operator::HEARTBEAT_PERIOD.as_secs_f64();
        let rule = |key: String, hz: f64| json!({ "key_expr": key, "freq": hz * RATE_MARGIN });
        let items = self.machines.iter().filter_map(|m| {
            if self.is_revoked(&m.dir) {
                return None;
            }
            let rules = match &m.role {
                Role::Robot(r) => vec![
                    rule(k.robot(r, Topic::State), ROBOT_RATE_HZ),
                    rule(k.robot(r, Topic::CameraLeft), camera_hz),
                    rule(k.robot(r, Topic::CameraRight), camera_hz),
                    rule(k.health(NodeKind::Edge, r), 1.0 / edge.health_period_s),
                ],
                Role::Station { id, robot } => vec![
                    rule(k.station(robot, Topic::Teleop, id), teleop_hz),
                    rule(k.station(robot, Topic::Heartbeat, id), heartbeat_hz),
                    rule(
                        k.health(NodeKind::Operator, id),
                        1.0 / station.health_period_s,
                    ),
                ],
                Role::Cloud | Role::Admin | Role::Recorder => return None,
            };
            Some(json!({
                "id": m.dir,
                "flows": ["ingress"],
                "messages": ["put"],
                "rules": rules,
            }))
        });
        Value::Array(items.collect())
    }

    /// What a machine of `role` may send (ingress) and be sent (egress).
    fn grants(&self, role: &Role) -> Vec<Grant> {
        let mut grants = match role {
            Role::Cloud => return Vec::new(),
            Role::Robot(r) => self.robot_grants(r),
            Role::Station { id, robot } => self.station_grants(id, robot),
            Role::Admin => self.admin_grants(),
            Role::Recorder => self.recorder_grants(),
        };
        // Declarations pass everywhere: a client learns from them which subscribers and
        // queryables exist (and sends nothing to keys nobody listens on). They carry key
        // names, never data.
        grants.push(Grant::egress(
            "learns who listens",
            &[
                "declare_subscriber",
                "declare_queryable",
                "declare_liveliness_subscriber",
            ],
            vec![self.site_keys()],
        ));
        grants
    }

    /// Every key of the site.
    fn site_keys(&self) -> String {
        format!("atmas/{}/**", self.keys.site())
    }

    /// Robot `r`'s keys of `topics`.
    fn robot_keys(&self, r: &str, topics: &[Topic]) -> Vec<String> {
        topics.iter().map(|&t| self.keys.robot(r, t)).collect()
    }

    /// A robot publishes its own, hears every station's commands and answers its queries.
    fn robot_grants(&self, r: &str) -> Vec<Grant> {
        let k = &self.keys;
        let mut heard: Vec<String> = [Topic::Teleop, Topic::Autonomy, Topic::Heartbeat]
            .into_iter()
            .map(|t| k.every_station(r, t))
            .collect();
        heard.push(k.robot(r, Topic::Intent));
        let queried = vec![k.robot(r, Topic::Scene), k.every_station(r, Topic::Reset)];
        let mut published = self.robot_keys(
            r,
            &[
                Topic::State,
                Topic::Path,
                Topic::Scene,
                Topic::CameraLeft,
                Topic::CameraRight,
            ],
        );
        published.push(k.health(NodeKind::Edge, r));
        vec![
            Grant::ingress("publishes its own", &["put"], published),
            Grant::ingress(
                "listens to its commands",
                &["declare_subscriber"],
                heard.clone(),
            ),
            Grant::ingress(
                "answers its queries",
                &["declare_queryable", "reply"],
                queried.clone(),
            ),
            Grant::ingress(
                "says it is alive",
                &["liveliness_token"],
                vec![k.robot(r, Topic::Alive)],
            ),
            Grant::egress("hears its commands", &["put"], heard),
            Grant::egress("is asked", &["query"], queried),
        ]
    }

    /// Station `id` commands and watches robot `r`, and nothing else: its commands go on keys
    /// ending in its own id, which no other certificate may write, so the key is what says
    /// who sent one.
    fn station_grants(&self, id: &str, r: &str) -> Vec<Grant> {
        const WATCHED: [Topic; 7] = [
            Topic::State,
            Topic::Intent,
            Topic::Plan,
            Topic::Path,
            Topic::Scene,
            Topic::CameraLeft,
            Topic::CameraRight,
        ];
        let k = &self.keys;
        let mut sent: Vec<String> = [Topic::Teleop, Topic::Autonomy, Topic::Heartbeat]
            .into_iter()
            .map(|t| k.station(r, t, id))
            .collect();
        sent.push(k.robot(r, Topic::Trial));
        sent.push(k.trials(id));
        sent.push(k.health(NodeKind::Operator, id));
        let mut queried = vec![k.robot(r, Topic::Scene), k.station(r, Topic::Reset, id)];
        queried.push(k.registry());
        let alive = vec![k.robot(r, Topic::Alive)];
        let mut watched = self.robot_keys(r, &WATCHED);
        // The edge's health says what is wrong on its ROS 2 side, which the console shows.
        watched.push(k.health(NodeKind::Edge, r));
        vec![
            Grant::ingress("commands its robot", &["put"], sent),
            Grant::ingress(
                "watches its robot",
                &["declare_subscriber"],
                watched.clone(),
            ),
            Grant::ingress("asks", &["query"], queried.clone()),
            Grant::ingress(
                "watches its robot's liveliness",
                &["declare_liveliness_subscriber", "liveliness_query"],
                alive.clone(),
            ),
            Grant::egress("sees its robot", &["put"], watched),
            Grant::egress("is answered", &["reply"], queried),
            Grant::egress("sees its robot alive", &["liveliness_token"], alive),
        ]
    }

    /// The administrator teaches and reads the motion library. Its demonstrations go on
    /// keys ending in its own name, the quota the cloud holds them to.
    fn admin_grants(&self) -> Vec<Grant> {
        let k = &self.keys;
        let library = format!("atmas/{}/library/**", k.site());
        let demos = k.demos("*", ADMIN);
        let queried = vec![
            k.library("*"),
            demos.clone(),
            k.versions("*"),
            k.export("*"),
            k.registry(),
        ];
        vec![
            Grant::ingress("sends demonstrations", &["put"], vec![demos]),
            Grant::ingress("asks", &["query"], queried.clone()),
            Grant::ingress(
                "watches the library",
                &["declare_subscriber"],
                vec![library.clone()],
            ),
            Grant::egress("sees the library", &["put"], vec![library]),
            Grant::egress("is answered", &["reply"], queried),
        ]
    }

    /// The recorder hears everything and sends nothing but scene queries.
    fn recorder_grants(&self) -> Vec<Grant> {
        let scenes = vec![self.keys.every_robot(Topic::Scene)];
        vec![
            Grant::ingress(
                "listens to everything",
                &[
                    "declare_subscriber",
                    "declare_liveliness_subscriber",
                    "liveliness_query",
                ],
                vec![self.site_keys()],
            ),
            Grant::ingress("asks for scenes", &["query"], scenes.clone()),
            Grant::egress(
                "hears everything",
                &["put", "liveliness_token"],
                vec![self.site_keys()],
            ),
            Grant::egress("is answered scenes", &["reply"], scenes),
        ]
    }

    /// The machine's `atmas.toml`.
    fn node_config(&self, m: &Machine) -> String {
        let site = self.keys.site();
        let state = |file: String| self.state_dir.join(file).display().to_string();
        let mut t = String::new();
        let _ = writeln!(t, "# {}: made by `atmas deploy certs`.", m.dir);
        let _ = writeln!(t, "#   {}", m.command(Path::new("atmas.toml")));
        let _ = writeln!(t, "\n[zenoh]\nconfig_file = \"zenoh.json5\"\n");
        match &m.role {
            Role::Cloud => {
                let _ = writeln!(t, "[cloud]\nsite = \"{site}\"\nid = \"cloud\"");
                let _ = writeln!(t, "store = {:?}", state(format!("{site}-pick.redb")));
            }
            Role::Robot(r) => {
                let _ = writeln!(t, "[edge]\nsite = \"{site}\"\nrobot = \"{r}\"");
                let _ = writeln!(t, "rate_hz = {ROBOT_RATE_HZ:?}");
                let _ = writeln!(
                    t,
                    "# A restarted edge stays stopped if it was stopped: the latch outlives the process."
                );
                let _ = writeln!(t, "estop_latch = {:?}", state(format!("estop-{r}")));
                match self.robot_pcs.iter().find(|pc| &pc.robot == r) {
                    None => {
                        let _ = writeln!(t, "\n[edge.driver]\nkind = \"sim\"");
                    }
                    Some(pc) => Self::ros2_driver(&mut t, pc),
                }
                let _ = writeln!(
                    t,
                    "\n# The arm holds within 200 ms of losing its operator or supervisor: this much\n\
                     # silence, then a tick, with room for the age of the last command.\n\
                     [edge.control]\ndeadman_s = 0.175\nsupervisor_timeout_s = 0.175"
                );
            }
            Role::Station { id, robot } => {
                let _ = writeln!(
                    t,
                    "[operator]\nsite = \"{site}\"\nid = \"{id}\"\nrobot = \"{robot}\"\nmethod = \"va\""
                );
                let _ = writeln!(t, "\n[operator.input]\nkind = \"console\"");
                let _ = writeln!(
                    t,
                    "\n# The console for the person at this station, in its own browser: open the\n\
                     # address with the token the node prints. For a headset on the LAN, listen on\n\
                     # 0.0.0.0, name the station's host in allowed_hosts and serve HTTPS.\n\
                     [operator.console]\nlisten = \"127.0.0.1:8080\"\n\
                     # allowed_hosts = [\"{id}.example\"]\n\
                     # tls_cert = \"/etc/atmas/{dir}/console.crt\"\n\
                     # tls_key = \"/etc/atmas/{dir}/console.key\"",
                    dir = m.dir
                );
            }
            // `atmas motion` and `atmas record` read the site from the operator table.
            Role::Admin => {
                let _ = writeln!(
                    t,
                    "[operator]\nsite = \"{site}\"\n# The sender its demonstrations go as, which its certificate may use alone.\nid = \"{ADMIN}\""
                );
            }
            Role::Recorder => {
                let _ = writeln!(t, "[operator]\nsite = \"{site}\"");
            }
        }
        t
    }
}

impl Site {
    /// A robot's ROS 2 driver and session, for its `atmas.toml`.
    fn ros2_driver(t: &mut String, pc: &RobotPc) {
        let _ = writeln!(
            t,
            "\n# A real arm under ros2_control; see the README's \"Using a real robot\" for the \
             Panda's and the FR3's.\n\
             [edge.driver]\nkind = \"ros2\"\n\
             # arm = \"fr3\"                      # the shipped FR3 instead of the Panda\n\
             joint_states = \"/joint_states\"\n\
             \n[edge.driver.command]\n\
             controller = \"position\"           # or \"trajectory\" (the FR3's fr3_arm_controller)\n\
             topic = \"/forward_position_controller/commands\"\n\
             # joints = [...]                   # the controller's joints: order, if not the chain's"
        );
        let _ = writeln!(
            t,
            "\n# The robot's ROS 2 network: a client of the router on {where_} ({dir}/).\n\
             [edge.ros2]\nconnect = [{endpoint:?}]",
            where_ = if pc.remote.is_some() {
                "the robot's machine, over QUIC with this machine's certificate"
            } else {
                "this machine"
            },
            dir = pc.dir(),
            endpoint = pc.endpoint,
        );
        if pc.remote.is_some() {
            let _ = writeln!(
                t,
                "tls = {{ root_ca_certificate = \"ca.pem\", certificate = \"cert.pem\", \
                 private_key = \"key.pem\" }}"
            );
        }
    }
}

/// Each ROS 2 robot's router, from `--ros2-connect`.
fn robot_pcs(spec: &Spec) -> Result<Vec<RobotPc>, Error> {
    if spec.driver != RobotDriver::Ros2 {
        if let Some(e) = spec.ros2_connect.first() {
            return Err(Error::Ros2Connect {
                endpoint: e.clone(),
                reason: "is for --driver ros2".into(),
            });
        }
        return Ok(Vec::new());
    }
    let mut named = std::collections::HashMap::new();
    for given in &spec.ros2_connect {
        let (robot, endpoint) = match given.split_once('=') {
            Some((robot, endpoint)) => (robot, endpoint),
            None => (
                spec.robots.first().map_or("", String::as_str),
                given.as_str(),
            ),
        };
        if !spec.robots.iter().any(|r| r == robot) {
            return Err(Error::Ros2Connect {
                endpoint: given.clone(),
                reason: format!("names {robot:?}, which is not in --robots"),
            });
        }
        if named
            .insert(robot.to_owned(), endpoint.to_owned())
            .is_some()
        {
            return Err(Error::Ros2Connect {
                endpoint: given.clone(),
                reason: format!("is the second for {robot}"),
            });
        }
    }
    spec.robots
        .iter()
        .map(|r| {
            let local = format!("tcp/127.0.0.1:{ROS2_PORT}");
            RobotPc::new(r, named.get(r).unwrap_or(&local))
        })
        .collect()
}

/// One allow rule: messages in one direction on exact keys.
#[derive(Debug)]
struct Grant {
    /// What it is for, in the rule's id.
    what: &'static str,
    flow: &'static str,
    messages: Vec<&'static str>,
    keys: Vec<String>,
}

impl Grant {
    fn ingress(what: &'static str, messages: &[&'static str], keys: Vec<String>) -> Self {
        Self {
            what,
            flow: "ingress",
            messages: messages.to_vec(),
            keys,
        }
    }

    fn egress(what: &'static str, messages: &[&'static str], keys: Vec<String>) -> Self {
        Self {
            what,
            flow: "egress",
            messages: messages.to_vec(),
            keys,
        }
    }
}

/// The site's certificate authority.
struct Authority {
    cert_pem: String,
    issuer: Issuer<'static, KeyPair>,
}

impl std::fmt::Debug for Authority {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Authority").finish_non_exhaustive()
    }
}

impl Authority {
    fn new(site: &str, days: u32) -> Result<Self, Error> {
        let mut params = CertificateParams::default();
        params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        params
            .distinguished_name
            .push(DnType::CommonName, format!("ATMAS site {site} CA"));
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        (params.not_before, params.not_after) = validity(days);
        let key = KeyPair::generate().map_err(|source| Error::Certificate {
            what: "generating the CA's key".into(),
            source,
        })?;
        let cert = params
            .self_signed(&key)
            .map_err(|source| Error::Certificate {
                what: "signing the CA".into(),
                source,
            })?;
        Ok(Self {
            cert_pem: cert.pem(),
            issuer: Issuer::new(params, key),
        })
    }

    /// The CA a site's directory keeps in `ca/`.
    fn load(ca_dir: &Path) -> Result<Self, Error> {
        let read = |file: &str| {
            let path = ca_dir.join(file);
            std::fs::read_to_string(&path).map_err(|source| Error::Read { path, source })
        };
        let cert_pem = read("ca.pem")?;
        let key = KeyPair::from_pem(&read("ca.key")?).map_err(|source| Error::Certificate {
            what: format!("reading {}", ca_dir.join("ca.key").display()),
            source,
        })?;
        let issuer =
            Issuer::from_ca_cert_pem(&cert_pem, key).map_err(|source| Error::Certificate {
                what: format!("reading {}", ca_dir.join("ca.pem").display()),
                source,
            })?;
        Ok(Self { cert_pem, issuer })
    }

    /// A new key and certificate for `id`, in its directory under `out`, which must not
    /// exist yet, with the CA's certificate beside them.
    fn issue(&self, out: &Path, id: &Identity, days: u32) -> Result<(), Error> {
        let dir = out.join(&id.dir);
        if dir.exists() {
            return Err(Error::Exists(dir));
        }
        let (not_before, not_after) = validity(days);
        let (cert, key) = self.sign(id, not_before, not_after)?;
        create_dir(&dir)?;
        write_file(&dir.join("ca.pem"), &self.cert_pem, false)?;
        write_file(&dir.join("cert.pem"), &cert, false)?;
        write_file(&dir.join("key.pem"), &key, true)
    }

    /// A certificate and key for `id`, a server's for the cloud (and a robot's ROS 2
    /// machine) and a client's for the rest.
    fn sign(
        &self,
        id: &Identity,
        not_before: time::OffsetDateTime,
        not_after: time::OffsetDateTime,
    ) -> Result<(String, String), Error> {
        let (flag, addresses) = &id.addresses;
        let mut params = CertificateParams::default();
        params
            .distinguished_name
            .push(DnType::CommonName, id.common_name.as_str());
        for a in addresses {
            params.subject_alt_names.push(match a.parse() {
                Ok(ip) => SanType::IpAddress(ip),
                Err(_) => {
                    SanType::DnsName(a.clone().try_into().map_err(|source| Error::Address {
                        flag,
                        address: a.clone(),
                        source,
                    })?)
                }
            });
        }
        params.key_usages = vec![
            KeyUsagePurpose::DigitalSignature,
            KeyUsagePurpose::KeyEncipherment,
        ];
        params.extended_key_usages = if id.server {
            vec![ExtendedKeyUsagePurpose::ServerAuth]
        } else {
            vec![ExtendedKeyUsagePurpose::ClientAuth]
        };
        params.use_authority_key_identifier_extension = true;
        params.not_before = not_before;
        params.not_after = not_after;
        let key = KeyPair::generate().map_err(|source| Error::Certificate {
            what: "generating a key".into(),
            source,
        })?;
        let cert = params
            .signed_by(&key, &self.issuer)
            .map_err(|source| Error::Certificate {
                what: format!("signing {}", id.common_name),
                source,
            })?;
        Ok((cert.pem(), key.serialize_pem()))
    }
}

/// A machine that holds a key and a certificate of the site's CA.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Identity {
    /// Its directory's name.
    dir: String,
    common_name: String,
    /// The names or addresses others reach it at, and the option that gave them.
    addresses: (&'static str, Vec<String>),
    /// Whether it is a server (the cloud's router, a robot's ROS 2 router) or a client.
    server: bool,
}

/// The CA's days for machines' `days`: ten times theirs.
fn ca_days(days: u32) -> u32 {
    days.max(1).saturating_mul(10)
}

/// Whether the machine in `dir` can be revoked: a client's certificate can, by dropping its
/// name from the access control that admits it. A server's cannot: its clients check it
/// against the CA alone, so only a new CA (and every machine new trust) replaces it.
fn revocable(dir: &str) -> Result<(), Error> {
    if dir == "cloud" || dir.starts_with("ros2-") {
        return Err(Error::NotRevocable(dir.to_owned()));
    }
    Ok(())
}

/// Valid from an hour ago (clocks differ a little) for `days`.
fn validity(days: u32) -> (time::OffsetDateTime, time::OffsetDateTime) {
    let now = time::OffsetDateTime::now_utc();
    (
        now - time::Duration::hours(1),
        now + time::Duration::days(i64::from(days.max(1))),
    )
}

fn create_dir(dir: &Path) -> Result<(), Error> {
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_owned(),
        source,
    })
}

/// Writes `text` to `path`; keys readable by their owner only.
fn write_file(path: &Path, text: &str, secret: bool) -> Result<(), Error> {
    use std::io::Write as _;
    use std::os::unix::fs::OpenOptionsExt as _;
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(if secret { 0o600 } else { 0o644 })
        .open(path)
        .and_then(|mut file| file.write_all(text.as_bytes()))
        .map_err(|source| Error::Io {
            path: path.to_owned(),
            source,
        })
}

/// Replaces `path` with `text` whole: written beside it, then renamed over it, so a machine
/// never reads half a key or config (and a key is never, even briefly, readable by others).
fn replace_file(path: &Path, text: &str, secret: bool) -> Result<(), Error> {
    let mut name = path.as_os_str().to_owned();
    name.push(".new");
    let new = PathBuf::from(name);
    // Left by a write that died: ours, and stale.
    let _ = std::fs::remove_file(&new);
    write_file(&new, text, secret)?;
    std::fs::rename(&new, path).map_err(|source| Error::Io {
        path: path.to_owned(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example_spec() -> Spec {
        Spec {
            site: "store-17".into(),
            robots: vec!["panda-1".into(), "panda-2".into()],
            stations: vec!["s1=panda-1".into()],
            cloud_addresses: vec!["cloud.store-17.example".into()],
            state_dir: "/var/lib/atmas".into(),
            driver: RobotDriver::Sim,
            ros2_connect: Vec::new(),
            revoked: Vec::new(),
        }
    }

    fn example() -> Site {
        Site::new(&example_spec()).expect("a valid site")
    }

    /// `config/deploy/` is the generator's output for its example site, so the two cannot
    /// drift apart: every config, unit and `site.toml` (keys and certificates are left out).
    #[test]
    fn the_checked_in_deployment_is_the_generators_output() {
        let site = example();
        let spec = lifecycle::site_toml(site.spec(), 365).expect("a site.toml");
        let mut files = site.files();
        files.push((PathBuf::from("site.toml"), spec));
        assert!(
            files
                .iter()
                .any(|(p, _)| p.ends_with("atmas-robot-panda-1.service"))
        );
        for (file, text) in files {
            let path = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../config/deploy")
                .join(file);
            if std::env::var_os("ATMAS_REGENERATE_DEPLOY").is_some() {
                std::fs::write(&path, &text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                continue;
            }
            let on_disk = std::fs::read_to_string(&path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert_eq!(
                on_disk,
                text,
                "{} differs from the generator's; regenerate it with \
                 `ATMAS_REGENERATE_DEPLOY=1 cargo test -p atmas-deploy checked_in`",
                path.display()
            );
        }
    }

    #[test]
    fn every_machines_zenoh_config_is_accepted_by_zenoh() {
        // The node configs are parsed by `config`'s test of `config/deploy/`.
        let site = example();
        for m in &site.machines {
            let config = zenoh::Config::from_json5(&site.zenoh(m))
                .unwrap_or_else(|e| panic!("{}: {e}", m.dir));
            // No link outlives the certificate it was opened with.
            let close = config
                .get_json("transport/link/tls/close_link_on_expiration")
                .unwrap_or_else(|e| panic!("{}: {e}", m.dir));
            assert_eq!(close, "true", "{}", m.dir);
        }
    }

    /// Each node machine's unit runs exactly the command `commands` gives for it, from the
    /// installed binary and directory, as the unprivileged `atmas` with the edge's real-time
    /// limits; and systemd, where it is here, finds nothing wrong with it.
    #[test]
    fn each_nodes_unit_runs_its_command_confined() {
        let site = example();
        let commands = site.commands(Path::new(INSTALL_DIR));
        let mut units = 0;
        for m in &site.machines {
            let Some(unit) = site.unit(m) else {
                assert!(matches!(m.role, Role::Admin | Role::Recorder), "{}", m.dir);
                continue;
            };
            units += 1;
            let lines: Vec<&str> = unit.lines().collect();
            let value = |key: &str| -> Vec<&str> {
                lines
                    .iter()
                    .filter_map(|l| l.strip_prefix(key)?.strip_prefix('='))
                    .collect()
            };
            let (_, command) = commands.iter().find(|(d, _)| d == &m.dir).expect("listed");
            let installed = command.replacen("atmas", INSTALLED_BINARY, 1);
            assert_eq!(value("ExecStart"), [installed.as_str()], "{}", m.dir);
            assert!(
                installed.ends_with(&format!("--config /etc/atmas/{}/atmas.toml", m.dir)),
                "{installed}"
            );
            for (key, want) in [
                ("User", "atmas"),
                ("Restart", "on-failure"),
                ("NoNewPrivileges", "yes"),
                ("ProtectSystem", "strict"),
            ] {
                assert_eq!(value(key), [want], "{}: {key}", m.dir);
            }
            let robot = matches!(m.role, Role::Robot(_));
            let rt = value("LimitRTPRIO");
            assert_eq!(!rt.is_empty(), robot, "{}", m.dir);
            if robot {
                assert_eq!(value("LimitMEMLOCK"), ["infinity"]);
                let priority: i32 = rt[0].parse().expect("a number");
                assert!(priority >= atmas_edge::EdgeConfig::default().realtime_priority);
            }
            if matches!(m.role, Role::Cloud | Role::Robot(_)) {
                assert_eq!(value("StateDirectory"), ["atmas"], "{}", m.dir);
                assert_eq!(value("ReadWritePaths"), ["/var/lib/atmas"], "{}", m.dir);
            }
            verify_unit(&unit::file_name(&m.dir), &unit);
        }
        assert_eq!(units, 4, "the cloud, two robots, a station");
    }

    /// `systemd-analyze verify` on `unit`, when systemd is on this machine; a machine
    /// without it (a container) checks the rest alone.
    fn verify_unit(name: &str, unit: &str) {
        let dir = tempfile::tempdir().expect("a directory");
        let path = dir.path().join(name);
        // systemd checks that ExecStart's program exists: this test's own binary stands in
        // for the one not installed here.
        let me = std::env::current_exe().expect("this test's binary");
        let text = unit.replace(INSTALLED_BINARY, &me.display().to_string());
        std::fs::write(&path, text).expect("written");
        let Ok(out) = std::process::Command::new("systemd-analyze")
            .arg("verify")
            .arg(&path)
            .output()
        else {
            return;
        };
        let said = String::from_utf8_lossy(&out.stderr);
        // Its own complaints about the host (no running systemd, other units) are not ours.
        let ours: Vec<&str> = said.lines().filter(|l| l.contains(name)).collect();
        assert!(out.status.success() && ours.is_empty(), "{name}: {said}");
    }

    #[test]
    fn no_grant_reaches_past_its_machines_own_keys() {
        let site = example();
        let mut own_commands = 0;
        for m in &site.machines {
            for grant in site.grants(&m.role) {
                for key in &grant.keys {
                    let broad = key == "atmas/store-17/**";
                    let reads_only = grant.flow == "egress"
                        || grant
                            .messages
                            .iter()
                            .all(|m| m.starts_with("declare_") || *m == "liveliness_query");
                    assert!(
                        !broad || reads_only || m.role == Role::Recorder,
                        "{}: {key} for {:?}",
                        m.dir,
                        grant.messages
                    );
                    if let Role::Robot(r) | Role::Station { robot: r, .. } = &m.role
                        && key.contains("/robot/")
                        && !broad
                    {
                        assert!(key.contains(&format!("/robot/{r}/")), "{}: {key}", m.dir);
                    }
                    // A station may speak only as itself: every command key it may write
                    // ends in its own id, and none of its writes is a wildcard.
                    if let Role::Station { id, .. } = &m.role
                        && grant.flow == "ingress"
                        && !reads_only
                    {
                        assert!(!key.contains('*'), "{}: {key}", m.dir);
                        if let Some(station) = site.keys.station_of(key) {
                            assert_eq!(station, id, "{}: {key}", m.dir);
                            own_commands += 1;
                        }
                    }
                }
            }
        }
        let stations = site
            .machines
            .iter()
            .filter(|m| matches!(m.role, Role::Station { .. }))
            .count();
        // Teleop, autonomy, heartbeat and reset, each station's own.
        assert_eq!(own_commands, 4 * stations);
    }

    #[test]
    fn every_machines_streams_are_rate_limited_at_its_own_rate_and_no_event_is() {
        let site = example();
        let config = json5_body(&site.zenoh(&site.machines[0]));
        assert_eq!(site.machines[0].role, Role::Cloud);
        let items = config["downsampling"]
            .as_array()
            .expect("downsampling rules");
        let k = &site.keys;
        for m in &site.machines {
            let item = items.iter().find(|i| i["id"] == m.dir.as_str());
            let (Role::Robot(_) | Role::Station { .. }) = &m.role else {
                assert!(item.is_none(), "{} streams nothing", m.dir);
                continue;
            };
            let item = item.expect("a machine's rules");
            assert_eq!(item["flows"], json!(["ingress"]));
            assert_eq!(item["messages"], json!(["put"]));
            let rules: Vec<(&str, f64)> = item["rules"]
                .as_array()
                .expect("rules")
                .iter()
                .map(|r| {
                    (
                        r["key_expr"].as_str().expect("a key"),
                        r["freq"].as_f64().expect("Hz"),
                    )
                })
                .collect();
            let written: Vec<String> = site
                .grants(&m.role)
                .into_iter()
                .filter(|g| g.flow == "ingress" && g.messages.contains(&"put"))
                .flat_map(|g| g.keys)
                .collect();
            for (key, _) in &rules {
                assert!(
                    written.iter().any(|w| w == key),
                    "{}: a rule on {key}, which it does not write",
                    m.dir
                );
            }
            let expected: Vec<(String, f64)> = match &m.role {
                Role::Robot(r) => vec![
                    (k.robot(r, Topic::State), 2.0 * ROBOT_RATE_HZ),
                    (k.robot(r, Topic::CameraLeft), 60.0),
                    (k.robot(r, Topic::CameraRight), 60.0),
                    (k.health(NodeKind::Edge, r), 2.0),
                ],
                Role::Station { id, robot } => vec![
                    (k.station(robot, Topic::Teleop, id), 400.0),
                    (k.station(robot, Topic::Heartbeat, id), 20.0),
                    (k.health(NodeKind::Operator, id), 2.0),
                ],
                _ => unreachable!("streams only from robots and stations"),
            };
            let got: Vec<(String, f64)> = rules.iter().map(|&(k, f)| (k.to_owned(), f)).collect();
            assert_eq!(got, expected, "{}", m.dir);
            // The e-stop travels as an autonomy request: nothing may drop it.
            if let Role::Station { id, robot } = &m.role {
                let autonomy = k.station(robot, Topic::Autonomy, id);
                assert!(written.contains(&autonomy));
                assert!(rules.iter().all(|(key, _)| *key != autonomy));
            }
        }
    }

    fn ros2(connect: &[&str]) -> Result<Site, Error> {
        Site::new(&Spec {
            driver: RobotDriver::Ros2,
            ros2_connect: connect.iter().map(|s| (*s).to_owned()).collect(),
            ..example_spec()
        })
    }

    #[test]
    fn a_ros2_robot_reaches_its_machines_router_on_loopback_or_over_quic_with_its_certificate() {
        let site = ros2(&["panda-2=quic/10.0.0.5:7447"]).expect("a valid site");
        let [local, remote] = [&site.robot_pcs[0], &site.robot_pcs[1]];
        assert_eq!(
            (local.robot.as_str(), local.remote.as_ref()),
            ("panda-1", None)
        );
        assert_eq!(local.endpoint, "tcp/127.0.0.1:7447");
        assert_eq!(remote.remote, Some(("10.0.0.5".to_owned(), 7447)));
        for pc in &site.robot_pcs {
            let text = site.ros2_router(pc);
            let config: Value = json5_body(&text);
            zenoh::Config::from_json5(&text).unwrap_or_else(|e| panic!("{}: {e}", pc.robot));
            let listen = config["listen"]["endpoints"].as_array().expect("endpoints");
            assert_eq!(
                listen[0], "tcp/127.0.0.1:7447",
                "its own ROS nodes, on loopback"
            );
            let acl = &config["access_control"];
            match &pc.remote {
                None => {
                    assert_eq!(listen.len(), 1, "nothing but loopback: {listen:?}");
                    assert!(acl.is_null());
                }
                Some(_) => {
                    assert_eq!(listen[1], "quic/0.0.0.0:7447");
                    assert_eq!(acl["default_permission"], "deny");
                    let subjects = acl["subjects"].to_string();
                    assert!(subjects.contains("robot-panda-2.store-17"), "{subjects}");
                    assert!(!subjects.contains("station"), "{subjects}");
                    assert_eq!(config["transport"]["link"]["tls"]["enable_mtls"], true);
                    // The robot's edge gets topics, not services.
                    let robots = &acl["rules"][1];
                    assert_eq!(acl["policies"][1]["rules"][0], robots["id"]);
                    let messages = robots["messages"].as_array().expect("messages");
                    for service in ["query", "reply", "declare_queryable"] {
                        assert!(!messages.iter().any(|m| m == service), "{robots}");
                    }
                }
            }
        }
        let m = |dir: &str| {
            site.machines
                .iter()
                .find(|m| m.dir == dir)
                .expect("the robot")
                .clone()
        };
        let local_toml = site.node_config(&m("robot-panda-1"));
        let remote_toml = site.node_config(&m("robot-panda-2"));
        for (text, tls) in [(&local_toml, false), (&remote_toml, true)] {
            let file: ConfigFile = toml::from_str(text).expect("a node config");
            assert!(matches!(
                file.edge.driver,
                atmas_edge::DriverConfig::Ros2(_)
            ));
            assert_eq!(file.edge.ros2.tls.is_some(), tls, "{text}");
            file.edge.validate().expect("valid");
        }
        assert!(remote_toml.contains("connect = [\"quic/10.0.0.5:7447\"]"));
    }

    /// A generated JSON5 file's JSON, past its comment lines.
    fn json5_body(text: &str) -> Value {
        let body: String = text
            .lines()
            .filter(|l| !l.starts_with("//"))
            .collect::<Vec<_>>()
            .join("\n");
        serde_json::from_str(&body).expect("JSON")
    }

    #[test]
    fn an_arm_is_never_driven_in_the_clear_across_machines() {
        for (given, says) in [
            ("panda-1=tcp/10.0.0.5:7447", "in the clear"),
            ("panda-9=quic/10.0.0.5:7447", "not in --robots"),
            ("quic/10.0.0.5", "no port"),
            ("udp/10.0.0.5:7447", "neither"),
        ] {
            let err = ros2(&[given]).expect_err(given).to_string();
            assert!(err.contains(says), "{given}: {err}");
        }
        let twice = ros2(&["quic/10.0.0.5:7447", "panda-1=quic/10.0.0.6:7447"]);
        assert!(twice.is_err_and(|e| e.to_string().contains("second")));
        let sim = Site::new(&Spec {
            ros2_connect: vec!["quic/10.0.0.5:7447".into()],
            ..example_spec()
        });
        assert!(sim.is_err_and(|e| e.to_string().contains("--driver ros2")));
    }

    #[test]
    fn an_existing_directory_is_never_written_into() {
        let dir = tempfile::tempdir().expect("a directory");
        let err = example().write(dir.path(), 1).expect_err("it exists");
        assert!(matches!(err, Error::Exists(_)), "{err}");
        assert_eq!(
            std::fs::read_dir(dir.path()).expect("readable").count(),
            0,
            "nothing written"
        );
    }

    #[test]
    fn a_station_for_an_unknown_robot_is_refused() {
        let spec = Spec {
            site: "s".into(),
            robots: vec!["a".into()],
            stations: vec!["one=b".into()],
            cloud_addresses: vec!["c".into()],
            state_dir: "/tmp".into(),
            driver: RobotDriver::Sim,
            ros2_connect: Vec::new(),
            revoked: Vec::new(),
        };
        let err = Site::new(&spec).expect_err("b is no robot");
        assert!(
            matches!(&err, Error::UnknownRobot { station, robot } if station == "one" && robot == "b"),
            "{err}"
        );
    }
}
