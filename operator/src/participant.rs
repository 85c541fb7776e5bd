//! The simulated participant: a seeded model of a person picking an item through the teleop
//! interface, for demos and studies without a person.
//!
//! The person moves the tool by a sequence of aimed sub-movements, each a minimum-jerk reach
//! (Flash & Hogan) with a curved path, a duration from Fitts' law scaled by a random speed
//! factor, and an aiming error. After each one they look at where the tool ended (the robot
//! state, as the camera shows it) and correct until it is close enough, as people do. A pick
//! is the same stages as the robot's own: reach in front of the item, move in, close the
//! gripper, lift, back out, carry over the bin, open. Sometimes they first reach for another
//! item and change their mind part-way. With the AR markers shown and pointing at their item
//! they aim and steer more closely (they follow the path drawn for them); in VA they hand
//! control to the robot once the highlighted item is theirs and the arm follows their hand,
//! and take it back if the robot refuses or stops.
//!
//! It drives the same teleop path as a person: its output is a hand pose, a clutch, a grip
//! and autonomy requests, turned into messages by the node.

use atmas_proto::msg::{
    Autonomy, AutonomyAction, ControlMode, GoalId, HoldReason, IntentUpdate, Method, Plan, Pose,
    RobotState, Scene,
};

/// How long a held clutch the arm does not follow is held before it is pressed again, s: longer
/// than the way from a press to the state that shows it.
const UNHEEDED_S: f64 = 0.3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::Error;

use atmas_proto::vec3::{V3, add, norm, scale, sub};

/// How the simulated person moves. The defaults are in the range reported for aimed arm
/// movements; they are a model, not measurements of the paper's participants.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HumanModel {
    /// Fitts' law intercept, s.
    pub fitts_a_s: f64,
    /// Fitts' law slope, s per bit.
    pub fitts_b_s: f64,
    /// Target width in Fitts' law, m.
    pub fitts_width_m: f64,
    /// Standard deviation of the log of the speed factor of each movement.
    pub speed_sd: f64,
    /// Aiming error of a primary movement without markers, standard deviation per axis, m.
    pub aim_sd_m: f64,
    /// Peak sideways bow of a movement's path without markers, standard deviation, m.
    pub bow_sd_m: f64,
    /// Aiming error and bow are multiplied by this when the markers show the way to the item.
    pub marker_guidance: f64,
    /// A corrective sub-movement's error as a fraction of the error it corrects.
    pub correction_error: f64,
    /// Probability of first reaching for another item.
    pub change_of_mind: f64,
    /// Time to react to what the view shows, s.
    pub reaction_s: f64,
    /// Tool-to-goal distance a stage is done within, m.
    pub tolerance_m: f64,
    /// Corrections tried per stage before moving on.
    pub max_corrections: u32,
}

impl Default for HumanModel {
    fn default() -> Self {
        Self {
            fitts_a_s: 0.30,
            fitts_b_s: 0.20,
            fitts_width_m: 0.01,
            speed_sd: 0.15,
            aim_sd_m: 0.012,
            bow_sd_m: 0.03,
            marker_guidance: 0.4,
            correction_error: 0.3,
            change_of_mind: 0.2,
            reaction_s: 0.25,
            tolerance_m: 0.006,
            max_corrections: 6,
        }
    }
}

impl HumanModel {
    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |field: &'static str, reason: String| Error::Config { field, reason };
        for (field, v) in [
            ("participant.model.fitts_width_m", self.fitts_width_m),
            ("participant.model.tolerance_m", self.tolerance_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, format!("{v} is not a positive number")));
            }
        }
        for (field, v) in [
            ("participant.model.fitts_a_s", self.fitts_a_s),
            ("participant.model.fitts_b_s", self.fitts_b_s),
            ("participant.model.speed_sd", self.speed_sd),
            ("participant.model.aim_sd_m", self.aim_sd_m),
            ("participant.model.bow_sd_m", self.bow_sd_m),
            ("participant.model.reaction_s", self.reaction_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, format!("{v} is not a number of 0 or more")));
            }
        }
        for (field, v) in [
            ("participant.model.marker_guidance", self.marker_guidance),
            ("participant.model.correction_error", self.correction_error),
            ("participant.model.change_of_mind", self.change_of_mind),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(bad(field, format!("{v} is not a fraction in [0, 1]")));
            }
        }
        Ok(())
    }
}

