//! The paper's analysis of a study (Section V): Table I, and the tests behind it.
//!
//! Each participant's trials are averaged per method first, then a repeated-measures ANOVA
//! tests time and collisions with participant as subject and method as the within factor (as
//! statsmodels' `AnovaRM` with `aggregate_func='mean'`), and Tukey's HSD compares the methods
//! on those per-participant means (as `scipy.stats.tukey_hsd` on the three groups). The Likert
//! items get the same ANOVA, and Friedman's test beside it, as ordinal data. A participant
//! missing a method (or an answer) is left out of that measure's tests, and the report says so.

use std::fmt::Write as _;
use std::path::Path;

use atmas_analysis::{
    ChiSquareTest, Comparison, Design, FTest, friedman, rm_anova, rm_anova_power, tukey_hsd,
};
use atmas_proto::msg::Method;
use serde_json::{Value, json};

use crate::Error;
use crate::dir::{StudyInfo, StudyKind, TrialRow};
use crate::figure::Figure;

/// A measure the tests run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Measure {
    /// Trial time, s.
    Time,
    /// Collisions (contact events).
    Collisions,
    /// Likert item q1, usability.
    Q1,
    /// Likert item q2, feeling of control.
    Q2,
    /// Likert item q3, responsiveness.
    Q3,
}

impl Measure {
    /// Every measure, in the report's order.
    pub const ALL: [Measure; 5] = [
        Measure::Time,
        Measure::Collisions,
        Measure::Q1,
        Measure::Q2,
        Measure::Q3,
    ];

    /// Its column name in `trials.csv`.
    pub const fn name(self) -> &'static str {
        match self {
            Measure::Time => "time_s",
            Measure::Collisions => "collisions",
            Measure::Q1 => "q1",
            Measure::Q2 => "q2",
            Measure::Q3 => "q3",
        }
    }

    const fn likert(self) -> bool {
        matches!(self, Measure::Q1 | Measure::Q2 | Measure::Q3)
    }

    fn of(self, row: &TrialRow) -> Option<f64> {
        match self {
            Measure::Time => Some(row.time_s),
            Measure::Collisions => Some(row.collisions as f64),
            Measure::Q1 => row.q1.map(f64::from),
            Measure::Q2 => row.q2.map(f64::from),
            Measure::Q3 => row.q3.map(f64::from),
        }
    }
}

/// One method's column of Table I.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodSummary {
    /// The method.
    pub method: Method,
    /// Its trials.
    pub trials: usize,
    /// Trials that put the item in the bin in time.
    pub successes: usize,
    /// Mean trial time, s.
    pub time_mean: f64,
    /// Sample standard deviation of the trial time, s.
    pub time_sd: f64,
    /// Median collisions per trial.
    pub collisions_median: f64,
    /// Mean collisions per trial.
    pub collisions_mean: f64,
    /// Median answer to q1, q2, q3, where any were given.
    pub likert_medians: [Option<f64>; 3],
}

/// The tests on one measure.
#[derive(Debug, Clone)]
pub struct MeasureTests {
    /// The measure.
    pub measure: Measure,
    /// Participants in the tests: those with a value under every method.
    pub participants: Vec<String>,
    /// The repeated-measures ANOVA, or why it could not be computed.
    pub anova: Result<FTest, String>,
    /// Tukey's HSD between the methods (time and collisions).
    pub tukey: Option<Result<Vec<Comparison>, String>>,
    /// Friedman's test (Likert items).
    pub friedman: Option<Result<ChiSquareTest, String>>,
}

/// A study's analysis.
#[derive(Debug, Clone)]
pub struct Report {
    /// "simulated participants" or "N participants", as the data is.
    pub label: String,
    /// The methods, in the report's order.
    pub methods: Vec<Method>,
    /// Table I.
    pub summaries: Vec<MethodSummary>,
    /// The tests, measure by measure; Likert items only where answers were given.
    pub tests: Vec<MeasureTests>,
    /// The design the time test had, and its power to detect a medium (f = 0.25) and a
    /// large (f = 0.40) effect.
    pub power: Option<(Design, [f64; 2])>,
}

