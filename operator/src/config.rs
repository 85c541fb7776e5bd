//! The operator's configuration (the `[operator]` table of a node config file).

use std::path::PathBuf;

use atmas_proto::msg::Method;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::script::{HandScript, SHIPPED_HAND};
use crate::study::StudyConfig;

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
}

impl Default for ConsoleConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            listen: "127.0.0.1:8080".into(),
            stale_view_ms: 250,
            jpeg_quality: 80,
        }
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
            InputConfig::None | InputConfig::Participant(_) | InputConfig::Console => Ok(None),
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
        atmas_proto::validate::id("site", &self.site)?;
        atmas_proto::validate::id("id", &self.id)?;
        atmas_proto::validate::id("robot", &self.robot)?;
        if !(self.health_period_s.is_finite() && self.health_period_s >= 0.01) {
            return Err(Error::Config {
                field: "health_period_s",
                reason: format!(
                    "{} is not a period of at least 0.01 s",
                    self.health_period_s
                ),
            });
        }
        if let InputConfig::Participant(study) = &self.input {
            study.validate()?;
        }
        if self.console.listen.parse::<std::net::SocketAddr>().is_err() {
            return Err(Error::Config {
                field: "console.listen",
                reason: format!("{:?} is not an address and port", self.console.listen),
            });
        }
        if !(1..=100).contains(&self.console.jpeg_quality) {
            return Err(Error::Config {
                field: "console.jpeg_quality",
                reason: format!("{} is outside 1–100", self.console.jpeg_quality),
            });
        }
        Ok(())
    }
}
