//! Exactly-once, whole-episode intake of transitions (DESIGN §6).
//!
//! Each worker numbers its transitions 0, 1, 2, … and keeps every one in its outbox until the
//! learner says it is durable. The intake takes them strictly in order per worker: a number
//! already taken is a duplicate (a re-send after a restart) and is dropped; a number ahead of
//! the expected one means one went missing, so it is dropped too and the worker re-sends from
//! the expected number. A worker's transitions wait in a staging area until the last one of
//! their episode arrives ([`TransitionFlags::LAST`]); an episode a dead worker leaves
//! unfinished is discarded as a whole, never half-stored.

use schemas::{MAX_WORKERS, TransitionFlags};

use crate::state::{Sequencing, Tally};

/// An owned transition from the bus.
#[derive(Clone, Debug, PartialEq)]
pub struct Incoming {
    pub worker_id: u32,
    pub seq: u64,
    pub episode: u64,
    /// Step index inside the episode (from 1).
    pub step: u32,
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
    /// Taken; waiting for the rest of its episode.
    Staged,
    /// Taken, and its whole episode went to the store.
    Committed {
        transitions: usize,
    },
    Duplicate,
    OutOfOrder,
    /// The worker id is outside `0..MAX_WORKERS`.
    UnknownWorker,
}

/// Per-worker ordering and staging.
pub struct Intake {
    /// Next sequence number expected from each worker (staged ones included).
    received_next: [u64; MAX_WORKERS],
    /// Next sequence number after everything stored or discarded (what a checkpoint holds).
    committed_next: [u64; MAX_WORKERS],
    staged: Vec<Vec<Incoming>>,
}

impl Intake {
    pub fn new(seq: &Sequencing) -> Self {
        let mut next = [0; MAX_WORKERS];
        for (n, s) in next.iter_mut().zip(&seq.next_seq) {
            *n = *s;
        }
        Intake {
            received_next: next,
            committed_next: next,
            staged: vec![Vec::new(); MAX_WORKERS],
        }
    }

    /// Offers `t`; whole episodes go to `store`, which says whether it kept each transition
    /// (false: rejected as malformed). Updates `tally`.
    pub fn offer(
        &mut self,
        t: Incoming,
        tally: &mut Tally,
        mut store: impl FnMut(&Incoming) -> bool,
    ) -> Offer {
        let w = t.worker_id as usize;
        if w >= MAX_WORKERS {
            tally.rejected += 1;
            return Offer::UnknownWorker;
        }
        if t.seq < self.received_next[w] {
            tally.duplicates += 1;
            return Offer::Duplicate;
        }
        if t.seq > self.received_next[w] {
            tally.out_of_order += 1;
            return Offer::OutOfOrder;
        }
        self.received_next[w] += 1;
        // A new episode while an old one is unfinished: the worker restarted; drop the old.
        if self.staged[w]
            .last()
            .is_some_and(|s| s.episode != t.episode || t.step <= s.step)
        {
            self.discard(w, tally);
        }
        let last = t.flags.contains(TransitionFlags::LAST);
        self.staged[w].push(t);
        if !last {
            return Offer::Staged;
        }
        let n = self.commit(w, tally, &mut store);
        Offer::Committed { transitions: n }
    }

    /// Discards the unfinished episode of a worker that died.
    pub fn worker_died(&mut self, worker_id: u32, tally: &mut Tally) {
        let w = worker_id as usize;
        if w < MAX_WORKERS {
            self.discard(w, tally);
        }
    }

    /// Stores every staged episode as it is (workers stopped cleanly mid-episode at the end
    /// of a run: their transitions are valid, just not followed by more).
    pub fn commit_all(&mut self, tally: &mut Tally, mut store: impl FnMut(&Incoming) -> bool) {
        for w in 0..MAX_WORKERS {
            self.commit(w, tally, &mut store);
        }
    }

    /// Policy transitions taken but not yet stored (the rate limiter counts them: the worker
    /// already spent them).
    pub fn staged_agent_steps(&self) -> u64 {
        self.staged.iter().flatten().filter(|t| !t.expert()).count() as u64
    }

    /// What a checkpoint taken now must record.
    pub fn sequencing(&self) -> Sequencing {
        Sequencing {
            next_seq: self.committed_next.to_vec(),
        }
    }

    /// The sequence number expected next from each worker.
    pub fn received_next(&self) -> [u64; MAX_WORKERS] {
        self.received_next
    }

    fn commit(
        &mut self,
        w: usize,
        tally: &mut Tally,
        store: &mut impl FnMut(&Incoming) -> bool,
    ) -> usize {
        let episode = std::mem::take(&mut self.staged[w]);
        let n = episode.len();
        for t in &episode {
            if store(t) {
                tally.stored += 1;
                tally.agent_steps += u64::from(!t.expert());
            } else {
                tally.rejected += 1;
            }
        }
        self.committed_next[w] = self.received_next[w];
        n
    }

