//! The Variable Autonomy executor: the pick the robot runs on its own once the operator hands
//! it control (paper Section IV, method 3).
//!
//! A pick is a fixed sequence of straight tool motions, each timed by a minimum-jerk profile:
//! approach a pre-grasp pose in front of the item, move in, close the gripper, lift and back
//! out of the shelf, carry the item over the bin, open. Before it starts, the whole pick is
//! run once through the same servo the arm uses, against the known world, and refused if any
//! link would touch anything or the arm could not follow.

use atmas_proto::minjerk::MinJerk;
use atmas_proto::msg::{GoalId, PickPhase};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::control::refusal::GrantRefusal;
use crate::control::servo::Servo;
use crate::kinematics::geometry::Solid;
use crate::kinematics::ik::Goal;
use crate::sim::world::{ItemState, Obstacle, World};

/// How picks are made and when they may start.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PickConfig {
    /// Lowest confidence of the predicted goal that may start a pick.
    pub min_confidence: f64,
    /// Oldest prediction or plan that may start a pick, s.
    pub max_prediction_age_s: f64,
    /// Tool speed along the path, m/s.
    pub speed: f64,
    /// How far in front of the item the pre-grasp pose is, m.
    pub pregrasp_distance: f64,
    /// How far past the item's front face the tool point goes to grasp, m. The tilted palm
    /// leans forward above the tool point, so deeper would push it into a tall item.
    pub grasp_depth: f64,
    /// Lift before backing out, m.
    pub lift: f64,
    /// Where the tool backs out to along x, clear of the shelf, m.
    pub retreat_x: f64,
    /// Height of the tool above the bin's rim at release, m.
    pub drop_height: f64,
    /// Time to close or open the gripper, s.
    pub gripper_s: f64,
    /// How far the tool points down from horizontal, rad: a Panda reaches into a shelf near
    /// its base far more freely with the wrist tilted than level.
    pub tool_pitch: f64,
}

impl Default for PickConfig {
    fn default() -> Self {
        Self {
            min_confidence: 0.6,
            max_prediction_age_s: 0.5,
            speed: 0.3,
            pregrasp_distance: 0.10,
            grasp_depth: 0.0,
            lift: 0.03,
            retreat_x: 0.40,
            drop_height: 0.15,
            gripper_s: 0.5,
            tool_pitch: 0.7,
        }
    }
}

/// The tool pointing along +x, tilted down by `pitch`, with the fingers opening along y: the
/// way into a shelf.
pub fn grasp_orientation(pitch: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(0.0, std::f64::consts::FRAC_PI_2 + pitch, 0.0)
}

/// One straight, minimum-jerk-timed tool motion.
#[derive(Debug, Clone, Copy)]
struct Leg {
    phase: PickPhase,
    from: Isometry3<f64>,
    to: Isometry3<f64>,
    duration: f64,
    close: bool,
}

/// Where the pick wants the tool this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Tool target.
    pub target: Isometry3<f64>,
    /// Whether the gripper is to be closed.
    pub close: bool,
    /// The stage of the pick.
    pub phase: PickPhase,
}

/// A pick in progress.
#[derive(Debug, Clone)]
pub struct Pick {
    goal: GoalId,
    legs: Vec<Leg>,
    leg: usize,
    t: f64,
}

/// Seconds of a motion of `distance` m and `angle` rad at `speed`, never under 0.3 s.
fn duration(distance: f64, angle: f64, speed: f64) -> f64 {
    (1.875 * distance / speed).max(angle / 1.0).max(0.3)
}

impl Pick {
    /// The pick of `goal` from the tool pose `from`, or why there is none.
    pub fn plan(
        world: &World,
        goal: GoalId,
        from: &Isometry3<f64>,
        config: &PickConfig,
    ) -> Result<Self, GrantRefusal> {
        let item = world.item(goal).ok_or(GrantRefusal::NotAnItem { goal })?;
        if item.state() != ItemState::OnShelf {
            return Err(GrantRefusal::NotOnShelf {
                item: item.goal().name.clone(),
            });
        }
        let c = item.center();
        let front = c.x - 0.5 * item.goal().size[0];
        let rotation = grasp_orientation(config.tool_pitch);
        let at =
            |x: f64, y: f64, z: f64| Isometry3::from_parts(Translation3::new(x, y, z), rotation);
        let pregrasp = at(front - config.pregrasp_distance, c.y, c.z);
        let grasp = at(front + config.grasp_depth, c.y, c.z);
        let lifted = at(grasp.translation.x, c.y, c.z + config.lift);
        let out = at(config.retreat_x, c.y, c.z + config.lift);
        let bin = world.bin();
        // The item hangs in front of the tool point; centre it over the bin.
        let ahead = c.x - grasp.translation.x;
        let over_bin = at(
            bin.center().x - ahead,
            bin.center().y,
            bin.max.z + config.drop_height,
        );
        let leg = |phase, from: Isometry3<f64>, to: Isometry3<f64>, close| {
            let d = (to.translation.vector - from.translation.vector).norm();
            Leg {
                phase,
                from,
                to,
                duration: duration(d, from.rotation.angle_to(&to.rotation), config.speed),
                close,
            }
        };
        let dwell = |phase, pose, close| Leg {
            phase,
            from: pose,
            to: pose,
            duration: config.gripper_s,
            close,
        };
        let legs = vec![
            leg(PickPhase::Approach, *from, pregrasp, false),
            leg(PickPhase::Approach, pregrasp, grasp, false),
            dwell(PickPhase::Grasp, grasp, true),
            leg(PickPhase::Retreat, grasp, lifted, true),
            leg(PickPhase::Retreat, lifted, out, true),
            leg(PickPhase::ToBin, out, over_bin, true),
            dwell(PickPhase::Release, over_bin, false),
        ];
        Ok(Self {
            goal,
            legs,
            leg: 0,
            t: 0.0,
        })
    }

