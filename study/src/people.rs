//! A study with people: one participant's session at a time, run from the console, each
//! trial kept in the study directory as it ends and again once it is answered.
//!
//! The schedule is the participant's own, drawn from the study's seed and their id, so the
//! same command gives the same session, and a session interrupted before its end goes on at
//! the first trial not yet answered.

use std::collections::BTreeSet;
use std::path::Path;
use std::time::Duration;

use atmas_operator::{Planned, SessionConfig};
use atmas_proto::bus::{self, Subscription};
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{Method, SceneRequest, TrialResult, TrialTrace};
use zenoh::Session;

use crate::Error;
use crate::dir::{ParticipantInfo, StudyDir, StudyInfo, StudyKind, TrialRow};

/// How long the robot has to answer for its scene once the session starts.
const SCENE_PATIENCE: Duration = Duration::from_secs(60);

/// One participant's session.
#[derive(Debug, Clone)]
pub struct PeopleSession {
    /// The participant's id (`P07`), also their station's.
    pub participant: String,
    /// The study's seed; the participant's is drawn from it and their id.
    pub seed: u64,
    /// Trials of each method (the paper: 5).
    pub trials_per_method: u32,
    /// A trial that has not put its item in the bin by then fails, s.
    pub time_limit_s: f64,
}

impl PeopleSession {
    /// The paper's session for `participant`: 5 trials of each method, a minute a trial.
    pub fn paper(participant: &str, seed: u64) -> Self {
        Self {
            participant: participant.to_owned(),
            seed,
            trials_per_method: 5,
            time_limit_s: 60.0,
        }
    }

    /// Checks the settings as the participant's station will.
    pub fn validate(&self) -> Result<(), Error> {
        atmas_proto::validate::id("participant", &self.participant).map_err(|e| Error::Option {
            option: "participant",
            reason: e.to_string(),
        })?;
        self.station(0).validate().map_err(Error::Settings)
    }

    /// The participant's seed: the study's, mixed with their id (FNV-1a), so that each
    /// participant of a study has a schedule of their own and the same one every time.
    pub fn participant_seed(&self) -> u64 {
        let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
        for byte in self.participant.bytes() {
            hash ^= u64::from(byte);
            hash = hash.wrapping_mul(0x0100_0000_01b3);
        }
        hash ^ self.seed
    }

    /// What the study is, without its participants.
    fn design(&self) -> StudyInfo {
        StudyInfo {
            kind: StudyKind::People,
            seed: self.seed,
            trials_per_method: self.trials_per_method,
            methods: Method::ALL.to_vec(),
            participants: Vec::new(),
        }
    }

    /// What the station runs, after `answered` trials already done.
    fn station(&self, answered: u32) -> SessionConfig {
        SessionConfig {
            seed: self.participant_seed(),
            methods: Method::ALL.to_vec(),
            trials_per_method: self.trials_per_method,
            resume_after: answered,
            time_limit_s: self.time_limit_s,
        }
    }

    /// Joins the study at `out` (made if new) and says what the station runs: the whole
    /// session, or what is left of it.
    pub fn open(&self, out: &Path) -> Result<(StudyDir, SessionConfig), Error> {
        self.validate()?;
        let me = ParticipantInfo {
            id: self.participant.clone(),
            seed: self.participant_seed(),
            model: None,
        };
        let dir = StudyDir::join(out, &self.design(), &me)?;
        let answered: BTreeSet<u32> = dir
            .trials()?
            .into_iter()
            .filter(|r| r.participant == self.participant && r.answers().is_some())
            .map(|r| r.trial)
            .collect();
        // Resumed at the first trial not answered: the schedule runs in order.
        let done = (1..).take_while(|t| answered.contains(t)).count() as u32;
        Ok((dir, self.station(done)))
    }

    /// Starts listening on `session` for the participant's results and traces on `site`:
    /// before the station runs, so that none is missed.
    pub async fn listen(&self, session: &Session, site: &str) -> Result<Listening, Error> {
        let keys = Keys::new(site)?;
        Ok(Listening {
            participant: self.participant.clone(),
            results: Subscription::declare(session, keys.trials_port(&self.participant), 64)
                .await?,
            traces: Subscription::declare(session, keys.every_port(port::TRACE), 64).await?,
        })
    }
}

