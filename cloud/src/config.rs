//! The cloud's configuration (the `[cloud]` table of a node config file).

use std::path::PathBuf;

use atmas_proto::msg::{Basis, Goal};
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::dmp::DmpSettings;
use crate::intent::PredictorSettings;
use crate::library::LearnSettings;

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
    /// Task whose motion library this node keeps.
    pub task: String,
    /// The store file; `$XDG_DATA_HOME/atmas/<site>-<task>.redb` (or under
    /// `~/.local/share`) when absent.
    pub store: Option<PathBuf>,
    /// The task's goals: demonstrations for other goals are refused, and an empty store is
    /// seeded with generated reaches to these.
    pub goals: Vec<Goal>,
    /// Generated demonstrations per goal when seeding an empty store.
    pub seed_demos_per_goal: usize,
    /// Seed of the generated demonstrations.
    pub seed: u64,
    /// Wait this long after a new demonstration for more before learning, milliseconds.
    pub learn_delay_ms: u64,
    /// DMP learning.
    pub dmp: DmpConfig,
    /// Goal prediction.
    pub predictor: PredictorSettings,
    /// Robot states used for inference per second and robot; states in between are skipped.
    pub inference_rate_hz: f64,
    /// Mean speed the plan assumes from the end effector to the goal, m/s.
    pub plan_speed_mps: f64,
    /// States stamped further ahead of this node's clock than this are refused and counted,
    /// milliseconds; 0 accepts any.
    pub max_stamp_ahead_ms: u64,
    /// States stamped further behind this node's clock than this are refused and counted,
    /// milliseconds; 0 accepts any (to replay an old recording into a cloud).
    pub max_stamp_behind_ms: u64,
    /// Demonstrations waiting for the store writer; beyond this they are refused as busy.
    pub demo_queue: usize,
    /// Demonstrations accepted per operator and minute (in bursts of up to as many).
    pub demos_per_minute: u32,
    /// Demonstrations one operator may have waiting for the store writer at once.
    pub demos_pending_per_operator: u32,
}

impl Default for CloudConfig {
    fn default() -> Self {
        Self {
            site: "lab".into(),
            id: "cloud-1".into(),
            health_period_s: 1.0,
            task: "pick".into(),
            store: None,
            goals: atmas_proto::layout::shelf_goals(),
            seed_demos_per_goal: 10,
            seed: 1,
            learn_delay_ms: 200,
            dmp: DmpConfig::default(),
            predictor: PredictorSettings::default(),
            inference_rate_hz: 100.0,
            plan_speed_mps: 0.25,
            // NTP keeps synchronised machines within milliseconds; seconds leave room for a
            // machine still settling after boot. Behind is looser: a state queued through a
            // congested link or a router restart is late, not forged.
            max_stamp_ahead_ms: 5_000,
            max_stamp_behind_ms: 60_000,
            demo_queue: 64,
            demos_per_minute: 120,
            demos_pending_per_operator: 16,
        }
    }
}

/// DMP settings as the config spells them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DmpConfig {
    /// Spring constant K.
    pub k: f64,
    /// Canonical decay α.
    pub alpha: f64,
    /// Number of basis functions.
    pub bases: usize,
    /// Basis shape.
    pub basis: Basis,
    /// Samples of each goal's rollout.
    pub rollout_steps: usize,
}

impl Default for DmpConfig {
    fn default() -> Self {
        let d = DmpSettings::default();
        Self {
            k: d.k,
            alpha: d.alpha,
            bases: d.bases,
            basis: d.basis,
            rollout_steps: LearnSettings::default().rollout_steps,
        }
    }
}

impl DmpConfig {
    /// The learning settings.
    pub fn learn_settings(&self) -> LearnSettings {
        LearnSettings {
            dmp: DmpSettings {
                k: self.k,
                alpha: self.alpha,
                bases: self.bases,
                basis: self.basis,
                ..DmpSettings::default()
            },
            rollout_steps: self.rollout_steps,
        }
    }
}

/// Most demonstrations that may wait for the store writer.
const MAX_DEMO_QUEUE: usize = 4096;

