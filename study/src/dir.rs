//! A study on disk: what it is (`study.json`), one line per finished trial (`trials.jsonl`,
//! appended and synced as each trial ends, so an interrupted study loses nothing and resumes
//! at its next trial), and each trial's belief over time (`traces/<participant>-<trial>.json`).

use std::collections::HashMap;
use std::collections::hash_map::Entry;
use std::io::Write as _;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use atmas_operator::HumanModel;
use atmas_proto::msg::{GoalId, Method, TrialResult, TrialTrace};
use serde::{Deserialize, Serialize};

use crate::Error;

const STUDY: &str = "study.json";
const TRIALS: &str = "trials.jsonl";
const TRACES: &str = "traces";

/// Who took part.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StudyKind {
    /// Simulated participants, each a seeded draw of the participant model.
    Simulated,
    /// People at the console.
    People,
}

/// One participant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParticipantInfo {
    /// Their id (`P01`, …), also their station's id.
    pub id: String,
    /// The seed of their schedule (and, simulated, of their movements).
    pub seed: u64,
    /// The participant model they were drawn as, if simulated.
    pub model: Option<HumanModel>,
}

/// What a study is: kept in `study.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyInfo {
    /// Who took part.
    pub kind: StudyKind,
    /// The study's seed: each participant's is drawn from it.
    pub seed: u64,
    /// Trials of each method per participant.
    pub trials_per_method: u32,
    /// The methods, in the order the report lists them.
    pub methods: Vec<Method>,
    /// The participants.
    pub participants: Vec<ParticipantInfo>,
}

impl StudyInfo {
    /// Trials each participant runs.
    pub fn trials_each(&self) -> u32 {
        self.trials_per_method * self.methods.len() as u32
    }
}

/// One finished trial: a line of `trials.jsonl` and a row of the report's `trials.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRow {
    /// The participant.
    pub participant: String,
    /// The trial's number in their session, from 1.
    pub trial: u32,
    /// Its method.
    pub method: Method,
    /// The item's name.
    pub item: String,
    /// The item's goal id.
    pub target: GoalId,
    /// From the first command to the item in the bin (or the time limit), s.
    pub time_s: f64,
    /// Contact events during the trial.
    pub collisions: u64,
    /// The item ended in the bin within the time limit.
    pub success: bool,
    /// Usability, 1 (strongly disagree) to 7 (strongly agree); `None` when not asked.
    pub q1: Option<u8>,
    /// Feeling of control, 1 to 7.
    pub q2: Option<u8>,
    /// Responsiveness, 1 to 7.
    pub q3: Option<u8>,
    /// Whether the cloud predicted the item at half the reach.
    pub predicted_at_half: Option<bool>,
    /// The participant first reached for another item.
    pub changed_mind: bool,
    /// The robot finished the pick on its own.
    pub autonomous: bool,
}

impl TrialRow {
    /// The row of a trial result, with its answers if it has them.
    pub fn from_result(result: &TrialResult) -> Self {
        Self {
            participant: result.operator.clone(),
            trial: result.trial,
            method: result.method,
            item: result.target_name.clone(),
            target: result.target,
            time_s: result.duration_s,
            collisions: result.collisions,
            success: result.success,
            q1: result.answers.map(|a| a.q1),
            q2: result.answers.map(|a| a.q2),
            q3: result.answers.map(|a| a.q3),
            predicted_at_half: result.predicted_at_half,
            changed_mind: result.changed_mind,
            autonomous: result.autonomous,
        }
    }

    /// The Likert answers, if all three were given.
    pub fn answers(&self) -> Option<[u8; 3]> {
        Some([self.q1?, self.q2?, self.q3?])
    }
}

/// A study directory.
#[derive(Debug, Clone)]
pub struct StudyDir {
    path: PathBuf,
}

