//! The edge's decision logic, free of I/O: which commands are accepted, who moves the arm,
//! the watchdogs, and the state it reports each tick.
//!
//! Data flows one way through a tick: commands queued since the last tick are admitted, the
//! watchdogs run, the mode decides the tool target (the operator's hand, the autonomous pick,
//! or none), the servo turns it into joint targets within limits, and the driver moves.
//!
//! A stop always wins: an e-stop is taken whatever its sequence number, age or robot name, and
//! while stopped every teleop command and grant is refused with the reason and the hand mapping
//! stays released; after a clear the arm moves only once the clutch is pressed anew.
//!
//! Who is in control, the e-stop and the stop of an arm with inertia are modules of
//! `control/` of their own; the controller's settings, its counts and a grant's way from the
//! request to the pick are its submodules.

use atmas_proto::minjerk::MinJerk;
use atmas_proto::msg::{
    Autonomy, AutonomyAction, AutonomyRequest, CommandKind, CommandRefusal, ControlMode, Heartbeat,
    HoldReason, IntentUpdate, Origin, PathSource, RefusalReason, Refusals, RobotState,
    TeleopCommand,
};
use nalgebra::Isometry3;

use atmas_proto::validate::MAX_TEXT_LEN;

use crate::control::admission::Sequences;
use crate::control::authority::{Authority, Steer};
use crate::control::estop::EStop;
use crate::control::executor::Pick;
use crate::control::refusal::GrantRefusal;
use crate::control::servo::{Servo, ServoOptions};
use crate::control::teleop::{Rejected, Teleop, TeleopConfig};
use crate::driver::{Driver, Fault, Measurement};
use crate::kinematics::ik::Goal;
use crate::kinematics::pose::isometry;

mod config;
mod counts;
mod grant;

pub use config::ControlConfig;
pub use counts::{ControlCounts, GateCounts};
pub use grant::{CheckedPick, PickCheck};

fn max_difference(a: &[f64], b: &[f64]) -> f64 {
    if a.len() != b.len() {
        return f64::INFINITY;
    }
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn finite(m: &Measurement) -> bool {
    m.joints.iter().all(|v| v.is_finite())
        && m.ee.position.iter().all(|v| v.is_finite())
        && m.ee.orientation.iter().all(|v| v.is_finite())
        && m.gripper.opening.is_finite()
}

/// `text` cut to what a state may carry, at a character boundary, marked as cut.
fn bounded(mut text: String) -> String {
    if text.len() > MAX_TEXT_LEN {
        let mut end = MAX_TEXT_LEN - 3;
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        text.truncate(end);
        text.push_str("...");
    }
    text
}

/// How long the servo may stall short of its target, tick after tick, before the arm holds. A
/// target in reach can give a tick or two without gain (a joint limit clips the step, or the
/// target moves off as fast as the arm can follow); an unreachable one gives none for good.
const STALL_HOLD_S: f64 = 0.1;

/// A loop stalled this long, ms, is dead to the site: the node withdraws the robot's presence,
/// and once it ticks again whoever steers presses the clutch anew. Shorter stalls are the
/// machine's hiccups, which the hand rides through from where the arm held.
pub(crate) const LOOP_LOST_MS: u64 = 500;

/// What moves the arm next, as the edge publishes it: its source and min-jerk segments.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedPath {
    /// Whose path.
    pub source: PathSource,
    /// The segments, the one under way first.
    pub segments: Vec<MinJerk>,
}

/// The supervising station of a pick, and when it was last heard from.
#[derive(Debug, Clone)]
struct Supervisor {
    origin: Origin,
    heard: f64,
    /// Heard from since the last tick: that counts as heard at the coming tick.
    heard_since_tick: bool,
}

/// The state of one trial: everything a reset puts back as at start, on the driver of the
/// trial. The sequence numbers, the clock and the counts live on the controller, so that states
/// and health stay monotonic across trials.
#[derive(Debug)]
struct TrialState {
    servo: Option<Servo>,
    joints_out: Vec<f64>,
    autonomy: Autonomy,
    hold: Option<HoldReason>,
    mapping: Teleop,
    grip: bool,
    pick: Option<Pick>,
    /// A grant's pick is being checked off the loop, for this station.
    checking: Option<Origin>,
    /// A grant from this station waits, since this clock, for the arm to come to rest.
    settling: Option<(Origin, f64)>,
    /// The check of a pick planned at a tick, for the loop to run off it.
    check_due: Option<PickCheck>,
    supervisor: Option<Supervisor>,
    /// Since when the servo has stalled short of its target, tick after tick.
    stalled: Option<f64>,
    /// When the operator was last heard from.
    last_input: Option<f64>,
    /// Input taken since the last tick: that counts as heard at the coming tick.
    input_since_tick: bool,
    intent: Option<(f64, IntentUpdate)>,
    /// The tool pose measured at the last tick.
    tool: Isometry3<f64>,
    /// The last finite measurement, reported while the driver gives none.
    measured: Option<Measurement>,
}