    /// The item picked.
    pub fn goal(&self) -> GoalId {
        self.goal
    }

    /// The stage now.
    pub fn phase(&self) -> PickPhase {
        self.legs[self.leg.min(self.legs.len() - 1)].phase
    }

    /// Total time of the pick, s.
    pub fn duration(&self) -> f64 {
        self.legs.iter().map(|l| l.duration).sum()
    }

    /// Advances by `dt` and says where the tool should be; `None` once the pick is done.
    ///
    /// A step crosses at most one leg's end and the next leg starts from its beginning, so
    /// however long `dt` is no stage is skipped: the grasp and the release always get their
    /// full time.
    pub fn advance(&mut self, dt: f64) -> Option<Waypoint> {
        self.t += dt;
        if let Some(leg) = self.legs.get(self.leg)
            && self.t > leg.duration
        {
            self.leg += 1;
            self.t = 0.0;
        }
        let leg = self.legs.get(self.leg)?;
        let tau = (self.t / leg.duration).clamp(0.0, 1.0);
        let s = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau));
        let position = leg
            .from
            .translation
            .vector
            .lerp(&leg.to.translation.vector, s);
        let rotation = leg.from.rotation.slerp(&leg.to.rotation, s);
        Some(Waypoint {
            target: Isometry3::from_parts(Translation3::from(position), rotation),
            close: leg.close,
            phase: leg.phase,
        })
    }

    /// Whether the gripper is to be closed in the stage now.
    pub fn closed(&self) -> bool {
        self.legs.get(self.leg).is_some_and(|l| l.close)
    }

    /// The tool's path from the leg under way to the end, each leg a minimum-jerk segment
    /// timed from `now_ns` (Unix ns) as the pick stands: the leg under way began `t` ago.
    pub fn remaining(&self, now_ns: u64) -> Vec<MinJerk> {
        let mut start_ns = now_ns.saturating_sub((self.t * 1e9) as u64);
        self.legs
            .iter()
            .skip(self.leg)
            .map(|leg| {
                let segment = MinJerk {
                    start: leg.from.translation.vector.into(),
                    end: leg.to.translation.vector.into(),
                    duration_s: leg.duration,
                    start_ns,
                };
                start_ns = start_ns.saturating_add((leg.duration * 1e9) as u64);
                segment
            })
            .collect()
    }

    /// Runs the whole pick through `servo` from joints `q` at ticks of `dt`, against `world`:
    /// the first contact or tracking failure is the reason to refuse it.
    pub fn validate(
        &self,
        servo: &mut Servo,
        q: &[f64],
        world: &World,
        dt: f64,
    ) -> Result<(), GrantRefusal> {
        let mut dry = self.clone();
        let mut q = q.to_vec();
        let mut next = q.clone();
        let mut bodies: Vec<(usize, Solid)> = Vec::new();
        let obstacles: Vec<_> = world.obstacles().collect();
        let name = |o: &Obstacle| match *o {
            Obstacle::Shelf(i) => format!("shelf part {i}"),
            Obstacle::Bin => "the bin".into(),
            Obstacle::Item(g) => world
                .item(g)
                .map_or_else(|| format!("item {g}"), |i| format!("the {}", i.goal().name)),
        };
        let mut tick = 0usize;
        while let Some(w) = dry.advance(dt) {
            let tracking = servo
                .step(&q, &w.target, Goal::Pose, dt, &mut next)
                .map_err(GrantRefusal::Unfollowable)?;

            if tracking.stuck || tracking.position_error > 0.01 {
                return Err(GrantRefusal::FallsBehind {
                    phase: w.phase,
                    off_m: tracking.position_error,
                });
            }
            std::mem::swap(&mut q, &mut next);
            // Every 4 ms the tool moves at most 1.2 mm: finer checks find nothing new.
            tick += 1;
            if !tick.is_multiple_of(2) {
                continue;
            }
            servo
                .chain()
                .bodies(&q, &mut bodies)
                .map_err(GrantRefusal::Uncheckable)?;
            // The item is an obstacle until the closed fingers hold it.
            let held = matches!(
                w.phase,
                PickPhase::Retreat | PickPhase::ToBin | PickPhase::Release
            );
            for (obstacle, aabb) in &obstacles {
                if held && *obstacle == Obstacle::Item(self.goal) {
                    continue;
                }
                if let Some((link, _)) = bodies.iter().find(|(_, s)| s.touches(aabb)) {
                    return Err(GrantRefusal::Collides {
                        link: servo.chain().links()[*link].name().to_owned(),
                        obstacle: name(obstacle),
                        phase: w.phase,
                    });
                }
            }
        }
        Ok(())
    }
}
