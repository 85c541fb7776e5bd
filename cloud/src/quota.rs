//! Per-sender quotas on demonstrations.
//!
//! A sender is the last chunk of the key a demonstration came on
//! (`library/<task>/demos/<sender>`), which the router's access control lets only that
//! sender's certificate write: the `operator` a demonstration names is the person who showed
//! it, any name at all, and counts for nothing here. The quotas hold one sender to its share
//! (a rate and a number waiting for the store writer), and a bound on how many senders are
//! tracked keeps a site without access control, where anyone can make up a new sender for
//! every demonstration, from growing the table.

use std::collections::HashMap;
use std::time::Instant;

/// Operators tracked at once. Idle ones (nothing waiting, a full allowance) are forgotten when
/// room is needed, as they are indistinguishable from new ones.
pub(crate) const MAX_OPERATORS: usize = 1024;

/// Why a demonstration was not admitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Refused {
    /// The operator used up its demonstrations of the minute.
    Rate,
    /// The operator has as many waiting for the writer as it may.
    Pending,
    /// Every tracked operator has demonstrations under way; no room for another.
    Operators,
}

#[derive(Debug)]
struct Allowance {
    /// Demonstrations the operator may still send now; refills continuously.
    tokens: f64,
    refilled: Instant,
    pending: u32,
}

/// The quotas of every operator sending demonstrations.
#[derive(Debug)]
pub(crate) struct Quotas {
    per_minute: u32,
    max_pending: u32,
    operators: HashMap<String, Allowance>,
}

impl Quotas {
    /// `per_minute` demonstrations a minute per operator (in bursts of up to as many), at most
    /// `max_pending` of them waiting at once.
    pub(crate) fn new(per_minute: u32, max_pending: u32) -> Self {
        Self {
            per_minute,
            max_pending,
            operators: HashMap::new(),
        }
    }

    fn refill(&self, a: &mut Allowance, now: Instant) {
        let capacity = f64::from(self.per_minute);
        let elapsed = now.saturating_duration_since(a.refilled).as_secs_f64();
        a.tokens = (a.tokens + elapsed * capacity / 60.0).min(capacity);
        a.refilled = now;
    }

    /// Admits one demonstration of `operator` at `now`, or says why not.
    pub(crate) fn admit(&mut self, operator: &str, now: Instant) -> Result<(), Refused> {
        if !self.operators.contains_key(operator) {
            if self.operators.len() >= MAX_OPERATORS {
                self.forget_idle(now);
            }
            if self.operators.len() >= MAX_OPERATORS {
                return Err(Refused::Operators);
            }
            self.operators.insert(
                operator.to_owned(),
                Allowance {
                    tokens: f64::from(self.per_minute),
                    refilled: now,
                    pending: 0,
                },
            );
        }
        let Some(mut a) = self.operators.remove(operator) else {
            return Err(Refused::Operators);
        };
        self.refill(&mut a, now);
        let verdict = if a.pending >= self.max_pending {
            Err(Refused::Pending)
        } else if a.tokens < 1.0 {
            Err(Refused::Rate)
        } else {
            a.tokens -= 1.0;
            a.pending += 1;
            Ok(())
        };
        self.operators.insert(operator.to_owned(), a);
        verdict
    }

    /// One admitted demonstration of `operator` is no longer waiting: it was handled, or (with
    /// `refund`) it never got into the queue, which is not the operator's doing.
    pub(crate) fn release(&mut self, operator: &str, refund: bool) {
        let capacity = f64::from(self.per_minute);
        if let Some(a) = self.operators.get_mut(operator) {
            a.pending = a.pending.saturating_sub(1);
            if refund {
                a.tokens = (a.tokens + 1.0).min(capacity);
            }
        }
    }

    fn forget_idle(&mut self, now: Instant) {
        let capacity = f64::from(self.per_minute);
        let rate = capacity / 60.0;
        self.operators.retain(|_, a| {
            let elapsed = now.saturating_duration_since(a.refilled).as_secs_f64();
            a.pending > 0 || a.tokens + elapsed * rate < capacity
        });
    }

    /// Operators tracked.
    #[cfg(test)]
    fn tracked(&self) -> usize {
        self.operators.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn rate_refills_over_the_minute() {
        let t0 = Instant::now();
        let mut q = Quotas::new(3, 10);
        for _ in 0..3 {
            assert_eq!(q.admit("a", t0), Ok(()));
            q.release("a", false);
        }
        assert_eq!(q.admit("a", t0), Err(Refused::Rate));
        assert_eq!(
            q.admit("b", t0),
            Ok(()),
            "another operator has its own allowance"
        );
        // 20 s is a third of a minute: one more of three.
        let later = t0 + Duration::from_secs(20);
        assert_eq!(q.admit("a", later), Ok(()));
        assert_eq!(q.admit("a", later), Err(Refused::Rate));
    }

    #[test]
    fn pending_is_bounded_and_a_refund_gives_the_allowance_back() {
        let t0 = Instant::now();
        let mut q = Quotas::new(100, 2);
        assert_eq!(q.admit("a", t0), Ok(()));
        assert_eq!(q.admit("a", t0), Ok(()));
        assert_eq!(q.admit("a", t0), Err(Refused::Pending));
        q.release("a", false);
        assert_eq!(q.admit("a", t0), Ok(()));
        let mut tight = Quotas::new(1, 5);
        assert_eq!(tight.admit("a", t0), Ok(()));
        tight.release("a", true);
        assert_eq!(tight.admit("a", t0), Ok(()), "refunded");
    }

    #[test]
    fn made_up_operator_names_do_not_grow_the_table() {
        let t0 = Instant::now();
        let mut q = Quotas::new(10, 1);
        for i in 0..MAX_OPERATORS {
            assert_eq!(q.admit(&format!("op{i}"), t0), Ok(()));
        }
        // All of them have one waiting: no room.
        assert_eq!(q.admit("new", t0), Err(Refused::Operators));
        assert_eq!(q.tracked(), MAX_OPERATORS);
        // Once handled and refilled they are idle and make room.
        for i in 0..MAX_OPERATORS {
            q.release(&format!("op{i}"), false);
        }
        let later = t0 + Duration::from_secs(60);
        assert_eq!(q.admit("new", later), Ok(()));
        assert!(q.tracked() <= MAX_OPERATORS);
    }
}