impl TrialState {
    /// Dates what was heard since the last tick at this tick's `clock`: messages wait in the
    /// inbox while the loop stalls, and the loop's own stall is no one's silence.
    fn heard_at(&mut self, clock: f64) {
        if std::mem::take(&mut self.input_since_tick) {
            self.last_input = Some(clock);
        }
        if let Some(s) = self.supervisor.as_mut()
            && std::mem::take(&mut s.heard_since_tick)
        {
            s.heard = clock;
        }
    }

    fn start(driver: &mut dyn Driver, teleop: TeleopConfig) -> Self {
        let (joints_out, tool) = match driver.arm() {
            Some(arm) => (
                arm.joints().to_vec(),
                arm.chain().forward(arm.joints()).unwrap_or_default(),
            ),
            None => (Vec::new(), Isometry3::identity()),
        };
        Self {
            servo: driver
                .arm()
                .map(|arm| Servo::new(arm.chain().clone(), ServoOptions::default())),
            joints_out,
            tool,
            autonomy: Autonomy::Off,
            hold: None,
            stalled: None,
            mapping: Teleop::new(teleop),
            grip: false,
            pick: None,
            checking: None,
            settling: None,
            check_due: None,
            supervisor: None,
            last_input: None,
            input_since_tick: false,
            intent: None,
            measured: None,
        }
    }
}

/// One robot's control state.
#[derive(Debug)]
pub struct Controller {
    robot: String,
    driver: Box<dyn Driver>,
    config: ControlConfig,
    seq: u64,
    /// Seconds since start, advanced by each tick.
    clock: f64,
    estop: EStop,
    /// Who is in control, and whether it must press its clutch anew.
    authority: Authority,
    /// A hold for this tick only (an overrun, the loop's watchdog).
    tick_hold: Option<HoldReason>,
    /// Sequences per origin, one table per kind of command: each kind travels on its own key
    /// and queue, so only within a kind does order survive the way to the loop.
    teleop_seqs: Sequences,
    request_seqs: Sequences,
    heartbeat_seqs: Sequences,
    teleop_counts: GateCounts,
    request_counts: GateCounts,
    heartbeat_counts: GateCounts,
    refusals: Refusals,
    last_teleop_seq: u64,
    /// When an IK hold was last logged.
    ik_warned: Option<f64>,
    /// The control period, s: picks are checked at it and a tick later than two is held.
    period: f64,
    /// When (Unix ns) a watchdog last held the arm: commands stamped before it are refused,
    /// so one delayed across the cut that tripped it cannot move the arm after the stop.
    held_at_ns: u64,
    /// Resets so far: a pick checked in an earlier trial's world is void.
    trial: u64,
    counts: ControlCounts,
    /// What a reset puts back as at the start of a trial.
    per_trial: TrialState,
    /// Why the last grant was refused, as reported in the state's text.
    grant_refusal: Option<GrantRefusal>,
}

impl Controller {
    /// A controller for `robot` driving `driver`.
    pub fn new(robot: String, mut driver: Box<dyn Driver>, config: ControlConfig) -> Self {
        Self {
            robot,
            per_trial: TrialState::start(driver.as_mut(), config.teleop),
            driver,
            config,
            seq: 0,
            clock: 0.0,
            estop: EStop::default(),
            authority: Authority::default(),
            tick_hold: None,
            teleop_seqs: Sequences::default(),
            request_seqs: Sequences::default(),
            heartbeat_seqs: Sequences::default(),
            teleop_counts: GateCounts::default(),
            request_counts: GateCounts::default(),
            heartbeat_counts: GateCounts::default(),
            refusals: Refusals::default(),
            last_teleop_seq: 0,
            ik_warned: None,
            period: 0.002,
            held_at_ns: 0,
            trial: 0,
            counts: ControlCounts::default(),
            grant_refusal: None,
        }
    }

    /// Keeps stops in a latch file, which held the stop `latched` at start (the controller
    /// then starts emergency-stopped): a clear waits until the node says the stop is written
    /// ([`Controller::latch_written`]).
    pub fn latch_file(mut self, latched: Option<u64>) -> Self {
        self.estop = EStop::on_disk(latched);
        self
    }

    /// The latch file holds the stop `id` now.
    pub fn latch_written(&mut self, id: u64) {
        self.estop.written(id);
    }

