//! The key-expression scheme: the one place that spells out where each message lives.
//!
//! | key | message |
//! |---|---|
//! | `atmas/<site>/robot/<robot>/state` | [`RobotState`](crate::msg::RobotState) |
//! | `atmas/<site>/robot/<robot>/teleop/<station>` | [`TeleopCommand`](crate::msg::TeleopCommand) |
//! | `atmas/<site>/robot/<robot>/autonomy/<station>` | [`AutonomyRequest`](crate::msg::AutonomyRequest) |
//! | `atmas/<site>/robot/<robot>/intent` | [`IntentUpdate`](crate::msg::IntentUpdate) |
//! | `atmas/<site>/robot/<robot>/plan` | [`Plan`](crate::msg::Plan) |
//! | `atmas/<site>/robot/<robot>/heartbeat/<station>` | [`Heartbeat`](crate::msg::Heartbeat) |
//! | `atmas/<site>/robot/<robot>/path` | [`EdgePath`](crate::msg::EdgePath) |
//! | `atmas/<site>/robot/<robot>/scene` | [`Scene`](crate::msg::Scene) (also a queryable) |
//! | `atmas/<site>/robot/<robot>/camera/left`, `.../camera/right` | [`CameraFrame`](crate::msg::CameraFrame) |
//! | `atmas/<site>/robot/<robot>/reset/<station>` | [`ResetRequest`](crate::msg::ResetRequest) in, [`ResetDone`](crate::msg::ResetDone) out (queryable) |
//! | `atmas/<site>/robot/<robot>/alive` | liveliness token of the robot's edge |
//! | `atmas/<site>/library/<task>` | [`MotionLibrary`](crate::msg::MotionLibrary) (also a queryable) |
//! | `atmas/<site>/library/<task>/demos/<sender>` | [`Demonstration`](crate::msg::Demonstration) in, [`DemoReceipt`](crate::msg::DemoReceipt) out (queryable); `<sender>` is whose quota it counts against |
//! | `atmas/<site>/library/<task>/versions` | [`VersionsRequest`](crate::msg::VersionsRequest) in, [`LibraryVersions`](crate::msg::LibraryVersions) out (queryable) |
//! | `atmas/<site>/library/<task>/export` | [`ExportRequest`](crate::msg::ExportRequest) in, [`DemoSet`](crate::msg::DemoSet) out (queryable) |
//! | `atmas/<site>/registry` | [`RegistrySnapshot`](crate::msg::RegistrySnapshot) (queryable) |
//! | `atmas/<site>/health/<node>/<id>` | [`NodeHealth`](crate::msg::NodeHealth) |
//! | `atmas/<site>/trial/<operator>` | [`TrialResult`](crate::msg::TrialResult) |
//!
//! What a station sends its robot (the [`Topic::COMMANDS`]) lives under a key ending in the
//! station: the site's router grants each station's certificate only its own, and the edge
//! takes the sender from the key ([`Keys::station_of`]), so no station can speak for another.
//!
//! The table is also code: [`port`] and [`station_port`] hold each per-robot topic with its
//! message type, and
//! [`Keys`] hands out typed [`Key`]s and [`Service`]s, which the [`bus`](crate::bus) declares
//! take, so a key and the type published or queried on it cannot disagree. The plain `String`
//! methods ([`Keys::robot`], [`Keys::library`], ...) remain for what needs the raw key (access
//! rules, the recorder); declaring on one takes an explicit [`Key::raw`] or [`Service::raw`].

use std::fmt;
use std::marker::PhantomData;

use crate::Error;
use crate::msg::{
    AutonomyRequest, CameraFrame, DemoReceipt, DemoSet, Demonstration, EdgePath, ExportRequest,
    Heartbeat, IntentUpdate, LibraryRequest, LibraryVersions, MotionLibrary, NodeHealth, NodeKind,
    Plan, RegistryRequest, RegistrySnapshot, ResetDone, ResetRequest, RobotState, Scene,
    SceneRequest, TeleopCommand, TrialResult, TrialStart, TrialTrace, VersionsRequest,
};
use crate::validate::id;
use crate::wire::Message;