    fn discard(&mut self, w: usize, tally: &mut Tally) {
        let gone = std::mem::take(&mut self.staged[w]);
        if !gone.is_empty() {
            tracing::warn!(
                worker = w,
                transitions = gone.len(),
                episode = gone[0].episode,
                "discarding the unfinished episode of a worker that restarted or died"
            );
        }
        tally.discarded += gone.len() as u64;
        // Everything received is accounted for, except what the new episode brings.
        self.committed_next[w] = gone
            .last()
            .map_or(self.committed_next[w], |t| t.seq + 1)
            .max(self.committed_next[w]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(worker: u32, seq: u64, episode: u64, last: bool) -> Incoming {
        let mut flags = TransitionFlags::default();
        flags.set(TransitionFlags::LAST, last);
        Incoming {
            worker_id: worker,
            seq,
            episode,
            step: seq as u32 + 1,
            obs: vec![0.1; 4],
            next_obs: vec![0.1; 4],
            flags,
            action: [0.0; 5],
            reward: 0.0,
        }
    }

    #[test]
    fn episodes_are_stored_whole_and_in_order_exactly_once() {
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
            offer(&mut intake, t(0, 0, 0, false), &mut tally),
            Offer::Staged
        );
        assert_eq!(
            offer(&mut intake, t(0, 0, 0, false), &mut tally),
            Offer::Duplicate
        );
        assert_eq!(
            offer(&mut intake, t(0, 2, 0, true), &mut tally),
            Offer::OutOfOrder
        );
        assert_eq!(
            offer(&mut intake, t(1, 0, 0, true), &mut tally),
            Offer::Committed { transitions: 1 }
        );
        assert_eq!(
            offer(&mut intake, t(0, 1, 0, false), &mut tally),
            Offer::Staged
        );
        assert_eq!(
            intake.sequencing().next_seq[0],
            0,
            "nothing of worker 0 is stored yet"
        );
        assert_eq!(
            offer(&mut intake, t(0, 2, 0, true), &mut tally),
            Offer::Committed { transitions: 3 }
        );
        assert_eq!(stored, vec![(1, 0), (0, 0), (0, 1), (0, 2)]);
        assert_eq!(
            (tally.stored, tally.duplicates, tally.out_of_order),
            (4, 1, 1)
        );
        assert_eq!(intake.sequencing().next_seq[..2], [3, 1]);
    }

    #[test]
    fn a_dead_workers_unfinished_episode_is_discarded_not_half_stored() {
        let mut intake = Intake::new(&Sequencing::new());
        let mut tally = Tally::default();
        let mut stored = 0;
        for s in 0..3 {
            intake.offer(t(2, s, 5, false), &mut tally, |_| {
                stored += 1;
                true
            });
        }
        assert_eq!(intake.staged_agent_steps(), 3);
        intake.worker_died(2, &mut tally);
        assert_eq!(
            (stored, tally.discarded, intake.staged_agent_steps()),
            (0, 3, 0)
        );
        assert_eq!(
            intake.sequencing().next_seq[2],
            3,
            "discarded ones are accounted for"
        );
        // The restarted worker continues at the expected number with a new episode.
        let r = intake.offer(t(2, 3, 6, true), &mut tally, |_| {
            stored += 1;
            true
        });
        assert_eq!((r, stored), (Offer::Committed { transitions: 1 }, 1));
    }

    #[test]
    fn a_new_episode_after_an_unfinished_one_discards_it() {
        let mut intake = Intake::new(&Sequencing::new());
        let mut tally = Tally::default();
        intake.offer(t(0, 0, 0, false), &mut tally, |_| true);
        intake.offer(t(0, 1, 0, false), &mut tally, |_| true);
        let r = intake.offer(t(0, 2, 1, true), &mut tally, |_| true);
        assert_eq!(r, Offer::Committed { transitions: 1 });
        assert_eq!((tally.stored, tally.discarded), (1, 2));
    }

    #[test]
    fn a_restarted_worker_reusing_an_episode_number_still_discards_the_old_one() {
        let mut intake = Intake::new(&Sequencing::new());
        let mut tally = Tally::default();
        intake.offer(t(0, 0, 0, false), &mut tally, |_| true);
        intake.offer(t(0, 1, 0, false), &mut tally, |_| true);
        let mut again = t(0, 2, 0, true);
        again.step = 1;
        assert_eq!(
            intake.offer(again, &mut tally, |_| true),
            Offer::Committed { transitions: 1 }
        );
        assert_eq!(tally.discarded, 2);
    }

    #[test]
    fn a_resumed_intake_drops_what_the_checkpoint_holds_and_takes_the_rest() {
        let mut seq = Sequencing::new();
        seq.next_seq[0] = 10;
        let mut intake = Intake::new(&seq);
        let mut tally = Tally::default();
        assert_eq!(
            intake.offer(t(0, 9, 3, true), &mut tally, |_| true),
            Offer::Duplicate
        );
        assert_eq!(
            intake.offer(t(0, 10, 4, true), &mut tally, |_| true),
            Offer::Committed { transitions: 1 }
        );
    }

    #[test]
    fn rejected_transitions_are_counted_and_accounted_for() {
        let mut intake = Intake::new(&Sequencing::new());
        let mut tally = Tally::default();
        intake.offer(t(0, 0, 0, false), &mut tally, |_| true);
        intake.offer(t(0, 1, 0, true), &mut tally, |x| x.seq != 1);
        assert_eq!((tally.stored, tally.rejected), (1, 1));
        assert_eq!(intake.sequencing().next_seq[0], 2);
        assert_eq!(
            intake.offer(t(99, 0, 0, true), &mut tally, |_| true),
            Offer::UnknownWorker
        );
    }
}
