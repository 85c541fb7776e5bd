//! Every message the nodes exchange.
//!
//! Positions are metres in the robot base frame, quaternions are `[x, y, z, w]`, times are Unix
//! nanoseconds (`*_ns`) or seconds (`*_s`). Each type's `validate` is what [`crate::wire`] runs on
//! both encode and decode.

use serde::{Deserialize, Serialize};

use crate::Error;
use crate::minjerk::MinJerk;
use crate::size::{self, F64, TAG, U32, U64, bytes, seq, varint};
use crate::validate::{
    MAX_ID_LEN, MAX_TEXT_LEN, finite, finite_all, id, max_len, positive, text, unit_interval,
};
use crate::wire::{HEADER_LEN, Message};

/// Identifies one item (goal) on the shelf.
pub type GoalId = u32;

/// Most joints a robot state may carry.
pub const MAX_JOINTS: usize = 32;
/// Most goals a scene, intent or library may carry.
pub const MAX_GOALS: usize = 64;
/// Most obstacles in a scene.
pub const MAX_OBSTACLES: usize = 256;
/// Most samples in a demonstration or a rollout.
pub const MAX_SAMPLES: usize = 100_000;
/// Most basis functions of a DMP.
pub const MAX_BASES: usize = 1_000;
/// Largest camera frame payload, bytes: room for a high-quality JPEG of the largest frame, or
/// raw RGB8 up to about 1920×1440.
pub const MAX_FRAME_BYTES: usize = 8 * 1024 * 1024;
/// Largest camera frame side, pixels.
pub const MAX_FRAME_SIDE: u32 = 4096;
/// Most pixels in a camera frame (3840×2160): the operator's compositor decodes each frame
/// into 3 bytes a pixel and draws on it, so this bounds its buffers at 25 MB.
pub const MAX_FRAME_PIXELS: u64 = 3840 * 2160;
/// Most demonstration ids a motion library lists.
pub const MAX_LIBRARY_DEMOS: usize = MAX_SAMPLES;
/// Most rollout samples of all of a library's primitives together (64 goals of 4000 samples,
/// or fewer goals of more), so that a library is a few MB, not each primitive's bound times
/// the goals.
pub const MAX_LIBRARY_ROLLOUT: usize = 256_000;
/// Most samples of all the demonstrations of one export together.
pub const MAX_EXPORT_SAMPLES: usize = 500_000;
/// Longest refusal reason, bytes: reasons quote the offending input, so they get more room
/// than a name.
pub const MAX_REASON_LEN: usize = 4 * 1024;

// Encoded sizes of the parts messages share, for their `MAX_BYTES`.
const HEADER: usize = HEADER_LEN;
const ID: usize = bytes(MAX_ID_LEN);
const TEXT: usize = bytes(MAX_TEXT_LEN);
const POSE: usize = 7 * F64;
const ORIGIN: usize = ID + U64;
const MINJERK: usize = 7 * F64 + U64;
const CUBOID: usize = 6 * F64;
const TIMED_POINT: usize = 4 * F64;
// Command kind with its action, station, seq, reason.
// CommandKind::Autonomy(ClearEStop { stop }) is its longest.
const COMMAND_REFUSAL: usize = 2 * TAG + U64 + ID + U64 + TAG;

/// Checks a frame of `width` × `height` pixels is one the system handles: each side 1 to
/// [`MAX_FRAME_SIDE`], at most [`MAX_FRAME_PIXELS`] in all.
pub fn check_frame_size(field: &'static str, width: u32, height: u32) -> Result<(), Error> {
    let side_ok = |side: u32| (1..=MAX_FRAME_SIDE).contains(&side);
    if !side_ok(width) || !side_ok(height) {
        return Err(Error::Invalid {
            field,
            reason: format!("{width}×{height} px: each side must be 1..={MAX_FRAME_SIDE}"),
        });
    }
    let pixels = u64::from(width) * u64::from(height);
    if pixels > MAX_FRAME_PIXELS {
        return Err(Error::Invalid {
            field,
            reason: format!("{width}×{height} px is more than {MAX_FRAME_PIXELS} pixels"),
        });
    }
    Ok(())
}
/// Most counters in a health report.
pub const MAX_COUNTERS: usize = 128;
/// Most robots in a registry snapshot.
pub const MAX_ROBOTS: usize = 100_000;

/// A rigid pose: position and unit quaternion `[x, y, z, w]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position, metres.
    pub position: [f64; 3],
    /// Orientation quaternion `[x, y, z, w]`, unit length.
    pub orientation: [f64; 4],
}

impl Pose {
    /// A pose at `position` with no rotation.
    pub const fn at(position: [f64; 3]) -> Self {
        Self {
            position,
            orientation: [0.0, 0.0, 0.0, 1.0],
        }
    }

    /// Checks the pose is finite with a unit quaternion; errors name `field`.
    pub fn validate(&self, field: &'static str) -> Result<(), Error> {
        finite_all(field, &self.position)?;
        finite_all(field, &self.orientation)?;
        let norm = self.orientation.iter().map(|q| q * q).sum::<f64>().sqrt();
        // Loose enough for float32 sources (browsers), tight enough to catch a non-rotation.
        if (norm - 1.0).abs() > 1e-3 {
            return Err(Error::Invalid {
                field,
                reason: format!("orientation quaternion has norm {norm}, not 1"),
            });
        }
        Ok(())
    }
}

/// Who is moving the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ControlMode {
    /// Powered, not moving, waiting for a command.
    Idle,
    /// Replaying a recorded trajectory.
    Replay,
    /// Following the operator's hand.
    Teleop,
    /// Executing a pick on its own (VA).
    Autonomous,
    /// Holding still after a watchdog fired or input was lost.
    Hold(HoldReason),
    /// Emergency-stopped; only an explicit clear releases it.
    EStop,
}

/// Why the arm holds still.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum HoldReason {
    /// No operator input within the deadman timeout.
    Deadman,
    /// The supervising operator's heartbeat was lost during an autonomous pick.
    SupervisorLost,
    /// Inverse kinematics found no safe step towards the target.
    IkFailed,
    /// The control tick started more than two periods late: the arm holds for that tick
    /// rather than apply the whole gap in one step.
    Overrun,
    /// The driver reported a measurement that is not finite, or failed.
    DriverFault,
    /// The control loop missed several deadlines in a row and its watchdog held the arm.
    Watchdog,
    /// The edge could not publish its state: nobody would see the arm move.
    PublishFailed,
}