impl StudyDir {
    /// Opens `path` for `info`: a new directory is made; one that holds the same study is
    /// resumed; one that holds another study is refused.
    pub fn create(path: &Path, info: &StudyInfo) -> Result<Self, Error> {
        let dir = Self {
            path: path.to_owned(),
        };
        let file = dir.path.join(STUDY);
        if file.exists() {
            let held = dir.info()?;
            if &held != info {
                return Err(Error::Mismatch {
                    path: dir.path,
                    reason: format!(
                        "seed {} with {} participants, not seed {} with {}",
                        held.seed,
                        held.participants.len(),
                        info.seed,
                        info.participants.len()
                    ),
                });
            }
            return Ok(dir);
        }
        private_dir(&dir.path.join(TRACES)).map_err(|e| io(&dir.path, e))?;
        let text = serde_json::to_string_pretty(info).map_err(|e| format(&file, None, e))?;
        write_private(&file, &(text + "\n")).map_err(|e| io(&file, e))?;
        Ok(dir)
    }

    /// Opens `path` for a study with people that `participant` joins: a new directory is
    /// made; one that holds a study of the same design takes them in (they are added to
    /// `study.json` if they are new); one that holds another study, or the participant with
    /// another seed, is refused.
    pub fn join(
        path: &Path,
        design: &StudyInfo,
        participant: &ParticipantInfo,
    ) -> Result<Self, Error> {
        let file = path.join(STUDY);
        if !file.exists() {
            let info = StudyInfo {
                participants: vec![participant.clone()],
                ..design.clone()
            };
            return Self::create(path, &info);
        }
        let dir = Self {
            path: path.to_owned(),
        };
        let mut held = dir.info()?;
        let same = (held.kind, held.seed, held.trials_per_method, &held.methods)
            == (
                design.kind,
                design.seed,
                design.trials_per_method,
                &design.methods,
            );
        if !same {
            return Err(Error::Mismatch {
                path: dir.path,
                reason: format!(
                    "{:?} seed {} with {} trials per method, not {:?} seed {} with {}",
                    held.kind,
                    held.seed,
                    held.trials_per_method,
                    design.kind,
                    design.seed,
                    design.trials_per_method
                ),
            });
        }
        match held.participants.iter().find(|p| p.id == participant.id) {
            Some(p) if p == participant => return Ok(dir),
            Some(p) => {
                return Err(Error::Mismatch {
                    path: dir.path,
                    reason: format!("{} with seed {}, not {}", p.id, p.seed, participant.seed),
                });
            }
            None => held.participants.push(participant.clone()),
        }
        // Written aside and renamed over: an interrupted write leaves the study as it was.
        let text = serde_json::to_string_pretty(&held).map_err(|e| format(&file, None, e))?;
        let aside = path.join(format!("{STUDY}.new"));
        write_private(&aside, &(text + "\n")).map_err(|e| io(&aside, e))?;
        std::fs::rename(&aside, &file).map_err(|e| io(&file, e))?;
        Ok(dir)
    }

    /// The study at `path`, to read.
    pub fn open(path: &Path) -> Result<Self, Error> {
        let dir = Self {
            path: path.to_owned(),
        };
        dir.info()?;
        Ok(dir)
    }

    /// Where it is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What the study is.
    pub fn info(&self) -> Result<StudyInfo, Error> {
        let file = self.path.join(STUDY);
        let text = std::fs::read_to_string(&file).map_err(|e| io(&file, e))?;
        serde_json::from_str(&text).map_err(|e| format(&file, Some(e.line()), e))
    }

    /// Adds a finished trial, on disk before it returns.
    pub fn append(&self, row: &TrialRow) -> Result<(), Error> {
        let file = self.path.join(TRIALS);
        let line = serde_json::to_string(row).map_err(|e| format(&file, None, e))?;
        let mut out = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .mode(PRIVATE_FILE)
            .open(&file)
            .map_err(|e| io(&file, e))?;
        writeln!(out, "{line}").map_err(|e| io(&file, e))?;
        out.sync_data().map_err(|e| io(&file, e))
    }

