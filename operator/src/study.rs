//! The study harness: trials with the simulated participant, as in the paper's protocol.
//!
//! Each trial resets the robot's world (a query to the edge), picks the method and the target
//! item from a seeded schedule, lets the participant work at 100 Hz through the same teleop
//! and autonomy path a person uses, and ends when the target is in the bin or the time limit
//! passes. Its result is published for whoever records the study.

use std::time::{Duration, Instant};

use atmas_proto::bus::{self, Publisher};
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{
    AutonomyAction, GoalId, Method, ResetDone, ResetRequest, RobotState, Scene, SceneRequest,
    TrialResult, TrialStart,
};
use rand::SeedableRng;
use rand::seq::{IndexedRandom, SliceRandom};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tokio::time::MissedTickBehavior;
use zenoh::Session;

use crate::Error;
use crate::command::Commands;
use crate::participant::{HumanModel, Participant, View};
use crate::seen::{SeenRx, SeenTx};

/// How long the first trial waits for the cloud to infer on the robot.
const CLOUD_PATIENCE: Duration = Duration::from_secs(10);

/// How the simulated participant's trials run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StudyConfig {
    /// Seed of the schedule and of the participant.
    pub seed: u64,
    /// The methods to run; several are interleaved as the paper's protocol does.
    pub methods: Vec<Method>,
    /// Trials of each method in a round: the paper's 15 trials are one round of 5 each.
    pub trials_per_method: u32,
    /// Trials before the participant stops; none runs until the node stops.
    pub trials: Option<u32>,
    /// Trials of the schedule already run (a session resumed): they are drawn, not run, so
    /// that the rest of the schedule is what it would have been.
    pub resume_after: u32,
    /// A trial that has not put its item in the bin by then fails, s.
    pub time_limit_s: f64,
    /// How the participant moves.
    pub model: HumanModel,
}

impl Default for StudyConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            methods: Method::ALL.to_vec(),
            trials_per_method: 5,
            trials: None,
            resume_after: 0,
            time_limit_s: 60.0,
            model: HumanModel::default(),
        }
    }
}

impl StudyConfig {
    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<(), Error> {
        if self.methods.is_empty() {
            return Err(Error::Config {
                field: "participant.methods",
                reason: "names no method".into(),
            });
        }
        if !(1..=1000).contains(&self.trials_per_method) {
            return Err(Error::Config {
                field: "participant.trials_per_method",
                reason: format!("{} is outside 1..=1000", self.trials_per_method),
            });
        }
        if !(self.time_limit_s.is_finite() && self.time_limit_s > 0.0) {
            return Err(Error::Config {
                field: "participant.time_limit_s",
                reason: format!("{} is not a positive duration", self.time_limit_s),
            });
        }
        self.model.validate()
    }
}

/// A participant's trials in order: rounds in which each method comes `per_method` times,
/// shuffled, as in the paper's within-subjects protocol (15 trials, 5 per method,
/// randomised), each for a random item. One seeded generator draws both, a trial's method
/// first, so the same seed gives the same session.
#[derive(Debug)]
struct Schedule {
    rng: ChaCha8Rng,
    methods: Vec<Method>,
    per_method: u32,
    round: Vec<Method>,
}

impl Schedule {
    fn new(seed: u64, methods: &[Method], per_method: u32) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            methods: methods.to_vec(),
            per_method,
            round: Vec::new(),
        }
    }

    /// The next trial's method.
    fn method(&mut self) -> Method {
        if self.round.is_empty() {
            for &m in &self.methods {
                self.round
                    .extend(std::iter::repeat_n(m, self.per_method as usize));
            }
            self.round.shuffle(&mut self.rng);
        }
        // A round was just filled if it was empty, and methods is not.
        self.round.pop().unwrap_or(Method::Va)
    }

    /// That trial's item, of `goals`.
    fn target(&mut self, goals: &[GoalId]) -> Option<GoalId> {
        goals.choose(&mut self.rng).copied()
    }
}