const ROOT: &str = "atmas";

/// A per-robot topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Topic {
    /// Robot state, edge → all.
    State,
    /// Teleop commands, operator → edge.
    Teleop,
    /// Autonomy requests, operator → edge.
    Autonomy,
    /// Intent updates, cloud → all.
    Intent,
    /// Plans, cloud → all: guidance for the operator.
    Plan,
    /// Operator heartbeats, operator → edge.
    Heartbeat,
    /// The path the edge executes, edge → all.
    Path,
    /// The scene, edge → all.
    Scene,
    /// Left camera frames, edge → operator.
    CameraLeft,
    /// Right camera frames, edge → operator.
    CameraRight,
    /// Trial resets, study harness → edge (a queryable).
    Reset,
    /// Trial starts, study harness → cloud and recorders.
    Trial,
    /// Each trial's belief over time, cloud → recorders.
    Trace,
    /// The edge's liveliness token.
    Alive,
}

impl Topic {
    /// Every per-robot topic.
    pub const ALL: [Topic; 14] = [
        Topic::State,
        Topic::Teleop,
        Topic::Autonomy,
        Topic::Intent,
        Topic::Plan,
        Topic::Heartbeat,
        Topic::Path,
        Topic::Scene,
        Topic::CameraLeft,
        Topic::CameraRight,
        Topic::Reset,
        Topic::Trial,
        Topic::Trace,
        Topic::Alive,
    ];

    /// The per-robot topics an edge acts on, each station's under a key of its own: what a
    /// replay must not put back on a live site. Reset is a queryable, but a recording may
    /// still hold puts on its key.
    pub const COMMANDS: [Topic; 4] = [
        Topic::Teleop,
        Topic::Autonomy,
        Topic::Heartbeat,
        Topic::Reset,
    ];

    /// The topic's suffix after `robot/<robot>/`.
    pub const fn suffix(self) -> &'static str {
        match self {
            Topic::State => "state",
            Topic::Teleop => "teleop",
            Topic::Autonomy => "autonomy",
            Topic::Intent => "intent",
            Topic::Plan => "plan",
            Topic::Heartbeat => "heartbeat",
            Topic::Path => "path",
            Topic::Scene => "scene",
            Topic::CameraLeft => "camera/left",
            Topic::CameraRight => "camera/right",
            Topic::Reset => "reset",
            Topic::Trial => "trial",
            Topic::Trace => "trace",
            Topic::Alive => "alive",
        }
    }
}

