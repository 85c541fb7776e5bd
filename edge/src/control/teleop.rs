//! The operator's hand becomes an end-effector target: relative motion while the clutch is
//! held, bounded to the workspace, and rate-limited so the target never outruns the arm.

use nalgebra::{Isometry3, Translation3, Vector3};
use serde::{Deserialize, Serialize};

use atmas_proto::msg::Pose;

use crate::kinematics::pose::isometry;

/// How hand motion maps to the arm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TeleopConfig {
    /// Metres of end-effector motion per metre of hand motion.
    pub scale: f64,
    /// Lowest corner of the box the target stays in, base frame, m.
    pub workspace_min: [f64; 3],
    /// Highest corner of that box, m.
    pub workspace_max: [f64; 3],
    /// A hand target farther than this outside the box is refused, not clamped, m: a jump
    /// that large is a glitch in the input, not an intent.
    pub workspace_slack: f64,
    /// The arm's shoulder, base frame, m: the centre of the reach sphere.
    pub reach_center: [f64; 3],
    /// Farthest the target may be from the shoulder, m. Short of the arm's full reach, so it
    /// never stretches into the singularity of the straight arm, where damped steps back out
    /// are too small to follow a hand.
    pub reach_radius: f64,
    /// Fastest the target may move, m/s.
    pub max_speed: f64,
    /// Fastest the target may turn, rad/s.
    pub max_turn_rate: f64,
    /// Follow the hand's rotation too (otherwise the tool keeps its orientation).
    pub follow_rotation: bool,
    /// A command whose operator saw a view older than this is steering by an old picture, ms.
    pub stale_view_ms: u32,
    /// Fraction of the speed limits the target keeps while the view is stale.
    pub stale_view_speed: f64,
}

impl Default for TeleopConfig {
    fn default() -> Self {
        Self {
            scale: 1.0,
            workspace_min: [0.15, -0.75, 0.05],
            workspace_max: [0.85, 0.60, 0.90],
            workspace_slack: 0.25,
            reach_center: [0.0, 0.0, 0.333],
            reach_radius: 0.80,
            max_speed: 0.5,
            max_turn_rate: 1.5,
            follow_rotation: false,
            stale_view_ms: 250,
            stale_view_speed: 0.25,
        }
    }
}

/// Why a hand pose was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejected {
    /// It maps to a target far outside the workspace.
    OutsideWorkspace,
}

/// The clutch anchor: where the hand and the tool were when the clutch engaged.
#[derive(Debug, Clone, Copy)]
struct Anchor {
    hand: Isometry3<f64>,
    tool: Isometry3<f64>,
}

/// The teleop mapping for one arm.
#[derive(Debug, Clone)]
pub struct Teleop {
    config: TeleopConfig,
    anchor: Option<Anchor>,
    /// Where the hand asks the tool to be.
    wanted: Option<Isometry3<f64>>,
    /// The rate-limited target the arm tracks.
    target: Option<Isometry3<f64>>,
    /// The last command's operator was looking at a stale view.
    stale_view: bool,
}

impl Teleop {
    /// A mapping with `config`.
    pub fn new(config: TeleopConfig) -> Self {
        Self {
            config,
            anchor: None,
            wanted: None,
            target: None,
            stale_view: false,
        }
    }

    /// Notes how old the operator's view was (0: not measured), which slows the target while
    /// it is past the limit.
    pub fn view_age(&mut self, age_ms: u32) {
        self.stale_view = age_ms > self.config.stale_view_ms;
    }

    /// Whether the target is slowed for a stale view.
    pub fn slowed(&self) -> bool {
        self.stale_view
    }

    /// Takes a hand pose. With the clutch released the target stays where it is and the next
    /// engagement re-anchors at `tool`, the tool pose now, so the arm never jumps to where the
    /// hand went meanwhile.
    pub fn hand(
        &mut self,
        hand: &Pose,
        clutch: bool,
        tool: &Isometry3<f64>,
    ) -> Result<(), Rejected> {
        if !clutch {
            self.anchor = None;
            self.wanted = None;
            self.target = None;
            return Ok(());
        }
        let hand = isometry(hand);
        let anchor = *self.anchor.get_or_insert(Anchor { hand, tool: *tool });
        let moved = (hand.translation.vector - anchor.hand.translation.vector) * self.config.scale;
        let rotation = if self.config.follow_rotation {
            hand.rotation * anchor.hand.rotation.inverse() * anchor.tool.rotation
        } else {
            anchor.tool.rotation
        };
        let position = anchor.tool.translation.vector + moved;
        let (lo, hi) = (
            Vector3::from(self.config.workspace_min),
            Vector3::from(self.config.workspace_max),
        );
        let bounded = position.zip_zip_map(&lo, &hi, |p, l, h| p.clamp(l, h));
        if (bounded - position).norm() > self.config.workspace_slack {
            return Err(Rejected::OutsideWorkspace);
        }
        let center = Vector3::from(self.config.reach_center);
        let out = bounded - center;
        let bounded = if out.norm() > self.config.reach_radius {
            center + out * (self.config.reach_radius / out.norm())
        } else {
            bounded
        };
        self.wanted = Some(Isometry3::from_parts(Translation3::from(bounded), rotation));
        self.target.get_or_insert(*tool);
        Ok(())
    }