/// What the simulated world reports with each state; a real robot has none.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WorldReport {
    /// Contact events between robot links and obstacles so far (the paper's collision count).
    pub collisions: u64,
    /// Items in the bin.
    pub in_bin: Vec<GoalId>,
}

/// Stage of an autonomous pick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PickPhase {
    /// Moving to the pre-grasp pose in front of the item.
    Approach,
    /// Closing the gripper on the item.
    Grasp,
    /// Lifting the item and backing out of the shelf.
    Retreat,
    /// Carrying the item to the bin.
    ToBin,
    /// Opening the gripper over the bin.
    Release,
}

/// The autonomy switch as the edge sees it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Autonomy {
    /// The operator is in control.
    Off,
    /// The robot is picking `goal`.
    Executing {
        /// Item being picked.
        goal: GoalId,
        /// Where in the pick it is.
        phase: PickPhase,
    },
    /// The last grant was refused, for this reason.
    Refused {
        /// Shown to the operator.
        reason: String,
    },
}

/// The gripper.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gripper {
    /// Opening, 0 closed to 1 fully open.
    pub opening: f64,
    /// The item held, if any.
    pub holding: Option<GoalId>,
}

/// The robot's state, published by the edge at its control rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotState {
    /// Robot id.
    pub robot: String,
    /// Increases by one per state.
    pub seq: u64,
    /// Time of the measurement, Unix ns.
    pub stamp_ns: u64,
    /// Joint positions (rad or m), base to tip; empty for a driver without joints.
    pub joints: Vec<f64>,
    /// End-effector pose.
    pub ee: Pose,
    /// Gripper state.
    pub gripper: Gripper,
    /// Who is moving the arm.
    pub mode: ControlMode,
    /// The autonomy switch.
    pub autonomy: Autonomy,
    /// Sequence number of the last teleop command the edge accepted (0: none yet).
    pub teleop_seq: u64,
    /// The commands the edge refused.
    pub refusals: Refusals,
    /// The simulated world's counts, when a simulator runs.
    pub world: Option<WorldReport>,
    /// The e-stop holding the robot, while one does.
    pub estop: Option<EStopState>,
    /// The station in control: the only one whose teleop, grants and clears are taken.
    pub control: Option<String>,
}

/// The e-stop that holds a robot: only a clear that names it releases it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct EStopState {
    /// The stop's id, the edge's Unix ns when it was taken, above every earlier stop's: a
    /// clear names it ([`AutonomyAction::ClearEStop`]).
    pub id: u64,
    /// Whether a restarted edge would come up stopped.
    pub latch: LatchState,
}

/// Where an e-stop is kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum LatchState {
    /// In the edge's memory only (no `estop_latch` configured): a restart forgets it.
    Memory,
    /// In the latch file, synced to disk.
    Written,
    /// Not yet or not at all in the latch file (counted as `latch.failed`): a clear is
    /// refused as [`RefusalReason::NotLatched`] until it is.
    NotWritten,
}

/// Which command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CommandKind {
    /// A [`TeleopCommand`].
    Teleop,
    /// An [`AutonomyRequest`] asking for this action.
    Autonomy(AutonomyAction),
    /// A [`Heartbeat`].
    Heartbeat,
}

/// Why the edge refused a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[non_exhaustive]
pub enum RefusalReason {
    /// It names another robot.
    WrongRobot,
    /// Its sequence number is not above the last one accepted from its sender's session.
    StaleSeq,
    /// Its sequence number jumps further ahead of its session's last than any sender could.
    SeqJump,
    /// It is older than the edge accepts (`[edge.control.commands] max_age_ms`).
    TooOld,
    /// Its stamp lies ahead of the edge's clock (`[edge.control.commands] max_ahead_ms`).
    FromFuture,
    /// The hand maps to a target far outside the workspace.
    OutsideWorkspace,
    /// The robot is emergency-stopped: only a clear is taken.
    EStopped,
    /// It was stamped before the robot last held for a watchdog (deadman, lost supervisor):
    /// a command delayed across a network cut must not move the arm after the stop.
    BeforeHold,
    /// A clear that names no stop, or not the one that holds the robot now: it was meant for
    /// an earlier stop.
    StaleClear,
    /// Another station is in control ([`RobotState::control`]).
    NotInControl,
    /// After a stop or a watchdog hold, the clutch must be released and pressed again first.
    AwaitPress,
    /// The stop is not in the latch file yet: a clear now could be undone by a restart that
    /// forgets it, so it waits until the stop is written.
    NotLatched,
}

impl RefusalReason {
    /// Every reason, for counters.
    pub const ALL: [RefusalReason; 12] = [
        RefusalReason::WrongRobot,
        RefusalReason::StaleSeq,
        RefusalReason::SeqJump,
        RefusalReason::TooOld,
        RefusalReason::FromFuture,
        RefusalReason::OutsideWorkspace,
        RefusalReason::EStopped,
        RefusalReason::BeforeHold,
        RefusalReason::StaleClear,
        RefusalReason::NotInControl,
        RefusalReason::AwaitPress,
        RefusalReason::NotLatched,
    ];

    /// Snake-case name, as in counters.
    pub const fn as_str(self) -> &'static str {
        match self {
            RefusalReason::WrongRobot => "wrong_robot",
            RefusalReason::StaleSeq => "stale_seq",
            RefusalReason::SeqJump => "seq_jump",
            RefusalReason::TooOld => "too_old",
            RefusalReason::FromFuture => "from_future",
            RefusalReason::OutsideWorkspace => "outside_workspace",
            RefusalReason::EStopped => "estopped",
            RefusalReason::BeforeHold => "before_hold",
            RefusalReason::StaleClear => "stale_clear",
            RefusalReason::NotInControl => "not_in_control",
            RefusalReason::AwaitPress => "await_press",
            RefusalReason::NotLatched => "not_latched",
        }
    }
}

/// One refused command, as the operator is shown it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CommandRefusal {
    /// What was refused.
    pub command: CommandKind,
    /// The station that sent it.
    pub station: String,
    /// Its sequence number.
    pub seq: u64,
    /// Why.
    pub reason: RefusalReason,
}

/// The commands an edge refused since it started.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Refusals {
    /// How many.
    pub count: u64,
    /// The latest.
    pub last: Option<CommandRefusal>,
}

/// Who sent a command: a station and one run of it.
///
/// Each run of a station draws a random `session`; its sequence numbers start at 1 and rise by
/// one per command. The edge tracks sequences per origin, so one sender's numbers, however
/// wrong, never block another's.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Origin {
    /// Station id.
    pub station: String,
    /// Random nonce of this run of the station.
    pub session: u64,
}