/// Cohen's medium and large effect sizes f, for the power the sample gives.
pub const EFFECTS: [f64; 2] = [0.25, 0.40];

impl Report {
    /// Analyses `rows` of the study `info`.
    pub fn new(info: &StudyInfo, rows: &[TrialRow]) -> Result<Self, Error> {
        if rows.is_empty() {
            return Err(Error::Option {
                option: "dir",
                reason: "the study has no finished trials".into(),
            });
        }
        let participants: Vec<String> = {
            let mut ids: Vec<String> = rows.iter().map(|r| r.participant.clone()).collect();
            ids.sort();
            ids.dedup();
            ids
        };
        let n = participants.len();
        let plural = if n == 1 { "" } else { "s" };
        let label = match info.kind {
            StudyKind::Simulated => format!("{n} simulated participant{plural}"),
            StudyKind::People => format!("{n} participant{plural}"),
        };
        let summaries = info.methods.iter().map(|&m| summary(m, rows)).collect();
        let tests: Vec<MeasureTests> = Measure::ALL
            .into_iter()
            .filter(|m| !m.likert() || rows.iter().any(|r| m.of(r).is_some()))
            .map(|m| measure_tests(m, &info.methods, &participants, rows))
            .collect();
        // G*Power's default correlation between repeated measures: the power is stated for
        // it, not estimated from the sample.
        let power = tests.first().and_then(|time| {
            let design = Design {
                subjects: time.participants.len(),
                conditions: info.methods.len(),
                correlation: 0.5,
                alpha: 0.05,
            };
            let medium = rm_anova_power(&design, EFFECTS[0]).ok()?;
            let large = rm_anova_power(&design, EFFECTS[1]).ok()?;
            Some((design, [medium, large]))
        });
        Ok(Self {
            label,
            methods: info.methods.clone(),
            summaries,
            tests,
            power,
        })
    }

    /// Everything, machine-readable.
    pub fn to_json(&self) -> Value {
        let methods: Vec<&str> = self.methods.iter().map(|m| upper(*m)).collect();
        json!({
            "label": self.label,
            "methods": methods,
            "table": self.summaries.iter().map(|s| json!({
                "method": upper(s.method),
                "trials": s.trials,
                "successes": s.successes,
                "time_mean_s": s.time_mean,
                "time_sd_s": s.time_sd,
                "collisions_median": s.collisions_median,
                "collisions_mean": s.collisions_mean,
                "q1_median": s.likert_medians[0],
                "q2_median": s.likert_medians[1],
                "q3_median": s.likert_medians[2],
            })).collect::<Vec<_>>(),
            "power": self.power.map(|(d, [medium, large])| json!({
                "subjects": d.subjects,
                "conditions": d.conditions,
                "correlation": d.correlation,
                "alpha": d.alpha,
                "f_0.25": medium,
                "f_0.40": large,
            })),
            "tests": self.tests.iter().map(|t| {
                let anova = match &t.anova {
                    Ok(f) => json!({ "f": f.f, "df_num": f.df_num, "df_den": f.df_den, "p": f.p }),
                    Err(why) => json!({ "not_computed": why }),
                };
                let tukey = t.tukey.as_ref().map(|r| match r {
                    Ok(pairs) => Value::Array(pairs.iter().map(|c| json!({
                        "a": upper(self.methods[c.a]),
                        "b": upper(self.methods[c.b]),
                        "difference": c.difference,
                        "p": c.p,
                        "ci95": [c.ci.0, c.ci.1],
                    })).collect()),
                    Err(why) => json!({ "not_computed": why }),
                });
                let friedman = t.friedman.as_ref().map(|r| match r {
                    Ok(c) => json!({ "statistic": c.statistic, "df": c.df, "p": c.p }),
                    Err(why) => json!({ "not_computed": why }),
                });
                json!({
                    "measure": t.measure.name(),
                    "participants": t.participants,
                    "rm_anova": anova,
                    "tukey_hsd": tukey,
                    "friedman": friedman,
                })
            }).collect::<Vec<_>>(),
        })
    }