    /// Starts a new trial on `driver` (the world as at start, the arm at its ready pose): no
    /// pick, hold or clutch carries over. The sequence numbers, the clock and the counts do,
    /// so that states and health stay monotonic. Refused while emergency-stopped: only an
    /// explicit clear releases that. Gives back the driver to let go of, the old one or the
    /// refused new one, for the caller to drop off the loop: a driver's drop may do I/O.
    pub fn reset(
        &mut self,
        driver: Box<dyn Driver>,
    ) -> (Result<(), RefusalReason>, Box<dyn Driver>) {
        if self.estop.stopped() {
            return (Err(RefusalReason::EStopped), driver);
        }
        let old = std::mem::replace(&mut self.driver, driver);
        self.driver.set_period(self.period);
        self.trial += 1;
        self.per_trial = TrialState::start(self.driver.as_mut(), self.config.teleop);
        tracing::info!(robot = %self.robot, trial = self.trial, "new trial");
        (Ok(()), old)
    }

    /// Why the last grant of autonomy was refused, if one was.
    pub fn grant_refusal(&self) -> Option<&GrantRefusal> {
        self.grant_refusal.as_ref()
    }

    /// The robot controlled.
    pub fn robot(&self) -> &str {
        &self.robot
    }

    /// Sequence number of the last state published.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Whether the robot is emergency-stopped.
    pub fn estopped(&self) -> bool {
        self.estop.stopped()
    }

    fn refuse(
        &mut self,
        command: CommandKind,
        origin: &Origin,
        seq: u64,
        reason: RefusalReason,
    ) -> RefusalReason {
        match command {
            CommandKind::Teleop => self.teleop_counts.refuse(reason),
            CommandKind::Autonomy(_) => self.request_counts.refuse(reason),
            CommandKind::Heartbeat => self.heartbeat_counts.refuse(reason),
        }
        self.refusals.count += 1;
        self.refusals.last = Some(CommandRefusal {
            command,
            station: origin.station.clone(),
            seq,
            reason,
        });
        reason
    }

    /// The checks every command but an e-stop passes: this robot, recent, in sequence for its
    /// kind and origin.
    fn admit(
        &mut self,
        kind: CommandKind,
        robot: &str,
        origin: &Origin,
        seq: u64,
        stamp_ns: u64,
        now_ns: u64,
    ) -> Result<(), RefusalReason> {
        if robot != self.robot {
            return Err(RefusalReason::WrongRobot);
        }
        self.config.commands.check_stamp(stamp_ns, now_ns)?;
        if stamp_ns < self.held_at_ns {
            return Err(RefusalReason::BeforeHold);
        }
        let sequences = match kind {
            CommandKind::Teleop => &mut self.teleop_seqs,
            CommandKind::Autonomy(_) => &mut self.request_seqs,
            CommandKind::Heartbeat => &mut self.heartbeat_seqs,
        };
        sequences.admit(origin, seq, self.clock)
    }

    /// Takes a teleop command received at `now_ns` (Unix ns), or says why not.
    pub fn teleop(&mut self, cmd: &TeleopCommand, now_ns: u64) -> Result<(), RefusalReason> {
        let kind = CommandKind::Teleop;
        let steer = self
            .admit(kind, &cmd.robot, &cmd.origin, cmd.seq, cmd.stamp_ns, now_ns)
            .and_then(|()| {
                // Noted even while stopped, so that a press after the clear is told from a
                // clutch held through it.
                let pressed = self.authority.clutch(&cmd.origin, cmd.clutch, self.clock);
                if self.estop.stopped() {
                    // The hand's moves while stopped must not become a target after the clear.
                    self.per_trial.mapping.release();
                    return Err(RefusalReason::EStopped);
                }
                self.authority
                    .steer(&cmd.origin, cmd.clutch, pressed, self.clock)
            });
        let pressed = match steer {
            Err(why) => return Err(self.refuse(kind, &cmd.origin, cmd.seq, why)),
            Ok(Steer::Free) => {
                // Nobody in control and no press: nothing to do, nothing to refuse.
                self.teleop_counts.accepted += 1;
                return Ok(());
            }
            Ok(Steer::AwaitPress) => {
                self.per_trial.input_since_tick = true;
                self.last_teleop_seq = cmd.seq;
                self.per_trial.grip = cmd.grip;
                self.teleop_counts.accepted += 1;
                return Ok(());
            }
            Ok(Steer::Hand { pressed }) => pressed,
        };
        self.per_trial.input_since_tick = true;
        self.last_teleop_seq = cmd.seq;
        match self.follow(cmd, pressed) {
            Ok(()) => {
                self.teleop_counts.accepted += 1;
                Ok(())
            }
            Err(why) => Err(self.refuse(kind, &cmd.origin, cmd.seq, why)),
        }
    }