macro_rules! typed_topic {
    ($(#[$doc:meta])* $name:ident) => {
        $(#[$doc])*
        #[derive(Debug)]
        pub struct $name<M> {
            topic: Topic,
            _message: PhantomData<fn() -> M>,
        }

        impl<M> Clone for $name<M> {
            fn clone(&self) -> Self {
                *self
            }
        }

        impl<M> Copy for $name<M> {}

        impl<M> $name<M> {
            const fn new(topic: Topic) -> Self {
                Self {
                    topic,
                    _message: PhantomData,
                }
            }

            /// The topic.
            pub const fn topic(self) -> Topic {
                self.topic
            }
        }
    };
}

typed_topic! {
    /// A per-robot topic and the message type published on it: an entry of the [`port`] table.
    Port
}

typed_topic! {
    /// A per-robot topic stations send on, and its message type: an entry of the
    /// [`station_port`] table. Its keys end in the sending station.
    StationPort
}

macro_rules! ports {
    (
        $(#[$mdoc:meta])* mod $module:ident: $port:ident, from_station = $from_station:literal;
        $($(#[$doc:meta])* $name:ident: $msg:ty = $topic:ident;)*
    ) => {
        $(#[$mdoc])*
        pub mod $module {
            use super::*;

            $($(#[$doc])* pub const $name: $port<$msg> = $port::new(Topic::$topic);)*

            // A table's messages are stations' exactly when the receivers check their
            // sender against the key ([`Message::FROM_STATION`]).
            const _: () = assert!($(<$msg as Message>::FROM_STATION == $from_station &&)* true);

            /// Each entry's topic and message type name, for checks over the whole table.
            pub const ALL: &[(Topic, &str)] = &[$((Topic::$topic, <$msg as Message>::NAME)),*];
        }
    };
}

ports! {
    /// The `Topic → message type` table of the per-robot topics published on.
    mod port: Port, from_station = false;
    /// Robot state, edge → all.
    STATE: RobotState = State;
    /// Intent updates, cloud → all.
    INTENT: IntentUpdate = Intent;
    /// Plans, cloud → all.
    PLAN: Plan = Plan;
    /// The path the edge executes, edge → all.
    PATH: EdgePath = Path;
    /// The scene, edge → all (also answered to [`Keys::scene_service`] queries).
    SCENE: Scene = Scene;
    /// Left camera frames, edge → operator.
    CAMERA_LEFT: CameraFrame = CameraLeft;
    /// Right camera frames, edge → operator.
    CAMERA_RIGHT: CameraFrame = CameraRight;
    /// Trial starts, study harness → cloud and recorders.
    TRIAL: TrialStart = Trial;
    /// Each trial's belief over time, cloud → recorders.
    TRACE: TrialTrace = Trace;
}

ports! {
    /// The `Topic → message type` table of what stations send their robot: each station on a
    /// key of its own ([`Keys::from_station`]), so the router's access control, which grants
    /// each station's certificate only its own, is what vouches for who sent a command.
    mod station_port: StationPort, from_station = true;
    /// Teleop commands, operator → edge.
    TELEOP: TeleopCommand = Teleop;
    /// Autonomy requests, operator → edge.
    AUTONOMY: AutonomyRequest = Autonomy;
    /// Operator heartbeats, operator → edge.
    HEARTBEAT: Heartbeat = Heartbeat;
}

/// A key expression on which messages of type `M` are published.
pub struct Key<M> {
    expr: String,
    _message: PhantomData<fn() -> M>,
}

impl<M> Key<M> {
    /// A key `M` is published on that the [`Keys`] table does not name (a benchmark's own
    /// key, a key read from a recording): the caller vouches for the type.
    pub fn raw(expr: impl Into<String>) -> Self {
        Self {
            expr: expr.into(),
            _message: PhantomData,
        }
    }

    /// The key expression.
    pub fn as_str(&self) -> &str {
        &self.expr
    }

    /// The key expression, owned.
    pub fn into_string(self) -> String {
        self.expr
    }
}

impl<M> Clone for Key<M> {
    fn clone(&self) -> Self {
        Self::raw(self.expr.clone())
    }
}

impl<M> PartialEq for Key<M> {
    fn eq(&self, other: &Self) -> bool {
        self.expr == other.expr
    }
}

impl<M> Eq for Key<M> {}

impl<M> fmt::Debug for Key<M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_tuple("Key").field(&self.expr).finish()
    }
}

impl<M> fmt::Display for Key<M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.expr)
    }
}

/// A key expression answering `Req` queries with `Rep`.
pub struct Service<Req, Rep> {
    expr: String,
    _messages: PhantomData<fn(Req) -> Rep>,
}

impl<Req, Rep> Service<Req, Rep> {
    /// A service the [`Keys`] table does not name: the caller vouches for the types.
    pub fn raw(expr: impl Into<String>) -> Self {
        Self {
            expr: expr.into(),
            _messages: PhantomData,
        }
    }

    /// The key expression.
    pub fn as_str(&self) -> &str {
        &self.expr
    }
}

impl<Req, Rep> Clone for Service<Req, Rep> {
    fn clone(&self) -> Self {
        Self::raw(self.expr.clone())
    }
}

impl<Req, Rep> PartialEq for Service<Req, Rep> {
    fn eq(&self, other: &Self) -> bool {
        self.expr == other.expr
    }
}

impl<Req, Rep> Eq for Service<Req, Rep> {}

impl<Req, Rep> fmt::Debug for Service<Req, Rep> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_tuple("Service").field(&self.expr).finish()
    }
}

impl<Req, Rep> fmt::Display for Service<Req, Rep> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.expr)
    }
}