    /// Table I as Markdown.
    pub fn table(&self) -> String {
        let mut t = String::from("| | ");
        let names: Vec<&str> = self.summaries.iter().map(|s| upper(s.method)).collect();
        t += &names.join(" | ");
        t += " |\n|---|";
        t += &"---|".repeat(names.len());
        t.push('\n');
        let row = |t: &mut String, label: &str, cell: &dyn Fn(&MethodSummary) -> String| {
            let cells: Vec<String> = self.summaries.iter().map(cell).collect();
            let _ = writeln!(t, "| {label} | {} |", cells.join(" | "));
        };
        row(&mut t, "trials (in the bin)", &|s| {
            format!("{} ({})", s.trials, s.successes)
        });
        row(&mut t, "time, s: mean (sd)", &|s| {
            let sd = if s.time_sd.is_finite() {
                format!("{:.2}", s.time_sd)
            } else {
                "–".into()
            };
            format!("{:.2} ({sd})", s.time_mean)
        });
        row(&mut t, "collisions: median (mean)", &|s| {
            format!("{} ({:.2})", s.collisions_median, s.collisions_mean)
        });
        for (i, q) in ["q1 usability", "q2 control", "q3 responsiveness"]
            .iter()
            .enumerate()
        {
            if self.summaries.iter().any(|s| s.likert_medians[i].is_some()) {
                row(&mut t, &format!("{q}: median"), &|s| {
                    s.likert_medians[i].map_or_else(|| "–".into(), |m| m.to_string())
                });
            }
        }
        t
    }

    /// The report's text: Table I, the tests in words, and `figures` (drawn beside it).
    pub fn markdown(&self, figures: &[Figure]) -> String {
        let mut md = format!(
            "# Study report: {}\n\n## Table I\n\n{}\n## Tests\n\n",
            self.label,
            self.table()
        );
        for t in &self.tests {
            let _ = write!(
                md,
                "- **{}** ({} participants): ",
                t.measure.name(),
                t.participants.len()
            );
            match &t.anova {
                Ok(f) => {
                    let _ = write!(
                        md,
                        "RM-ANOVA F({:.0}, {:.0}) = {:.2}, {}",
                        f.df_num,
                        f.df_den,
                        f.f,
                        p_text(f.p)
                    );
                }
                Err(why) => {
                    let _ = write!(md, "RM-ANOVA not computed ({why})");
                }
            }
            if let Some(Ok(c)) = &t.friedman {
                let _ = write!(
                    md,
                    "; Friedman χ²({:.0}) = {:.2}, {}",
                    c.df,
                    c.statistic,
                    p_text(c.p)
                );
            }
            md.push('\n');
            if let Some(tukey) = &t.tukey {
                match tukey {
                    Ok(pairs) => {
                        for c in pairs {
                            let _ = writeln!(
                                md,
                                "  - Tukey HSD {} − {}: {:+.3} (95 % CI {:.3} to {:.3}), {}",
                                upper(self.methods[c.a]),
                                upper(self.methods[c.b]),
                                c.difference,
                                c.ci.0,
                                c.ci.1,
                                p_text(c.p)
                            );
                        }
                    }
                    Err(why) => {
                        let _ = writeln!(md, "  - Tukey HSD not computed ({why})");
                    }
                }
            }
        }
        if let Some((d, [medium, large])) = self.power {
            let _ = writeln!(
                md,
                "\n## Power\n\nWith {} participants under {} methods, the repeated-measures ANOVA \
                 detects a medium effect (Cohen's f = 0.25) with probability {medium:.2} and a \
                 large one (f = 0.40) with probability {large:.2} (α = {}, correlation between \
                 a participant's measures {} assumed, sphericity assumed).",
                d.subjects, d.conditions, d.alpha, d.correlation
            );
        }
        if !figures.is_empty() {
            md.push_str("\n## Figures\n");
            for f in figures {
                let _ = write!(md, "\n{}\n\n![{}]({}.png)\n", f.caption, f.stem, f.stem);
            }
        }
        md
    }