    /// Acts on an admitted teleop command from the origin in control, `pressed` if its clutch
    /// went down with it.
    fn follow(&mut self, cmd: &TeleopCommand, pressed: bool) -> Result<(), RefusalReason> {
        if self.per_trial.hold == Some(HoldReason::Deadman) {
            tracing::info!(robot = %self.robot, "operator input is back");
            self.per_trial.hold = None;
        }
        if let Some(pick) = &self.per_trial.pick {
            // Pressing the clutch takes the arm back; a clutch held through the grant does
            // not, or the operator could never let go of the arm.
            if !pressed {
                return Ok(());
            }
            tracing::info!(robot = %self.robot, goal = pick.goal(), phase = ?pick.phase(), "operator took over");
            self.counts.takeovers += 1;
            self.stop_pick();
        }
        if pressed
            && matches!(
                self.per_trial.hold,
                Some(HoldReason::SupervisorLost | HoldReason::DriverFault)
            )
            && self.per_trial.measured.is_some()
        {
            self.per_trial.hold = None;
        }
        self.per_trial.grip = cmd.grip;
        self.per_trial.mapping.view_age(cmd.view_age_ms);
        self.per_trial
            .mapping
            .hand(&cmd.hand, cmd.clutch, &self.per_trial.tool)
            .map_err(|Rejected::OutsideWorkspace| RefusalReason::OutsideWorkspace)
    }

    /// Takes a heartbeat from a station received at `now_ns`, or says why not.
    pub fn heartbeat(&mut self, beat: &Heartbeat, now_ns: u64) -> Result<(), RefusalReason> {
        if let Err(why) = self.admit(
            CommandKind::Heartbeat,
            &beat.robot,
            &beat.origin,
            beat.seq,
            beat.stamp_ns,
            now_ns,
        ) {
            return Err(self.refuse(CommandKind::Heartbeat, &beat.origin, beat.seq, why));
        }
        self.heartbeat_counts.accepted += 1;
        self.authority.heard(&beat.origin, self.clock);
        if let Some(s) = self
            .per_trial
            .supervisor
            .as_mut()
            .filter(|s| s.origin == beat.origin)
        {
            s.heard_since_tick = true;
        }
        Ok(())
    }

    /// Sets the control period, s: picks are checked at it, and a tick later than two periods
    /// holds the arm instead of stepping it.
    pub fn set_period(&mut self, period: f64) {
        if period.is_finite() && period > 0.0 {
            self.period = period;
            self.driver.set_period(period);
        }
    }

    /// Takes the latest prediction for this robot.
    pub fn intent(&mut self, update: IntentUpdate) {
        if update.robot == self.robot {
            self.per_trial.intent = Some((self.clock, update));
        }
    }

    /// Stops the arm at once: what an e-stop does, whatever its sequence number, age or sender.
    /// Each is a new stop, with an id above the last (from `now_ns`, Unix ns).
    pub fn estop(&mut self, now_ns: u64) {
        self.counts.estops += 1;
        let first = !self.estop.stopped();
        let id = self.estop.stop(now_ns);
        // A command stamped before the stop moves nothing after its clear.
        self.held_at_ns = self.held_at_ns.max(now_ns);
        if first {
            tracing::warn!(robot = %self.robot, stop = id, "emergency stop");
        }
        self.stop_pick();
        self.per_trial.mapping.release();
        self.per_trial.checking = None;
    }

    /// Takes an autonomy request received at `now_ns`, or says why not.
    ///
    /// A grant that passes the quick checks returns the collision check of its pick, which
    /// takes milliseconds, too long for a control tick: run it off the loop
    /// ([`PickCheck::run`]) and hand the outcome to [`Controller::checked`]. The arm holds
    /// meanwhile. An arm still moving (with inertia) is first brought to rest: its grant
    /// returns no check, and the check comes from [`Controller::take_check`] after the tick at
    /// which it stands still.
    pub fn autonomy(
        &mut self,
        req: &AutonomyRequest,
        now_ns: u64,
    ) -> Result<Option<PickCheck>, RefusalReason> {
        if req.action == AutonomyAction::EStop {
            self.request_counts.accepted += 1;
            self.estop(now_ns);
            return Ok(None);
        }
        let kind = CommandKind::Autonomy(req.action);
        let admitted = self
            .admit(kind, &req.robot, &req.origin, req.seq, req.stamp_ns, now_ns)
            .and_then(|()| {
                if self.estop.stopped() && req.action == AutonomyAction::Grant {
                    return Err(RefusalReason::EStopped);
                }
                self.authority.check(&req.origin, req.action)?;
                match req.action {
                    AutonomyAction::ClearEStop { stop } => self.estop.clear(stop),
                    _ => Ok(()),
                }
            });
        if let Err(why) = admitted {
            return Err(self.refuse(kind, &req.origin, req.seq, why));
        }
        self.request_counts.accepted += 1;
        match req.action {
            AutonomyAction::EStop => {}
            AutonomyAction::ClearEStop { stop } => {
                tracing::info!(robot = %self.robot, station = %req.origin.station, stop, "emergency stop cleared");
                self.authority.require_press();
                self.per_trial.mapping.release();
            }
            AutonomyAction::Release => {
                self.authority.release();
                self.stop_pick();
                self.per_trial.mapping.release();
            }
            AutonomyAction::Revoke => {
                if let Some(pick) = &self.per_trial.pick {
                    tracing::info!(robot = %self.robot, goal = pick.goal(), "autonomy revoked");
                    self.counts.takeovers += 1;
                }
                self.stop_pick();
            }
            AutonomyAction::Grant => return Ok(self.grant(&req.origin)),
        }
        Ok(None)
    }

