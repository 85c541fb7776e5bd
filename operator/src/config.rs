//! The operator's configuration (the `[operator]` table of a node config file).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::Error;
use crate::script::{HandScript, SHIPPED_HAND};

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
    /// The input device.
    pub input: InputConfig,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        Self {
            site: "lab".into(),
            id: "operator-1".into(),
            robot: "panda-1".into(),
            health_period_s: 1.0,
            input: InputConfig::default(),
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
}

fn yes() -> bool {
    true
}

impl Default for InputConfig {
    fn default() -> Self {
        InputConfig::Script {
            file: None,
            looped: true,
        }
    }
}

impl InputConfig {
    /// Loads the hand script, if the input is one.
    pub fn script(&self) -> Result<Option<(HandScript, bool)>, Error> {
        match self {
            InputConfig::None => Ok(None),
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
        Ok(())
    }
}