/// What the participant sees at one instant.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    /// Seconds since the trial began.
    pub t: f64,
    /// The robot now.
    pub state: &'a RobotState,
    /// The cloud's latest inference for this trial, if any.
    pub intent: Option<&'a IntentUpdate>,
    /// The latest plan for this trial, if any.
    pub plan: Option<&'a Plan>,
}

/// What the participant does at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Action {
    /// Hand pose in the tracking frame.
    pub hand: Pose,
    /// Clutch held.
    pub clutch: bool,
    /// Gripper closed.
    pub grip: bool,
    /// A request for the autonomy switch, at most one per step.
    pub request: Option<AutonomyAction>,
}

/// One aimed movement of the tool target.
#[derive(Debug, Clone, Copy)]
struct Movement {
    from: V3,
    to: V3,
    /// Sideways displacement at the middle of the path.
    bow: V3,
    start: f64,
    duration: f64,
}

impl Movement {
    fn at(&self, t: f64) -> V3 {
        let tau = ((t - self.start) / self.duration).clamp(0.0, 1.0);
        let s = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau));
        // 16τ²(1−τ)² is 1 mid-way and has zero slope at both ends, so the bow leaves the
        // start and end velocities zero.
        let b = 16.0 * tau * tau * (1.0 - tau) * (1.0 - tau);
        add(
            add(self.from, scale(sub(self.to, self.from), s)),
            scale(self.bow, b),
        )
    }

    fn done(&self, t: f64) -> bool {
        t >= self.start + self.duration
    }
}

/// The stages of a manual pick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stage {
    /// Towards the item first reached for (another one, before a change of mind).
    Decoy,
    /// In front of the target.
    PreGrasp,
    /// Into the grasp.
    Insert,
    /// Closing the gripper.
    Close,
    /// Lifting the item.
    Lift,
    /// Backing out of the shelf.
    Retreat,
    /// Over the bin.
    ToBin,
    /// Opening the gripper.
    Open,
    /// Control handed to the robot.
    Autonomous,
}

/// Where the tool goes in each stage of a pick of one item.
#[derive(Debug, Clone, Copy)]
struct Waypoints {
    pregrasp: V3,
    grasp: V3,
    lifted: V3,
    out: V3,
    over_bin: V3,
}

impl Waypoints {
    fn of(scene: &Scene, goal: GoalId) -> Option<Self> {
        let item = scene.goals.iter().find(|g| g.id == goal)?;
        let c = item.pose.position;
        let front = c[0] - 0.5 * item.size[0];
        // The tool point a few mm inside the front face: within the fingers' reach of the
        // item, short of pushing the palm into it.
        let grasp = [front + 0.003, c[1], c[2]];
        let lifted = add(grasp, [0.0, 0.0, 0.03]);
        let out = [0.40, c[1], lifted[2]];
        let bin = &scene.bin;
        let ahead = c[0] - grasp[0];
        let over_bin = [
            bin.center[0] - ahead,
            bin.center[1],
            bin.center[2] + bin.half_extents[2] + 0.15,
        ];
        Some(Self {
            pregrasp: [front - 0.10, c[1], c[2]],
            grasp,
            lifted,
            out,
            over_bin,
        })
    }
}