/// The session's schedule for the items of `robot` on `site`, once its edge answers.
pub async fn schedule(
    session: &Session,
    site: &str,
    robot: &str,
    station: &SessionConfig,
) -> Result<Vec<Planned>, Error> {
    let keys = Keys::new(site)?;
    let service = keys.scene_service(robot);
    let deadline = tokio::time::Instant::now() + SCENE_PATIENCE;
    let scene = loop {
        match bus::query(session, &service, &SceneRequest {}, Duration::from_secs(2)).await {
            Ok(scene) => break scene,
            Err(e) if tokio::time::Instant::now() >= deadline => {
                return Err(Error::Node {
                    node: format!("edge {robot}"),
                    reason: format!("no scene within {SCENE_PATIENCE:?}: {e}"),
                });
            }
            Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    };
    station.plan(&scene).map_err(Error::Settings)
}

/// A participant's results and traces, heard as the station publishes them.
#[derive(Debug)]
pub struct Listening {
    participant: String,
    results: Subscription<TrialResult>,
    traces: Subscription<TrialTrace>,
}

impl Listening {
    /// Keeps every result and trace in `dir` until the trials after `station.resume_after`
    /// are all answered; `progress` hears of each row as it is kept. Returns the trials
    /// answered now.
    pub async fn record(
        &mut self,
        dir: &StudyDir,
        station: &SessionConfig,
        mut progress: impl FnMut(&TrialRow),
    ) -> Result<u32, Error> {
        let wanted: BTreeSet<u32> = (station.resume_after + 1..=station.trials()).collect();
        let mut answered = BTreeSet::new();
        while answered != wanted {
            tokio::select! {
                Some(d) = self.results.recv() => {
                    let row = TrialRow::from_result(&d.msg);
                    dir.append(&row)?;
                    progress(&row);
                    if row.answers().is_some() && wanted.contains(&row.trial) {
                        answered.insert(row.trial);
                    }
                }
                Some(d) = self.traces.recv() => {
                    if d.msg.operator == self.participant {
                        dir.write_trace(&self.participant, &d.msg)?;
                    }
                }
                else => return Err(Error::Node {
                    node: "station".into(),
                    reason: "the bus closed".into(),
                }),
            }
        }
        Ok(answered.len() as u32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_participant_resumes_at_their_first_trial_not_answered() {
        let tmp = tempfile::tempdir().expect("a directory");
        let session = PeopleSession {
            trials_per_method: 1,
            ..PeopleSession::paper("P07", 3)
        };
        let (dir, station) = session.open(tmp.path()).expect("made");
        assert_eq!((station.resume_after, station.trials()), (0, 3));
        assert_eq!(station.seed, session.participant_seed());
        let other = PeopleSession::paper("P08", 3);
        assert_ne!(other.participant_seed(), session.participant_seed());
        let row = |trial, answers: Option<u8>| {
            let mut result = atmas_testkit::trial_result("P07", "arm", trial);
            result.answers = answers.map(|q| atmas_proto::msg::Likert {
                q1: q,
                q2: q,
                q3: q,
            });
            TrialRow::from_result(&result)
        };
        dir.append(&row(1, None)).expect("kept");
        dir.append(&row(1, Some(5))).expect("kept");
        dir.append(&row(2, None)).expect("kept");
        let (_, station) = session.open(tmp.path()).expect("resumed");
        assert_eq!(station.resume_after, 1, "trial 2 was never answered");
        let longer = PeopleSession {
            trials_per_method: 2,
            ..session.clone()
        };
        assert!(matches!(
            longer.open(tmp.path()),
            Err(Error::Mismatch { .. })
        ));
        let bad = PeopleSession {
            participant: "P/07".into(),
            ..session
        };
        assert!(
            bad.validate()
                .expect_err("no id")
                .to_string()
                .contains("--participant")
        );
    }
}
