//! `atmas study session` as a researcher runs it, with a person at the console played by a
//! headless Chromium: a three-trial session started and answered through the page, stopped
//! after its first trial and resumed by the same command at its second.

use std::path::Path;
use std::time::Duration;

use atmas_study::{StudyDir, StudyKind};

use crate::harness::*;
use crate::webdriver::Browser;

/// A trial here ends at its time limit (nobody drives), a few seconds and a reset.
const TIME_LIMIT_S: &str = "3";
/// How long a trial may take to reach its questions on a loaded machine.
const TRIAL_PATIENCE: Duration = Duration::from_secs(40);

/// A site of its own on a loopback port of its own, the camera off (the page needs no frames
/// to run a session) and the console on a port of its own.
fn config_file(dir: &Path, site: &str, console: u16) -> std::path::PathBuf {
    let path = dir.join("atmas.toml");
    let store = dir.join("cloud.redb");
    let zenoh = endpoint(free_port());
    std::fs::write(
        &path,
        format!(
            "[zenoh]\nlisten = [{zenoh:?}]\n[edge]\nsite = {site:?}\n[edge.camera]\nenabled = false\n\
             [cloud]\nsite = {site:?}\nstore = {store:?}\n[operator]\nsite = {site:?}\n\
             [operator.console]\nlisten = \"127.0.0.1:{console}\"\n"
        ),
    )
    .expect("write the config");
    path
}

/// The session started with `args`: its console's address and the schedule it printed.
async fn start_session(args: &[&str], log: std::path::PathBuf) -> (Process, String, Vec<String>) {
    let mut child = start(args, "warn", log);
    let url = child
        .until("the console's address", PATIENCE, |l| {
            l.strip_prefix("console: ")
                .and_then(|rest| rest.split_whitespace().next())
                .map(str::to_owned)
        })
        .await;
    let mut schedule = Vec::new();
    while schedule.len() < 3 {
        let line = child
            .until("the schedule", Duration::from_secs(90), |l| {
                l.starts_with("trial ").then(|| l.to_owned())
            })
            .await;
        schedule.push(line);
    }
    (child, url, schedule)
}

async fn phase(b: &Browser) -> String {
    b.run("return document.getElementById('study-phase').dataset.phase || ''")
        .await
        .as_str()
        .unwrap_or_default()
        .to_owned()
}