impl Origin {
    /// An origin for `station` with a fresh random session.
    pub fn new(station: &str) -> Self {
        Self {
            station: station.to_owned(),
            session: rand::random(),
        }
    }
}

impl Message for RobotState {
    const KIND: u8 = 1;
    const NAME: &'static str = "RobotState";
    const MAX_BYTES: usize = HEADER
        + ID
        + 2 * U64
        + seq(MAX_JOINTS, F64)
        + POSE
        + F64
        + TAG
        + U32
        // ControlMode: Hold carries its reason's tag.
        + 2 * TAG
        // Autonomy: Refused's reason is the longest variant.
        + TAG
        + size::max(U32 + TAG, TEXT)
        + U64
        + U64
        + TAG
        + COMMAND_REFUSAL
        + TAG
        + U64
        + seq(MAX_GOALS, U32)
        // The e-stop and the station in control.
        + TAG
        + U64
        + TAG
        + TAG
        + ID;
    fn validate(&self) -> Result<(), Error> {
        id("robot", &self.robot)?;
        if let Some(station) = &self.control {
            id("control", station)?;
        }
        if let Some(last) = &self.refusals.last {
            id("refusals.last.station", &last.station)?;
        }
        max_len("joints", self.joints.len(), MAX_JOINTS)?;
        finite_all("joints", &self.joints)?;
        self.ee.validate("ee")?;
        unit_interval("gripper.opening", self.gripper.opening)?;
        if let Autonomy::Refused { reason } = &self.autonomy {
            text("autonomy.reason", reason)?;
        }
        if let Some(world) = &self.world {
            max_len("world.in_bin", world.in_bin.len(), MAX_GOALS)?;
        }
        Ok(())
    }
}

/// The operator's hand, sent to the edge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeleopCommand {
    /// Robot the command is for.
    pub robot: String,
    /// Who sent it.
    pub origin: Origin,
    /// From 1, strictly increasing per origin; older ones are refused.
    pub seq: u64,
    /// Time the hand pose was sampled, Unix ns.
    pub stamp_ns: u64,
    /// Hand pose in the operator's tracking frame.
    pub hand: Pose,
    /// Clutch / enable: the arm follows relative hand motion only while held.
    pub clutch: bool,
    /// Close the gripper (held) or open it (released).
    pub grip: bool,
    /// How old the operator's displayed camera view was when this command was sent, ms
    /// (capture to display); 0 when the input has no view to measure, such as a script. The
    /// edge slows the arm when it passes its limit: the operator is steering by an old picture.
    pub view_age_ms: u32,
}

impl Message for TeleopCommand {
    const KIND: u8 = 2;
    const NAME: &'static str = "TeleopCommand";
    const FROM_STATION: bool = true;
    const MAX_BYTES: usize = HEADER + ID + ORIGIN + 2 * U64 + POSE + 2 * TAG + U32;
    fn validate(&self) -> Result<(), Error> {
        id("robot", &self.robot)?;
        id("origin.station", &self.origin.station)?;
        self.hand.validate("hand")
    }

    fn station(&self) -> Option<&str> {
        Some(&self.origin.station)
    }
}

/// What the operator asks of the autonomy switch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum AutonomyAction {
    /// Hand control to the robot (VA).
    Grant,
    /// Take control back.
    Revoke,
    /// Stop everything now.
    EStop,
    /// Release the emergency stop `stop` ([`EStopState::id`]); refused as
    /// [`RefusalReason::StaleClear`] if another stop holds the robot now.
    ClearEStop {
        /// The id of the stop cleared, as the robot's state shows it.
        stop: u64,
    },
    /// Give up control of the robot: another station may take it with a clutch press.
    Release,
}

/// A request to the autonomy switch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AutonomyRequest {
    /// Robot the request is for.
    pub robot: String,
    /// Who sent it.
    pub origin: Origin,
    /// Strictly increasing per origin among its autonomy requests (a station may number them
    /// in one sequence with its teleop commands). An e-stop is taken whatever its number.
    pub seq: u64,
    /// Time of the request, Unix ns.
    pub stamp_ns: u64,
    /// What is asked.
    pub action: AutonomyAction,
}

impl Message for AutonomyRequest {
    const KIND: u8 = 3;
    const NAME: &'static str = "AutonomyRequest";
    const FROM_STATION: bool = true;
    const MAX_BYTES: usize = HEADER + ID + ORIGIN + 2 * U64 + TAG + U64;
    fn validate(&self) -> Result<(), Error> {
        id("robot", &self.robot)?;
        id("origin.station", &self.origin.station)
    }

    fn station(&self) -> Option<&str> {
        Some(&self.origin.station)
    }
}

/// A station's sign that its operator is there, sent a few times a second whether or not
/// they drive: while the robot picks on its own, losing the supervising station's heartbeat
/// holds the arm.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Heartbeat {
    /// Robot supervised.
    pub robot: String,
    /// Who sent it.
    pub origin: Origin,
    /// From 1, strictly increasing per origin (its own sequence, apart from commands').
    pub seq: u64,
    /// When it was sent, Unix ns.
    pub stamp_ns: u64,
}

impl Message for Heartbeat {
    const KIND: u8 = 24;
    const NAME: &'static str = "Heartbeat";
    const FROM_STATION: bool = true;
    const MAX_BYTES: usize = HEADER + ID + ORIGIN + 2 * U64;
    fn validate(&self) -> Result<(), Error> {
        id("robot", &self.robot)?;
        id("origin.station", &self.origin.station)
    }

    fn station(&self) -> Option<&str> {
        Some(&self.origin.station)
    }
}

/// Most segments in an [`EdgePath`].
pub const MAX_PATH_SEGMENTS: usize = 16;

/// What the edge is moving the tool along.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PathSource {
    /// The remaining legs of the autonomous pick of this goal.
    Pick {
        /// Item picked.
        goal: GoalId,
    },
    /// The servo's target: where the operator's hand has the tool go.
    Servo,
    /// Nothing: the arm holds or waits.
    Idle,
}

/// The path the edge will move the tool along from now, published by the edge: the path
/// executed, as opposed to the cloud's [`Plan`], which is guidance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EdgePath {
    /// Robot moving.
    pub robot: String,
    /// Increases by one per path published.
    pub seq: u64,
    /// When it was computed, Unix ns.
    pub stamp_ns: u64,
    /// Whose path it is.
    pub source: PathSource,
    /// Consecutive segments, the one under way first; empty for [`PathSource::Idle`].
    pub segments: Vec<MinJerk>,
}

