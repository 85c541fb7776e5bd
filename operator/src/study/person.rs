//! A person's study session at the console, as the paper ran it: the seeded schedule shown
//! from the start, a button press starts each trial, the world resets, the trial is timed
//! and ends when the item is in the bin or at the time limit, then three 7-point Likert
//! questions are answered before the next trial may start.
//!
//! The session and the console share a [`Desk`]: the session says where it is (the console
//! shows it to every page), the page in control says "start" and gives the answers. Between
//! trials the console drives nothing, so the arm holds. Each trial's result is published as
//! the trial ends (the cloud closes its trace then) and again with the answers; whoever
//! records the study keeps the last of the two.

use std::time::{Duration, Instant};

use atmas_proto::bus::Publisher;
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{Autonomy, Likert, Method, RobotState, Scene, TrialResult};
use serde::{Deserialize, Serialize};
use serde_json::json;
use tokio::sync::{mpsc, watch};
use zenoh::Session;

use super::placed::Placed;
use super::{
    Planned, Schedule, announce, check_protocol, closed, first_state, let_go, ready, reset, scene,
};
use crate::Error;
use crate::command::Commands;
use crate::seen::{SeenRx, SeenTx};

/// Events from the pages that the session has not taken yet; a page's event is checked
/// against the session's phase before it is queued, so more would only be repeats.
const EVENTS: usize = 8;

/// A person's study session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SessionConfig {
    /// Seed of the schedule: the same seed gives the same trials.
    pub seed: u64,
    /// The methods, interleaved as the paper's protocol does.
    pub methods: Vec<Method>,
    /// Trials of each method: the paper's 15 trials are 5 of each.
    pub trials_per_method: u32,
    /// Trials of the schedule already run and answered (a session resumed).
    pub resume_after: u32,
    /// A trial that has not put its item in the bin by then fails, s.
    pub time_limit_s: f64,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            methods: Method::ALL.to_vec(),
            trials_per_method: 5,
            resume_after: 0,
            time_limit_s: 60.0,
        }
    }
}

impl SessionConfig {
    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<(), Error> {
        check_protocol(
            [
                "session.methods",
                "session.trials_per_method",
                "session.time_limit_s",
            ],
            &self.methods,
            self.trials_per_method,
            self.time_limit_s,
        )?;
        if self.resume_after > self.trials() {
            return Err(Error::Config {
                field: "session.resume_after",
                reason: format!(
                    "{} is more than the session's {} trials",
                    self.resume_after,
                    self.trials()
                ),
            });
        }
        Ok(())
    }

    /// Trials in the whole session.
    pub fn trials(&self) -> u32 {
        self.trials_per_method * self.methods.len() as u32
    }

    /// The session's whole schedule, for the items of `scene`: what its seed draws, and what
    /// the console shows.
    pub fn plan(&self, scene: &Scene) -> Result<Vec<Planned>, Error> {
        Schedule::new(self.seed, &self.methods, self.trials_per_method).plan(self.trials(), scene)
    }
}

/// Where the session is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Phase {
    /// Waiting for the robot and the schedule.
    Preparing,
    /// Waiting for the participant to start `trial`.
    Waiting { trial: u32 },
    /// The robot's world is being reset for `trial`.
    Resetting { trial: u32 },
    /// `trial` runs, since then.
    Running { trial: u32, since: Instant },
    /// `trial` ended; its questions are asked.
    Questions { trial: u32 },
    /// Every trial is done.
    Finished,
}

impl Phase {
    fn name(self) -> &'static str {
        match self {
            Phase::Preparing => "preparing",
            Phase::Waiting { .. } => "waiting",
            Phase::Resetting { .. } => "resetting",
            Phase::Running { .. } => "running",
            Phase::Questions { .. } => "questions",
            Phase::Finished => "finished",
        }
    }

    fn trial(self) -> Option<u32> {
        match self {
            Phase::Waiting { trial }
            | Phase::Resetting { trial }
            | Phase::Running { trial, .. }
            | Phase::Questions { trial } => Some(trial),
            Phase::Preparing | Phase::Finished => None,
        }
    }
}

