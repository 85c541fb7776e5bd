//! The key-expression scheme: the one place that spells out where each message lives.
//!
//! | key | message |
//! |---|---|
//! | `atmas/<site>/robot/<robot>/state` | [`RobotState`](crate::msg::RobotState) |
//! | `atmas/<site>/robot/<robot>/teleop` | [`TeleopCommand`](crate::msg::TeleopCommand) |
//! | `atmas/<site>/robot/<robot>/autonomy` | [`AutonomyRequest`](crate::msg::AutonomyRequest) |
//! | `atmas/<site>/robot/<robot>/intent` | [`IntentUpdate`](crate::msg::IntentUpdate) |
//! | `atmas/<site>/robot/<robot>/plan` | [`Plan`](crate::msg::Plan) |
//! | `atmas/<site>/robot/<robot>/heartbeat` | [`Heartbeat`](crate::msg::Heartbeat) |
//! | `atmas/<site>/robot/<robot>/path` | [`EdgePath`](crate::msg::EdgePath) |
//! | `atmas/<site>/robot/<robot>/scene` | [`Scene`](crate::msg::Scene) (also a queryable) |
//! | `atmas/<site>/robot/<robot>/camera/left`, `.../camera/right` | [`CameraFrame`](crate::msg::CameraFrame) |
//! | `atmas/<site>/robot/<robot>/reset` | [`ResetRequest`](crate::msg::ResetRequest) in, [`ResetDone`](crate::msg::ResetDone) out (queryable) |
//! | `atmas/<site>/robot/<robot>/alive` | liveliness token of the robot's edge |
//! | `atmas/<site>/library/<task>` | [`MotionLibrary`](crate::msg::MotionLibrary) (also a queryable) |
//! | `atmas/<site>/library/<task>/demos` | [`Demonstration`](crate::msg::Demonstration) in, [`DemoReceipt`](crate::msg::DemoReceipt) out (queryable) |
//! | `atmas/<site>/library/<task>/versions` | [`VersionsRequest`](crate::msg::VersionsRequest) in, [`LibraryVersions`](crate::msg::LibraryVersions) out (queryable) |
//! | `atmas/<site>/library/<task>/export` | [`ExportRequest`](crate::msg::ExportRequest) in, [`DemoSet`](crate::msg::DemoSet) out (queryable) |
//! | `atmas/<site>/registry` | [`RegistrySnapshot`](crate::msg::RegistrySnapshot) (queryable) |
//! | `atmas/<site>/health/<node>/<id>` | [`NodeHealth`](crate::msg::NodeHealth) |
//! | `atmas/<site>/trial/<operator>` | [`TrialResult`](crate::msg::TrialResult) |

use crate::Error;
use crate::msg::NodeKind;
use crate::validate::id;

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
    /// The edge's liveliness token.
    Alive,
}

impl Topic {
    /// The per-robot topics an edge acts on: what a replay must not put back on a live site.
    /// Reset is a queryable, but a recording may still hold puts on its key.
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
            Topic::Alive => "alive",
        }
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

    /// The robot id in a per-robot key of this site, if `key` is one.
    pub fn robot_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        let rest = key
            .strip_prefix(ROOT)?
            .strip_prefix('/')?
            .strip_prefix(self.site.as_str())?
            .strip_prefix("/robot/")?;
        let robot = rest.split('/').next()?;
        (!robot.is_empty()).then_some(robot)
    }

    /// `atmas/<site>/library/<task>`.
    pub fn library(&self, task: &str) -> String {
        format!("{ROOT}/{}/library/{task}", self.site)
    }

    /// `atmas/<site>/library/<task>/demos`.
    pub fn demos(&self, task: &str) -> String {
        format!("{}/demos", self.library(task))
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
        assert_eq!(k.demos("pick"), "atmas/lab/library/pick/demos");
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
    fn site_must_be_a_plain_chunk() {
        assert!(Keys::new("a/b").is_err());
        assert!(Keys::new("*").is_err());
        assert!(Keys::new("").is_err());
    }
}