/// A simulated participant doing one trial after another.
#[derive(Debug)]
pub struct Participant {
    model: HumanModel,
    rng: ChaCha8Rng,
    method: Method,
    target: GoalId,
    decoy: Option<GoalId>,
    waypoints: Waypoints,
    decoy_waypoints: Option<Waypoints>,
    stage: Stage,
    movement: Option<Movement>,
    corrections: u32,
    /// When the current wait (for the gripper, or for the tool to settle) began.
    waiting_since: Option<f64>,
    /// Where the hand is, and the tool target it stands for.
    hand: V3,
    target_pos: V3,
    clutch: bool,
    grip: bool,
    /// When the view first showed the right prediction, for the reaction time.
    saw_prediction: Option<f64>,
    last_grant: Option<f64>,
    /// The robot started the pick asked for.
    saw_executing: bool,
    /// Since when the arm has not followed the held clutch.
    unheeded_since: Option<f64>,
    /// Where the reach began and the grasp it ends at, for its progress.
    reach_from: V3,
    changed_mind: bool,
}

impl Participant {
    /// A participant using `method`, starting a trial on `target` in `scene` from `state`.
    /// The same seed, trial and observations give the same actions.
    pub fn new(
        model: HumanModel,
        seed: u64,
        method: Method,
        scene: &Scene,
        target: GoalId,
        state: &RobotState,
    ) -> Result<Self, Error> {
        model.validate()?;
        let waypoints = Waypoints::of(scene, target).ok_or_else(|| Error::Config {
            field: "target",
            reason: format!("goal {target} is not an item of the scene"),
        })?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let others: Vec<GoalId> = scene
            .goals
            .iter()
            .map(|g| g.id)
            .filter(|&g| g != target)
            .collect();
        let decoy = (!others.is_empty() && rng.random_bool(model.change_of_mind))
            .then(|| others[rng.random_range(0..others.len())]);
        let decoy_waypoints = decoy.and_then(|d| Waypoints::of(scene, d));
        let ee = state.ee.position;
        Ok(Self {
            model,
            rng,
            method,
            target,
            decoy,
            waypoints,
            decoy_waypoints,
            stage: if decoy.is_some() {
                Stage::Decoy
            } else {
                Stage::PreGrasp
            },
            movement: None,
            corrections: 0,
            waiting_since: None,
            // The tracking frame is set so that the hand starts where the tool is.
            hand: ee,
            target_pos: ee,
            clutch: false,
            grip: false,
            saw_prediction: None,
            unheeded_since: None,
            last_grant: None,
            saw_executing: false,
            reach_from: ee,
            changed_mind: false,
        })
    }

    /// The item this trial is for.
    pub fn target(&self) -> GoalId {
        self.target
    }

    /// The item first reached for, if the participant changes their mind.
    pub fn decoy(&self) -> Option<GoalId> {
        self.decoy
    }

    /// Whether the robot took over the pick on this participant's request.
    pub fn handed_over(&self) -> bool {
        self.saw_executing
    }

    /// Whether the participant changed their mind during this trial.
    pub fn changed_mind(&self) -> bool {
        self.changed_mind
    }

    /// How far the reach to the item has come, 0 at the start to 1 at the grasp, from the
    /// tool's position; the trial's "50 % of the motion" is when this first passes 0.5.
    pub fn progress(&self, tool: V3) -> f64 {
        let total = norm(sub(self.waypoints.grasp, self.reach_from));
        if total <= 0.0 {
            return 1.0;
        }
        (1.0 - norm(sub(self.waypoints.grasp, tool)) / total).clamp(0.0, 1.0)
    }