impl Message for EdgePath {
    const KIND: u8 = 25;
    const NAME: &'static str = "EdgePath";
    const MAX_BYTES: usize = HEADER + ID + 2 * U64 + TAG + U32 + seq(MAX_PATH_SEGMENTS, MINJERK);
    fn validate(&self) -> Result<(), Error> {
        id("robot", &self.robot)?;
        max_len("segments", self.segments.len(), MAX_PATH_SEGMENTS)?;
        self.segments.iter().try_for_each(MinJerk::validate)
    }
}

/// The belief in one goal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GoalBelief {
    /// The goal.
    pub goal: GoalId,
    /// Posterior probability.
    pub probability: f64,
    /// User cost of the last window (paper eq. 6).
    pub cost: f64,
}

/// The cloud's inference for one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IntentUpdate {
    /// Robot inferred about.
    pub robot: String,
    /// Increases by one per update for this robot.
    pub seq: u64,
    /// Sequence number of the robot state this update used last.
    pub state_seq: u64,
    /// Stamp of that robot state, Unix ns (for latency).
    pub state_stamp_ns: u64,
    /// Motion-library version used.
    pub library_version: u64,
    /// Posterior per goal; probabilities sum to 1.
    pub beliefs: Vec<GoalBelief>,
    /// The most probable goal, if there is one.
    pub predicted: Option<GoalId>,
    /// Probability of the predicted goal.
    pub confidence: f64,
}

impl Message for IntentUpdate {
    const KIND: u8 = 4;
    const NAME: &'static str = "IntentUpdate";
    const MAX_BYTES: usize =
        HEADER + ID + 4 * U64 + seq(MAX_GOALS, U32 + 2 * F64) + TAG + U32 + F64;
    fn validate(&self) -> Result<(), Error> {
        id("robot", &self.robot)?;
        max_len("beliefs", self.beliefs.len(), MAX_GOALS)?;
        for b in &self.beliefs {
            unit_interval("beliefs.probability", b.probability)?;
            finite("beliefs.cost", b.cost)?;
        }
        unit_interval("confidence", self.confidence)
    }
}

/// The assistive plan: a minimum-jerk segment to the predicted goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// Robot planned for.
    pub robot: String,
    /// Increases by one per plan for this robot.
    pub seq: u64,
    /// Goal the plan leads to.
    pub goal: GoalId,
    /// Motion-library version the prediction used.
    pub library_version: u64,
    /// The segment.
    pub segment: MinJerk,
}

impl Message for Plan {
    const KIND: u8 = 5;
    const NAME: &'static str = "Plan";
    const MAX_BYTES: usize = HEADER + ID + U64 + U32 + U64 + MINJERK;
    fn validate(&self) -> Result<(), Error> {
        id("robot", &self.robot)?;
        self.segment.validate()
    }
}

/// An axis-aligned box in the robot base frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cuboid {
    /// Centre, metres.
    pub center: [f64; 3],
    /// Half the size along x, y, z, metres.
    pub half_extents: [f64; 3],
}

impl Cuboid {
    fn validate(&self, field: &'static str) -> Result<(), Error> {
        finite_all(field, &self.center)?;
        self.half_extents
            .iter()
            .try_for_each(|&h| positive(field, h))
    }
}

/// An item on the shelf the operator may reach for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Goal {
    /// Goal id.
    pub id: GoalId,
    /// Human name ("box", "bottle", ...).
    pub name: String,
    /// Pose of the item's centre.
    pub pose: Pose,
    /// Bounding-box size, metres.
    pub size: [f64; 3],
}

/// A calibrated pinhole stereo pair.
///
/// The left camera's optical frame (x right, y down, z forward) sits at `pose` in the robot base
/// frame; the right camera is `baseline_m` along the left camera's x axis. Both share intrinsics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StereoCamera {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Distance between the two optical centres, metres.
    pub baseline_m: f64,
    /// Left optical frame in the robot base frame.
    pub pose: Pose,
}

impl StereoCamera {
    /// Checks it is a camera the receivers take: a frame size within bounds, positive focal
    /// lengths and baseline, a finite principal point, a valid pose; errors name the field
    /// (`camera.*`).
    pub fn validate(&self) -> Result<(), Error> {
        check_frame_size("camera.width", self.width, self.height)?;
        positive("camera.fx", self.fx)?;
        positive("camera.fy", self.fy)?;
        finite("camera.cx", self.cx)?;
        finite("camera.cy", self.cy)?;
        positive("camera.baseline_m", self.baseline_m)?;
        self.pose.validate("camera.pose")
    }
}

/// The world the robot works in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Robot whose world this is.
    pub robot: String,
    /// The items.
    pub goals: Vec<Goal>,
    /// Shelf boards and side walls.
    pub shelf: Vec<Cuboid>,
    /// The bin items are dropped into.
    pub bin: Cuboid,
    /// The stereo camera watching the shelf.
    pub camera: StereoCamera,
}

impl Message for Scene {
    const KIND: u8 = 6;
    const NAME: &'static str = "Scene";
    const MAX_BYTES: usize = HEADER
        + ID
        + seq(MAX_GOALS, U32 + TEXT + POSE + 3 * F64)
        + seq(MAX_OBSTACLES, CUBOID)
        + CUBOID
        + 2 * U32
        + 5 * F64
        + POSE;
    fn validate(&self) -> Result<(), Error> {
        id("robot", &self.robot)?;
        max_len("goals", self.goals.len(), MAX_GOALS)?;
        for g in &self.goals {
            text("goals.name", &g.name)?;
            g.pose.validate("goals.pose")?;
            g.size.iter().try_for_each(|&s| positive("goals.size", s))?;
        }
        max_len("shelf", self.shelf.len(), MAX_OBSTACLES)?;
        self.shelf.iter().try_for_each(|c| c.validate("shelf"))?;
        self.bin.validate("bin")?;
        self.camera.validate()
    }
}

/// Which eye of the stereo pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Eye {
    /// Left camera (the reference of the calibration).
    Left,
    /// Right camera.
    Right,
}

impl Eye {
    /// 0 for the left eye, 1 for the right: where it goes in a pair.
    pub const fn index(self) -> usize {
        match self {
            Eye::Left => 0,
            Eye::Right => 1,
        }
    }
}

/// How a frame's bytes are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Encoding {
    /// A baseline JPEG file.
    Jpeg,
    /// Raw 8-bit RGB, row-major, no padding.
    Rgb8,
}

/// One image from one eye.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraFrame {
    /// Robot whose camera this is.
    pub robot: String,
    /// Which eye.
    pub eye: Eye,
    /// Increases by one per frame pair; both eyes of a pair share it.
    pub seq: u64,
    /// Capture time, Unix ns.
    pub stamp_ns: u64,
    /// Encoding of `data`.
    pub encoding: Encoding,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// The image.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