fn config_error(field: &'static str, reason: String) -> Error {
    Error::Config { field, reason }
}

impl CloudConfig {
    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<(), Error> {
        atmas_proto::health::validate_node(&self.site, "id", &self.id, self.health_period_s)?;
        atmas_proto::validate::id("task", &self.task)?;
        let period = |field, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(config_error(field, format!("{v} is not positive")))
            }
        };
        period("inference_rate_hz", self.inference_rate_hz)?;
        period("plan_speed_mps", self.plan_speed_mps)?;
        let at_least_one = |field, v: u64| {
            if v >= 1 {
                Ok(())
            } else {
                Err(config_error(field, "must be at least 1".into()))
            }
        };
        at_least_one("demo_queue", self.demo_queue as u64)?;
        if self.demo_queue > MAX_DEMO_QUEUE {
            return Err(config_error(
                "demo_queue",
                format!(
                    "{} is more than {MAX_DEMO_QUEUE}: each waiting demonstration may hold megabytes",
                    self.demo_queue
                ),
            ));
        }
        at_least_one("demos_per_minute", self.demos_per_minute.into())?;
        at_least_one(
            "demos_pending_per_operator",
            self.demos_pending_per_operator.into(),
        )?;
        if self.goals.is_empty() {
            return Err(config_error("goals", "no goals".into()));
        }
        let mut ids: Vec<_> = self.goals.iter().map(|g| g.id).collect();
        ids.sort_unstable();
        ids.dedup();
        if ids.len() != self.goals.len() {
            return Err(config_error("goals", "goal ids repeat".into()));
        }
        if self.dmp.rollout_steps < 2 || self.dmp.bases == 0 {
            return Err(config_error(
                "dmp",
                "needs at least 1 basis and 2 rollout steps".into(),
            ));
        }
        // Every goal's rollout rides in the library message, whose size is bounded.
        let rollouts = self.dmp.rollout_steps.saturating_mul(self.goals.len());
        if rollouts > atmas_proto::msg::MAX_LIBRARY_ROLLOUT {
            return Err(config_error(
                "dmp",
                format!(
                    "rollout_steps × goals is {rollouts}, more than a library carries ({})",
                    atmas_proto::msg::MAX_LIBRARY_ROLLOUT
                ),
            ));
        }
        self.predictor.validate()
    }

    /// The store file this config names.
    pub fn store_path(&self) -> PathBuf {
        if let Some(path) = &self.store {
            return path.clone();
        }
        let data = std::env::var_os("XDG_DATA_HOME")
            .map(PathBuf::from)
            .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share")))
            .unwrap_or_else(|| PathBuf::from("."));
        data.join("atmas")
            .join(format!("{}-{}.redb", self.site, self.task))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn input_bounds_are_checked() {
        assert!(CloudConfig::default().validate().is_ok());
        let refused = |c: CloudConfig| match c.validate() {
            Err(Error::Config { field, .. }) => field,
            other => panic!("accepted: {other:?}"),
        };
        let d = CloudConfig::default;
        assert_eq!(
            refused(CloudConfig {
                demo_queue: 0,
                ..d()
            }),
            "demo_queue"
        );
        assert_eq!(
            refused(CloudConfig {
                demo_queue: 1 << 20,
                ..d()
            }),
            "demo_queue"
        );
        assert_eq!(
            refused(CloudConfig {
                demos_per_minute: 0,
                ..d()
            }),
            "demos_per_minute"
        );
        assert_eq!(
            refused(CloudConfig {
                demos_pending_per_operator: 0,
                ..d()
            }),
            "demos_pending_per_operator"
        );
        let mut long_rollouts = d();
        long_rollouts.dmp.rollout_steps = atmas_proto::msg::MAX_LIBRARY_ROLLOUT;
        assert_eq!(refused(long_rollouts), "dmp");
        // Stamp limits of 0 are off, not refused.
        let off = CloudConfig {
            max_stamp_ahead_ms: 0,
            max_stamp_behind_ms: 0,
            ..d()
        };
        assert!(off.validate().is_ok());
    }
}
