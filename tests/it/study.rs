//! The study harness end to end in one process: the simulated participant completes a trial
//! with each method, through the same teleop and autonomy path a person uses.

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