    fn stop_pick(&mut self) {
        self.per_trial.settling = None;
        self.per_trial.pick = None;
        self.per_trial.supervisor = None;
        self.per_trial.autonomy = Autonomy::Off;
    }

    /// Notes that a state could not be published: this tick holds.
    pub fn publish_failed(&mut self) {
        self.counts.publish_holds += 1;
        self.tick_hold.get_or_insert(HoldReason::PublishFailed);
    }

    /// Notes that the loop's external watchdog held the arm: this tick holds too. Like an
    /// overrun it is the machine's stall, not the operator's: the hand goes on steering from
    /// where the arm held, without a fresh press, unless the stall lasted [`LOOP_LOST_MS`].
    pub fn watchdog_tripped(&mut self) {
        self.counts.watchdog_trips += 1;
        self.tick_hold = Some(HoldReason::Watchdog);
    }

    /// Advances the arm by `dt` seconds and reports its state at `now_ns`.
    ///
    /// A `dt` over two control periods (the loop stalled) is not applied to the motion: the
    /// arm holds for this tick and the pick resumes where it was on the next.
    pub fn tick(&mut self, dt: f64, now_ns: u64) -> RobotState {
        let dt = if dt.is_finite() { dt.max(0.0) } else { 0.0 };
        self.clock += dt;
        self.per_trial.heard_at(self.clock);
        // Even while stopped: a station that went away must not keep the clear to itself.
        if self.authority.expire(self.clock, self.config.deadman_s) {
            // Nobody steers now: the last holder's target is no one's.
            self.per_trial.mapping.release();
        }
        if dt > 2.0 * self.period {
            self.counts.overruns += 1;
            self.tick_hold.get_or_insert(HoldReason::Overrun);
        }
        if dt * 1e3 > LOOP_LOST_MS as f64 {
            tracing::warn!(robot = %self.robot, stalled_ms = (dt * 1e3).round(), "the control loop was stalled: the arm follows the clutch again only once it is pressed anew");
            self.authority.require_press();
        }
        let step = if self.estop.stopped() || self.tick_hold.is_some() {
            0.0
        } else {
            dt
        };
        if !self.estop.stopped() {
            self.watchdogs(now_ns);
        }
        if step > 0.0 {
            self.command(step);
        } else {
            self.hold_still();
        }
        let m = self.driver.step(step);
        self.grant_when_at_rest();
        let fault = self.driver.fault();
        let m = if fault.is_none() && finite(&m) {
            if self.per_trial.hold == Some(HoldReason::DriverFault)
                && self.per_trial.measured.is_none()
            {
                tracing::info!(robot = %self.robot, "the driver measures again");
            }
            match &mut self.per_trial.measured {
                // The buffers are reused: no allocation on the loop for the copy.
                Some(last) => {
                    last.joints.clone_from(&m.joints);
                    last.ee = m.ee;
                    last.gripper = m.gripper;
                    last.world.clone_from(&m.world);
                }
                None => self.per_trial.measured = Some(m.clone()),
            }
            m
        } else {
            self.driver_fault(fault);
            match &self.per_trial.measured {
                Some(last) => last.clone(),
                None => Measurement {
                    joints: Vec::new(),
                    ee: atmas_proto::msg::Pose::at([0.0; 3]),
                    gripper: atmas_proto::msg::Gripper {
                        opening: 0.0,
                        holding: None,
                    },
                    world: None,
                },
            }
        };
        self.per_trial.tool = isometry(&m.ee);
        self.seq += 1;
        let state = RobotState {
            robot: self.robot.clone(),
            seq: self.seq,
            stamp_ns: now_ns,
            joints: m.joints,
            ee: m.ee,
            gripper: m.gripper,
            mode: self.mode(),
            autonomy: self.per_trial.autonomy.clone(),
            teleop_seq: self.last_teleop_seq,
            refusals: self.refusals.clone(),
            world: m.world,
            estop: self.estop.state(),
            control: self.authority.holder().map(|o| o.station.clone()),
        };
        self.tick_hold = None;
        state
    }

    /// The driver cannot be trusted this tick (`fault`, or it measured a non-finite value).
    fn driver_fault(&mut self, fault: Option<Fault>) {
        self.counts.driver_faults += 1;
        if self.per_trial.hold != Some(HoldReason::DriverFault) || self.per_trial.measured.is_some()
        {
            match fault {
                Some(f) => tracing::error!(robot = %self.robot, "driver fault: {f}; holding"),
                None => tracing::error!(
                    robot = %self.robot,
                    "the driver measured a non-finite value: holding"
                ),
            }
        }
        self.per_trial.measured = None;
        self.per_trial.hold = Some(HoldReason::DriverFault);
        self.authority.require_press();
        self.stop_pick();
        self.per_trial.mapping.release();
    }

