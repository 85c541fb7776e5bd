//! The simulated participant's trials: it works each at 100 Hz through the same teleop and
//! autonomy path a person uses.

use std::time::{Duration, Instant};

use atmas_proto::bus::Publisher;
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{Method, Scene, TrialResult};
use serde::{Deserialize, Serialize};
use tokio::time::MissedTickBehavior;
use zenoh::Session;

use super::placed::Placed;
use super::{
    Planned, Schedule, announce, check_protocol, first_state, item_ids, item_name, let_go,
    no_items, ready, reset, scene,
};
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
        check_protocol(
            [
                "participant.methods",
                "participant.trials_per_method",
                "participant.time_limit_s",
            ],
            &self.methods,
            self.trials_per_method,
            self.time_limit_s,
        )?;
        self.model.validate()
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
        let reset = match reset(session, keys, commands).await {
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
        // Asked after the reset: where the items are now.
        let scene = scene(session, keys, &robot).await?;
        let target = schedule.target(&item_ids(&scene)).ok_or_else(no_items)?;
        let planned = Planned {
            trial,
            method,
            target,
            item: item_name(&scene, target),
        };
        method_tx.send_modify(|s| s.method = Some(method));
        let seed = config
            .seed
            .wrapping_mul(1_000_003)
            .wrapping_add(u64::from(trial));
        // The trial's boundary on the bus: the cloud starts this robot's predictor afresh.
        announce(&starts, &robot, operator, &planned, &reset).await?;
        let result = one(
            commands,
            seen,
            config,
            Trial {
                planned: &planned,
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
    planned: &'a Planned,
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
    let first = first_state(seen, trial.reset_seq).await?;
    let mut participant = Participant::new(
        config.model,
        trial.seed,
        trial.planned.method,
        trial.scene,
        trial.planned.target,
        &first,
    )?;
    let mut placed = Placed::new(trial.planned.target);
    if first.world.is_none() {
        tracing::info!(
            trial = trial.planned.trial,
            "the robot reports no world: the trial succeeds when its own pick of the target runs through the release"
        );
    }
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
                at_half = Some(
                    intent
                        .and_then(|i| i.predicted)
                        .map(|g| g == trial.planned.target),
                );
            }
            let view = View {
                t,
                state: &last,
                intent,
                plan: seen.plan_since(started).filter(|_| intent.is_some()),
            };
            participant.step(&view)
        };
        if placed.saw(&last) {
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
    Ok(TrialResult {
        operator: trial.operator.to_owned(),
        robot: commands.robot().to_owned(),
        trial: trial.planned.trial,
        method: trial.planned.method,
        target: trial.planned.target,
        target_name: trial.planned.item.clone(),
        duration_s: started.elapsed().as_secs_f64(),
        collisions: last.world.as_ref().map_or(0, |w| w.collisions),
        success,
        predicted_at_half: at_half.flatten(),
        changed_mind: participant.changed_mind(),
        autonomous: success && participant.handed_over(),
        answers: None,
    })
}