impl Message for CameraFrame {
    const KIND: u8 = 7;
    const NAME: &'static str = "CameraFrame";
    const MAX_BYTES: usize = HEADER + ID + TAG + 2 * U64 + TAG + 2 * U32 + bytes(MAX_FRAME_BYTES);
    fn validate(&self) -> Result<(), Error> {
        id("robot", &self.robot)?;
        check_frame_size("width", self.width, self.height)?;
        max_len("data", self.data.len(), MAX_FRAME_BYTES)?;
        if self.encoding == Encoding::Rgb8 {
            let expected = self.width as usize * self.height as usize * 3;
            if self.data.len() != expected {
                return Err(Error::Invalid {
                    field: "data",
                    reason: format!("{} bytes of RGB8, expected {expected}", self.data.len()),
                });
            }
        }
        Ok(())
    }
}

/// One timed 3-D sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimedPoint {
    /// Time since the demonstration began, seconds.
    pub t: f64,
    /// Position, metres.
    pub p: [f64; 3],
}

/// A human demonstration of a reach to one goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Demonstration {
    /// Unique id, chosen by the submitter.
    pub id: String,
    /// Goal reached.
    pub goal: GoalId,
    /// Who demonstrated.
    pub operator: String,
    /// The end-effector path.
    pub samples: Vec<TimedPoint>,
}

impl Message for Demonstration {
    const KIND: u8 = 8;
    const NAME: &'static str = "Demonstration";
    const MAX_BYTES: usize = HEADER + ID + U32 + ID + seq(MAX_SAMPLES, TIMED_POINT);
    fn validate(&self) -> Result<(), Error> {
        id("id", &self.id)?;
        id("operator", &self.operator)?;
        max_len("samples", self.samples.len(), MAX_SAMPLES)?;
        for s in &self.samples {
            finite("samples.t", s.t)?;
            finite_all("samples.p", &s.p)?;
        }
        Ok(())
    }
}

/// Shape of the DMP basis functions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Basis {
    /// Gaussian radial basis functions.
    Gaussian,
    /// Compactly supported Wendland functions.
    Wendland,
}

/// Parameters of one learned 3-D DMP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DmpParams {
    /// Spring constant K.
    pub k: f64,
    /// Damping D.
    pub d: f64,
    /// Canonical decay α.
    pub alpha: f64,
    /// Time scale τ, seconds.
    pub tau: f64,
    /// Basis shape.
    pub basis: Basis,
    /// Basis centres in phase s.
    pub centers: Vec<f64>,
    /// Basis widths.
    pub widths: Vec<f64>,
    /// Weights per basis, per dimension.
    pub weights: Vec<[f64; 3]>,
    /// Start the DMP was learned with.
    pub x0: [f64; 3],
    /// Goal the DMP was learned with.
    pub goal: [f64; 3],
}

/// The learned motion for one goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalPrimitive {
    /// The goal.
    pub goal: GoalId,
    /// Its DMP.
    pub dmp: DmpParams,
    /// Its rollout from `dmp.x0` to `dmp.goal` (`y_dmp(g)` of the paper).
    pub rollout: Vec<[f64; 3]>,
}

/// One version of the motion library.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionLibrary {
    /// Task the library is for.
    pub task: String,
    /// Monotonic version number.
    pub version: u64,
    /// When it was learned, Unix ns.
    pub created_ns: u64,
    /// Ids of the demonstrations it was learned from.
    pub demos: Vec<String>,
    /// One primitive per goal.
    pub primitives: Vec<GoalPrimitive>,
}

impl Message for MotionLibrary {
    const KIND: u8 = 9;
    const NAME: &'static str = "MotionLibrary";
    const MAX_BYTES: usize = HEADER
        + ID
        + 2 * U64
        + seq(MAX_LIBRARY_DEMOS, ID)
        + varint(MAX_GOALS as u64)
        + MAX_GOALS
            * (U32
                + 4 * F64
                + TAG
                + 2 * seq(MAX_BASES, F64)
                + seq(MAX_BASES, 3 * F64)
                + 6 * F64
                + varint(MAX_SAMPLES as u64))
        // The rollouts' samples are bounded together, not per primitive.
        + MAX_LIBRARY_ROLLOUT * 3 * F64;
    fn validate(&self) -> Result<(), Error> {
        id("task", &self.task)?;
        max_len("demos", self.demos.len(), MAX_LIBRARY_DEMOS)?;
        self.demos.iter().try_for_each(|d| id("demos", d))?;
        max_len("primitives", self.primitives.len(), MAX_GOALS)?;
        let rollout: usize = self.primitives.iter().map(|p| p.rollout.len()).sum();
        max_len("primitives.rollout", rollout, MAX_LIBRARY_ROLLOUT)?;
        for p in &self.primitives {
            let dmp = &p.dmp;
            positive("dmp.k", dmp.k)?;
            positive("dmp.d", dmp.d)?;
            positive("dmp.alpha", dmp.alpha)?;
            positive("dmp.tau", dmp.tau)?;
            max_len("dmp.centers", dmp.centers.len(), MAX_BASES)?;
            if dmp.widths.len() != dmp.centers.len() || dmp.weights.len() != dmp.centers.len() {
                return Err(Error::Invalid {
                    field: "dmp.weights",
                    reason: "centres, widths and weights differ in count".into(),
                });
            }
            finite_all("dmp.centers", &dmp.centers)?;
            finite_all("dmp.widths", &dmp.widths)?;
            dmp.weights
                .iter()
                .try_for_each(|w| finite_all("dmp.weights", w))?;
            finite_all("dmp.x0", &dmp.x0)?;
            finite_all("dmp.goal", &dmp.goal)?;
            max_len("rollout", p.rollout.len(), MAX_SAMPLES)?;
            p.rollout
                .iter()
                .try_for_each(|y| finite_all("rollout", y))?;
        }
        Ok(())
    }
}

/// Which node a health report comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum NodeKind {
    /// Robot side.
    Edge,
    /// Operator side.
    Operator,
    /// Server side.
    Cloud,
}

impl NodeKind {
    /// Lower-case name, as used in key expressions.
    pub const fn as_str(self) -> &'static str {
        match self {
            NodeKind::Edge => "edge",
            NodeKind::Operator => "operator",
            NodeKind::Cloud => "cloud",
        }
    }
}

/// One named count.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counter {
    /// Name, e.g. `teleop.rejected.stale_seq`.
    pub name: String,
    /// Value since the node started.
    pub value: u64,
}

