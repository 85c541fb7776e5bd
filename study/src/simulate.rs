//! A study with simulated participants on one bus in one process: one cloud for the site
//! and, for each participant, a robot (the simulated edge, headless) and a station that runs
//! them through the study's schedule, every participant at once.

use std::collections::{BTreeMap, HashSet};
use std::path::Path;
use std::time::{Duration, Instant};

use atmas_cloud::CloudConfig;
use atmas_edge::{CameraConfig, EdgeConfig};
use atmas_operator::{ConsoleConfig, HumanModel, InputConfig, OperatorConfig, StudyConfig};
use atmas_proto::bus::Subscription;
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::Method;
use tokio::task::JoinSet;
use tokio_util::sync::CancellationToken;
use zenoh::Session;

use crate::Error;
use crate::dir::{ParticipantInfo, StudyDir, StudyInfo, StudyKind, TrialRow};
use crate::population::Population;

/// How long a trace may come after its trial's result.
const TRACE_GRACE: Duration = Duration::from_secs(3);

/// A simulated study.
#[derive(Debug, Clone)]
pub struct Simulation {
    /// The site the study runs on.
    pub site: String,
    /// How many participants.
    pub participants: u32,
    /// The study's seed: each participant's model and schedule are drawn from it.
    pub seed: u64,
    /// Trials of each method per participant (the paper: 5).
    pub trials_per_method: u32,
    /// A trial that has not put its item in the bin by then fails, s.
    pub time_limit_s: f64,
    /// The participant model the population varies around.
    pub base: HumanModel,
    /// How participants vary.
    pub population: Population,
}

impl Simulation {
    /// The paper's study: 7 participants, 5 trials of each method, a minute a trial.
    pub fn paper(seed: u64) -> Self {
        Self {
            site: "study".into(),
            participants: 7,
            seed,
            trials_per_method: 5,
            time_limit_s: 60.0,
            base: HumanModel::default(),
            population: Population::default(),
        }
    }

    /// What the study is, each participant drawn.
    pub fn info(&self) -> StudyInfo {
        let participants = (0..self.participants)
            .map(|i| {
                let (model, seed) = self.population.draw(&self.base, self.seed, i);
                ParticipantInfo {
                    id: participant_id(i),
                    seed,
                    model: Some(model),
                }
            })
            .collect();
        StudyInfo {
            kind: StudyKind::Simulated,
            seed: self.seed,
            trials_per_method: self.trials_per_method,
            methods: Method::ALL.to_vec(),
            participants,
        }
    }

    /// Checks the settings.
    pub fn validate(&self) -> Result<(), Error> {
        if !(1..=99).contains(&self.participants) {
            return Err(Error::Option {
                option: "participants",
                reason: format!("{} is outside 1..=99", self.participants),
            });
        }
        atmas_proto::validate::id("site", &self.site).map_err(|e| Error::Option {
            option: "site",
            reason: e.to_string(),
        })?;
        // The settings each station runs with, checked as the station checks them.
        self.study_config(0, self.base, 0)
            .validate()
            .map_err(Error::Settings)
    }

    /// What a participant's station runs: their seed and model, the study's schedule, and the
    /// trials they already ran.
    fn study_config(&self, seed: u64, model: HumanModel, resume_after: u32) -> StudyConfig {
        StudyConfig {
            seed,
            methods: Method::ALL.to_vec(),
            trials_per_method: self.trials_per_method,
            trials: Some(self.trials_per_method * Method::ALL.len() as u32),
            resume_after,
            time_limit_s: self.time_limit_s,
            model,
        }
    }

    /// Runs the study on `session` into `dir`, resuming where its trials stop: the nodes of
    /// the participants with trials left, until each has finished theirs. `progress` hears of
    /// each trial as it is kept. Returns the trials run now.
    pub async fn run(
        &self,
        session: &Session,
        dir: &StudyDir,
        mut progress: impl FnMut(&TrialRow),
    ) -> Result<usize, Error> {
        self.validate()?;
        let info = dir.info()?;
        let each = info.trials_each();
        let mut done: BTreeMap<String, u32> = BTreeMap::new();
        for row in dir.trials()? {
            *done.entry(row.participant).or_default() += 1;
        }
        let left: Vec<&ParticipantInfo> = info
            .participants
            .iter()
            .filter(|p| done.get(&p.id).copied().unwrap_or(0) < each)
            .collect();
        let wanted: usize = left
            .iter()
            .map(|p| (each - done.get(&p.id).copied().unwrap_or(0)) as usize)
            .sum();
        if wanted == 0 {
            return Ok(0);
        }
        let keys = Keys::new(&self.site)?;
        let mut results = Subscription::declare(session, keys.every_trial_port(), 1024).await?;
        let mut traces = Subscription::declare(session, keys.every_port(port::TRACE), 1024).await?;
        let stop = CancellationToken::new();
        let mut nodes = self.spawn(session, dir.path(), &left, &done, &stop);
        let ours: HashSet<&str> = left.iter().map(|p| p.id.as_str()).collect();
        let started = Instant::now();
        // Every trial of a participant runs one after another, the participants side by side.
        let per_participant = f64::from(each) * (self.time_limit_s + 15.0);
        let deadline = started + Duration::from_secs_f64(per_participant * 2.0 + 60.0);
        let (mut kept, mut traced) = (0usize, 0usize);
        let mut grace: Option<Instant> = None;
        let outcome = loop {
            let until = grace.map_or(deadline, |g| g.min(deadline));
            tokio::select! {
                Some(d) = results.recv() => {
                    if !ours.contains(d.msg.operator.as_str()) {
                        continue;
                    }
                    let row = TrialRow::from_result(&d.msg);
                    dir.append(&row)?;
                    progress(&row);
                    kept += 1;
                    if kept == wanted {
                        grace = Some(Instant::now() + TRACE_GRACE);
                    }
                }
                Some(d) = traces.recv() => {
                    if ours.contains(d.msg.operator.as_str()) {
                        dir.write_trace(&d.msg.operator, &d.msg)?;
                        traced += 1;
                        if kept == wanted && traced >= kept {
                            break Ok(kept);
                        }
                    }
                }
                Some(ended) = nodes.join_next() => {
                    let (node, result) = ended.unwrap_or_else(|e| ("a".into(), Err(e.to_string())));
                    break Err(Error::Node {
                        node,
                        reason: result.err().unwrap_or_else(|| "ended early".into()),
                    });
                }
                () = tokio::time::sleep_until(until.into()) => {
                    break if kept == wanted {
                        tracing::warn!("{} of {kept} traces arrived", traced);
                        Ok(kept)
                    } else {
                        Err(Error::Unfinished { done: kept, wanted, within: started.elapsed() })
                    };
                }
            }
        };
        stop.cancel();
        while let Some(ended) = nodes.join_next().await {
            if let Ok((node, Err(e))) = ended {
                tracing::warn!("the {node} node stopped with: {e}");
            }
        }
        outcome
    }

