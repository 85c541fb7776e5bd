//! The cloud's configuration (the `[cloud]` table of a node config file).

use serde::{Deserialize, Serialize};

use crate::Error;

/// How the cloud node runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CloudConfig {
    /// Site served.
    pub site: String,
    /// This cloud node's id.
    pub id: String,
    /// Seconds between health reports.
    pub health_period_s: f64,
}

impl Default for CloudConfig {
    fn default() -> Self {
        Self {
            site: "lab".into(),
            id: "cloud-1".into(),
            health_period_s: 1.0,
        }
    }
}

impl CloudConfig {
    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<(), Error> {
        atmas_proto::validate::id("site", &self.site)?;
        atmas_proto::validate::id("id", &self.id)?;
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