    /// Writes `trials.csv`, `report.json`, `table1.md` and `report.md` into `out`, the last
    /// with `figures` (already drawn there).
    pub fn write(&self, rows: &[TrialRow], figures: &[Figure], out: &Path) -> Result<(), Error> {
        std::fs::create_dir_all(out).map_err(|source| Error::Io {
            path: out.to_owned(),
            source,
        })?;
        let put = |name: &str, text: String| {
            let path = out.join(name);
            std::fs::write(&path, text).map_err(|source| Error::Io { path, source })
        };
        put("trials.csv", trials_csv(rows))?;
        put("report.json", format!("{:#}\n", self.to_json()))?;
        put("table1.md", self.table())?;
        put("report.md", self.markdown(figures))
    }
}

/// The trials as CSV, the columns the paper's analysis names first.
pub fn trials_csv(rows: &[TrialRow]) -> String {
    let mut csv = String::from(
        "participant,trial,method,item,time_s,collisions,success,q1,q2,q3,predicted_at_half,changed_mind,autonomous\n",
    );
    let opt = |v: Option<u8>| v.map_or_else(String::new, |v| v.to_string());
    for r in rows {
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.participant,
            r.trial,
            upper(r.method),
            r.item,
            atmas_proto::table::number(r.time_s),
            r.collisions,
            r.success,
            opt(r.q1),
            opt(r.q2),
            opt(r.q3),
            r.predicted_at_half
                .map_or_else(String::new, |b| b.to_string()),
            r.changed_mind,
            r.autonomous
        );
    }
    csv
}

fn upper(m: Method) -> &'static str {
    match m {
        Method::Ftw => "FTW",
        Method::Ftm => "FTM",
        Method::Va => "VA",
    }
}

fn p_text(p: f64) -> String {
    if p < 0.001 {
        "< 0.001".into()
    } else {
        format!("{p:.3}")
    }
}

fn summary(method: Method, rows: &[TrialRow]) -> MethodSummary {
    let of: Vec<&TrialRow> = rows.iter().filter(|r| r.method == method).collect();
    let times: Vec<f64> = of.iter().map(|r| r.time_s).collect();
    let collisions: Vec<f64> = of.iter().map(|r| r.collisions as f64).collect();
    let likert = |m: Measure| median(&of.iter().filter_map(|r| m.of(r)).collect::<Vec<_>>());
    MethodSummary {
        method,
        trials: of.len(),
        successes: of.iter().filter(|r| r.success).count(),
        time_mean: mean(&times),
        time_sd: sd(&times),
        collisions_median: median(&collisions).unwrap_or(f64::NAN),
        collisions_mean: mean(&collisions),
        likert_medians: [
            likert(Measure::Q1),
            likert(Measure::Q2),
            likert(Measure::Q3),
        ],
    }
}

