//! Exactly-once intake of transitions (docs/DESIGN.md §6).
//!
//! Each worker numbers its transitions 0, 1, 2, … and keeps every one in its outbox until the
//! learner says it is durable. The intake takes them strictly in order per worker and stores
//! each one as it arrives, as the reference does (docs/REFERENCE.md §5.1): a number already taken
//! is a duplicate (a re-send after a restart) and is dropped; a number ahead of the expected one
//! means one went missing, so it is dropped too and the worker re-sends from the expected
//! number. A dead worker's unfinished episode is kept: its transitions are valid ones, only
//! not followed by more (and the next one starts from a reset).
//!
//! Why not whole episodes: storing an agent episode only when it ends left SGD up to a whole
//! episode (50 steps) behind the workers while the policy failed — the phase in which fresh
//! data matters most — and threw away a dead worker's transitions.

use schemas::{MAX_WORKERS, TransitionFlags};

use crate::state::{Sequencing, Tally};

/// An owned transition from the bus.
#[derive(Clone, Debug, PartialEq)]
pub struct Incoming {
    pub worker_id: u32,
    pub seq: u64,
    pub obs: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub flags: TransitionFlags,
    pub action: [f32; 5],
    pub reward: f32,
}

impl Incoming {
    pub fn expert(&self) -> bool {
        self.flags.contains(TransitionFlags::EXPERT)
    }
}

/// What the intake did with one offered transition.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Offer {
    /// Taken and stored.
    Stored,
    /// Taken, but the store refused it as malformed.
    Rejected,
    Duplicate,
    OutOfOrder,
    /// The worker id is outside `0..MAX_WORKERS`.
    UnknownWorker,
}

/// Per-worker ordering.
pub struct Intake {
    /// Next sequence number expected from each worker: everything below it is accounted for
    /// (stored or rejected), which is what a checkpoint records.
    next: [u64; MAX_WORKERS],
}

impl Intake {
    pub fn new(seq: &Sequencing) -> Self {
        let mut next = [0; MAX_WORKERS];
        for (n, s) in next.iter_mut().zip(&seq.next_seq) {
            *n = *s;
        }
        Intake { next }
    }

    /// Offers `t` to `store`, which says whether it kept it (false: rejected as malformed).
    /// Updates `tally`.
    pub fn offer(
        &mut self,
        t: Incoming,
        tally: &mut Tally,
        store: impl FnOnce(&Incoming) -> bool,
    ) -> Offer {
        let w = t.worker_id as usize;
        if w >= MAX_WORKERS {
            tally.rejected += 1;
            return Offer::UnknownWorker;
        }
        if t.seq < self.next[w] {
            tally.duplicates += 1;
            return Offer::Duplicate;
        }
        if t.seq > self.next[w] {
            tally.out_of_order += 1;
            return Offer::OutOfOrder;
        }
        self.next[w] += 1;
        if store(&t) {
            tally.stored += 1;
            tally.agent_steps += u64::from(!t.expert());
            Offer::Stored
        } else {
            tally.rejected += 1;
            Offer::Rejected
        }
    }

    /// The sequence number expected next from each worker: what the workers are acknowledged
    /// and, as [`Sequencing::of`], what a checkpoint taken now records.
    pub fn next_seq(&self) -> [u64; MAX_WORKERS] {
        self.next
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(worker: u32, seq: u64, last: bool) -> Incoming {
        let mut flags = TransitionFlags::default();
        flags.set(TransitionFlags::LAST, last);
        Incoming {
            worker_id: worker,
            seq,
            obs: vec![0.1; 4],
            next_obs: vec![0.1; 4],
            flags,
            action: [0.0; 5],
            reward: 0.0,
        }
    }

    #[test]
    fn transitions_are_stored_on_arrival_in_order_exactly_once() {
        let mut intake = Intake::new(&Sequencing::new());
        let mut tally = Tally::default();
        let mut stored = Vec::new();
        let mut offer = |i: &mut Intake, x: Incoming, tally: &mut Tally| {
            i.offer(x, tally, |t| {
                stored.push((t.worker_id, t.seq));
                true
            })
        };
        assert_eq!(
            offer(&mut intake, t(0, 0, false), &mut tally),
            Offer::Stored
        );
        assert_eq!(intake.next_seq()[0], 1, "stored before its episode ends");
        assert_eq!(
            offer(&mut intake, t(0, 0, false), &mut tally),
            Offer::Duplicate
        );
        assert_eq!(
            offer(&mut intake, t(0, 2, true), &mut tally),
            Offer::OutOfOrder
        );
        assert_eq!(offer(&mut intake, t(1, 0, true), &mut tally), Offer::Stored);
        assert_eq!(
            offer(&mut intake, t(0, 1, false), &mut tally),
            Offer::Stored
        );
        assert_eq!(offer(&mut intake, t(0, 2, true), &mut tally), Offer::Stored);
        assert_eq!(stored, vec![(0, 0), (1, 0), (0, 1), (0, 2)]);
        assert_eq!(
            (
                tally.stored,
                tally.agent_steps,
                tally.duplicates,
                tally.out_of_order
            ),
            (4, 4, 1, 1)
        );
        assert_eq!(intake.next_seq()[..2], [3, 1]);
    }

    #[test]
    fn a_restarted_workers_new_episode_follows_its_stored_unfinished_one() {
        let mut intake = Intake::new(&Sequencing::new());
        let mut tally = Tally::default();
        let mut stored = Vec::new();
        for s in 0..3 {
            intake.offer(t(2, s, false), &mut tally, |x| {
                stored.push(x.seq);
                true
            });
        }
        // The worker died three steps into an episode; its next life goes on at number 3.
        intake.offer(t(2, 3, true), &mut tally, |x| {
            stored.push(x.seq);
            true
        });
        assert_eq!(stored, vec![0, 1, 2, 3]);
        assert_eq!(tally.stored, 4);
    }

    #[test]
    fn a_resumed_intake_drops_what_the_checkpoint_holds_and_takes_the_rest() {
        let mut seq = Sequencing::new();
        seq.next_seq[0] = 10;
        let mut intake = Intake::new(&seq);
        let mut tally = Tally::default();
        assert_eq!(
            intake.offer(t(0, 9, true), &mut tally, |_| true),
            Offer::Duplicate
        );
        assert_eq!(
            intake.offer(t(0, 10, true), &mut tally, |_| true),
            Offer::Stored
        );
    }

    #[test]
    fn rejected_transitions_are_counted_and_accounted_for() {
        let mut intake = Intake::new(&Sequencing::new());
        let mut tally = Tally::default();
        intake.offer(t(0, 0, false), &mut tally, |_| true);
        assert_eq!(
            intake.offer(t(0, 1, true), &mut tally, |_| false),
            Offer::Rejected
        );
        assert_eq!((tally.stored, tally.rejected), (1, 1));
        assert_eq!(intake.next_seq()[0], 2);
        assert_eq!(
            intake.offer(t(99, 0, true), &mut tally, |_| true),
            Offer::UnknownWorker
        );
    }
}
