//! The edge's configuration (the `[edge]` table of a node config file).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::Error;
use crate::driver::Driver;
use crate::replay::{Replay, SHIPPED_REACH};

/// How the edge node runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EdgeConfig {
    /// Site the robot belongs to.
    pub site: String,
    /// Robot id, unique within the site.
    pub robot: String,
    /// Control-loop rate, Hz.
    pub rate_hz: f64,
    /// Seconds between health reports.
    pub health_period_s: f64,
    /// The robot driver.
    pub driver: DriverConfig,
}

impl Default for EdgeConfig {
    fn default() -> Self {
        Self {
            site: "lab".into(),
            robot: "panda-1".into(),
            rate_hz: 500.0,
            health_period_s: 1.0,
            driver: DriverConfig::default(),
        }
    }
}

/// Which robot driver to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum DriverConfig {
    /// Replay a recorded end-effector trajectory.
    Replay {
        /// A `t,x,y,z` CSV file; the shipped reach when absent.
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

impl Default for DriverConfig {
    fn default() -> Self {
        DriverConfig::Replay {
            file: None,
            looped: true,
        }
    }
}

impl DriverConfig {
    /// Builds the driver.
    pub fn build(&self) -> Result<Box<dyn Driver>, Error> {
        match self {
            DriverConfig::Replay { file: None, looped } => Ok(Box::new(
                Replay::from_csv(SHIPPED_REACH, *looped).map_err(|source| Error::Trajectory {
                    path: "<shipped reach>".into(),
                    source,
                })?,
            )),
            DriverConfig::Replay {
                file: Some(path),
                looped,
            } => {
                let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
                    path: path.clone(),
                    source,
                })?;
                let replay =
                    Replay::from_csv(&text, *looped).map_err(|source| Error::Trajectory {
                        path: path.clone(),
                        source,
                    })?;
                Ok(Box::new(replay))
            }
        }
    }
}

impl EdgeConfig {
    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<(), Error> {
        atmas_proto::validate::id("site", &self.site)?;
        atmas_proto::validate::id("robot", &self.robot)?;
        if !(self.rate_hz.is_finite() && (1.0..=10_000.0).contains(&self.rate_hz)) {
            return Err(Error::Config {
                field: "rate_hz",
                reason: format!("{} is outside 1..=10000 Hz", self.rate_hz),
            });
        }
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