    fn mode(&self) -> ControlMode {
        if self.estop.stopped() {
            ControlMode::EStop
        } else if let Some(reason) = self.tick_hold {
            ControlMode::Hold(reason)
        } else if self.per_trial.servo.is_none() {
            self.driver.mode()
        } else if self.per_trial.pick.is_some() {
            ControlMode::Autonomous
        } else if let Some(reason) = self.per_trial.hold {
            ControlMode::Hold(reason)
        } else if self.per_trial.mapping.engaged() && !self.authority.awaiting_press() {
            ControlMode::Teleop
        } else {
            ControlMode::Idle
        }
    }

    fn watchdogs(&mut self, now_ns: u64) {
        if self.per_trial.servo.is_none() {
            return;
        }
        if let Some(s) = &self.per_trial.supervisor {
            if self.clock - s.heard > self.config.supervisor_timeout_s {
                tracing::warn!(robot = %self.robot, station = %s.origin.station, "the supervising station went silent: holding");
                self.counts.holds += 1;
                self.per_trial.hold = Some(HoldReason::SupervisorLost);
                self.held_at_ns = now_ns;
                self.authority.require_press();
                self.stop_pick();
            }
            // The supervisor, not the hand, watches a pick.
            return;
        }
        let silent = self
            .per_trial
            .last_input
            .is_some_and(|t| self.clock - t > self.config.deadman_s);
        if silent && self.per_trial.hold != Some(HoldReason::Deadman) {
            tracing::warn!(robot = %self.robot, "no operator input: stopping (deadman)");
            self.counts.holds += 1;
            self.per_trial.hold = Some(HoldReason::Deadman);
            self.held_at_ns = now_ns;
            self.authority.require_press();
            self.per_trial.mapping.release();
            // A grant still waiting for the arm, or for its check, goes with the operator.
            self.per_trial.settling = None;
            self.per_trial.checking = None;
        }
    }

    /// Commands the joints where they are, as when the loop stops for good.
    pub(crate) fn halt(&mut self) {
        self.stop_pick();
        self.per_trial.mapping.release();
        self.hold_still();
    }

    /// Commands the joints where they are.
    fn hold_still(&mut self) {
        let close = match &self.per_trial.pick {
            Some(pick) => pick.closed(),
            None => self.per_trial.grip,
        };
        let estopped = self.estop.stopped();
        if let Some(arm) = self.driver.arm() {
            if estopped && arm.halt() {
                return;
            }
            self.per_trial.joints_out.copy_from_slice(arm.joints());
            arm.command(&self.per_trial.joints_out, close);
        }
    }

    /// Sends the driver this tick's joint targets.
    fn command(&mut self, dt: f64) {
        let (Some(arm), Some(servo)) = (self.driver.arm(), self.per_trial.servo.as_mut()) else {
            return;
        };
        let (target, close) = if let Some(pick) = self.per_trial.pick.as_mut() {
            match pick.advance(dt) {
                Some(w) => {
                    self.per_trial.autonomy = Autonomy::Executing {
                        goal: pick.goal(),
                        phase: w.phase,
                    };
                    (Some(w.target), w.close)
                }
                None => {
                    tracing::info!(robot = %self.robot, goal = pick.goal(), "pick done: control back to the operator");
                    self.counts.picks_done += 1;
                    self.per_trial.pick = None;
                    self.per_trial.supervisor = None;
                    self.per_trial.autonomy = Autonomy::Off;
                    // The operator's silence during the pick is no reason to stop now.
                    self.per_trial.last_input = Some(self.clock);
                    (None, false)
                }
            }
        } else if matches!(
            self.per_trial.hold,
            Some(HoldReason::Deadman | HoldReason::SupervisorLost | HoldReason::DriverFault)
        ) || self.authority.awaiting_press()
            // Granted: the arm stops following the hand, comes to rest (an arm with inertia
            // decelerates), and its pick is planned and checked from there.
            || self.per_trial.settling.is_some()
            || self.per_trial.checking.is_some()
        {
            (None, self.per_trial.grip)
        } else {
            (self.per_trial.mapping.advance(dt), self.per_trial.grip)
        };
        let q = arm.joints();
        self.per_trial.joints_out.copy_from_slice(q);
        let Some(target) = target else {
            self.per_trial.stalled = None;
            arm.command(&self.per_trial.joints_out, close);
            return;
        };
        let outcome = servo.step(q, &target, Goal::Pose, dt, &mut self.per_trial.joints_out);
        match &outcome {
            Ok(t) if t.stuck => {
                self.per_trial.stalled.get_or_insert(self.clock);
            }
            _ => self.per_trial.stalled = None,
        }
        let stalled_for = self
            .per_trial
            .stalled
            .map_or(0.0, |since| self.clock - since);
        match outcome {
            // A step within the joints' limits and speeds is safe to take while the target may
            // still come back in reach.
            Ok(_) if stalled_for < STALL_HOLD_S => {
                if self.per_trial.stalled.is_none()
                    && self.per_trial.hold == Some(HoldReason::IkFailed)
                {
                    self.per_trial.hold = None;
                }
            }
            outcome => {
                // Hold the last safe configuration rather than chase an unreachable target.
                self.per_trial.joints_out.copy_from_slice(arm.joints());
                if self.per_trial.hold != Some(HoldReason::IkFailed) {
                    // A hand at the edge of the reach flickers in and out; once a second in the
                    // log is enough, the counter has every one.
                    if self.ik_warned.is_none_or(|t| self.clock - t >= 1.0) {
                        tracing::warn!(robot = %self.robot, ?outcome, "no IK step towards the target: holding");
                        self.ik_warned = Some(self.clock);
                    }
                    self.counts.ik_failures += 1;
                    self.per_trial.hold = Some(HoldReason::IkFailed);
                }
            }
        }
        arm.command(&self.per_trial.joints_out, close);
    }