/// A trial of the schedule, and how it went once it ran.
#[derive(Debug, Clone)]
struct Row {
    planned: Planned,
    /// Run and answered in an earlier sitting of the session.
    earlier: bool,
    time_s: Option<f64>,
    success: Option<bool>,
    answers: Option<Likert>,
}

/// The session as every page is shown it.
#[derive(Debug, Clone)]
pub(crate) struct DeskStatus {
    participant: String,
    seed: u64,
    time_limit_s: f64,
    phase: Phase,
    rows: Vec<Row>,
    /// What the participant should know, such as a reset being retried.
    note: Option<String>,
}

/// What a page asks of the session.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum DeskEvent {
    Start { trial: u32 },
    Answers { trial: u32, answers: Likert },
}

/// Why a page's request of the session was not taken, as the page is told.
#[derive(Debug, thiserror::Error)]
pub(crate) enum DeskRefusal {
    #[error("trial {asked} cannot be {what} now: the session is {phase}{}", .at.map(|t| format!(" at trial {t}")).unwrap_or_default())]
    NotNow {
        asked: u32,
        what: &'static str,
        phase: &'static str,
        at: Option<u32>,
    },
    #[error("the session is busy with an earlier request; try again")]
    Busy,
}

/// The console's side of a session.
#[derive(Debug, Clone)]
pub(crate) struct Desk {
    status: watch::Receiver<DeskStatus>,
    events: mpsc::Sender<DeskEvent>,
}

/// The session's side.
#[derive(Debug)]
pub(crate) struct DeskTx {
    status: watch::Sender<DeskStatus>,
    events: mpsc::Receiver<DeskEvent>,
}

/// A desk for `participant`'s session, both sides.
pub(crate) fn desk(participant: &str, config: &SessionConfig) -> (Desk, DeskTx) {
    let (status_tx, status) = watch::channel(DeskStatus {
        participant: participant.to_owned(),
        seed: config.seed,
        time_limit_s: config.time_limit_s,
        phase: Phase::Preparing,
        rows: Vec::new(),
        note: None,
    });
    let (events_tx, events) = mpsc::channel(EVENTS);
    (
        Desk {
            status,
            events: events_tx,
        },
        DeskTx {
            status: status_tx,
            events,
        },
    )
}

impl Desk {
    /// Whether a trial runs: the only time the console drives the robot.
    pub(crate) fn trial_running(&self) -> bool {
        matches!(self.status.borrow().phase, Phase::Running { .. })
    }

    /// The participant asks to start `trial`.
    pub(crate) fn start(&self, trial: u32) -> Result<(), DeskRefusal> {
        self.ask(trial, "started", |p| p == Phase::Waiting { trial })?;
        self.send(DeskEvent::Start { trial })
    }

    /// The participant answers `trial`'s questions.
    pub(crate) fn answer(&self, trial: u32, answers: Likert) -> Result<(), DeskRefusal> {
        self.ask(trial, "answered", |p| p == Phase::Questions { trial })?;
        self.send(DeskEvent::Answers { trial, answers })
    }

    fn ask(
        &self,
        trial: u32,
        what: &'static str,
        fits: impl Fn(Phase) -> bool,
    ) -> Result<(), DeskRefusal> {
        let phase = self.status.borrow().phase;
        if fits(phase) {
            Ok(())
        } else {
            Err(DeskRefusal::NotNow {
                asked: trial,
                what,
                phase: phase.name(),
                at: phase.trial(),
            })
        }
    }

    fn send(&self, event: DeskEvent) -> Result<(), DeskRefusal> {
        self.events.try_send(event).map_err(|_| DeskRefusal::Busy)
    }

