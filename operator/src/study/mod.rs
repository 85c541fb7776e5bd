//! Study trials, as in the paper's protocol: run by the simulated participant
//! ([`simulated`]) or by a person at the console ([`person`]).
//!
//! Either way a trial resets the robot's world (a query to the edge), takes its method and
//! target item from a seeded schedule, announces its start on the bus (the cloud starts the
//! robot's predictor afresh), and ends when the target is in the bin ([`placed`]: the
//! simulator's word, or a real arm's for its own picks) or the time limit passes.
//! Its result is published for whoever records the study.

pub(crate) mod person;
mod placed;
pub(crate) mod simulated;

use std::time::Duration;

use atmas_proto::bus::{self, Publisher};
use atmas_proto::keys::Keys;
use atmas_proto::msg::{
    AutonomyAction, GoalId, Method, ResetDone, ResetRequest, RobotState, Scene, SceneRequest,
    TrialStart,
};
use rand::SeedableRng;
use rand::seq::{IndexedRandom, SliceRandom};
use rand_chacha::ChaCha8Rng;
use zenoh::Session;

use crate::Error;
use crate::command::Commands;
use crate::seen::SeenRx;

pub use person::SessionConfig;
pub use simulated::StudyConfig;

/// How long the first trial waits for the cloud to infer on the robot.
const CLOUD_PATIENCE: Duration = Duration::from_secs(10);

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

    /// The first `n` trials, for items of `scene`: what the same draws one after another give.
    fn plan(mut self, n: u32, scene: &Scene) -> Result<Vec<Planned>, Error> {
        let goals = item_ids(scene);
        (1..=n)
            .map(|trial| {
                let method = self.method();
                let target = self.target(&goals).ok_or_else(no_items)?;
                Ok(Planned {
                    trial,
                    method,
                    target,
                    item: item_name(scene, target),
                })
            })
            .collect()
    }
}

/// One trial of a schedule drawn ahead.
#[derive(Debug, Clone, PartialEq)]
pub struct Planned {
    /// Its number in the session, from 1.
    pub trial: u32,
    /// Its method.
    pub method: Method,
    /// The item to pick.
    pub target: GoalId,
    /// That item's name.
    pub item: String,
}

/// The names of the settings every study has, as a config file spells them: methods, trials
/// per method, time limit.
type ProtocolFields = [&'static str; 3];

/// Checks what every study's settings share, naming the first bad one by `fields`.
fn check_protocol(
    fields: ProtocolFields,
    methods: &[Method],
    per_method: u32,
    time_limit_s: f64,
) -> Result<(), Error> {
    let bad = |field, reason| Err(Error::Config { field, reason });
    if methods.is_empty() {
        return bad(fields[0], "names no method".into());
    }
    if !(1..=1000).contains(&per_method) {
        return bad(fields[1], format!("{per_method} is outside 1..=1000"));
    }
    if !(time_limit_s.is_finite() && time_limit_s > 0.0) {
        return bad(
            fields[2],
            format!("{time_limit_s} is not a positive duration"),
        );
    }
    Ok(())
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

/// Asks the robot `commands` drive for a new trial, as the station they come from.
async fn reset(session: &Session, keys: &Keys, commands: &Commands) -> Result<ResetDone, Error> {
    let robot = commands.robot();
    let request = &ResetRequest {
        robot: robot.to_owned(),
    };
    Ok(bus::query(
        session,
        &keys.reset_service(robot, commands.station()),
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

/// Says on the bus that trial `planned` of `operator` begins on `robot`, whose world was
/// reset as of `reset`.
async fn announce(
    starts: &Publisher<TrialStart>,
    robot: &str,
    operator: &str,
    planned: &Planned,
    reset: &ResetDone,
) -> Result<(), Error> {
    starts
        .put(&TrialStart {
            robot: robot.to_owned(),
            operator: operator.to_owned(),
            trial: planned.trial,
            method: planned.method,
            target: planned.target,
            reset_seq: reset.state_seq,
            stamp_ns: atmas_proto::time::now_ns(),
        })
        .await?;
    Ok(())
}

/// The first state of the world reset as of state `reset_seq`.
async fn first_state(seen: &mut SeenRx, reset_seq: u64) -> Result<RobotState, Error> {
    loop {
        if let Some(s) = seen
            .borrow_and_update()
            .state
            .clone()
            .filter(|s| s.seq > reset_seq)
        {
            return Ok(s);
        }
        seen.changed().await.map_err(|_| closed())?;
    }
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

fn item_ids(scene: &Scene) -> Vec<GoalId> {
    scene.goals.iter().map(|g| g.id).collect()
}

fn item_name(scene: &Scene, goal: GoalId) -> String {
    scene
        .goals
        .iter()
        .find(|g| g.id == goal)
        .map_or_else(String::new, |g| g.name.clone())
}

fn no_items() -> Error {
    Error::Config {
        field: "scene",
        reason: "the robot's scene has no items to pick".into(),
    }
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

    #[test]
    fn a_plan_drawn_ahead_is_the_trials_drawn_one_by_one_with_the_items_names() {
        let scene = atmas_testkit::shelf_scene("r1");
        let goals = item_ids(&scene);
        let mut one_by_one = Schedule::new(5, &Method::ALL, 2);
        let drawn: Vec<(Method, GoalId)> = (0..6)
            .map(|_| {
                let m = one_by_one.method();
                (m, one_by_one.target(&goals).expect("items"))
            })
            .collect();
        let plan = Schedule::new(5, &Method::ALL, 2)
            .plan(6, &scene)
            .expect("a plan");
        let planned: Vec<(Method, GoalId)> = plan.iter().map(|p| (p.method, p.target)).collect();
        assert_eq!(planned, drawn);
        assert_eq!(
            plan.iter().map(|p| p.trial).collect::<Vec<_>>(),
            [1, 2, 3, 4, 5, 6]
        );
        assert!(plan.iter().all(|p| p.item == item_name(&scene, p.target)));
        assert!(plan.iter().all(|p| !p.item.is_empty()));
        let empty = Scene {
            goals: Vec::new(),
            ..scene
        };
        assert!(Schedule::new(5, &Method::ALL, 2).plan(1, &empty).is_err());
    }
}
