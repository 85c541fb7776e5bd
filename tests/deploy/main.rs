//! The deployment across hosts: each machine of a site a network namespace of its own, the
//! real `atmas` binaries started with the certificates and configs `atmas deploy certs`
//! makes, exactly as the README's deployment runs them.
//!
//! Needs root for `ip netns` (CI runs as root): `cargo test --test deploy`. The tests take
//! turns, because each runs a whole site and the arm's hold times are measured.

mod access;
mod faults;
mod net;
mod site;
mod trial;

use std::sync::atomic::Ordering;
use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

/// The longest any one deployment test may take.
const LIMIT: Duration = Duration::from_secs(300);

/// Runs `test` on its own runtime once no other deployment test runs. A test that failed
/// because a node died of a segmentation fault (the Zenoh crash RELIABILITY.md lists as
/// known) runs once more, saying so; any other failure, or a second one, fails it.
fn exclusive<F: Future<Output = ()>>(test: impl Fn() -> F) {
    static TURN: Mutex<()> = Mutex::new(());
    let _turn: MutexGuard<'_, ()> = TURN.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    assert!(
        is_root(),
        "the deployment tests make network namespaces, which needs root (CI runs as root); \
         run the other tests with `cargo test --workspace --exclude-test deploy`, or as root"
    );
    for attempt in 1..=2 {
        site::CRASHED.store(false, Ordering::Relaxed);
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .expect("a runtime");
            // A site whose router died must fail its test, not hang the run.
            runtime.block_on(async {
                tokio::time::timeout(LIMIT, test())
                    .await
                    .unwrap_or_else(|_| panic!("the test took over {LIMIT:?}"));
            });
        }));
        match outcome {
            Ok(()) => return,
            Err(_) if attempt == 1 && site::CRASHED.load(Ordering::Relaxed) => {
                eprintln!(
                    "A NODE DIED OF A SEGMENTATION FAULT (the known Zenoh crash in \
                     RELIABILITY.md); running the test once more"
                );
            }
            Err(panic) => std::panic::resume_unwind(panic),
        }
    }
}

fn is_root() -> bool {
    std::process::Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}

/// One line of figures for RELIABILITY.md.
fn report(test: &str, figures: serde_json::Value) {
    println!(
        "{}",
        serde_json::json!({ "test": test, "figures": figures })
    );
}