/// The tests on `measure`: each participant's mean under each method, then the ANOVA (and
/// Tukey's HSD, or Friedman's test for Likert items) over the participants with all of them.
fn measure_tests(
    measure: Measure,
    methods: &[Method],
    participants: &[String],
    rows: &[TrialRow],
) -> MeasureTests {
    let mut kept = Vec::new();
    let mut data: Vec<Vec<f64>> = Vec::new();
    for p in participants {
        let cells: Option<Vec<f64>> = methods
            .iter()
            .map(|&m| {
                let values: Vec<f64> = rows
                    .iter()
                    .filter(|r| &r.participant == p && r.method == m)
                    .map(|r| measure.of(r))
                    .collect::<Option<Vec<f64>>>()?;
                (!values.is_empty()).then(|| mean(&values))
            })
            .collect();
        if let Some(cells) = cells {
            kept.push(p.clone());
            data.push(cells);
        }
    }
    let anova = rm_anova(&data).map_err(|e| e.to_string());
    let (tukey, friedman_test) = if measure.likert() {
        (None, Some(friedman(&data).map_err(|e| e.to_string())))
    } else {
        let groups: Vec<Vec<f64>> = (0..methods.len())
            .map(|j| data.iter().map(|row| row[j]).collect())
            .collect();
        let slices: Vec<&[f64]> = groups.iter().map(Vec::as_slice).collect();
        (
            Some(tukey_hsd(&slices, 0.95).map_err(|e| e.to_string())),
            None,
        )
    };
    MeasureTests {
        measure,
        participants: kept,
        anova,
        tukey,
        friedman: friedman_test,
    }
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.iter().sum::<f64>() / v.len() as f64
}

/// The sample standard deviation (n − 1), as the paper's figures use.
fn sd(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return f64::NAN;
    }
    let m = mean(v);
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