    /// The session as the page shows it.
    pub(crate) fn json(&self) -> serde_json::Value {
        let s = self.status.borrow();
        let elapsed = match s.phase {
            Phase::Running { since, .. } => Some(since.elapsed().as_secs_f64()),
            _ => None,
        };
        let trials: Vec<serde_json::Value> = s
            .rows
            .iter()
            .map(|r| {
                json!({
                    "trial": r.planned.trial,
                    "method": r.planned.method.as_str(),
                    "item": r.planned.item,
                    "earlier": r.earlier,
                    "time_s": r.time_s,
                    "success": r.success,
                    "answers": r.answers.map(|a| [a.q1, a.q2, a.q3]),
                })
            })
            .collect();
        json!({
            "participant": s.participant,
            // As text: a page's numbers are doubles, which do not hold every u64.
            "seed": s.seed.to_string(),
            "time_limit_s": s.time_limit_s,
            "phase": s.phase.name(),
            "trial": s.phase.trial(),
            "elapsed_s": elapsed,
            "trials": trials,
            "note": s.note,
        })
    }
}

impl DeskTx {
    pub(crate) fn phase(&self, phase: Phase) {
        self.status.send_modify(|s| {
            s.phase = phase;
            s.note = None;
        });
    }

    fn note(&self, note: String) {
        self.status.send_modify(|s| s.note = Some(note));
    }

    fn row(&self, trial: u32, change: impl FnOnce(&mut Row)) {
        self.status.send_modify(|s| {
            if let Some(row) = s.rows.iter_mut().find(|r| r.planned.trial == trial) {
                change(row);
            }
        });
    }

    /// Waits for the page's start of `trial`; repeats of earlier requests are let go.
    async fn started(&mut self, trial: u32) -> Result<(), Error> {
        loop {
            match self.events.recv().await {
                Some(DeskEvent::Start { trial: t }) if t == trial => return Ok(()),
                Some(_) => {}
                None => return Err(Error::Stopped("its console closed")),
            }
        }
    }

    /// Waits for the page's answers to `trial`'s questions.
    async fn answered(&mut self, trial: u32) -> Result<Likert, Error> {
        loop {
            match self.events.recv().await {
                Some(DeskEvent::Answers { trial: t, answers }) if t == trial => {
                    return Ok(answers);
                }
                Some(_) => {}
                None => return Err(Error::Stopped("its console closed")),
            }
        }
    }
}

/// Runs `operator`'s session on the robot `commands` drive, until every trial is answered.
#[allow(clippy::too_many_arguments)]
pub(crate) async fn run(
    session: &Session,
    keys: &Keys,
    operator: &str,
    config: &SessionConfig,
    commands: &Commands,
    seen: &mut SeenRx,
    method_tx: &SeenTx,
    mut desk: DeskTx,
) -> Result<(), Error> {
    let robot = commands.robot().to_owned();
    let results = Publisher::declare(session, keys.trials_port(operator)).await?;
    let starts = Publisher::declare(session, keys.port(&robot, port::TRIAL)).await?;
    ready(seen).await?;
    let scene = scene(session, keys, &robot).await?;
    let plan = config.plan(&scene)?;
    desk.status.send_modify(|s| {
        s.rows = plan
            .iter()
            .map(|p| Row {
                planned: p.clone(),
                earlier: p.trial <= config.resume_after,
                time_s: None,
                success: None,
                answers: None,
            })
            .collect();
    });
    for planned in plan.iter().skip(config.resume_after as usize) {
        let trial = planned.trial;
        method_tx.send_modify(|s| s.method = Some(planned.method));
        desk.phase(Phase::Waiting { trial });
        desk.started(trial).await?;
        desk.phase(Phase::Resetting { trial });
        let reset = loop {
            match reset(session, keys, commands).await {
                Ok(done) => break done,
                Err(e) => {
                    desk.note(format!("the robot did not reset ({e}); trying again"));
                    tokio::time::sleep(Duration::from_secs(1)).await;
                }
            }
        };
        announce(&starts, &robot, operator, planned, &reset).await?;
        let result = one(
            commands,
            seen,
            config,
            planned,
            reset.state_seq,
            &scene,
            operator,
            &desk,
        )
        .await?;
        results.put(&result).await?;
        tracing::info!(
            trial, method = planned.method.as_str(), target = %planned.item,
            seconds = result.duration_s, success = result.success, "trial done; asking"
        );
        desk.row(trial, |r| {
            r.time_s = Some(result.duration_s);
            r.success = Some(result.success);
        });
        desk.phase(Phase::Questions { trial });
        let answers = desk.answered(trial).await?;
        results
            .put(&TrialResult {
                answers: Some(answers),
                ..result
            })
            .await?;
        desk.row(trial, |r| r.answers = Some(answers));
    }
    desk.phase(Phase::Finished);
    Ok(())
}

