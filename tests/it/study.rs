//! The study harness end to end in one process: the simulated participant completes a trial
//! with each method, through the same teleop and autonomy path a person uses.

mod session;

use std::time::Duration;

use atmas_operator::{InputConfig, StudyConfig};
use atmas_proto::bus::Subscription;
use atmas_proto::keys::Keys;
use atmas_proto::msg::{Method, TrialResult};

use crate::harness::*;

/// One trial takes 10–20 s of simulated work; the limit leaves room for a loaded machine.
const TRIAL_PATIENCE: Duration = Duration::from_secs(120);

async fn one_trial(method: Method, seed: u64) -> TrialResult {
    let site = unique_site(&format!("study-{}", method.as_str()));
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(4).await;
    let (edge, cloud, mut operator) = configs(&site, dir.path());
    operator.console.enabled = false;
    operator.input = InputConfig::Participant(StudyConfig {
        seed,
        methods: vec![method],
        trials: Some(1),
        ..StudyConfig::default()
    });
    let mut results = Subscription::declare(&s[3], keys.every_trial_port(), 16)
        .await
        .expect("subscribe to trial results");
    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, cloud, stop));
    let edge = spawn(&s[1], |s, stop| atmas_edge::run(s, edge, stop));
    let operator = spawn(&s[2], |s, stop| atmas_operator::run(s, operator, stop));
    let result = tokio::time::timeout(TRIAL_PATIENCE, results.recv())
        .await
        .expect("the trial ends")
        .expect("the result subscription is open")
        .msg;
    operator.stop().await;
    edge.stop().await;
    cloud.stop().await;
    result
}

fn check(result: &TrialResult, method: Method) {
    assert_eq!(result.method, method);
    assert_eq!(result.trial, 1);
    assert!(
        result.success,
        "the participant puts the {} in the bin: {result:?}",
        result.target_name
    );
    assert!(!result.target_name.is_empty());
    assert!(result.duration_s > 0.5, "a pick takes time: {result:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ftw_trial_is_picked_by_hand() {
    let result = one_trial(Method::Ftw, 3).await;
    check(&result, Method::Ftw);
    assert!(!result.autonomous, "FTW has no switch: {result:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ftm_trial_is_picked_by_hand() {
    let result = one_trial(Method::Ftm, 4).await;
    check(&result, Method::Ftm);
    assert!(!result.autonomous, "FTM has no switch: {result:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_va_trial_is_handed_to_the_robot() {
    let result = one_trial(Method::Va, 5).await;
    check(&result, Method::Va);
    assert!(
        result.autonomous,
        "the participant handed over and the robot finished: {result:?}"
    );
}

/// The simulated study end to end: two participants at once on one bus, one trial of each
/// method each, every trial kept with its trace; the report analyses it; and a study cut short
/// resumes with the trials its schedule had left, as they were drawn.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_simulated_study_runs_resumes_and_is_reported() {
    use atmas_study::{Report, Simulation, StudyDir};

    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path().join("study");
    let simulation = Simulation {
        site: unique_site("simulate"),
        participants: 2,
        trials_per_method: 1,
        ..Simulation::paper(11)
    };
    let dir = StudyDir::create(&out, &simulation.info()).expect("a study directory");
    let session = mesh(1).await.remove(0);
    let ran = simulation
        .run(&session, &dir, |_| {})
        .await
        .expect("the study runs");
    assert_eq!(ran, 6);
    let rows = dir.trials().expect("the trials");
    for p in ["P01", "P02"] {
        let mut methods: Vec<Method> = rows
            .iter()
            .filter(|r| r.participant == p)
            .map(|r| r.method)
            .collect();
        methods.sort_by_key(|m| m.as_str());
        assert_eq!(methods, [Method::Ftm, Method::Ftw, Method::Va], "{p}");
    }
    let missing: Vec<(String, u32)> = rows
        .iter()
        .filter(|r| {
            dir.trace(&r.participant, r.trial)
                .expect("readable")
                .is_none()
        })
        .map(|r| (r.participant.clone(), r.trial))
        .collect();
    assert!(missing.is_empty(), "trials without a trace: {missing:?}");
    for row in &rows {
        let trace = dir
            .trace(&row.participant, row.trial)
            .expect("readable")
            .expect("a trace");
        assert!(
            !trace.steps.is_empty(),
            "the cloud inferred during the trial"
        );
        let first = &trace.steps[0];
        assert!((first.probability.iter().sum::<f64>() - 1.0).abs() < 1e-6);
        // The predictor started afresh at the trial's start: its first decision comes a
        // window of states in, not at once from the trial before.
        assert!(first.t_s > 0.05, "first step at {} s", first.t_s);
        let last = trace.steps.last().expect("steps");
        assert!(last.cumulative_cost.iter().all(|c| *c >= 0.0));
    }
    let report = Report::new(&dir.info().expect("info"), &rows).expect("a report");
    assert_eq!(report.label, "2 simulated participants");
    assert_eq!(report.summaries.iter().map(|s| s.trials).sum::<usize>(), 6);
    // The figures of the cloud's own traces: one per item reached under FTM, the replay and
    // the times; no Likert figure, since simulated participants do not answer.
    let figures_dir = out.join("report");
    let figures = atmas_study::draw_all(&dir, &report, &rows, &figures_dir).expect("the figures");
    let mut ftm_items: Vec<u32> = rows
        .iter()
        .filter(|r| r.method == Method::Ftm)
        .map(|r| r.target)
        .collect();
    ftm_items.sort_unstable();
    ftm_items.dedup();
    let stems: Vec<&str> = figures.iter().map(|f| f.stem.as_str()).collect();
    assert_eq!(stems.len(), ftm_items.len() + 2, "{stems:?}");
    assert_eq!(&stems[stems.len() - 2..], ["fig7", "fig8"]);
    for f in &figures {
        for ext in ["svg", "png"] {
            let file = figures_dir.join(format!("{}.{ext}", f.stem));
            assert!(
                std::fs::metadata(&file).is_ok_and(|m| m.len() > 1000),
                "{} is drawn",
                file.display()
            );
        }
    }

    // Cut short: P02's last two trials are lost; the rerun draws the same ones again.
    let file = out.join("trials.jsonl");
    let text = std::fs::read_to_string(&file).expect("trials.jsonl");
    let (p02, others): (Vec<&str>, Vec<&str>) = text.lines().partition(|l| l.contains("\"P02\""));
    let kept: Vec<&str> = others
        .into_iter()
        .chain(p02.iter().copied().take(1))
        .collect();
    std::fs::write(&file, kept.join("\n") + "\n").expect("rewritten");
    let ran = simulation
        .run(&session, &dir, |_| {})
        .await
        .expect("the study resumes");
    assert_eq!(ran, 2, "only P02's last two trials run again");
    let again = dir.trials().expect("the trials");
    let drawn = |rows: &[atmas_study::TrialRow]| -> Vec<(u32, Method, String)> {
        let mut v: Vec<(u32, Method, String)> = rows
            .iter()
            .filter(|r| r.participant == "P02")
            .map(|r| (r.trial, r.method, r.item.clone()))
            .collect();
        v.sort_by_key(|(t, _, _)| *t);
        v
    };
    assert_eq!(
        drawn(&again),
        drawn(&rows),
        "the same schedule, trial by trial"
    );
    assert_eq!(
        simulation.run(&session, &dir, |_| {}).await.expect("done"),
        0,
        "a finished study runs nothing"
    );
    atmas_proto::bus::close(&session, PATIENCE).await;
}