/// The statistical median (the mean of the middle two of an even count), as Table I reports
/// it; `atmas_proto::stats::percentile` is a measured sample by design, not this.
fn median(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    Some(if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dir::ParticipantInfo;

    fn info(kind: StudyKind, n: usize) -> StudyInfo {
        StudyInfo {
            kind,
            seed: 1,
            trials_per_method: 2,
            methods: Method::ALL.to_vec(),
            participants: (0..n)
                .map(|i| ParticipantInfo {
                    id: format!("P{:02}", i + 1),
                    seed: i as u64,
                    model: None,
                })
                .collect(),
        }
    }

    fn row(p: usize, m: usize, trial: u32, time_s: f64, collisions: u64) -> TrialRow {
        TrialRow {
            participant: format!("P{:02}", p + 1),
            trial,
            method: Method::ALL[m],
            item: "can".into(),
            target: 3,
            time_s,
            collisions,
            success: true,
            q1: None,
            q2: None,
            q3: None,
            predicted_at_half: None,
            changed_mind: false,
            autonomous: false,
        }
    }

    fn close(got: f64, expected: f64) {
        assert!(
            (got - expected).abs() <= 1e-9 * expected.abs(),
            "{got} vs {expected}"
        );
    }

    /// Each participant's two trials a method are averaged before the ANOVA: the cell means
    /// are the analysis crate's worked example, whose F and p statsmodels gave.
    #[test]
    fn trials_are_averaged_per_participant_and_method_before_the_tests() {
        let means = [[41.0, 40.2, 44.9], [38.5, 40.9, 45.3], [39.1, 39.8, 43.0]];
        let mut rows = Vec::new();
        for (p, cells) in means.iter().enumerate() {
            for (m, &v) in cells.iter().enumerate() {
                let trial = 2 * m as u32 + 1;
                rows.push(row(p, m, trial, v - 1.5, m as u64));
                rows.push(row(p, m, trial + 1, v + 1.5, m as u64 + 2));
            }
        }
        let report = Report::new(&info(StudyKind::Simulated, 3), &rows).expect("a report");
        assert_eq!(report.label, "3 simulated participants");
        let time = &report.tests[0];
        assert_eq!(time.measure, Measure::Time);
        let f = time.anova.as_ref().expect("computed");
        close(f.f, 20.552529182879415);
        close(f.p, 0.007864470439859739);
        let pairs = time
            .tukey
            .as_ref()
            .expect("Tukey")
            .as_ref()
            .expect("computed");
        close(
            pairs[1].difference,
            (41.0 + 38.5 + 39.1 - 44.9 - 45.3 - 43.0) / 3.0,
        );
        // Collisions differ by method alone: no error variance, and the report says so.
        assert!(report.tests[1].anova.is_err());
        assert_eq!(report.tests.len(), 2, "no Likert tests without answers");

        let va = &report.summaries[2];
        assert_eq!((va.trials, va.successes), (6, 6));
        close(va.time_mean, (44.9 + 45.3 + 43.0) / 3.0);
        assert_eq!(va.collisions_median, 3.0);
        let table = report.table();
        assert!(table.starts_with("| | FTW | FTM | VA |"), "{table}");
        assert!(!table.contains("q1"));
        let csv = trials_csv(&rows);
        assert!(
            csv.starts_with("participant,trial,method,item,time_s,collisions,success,q1,q2,q3,")
        );
        assert_eq!(csv.lines().count(), rows.len() + 1);
        assert!(
            csv.lines()
                .nth(1)
                .is_some_and(|l| l.starts_with("P01,1,FTW,can,39.5,0,true,,,,"))
        );
    }

    /// The Likert answers are the analysis crate's worked example (statsmodels and scipy gave
    /// F, χ² and p); a participant without answers under one method is left out.
    #[test]
    fn likert_items_get_the_anova_and_friedmans_test() {
        let answers = [
            [5, 6, 6],
            [4, 4, 6],
            [6, 5, 7],
            [3, 5, 5],
            [5, 5, 5],
            [4, 6, 7],
            [6, 6, 6],
        ];
        let mut rows = Vec::new();
        for (p, cells) in answers.iter().enumerate() {
            for (m, &q) in cells.iter().enumerate() {
                rows.push(TrialRow {
                    q1: Some(q),
                    q2: Some(4),
                    q3: Some(q),
                    ..row(p, m, m as u32 + 1, 30.0 + q as f64 + p as f64, 0)
                });
            }
        }
        rows.push(TrialRow {
            q1: Some(7),
            ..row(7, 0, 1, 30.0, 0)
        });
        let report = Report::new(&info(StudyKind::People, 8), &rows).expect("a report");
        assert_eq!(report.label, "8 participants");
        let q1 = report
            .tests
            .iter()
            .find(|t| t.measure == Measure::Q1)
            .expect("q1 tested");
        assert_eq!(
            q1.participants.len(),
            7,
            "P08 answered under one method only"
        );
        let f = q1.anova.as_ref().expect("computed");
        close(f.f, 5.083333333333326);
        close(f.p, 0.02517011111574553);
        let c = q1
            .friedman
            .as_ref()
            .expect("Friedman")
            .as_ref()
            .expect("computed");
        close(c.statistic, 6.705882352941172);
        close(c.p, 0.034981316424350185);
        let q2 = report
            .tests
            .iter()
            .find(|t| t.measure == Measure::Q2)
            .expect("q2 tested");
        assert!(
            q2.anova.is_err(),
            "the same answer everywhere has no variance"
        );
        let json = report.to_json();
        assert_eq!(json["tests"][2]["measure"], "q1");
        assert!(json["tests"][3]["rm_anova"]["not_computed"].is_string());
        assert_eq!(json["table"][0]["q1_median"], 5.0);
        let (design, [medium, large]) = report.power.expect("a power");
        assert_eq!(design.subjects, 7, "P08 is not in the time test either");
        close(medium, 0.2304091549059364);
        close(large, 0.5215781980885767);
        let md = report.markdown(&[]);
        assert!(
            md.contains("medium effect (Cohen's f = 0.25) with probability 0.23"),
            "{md}"
        );
        assert!(md.contains("q1 usability: median"), "{md}");
        assert!(md.contains("Friedman χ²(2) = 6.71"), "{md}");
    }

    #[test]
    fn an_empty_study_has_no_report() {
        assert!(Report::new(&info(StudyKind::People, 1), &[]).is_err());
    }
}