/// Key expressions of one site.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    site: String,
}

impl Keys {
    /// Keys for `site`; the site must be a valid id.
    pub fn new(site: &str) -> Result<Self, Error> {
        id("site", site)?;
        Ok(Self {
            site: site.to_owned(),
        })
    }

    /// The site.
    pub fn site(&self) -> &str {
        &self.site
    }

    /// `atmas/<site>/robot/<robot>/<topic>`.
    pub fn robot(&self, robot: &str, topic: Topic) -> String {
        format!("{ROOT}/{}/robot/{robot}/{}", self.site, topic.suffix())
    }

    /// `atmas/<site>/robot/*/<topic>`: the topic for every robot.
    pub fn every_robot(&self, topic: Topic) -> String {
        self.robot("*", topic)
    }

    /// `atmas/<site>/robot/<robot>/<topic>/<station>`: what `station` sends `robot` on one
    /// of the [`Topic::COMMANDS`].
    pub fn station(&self, robot: &str, topic: Topic, station: &str) -> String {
        format!("{}/{station}", self.robot(robot, topic))
    }

    /// `atmas/<site>/robot/<robot>/<topic>/*`: what every station sends `robot` on `topic`.
    pub fn every_station(&self, robot: &str, topic: Topic) -> String {
        self.station(robot, topic, "*")
    }