    /// Runs the study as [`Simulation::run`] does, on a bus of its own: no other site's nodes
    /// on it, and none of the default ports taken.
    pub async fn run_alone(
        &self,
        dir: &StudyDir,
        progress: impl FnMut(&TrialRow),
    ) -> Result<usize, Error> {
        let session = atmas_proto::bus::open(&atmas_proto::bus::ZenohSettings::default()).await?;
        let ran = self.run(&session, dir, progress).await;
        atmas_proto::bus::close(&session, Duration::from_secs(1)).await;
        ran
    }

    /// The cloud, and each participant's robot and station.
    fn spawn(
        &self,
        session: &Session,
        dir: &Path,
        left: &[&ParticipantInfo],
        done: &BTreeMap<String, u32>,
        stop: &CancellationToken,
    ) -> JoinSet<(String, Result<(), String>)> {
        let mut nodes = JoinSet::new();
        let cloud = CloudConfig {
            site: self.site.clone(),
            store: Some(dir.join("cloud.redb")),
            ..CloudConfig::default()
        };
        let (s, t) = (session.clone(), stop.clone());
        nodes.spawn(async move {
            let r = atmas_cloud::run(s, cloud, t.cancelled_owned()).await;
            ("cloud".to_owned(), r.map_err(|e| e.to_string()))
        });
        for p in left {
            let robot = format!("arm-{}", p.id.to_lowercase());
            let edge = EdgeConfig {
                site: self.site.clone(),
                robot: robot.clone(),
                // Headless: nobody looks, and rendering would take the participants' time.
                camera: CameraConfig {
                    enabled: false,
                    ..CameraConfig::default()
                },
                ..EdgeConfig::default()
            };
            let operator = OperatorConfig {
                site: self.site.clone(),
                id: p.id.clone(),
                robot: robot.clone(),
                console: ConsoleConfig {
                    enabled: false,
                    ..ConsoleConfig::default()
                },
                input: InputConfig::Participant(self.study_config(
                    p.seed,
                    p.model.unwrap_or(self.base),
                    done.get(&p.id).copied().unwrap_or(0),
                )),
                ..OperatorConfig::default()
            };
            let (s, t) = (session.clone(), stop.clone());
            nodes.spawn(async move {
                let r = atmas_edge::run(s, edge, t.cancelled_owned()).await;
                (format!("edge {robot}"), r.map_err(|e| e.to_string()))
            });
            let (s, t, id) = (session.clone(), stop.clone(), p.id.clone());
            nodes.spawn(async move {
                let r = atmas_operator::run(s, operator, t.cancelled_owned()).await;
                (format!("operator {id}"), r.map_err(|e| e.to_string()))
            });
        }
        nodes
    }
}

/// The id of participant `index` (from 0): `P01`, `P02`, …
pub fn participant_id(index: u32) -> String {
    format!("P{:02}", index + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_no_station_would_run_are_refused_by_name() {
        let ok = Simulation::paper(1);
        ok.validate().expect("the paper's study");
        let refused = |s: Simulation| s.validate().expect_err("refused").to_string();
        assert!(
            refused(Simulation {
                participants: 0,
                ..ok.clone()
            })
            .contains("--participants")
        );
        assert!(
            refused(Simulation {
                site: "a/b".into(),
                ..ok.clone()
            })
            .contains("--site")
        );
        let limit = refused(Simulation {
            time_limit_s: f64::NAN,
            ..ok.clone()
        });
        assert!(limit.contains("time_limit_s"), "{limit}");
        let per = refused(Simulation {
            trials_per_method: 0,
            ..ok.clone()
        });
        assert!(per.contains("trials_per_method"), "{per}");
        let mut base = ok.base;
        base.tolerance_m = -1.0;
        assert!(refused(Simulation { base, ..ok }).contains("tolerance_m"));
    }
}
