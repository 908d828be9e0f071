//! What the monitor knows about the run, built from the messages it reads.

use std::collections::{BTreeMap, VecDeque};

use schemas::{EpisodeStats, LearnerStats, WorkerState, WorkerStatus};

use crate::metrics::{self, Record};

/// Episodes the success rate is taken over.
pub const SUCCESS_WINDOW: usize = 100;

/// The live state of a run as seen from the bus.
#[derive(Debug, Default)]
pub struct RunState {
    /// Latest env-step count per worker id.
    worker_steps: BTreeMap<u32, u64>,
    /// Latest state per worker id.
    worker_states: BTreeMap<u32, WorkerState>,
    /// Latest heartbeat per worker id (what it waits for, its outbox).
    worker_status: BTreeMap<u32, WorkerStatus>,
    /// Workers whose processes are on the bus now (from the node list).
    pub workers_alive: usize,
    pub episodes: u64,
    /// Success of the most recent non-expert episodes, newest last.
    recent: VecDeque<bool>,
    pub learner: Option<LearnerStats>,
    /// (wall seconds, SGD steps) at the first report with an update, and at the newest: the
    /// ETA uses the mean rate between them, steadier than the learner's 5 s window.
    sgd_span: Option<((f64, u64), (f64, u64))>,
}

impl RunState {
    /// Env steps of the whole run: the sum over workers of their latest counts.
    pub fn env_steps(&self) -> u64 {
        self.worker_steps.values().sum()
    }

    /// Success rate over the last [`SUCCESS_WINDOW`] non-expert episodes.
    pub fn success_rate(&self) -> Option<f64> {
        let s: Vec<bool> = self.recent.iter().copied().collect();
        crate::recent_success_rate(&s, SUCCESS_WINDOW)
    }

    fn sgd_steps(&self) -> u64 {
        self.learner.map_or(0, |l| l.sgd_steps)
    }

    /// Takes in one finished episode; returns its metric records.
    pub fn on_episode(&mut self, e: &EpisodeStats, wall_s: f64) -> Vec<Record> {
        let steps = self.worker_steps.entry(e.worker_id).or_default();
        *steps = (*steps).max(e.worker_env_steps);
        self.episodes += 1;
        let expert = e.expert != 0;
        if !expert {
            self.recent.push_back(e.success != 0);
            while self.recent.len() > SUCCESS_WINDOW {
                self.recent.pop_front();
            }
        }
        let env_step = self.env_steps();
        let sgd_step = e.sgd_step.max(self.sgd_steps());
        let rec = |name: &str, value: f64| Record {
            name: name.to_owned(),
            value,
            env_step,
            sgd_step,
            wall_s,
            worker: Some(e.worker_id),
            expert,
        };
        vec![
            rec(metrics::EPISODIC_RETURN, e.episodic_return.into()),
            rec(metrics::DISCOUNTED_RETURN, e.discounted_return.into()),
            rec(metrics::SUCCESS, f64::from(e.success)),
            rec(metrics::EPISODE_LENGTH, f64::from(e.length)),
        ]
    }

    /// Takes in the learner's report; returns its metric records.
    pub fn on_learner(&mut self, l: &LearnerStats, wall_s: f64) -> Vec<Record> {
        self.learner = Some(*l);
        if l.sgd_steps > 0 {
            let now = (wall_s, l.sgd_steps);
            let first = self.sgd_span.map_or(now, |(first, _)| first);
            self.sgd_span = Some((first, now));
        }
        let env_step = self.env_steps().max(l.env_steps_stored);
        let rec = |name: &str, value: f64| Record {
            name: name.to_owned(),
            value,
            env_step,
            sgd_step: l.sgd_steps,
            wall_s,
            worker: None,
            expert: false,
        };
        vec![
            rec(metrics::SGD_STEPS, l.sgd_steps as f64),
            rec(metrics::SGD_STEPS_PER_S, l.sgd_steps_per_s.into()),
            rec(metrics::UPDATE_TO_DATA, l.update_to_data.into()),
            rec(metrics::BUFFER_LEN, l.buffer_len as f64),
            rec(metrics::CRITIC_LOSS, l.critic_loss.into()),
            rec(metrics::ACTOR_LOSS, l.actor_loss.into()),
            rec(metrics::ALPHA_LOSS, l.alpha_loss.into()),
            rec(metrics::ALPHA, l.alpha.into()),
            rec(metrics::ENTROPY, l.entropy.into()),
            rec(metrics::Q_MEAN, l.q_mean.into()),
            rec(metrics::DEMO_LOSS, l.demo_loss.into()),
        ]
    }