/// Times trial `planned` on the world reset as of `reset_seq`, while the person drives.
#[allow(clippy::too_many_arguments)]
async fn one(
    commands: &Commands,
    seen: &mut SeenRx,
    config: &SessionConfig,
    planned: &Planned,
    reset_seq: u64,
    scene: &Scene,
    operator: &str,
    desk: &DeskTx,
) -> Result<TrialResult, Error> {
    let first = first_state(seen, reset_seq).await?;
    let started = Instant::now();
    desk.phase(Phase::Running {
        trial: planned.trial,
        since: started,
    });
    let limit = started + Duration::from_secs_f64(config.time_limit_s);
    let mut reach = Reach::new(scene, planned, &first);
    let mut placed = Placed::new(planned.target);
    let mut last = first;
    let success = loop {
        if placed.saw(&last) {
            break true;
        }
        tokio::select! {
            changed = seen.changed() => changed.map_err(|_| closed())?,
            () = tokio::time::sleep_until(limit.into()) => break false,
        }
        let seen = seen.borrow_and_update();
        if let Some(s) = seen.state.as_ref().filter(|s| s.seq > reset_seq) {
            last = s.clone();
        }
        reach.saw(
            &last,
            seen.intent_since(reset_seq).and_then(|i| i.predicted),
        );
    };
    let duration_s = started.elapsed().as_secs_f64();
    let_go(commands, &last, success).await?;
    Ok(TrialResult {
        operator: operator.to_owned(),
        robot: commands.robot().to_owned(),
        trial: planned.trial,
        method: planned.method,
        target: planned.target,
        target_name: planned.item.clone(),
        duration_s,
        collisions: last.world.as_ref().map_or(0, |w| w.collisions),
        success,
        predicted_at_half: reach.at_half.flatten(),
        // Only a simulated participant is known to have meant another item first.
        changed_mind: false,
        autonomous: success && reach.handed_over,
        answers: None,
    })
}

/// How the person's reach for the target went: whether the cloud predicted it once the tool
/// had come half-way, and whether the robot picked it.
#[derive(Debug)]
struct Reach {
    target: Option<[f64; 3]>,
    from: [f64; 3],
    goal: atmas_proto::msg::GoalId,
    /// `Some(None)`: half-way with no prediction yet.
    at_half: Option<Option<bool>>,
    handed_over: bool,
}

impl Reach {
    fn new(scene: &Scene, planned: &Planned, first: &RobotState) -> Self {
        Self {
            target: scene
                .goals
                .iter()
                .find(|g| g.id == planned.target)
                .map(|g| g.pose.position),
            from: first.ee.position,
            goal: planned.target,
            at_half: None,
            handed_over: false,
        }
    }

