//! The edge's decision logic, free of I/O: which commands are accepted, who moves the arm,
//! the watchdogs, and the state it reports each tick.
//!
//! Data flows one way through a tick: commands queued since the last tick are admitted, the
//! watchdogs run, the mode decides the tool target (the operator's hand, the autonomous pick,
//! or none), the servo turns it into joint targets within limits, and the driver moves.

use atmas_proto::msg::{
    Autonomy, AutonomyAction, AutonomyRequest, ControlMode, HoldReason, IntentUpdate, Plan,
    RobotState, TeleopCommand,
};
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::driver::Driver;
use crate::executor::{Pick, PickConfig};
use crate::ik::Goal;
use crate::servo::{Servo, ServoOptions};
use crate::teleop::{Rejected, Teleop, TeleopConfig, isometry};
use crate::world::World;

/// Why a command was refused; each has its own counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// The command names another robot.
    WrongRobot,
    /// Its sequence number is not above the last accepted one.
    StaleSeq,
    /// The hand maps to a target far outside the workspace.
    OutsideWorkspace,
}

impl Refused {
    /// Counter suffix.
    pub const fn as_str(self) -> &'static str {
        match self {
            Refused::WrongRobot => "wrong_robot",
            Refused::StaleSeq => "stale_seq",
            Refused::OutsideWorkspace => "outside_workspace",
        }
    }
}

/// Counts of accepted and refused commands on one topic.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GateCounts {
    /// Commands accepted.
    pub accepted: u64,
    /// Refused for naming another robot.
    pub wrong_robot: u64,
    /// Refused for an old sequence number.
    pub stale_seq: u64,
    /// Refused for a target outside the workspace.
    pub outside_workspace: u64,
}

/// Admits commands for one robot in strictly increasing sequence order.
#[derive(Debug, Clone, Default)]
struct Gate {
    last_seq: u64,
    counts: GateCounts,
}

impl Gate {
    fn admit(&mut self, own: &str, robot: &str, seq: u64) -> Result<(), Refused> {
        let verdict = if robot != own {
            Err(Refused::WrongRobot)
        } else if seq <= self.last_seq {
            Err(Refused::StaleSeq)
        } else {
            Ok(())
        };
        match verdict {
            // Counted as accepted only once every later check has passed too.
            Ok(()) => self.last_seq = seq,
            Err(why) => self.refuse(why),
        }
        verdict
    }

    fn refuse(&mut self, why: Refused) {
        match why {
            Refused::WrongRobot => self.counts.wrong_robot += 1,
            Refused::StaleSeq => self.counts.stale_seq += 1,
            Refused::OutsideWorkspace => self.counts.outside_workspace += 1,
        }
    }
}

/// How the controller behaves (part of the `[edge]` config table).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// No operator input for this long stops the arm, s.
    pub deadman_s: f64,
    /// No plan for this long during a pick holds the arm, s.
    pub plan_timeout_s: f64,
    /// The hand-to-tool mapping.
    pub teleop: TeleopConfig,
    /// The autonomous pick.
    pub pick: PickConfig,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            deadman_s: 0.2,
            plan_timeout_s: 0.1,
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
            ("control.plan_timeout_s", self.plan_timeout_s),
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

/// Counts of what the controller did, for health reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ControlCounts {
    /// Ticks the servo could not step towards the target.
    pub ik_failures: u64,
    /// Autonomy grants refused.
    pub grants_refused: u64,
    /// Picks started.
    pub picks_started: u64,
    /// Picks finished.
    pub picks_done: u64,
    /// Picks stopped by the operator.
    pub takeovers: u64,
    /// Watchdog holds.
    pub holds: u64,
}

/// A grant's pick, to be checked against the world off the control loop.
#[derive(Debug)]
pub struct PickCheck {
    pick: Pick,
    servo: Servo,
    joints: Vec<f64>,
    world: World,
    dt: f64,
    trial: u64,
}

impl PickCheck {
    /// Runs the whole pick through the servo against the world.
    pub fn run(mut self) -> CheckedPick {
        let result = self
            .pick
            .validate(&mut self.servo, &self.joints, &self.world, self.dt)
            .map(|()| self.pick);
        CheckedPick {
            result,
            joints: self.joints,
            trial: self.trial,
        }
    }
}