/// Runs trials until `config.trials` are done or `stop` resolves.
pub(crate) async fn run(
    session: &Session,
    keys: &Keys,
    operator: &str,
    config: &StudyConfig,
    commands: &Commands,
    seen: &mut SeenRx,
    method_tx: &SeenTx,
) -> Result<(), Error> {
    let robot = commands.robot().to_owned();
    let results = Publisher::declare(session, keys.trials_port(operator)).await?;
    let starts = Publisher::declare(session, keys.port(&robot, port::TRIAL)).await?;
    let mut schedule = Schedule::new(config.seed, &config.methods, config.trials_per_method);
    let mut trial = 0u32;
    ready(seen).await?;
    if config.resume_after > 0 {
        let goals = item_ids(&scene(session, keys, &robot).await?);
        while trial < config.resume_after {
            trial += 1;
            schedule.method();
            schedule.target(&goals);
        }
        tracing::info!(trial, "resuming after the trials already run");
    }
    while config.trials.is_none_or(|n| trial < n) {
        let reset = match reset(session, keys, &robot).await {
            Ok(done) => done,
            Err(e) => {
                let next = trial + 1;
                tracing::warn!("trial {next}: the robot did not reset ({e}); retrying in 1 s");
                tokio::time::sleep(Duration::from_secs(1)).await;
                continue;
            }
        };
        // Drawn once the robot is reset: a failed reset leaves the schedule as it was.
        trial += 1;
        let method = schedule.method();
        method_tx.send_modify(|s| s.method = Some(method));
        let scene = scene(session, keys, &robot).await?;
        let Some(target) = schedule.target(&item_ids(&scene)) else {
            return Err(Error::Config {
                field: "scene",
                reason: "the robot's scene has no items to pick".into(),
            });
        };
        let seed = config
            .seed
            .wrapping_mul(1_000_003)
            .wrapping_add(u64::from(trial));
        // The trial's boundary on the bus: the cloud starts this robot's predictor afresh.
        starts
            .put(&TrialStart {
                robot: robot.clone(),
                operator: operator.to_owned(),
                trial,
                method,
                target,
                reset_seq: reset.state_seq,
                stamp_ns: atmas_proto::time::now_ns(),
            })
            .await?;
        let result = one(
            commands,
            seen,
            config,
            Trial {
                number: trial,
                method,
                target,
                seed,
                reset_seq: reset.state_seq,
                scene: &scene,
                operator,
            },
        )
        .await?;
        tracing::info!(
            trial, method = method.as_str(), target = %result.target_name,
            seconds = result.duration_s, collisions = result.collisions,
            success = result.success, "trial done"
        );
        results.put(&result).await?;
    }
    Ok(())
}

/// What one trial is.
#[derive(Debug)]
struct Trial<'a> {
    number: u32,
    method: Method,
    target: GoalId,
    seed: u64,
    /// States after this one are of the new trial's world.
    reset_seq: u64,
    scene: &'a Scene,
    operator: &'a str,
}

async fn one(
    commands: &Commands,
    seen: &mut SeenRx,
    config: &StudyConfig,
    trial: Trial<'_>,
) -> Result<TrialResult, Error> {
    // The first state of the new world.
    let first = loop {
        if let Some(s) = seen
            .borrow_and_update()
            .state
            .clone()
            .filter(|s| s.seq > trial.reset_seq)
        {
            break s;
        }
        seen.changed().await.map_err(|_| closed())?;
    };
    let mut participant = Participant::new(
        config.model,
        trial.seed,
        trial.method,
        trial.scene,
        trial.target,
        &first,
    )?;
    let started = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    tick.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut at_half = None;
    let mut last = first;
    let success = loop {
        tick.tick().await;
        let t = started.elapsed().as_secs_f64();
        let action = {
            let seen = seen.borrow();
            if let Some(s) = seen.state.as_ref().filter(|s| s.seq > trial.reset_seq) {
                last = s.clone();
            }
            let intent = seen.intent_since(trial.reset_seq);
            if at_half.is_none() && participant.progress(last.ee.position) >= 0.5 {
                at_half = Some(intent.and_then(|i| i.predicted).map(|g| g == trial.target));
            }
            let view = View {
                t,
                state: &last,
                intent,
                plan: seen.plan_since(started).filter(|_| intent.is_some()),
            };
            participant.step(&view)
        };
        if last
            .world
            .as_ref()
            .is_some_and(|w| w.in_bin.contains(&trial.target))
        {
            break true;
        }
        if t > config.time_limit_s {
            break false;
        }
        if let Some(request) = action.request {
            commands.request(request).await?;
        }
        commands
            .hand(action.hand, action.clutch, action.grip, 0)
            .await?;
    };
    let_go(commands, &last, success).await?;
    let target_name = trial
        .scene
        .goals
        .iter()
        .find(|g| g.id == trial.target)
        .map_or_else(String::new, |g| g.name.clone());
    Ok(TrialResult {
        operator: trial.operator.to_owned(),
        robot: commands.robot().to_owned(),
        trial: trial.number,
        method: trial.method,
        target: trial.target,
        target_name,
        duration_s: started.elapsed().as_secs_f64(),
        collisions: last.world.as_ref().map_or(0, |w| w.collisions),
        success,
        predicted_at_half: at_half.flatten(),
        changed_mind: participant.changed_mind(),
        autonomous: success && participant.handed_over(),
    })
}