    /// The path the arm will follow from `now_ns`: the pick's remaining legs while it runs,
    /// the way to the servo's target while the operator drives, nothing otherwise.
    pub fn path(&self, now_ns: u64) -> PlannedPath {
        if let Some(pick) = &self.per_trial.pick {
            return PlannedPath {
                source: PathSource::Pick { goal: pick.goal() },
                segments: pick.remaining(now_ns),
            };
        }
        let driving = !self.estop.stopped()
            && self.per_trial.hold.is_none()
            && !self.authority.awaiting_press()
            && self.per_trial.servo.is_some()
            && self.per_trial.mapping.engaged();
        match self.per_trial.mapping.wanted().filter(|_| driving) {
            Some(wanted) => {
                let start: [f64; 3] = self.per_trial.tool.translation.vector.into();
                let end: [f64; 3] = wanted.translation.vector.into();
                let distance = (0..3)
                    .map(|i| (end[i] - start[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                PlannedPath {
                    source: PathSource::Servo,
                    segments: vec![MinJerk {
                        start,
                        end,
                        // At the target's speed limit, timed as a min-jerk move (peak 1.875×).
                        duration_s: (1.875 * distance / self.config.teleop.max_speed)
                            .min(atmas_proto::minjerk::MAX_DURATION_S),
                        start_ns: now_ns,
                    }],
                }
            }
            None => PlannedPath {
                source: PathSource::Idle,
                segments: Vec::new(),
            },
        }
    }

    /// Teleop command counts.
    pub fn teleop_counts(&self) -> GateCounts {
        self.teleop_counts
    }

    /// Autonomy request counts.
    pub fn request_counts(&self) -> GateCounts {
        self.request_counts
    }

    /// Heartbeat counts.
    pub fn heartbeat_counts(&self) -> GateCounts {
        self.heartbeat_counts
    }

    /// What the controller did.
    pub fn counts(&self) -> ControlCounts {
        self.counts
    }

    /// The driver, for the node to read the arm and its world from.
    pub fn driver(&mut self) -> &mut dyn Driver {
        self.driver.as_mut()
    }

    /// The driver's own counts.
    pub fn driver_counters(&self) -> Vec<atmas_proto::msg::Counter> {
        self.driver.counters()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::replay::{Replay, SHIPPED_REACH};
    use atmas_proto::msg::{Origin, Pose};

    fn controller() -> Controller {
        let replay = Replay::from_csv(SHIPPED_REACH, true).expect("shipped asset");
        Controller::new("r1".into(), Box::new(replay), ControlConfig::default())
    }

    fn origin(session: u64) -> Origin {
        Origin {
            station: "tester".into(),
            session,
        }
    }

    fn teleop(robot: &str, seq: u64) -> TeleopCommand {
        TeleopCommand {
            robot: robot.into(),
            origin: origin(1),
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
            origin: origin(1),
            seq,
            stamp_ns: 0,
            action,
        }
    }

    #[test]
    fn teleop_refuses_other_robots_and_old_sequences_and_reports_the_last() {
        let mut c = controller();
        assert_eq!(c.teleop(&teleop("r1", 5), 0), Ok(()));
        assert_eq!(
            c.teleop(&teleop("r2", 6), 0),
            Err(RefusalReason::WrongRobot)
        );
        assert_eq!(c.teleop(&teleop("r1", 5), 0), Err(RefusalReason::StaleSeq));
        assert_eq!(c.teleop(&teleop("r1", 4), 0), Err(RefusalReason::StaleSeq));
        assert_eq!(c.teleop(&teleop("r1", 9), 0), Ok(()));
        let counts = c.teleop_counts();
        assert_eq!(counts.accepted, 2);
        assert_eq!(counts.refused_for(RefusalReason::WrongRobot), 1);
        assert_eq!(counts.refused_for(RefusalReason::StaleSeq), 2);
        let state = c.tick(0.002, 1);
        assert_eq!(state.teleop_seq, 9);
        assert_eq!(state.refusals.count, 3);
        assert_eq!(
            state.refusals.last,
            Some(CommandRefusal {
                command: CommandKind::Teleop,
                station: "tester".into(),
                seq: 4,
                reason: RefusalReason::StaleSeq,
            })
        );
    }

    #[test]
    fn commands_too_old_or_from_the_future_are_refused() {
        let mut c = controller();
        let now = 10_000_000_000;
        let at = |seq, stamp_ns| TeleopCommand {
            stamp_ns,
            ..teleop("r1", seq)
        };
        assert_eq!(
            c.teleop(&at(1, now - 600_000_000), now),
            Err(RefusalReason::TooOld)
        );
        assert_eq!(
            c.teleop(&at(2, now + 200_000_000), now),
            Err(RefusalReason::FromFuture)
        );
        assert_eq!(c.teleop(&at(3, now - 10_000_000), now), Ok(()));
    }

    #[test]
    fn estop_freezes_the_arm_until_cleared() {
        let mut c = controller();
        // Long ticks, so the replay moves visibly in one.
        c.set_period(0.5);
        let before = c.tick(0.5, 1).ee.position;
        let moving = c.tick(0.5, 1).ee.position;
        assert_ne!(before, moving, "the replay moves");
        c.autonomy(&request(1, AutonomyAction::EStop), 0)
            .expect("admitted");
        let a = c.tick(0.5, 2);
        let b = c.tick(0.5, 3);
        assert_eq!(a.mode, ControlMode::EStop);
        assert_eq!(a.ee.position, moving);
        assert_eq!(b.ee.position, moving);
        let stop = b.estop.expect("the stop in the state").id;
        c.autonomy(&request(2, AutonomyAction::ClearEStop { stop }), 0)
            .expect("admitted");
        let c2 = c.tick(0.5, 4);
        assert_eq!(c2.mode, ControlMode::Replay);
        assert_ne!(c2.ee.position, b.ee.position);
    }

    #[test]
    fn an_estop_is_taken_whatever_its_number_age_or_name() {
        let mut c = controller();
        c.autonomy(&request(50, AutonomyAction::Revoke), 0)
            .expect("admitted");
        let stop = AutonomyRequest {
            robot: "someone-else".into(),
            seq: 1,
            stamp_ns: u64::MAX,
            ..request(1, AutonomyAction::EStop)
        };
        assert!(c.autonomy(&stop, 0).is_ok());
        assert_eq!(c.tick(0.002, 1).mode, ControlMode::EStop);
        assert_eq!(c.counts().estops, 1);
    }

    #[test]
    fn a_grant_on_a_replay_is_refused_with_a_reason() {
        let mut c = controller();
        c.teleop(&teleop("r1", 1), 0).expect("control taken");
        c.autonomy(&request(1, AutonomyAction::Grant), 0)
            .expect("admitted");
        match c.tick(0.002, 1).autonomy {
            Autonomy::Refused { reason } => {
                assert!(matches!(c.grant_refusal(), Some(GrantRefusal::Replay)));
                assert_eq!(reason, GrantRefusal::Replay.to_string());
            }
            other => panic!("expected a refusal, got {other:?}"),
        }
        c.autonomy(&request(2, AutonomyAction::Revoke), 0)
            .expect("admitted");
        assert_eq!(c.tick(0.002, 2).autonomy, Autonomy::Off);
    }

    #[test]
    fn a_long_refusal_reason_is_cut_to_what_a_state_carries() {
        assert_eq!(bounded("short".into()), "short");
        let long = bounded("é".repeat(200));
        assert!(
            long.len() <= MAX_TEXT_LEN && long.ends_with("..."),
            "{long}"
        );
        let mut c = controller();
        c.refuse_grant(GrantRefusal::NotOnShelf {
            item: "x".repeat(1000),
        });
        atmas_proto::wire::encode(&c.tick(0.002, 1)).expect("the state still encodes");
    }

    #[test]
    fn a_late_tick_holds_instead_of_stepping() {
        let mut c = controller();
        c.set_period(0.002);
        let a = c.tick(0.002, 1);
        let b = c.tick(0.150, 2);
        assert_eq!(b.mode, ControlMode::Hold(HoldReason::Overrun));
        assert_eq!(a.ee.position, b.ee.position, "the gap is not applied");
        assert_eq!(c.counts().overruns, 1);
        assert_eq!(c.tick(0.002, 3).mode, ControlMode::Replay, "one tick only");
    }
}