/// A node's periodic report of itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeHealth {
    /// Node kind.
    pub kind: NodeKind,
    /// Node id (the robot id for an edge).
    pub id: String,
    /// Report time, Unix ns.
    pub stamp_ns: u64,
    /// Seconds since the node started.
    pub uptime_s: f64,
    /// Its counters.
    pub counters: Vec<Counter>,
}

impl NodeHealth {
    /// The value of counter `name`, 0 when absent.
    pub fn counter(&self, name: &str) -> u64 {
        self.counters
            .iter()
            .find(|c| c.name == name)
            .map_or(0, |c| c.value)
    }

    /// The sum of every counter whose name starts with `prefix`.
    pub fn counter_sum(&self, prefix: &str) -> u64 {
        self.counters
            .iter()
            .filter(|c| c.name.starts_with(prefix))
            .map(|c| c.value)
            .sum()
    }
}

impl Message for NodeHealth {
    const KIND: u8 = 10;
    const NAME: &'static str = "NodeHealth";
    const MAX_BYTES: usize = HEADER + TAG + ID + U64 + F64 + seq(MAX_COUNTERS, TEXT + U64);
    fn validate(&self) -> Result<(), Error> {
        id("id", &self.id)?;
        finite("uptime_s", self.uptime_s)?;
        max_len("counters", self.counters.len(), MAX_COUNTERS)?;
        self.counters
            .iter()
            .try_for_each(|c| text("counters.name", &c.name))
    }
}

/// The error reply of a queryable: why the request was refused.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Refusal {
    /// Human-readable reason.
    pub reason: String,
}

impl Message for Refusal {
    const KIND: u8 = 11;
    const NAME: &'static str = "Refusal";
    const MAX_BYTES: usize = HEADER + bytes(MAX_REASON_LEN);
    fn validate(&self) -> Result<(), Error> {
        max_len("reason", self.reason.len(), MAX_REASON_LEN)
    }
}

/// Asks the cloud which robots it serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RegistryRequest {}

impl Message for RegistryRequest {
    const KIND: u8 = 12;
    const NAME: &'static str = "RegistryRequest";
    const MAX_BYTES: usize = HEADER;
    fn validate(&self) -> Result<(), Error> {
        Ok(())
    }
}

/// What the cloud knows of one robot.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RobotEntry {
    /// Robot id.
    pub robot: String,
    /// States received from it.
    pub states: u64,
    /// Sequence number of its latest state (0: none yet).
    pub last_seq: u64,
}

/// The cloud's registry: the robots whose liveliness token is present.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RegistrySnapshot {
    /// One entry per robot, sorted by id.
    pub robots: Vec<RobotEntry>,
}

impl RegistrySnapshot {
    /// The entry for `robot`, if registered.
    pub fn get(&self, robot: &str) -> Option<&RobotEntry> {
        self.robots.iter().find(|r| r.robot == robot)
    }
}

impl Message for RegistrySnapshot {
    const KIND: u8 = 13;
    const NAME: &'static str = "RegistrySnapshot";
    const MAX_BYTES: usize = HEADER + seq(MAX_ROBOTS, ID + 2 * U64);
    fn validate(&self) -> Result<(), Error> {
        max_len("robots", self.robots.len(), MAX_ROBOTS)?;
        self.robots
            .iter()
            .try_for_each(|r| id("robots.robot", &r.robot))
    }
}

/// The cloud's acknowledgement that a demonstration is durably stored.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DemoReceipt {
    /// The demonstration's id.
    pub id: String,
    /// Demonstrations stored for its goal, this one included.
    pub stored_for_goal: u64,
}

impl Message for DemoReceipt {
    const KIND: u8 = 14;
    const NAME: &'static str = "DemoReceipt";
    const MAX_BYTES: usize = HEADER + ID + U64;
    fn validate(&self) -> Result<(), Error> {
        id("id", &self.id)
    }
}

/// Asks for a motion-library version: the current one, or a given one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LibraryRequest {
    /// `None` for the current version.
    pub version: Option<u64>,
}

impl Message for LibraryRequest {
    const KIND: u8 = 15;
    const NAME: &'static str = "LibraryRequest";
    const MAX_BYTES: usize = HEADER + TAG + U64;
    fn validate(&self) -> Result<(), Error> {
        Ok(())
    }
}

/// Asks an edge for its scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SceneRequest {}

impl Message for SceneRequest {
    const KIND: u8 = 16;
    const NAME: &'static str = "SceneRequest";
    const MAX_BYTES: usize = HEADER;
    fn validate(&self) -> Result<(), Error> {
        Ok(())
    }
}

/// Lists the library's versions, after making `rollback` current if given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct VersionsRequest {
    /// A stored version to make current again.
    pub rollback: Option<u64>,
}

impl Message for VersionsRequest {
    const KIND: u8 = 17;
    const NAME: &'static str = "VersionsRequest";
    const MAX_BYTES: usize = HEADER + TAG + U64;
    fn validate(&self) -> Result<(), Error> {
        Ok(())
    }
}

/// One stored library version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LibraryVersion {
    /// Version number.
    pub version: u64,
    /// When it was learned, Unix ns.
    pub created_ns: u64,
    /// Demonstrations it was learned from.
    pub demos: u64,
}

/// The library's versions.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LibraryVersions {
    /// The current version, if any.
    pub current: Option<u64>,
    /// Every stored version, oldest first.
    pub versions: Vec<LibraryVersion>,
}

impl Message for LibraryVersions {
    const KIND: u8 = 18;
    const NAME: &'static str = "LibraryVersions";
    const MAX_BYTES: usize = HEADER + TAG + U64 + seq(MAX_SAMPLES, 3 * U64);
    fn validate(&self) -> Result<(), Error> {
        max_len("versions", self.versions.len(), MAX_SAMPLES)
    }
}

/// Asks for every stored demonstration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ExportRequest {}

impl Message for ExportRequest {
    const KIND: u8 = 19;
    const NAME: &'static str = "ExportRequest";
    const MAX_BYTES: usize = HEADER;
    fn validate(&self) -> Result<(), Error> {
        Ok(())
    }
}

/// Most demonstrations in one export.
pub const MAX_EXPORT: usize = 10_000;

/// Stored demonstrations.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DemoSet {
    /// The demonstrations, by id.
    pub demos: Vec<Demonstration>,
}

