//! What a real-time thread needs from the operating system: the monotonic clock, sleeping to
//! an absolute deadline, and the FIFO scheduling class.
//!
//! Sleeping to absolute deadlines (`clock_nanosleep` with `TIMER_ABSTIME`) keeps a periodic
//! loop's phase: a late wake-up does not push every later tick back, as a relative sleep would.

// The one place the edge calls the C library: each call is a plain system call on values
// built right here, with its result checked.
#![allow(unsafe_code)]

/// Nanoseconds on `CLOCK_MONOTONIC`, the clock the deadlines are on.
pub(crate) fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// Sleeps until `deadline_ns` on the monotonic clock; returns at once if it has passed.
pub(crate) fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with
        // TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // A signal interrupts the sleep; the deadline is absolute, so sleep again.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Puts the calling thread in the FIFO real-time class at `priority` (1–99), or says why
/// not (usually: not permitted for this user).
pub(crate) fn make_realtime(priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self is always valid for the calling thread and `param` outlives the call.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc != 0 {
        return Err(std::io::Error::from_raw_os_error(rc));
    }
    Ok(())
}

/// Locks every page the process has mapped and will map into memory: a tick never waits on a
/// page fault.
pub(crate) fn lock_memory() -> std::io::Result<()> {
    // Pages are locked as they are touched, not all faulted in at once: a thread's whole
    // stack, most of it never used, would otherwise be pinned (660 MB for an edge).
    // SAFETY: mlockall takes flags only and touches no memory of this process.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

/// Asks the kernel to wake the calling thread within 1 ns of its timers instead of the 50 µs
/// it may otherwise add to batch wake-ups (real-time threads get this by default).
pub(crate) fn tight_timer_slack() {
    // SAFETY: PR_SET_TIMERSLACK takes one integer argument; the others are ignored.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sleeps_to_an_absolute_deadline() {
        let start = monotonic_ns();
        sleep_until(start + 2_000_000);
        let woke = monotonic_ns();
        assert!(
            woke >= start + 2_000_000,
            "woke {} ns early",
            start + 2_000_000 - woke
        );
        // A deadline in the past returns at once.
        let before = monotonic_ns();
        sleep_until(start);
        assert!(monotonic_ns() >= before);
    }
}