/// Waits for the robot to be there, and a while for the cloud to serve it: a trial started
/// before the cloud knows the robot has no trace.
async fn ready(seen: &mut SeenRx) -> Result<(), Error> {
    while seen.borrow_and_update().state.is_none() {
        seen.changed().await.map_err(|_| closed())?;
    }
    let cloud = async {
        while seen.borrow_and_update().intent.is_none() {
            seen.changed().await.map_err(|_| closed())?;
        }
        Ok::<(), Error>(())
    };
    match tokio::time::timeout(CLOUD_PATIENCE, cloud).await {
        Ok(served) => served,
        Err(_) => {
            tracing::warn!("no prediction from the cloud yet; the trials go on without traces");
            Ok(())
        }
    }
}

async fn reset(session: &Session, keys: &Keys, robot: &str) -> Result<ResetDone, Error> {
    let request = &ResetRequest {
        robot: robot.to_owned(),
    };
    Ok(bus::query(
        session,
        &keys.reset_service(robot),
        request,
        Duration::from_secs(5),
    )
    .await?)
}

async fn scene(session: &Session, keys: &Keys, robot: &str) -> Result<Scene, Error> {
    let request = &SceneRequest {};
    Ok(bus::query(
        session,
        &keys.scene_service(robot),
        request,
        Duration::from_secs(5),
    )
    .await?)
}

fn item_ids(scene: &Scene) -> Vec<GoalId> {
    scene.goals.iter().map(|g| g.id).collect()
}

/// Lets go of the arm before the next trial resets it, and takes back a pick still under way.
async fn let_go(commands: &Commands, last: &RobotState, success: bool) -> Result<(), Error> {
    let here = atmas_proto::msg::Pose::at(last.ee.position);
    commands.hand(here, false, false, 0).await?;
    if !success {
        commands.request(AutonomyAction::Revoke).await?;
    }
    Ok(())
}

fn closed() -> Error {
    Error::Stopped("it no longer watches its robot")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_round_has_its_trials_of_each_method_in_a_seeded_order() {
        let goals = [1, 2, 3];
        let session = |seed| -> Vec<(Method, Option<GoalId>)> {
            let mut s = Schedule::new(seed, &Method::ALL, 5);
            (0..30).map(|_| (s.method(), s.target(&goals))).collect()
        };
        let first = session(7);
        for round in first.chunks(15) {
            for m in Method::ALL {
                assert_eq!(round.iter().filter(|(x, _)| *x == m).count(), 5);
            }
        }
        assert_eq!(first, session(7));
        assert_ne!(first, session(8));
        assert_ne!(first[..5], first[5..10], "shuffled, not blocked");
        assert!(
            first
                .iter()
                .all(|(_, g)| g.is_some_and(|g| goals.contains(&g)))
        );
        let mut two = Schedule::new(7, &Method::ALL, 2);
        let round: Vec<Method> = (0..6).map(|_| two.method()).collect();
        assert_eq!(round.iter().filter(|&&m| m == Method::Va).count(), 2);
    }

    #[test]
    fn a_resumed_session_goes_on_with_the_schedule_it_had() {
        let goals = [1, 2, 3];
        let mut whole = Schedule::new(3, &Method::ALL, 5);
        let all: Vec<(Method, Option<GoalId>)> = (0..15)
            .map(|_| (whole.method(), whole.target(&goals)))
            .collect();
        let mut resumed = Schedule::new(3, &Method::ALL, 5);
        for _ in 0..6 {
            resumed.method();
            resumed.target(&goals);
        }
        let rest: Vec<(Method, Option<GoalId>)> = (0..9)
            .map(|_| (resumed.method(), resumed.target(&goals)))
            .collect();
        assert_eq!(rest, all[6..]);
    }
}