    /// Where the hand has the tool go: the target moves there within the speed limits.
    pub fn wanted(&self) -> Option<Isometry3<f64>> {
        self.wanted
    }

    /// Whether the operator holds the clutch.
    pub fn engaged(&self) -> bool {
        self.anchor.is_some()
    }

    /// Moves the target towards the hand by at most the speed limits over `dt`, and returns it.
    pub fn advance(&mut self, dt: f64) -> Option<Isometry3<f64>> {
        let (target, wanted) = (self.target.as_mut()?, self.wanted?);
        let step = wanted.translation.vector - target.translation.vector;
        let factor = if self.stale_view {
            self.config.stale_view_speed
        } else {
            1.0
        };
        let reach = self.config.max_speed * factor * dt;
        let step = if step.norm() > reach {
            step * (reach / step.norm())
        } else {
            step
        };
        target.translation.vector += step;
        let angle = target.rotation.angle_to(&wanted.rotation);
        let turn = self.config.max_turn_rate * factor * dt;
        target.rotation = if angle > turn {
            target.rotation.slerp(&wanted.rotation, turn / angle)
        } else {
            wanted.rotation
        };
        Some(*target)
    }

    /// Forgets the clutch anchor and the target, as after a takeover by autonomy.
    pub fn release(&mut self) {
        self.anchor = None;
        self.wanted = None;
        self.target = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tool() -> Isometry3<f64> {
        Isometry3::translation(0.3, 0.0, 0.45)
    }

    #[test]
    fn the_target_follows_relative_hand_motion_at_bounded_speed() {
        let mut t = Teleop::new(TeleopConfig::default());
        t.hand(&Pose::at([5.0, 5.0, 1.0]), true, &tool())
            .expect("inside");
        assert_eq!(
            t.advance(0.002),
            Some(tool()),
            "engaging does not move the arm"
        );
        t.hand(&Pose::at([5.1, 5.0, 1.0]), true, &tool())
            .expect("inside");
        let first = t.advance(0.002).expect("engaged");
        assert!(
            (first.translation.x - (0.3 + 0.5 * 0.002)).abs() < 1e-12,
            "speed-limited"
        );
        let mut last = first;
        for _ in 0..200 {
            last = t.advance(0.002).expect("engaged");
        }
        assert!((last.translation.x - 0.4).abs() < 1e-12, "arrives");
    }

    #[test]
    fn a_stale_view_slows_the_target() {
        let mut t = Teleop::new(TeleopConfig::default());
        t.hand(&Pose::at([0.0; 3]), true, &tool()).expect("inside");
        t.hand(&Pose::at([0.1, 0.0, 0.0]), true, &tool())
            .expect("inside");
        t.view_age(251);
        let slow = t.advance(0.002).expect("engaged");
        assert!((slow.translation.x - (0.3 + 0.25 * 0.5 * 0.002)).abs() < 1e-12);
        t.view_age(250);
        let fast = t.advance(0.002).expect("engaged");
        assert!((fast.translation.x - slow.translation.x - 0.5 * 0.002).abs() < 1e-12);
    }

    #[test]
    fn releasing_the_clutch_re_anchors_without_a_jump() {
        let mut t = Teleop::new(TeleopConfig::default());
        t.hand(&Pose::at([0.0, 0.0, 1.0]), true, &tool())
            .expect("inside");
        t.hand(&Pose::at([0.0, 0.0, 1.0]), false, &tool())
            .expect("released");
        assert_eq!(t.advance(0.002), None);
        // The hand moved 30 cm while released; engaging again starts from the tool.
        t.hand(&Pose::at([0.3, 0.0, 1.0]), true, &tool())
            .expect("inside");
        assert_eq!(t.advance(0.002), Some(tool()));
    }

    #[test]
    fn targets_are_bounded_to_the_workspace_and_glitches_refused() {
        let mut t = Teleop::new(TeleopConfig::default());
        t.hand(&Pose::at([0.0; 3]), true, &tool()).expect("inside");
        // 10 cm past the top: clamped to the boundary.
        t.hand(&Pose::at([0.0, 0.0, 0.55]), true, &tool())
            .expect("near the edge");
        let mut last = tool();
        for _ in 0..1000 {
            last = t.advance(0.002).expect("engaged");
        }
        assert!((last.translation.z - 0.90).abs() < 1e-12);
        assert_eq!(
            t.hand(&Pose::at([0.0, 0.0, 3.0]), true, &tool()),
            Err(Rejected::OutsideWorkspace)
        );
    }
}