    /// Every finished trial, in the order they finished. A trial kept twice (a person's,
    /// once as it ended and again with the answers; or one run again after a session was
    /// interrupted before its answers) is the last row kept of it.
    pub fn trials(&self) -> Result<Vec<TrialRow>, Error> {
        let file = self.path.join(TRIALS);
        let text = match std::fs::read_to_string(&file) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(io(&file, e)),
        };
        let mut rows: Vec<TrialRow> = Vec::new();
        let mut at: HashMap<(String, u32), usize> = HashMap::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let row: TrialRow =
                serde_json::from_str(line).map_err(|e| format(&file, Some(i + 1), e))?;
            if !row.time_s.is_finite() || row.time_s < 0.0 {
                return Err(format(&file, Some(i + 1), "time_s is not a duration"));
            }
            if let Some(q) = [row.q1, row.q2, row.q3]
                .into_iter()
                .flatten()
                .find(|q| !(1..=7).contains(q))
            {
                return Err(format(
                    &file,
                    Some(i + 1),
                    format!("answer {q} is not 1 to 7"),
                ));
            }
            match at.entry((row.participant.clone(), row.trial)) {
                Entry::Occupied(kept) => rows[*kept.get()] = row,
                Entry::Vacant(new) => {
                    new.insert(rows.len());
                    rows.push(row);
                }
            }
        }
        Ok(rows)
    }

    /// Keeps a trial's trace.
    pub fn write_trace(&self, participant: &str, trace: &TrialTrace) -> Result<(), Error> {
        let file = self.trace_path(participant, trace.trial);
        let text = serde_json::to_string(trace).map_err(|e| format(&file, None, e))?;
        write_private(&file, &text).map_err(|e| io(&file, e))
    }

    /// A trial's trace, if one was kept.
    pub fn trace(&self, participant: &str, trial: u32) -> Result<Option<TrialTrace>, Error> {
        let file = self.trace_path(participant, trial);
        let text = match std::fs::read_to_string(&file) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(io(&file, e)),
        };
        let trace: TrialTrace =
            serde_json::from_str(&text).map_err(|e| format(&file, Some(e.line()), e))?;
        atmas_proto::wire::Message::validate(&trace).map_err(|e| format(&file, None, e))?;
        Ok(Some(trace))
    }

    fn trace_path(&self, participant: &str, trial: u32) -> PathBuf {
        self.path
            .join(TRACES)
            .join(format!("{participant}-{trial:03}.json"))
    }
}

fn io(path: &Path, source: std::io::Error) -> Error {
    Error::Io {
        path: path.to_owned(),
        source,
    }
}

fn format(path: &Path, line: Option<usize>, reason: impl ToString) -> Error {
    Error::Format {
        path: path.to_owned(),
        line,
        reason: reason.to_string(),
    }
}

/// A study holds human subjects' data: its files are its owner's alone.
const PRIVATE_FILE: u32 = 0o600;
const PRIVATE_DIR: u32 = 0o700;

/// Makes `path` and the directories above it that are missing, each its owner's alone.
fn private_dir(path: &Path) -> std::io::Result<()> {
    use std::os::unix::fs::DirBuilderExt;
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(PRIVATE_DIR)
        .create(path)
}