    fn saw(&mut self, state: &RobotState, predicted: Option<atmas_proto::msg::GoalId>) {
        if matches!(state.autonomy, Autonomy::Executing { goal, .. } if goal == self.goal) {
            self.handed_over = true;
        }
        let Some(target) = self.target else { return };
        let dist = |a: [f64; 3]| {
            (0..3)
                .map(|i| (a[i] - target[i]).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        if self.at_half.is_none() && dist(state.ee.position) <= 0.5 * dist(self.from) {
            self.at_half = Some(predicted.map(|g| g == self.goal));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planned(trial: u32) -> Planned {
        Planned {
            trial,
            method: Method::Ftm,
            target: 2,
            item: "bottle".into(),
        }
    }

    #[test]
    fn a_page_may_start_only_the_trial_waiting_and_answer_only_the_one_asked() {
        let (desk, mut tx) = desk("P07", &SessionConfig::default());
        let answers = Likert {
            q1: 5,
            q2: 6,
            q3: 4,
        };
        let refused = desk.start(1).expect_err("nothing waits yet").to_string();
        assert!(refused.contains("the session is preparing"), "{refused}");
        tx.phase(Phase::Waiting { trial: 1 });
        assert!(desk.start(2).is_err(), "another trial");
        assert!(desk.answer(1, answers).is_err(), "nothing asked");
        desk.start(1).expect("trial 1 waits");
        assert_eq!(
            tx.events.try_recv().ok(),
            Some(DeskEvent::Start { trial: 1 })
        );
        assert!(!desk.trial_running());
        tx.phase(Phase::Running {
            trial: 1,
            since: Instant::now(),
        });
        assert!(desk.trial_running());
        let refused = desk.start(1).expect_err("it runs").to_string();
        assert_eq!(
            refused,
            "trial 1 cannot be started now: the session is running at trial 1"
        );
        tx.phase(Phase::Questions { trial: 1 });
        assert!(!desk.trial_running());
        assert!(desk.answer(2, answers).is_err());
        desk.answer(1, answers).expect("asked");
        assert_eq!(
            tx.events.try_recv().ok(),
            Some(DeskEvent::Answers { trial: 1, answers })
        );
        for _ in 0..EVENTS {
            desk.answer(1, answers).expect("queued");
        }
        assert!(matches!(desk.answer(1, answers), Err(DeskRefusal::Busy)));
    }

    #[tokio::test]
    async fn the_session_waits_for_its_own_trials_start_and_answers() {
        let (desk, mut tx) = desk("P07", &SessionConfig::default());
        tx.phase(Phase::Questions { trial: 1 });
        let answers = Likert {
            q1: 1,
            q2: 7,
            q3: 3,
        };
        desk.events
            .try_send(DeskEvent::Start { trial: 1 })
            .expect("room");
        desk.events
            .try_send(DeskEvent::Answers { trial: 0, answers })
            .expect("room");
        desk.answer(1, answers).expect("asked");
        assert_eq!(tx.answered(1).await.expect("answered"), answers);
        tx.status.send_modify(|s| {
            s.rows = vec![Row {
                planned: planned(1),
                earlier: false,
                time_s: Some(4.5),
                success: Some(false),
                answers: Some(answers),
            }]
        });
        let shown = desk.json();
        assert_eq!(shown["phase"], "questions");
        assert_eq!(shown["trial"], 1);
        assert_eq!(shown["participant"], "P07");
        assert_eq!(shown["trials"][0]["item"], "bottle");
        assert_eq!(shown["trials"][0]["method"], "ftm");
        assert_eq!(shown["trials"][0]["answers"], json!([1, 7, 3]));
        drop(desk);
        assert!(tx.started(2).await.is_err(), "no console, no start");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 1)]
    async fn a_trial_ends_when_its_item_is_in_the_bin_and_notes_the_robots_pick() {
        use atmas_proto::bus::{self, ZenohSettings};
        use atmas_proto::msg::{IntentUpdate, PickPhase, WorldReport};
        let session = bus::open(&ZenohSettings::default())
            .await
            .expect("a lone peer");
        let keys = Keys::new("unit").expect("a site");
        let commands = Commands::declare(&session, &keys, "r1", "P07")
            .await
            .expect("publishers");
        let scene = atmas_testkit::shelf_scene("r1");
        let goal = &scene.goals[1];
        let target = goal.pose.position;
        let planned = Planned {
            trial: 4,
            method: Method::Va,
            target: goal.id,
            item: goal.name.clone(),
        };
        let (seen_tx, mut seen) = watch::channel(crate::seen::Seen::default());
        let (_desk, tx) = desk("P07", &SessionConfig::default());
        let state = |seq, at: [f64; 3]| atmas_testkit::robot_state("r1").seq(seq).ee_at(at).build();
        let far = [target[0] - 0.4, target[1], target[2]];
        let near = [target[0] - 0.1, target[1], target[2]];
        let feed = async {
            let put = |s: RobotState| seen_tx.send_modify(|x| x.state = Some(s));
            put(state(1, far));
            tokio::time::sleep(Duration::from_millis(100)).await;
            put(state(2, far));
            tokio::time::sleep(Duration::from_millis(100)).await;
            seen_tx.send_modify(|x| {
                x.intent = Some((
                    Instant::now(),
                    IntentUpdate {
                        robot: "r1".into(),
                        seq: 1,
                        state_seq: 2,
                        state_stamp_ns: 0,
                        library_version: 1,
                        beliefs: Vec::new(),
                        predicted: Some(planned.target),
                        confidence: 0.9,
                    },
                ))
            });
            let mut picking = state(3, near);
            picking.autonomy = Autonomy::Executing {
                goal: planned.target,
                phase: PickPhase::Retreat,
            };
            put(picking);
            tokio::time::sleep(Duration::from_millis(100)).await;
            let mut binned = state(4, near);
            binned.world = Some(WorldReport {
                collisions: 2,
                in_bin: vec![planned.target],
            });
            put(binned);
        };
        let config = SessionConfig {
            time_limit_s: 20.0,
            ..SessionConfig::default()
        };
        let (result, ()) = tokio::join!(
            one(
                &commands, &mut seen, &config, &planned, 1, &scene, "P07", &tx
            ),
            feed
        );
        let result = result.expect("the trial ends");
        assert!(result.success, "{result:?}");
        assert!(result.autonomous, "the robot picked it");
        assert_eq!(result.predicted_at_half, Some(true));
        assert_eq!(result.collisions, 2);
        assert_eq!((result.trial, result.method), (4, Method::Va));
        assert!(result.duration_s < 10.0, "{result:?}");
        assert_eq!(result.answers, None, "asked after");

        let (seen_tx, mut seen) = watch::channel(crate::seen::Seen::default());
        seen_tx.send_modify(|x| x.state = Some(state(9, far)));
        let short = SessionConfig {
            time_limit_s: 0.3,
            ..SessionConfig::default()
        };
        let timed_out = one(
            &commands, &mut seen, &short, &planned, 1, &scene, "P07", &tx,
        )
        .await
        .expect("the trial ends");
        assert!(!timed_out.success && !timed_out.autonomous, "{timed_out:?}");
        assert!(timed_out.duration_s >= 0.3, "{timed_out:?}");
        assert_eq!(timed_out.predicted_at_half, None, "never half-way");
        drop(seen_tx);
        bus::close(&session, Duration::from_secs(1)).await;
    }

    #[test]
    fn a_session_resumed_past_its_end_is_refused() {
        let config = SessionConfig {
            trials_per_method: 1,
            resume_after: 4,
            ..SessionConfig::default()
        };
        let refused = config.validate().expect_err("3 trials").to_string();
        assert!(refused.contains("resume_after"), "{refused}");
        SessionConfig {
            resume_after: 3,
            ..config
        }
        .validate()
        .expect("all done is a session to finish");
    }
}
