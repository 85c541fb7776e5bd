//! The deployment across hosts: each machine of a site a network namespace of its own, the
//! real `atmas` binaries started with the certificates and configs `atmas deploy certs`
//! makes, exactly as the README's deployment runs them.
//!
//! Needs root for `ip netns` (CI runs as root): `cargo test --test deploy`. The tests take
//! turns, because each runs a whole site and the arm's hold times are measured.

mod access;
mod faults;
mod flood;
mod lifecycle;
mod net;
mod ros2;
mod site;
mod trial;

use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

/// The longest any one deployment test may take.
const LIMIT: Duration = Duration::from_secs(300);

/// Runs `test` on its own runtime once no other deployment test runs.
fn exclusive<F: Future<Output = ()> + Send + 'static>(test: impl FnOnce() -> F) {
    static TURN: Mutex<()> = Mutex::new(());
    let _turn: MutexGuard<'_, ()> = TURN.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    assert!(
        is_root(),
        "the deployment tests make network namespaces, which needs root (CI runs as root); \
         without root run the rest: `cargo test --workspace --lib --bins --test it` and \
         `cargo test -p atmas-proto -p atmas-edge -p atmas-cloud -p atmas-operator`"
    );
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a runtime");
    // A site whose router died must fail its test, not hang the run: the test runs on a
    // worker, so a poll that blocks cannot stop this thread's clock.
    let running = runtime.spawn(test());
    match runtime.block_on(async { tokio::time::timeout(LIMIT, running).await }) {
        Ok(Ok(())) => {}
        Ok(Err(failed)) => std::panic::resume_unwind(failed.into_panic()),
        Err(_) => {
            runtime.shutdown_background();
            panic!("the test took over {LIMIT:?}");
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