    fn gauss(&mut self) -> f64 {
        // Box–Muller: two uniforms give one standard normal.
        let u: f64 = self.rng.random::<f64>().max(f64::MIN_POSITIVE);
        let v: f64 = self.rng.random();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    fn noise(&mut self, sd: f64) -> V3 {
        [self.gauss() * sd, self.gauss() * sd, self.gauss() * sd]
    }

    /// Whether the markers show the way to this participant's item.
    fn guided(&self, view: &View<'_>) -> bool {
        self.method.shows_markers() && view.plan.is_some_and(|p| p.goal == self.target)
    }

    /// Starts an aimed movement of the target to `goal`; `primary` movements carry the full
    /// aiming error, corrections a fraction of the error they correct.
    fn aim(&mut self, t: f64, goal: V3, primary: bool, guided: bool) {
        let k = if guided {
            self.model.marker_guidance
        } else {
            1.0
        };
        let from = self.target_pos;
        let distance = norm(sub(goal, from));
        let error = if primary {
            self.noise(self.model.aim_sd_m * k)
        } else {
            let sd = self.model.correction_error * distance / 3f64.sqrt();
            self.noise(sd)
        };
        let to = add(goal, error);
        // The bow is sideways to the movement: its component along the path is removed.
        let dir = sub(to, from);
        let len = norm(dir);
        let bow = if primary && len > 1e-9 {
            let raw = self.noise(self.model.bow_sd_m * k);
            let along = (raw[0] * dir[0] + raw[1] * dir[1] + raw[2] * dir[2]) / (len * len);
            sub(raw, scale(dir, along))
        } else {
            [0.0; 3]
        };
        let bits = (1.0 + len / self.model.fitts_width_m).log2();
        let speed = (self.gauss() * self.model.speed_sd).exp();
        let duration = ((self.model.fitts_a_s + self.model.fitts_b_s * bits) * speed).max(0.15);
        self.movement = Some(Movement {
            from,
            to,
            bow,
            start: t,
            duration,
        });
    }

    fn goal_of(&self, stage: Stage) -> Option<V3> {
        let w = &self.waypoints;
        Some(match stage {
            Stage::Decoy => self.decoy_waypoints?.pregrasp,
            Stage::PreGrasp => w.pregrasp,
            Stage::Insert => w.grasp,
            Stage::Lift => w.lifted,
            Stage::Retreat => w.out,
            Stage::ToBin => w.over_bin,
            Stage::Close | Stage::Open | Stage::Autonomous => return None,
        })
    }

    fn next(stage: Stage) -> Stage {
        match stage {
            Stage::Decoy => Stage::PreGrasp,
            Stage::PreGrasp => Stage::Insert,
            Stage::Insert => Stage::Close,
            Stage::Close => Stage::Lift,
            Stage::Lift => Stage::Retreat,
            Stage::Retreat => Stage::ToBin,
            Stage::ToBin => Stage::Open,
            Stage::Open | Stage::Autonomous => stage,
        }
    }

    fn enter(&mut self, stage: Stage) {
        self.stage = stage;
        self.movement = None;
        self.corrections = 0;
        self.waiting_since = None;
    }

    /// Takes the arm back after the robot refused or stopped: the clutch engages afresh at
    /// the tool's position, and the pick goes on from where the item is.
    fn take_over(&mut self, state: &RobotState) {
        self.target_pos = state.ee.position;
        let stage = if state.gripper.holding == Some(self.target) {
            self.grip = true;
            Stage::Retreat
        } else {
            self.grip = false;
            Stage::PreGrasp
        };
        self.enter(stage);
    }

    /// Whether the arm has not followed the held clutch for long enough to press it again.
    fn unheeded(&mut self, t: f64, mode: ControlMode) -> bool {
        let following = !matches!(
            mode,
            ControlMode::Idle
                | ControlMode::Hold(
                    HoldReason::Deadman | HoldReason::SupervisorLost | HoldReason::DriverFault
                )
        );
        if !self.clutch || following {
            self.unheeded_since = None;
            return false;
        }
        let since = *self.unheeded_since.get_or_insert(t);
        if t - since < UNHEEDED_S {
            return false;
        }
        self.unheeded_since = None;
        true
    }

    /// The action for the instant `view` shows.
    pub fn step(&mut self, view: &View<'_>) -> Action {
        let t = view.t;
        let state = view.state;
        let mut request = None;
        let hand_was = self.hand;
        if self.stage == Stage::Autonomous {
            let since = self.waiting_since.unwrap_or(t);
            let in_bin = state
                .world
                .as_ref()
                .is_some_and(|w| w.in_bin.contains(&self.target));
            match &state.autonomy {
                Autonomy::Executing { .. } => self.saw_executing = true,
                // A refusal shown before this grant's check could finish is the last one's.
                Autonomy::Refused { .. } if t - since > 0.5 => self.take_over(state),
                Autonomy::Off if self.saw_executing && !in_bin => self.take_over(state),
                Autonomy::Off if !self.saw_executing && t - since > 5.0 => self.take_over(state),
                _ => {}
            }
        } else if self.unheeded(t, state.mode) {
            // After a stop or a hold the edge wants the clutch pressed anew: as a person
            // would, this one lets go and presses again on the next step.
            self.clutch = false;
        } else {
            if !self.clutch {
                // Engaging anchors the hand at the tool: the arm does not jump.
                self.clutch = true;
                self.target_pos = state.ee.position;
            }
            if self.method.may_switch() && self.may_grant(view) {
                request = Some(AutonomyAction::Grant);
                self.last_grant = Some(t);
                self.clutch = false;
                self.stage = Stage::Autonomous;
                self.movement = None;
                self.waiting_since = Some(t);
                self.saw_executing = false;
            } else {
                self.manual(view);
            }
        }
        if self.clutch {
            // The hand moves by what the target moves: the mapping's scale is one and the
            // hand started where the tool was.
            let moved = sub(self.current_target(t), self.target_pos);
            self.target_pos = add(self.target_pos, moved);
            self.hand = add(hand_was, moved);
        }
        Action {
            hand: Pose {
                position: self.hand,
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
            clutch: self.clutch,
            grip: self.grip,
            request,
        }
    }

    fn current_target(&self, t: f64) -> V3 {
        self.movement.map_or(self.target_pos, |m| m.at(t))
    }

    /// Whether to hand control over now: in a reach, with the view showing this item as the
    /// confident prediction long enough to react to, and not right after a refusal.
    fn may_grant(&mut self, view: &View<'_>) -> bool {
        // Only an arm that follows the hand is handed over: one held after a stop or a lost
        // supervisor has nobody in control until a clutch is pressed, and the edge refuses
        // its grant without showing it in the state.
        if !matches!(self.stage, Stage::PreGrasp | Stage::Insert)
            || view.state.mode != ControlMode::Teleop
        {
            return false;
        }
        let right = view
            .intent
            .is_some_and(|i| i.predicted == Some(self.target) && i.confidence >= 0.6)
            && view.plan.is_some_and(|p| p.goal == self.target);
        if !right {
            self.saw_prediction = None;
            return false;
        }
        let since = *self.saw_prediction.get_or_insert(view.t);
        let rested = self.last_grant.is_none_or(|g| view.t - g > 1.5);
        view.t - since >= self.model.reaction_s && rested
    }

    fn manual(&mut self, view: &View<'_>) {
        let t = view.t;
        let state = view.state;
        let guided = self.guided(view);
        match self.stage {
            Stage::Close | Stage::Open => {
                let since = *self.waiting_since.get_or_insert(t);
                let closing = self.stage == Stage::Close;
                self.grip = closing;
                let holding = state.gripper.holding == Some(self.target);
                let done = if closing {
                    holding
                } else {
                    !holding && state.gripper.opening > 0.9
                };
                if done && t - since >= self.model.reaction_s {
                    let next = Self::next(self.stage);
                    self.enter(next);
                } else if closing && t - since > 1.0 && state.gripper.opening == 0.0 {
                    // Closed on nothing: open, and move in again.
                    self.grip = false;
                    self.enter(Stage::Insert);
                }
            }
            Stage::Autonomous => {}
            stage => {
                let Some(goal) = self.goal_of(stage) else {
                    return;
                };
                if stage == Stage::Decoy {
                    if let Some(m) = self.movement {
                        // Part-way to the other item they see their mistake and turn.
                        if t - m.start > 0.5 * m.duration {
                            self.changed_mind = true;
                            self.target_pos = m.at(t);
                            self.enter(Stage::PreGrasp);
                        }
                        return;
                    }
                    self.aim(t, goal, true, false);
                    return;
                }
                match self.movement {
                    None => {
                        if matches!(stage, Stage::PreGrasp) {
                            self.reach_from = state.ee.position;
                        }
                        self.aim(t, goal, true, guided);
                    }
                    Some(m) if m.done(t) => {
                        self.target_pos = m.to;
                        let since = *self.waiting_since.get_or_insert(t);
                        let lag = norm(sub(self.target_pos, state.ee.position));
                        // Judged once the tool has caught up with the hand, or has stopped
                        // trying to.
                        if lag > 0.003 && t - since < 0.6 {
                            return;
                        }
                        if t - since < self.model.reaction_s {
                            return;
                        }
                        let error = sub(goal, state.ee.position);
                        let tolerance = if stage == Stage::Insert {
                            self.model.tolerance_m
                        } else {
                            3.0 * self.model.tolerance_m
                        };
                        self.waiting_since = None;
                        if norm(error) > tolerance && self.corrections < self.model.max_corrections
                        {
                            self.corrections += 1;
                            let aim = add(self.target_pos, error);
                            self.aim(t, aim, false, guided);
                        } else {
                            let next = Self::next(stage);
                            self.enter(next);
                        }
                    }
                    Some(_) => {}
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use atmas_proto::layout::READY;
    use atmas_proto::minjerk::MinJerk;
    use atmas_proto::msg::{ControlMode, Gripper};

    /// The cloud's plan from the ready pose towards `target`'s shelf.
    fn plan_to(target: GoalId) -> Plan {
        Plan {
            robot: "r".into(),
            seq: 1,
            goal: target,
            library_version: 1,
            segment: MinJerk {
                start: READY,
                end: [0.6, 0.0, 0.4],
                duration_s: 2.0,
                start_ns: 0,
            },
        }
    }

    fn scene() -> Scene {
        atmas_testkit::shelf_scene("r")
    }

    fn state(ee: V3) -> RobotState {
        RobotState {
            robot: "r".into(),
            seq: 1,
            stamp_ns: 0,
            joints: vec![],
            ee: Pose::at(ee),
            gripper: Gripper {
                opening: 1.0,
                holding: None,
            },
            mode: ControlMode::Teleop,
            autonomy: Autonomy::Off,
            teleop_seq: 0,
            refusals: Default::default(),
            world: None,
            estop: None,
            control: None,
        }
    }

    /// Runs a participant against an arm that is wherever the hand says (the mapping's scale
    /// is one and the hand starts at the tool) until it closes the gripper; returns when, and
    /// where the tool was.
    fn until_grip(model: HumanModel, seed: u64, method: Method, target: GoalId) -> (f64, V3) {
        let scene = scene();
        let mut p = Participant::new(model, seed, method, &scene, target, &state(READY))
            .expect("a participant");
        let plan = plan_to(target);
        let mut ee = READY;
        for step in 0..3000 {
            let t = f64::from(step) * 0.01;
            let s = state(ee);
            let action = p.step(&View {
                t,
                state: &s,
                intent: None,
                plan: Some(&plan),
            });
            ee = action.hand.position;
            if action.grip {
                return (t, ee);
            }
        }
        panic!("no grasp within 30 s");
    }

    #[test]
    fn the_same_seed_gives_the_same_trial() {
        let model = HumanModel::default();
        assert_eq!(
            until_grip(model, 7, Method::Ftw, 2),
            until_grip(model, 7, Method::Ftw, 2)
        );
        assert_ne!(
            until_grip(model, 7, Method::Ftw, 2),
            until_grip(model, 8, Method::Ftw, 2)
        );
    }

    #[test]
    fn the_grasp_is_made_within_the_fingers_reach_of_the_item() {
        let scene = scene();
        for (seed, target) in (0..20).zip([1, 2, 3].into_iter().cycle()) {
            let (_, ee) = until_grip(HumanModel::default(), seed, Method::Ftw, target);
            let grasp = Waypoints::of(&scene, target).expect("an item").grasp;
            // Within tolerance, unless the corrections ran out; the fingers reach 1 cm.
            assert!(
                norm(sub(ee, grasp)) < 0.01,
                "seed {seed}: {ee:?} vs {grasp:?}"
            );
        }
    }

    #[test]
    fn markers_that_point_at_the_item_make_the_reach_quicker() {
        let model = HumanModel {
            change_of_mind: 0.0,
            ..HumanModel::default()
        };
        let mean = |method| {
            (0..40)
                .map(|seed| until_grip(model, seed, method, 1 + (seed % 3) as GoalId).0)
                .sum::<f64>()
                / 40.0
        };
        let (plain, guided) = (mean(Method::Ftw), mean(Method::Ftm));
        assert!(
            guided < plain,
            "with markers {guided:.2} s, without {plain:.2} s"
        );
    }

    /// After a pick stopped by a hold (its supervisor lost through a router restart, say) the
    /// arm follows nobody until a clutch is pressed: the participant presses it and hands the
    /// arm over again only once it follows, not with a grant the edge refuses unseen (it is
    /// not in control) and waits out, again and again, until the trial runs out.
    #[test]
    fn after_a_stopped_pick_the_arm_is_taken_before_it_is_handed_over_again() {
        let never = HumanModel {
            change_of_mind: 0.0,
            ..HumanModel::default()
        };
        let (scene, target) = (scene(), 2);
        let mut p =
            Participant::new(never, 3, Method::Va, &scene, target, &state(READY)).expect("ok");
        let plan = plan_to(target);
        let intent = IntentUpdate {
            robot: "r".into(),
            seq: 1,
            state_seq: 1,
            state_stamp_ns: 0,
            library_version: 1,
            beliefs: Vec::new(),
            predicted: Some(target),
            confidence: 0.9,
        };
        let mut t = 0.0;
        let mut step = |p: &mut Participant, s: &RobotState| {
            t += 0.01;
            p.step(&View {
                t,
                state: s,
                intent: Some(&intent),
                plan: Some(&plan),
            })
        };
        let driving = state(READY);
        let granted = (0..100).any(|_| step(&mut p, &driving).request.is_some());
        assert!(granted, "a right prediction is handed over to");
        let picking = RobotState {
            mode: ControlMode::Autonomous,
            autonomy: Autonomy::Executing {
                goal: target,
                phase: atmas_proto::msg::PickPhase::Approach,
            },
            ..state(READY)
        };
        for _ in 0..10 {
            step(&mut p, &picking);
        }
        let held = RobotState {
            mode: ControlMode::Hold(HoldReason::SupervisorLost),
            ..state(READY)
        };
        for n in 0..200 {
            let action = step(&mut p, &held);
            assert_eq!(
                action.request, None,
                "step {n}: a grant while the arm is held"
            );
        }
        let pressed = (0..100).any(|_| step(&mut p, &held).clutch);
        assert!(pressed, "the clutch is pressed to take the arm");
        let regranted = (0..100).any(|_| step(&mut p, &driving).request.is_some());
        assert!(regranted, "once the arm follows, it is handed over again");
    }

    #[test]
    fn a_change_of_mind_reaches_for_another_item_first() {
        let sure = HumanModel {
            change_of_mind: 1.0,
            ..HumanModel::default()
        };
        let scene = scene();
        let p = Participant::new(sure, 3, Method::Ftw, &scene, 2, &state(READY)).expect("ok");
        assert!(p.decoy().is_some_and(|d| d != 2));
        let never = HumanModel {
            change_of_mind: 0.0,
            ..HumanModel::default()
        };
        let p = Participant::new(never, 3, Method::Ftw, &scene, 2, &state(READY)).expect("ok");
        assert_eq!(p.decoy(), None);
        let bad = HumanModel {
            aim_sd_m: f64::NAN,
            ..HumanModel::default()
        };
        let err = Participant::new(bad, 3, Method::Ftw, &scene, 2, &state(READY))
            .expect_err("NaN refused")
            .to_string();
        assert!(err.contains("aim_sd_m"), "{err}");
    }
}