impl Message for DemoSet {
    const KIND: u8 = 20;
    const NAME: &'static str = "DemoSet";
    const MAX_BYTES: usize = HEADER
        + varint(MAX_EXPORT as u64)
        + MAX_EXPORT * (ID + U32 + ID + varint(MAX_SAMPLES as u64))
        // The demonstrations' samples are bounded together, not per demonstration.
        + MAX_EXPORT_SAMPLES * TIMED_POINT;
    fn validate(&self) -> Result<(), Error> {
        max_len("demos", self.demos.len(), MAX_EXPORT)?;
        let samples: usize = self.demos.iter().map(|d| d.samples.len()).sum();
        max_len("demos.samples", samples, MAX_EXPORT_SAMPLES)?;
        self.demos.iter().try_for_each(Message::validate)
    }
}

/// The three methods of the paper's study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Teleoperation without markers.
    Ftw,
    /// Teleoperation with AR markers.
    Ftm,
    /// Markers plus the autonomy switch (Variable Autonomy).
    Va,
}

impl Method {
    /// Every method, in the paper's order.
    pub const ALL: [Method; 3] = [Method::Ftw, Method::Ftm, Method::Va];

    /// The lower-case name used on command lines and in configs.
    pub const fn as_str(self) -> &'static str {
        match self {
            Method::Ftw => "ftw",
            Method::Ftm => "ftm",
            Method::Va => "va",
        }
    }

    /// Whether the operator sees the AR markers.
    pub const fn shows_markers(self) -> bool {
        !matches!(self, Method::Ftw)
    }

    /// Whether the operator may hand control to the robot.
    pub const fn may_switch(self) -> bool {
        matches!(self, Method::Va)
    }
}

impl std::str::FromStr for Method {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        Method::ALL
            .into_iter()
            .find(|m| m.as_str().eq_ignore_ascii_case(s))
            .ok_or_else(|| Error::Invalid {
                field: "method",
                reason: format!("{s:?} is not one of ftw, ftm, va"),
            })
    }
}

/// Asks the edge to start a new trial: the world as it was at start, the arm at its ready
/// pose, the gripper open, no pick running.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ResetRequest {
    /// Robot to reset.
    pub robot: String,
}

impl Message for ResetRequest {
    const KIND: u8 = 21;
    const NAME: &'static str = "ResetRequest";
    const MAX_BYTES: usize = HEADER + ID;
    fn validate(&self) -> Result<(), Error> {
        id("robot", &self.robot)
    }
}

/// The edge's answer to a reset: the new trial's world is in place.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ResetDone {
    /// Robot reset.
    pub robot: String,
    /// The first state published from the new world has a sequence number above this.
    pub state_seq: u64,
}

impl Message for ResetDone {
    const KIND: u8 = 22;
    const NAME: &'static str = "ResetDone";
    const MAX_BYTES: usize = HEADER + ID + U64;
    fn validate(&self) -> Result<(), Error> {
        id("robot", &self.robot)
    }
}

/// The outcome of one study trial, published by the operator that ran it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialResult {
    /// Operator station that ran the trial.
    pub operator: String,
    /// Robot used.
    pub robot: String,
    /// Trial number in this run, from 1.
    pub trial: u32,
    /// Method of the trial.
    pub method: Method,
    /// Item to be picked.
    pub target: GoalId,
    /// Its name.
    pub target_name: String,
    /// From the first command to the item in the bin (or the time limit), s.
    pub duration_s: f64,
    /// Contact events during the trial.
    pub collisions: u64,
    /// The target ended in the bin within the time limit.
    pub success: bool,
    /// Whether the cloud predicted the target when the reach was half done; `None` when no
    /// prediction had arrived by then.
    pub predicted_at_half: Option<bool>,
    /// The operator first reached for another item.
    pub changed_mind: bool,
    /// The robot finished the pick on its own (VA).
    pub autonomous: bool,
    /// The participant's answers to the trial's questions; `None` until they are given (a
    /// person's trial is published again once they are) or when none are asked.
    pub answers: Option<Likert>,
}

impl Message for TrialResult {
    const KIND: u8 = 23;
    const NAME: &'static str = "TrialResult";
    const MAX_BYTES: usize =
        HEADER + 2 * ID + 2 * U32 + TAG + TEXT + F64 + U64 + 5 * TAG + TAG + Likert::BYTES;
    fn validate(&self) -> Result<(), Error> {
        id("operator", &self.operator)?;
        id("robot", &self.robot)?;
        text("target_name", &self.target_name)?;
        finite("duration_s", self.duration_s)?;
        self.answers.as_ref().map_or(Ok(()), Likert::validate)
    }
}

/// A participant's answers after a trial, each on the 7-point scale from 1 (strongly disagree)
/// to 7 (strongly agree); the statements are the README's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Likert {
    /// "I thought the system was easy to use" (usability).
    pub q1: u8,
    /// "I felt in control of the robot while using the system" (feeling of control).
    pub q2: u8,
    /// "The system was responsive to my commands" (responsiveness).
    pub q3: u8,
}

impl Likert {
    /// The scale's points.
    pub const SCALE: std::ops::RangeInclusive<u8> = 1..=7;
    const BYTES: usize = 3;

    /// Checks that every answer is a point of the scale, naming the first that is not.
    pub fn validate(&self) -> Result<(), Error> {
        for (field, value) in [("q1", self.q1), ("q2", self.q2), ("q3", self.q3)] {
            if !Self::SCALE.contains(&value) {
                return Err(Error::Invalid {
                    field,
                    reason: format!("{value} is not a point of the 7-point scale"),
                });
            }
        }
        Ok(())
    }
}

/// A study trial begins on a robot: the station's study harness says so once the robot's
/// world is reset, and the cloud starts that robot's predictor afresh and keeps the trial's
/// trace until its [`TrialResult`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrialStart {
    /// Robot of the trial.
    pub robot: String,
    /// Operator station that runs it.
    pub operator: String,
    /// Trial number in this run, from 1.
    pub trial: u32,
    /// Method of the trial.
    pub method: Method,
    /// Item to be picked.
    pub target: GoalId,
    /// The reset's state sequence number: the robot's states after it are of this trial.
    pub reset_seq: u64,
    /// When the trial started, Unix ns.
    pub stamp_ns: u64,
}

impl Message for TrialStart {
    const KIND: u8 = 26;
    const NAME: &'static str = "TrialStart";
    const MAX_BYTES: usize = HEADER + 2 * ID + 2 * U32 + TAG + 2 * U64;
    fn validate(&self) -> Result<(), Error> {
        id("robot", &self.robot)?;
        id("operator", &self.operator)
    }
}