async fn until_phase(b: &Browser, wanted: &str, patience: Duration) {
    let deadline = std::time::Instant::now() + patience;
    loop {
        let now = phase(b).await;
        if now == wanted {
            return;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the page stayed at {now:?}, not {wanted:?}: {}",
            b.text("study-phase").await
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The schedule as the page shows it, a line per trial: number, method, item.
async fn shown_schedule(b: &Browser) -> Vec<String> {
    let rows = b
        .run(
            "return [...document.querySelectorAll('#study-schedule tr')]\
             .map(r => [...r.cells].slice(0, 3).map(c => c.textContent.trim()).join(' '))",
        )
        .await;
    rows.as_array()
        .expect("rows")
        .iter()
        .map(|v| v.as_str().unwrap_or_default().to_owned())
        .collect()
}

/// Starts the trial waiting, waits for its questions and answers them with `answers`.
async fn run_trial(b: &Browser, trial: u32, answers: [u8; 3]) {
    until_phase(b, "waiting", PATIENCE).await;
    assert_eq!(b.text("study-start").await, format!("Start trial {trial}"));
    b.click("study-start").await;
    until_phase(b, "running", PATIENCE).await;
    until_phase(b, "questions", TRIAL_PATIENCE).await;
    let title = b.text("questions-title").await;
    assert!(title.starts_with(&format!("Trial {trial} (")), "{title}");
    let submit_enabled = async || {
        b.run("return !document.getElementById('study-submit').disabled")
            .await
            .as_bool()
    };
    assert_eq!(submit_enabled().await, Some(false), "nothing answered yet");
    for (q, a) in ["q1", "q2", "q3"].into_iter().zip(answers) {
        b.click(&format!("{q}-{a}")).await;
    }
    assert_eq!(submit_enabled().await, Some(true));
    b.click("study-submit").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_person_runs_a_session_through_the_console_and_an_interrupted_one_resumes() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let site = unique_site("session");
    let config = config_file(tmp.path(), &site, free_port());
    let out = tmp.path().join("people");
    let (config_arg, out_arg) = (config.display().to_string(), out.display().to_string());
    let args = [
        "study",
        "session",
        "--participant",
        "P07",
        "--seed",
        "4",
        "--trials-per-method",
        "1",
        "--time-limit",
        TIME_LIMIT_S,
        "--out",
        &out_arg,
        "--config",
        &config_arg,
    ];
    let (mut first, url, schedule) = start_session(&args, tmp.path().join("first.log")).await;
    let planned: Vec<String> = schedule
        .iter()
        .map(|l| l.split_whitespace().collect::<Vec<_>>().join(" "))
        .collect();
    let mut methods: Vec<&str> = planned
        .iter()
        .map(|l| l.split(' ').nth(2).expect("a method"))
        .collect();
    methods.sort_unstable();
    assert_eq!(methods, ["ftm", "ftw", "va"], "{schedule:?}");

    let browser = Browser::start().await;
    browser.goto(&url).await;
    until_phase(&browser, "waiting", Duration::from_secs(60)).await;
    let shown: Vec<String> = shown_schedule(&browser).await;
    let printed: Vec<String> = planned
        .iter()
        .map(|l| {
            l.strip_prefix("trial ")
                .expect("a trial line")
                .to_uppercase()
        })
        .collect();
    assert_eq!(
        shown.iter().map(|s| s.to_uppercase()).collect::<Vec<_>>(),
        printed,
        "the page shows the schedule printed"
    );
    let refused = browser.text("study-note").await;
    assert_eq!(refused, "take control to start the trial");
    crate::console::take_control(&browser).await;
    run_trial(&browser, 1, [5, 6, 4]).await;
    first
        .until("trial 1 answered", PATIENCE, |l| {
            (l.contains("\"trial\":1") && l.contains("\"q1\":5")).then_some(())
        })
        .await;
    first.interrupt(PATIENCE);

    // The same command again: trial 1 is answered, the session goes on at trial 2.
    let (mut second, url, again) = start_session(&args, tmp.path().join("second.log")).await;
    assert!(again[0].ends_with("(answered)"), "{again:?}");
    assert_eq!(
        again
            .iter()
            .map(|l| l
                .trim_end_matches("(answered)")
                .split_whitespace()
                .collect::<Vec<_>>()
                .join(" "))
            .collect::<Vec<_>>(),
        planned,
        "the same schedule"
    );
    browser.goto(&url).await;
    until_phase(&browser, "waiting", Duration::from_secs(60)).await;
    let first_row = browser
        .run("return document.querySelector('#study-schedule tr').cells[3].textContent")
        .await;
    assert_eq!(first_row, "done earlier");
    crate::console::take_control(&browser).await;
    run_trial(&browser, 2, [2, 3, 7]).await;
    run_trial(&browser, 3, [7, 1, 1]).await;
    let status = second.wait(PATIENCE, "finish once the last trial is answered");
    let log = second.stdout();
    assert!(status.success(), "exit {status}: {log}");
    browser.quit().await;

    let dir = StudyDir::open(&out).expect("the study");
    let info = dir.info().expect("study.json");
    assert_eq!(info.kind, StudyKind::People);
    assert_eq!(info.participants.len(), 1);
    assert_eq!(info.participants[0].id, "P07");
    let rows = dir.trials().expect("the trials");
    let kept: Vec<String> = rows
        .iter()
        .map(|r| format!("trial {} {} {}", r.trial, r.method.as_str(), r.item))
        .collect();
    assert_eq!(kept, planned, "the trials ran as scheduled");
    let answers: Vec<Option<[u8; 3]>> = rows.iter().map(|r| r.answers()).collect();
    assert_eq!(answers, [Some([5, 6, 4]), Some([2, 3, 7]), Some([7, 1, 1])]);
    for r in &rows {
        assert!(!r.success, "nobody drove: {r:?}");
        assert!(
            (3.0..15.0).contains(&r.time_s),
            "a trial ends at its limit: {r:?}"
        );
        assert!(
            dir.trace("P07", r.trial).expect("readable").is_some(),
            "trial {} has its trace",
            r.trial
        );
    }
    let report = ok(&["study", "report", &out_arg]);
    assert!(report.contains("1 participant"), "{report}");
}
