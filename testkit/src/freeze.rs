//! One thread of a child stopped while the rest of it runs: what a control loop that hangs
//! (a driver call that never returns, a lock never released) looks like from outside. A
//! signal cannot do it, since SIGSTOP stops every thread of a process; a ptrace stop stops
//! the one traced. Needs CAP_SYS_PTRACE or a child of this process's user with
//! `kernel.yama.ptrace_scope` at most 1 (the tests run as root).

use std::sync::mpsc;
use std::thread::JoinHandle;

/// A thread held in a ptrace stop; it runs on when this is dropped.
#[derive(Debug)]
pub struct FrozenThread {
    tid: i32,
    release: Option<mpsc::Sender<()>>,
    tracer: Option<JoinHandle<()>>,
}

impl FrozenThread {
    /// Stops the thread of process `pid` named `name` (its `comm`, at most 15 bytes) and
    /// returns once it is stopped.
    pub fn freeze(pid: u32, name: &str) -> std::io::Result<Self> {
        let tid = thread_named(pid, name)?;
        let (stopped_tx, stopped) = mpsc::channel();
        let (release, released) = mpsc::channel::<()>();
        // Every ptrace request has to come from the thread that attached.
        let tracer = std::thread::Builder::new()
            .name(format!("freeze-{tid}"))
            .spawn(move || {
                let outcome = stop(tid);
                let attached = outcome.is_ok();
                let _ = stopped_tx.send(outcome);
                if attached {
                    // A message, or the sender dropped: either way, let it go.
                    let _ = released.recv();
                    detach(tid);
                }
            })?;
        match stopped.recv() {
            Ok(Ok(())) => Ok(Self {
                tid,
                release: Some(release),
                tracer: Some(tracer),
            }),
            Ok(Err(e)) => Err(e),
            Err(_) => Err(std::io::Error::other("the tracing thread ended")),
        }
    }

    /// The thread's id.
    pub fn tid(&self) -> i32 {
        self.tid
    }
}

impl Drop for FrozenThread {
    fn drop(&mut self) {
        drop(self.release.take());
        if let Some(tracer) = self.tracer.take() {
            let _ = tracer.join();
        }
    }
}

/// The id of the thread of `pid` whose name is `name`.
fn thread_named(pid: u32, name: &str) -> std::io::Result<i32> {
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))? {
        let task = task?;
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        if comm.trim_end() == name
            && let Some(tid) = task.file_name().to_str().and_then(|t| t.parse().ok())
        {
            return Ok(tid);
        }
    }
    Err(std::io::Error::new(
        std::io::ErrorKind::NotFound,
        format!("process {pid} has no thread named {name:?}"),
    ))
}

/// Attaches to `tid` and waits for it to stop.
#[allow(unsafe_code)]
fn stop(tid: i32) -> std::io::Result<()> {
    let check = |r: libc::c_long| {
        if r == -1 {
            Err(std::io::Error::last_os_error())
        } else {
            Ok(())
        }
    };
    // SAFETY: ptrace(2) on another process's thread with null address and data arguments
    // touches no memory of this process.
    check(unsafe { libc::ptrace(libc::PTRACE_SEIZE, tid, 0usize, 0usize) })?;
    // SAFETY: as above.
    check(unsafe { libc::ptrace(libc::PTRACE_INTERRUPT, tid, 0usize, 0usize) })?;
    let mut status = 0;
    // SAFETY: waitpid(2) writes only the status integer it is given.
    let waited = unsafe { libc::waitpid(tid, &mut status, libc::__WALL) };
    if waited != tid {
        let e = std::io::Error::last_os_error();
        detach(tid);
        return Err(e);
    }
    if !libc::WIFSTOPPED(status) {
        return Err(std::io::Error::other(format!(
            "thread {tid} did not stop: status {status:#x}"
        )));
    }
    Ok(())
}

#[allow(unsafe_code)]
fn detach(tid: i32) {
    // SAFETY: as in `stop`. A thread that has exited makes it fail, which is fine.
    unsafe {
        libc::ptrace(libc::PTRACE_DETACH, tid, 0usize, 0usize);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_thread_is_named_in_the_error() {
        let e = FrozenThread::freeze(std::process::id(), "no-such-thread").expect_err("none");
        assert!(e.to_string().contains("no-such-thread"), "{e}");
    }
}