    /// Takes in a transition seen on the bus: a worker's sequence number + 1 is its env-step
    /// count (the monitor sees only some transitions; counts only grow).
    pub fn on_transition(&mut self, worker_id: u32, seq: u64) {
        let steps = self.worker_steps.entry(worker_id).or_default();
        *steps = (*steps).max(seq + 1);
    }

    /// Takes in a worker's heartbeat or death.
    pub fn on_worker(&mut self, w: &WorkerStatus) {
        let steps = self.worker_steps.entry(w.worker_id).or_default();
        *steps = (*steps).max(w.env_steps);
        if let Some(s) = w.state() {
            self.worker_states.insert(w.worker_id, s);
        }
        self.worker_status.insert(w.worker_id, *w);
    }

    /// The learner's stall report, rebuilt from the same messages the learner reads, while
    /// it reports one.
    pub fn stall(&self) -> Option<schemas::Stall> {
        let l = self.learner.filter(|l| l.stalled_s > 0.0)?;
        let workers = self
            .worker_status
            .values()
            .filter(|w| !matches!(w.state(), Some(WorkerState::Dead | WorkerState::Stopped)))
            .map(|w| schemas::WorkerView {
                worker_id: w.worker_id,
                waiting: w.waiting(),
                unacked: w.unacked,
                outbox_capacity: w.outbox_capacity,
                // The outbox holds every number from the one after the last ack on.
                acked: w.next_seq.checked_sub(w.unacked + 1),
            })
            .collect();
        Some(schemas::Stall {
            secs: f64::from(l.stalled_s),
            sgd_steps: l.sgd_steps,
            stored: l.env_steps_stored,
            learner: schemas::Waiting::from_code(l.waiting),
            workers,
        })
    }

    /// Workers last reported dead.
    pub fn dead_workers(&self) -> Vec<u32> {
        self.worker_states
            .iter()
            .filter(|(_, s)| **s == WorkerState::Dead)
            .map(|(id, _)| *id)
            .collect()
    }

    /// One line for the terminal.
    pub fn status_line(&self) -> String {
        let success = self
            .success_rate()
            .map_or("-".to_owned(), |r| format!("{:.0}%", r * 100.0));
        let mut line = format!(
            "workers {} | env steps {} | episodes {} | success(last {SUCCESS_WINDOW}) {success}",
            self.workers_alive,
            self.env_steps(),
            self.episodes,
        );
        match &self.learner {
            // Losses are NaN until the first update (the expert phase, or pre-training).
            Some(l) if l.sgd_steps == 0 => line.push_str(&format!(
                " | sgd 0 | buffer {} | learner: no update yet",
                l.buffer_len
            )),
            Some(l) => line.push_str(&format!(
                " | sgd {}/{} ({:.2}/s{}) | utd {:.2} | buffer {} | critic {:.4} actor {:.4} | alpha {:.4}",
                l.sgd_steps, l.max_train_steps, l.sgd_steps_per_s, self.eta(), l.update_to_data, l.buffer_len, l.critic_loss, l.actor_loss, l.alpha
            )),
            None => line.push_str(" | learner: no report yet"),
        }
        let dead = self.dead_workers();
        if !dead.is_empty() {
            line.push_str(&format!(" | dead workers {dead:?}"));
        }
        if let Some(stall) = self.stall() {
            line.push_str(&format!(" | STALLED: {}", schemas::stall::explain(&stall)));
        }
        line
    }