/// Most inference steps in a [`TrialTrace`]: a minute of the sliding predictor at 100 Hz.
pub const MAX_TRACE_STEPS: usize = 6_000;
/// Most values (steps × goals) in each of a [`TrialTrace`]'s series.
pub const MAX_TRACE_VALUES: usize = 24_000;

/// One inference step of a trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceStep {
    /// Since the trial's start on the cloud's clock, s.
    pub t_s: f64,
    /// The posterior of each goal, in the trace's goal order.
    pub probability: Vec<f64>,
    /// Each goal's user cost (eq. 6) summed over the trial's steps so far.
    pub cumulative_cost: Vec<f64>,
}

/// A trial's belief over time, as the cloud inferred it step by step (the data of the paper's
/// Figs. 4–7), published when the trial's [`TrialResult`] arrives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialTrace {
    /// Robot of the trial.
    pub robot: String,
    /// Operator station that ran it.
    pub operator: String,
    /// Trial number in that station's run.
    pub trial: u32,
    /// Library version the steps were inferred with first.
    pub library_version: u64,
    /// The goals, in the order of each step's values.
    pub goals: Vec<GoalId>,
    /// The steps, in time order.
    pub steps: Vec<TraceStep>,
    /// Steps beyond the bounds ([`MAX_TRACE_STEPS`], [`MAX_TRACE_VALUES`]), not kept.
    pub dropped: u64,
}

impl Message for TrialTrace {
    const KIND: u8 = 27;
    const NAME: &'static str = "TrialTrace";
    const MAX_BYTES: usize = HEADER
        + 2 * ID
        + U32
        + 2 * U64
        + seq(MAX_GOALS, U32)
        + size::varint(MAX_TRACE_STEPS as u64)
        + MAX_TRACE_STEPS * (F64 + 2 * size::varint(MAX_GOALS as u64))
        + 2 * MAX_TRACE_VALUES * F64;
    fn validate(&self) -> Result<(), Error> {
        id("robot", &self.robot)?;
        id("operator", &self.operator)?;
        max_len("goals", self.goals.len(), MAX_GOALS)?;
        max_len("steps", self.steps.len(), MAX_TRACE_STEPS)?;
        let values = self.steps.len().saturating_mul(self.goals.len());
        max_len("steps × goals", values, MAX_TRACE_VALUES)?;
        for step in &self.steps {
            finite("steps.t_s", step.t_s)?;
            for (field, series) in [
                ("steps.probability", &step.probability),
                ("steps.cumulative_cost", &step.cumulative_cost),
            ] {
                if series.len() != self.goals.len() {
                    return Err(Error::Invalid {
                        field,
                        reason: format!("{} values for {} goals", series.len(), self.goals.len()),
                    });
                }
                finite_all(field, series)?;
            }
        }
        Ok(())
    }
}

/// The largest [`Message::MAX_BYTES`] of any kind: no valid payload on the bus is longer.
pub const MAX_PAYLOAD_BYTES: usize = {
    let all = [
        RobotState::MAX_BYTES,
        TeleopCommand::MAX_BYTES,
        AutonomyRequest::MAX_BYTES,
        Heartbeat::MAX_BYTES,
        EdgePath::MAX_BYTES,
        IntentUpdate::MAX_BYTES,
        Plan::MAX_BYTES,
        Scene::MAX_BYTES,
        CameraFrame::MAX_BYTES,
        Demonstration::MAX_BYTES,
        MotionLibrary::MAX_BYTES,
        NodeHealth::MAX_BYTES,
        Refusal::MAX_BYTES,
        RegistryRequest::MAX_BYTES,
        RegistrySnapshot::MAX_BYTES,
        DemoReceipt::MAX_BYTES,
        LibraryRequest::MAX_BYTES,
        SceneRequest::MAX_BYTES,
        VersionsRequest::MAX_BYTES,
        LibraryVersions::MAX_BYTES,
        ExportRequest::MAX_BYTES,
        DemoSet::MAX_BYTES,
        ResetRequest::MAX_BYTES,
        ResetDone::MAX_BYTES,
        TrialResult::MAX_BYTES,
        TrialStart::MAX_BYTES,
        TrialTrace::MAX_BYTES,
    ];
    let mut largest = 0;
    let mut i = 0;
    while i < all.len() {
        largest = size::max(largest, all[i]);
        i += 1;
    }
    largest
};

/// Calls macro `$m` with every message type, in kind order: the one list of them, for code
/// that must handle each (their names, their bounds). The types must be in scope where it is
/// called (`use atmas_proto::msg::*`).
#[macro_export]
macro_rules! every_message {
    ($m:ident) => {
        $m!(
            RobotState,
            TeleopCommand,
            AutonomyRequest,
            Heartbeat,
            EdgePath,
            IntentUpdate,
            Plan,
            Scene,
            CameraFrame,
            Demonstration,
            MotionLibrary,
            NodeHealth,
            Refusal,
            RegistryRequest,
            RegistrySnapshot,
            DemoReceipt,
            LibraryRequest,
            SceneRequest,
            VersionsRequest,
            LibraryVersions,
            ExportRequest,
            DemoSet,
            ResetRequest,
            ResetDone,
            TrialResult,
            TrialStart,
            TrialTrace
        )
    };
}

/// The name ([`Message::NAME`]) of the message type whose kind byte is `kind`, for every
/// message type there is: what a recording names a channel's schema by.
pub fn kind_name(kind: u8) -> Option<&'static str> {
    macro_rules! names {
        ($($t:ident),* $(,)?) => {
            match kind {
                $(k if k == <$t as Message>::KIND => Some(<$t as Message>::NAME),)*
                _ => None,
            }
        };
    }
    crate::every_message!(names)
}

#[cfg(test)]
mod kind_names {
    use super::*;

    #[test]
    fn every_message_kind_in_this_file_has_its_name_and_no_two_share_one() {
        // Read from the source, so that a type added without a name here fails.
        let kinds: Vec<u8> = include_str!("msg.rs")
            .lines()
            .filter_map(|l| l.trim().strip_prefix("const KIND: u8 = "))
            .map(|k| k.trim_end_matches(';').parse().expect("a kind byte"))
            .collect();
        assert!(kinds.len() >= 27, "{kinds:?}");
        let mut names: Vec<&str> = kinds
            .iter()
            .map(|&k| kind_name(k).unwrap_or_else(|| panic!("kind {k} has no name")))
            .collect();
        assert_eq!(kind_name(TrialStart::KIND), Some("TrialStart"));
        assert_eq!(kind_name(TrialTrace::KIND), Some("TrialTrace"));
        assert_eq!(kind_name(0), None);
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), kinds.len(), "two kinds share a name");
    }
}