/// Writes `text` to `path`, a file its owner's alone if it is made here.
fn write_private(path: &Path, text: &str) -> std::io::Result<()> {
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(PRIVATE_FILE)
        .open(path)?;
    file.write_all(text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn info(kind: StudyKind) -> StudyInfo {
        StudyInfo {
            kind,
            seed: 7,
            trials_per_method: 1,
            methods: Method::ALL.to_vec(),
            participants: vec![ParticipantInfo {
                id: "P01".into(),
                seed: 70,
                model: None,
            }],
        }
    }

    fn row(trial: u32) -> TrialRow {
        TrialRow {
            participant: "P01".into(),
            trial,
            method: Method::Va,
            item: "bottle".into(),
            target: 2,
            time_s: 12.5,
            collisions: 1,
            success: true,
            q1: Some(6),
            q2: Some(5),
            q3: None,
            predicted_at_half: Some(true),
            changed_mind: false,
            autonomous: true,
        }
    }

    #[test]
    fn trials_are_kept_as_they_finish_and_a_study_resumes_only_as_itself() {
        let tmp = tempfile::tempdir().expect("a directory");
        let path = tmp.path().join("study");
        let dir = StudyDir::create(&path, &info(StudyKind::People)).expect("made");
        dir.append(&row(1)).expect("kept");
        dir.append(&row(2)).expect("kept");
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = |p: &Path| std::fs::metadata(p).expect("there").permissions().mode() & 0o777;
            assert_eq!(mode(&path), 0o700, "the study's directory");
            assert_eq!(mode(&path.join(TRACES)), 0o700);
            assert_eq!(mode(&path.join(STUDY)), 0o600);
            assert_eq!(mode(&path.join(TRIALS)), 0o600);
        }
        let again = StudyDir::create(&path, &info(StudyKind::People)).expect("resumed");
        assert_eq!(again.trials().expect("read"), [row(1), row(2)]);
        let err = StudyDir::create(&path, &info(StudyKind::Simulated)).expect_err("another study");
        assert!(matches!(err, Error::Mismatch { .. }), "{err}");
    }

    #[test]
    fn people_join_a_study_one_by_one_and_a_trial_kept_again_is_its_last_row() {
        let tmp = tempfile::tempdir().expect("a directory");
        let path = tmp.path().join("people");
        let design = StudyInfo {
            participants: Vec::new(),
            ..info(StudyKind::People)
        };
        let p = |id: &str, seed| ParticipantInfo {
            id: id.into(),
            seed,
            model: None,
        };
        let dir = StudyDir::join(&path, &design, &p("P01", 70)).expect("made");
        StudyDir::join(&path, &design, &p("P02", 71)).expect("a second joins");
        StudyDir::join(&path, &design, &p("P01", 70)).expect("the first comes back");
        let ids: Vec<String> = dir
            .info()
            .expect("read")
            .participants
            .into_iter()
            .map(|p| p.id)
            .collect();
        assert_eq!(ids, ["P01", "P02"]);
        let reseeded = StudyDir::join(&path, &design, &p("P01", 1)).expect_err("another seed");
        assert!(
            reseeded.to_string().contains("P01 with seed 70"),
            "{reseeded}"
        );
        let longer = StudyInfo {
            trials_per_method: 5,
            ..design.clone()
        };
        assert!(StudyDir::join(&path, &longer, &p("P03", 72)).is_err());

        let unanswered = TrialRow {
            q1: None,
            q2: None,
            q3: None,
            ..row(1)
        };
        dir.append(&unanswered).expect("kept as it ended");
        dir.append(&row(2)).expect("kept");
        dir.append(&row(1)).expect("kept with the answers");
        assert_eq!(dir.trials().expect("read"), [row(1), row(2)]);
    }

    #[test]
    fn a_trace_is_kept_and_one_that_is_not_a_valid_trace_is_refused() {
        use atmas_proto::msg::TraceStep;
        let tmp = tempfile::tempdir().expect("a directory");
        let dir = StudyDir::create(tmp.path(), &info(StudyKind::Simulated)).expect("made");
        let mut trace = TrialTrace {
            robot: "arm-p01".into(),
            operator: "P01".into(),
            trial: 4,
            library_version: 1,
            goals: vec![1, 2],
            steps: vec![TraceStep {
                t_s: 0.1,
                probability: vec![0.3, 0.7],
                cumulative_cost: vec![1.0, 0.2],
            }],
            dropped: 0,
        };
        assert_eq!(dir.trace("P01", 4).expect("readable"), None);
        dir.write_trace("P01", &trace).expect("kept");
        assert_eq!(
            dir.trace("P01", 4).expect("readable").as_ref(),
            Some(&trace)
        );
        // Edited by hand: a goal's value gone.
        trace.steps[0].probability.pop();
        dir.write_trace("P01", &trace).expect("written as it is");
        assert!(matches!(dir.trace("P01", 4), Err(Error::Format { .. })));
    }

    #[test]
    fn a_broken_line_or_an_answer_off_the_scale_is_named_by_its_line() {
        let tmp = tempfile::tempdir().expect("a directory");
        let dir = StudyDir::create(tmp.path(), &info(StudyKind::People)).expect("made");
        dir.append(&row(1)).expect("kept");
        let trials = tmp.path().join(TRIALS);
        let good = std::fs::read_to_string(&trials).expect("read");
        std::fs::write(&trials, format!("{good}{{\"participant\":\n")).expect("written");
        match dir.trials() {
            Err(Error::Format { line: Some(2), .. }) => {}
            other => panic!("expected line 2 named, got {other:?}"),
        }
        let off = serde_json::to_string(&TrialRow {
            q2: Some(9),
            ..row(2)
        })
        .expect("json");
        std::fs::write(&trials, format!("{good}{off}\n")).expect("written");
        match dir.trials() {
            Err(Error::Format {
                line: Some(2),
                reason,
                ..
            }) => assert!(reason.contains('9')),
            other => panic!("expected the answer refused, got {other:?}"),
        }
    }
}
