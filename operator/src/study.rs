//! The study harness: trials with the simulated participant, as in the paper's protocol.
//!
//! Each trial resets the robot's world (a query to the edge), picks the method and the target
//! item from a seeded schedule, lets the participant work at 100 Hz through the same teleop
//! and autonomy path a person uses, and ends when the target is in the bin or the time limit
//! passes. Its result is published for whoever records the study.

use std::time::{Duration, Instant};

use atmas_proto::bus::{self, Publisher};
use atmas_proto::keys::Keys;
use atmas_proto::msg::{
    AutonomyAction, GoalId, Method, ResetDone, ResetRequest, Scene, SceneRequest, TrialResult,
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

/// How the simulated participant's trials run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StudyConfig {
    /// Seed of the schedule and of the participant.
    pub seed: u64,
    /// The methods to run; several are interleaved as the paper's protocol does.
    pub methods: Vec<Method>,
    /// Trials before the participant stops; none runs until the node stops.
    pub trials: Option<u32>,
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
            trials: None,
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
        if !(self.time_limit_s.is_finite() && self.time_limit_s > 0.0) {
            return Err(Error::Config {
                field: "participant.time_limit_s",
                reason: format!("{} is not a positive duration", self.time_limit_s),
            });
        }
        self.model.validate()
    }
}

/// The order of methods: rounds in which each method comes five times, shuffled, as in the
/// paper's within-subjects protocol (15 trials, 5 per method, randomised).
fn schedule(rng: &mut ChaCha8Rng, methods: &[Method], round: &mut Vec<Method>) -> Method {
    if round.is_empty() {
        for &m in methods {
            round.extend(std::iter::repeat_n(m, 5));
        }
        round.shuffle(rng);
    }
    // A round was just filled if it was empty, and methods is not.
    round.pop().unwrap_or(Method::Va)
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
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut round = Vec::new();
    let mut trial = 0u32;
    // The first reset waits for the robot to be there.
    while seen.borrow_and_update().state.is_none() {
        seen.changed().await.map_err(|_| closed())?;
    }
    while config.trials.is_none_or(|n| trial < n) {
        trial += 1;
        let method = schedule(&mut rng, &config.methods, &mut round);
        method_tx.send_modify(|s| s.method = Some(method));
        let reset: ResetDone = match bus::query(
            session,
            &keys.reset_service(&robot),
            &ResetRequest {
                robot: robot.clone(),
            },
            Duration::from_secs(5),
        )
        .await
        {
            Ok(done) => done,
            Err(e) => {
                tracing::warn!("trial {trial}: the robot did not reset ({e}); retrying in 1 s");
                trial -= 1;
                tokio::time::sleep(Duration::from_secs(1)).await;
                continue;
            }
        };
        let scene: Scene = bus::query(
            session,
            &keys.scene_service(&robot),
            &SceneRequest {},
            Duration::from_secs(5),
        )
        .await?;
        let goals: Vec<GoalId> = scene.goals.iter().map(|g| g.id).collect();
        let Some(&target) = goals.choose(&mut rng) else {
            return Err(Error::Config {
                field: "scene",
                reason: "the robot's scene has no items to pick".into(),
            });
        };
        let seed = config
            .seed
            .wrapping_mul(1_000_003)
            .wrapping_add(u64::from(trial));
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
    // Let go of the arm before the next trial resets it.
    commands
        .hand(
            atmas_proto::msg::Pose::at(last.ee.position),
            false,
            false,
            0,
        )
        .await?;
    if !success {
        commands.request(AutonomyAction::Revoke).await?;
    }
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

fn closed() -> Error {
    Error::Stopped("it no longer watches its robot")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_round_has_five_trials_of_each_method_in_a_seeded_order() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut round = Vec::new();
        let first: Vec<Method> = (0..15)
            .map(|_| schedule(&mut rng, &Method::ALL, &mut round))
            .collect();
        for m in Method::ALL {
            assert_eq!(first.iter().filter(|&&x| x == m).count(), 5);
        }
        let mut again = ChaCha8Rng::seed_from_u64(7);
        let mut round = Vec::new();
        let replay: Vec<Method> = (0..15)
            .map(|_| schedule(&mut again, &Method::ALL, &mut round))
            .collect();
        assert_eq!(first, replay);
        assert_ne!(first[..5], first[5..10], "shuffled, not blocked");
    }
}