    /// The sending station in a key of one of the [`Topic::COMMANDS`] of this site, if `key`
    /// is one: the chunk after the topic, and the last.
    pub fn station_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        let (_, rest) = self.split_robot(key)?;
        let (topic, station) = rest.split_once('/')?;
        let commands = Topic::COMMANDS.iter().any(|t| t.suffix() == topic);
        (commands && !station.is_empty() && !station.contains('/')).then_some(station)
    }

    /// The robot id in a per-robot key of this site, if `key` is one.
    pub fn robot_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        self.split_robot(key).map(|(robot, _)| robot)
    }

    /// A per-robot key of this site as its robot id and what follows it (empty if nothing).
    fn split_robot<'k>(&self, key: &'k str) -> Option<(&'k str, &'k str)> {
        let rest = key
            .strip_prefix(ROOT)?
            .strip_prefix('/')?
            .strip_prefix(self.site.as_str())?
            .strip_prefix("/robot/")?;
        let (robot, tail) = rest.split_once('/').unwrap_or((rest, ""));
        (!robot.is_empty()).then_some((robot, tail))
    }

    /// `atmas/<site>/library/<task>`.
    pub fn library(&self, task: &str) -> String {
        format!("{ROOT}/{}/library/{task}", self.site)
    }

    /// `atmas/<site>/library/<task>/demos/<sender>`: demonstrations `sender` sends. The
    /// cloud counts them against the sender the key names, which the router's access control
    /// ties to a certificate, never against a name the payload gives.
    pub fn demos(&self, task: &str, sender: &str) -> String {
        format!("{}/demos/{sender}", self.library(task))
    }

    /// The sender of a demonstration that came on `key`, if `key` is one of `task`'s.
    pub fn demos_sender<'k>(&self, task: &str, key: &'k str) -> Option<&'k str> {
        let sender = key.strip_prefix(self.demos(task, "").as_str())?;
        (!sender.is_empty() && !sender.contains('/')).then_some(sender)
    }

    /// `atmas/<site>/library/<task>/versions`.
    pub fn versions(&self, task: &str) -> String {
        format!("{}/versions", self.library(task))
    }

    /// `atmas/<site>/library/<task>/export`.
    pub fn export(&self, task: &str) -> String {
        format!("{}/export", self.library(task))
    }

    /// `atmas/<site>/registry`.
    pub fn registry(&self) -> String {
        format!("{ROOT}/{}/registry", self.site)
    }

    /// `atmas/<site>/trial/<operator>`: the trial results of one operator station.
    pub fn trials(&self, operator: &str) -> String {
        format!("{ROOT}/{}/trial/{operator}", self.site)
    }

    /// `atmas/<site>/trial/*`: every station's trial results.
    pub fn every_trial(&self) -> String {
        self.trials("*")
    }

    /// `atmas/<site>/health/<node>/<id>`.
    pub fn health(&self, kind: NodeKind, id: &str) -> String {
        format!("{ROOT}/{}/health/{}/{id}", self.site, kind.as_str())
    }

    /// `atmas/<site>/health/**`: every node's health.
    pub fn every_health(&self) -> String {
        format!("{ROOT}/{}/health/**", self.site)
    }

    /// The typed key of `port` for `robot`.
    pub fn port<M>(&self, robot: &str, port: Port<M>) -> Key<M> {
        Key::raw(self.robot(robot, port.topic()))
    }

    /// The typed key of `port` for every robot.
    pub fn every_port<M>(&self, port: Port<M>) -> Key<M> {
        Key::raw(self.every_robot(port.topic()))
    }

    /// The typed key `station` sends `robot` messages of `port` on.
    pub fn from_station<M>(&self, robot: &str, station: &str, port: StationPort<M>) -> Key<M> {
        Key::raw(self.station(robot, port.topic(), station))
    }

    /// The typed key of every station's messages of `port` to `robot`: what the edge hears.
    pub fn to_robot<M>(&self, robot: &str, port: StationPort<M>) -> Key<M> {
        Key::raw(self.every_station(robot, port.topic()))
    }

    /// The scene of `robot`, on query.
    pub fn scene_service(&self, robot: &str) -> Service<SceneRequest, Scene> {
        Service::raw(self.robot(robot, Topic::Scene))
    }

    /// Trial resets of `robot` asked by `station`.
    pub fn reset_service(&self, robot: &str, station: &str) -> Service<ResetRequest, ResetDone> {
        Service::raw(self.station(robot, Topic::Reset, station))
    }

    /// Trial resets of `robot` asked by any station: what the edge answers.
    pub fn every_reset_service(&self, robot: &str) -> Service<ResetRequest, ResetDone> {
        Service::raw(self.every_station(robot, Topic::Reset))
    }

    /// The motion library of `task` as published on each new version.
    pub fn library_port(&self, task: &str) -> Key<MotionLibrary> {
        Key::raw(self.library(task))
    }

    /// The motion library of `task`, current or of a given version, on query.
    pub fn library_service(&self, task: &str) -> Service<LibraryRequest, MotionLibrary> {
        Service::raw(self.library(task))
    }

    /// `sender`'s demonstrations of `task` (`*`: everyone's), put without asking for a
    /// receipt.
    pub fn demos_port(&self, task: &str, sender: &str) -> Key<Demonstration> {
        Key::raw(self.demos(task, sender))
    }

    /// `sender`'s demonstrations of `task` (`*`: everyone's), each answered with a receipt.
    pub fn demos_service(&self, task: &str, sender: &str) -> Service<Demonstration, DemoReceipt> {
        Service::raw(self.demos(task, sender))
    }

    /// The version history of `task`'s library.
    pub fn versions_service(&self, task: &str) -> Service<VersionsRequest, LibraryVersions> {
        Service::raw(self.versions(task))
    }

    /// Every demonstration of `task`.
    pub fn export_service(&self, task: &str) -> Service<ExportRequest, DemoSet> {
        Service::raw(self.export(task))
    }

    /// The cloud's robot registry.
    pub fn registry_service(&self) -> Service<RegistryRequest, RegistrySnapshot> {
        Service::raw(self.registry())
    }

    /// The health of node `kind` named `id`.
    pub fn health_port(&self, kind: NodeKind, id: &str) -> Key<NodeHealth> {
        Key::raw(self.health(kind, id))
    }

    /// Every node's health.
    pub fn every_health_port(&self) -> Key<NodeHealth> {
        Key::raw(self.every_health())
    }

    /// The trial results of one operator station.
    pub fn trials_port(&self, operator: &str) -> Key<TrialResult> {
        Key::raw(self.trials(operator))
    }

    /// Every station's trial results.
    pub fn every_trial_port(&self) -> Key<TrialResult> {
        Key::raw(self.every_trial())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout() {
        let k = Keys::new("lab").expect("valid site");
        assert_eq!(
            k.robot("panda-1", Topic::State),
            "atmas/lab/robot/panda-1/state"
        );
        assert_eq!(
            k.robot("panda-1", Topic::CameraRight),
            "atmas/lab/robot/panda-1/camera/right"
        );
        assert_eq!(k.every_robot(Topic::Alive), "atmas/lab/robot/*/alive");
        assert_eq!(k.library("pick"), "atmas/lab/library/pick");
        assert_eq!(
            k.demos("pick", "admin"),
            "atmas/lab/library/pick/demos/admin"
        );
        assert_eq!(
            k.demos_sender("pick", &k.demos("pick", "admin")),
            Some("admin")
        );
        assert_eq!(k.demos_sender("pick", &k.demos("pick", "*")), Some("*"));
        assert_eq!(k.demos_sender("pick", &k.demos("place", "admin")), None);
        assert_eq!(k.demos_sender("pick", "atmas/lab/library/pick/demos"), None);
        assert_eq!(k.demos_sender("pick", &k.demos("pick", "a/b")), None);
        assert_eq!(k.registry(), "atmas/lab/registry");
        assert_eq!(k.health(NodeKind::Cloud, "c1"), "atmas/lab/health/cloud/c1");
    }

    #[test]
    fn robot_of_parses_only_this_site() {
        let k = Keys::new("lab").expect("valid site");
        assert_eq!(k.robot_of("atmas/lab/robot/r7/camera/left"), Some("r7"));
        assert_eq!(k.robot_of("atmas/lab/robot/r7/alive"), Some("r7"));
        assert_eq!(k.robot_of("atmas/other/robot/r7/alive"), None);
        assert_eq!(k.robot_of("atmas/labx/robot/r7/alive"), None);
        assert_eq!(k.robot_of("atmas/lab/library/pick"), None);
    }

    #[test]
    fn station_keys_name_the_sender_and_only_on_commands() {
        let k = Keys::new("lab").expect("valid site");
        for topic in Topic::COMMANDS {
            let key = k.station("r7", topic, "s1");
            assert_eq!(key, format!("atmas/lab/robot/r7/{}/s1", topic.suffix()));
            assert_eq!(k.station_of(&key), Some("s1"));
            assert_eq!(k.robot_of(&key), Some("r7"));
            assert_eq!(k.station_of(&k.robot("r7", topic)), None, "{topic:?}");
            assert_eq!(k.station_of(&format!("{key}/more")), None);
        }
        assert_eq!(k.station_of("atmas/lab/robot/r7/state/s1"), None);
        assert_eq!(k.station_of("atmas/lab/robot/r7/camera/left"), None);
        assert_eq!(k.station_of("atmas/other/robot/r7/teleop/s1"), None);
        assert_eq!(
            k.every_station("r7", Topic::Teleop),
            "atmas/lab/robot/r7/teleop/*"
        );
        // The router's rule for the edge, `teleop/*`, must include every station's key.
        let edge = zenoh::key_expr::KeyExpr::new(k.every_station("r7", Topic::Teleop))
            .expect("a key expression");
        let sent = zenoh::key_expr::KeyExpr::new(k.station("r7", Topic::Teleop, "s1"))
            .expect("a key expression");
        assert!(edge.includes(&sent));
    }

    #[test]
    fn every_published_topic_has_one_type() {
        let both: Vec<(Topic, &str)> = port::ALL.iter().chain(station_port::ALL).copied().collect();
        for topic in Topic::ALL {
            let entries: Vec<&str> = both
                .iter()
                .filter(|(t, _)| *t == topic)
                .map(|(_, name)| *name)
                .collect();
            // Reset is only queried and Alive is a liveliness token: nothing is published there.
            let expected = usize::from(!matches!(topic, Topic::Reset | Topic::Alive));
            assert_eq!(entries.len(), expected, "{topic:?}: {entries:?}");
        }
        assert_eq!(port::STATE.topic(), Topic::State);
        assert_eq!(port::CAMERA_RIGHT.topic(), Topic::CameraRight);
        let name = |topic| port::ALL.iter().find(|(t, _)| *t == topic).map(|(_, n)| *n);
        assert_eq!(name(Topic::State), Some(RobotState::NAME));
        assert_eq!(name(Topic::CameraLeft), Some(CameraFrame::NAME));
    }

    #[test]
    fn typed_keys_are_the_raw_keys_and_round_trip() {
        let k = Keys::new("lab").expect("valid site");
        for &(topic, _) in port::ALL {
            let raw = k.robot("r7", topic);
            assert_eq!(k.robot_of(&raw), Some("r7"));
            assert_eq!(raw, format!("atmas/lab/robot/r7/{}", topic.suffix()));
        }
        for &(topic, _) in station_port::ALL {
            assert!(Topic::COMMANDS.contains(&topic), "{topic:?}");
        }
        assert_eq!(
            k.from_station("r7", "s1", station_port::TELEOP).as_str(),
            k.station("r7", Topic::Teleop, "s1")
        );
        assert_eq!(
            k.to_robot("r7", station_port::HEARTBEAT).as_str(),
            k.every_station("r7", Topic::Heartbeat)
        );
        assert_eq!(
            k.port("r7", port::STATE).as_str(),
            k.robot("r7", Topic::State)
        );
        assert_eq!(
            k.every_port(port::PLAN).as_str(),
            k.every_robot(Topic::Plan)
        );
        assert_eq!(k.scene_service("r7").as_str(), k.robot("r7", Topic::Scene));
        assert_eq!(
            k.reset_service("r7", "s1").as_str(),
            k.station("r7", Topic::Reset, "s1")
        );
        assert_eq!(
            k.every_reset_service("r7").as_str(),
            k.every_station("r7", Topic::Reset)
        );
        assert_eq!(k.library_port("pick").as_str(), k.library("pick"));
        assert_eq!(k.library_service("pick").as_str(), k.library("pick"));
        assert_eq!(k.demos_port("pick", "a").as_str(), k.demos("pick", "a"));
        assert_eq!(k.demos_service("pick", "a").as_str(), k.demos("pick", "a"));
        assert_eq!(k.versions_service("pick").as_str(), k.versions("pick"));
        assert_eq!(k.export_service("pick").as_str(), k.export("pick"));
        assert_eq!(k.registry_service().as_str(), k.registry());
        assert_eq!(
            k.health_port(NodeKind::Edge, "r7").as_str(),
            k.health(NodeKind::Edge, "r7")
        );
        assert_eq!(k.every_health_port().as_str(), k.every_health());
        assert_eq!(k.trials_port("s1").as_str(), k.trials("s1"));
        assert_eq!(k.every_trial_port().as_str(), k.every_trial());
        assert_eq!(Key::<Plan>::raw("a/b").to_string(), "a/b");
    }

    #[test]
    fn site_must_be_a_plain_chunk() {
        assert!(Keys::new("a/b").is_err());
        assert!(Keys::new("*").is_err());
        assert!(Keys::new("").is_err());
    }
}