    /// ", ETA 12 min" from the mean SGD rate since the first update and the steps left;
    /// empty until there is a rate.
    fn eta(&self) -> String {
        let (Some(l), Some(((t0, s0), (t1, s1)))) = (self.learner, self.sgd_span) else {
            return String::new();
        };
        let left = l.max_train_steps.saturating_sub(l.sgd_steps) as f64;
        if left == 0.0 || t1 <= t0 || s1 <= s0 {
            return String::new();
        }
        format_eta(left * (t1 - t0) / (s1 - s0) as f64)
    }
}

fn format_eta(secs: f64) -> String {
    if secs < 90.0 {
        format!(", ETA {secs:.0} s")
    } else if secs < 5400.0 {
        format!(", ETA {:.0} min", secs / 60.0)
    } else {
        format!(", ETA {:.1} h", secs / 3600.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episodes_sum_env_steps_over_workers_and_expert_episodes_do_not_count_for_success() {
        let mut s = RunState::default();
        let ep = |worker_id, steps, success, expert| EpisodeStats {
            worker_id,
            worker_env_steps: steps,
            success,
            expert,
            discounted_return: 0.9,
            ..Default::default()
        };
        s.on_episode(&ep(0, 10, 1, 1), 0.0);
        s.on_episode(&ep(1, 5, 0, 0), 0.0);
        let recs = s.on_episode(&ep(0, 20, 1, 0), 0.0);
        assert_eq!(s.env_steps(), 25);
        assert_eq!(s.success_rate(), Some(0.5));
        let d = recs
            .iter()
            .find(|r| r.name == metrics::DISCOUNTED_RETURN)
            .unwrap();
        assert_eq!((d.env_step, d.worker), (25, Some(0)));
        assert!((d.value - 0.9).abs() < 1e-6);
        assert!(
            s.status_line().contains("episodes 3")
                && s.status_line().contains("success(last 100) 50%")
        );
    }

    #[test]
    fn the_status_line_shows_the_learner_and_dead_workers() {
        let mut s = RunState::default();
        s.on_learner(
            &LearnerStats {
                critic_loss: f32::NAN,
                buffer_len: 700,
                ..Default::default()
            },
            0.5,
        );
        let line = s.status_line();
        assert!(
            line.contains("buffer 700 | learner: no update yet") && !line.contains("NaN"),
            "{line}"
        );
        let stats = LearnerStats {
            sgd_steps: 7,
            max_train_steps: 907,
            sgd_steps_per_s: 0.5,
            alpha: 0.01,
            ..Default::default()
        };
        s.on_learner(&stats, 1.0);
        assert!(
            s.status_line().contains("sgd 7/907 (0.50/s)"),
            "no rate yet"
        );
        // 10 steps in 20 s: 890 left take 30 min.
        s.on_learner(
            &LearnerStats {
                sgd_steps: 17,
                ..stats
            },
            21.0,
        );
        s.on_worker(&WorkerStatus::dead(schemas::RunId(1), 3, 99));
        let line = s.status_line();
        assert!(
            line.contains("sgd 17/907 (0.50/s, ETA 30 min)")
                && line.contains("alpha 0.0100")
                && line.contains("dead workers [3]"),
            "{line}"
        );
    }

    #[test]
    fn a_stalled_learner_puts_its_report_with_the_workers_outboxes_on_the_status_line() {
        let mut s = RunState::default();
        let worker = WorkerStatus {
            worker_id: 0,
            state: WorkerState::Paused as u32,
            next_seq: 2048,
            unacked: 2048,
            outbox_capacity: 2048,
            waiting: schemas::Waiting::Ack as u32,
            ..Default::default()
        };
        s.on_worker(&worker);
        let stats = LearnerStats {
            sgd_steps: 955,
            env_steps_stored: 2048,
            waiting: schemas::Waiting::AgentSteps as u32,
            ..Default::default()
        };
        s.on_learner(&stats, 1.0);
        assert!(!s.status_line().contains("STALLED"), "not stalled yet");
        s.on_learner(
            &LearnerStats {
                stalled_s: 61.0,
                ..stats
            },
            62.0,
        );
        let line = s.status_line();
        assert!(
            line.contains("STALLED: no SGD step and no stored transition for 61 s")
                && line.contains("worker 0 waits for an acknowledgement")
                && line.contains("outbox 2048/2048, last ack none"),
            "{line}"
        );
    }
}