/// The outcome of a [`PickCheck`].
#[derive(Debug)]
pub struct CheckedPick {
    result: Result<Pick, String>,
    /// The joints the pick starts from.
    joints: Vec<f64>,
    /// The trial it was planned in.
    trial: u64,
}

fn max_difference(a: &[f64], b: &[f64]) -> f64 {
    if a.len() != b.len() {
        return f64::INFINITY;
    }
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// How long the servo may stall short of its target, tick after tick, before the arm holds. A
/// target in reach can give a tick or two without gain (a joint limit clips the step, or the
/// target moves off as fast as the arm can follow); an unreachable one gives none for good.
const STALL_HOLD_S: f64 = 0.1;

/// One robot's control state.
#[derive(Debug)]
pub struct Controller {
    robot: String,
    driver: Box<dyn Driver>,
    config: ControlConfig,
    servo: Option<Servo>,
    joints_out: Vec<f64>,
    seq: u64,
    /// Seconds since start, advanced by each tick.
    clock: f64,
    estopped: bool,
    autonomy: Autonomy,
    hold: Option<HoldReason>,
    teleop: Gate,
    requests: Gate,
    mapping: Teleop,
    grip: bool,
    clutch: bool,
    pick: Option<Pick>,
    /// A grant's pick is being checked off the loop.
    checking: bool,
    /// When the running pick started.
    pick_started: f64,
    /// When an IK hold was last logged.
    ik_warned: Option<f64>,
    /// Since when the servo has stalled short of its target, tick after tick.
    stalled: Option<f64>,
    /// The control period the pick is checked at, s.
    period: f64,
    /// When the operator was last heard from.
    last_input: Option<f64>,
    intent: Option<(f64, IntentUpdate)>,
    plan: Option<(f64, Plan)>,
    /// The tool pose measured at the last tick.
    tool: Isometry3<f64>,
    /// Resets so far: a pick checked in an earlier trial's world is void.
    trial: u64,
    counts: ControlCounts,
}

impl Controller {
    /// A controller for `robot` driving `driver`.
    pub fn new(robot: String, mut driver: Box<dyn Driver>, config: ControlConfig) -> Self {
        let servo = driver
            .arm()
            .map(|arm| Servo::new(arm.chain().clone(), ServoOptions::default()));
        let (joints_out, tool) = match driver.arm() {
            Some(arm) => (
                arm.joints().to_vec(),
                arm.chain().forward(arm.joints()).unwrap_or_default(),
            ),
            None => (Vec::new(), Isometry3::identity()),
        };
        Self {
            robot,
            driver,
            mapping: Teleop::new(config.teleop),
            config,
            servo,
            joints_out,
            seq: 0,
            clock: 0.0,
            estopped: false,
            autonomy: Autonomy::Off,
            hold: None,
            teleop: Gate::default(),
            requests: Gate::default(),
            grip: false,
            clutch: false,
            pick: None,
            checking: false,
            pick_started: 0.0,
            ik_warned: None,
            stalled: None,
            period: 0.002,
            last_input: None,
            intent: None,
            plan: None,
            tool,
            trial: 0,
            counts: ControlCounts::default(),
        }
    }

    /// Starts a new trial on `driver` (the world as at start, the arm at its ready pose): no
    /// pick, hold or clutch carries over. The sequence numbers, the clock and the counts do,
    /// so that states and health stay monotonic. Refused while emergency-stopped: only an
    /// explicit clear releases that.
    pub fn reset(&mut self, mut driver: Box<dyn Driver>) -> Result<(), String> {
        if self.estopped {
            return Err("the robot is emergency-stopped; clear the stop first".into());
        }
        self.servo = driver
            .arm()
            .map(|arm| Servo::new(arm.chain().clone(), ServoOptions::default()));
        (self.joints_out, self.tool) = match driver.arm() {
            Some(arm) => (
                arm.joints().to_vec(),
                arm.chain().forward(arm.joints()).unwrap_or_default(),
            ),
            None => (Vec::new(), Isometry3::identity()),
        };
        self.driver = driver;
        self.trial += 1;
        self.autonomy = Autonomy::Off;
        self.hold = None;
        self.stalled = None;
        self.mapping = Teleop::new(self.config.teleop);
        self.grip = false;
        self.clutch = false;
        self.pick = None;
        self.checking = false;
        self.last_input = None;
        self.intent = None;
        self.plan = None;
        tracing::info!(robot = %self.robot, trial = self.trial, "new trial");
        Ok(())
    }

    /// Sequence number of the last state published.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Takes a teleop command, or says why not.
    pub fn teleop(&mut self, cmd: &TeleopCommand) -> Result<(), Refused> {
        self.teleop.admit(&self.robot, &cmd.robot, cmd.seq)?;
        self.last_input = Some(self.clock);
        let verdict = self.follow(cmd);
        match verdict {
            Ok(()) => self.teleop.counts.accepted += 1,
            Err(why) => self.teleop.refuse(why),
        }
        verdict
    }

    /// Acts on an admitted teleop command.
    fn follow(&mut self, cmd: &TeleopCommand) -> Result<(), Refused> {
        if self.hold == Some(HoldReason::Deadman) {
            tracing::info!(robot = %self.robot, "operator input is back");
            self.hold = None;
        }
        let pressed = cmd.clutch && !self.clutch;
        self.clutch = cmd.clutch;
        if let Some(pick) = &self.pick {
            // Pressing the clutch takes the arm back; a clutch held through the grant does
            // not, or the operator could never let go of the arm.
            if !pressed {
                return Ok(());
            }
            tracing::info!(robot = %self.robot, goal = pick.goal(), phase = ?pick.phase(), "operator took over");
            self.counts.takeovers += 1;
            self.pick = None;
            self.autonomy = Autonomy::Off;
        }
        if pressed && self.hold == Some(HoldReason::SupervisorLost) {
            self.hold = None;
        }
        self.grip = cmd.grip;
        self.mapping.view_age(cmd.view_age_ms);
        self.mapping
            .hand(&cmd.hand, cmd.clutch, &self.tool)
            .map_err(|Rejected::OutsideWorkspace| Refused::OutsideWorkspace)
    }

    /// Sets the control period autonomous picks are checked at (the loop's tick), s.
    pub fn set_period(&mut self, period: f64) {
        if period.is_finite() && period > 0.0 {
            self.period = period;
        }
    }

    /// Takes the latest prediction for this robot.
    pub fn intent(&mut self, update: IntentUpdate) {
        if update.robot == self.robot {
            self.intent = Some((self.clock, update));
        }
    }

    /// Takes the latest plan for this robot.
    pub fn plan(&mut self, plan: Plan) {
        if plan.robot == self.robot {
            self.plan = Some((self.clock, plan));
        }
    }

    /// Takes an autonomy request, or says why not.
    ///
    /// A grant that passes the quick checks returns the collision check of its pick, which
    /// takes milliseconds, too long for a control tick: run it off the loop
    /// ([`PickCheck::run`]) and hand the outcome to [`Controller::checked`]. The arm stays
    /// where it is meanwhile.
    pub fn autonomy(&mut self, req: &AutonomyRequest) -> Result<Option<PickCheck>, Refused> {
        self.requests.admit(&self.robot, &req.robot, req.seq)?;
        self.requests.counts.accepted += 1;
        match req.action {
            AutonomyAction::EStop => {
                self.estopped = true;
                self.stop_pick();
                tracing::warn!(robot = %self.robot, "emergency stop");
            }
            AutonomyAction::ClearEStop => {
                if self.estopped {
                    tracing::info!(robot = %self.robot, "emergency stop cleared");
                }
                self.estopped = false;
            }
            AutonomyAction::Revoke => {
                if let Some(pick) = &self.pick {
                    tracing::info!(robot = %self.robot, goal = pick.goal(), "autonomy revoked");
                    self.counts.takeovers += 1;
                }
                self.stop_pick();
            }
            AutonomyAction::Grant => {
                if self.pick.is_some() || self.checking {
                    return Ok(None);
                }
                match self.plan_pick() {
                    Ok(check) => {
                        self.checking = true;
                        return Ok(Some(check));
                    }
                    Err(reason) => self.refuse_grant(reason),
                }
            }
        }
        Ok(None)
    }

    /// Starts the pick whose check came back clean, or refuses the grant with the reason.
    pub fn checked(&mut self, outcome: CheckedPick) {
        if outcome.trial != self.trial {
            // Its world is gone; the reset already cleared the request.
            return;
        }
        self.checking = false;
        let result = outcome.result.and_then(|pick| {
            if self.estopped {
                return Err("the robot was emergency-stopped while its path was checked".into());
            }
            let moved = self.driver.arm().map_or(f64::INFINITY, |arm| {
                max_difference(arm.joints(), &outcome.joints)
            });
            if moved > 1e-3 {
                return Err("the arm moved while its path was checked".into());
            }
            Ok(pick)
        });
        match result {
            Ok(pick) => {
                tracing::info!(
                    robot = %self.robot, goal = pick.goal(),
                    seconds = pick.duration(), "autonomous pick started"
                );
                self.counts.picks_started += 1;
                self.autonomy = Autonomy::Executing {
                    goal: pick.goal(),
                    phase: pick.phase(),
                };
                self.hold = None;
                self.mapping.release();
                self.pick = Some(pick);
                self.pick_started = self.clock;
            }
            Err(reason) => self.refuse_grant(reason),
        }
    }

    fn refuse_grant(&mut self, reason: String) {
        tracing::info!(robot = %self.robot, "autonomy refused: {reason}");
        self.counts.grants_refused += 1;
        self.autonomy = Autonomy::Refused { reason };
    }

    fn stop_pick(&mut self) {
        self.pick = None;
        self.autonomy = Autonomy::Off;
    }

    /// The pick a grant would start now, still to be checked, or the reason there is none.
    fn plan_pick(&mut self) -> Result<PickCheck, String> {
        if self.estopped {
            return Err("the robot is emergency-stopped".into());
        }
        let (Some(arm), Some(servo)) = (self.driver.arm(), self.servo.as_mut()) else {
            return Err("this robot driver replays a recording and cannot execute a pick".into());
        };
        let max_age = self.config.pick.max_prediction_age_s;
        let Some((heard, intent)) = &self.intent else {
            return Err("no prediction has arrived from the cloud".into());
        };
        let age = self.clock - heard;
        if age > max_age {
            return Err(format!("the prediction is stale ({age:.2} s old)"));
        }
        let Some(goal) = intent.predicted else {
            return Err("the cloud predicts no goal yet".into());
        };
        if intent.confidence < self.config.pick.min_confidence {
            return Err(format!(
                "the prediction is not confident enough ({:.0} % < {:.0} %)",
                intent.confidence * 100.0,
                self.config.pick.min_confidence * 100.0
            ));
        }
        match &self.plan {
            None => return Err("no plan has arrived from the cloud".into()),
            Some((heard, _)) if self.clock - heard > max_age => {
                return Err(format!(
                    "the plan is stale ({:.2} s old)",
                    self.clock - heard
                ));
            }
            Some((_, plan)) if plan.goal != goal => {
                return Err(format!(
                    "the plan (goal {}) disagrees with the prediction (goal {goal})",
                    plan.goal
                ));
            }
            Some(_) => {}
        }
        let tool = arm
            .chain()
            .forward(arm.joints())
            .map_err(|e| e.to_string())?;
        let pick = Pick::plan(arm.world(), goal, &tool, &self.config.pick)?;
        Ok(PickCheck {
            pick,
            servo: servo.clone(),
            joints: arm.joints().to_vec(),
            world: arm.world().clone(),
            dt: self.period,
            trial: self.trial,
        })
    }

    /// Advances the arm by `dt` seconds and reports its state at `now_ns`.
    pub fn tick(&mut self, dt: f64, now_ns: u64) -> RobotState {
        self.clock += dt;
        let dt = if self.estopped { 0.0 } else { dt };
        if !self.estopped {
            self.watchdogs();
            self.command(dt);
        }
        let m = self.driver.step(dt);
        self.tool = isometry(&m.ee);
        self.seq += 1;
        RobotState {
            robot: self.robot.clone(),
            seq: self.seq,
            stamp_ns: now_ns,
            joints: m.joints,
            ee: m.ee,
            gripper: m.gripper,
            mode: self.mode(),
            autonomy: self.autonomy.clone(),
            teleop_seq: self.teleop.last_seq,
            refusals: Default::default(),
            world: m.world,
        }
    }

    fn mode(&self) -> ControlMode {
        if self.estopped {
            ControlMode::EStop
        } else if self.servo.is_none() {
            self.driver.mode()
        } else if self.pick.is_some() {
            ControlMode::Autonomous
        } else if let Some(reason) = self.hold {
            ControlMode::Hold(reason)
        } else if self.mapping.engaged() {
            ControlMode::Teleop
        } else {
            ControlMode::Idle
        }
    }

    fn watchdogs(&mut self) {
        if self.servo.is_none() {
            return;
        }
        let silent = self
            .last_input
            .is_some_and(|t| self.clock - t > self.config.deadman_s);
        if silent && self.hold != Some(HoldReason::Deadman) {
            tracing::warn!(robot = %self.robot, "no operator input: stopping (deadman)");
            self.counts.holds += 1;
            self.hold = Some(HoldReason::Deadman);
            self.stop_pick();
            self.mapping.release();
        }
        if self.pick.is_some() {
            // The cloud sends plans at its window's rate until it sees the pick begin, then on
            // every tick: it gets one timeout from the start to catch up.
            let heard = self
                .plan
                .as_ref()
                .map_or(self.pick_started, |(t, _)| t.max(self.pick_started));
            let stale = self.clock - heard > self.config.plan_timeout_s;
            if stale {
                tracing::warn!(robot = %self.robot, "no fresh plan from the cloud: holding");
                self.counts.holds += 1;
                self.hold = Some(HoldReason::SupervisorLost);
                self.stop_pick();
            }
        }
    }

    /// Sends the driver this tick's joint targets.
    fn command(&mut self, dt: f64) {
        let (Some(arm), Some(servo)) = (self.driver.arm(), self.servo.as_mut()) else {
            return;
        };
        let (target, close) = if let Some(pick) = self.pick.as_mut() {
            match pick.advance(dt) {
                Some(w) => {
                    self.autonomy = Autonomy::Executing {
                        goal: pick.goal(),
                        phase: w.phase,
                    };
                    (Some(w.target), w.close)
                }
                None => {
                    tracing::info!(robot = %self.robot, goal = pick.goal(), "pick done: control back to the operator");
                    self.counts.picks_done += 1;
                    self.pick = None;
                    self.autonomy = Autonomy::Off;
                    (None, false)
                }
            }
        } else if self.hold == Some(HoldReason::Deadman) {
            (None, self.grip)
        } else {
            (self.mapping.advance(dt), self.grip)
        };
        let q = arm.joints();
        self.joints_out.copy_from_slice(q);
        let Some(target) = target else {
            self.stalled = None;
            arm.command(&self.joints_out, close);
            return;
        };
        let outcome = servo.step(q, &target, Goal::Pose, dt, &mut self.joints_out);
        match &outcome {
            Ok(t) if t.stuck => {
                self.stalled.get_or_insert(self.clock);
            }
            _ => self.stalled = None,
        }
        let stalled_for = self.stalled.map_or(0.0, |since| self.clock - since);
        match outcome {
            // A step within the joints' limits and speeds is safe to take while the target may
            // still come back in reach.
            Ok(_) if stalled_for < STALL_HOLD_S => {
                if self.stalled.is_none() && self.hold == Some(HoldReason::IkFailed) {
                    self.hold = None;
                }
            }
            outcome => {
                // Hold the last safe configuration rather than chase an unreachable target.
                self.joints_out.copy_from_slice(arm.joints());
                if self.hold != Some(HoldReason::IkFailed) {
                    // A hand at the edge of the reach flickers in and out; once a second in the
                    // log is enough, the counter has every one.
                    if self.ik_warned.is_none_or(|t| self.clock - t >= 1.0) {
                        tracing::warn!(robot = %self.robot, ?outcome, "no IK step towards the target: holding");
                        self.ik_warned = Some(self.clock);
                    }
                    self.counts.ik_failures += 1;
                    self.hold = Some(HoldReason::IkFailed);
                }
            }
        }
        arm.command(&self.joints_out, close);
    }

    /// Teleop command counts.
    pub fn teleop_counts(&self) -> GateCounts {
        self.teleop.counts
    }

    /// Autonomy request counts.
    pub fn request_counts(&self) -> GateCounts {
        self.requests.counts
    }

    /// What the controller did.
    pub fn counts(&self) -> ControlCounts {
        self.counts
    }

    /// The driver, for the node to read the arm and its world from.
    pub fn driver(&mut self) -> &mut dyn Driver {
        self.driver.as_mut()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::{Replay, SHIPPED_REACH};
    use atmas_proto::msg::{Origin, Pose};

    fn controller() -> Controller {
        let replay = Replay::from_csv(SHIPPED_REACH, true).expect("shipped asset");
        Controller::new("r1".into(), Box::new(replay), ControlConfig::default())
    }

    fn teleop(robot: &str, seq: u64) -> TeleopCommand {
        TeleopCommand {
            robot: robot.into(),
            origin: Origin {
                station: "tester".into(),
                session: 1,
            },
            seq,
            stamp_ns: 0,
            hand: Pose::at([0.0; 3]),
            clutch: true,
            grip: false,
            view_age_ms: 0,
        }
    }

    fn request(seq: u64, action: AutonomyAction) -> AutonomyRequest {
        AutonomyRequest {
            robot: "r1".into(),
            origin: Origin {
                station: "tester".into(),
                session: 1,
            },
            seq,
            stamp_ns: 0,
            action,
        }
    }

    #[test]
    fn teleop_gate_refuses_other_robots_and_old_sequences() {
        let mut c = controller();
        assert_eq!(c.teleop(&teleop("r1", 5)), Ok(()));
        assert_eq!(c.teleop(&teleop("r2", 6)), Err(Refused::WrongRobot));
        assert_eq!(c.teleop(&teleop("r1", 5)), Err(Refused::StaleSeq));
        assert_eq!(c.teleop(&teleop("r1", 4)), Err(Refused::StaleSeq));
        assert_eq!(c.teleop(&teleop("r1", 9)), Ok(()));
        let counts = c.teleop_counts();
        assert_eq!(
            (counts.accepted, counts.wrong_robot, counts.stale_seq),
            (2, 1, 2)
        );
        assert_eq!(counts.outside_workspace, 0);
        assert_eq!(c.tick(0.002, 1).teleop_seq, 9);
    }

    #[test]
    fn estop_freezes_the_arm_until_cleared() {
        let mut c = controller();
        let before = c.tick(0.5, 1).ee.position;
        let moving = c.tick(0.5, 1).ee.position;
        assert_ne!(before, moving, "the replay moves");
        c.autonomy(&request(1, AutonomyAction::EStop))
            .expect("admitted");
        let a = c.tick(0.5, 2);
        let b = c.tick(0.5, 3);
        assert_eq!(a.mode, ControlMode::EStop);
        assert_eq!(a.ee.position, moving);
        assert_eq!(b.ee.position, moving);
        c.autonomy(&request(2, AutonomyAction::ClearEStop))
            .expect("admitted");
        let c2 = c.tick(0.5, 4);
        assert_eq!(c2.mode, ControlMode::Replay);
        assert_ne!(c2.ee.position, b.ee.position);
    }

    #[test]
    fn a_grant_on_a_replay_is_refused_with_a_reason() {
        let mut c = controller();
        c.autonomy(&request(1, AutonomyAction::Grant))
            .expect("admitted");
        match c.tick(0.002, 1).autonomy {
            Autonomy::Refused { reason } => assert!(reason.contains("replays")),
            other => panic!("expected a refusal, got {other:?}"),
        }
        c.autonomy(&request(2, AutonomyAction::Revoke))
            .expect("admitted");
        assert_eq!(c.tick(0.002, 2).autonomy, Autonomy::Off);
    }
}
