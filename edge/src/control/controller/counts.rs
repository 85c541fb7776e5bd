//! What the controller counts for the node's health reports.

use atmas_proto::msg::RefusalReason;

/// Counts of accepted and refused commands of one kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GateCounts {
    /// Commands accepted.
    pub accepted: u64,
    /// Refused, per reason, in the order of [`RefusalReason::ALL`].
    pub refused: [u64; RefusalReason::ALL.len()],
}

impl GateCounts {
    /// Refusals for `why`.
    pub fn refused_for(&self, why: RefusalReason) -> u64 {
        RefusalReason::ALL
            .iter()
            .position(|&r| r == why)
            .map_or(0, |i| self.refused[i])
    }

    pub(super) fn refuse(&mut self, why: RefusalReason) {
        if let Some(i) = RefusalReason::ALL.iter().position(|&r| r == why) {
            self.refused[i] += 1;
        }
    }
}

atmas_proto::counts! {
    /// Counts of what the controller did, for health reports.
    pub struct ControlCounts {
        /// Ticks the servo could not step towards the target.
        ik_failures => "control.ik_failures",
        /// Autonomy grants refused.
        grants_refused => "autonomy.refused",
        /// Picks started.
        picks_started => "autonomy.picks_started",
        /// Picks finished.
        picks_done => "autonomy.picks_done",
        /// Picks stopped by the operator.
        takeovers => "autonomy.takeovers",
        /// Watchdog holds (deadman, lost supervisor).
        holds => "control.holds",
        /// E-stops taken.
        estops => "control.estops",
        /// Ticks more than two periods late, held instead of stepped.
        overruns => "control.overruns",
        /// Measurements from the driver that were not finite.
        driver_faults => "control.driver_faults",
        /// Ticks after the loop's external watchdog held the arm.
        watchdog_trips => "control.watchdog_trips",
        /// Ticks held because a state could not be published.
        publish_holds => "control.publish_holds",
    }
}
