//! When a worker re-sends to a learner that did not restart: the learner's acknowledgements
//! keep arriving, but the number they expect next from this worker stays below what the worker
//! sent. A transition was lost on its way (a bridge between hosts restarted, a subscriber's
//! queue overflowed); the intake stores nothing past the gap, so without a re-send from the
//! expected number the run would stall for good. The learner's bus thread takes transitions
//! as they arrive and acknowledges at least every 250 ms, so an expected number that has not
//! moved for [`RESEND_AFTER`] with transitions outstanding is a gap, not a slow learner. A
//! needless re-send costs only bandwidth: the intake drops duplicates.

use std::time::{Duration, Instant};

/// How long the expected number may stand still below what was sent before a re-send.
pub(super) const RESEND_AFTER: Duration = Duration::from_secs(2);

/// Watches the expected number in the acknowledgements this worker receives.
pub(super) struct Gap {
    expected: u64,
    since: Instant,
}

impl Gap {
    pub(super) fn new(now: Instant) -> Self {
        Gap {
            expected: 0,
            since: now,
        }
    }

    /// Takes in a fresh acknowledgement's expected number (`expected`) and the worker's next
    /// number (`sent`: everything below it was sent); returns the number to re-send from when
    /// the gap has stood for [`RESEND_AFTER`]. After a re-send the watch starts again, so a
    /// gap that a re-send does not close is re-sent again only after another wait.
    pub(super) fn resend_from(&mut self, expected: u64, sent: u64, now: Instant) -> Option<u64> {
        if expected >= sent || expected != self.expected {
            self.expected = expected;
            self.since = now;
            return None;
        }
        if now.duration_since(self.since) < RESEND_AFTER {
            return None;
        }
        self.since = now;
        Some(expected)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_expected_number_that_stands_still_below_what_was_sent_is_re_sent_once_per_wait() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut gap = Gap::new(t0);
        // The learner keeps up: its expected number moves with what is sent.
        for i in 0..10 {
            assert_eq!(gap.resend_from(10 * i, 10 * i + 3, at(500 * i)), None);
        }
        // 93 was lost: the learner keeps expecting it while the worker goes on to 120.
        assert_eq!(gap.resend_from(93, 100, at(5_000)), None);
        assert_eq!(gap.resend_from(93, 110, at(6_000)), None);
        assert_eq!(gap.resend_from(93, 120, at(7_000)), Some(93));
        // The re-send is under way: no second one before another wait.
        assert_eq!(gap.resend_from(93, 120, at(8_000)), None);
        assert_eq!(gap.resend_from(93, 121, at(9_000)), Some(93));
        // The learner caught up.
        assert_eq!(gap.resend_from(121, 121, at(12_000)), None);
    }

    #[test]
    fn a_learner_that_has_everything_is_never_re_sent_to() {
        let t0 = Instant::now();
        let mut gap = Gap::new(t0);
        for s in 0..20 {
            let now = t0 + Duration::from_secs(3 * s);
            assert_eq!(gap.resend_from(40, 40, now), None);
        }
    }
}
