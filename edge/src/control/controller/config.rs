//! How the controller behaves: the `[edge.control]` settings, and their checks.

use serde::{Deserialize, Serialize};

use crate::control::admission::CommandLimits;
use crate::control::executor::PickConfig;
use crate::control::teleop::TeleopConfig;

/// How the controller behaves (part of the `[edge]` config table).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// No operator input for this long stops the arm, s.
    pub deadman_s: f64,
    /// No heartbeat from the supervising station for this long during a pick holds the arm, s.
    pub supervisor_timeout_s: f64,
    /// How recent a command must be.
    pub commands: CommandLimits,
    /// The hand-to-tool mapping.
    pub teleop: TeleopConfig,
    /// The autonomous pick.
    pub pick: PickConfig,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            deadman_s: 0.2,
            supervisor_timeout_s: 0.2,
            commands: CommandLimits::default(),
            teleop: TeleopConfig::default(),
            pick: PickConfig::default(),
        }
    }
}

impl ControlConfig {
    /// Checks every setting, naming the first bad one: none may carry a non-finite or
    /// senseless number into the mapping, the servo or the pick.
    pub fn validate(&self) -> Result<(), crate::Error> {
        let t = &self.teleop;
        let p = &self.pick;
        for (field, v) in [
            ("control.deadman_s", self.deadman_s),
            ("control.supervisor_timeout_s", self.supervisor_timeout_s),
            ("control.teleop.scale", t.scale),
            ("control.teleop.reach_radius", t.reach_radius),
            ("control.teleop.max_speed", t.max_speed),
            ("control.teleop.max_turn_rate", t.max_turn_rate),
            ("control.pick.max_prediction_age_s", p.max_prediction_age_s),
            ("control.pick.speed", p.speed),
            ("control.pick.gripper_s", p.gripper_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, format!("{v} is not a positive number")));
            }
        }
        for (field, v) in [
            ("control.teleop.workspace_slack", t.workspace_slack),
            ("control.pick.pregrasp_distance", p.pregrasp_distance),
            ("control.pick.lift", p.lift),
            ("control.pick.drop_height", p.drop_height),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, format!("{v} is not a length of 0 or more")));
            }
        }
        if !(t.stale_view_speed.is_finite()
            && t.stale_view_speed > 0.0
            && t.stale_view_speed <= 1.0)
        {
            return Err(bad(
                "control.teleop.stale_view_speed",
                format!("{} is not a fraction in (0, 1]", t.stale_view_speed),
            ));
        }
        for (field, v) in [
            ("control.pick.grasp_depth", p.grasp_depth),
            ("control.pick.retreat_x", p.retreat_x),
        ] {
            if !v.is_finite() {
                return Err(bad(field, format!("{v} is not finite")));
            }
        }
        if self.commands.max_age_ms == 0 {
            return Err(bad(
                "control.commands.max_age_ms",
                "0 ms would refuse every command".into(),
            ));
        }
        if !(0.0..=1.0).contains(&p.min_confidence) {
            return Err(bad(
                "control.pick.min_confidence",
                format!("{} is outside 0..=1", p.min_confidence),
            ));
        }
        if !(p.tool_pitch.is_finite() && p.tool_pitch.abs() <= std::f64::consts::FRAC_PI_2) {
            return Err(bad(
                "control.pick.tool_pitch",
                format!("{} rad is not within ±π/2", p.tool_pitch),
            ));
        }
        if !t.reach_center.iter().all(|v| v.is_finite()) {
            return Err(bad("control.teleop.reach_center", "must be finite".into()));
        }
        let ordered = (0..3).all(|i| {
            t.workspace_min[i].is_finite()
                && t.workspace_max[i].is_finite()
                && t.workspace_min[i] < t.workspace_max[i]
        });
        if !ordered {
            return Err(bad(
                "control.teleop.workspace_min",
                "each corner must be finite and below workspace_max".into(),
            ));
        }
        Ok(())
    }
}

fn bad(field: &'static str, reason: String) -> crate::Error {
    crate::Error::Config { field, reason }
}
