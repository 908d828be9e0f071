//! The learner's bus thread: it drains transitions to the SGD thread, follows the workers'
//! heartbeats and the `Control` commands, publishes what the SGD thread reports (weights,
//! acknowledgements, the rate-limit counter, stats), watches for a stall, and ends the run
//! once every worker is caught up.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, Sender, TryRecvError};
use schemas::{
    Ack, LearnerStats, MAX_WORKERS, RateCounter, RunConfig, Waiting, WeightsHeader, WorkerState,
    WorkerStatus, WorkerView,
};

use super::{Controls, LearnerError, LearnerSummary, Progress};
use crate::intake::Incoming;
use crate::sac::UpdateStats;
use crate::stall::StallWatch;

/// The bus endpoints the learner owns.
pub(super) struct Endpoints {
    pub counter: bus::CounterWriter,
    pub transitions: bus::TransitionSubscriber,
    pub acks: bus::Publisher<Ack>,
    pub stats: bus::Publisher<LearnerStats>,
    pub statuses: bus::Subscriber<WorkerStatus>,
    pub commands: bus::Subscriber<schemas::Control>,
    pub weights: bus::WeightsPublisher,
}

/// A worker's newest heartbeat, as the bus thread saw it.
#[derive(Clone, Copy)]
struct SeenWorker {
    state: WorkerState,
    pid: u32,
    /// The next sequence number it will send: all below were sent.
    next_seq: u64,
    waiting: Waiting,
    unacked: u64,
    outbox_capacity: u64,
    heard: Instant,
}

/// How long a worker counts as alive after its last heartbeat (sent every 500 ms).
const WORKER_SILENT: Duration = Duration::from_secs(5);

/// What the periodic report keeps between reports.
struct Report {
    last: Instant,
    /// The SGD rate is measured over windows of 5 s: at ~2 steps/s a 0.5 s report would read
    /// 0 or 2.
    window: (u64, Instant),
    sgd_rate: f32,
    stats: Option<UpdateStats>,
    buffer_len: u64,
    learner_waiting: Waiting,
}

/// The stall watch and what it has said.
struct Stalls {
    watch: StallWatch,
    timeout: Duration,
    last_log: Option<Instant>,
    /// The report of a run that cannot go on: the run stops and fails with it.
    cannot_go_on: Option<String>,
}

pub(super) struct BusSide<'a> {
    cfg: &'a RunConfig,
    controls: &'a Controls,
    incarnation: u64,
    run_id: schemas::RunId,
    io: Endpoints,
    /// Closed (None) once training is over and everything is in.
    to_sgd: Option<Sender<Incoming>>,
    from_sgd: Receiver<Progress>,
    /// `Ack::next_seq`: per worker, the number after those that arrived in order, here or
    /// taken by the SGD thread's intake. Counted as they arrive, not only when the SGD thread,
    /// busy in an update that may take seconds, takes them: a worker re-sends when this
    /// stands still short of what it sent.
    ack: Ack,
    summary: LearnerSummary,
    report: Report,
    stalls: Stalls,
    workers: [Option<SeenWorker>; MAX_WORKERS],
    first_update: Option<(Instant, u64)>,
    dirty: bool,
    training_done: bool,
    last_arrival: Instant,
}

impl<'a> BusSide<'a> {
    pub fn new(
        cfg: &'a RunConfig,
        controls: &'a Controls,
        incarnation: u64,
        run_id: schemas::RunId,
        io: Endpoints,
        to_sgd: Sender<Incoming>,
        from_sgd: Receiver<Progress>,
    ) -> Self {
        let mut ack = Ack::none(run_id);
        ack.incarnation = incarnation;
        let timeout = Duration::from_secs_f64(cfg.run.stall_timeout_s);
        let now = Instant::now();
        BusSide {
            cfg,
            controls,
            incarnation,
            run_id,
            io,
            to_sgd: Some(to_sgd),
            from_sgd,
            ack,
            summary: LearnerSummary::default(),
            report: Report {
                last: now,
                window: (0, now),
                sgd_rate: 0.0,
                stats: None,
                buffer_len: 0,
                learner_waiting: Waiting::Nothing,
            },
            stalls: Stalls {
                watch: StallWatch::new(timeout, now),
                timeout,
                last_log: None,
                cannot_go_on: None,
            },
            workers: [None; MAX_WORKERS],
            first_update: None,
            dirty: true,
            training_done: false,
            last_arrival: now,
        }
    }

    /// Runs until the SGD thread has finished; returns the summary and, for a run that could
    /// not go on, the stall report it stopped with.
    pub fn run(
        mut self,
        stop: &AtomicBool,
    ) -> Result<(LearnerSummary, Option<String>), LearnerError> {
        loop {
            let n = self.drain()?;
            self.read_workers()?;
            self.read_commands()?;
            let finished = self.take_progress()?;
            self.publish(n > 0)?;
            if self.report.last.elapsed() >= Duration::from_millis(500) {
                self.report()?;
            }
            self.close_when_everything_is_in();
            if finished {
                self.io.counter.set(self.rate_counter())?;
                self.io.acks.send(self.ack)?;
                return Ok((self.summary, self.stalls.cannot_go_on));
            }
            if stop.load(Ordering::Relaxed) {
                self.controls.stop.store(true, Ordering::Relaxed);
            }
            if n == 0 {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    }

    /// The counter the workers pace themselves and judge the learner's liveness by (stamped
    /// now).
    fn rate_counter(&self) -> RateCounter {
        RateCounter {
            stamp: schemas::Stamp::now(self.run_id),
            sgd_steps: self.summary.sgd_steps,
            env_steps_stored: self.summary.agent_steps,
            weights_version: self.summary.weights_version,
            incarnation: self.incarnation,
        }
    }

    /// Copies transitions out of shared memory and hands them to the SGD thread.
    fn drain(&mut self) -> Result<usize, LearnerError> {
        let (to_sgd, next_seq) = (&self.to_sgd, &mut self.ack.next_seq);
        let n = self.io.transitions.drain(1024, |t| {
            let h = t.header;
            if let Some(next) = next_seq.get_mut(h.worker_id as usize)
                && h.seq == *next
            {
                *next += 1;
            }
            if let Some(to_sgd) = to_sgd {
                // A send fails only when the SGD thread died; joining it reports why.
                let _ = to_sgd.send(Incoming {
                    worker_id: h.worker_id,
                    seq: h.seq,
                    obs: t.obs.to_vec(),
                    next_obs: t.next_obs.to_vec(),
                    flags: h.flags,
                    action: h.action.to_array(),
                    reward: h.reward,
                });
            }
        })?;
        if n > 0 {
            self.last_arrival = Instant::now();
        }
        Ok(n)
    }

    fn read_workers(&mut self) -> Result<(), LearnerError> {
        while let Some(status) = self.io.statuses.try_recv()? {
            let w = status.worker_id as usize;
            let (Some(state), true) = (status.state(), w < MAX_WORKERS) else {
                continue;
            };
            // A death report of an earlier process of a worker that restarted since is old
            // news.
            let current = self.workers[w].is_none_or(|s| s.pid == status.pid);
            if state == WorkerState::Dead && current {
                tracing::warn!(worker = w, pid = status.pid, "worker died");
            }
            if current || state != WorkerState::Dead {
                self.workers[w] = Some(SeenWorker {
                    state,
                    pid: status.pid,
                    next_seq: status.next_seq,
                    waiting: status.waiting(),
                    unacked: status.unacked,
                    outbox_capacity: status.outbox_capacity,
                    heard: Instant::now(),
                });
            }
        }
        Ok(())
    }

    /// Obeys the `Control` commands meant for the learner.
    fn read_commands(&mut self) -> Result<(), LearnerError> {
        use schemas::Command;
        while let Some(c) = self.io.commands.try_recv()? {
            if !c.applies_to(schemas::TARGET_LEARNER) {
                continue;
            }
            let Some(command) = c.command() else { continue };
            tracing::info!(?command, "control command");
            let flags = self.controls;
            match command {
                Command::Pause => flags.paused.store(true, Ordering::Relaxed),
                Command::Resume => flags.paused.store(false, Ordering::Relaxed),
                Command::Checkpoint => flags.checkpoint.store(true, Ordering::Relaxed),
                Command::Stop => flags.stop.store(true, Ordering::Relaxed),
            }
        }
        Ok(())
    }

    /// Takes every report of the SGD thread; returns whether it has finished.
    fn take_progress(&mut self) -> Result<bool, LearnerError> {
        loop {
            match self.from_sgd.try_recv() {
                Ok(p) => self.take(p)?,
                Err(TryRecvError::Empty) => return Ok(false),
                Err(TryRecvError::Disconnected) => return Ok(true),
            }
        }
    }

    fn take(&mut self, p: Progress) -> Result<(), LearnerError> {
        let s = &mut self.summary;
        if p.tally.sgd_steps > s.sgd_steps {
            let (t0, from) = *self
                .first_update
                .get_or_insert_with(|| (Instant::now(), s.sgd_steps));
            s.training_secs = t0.elapsed().as_secs_f64();
            s.steps_this_process = p.tally.sgd_steps - from;
        }
        s.sgd_steps = p.tally.sgd_steps;
        s.stored = p.tally.stored;
        s.agent_steps = p.tally.agent_steps;
        s.rejected = p.tally.rejected;
        s.duplicates = p.tally.duplicates;
        self.report.buffer_len = p.buffer_len;
        self.report.learner_waiting = p.waiting;
        for w in 0..MAX_WORKERS {
            self.ack.next_seq[w] = self.ack.next_seq[w].max(p.received_next[w]);
            self.ack.highest_stored_seq[w] =
                p.durable_next[w].checked_sub(1).unwrap_or(schemas::NO_SEQ);
        }
        self.ack.sgd_step = p.tally.sgd_steps;
        if let Some(stats) = p.stats {
            self.report.stats = Some(stats);
        }
        if let Some((version, params)) = p.weights {
            let header = WeightsHeader {
                version,
                sgd_step: p.tally.sgd_steps,
                group: self.cfg.network.group as u32,
                model: self.cfg.network.model as u32,
                n_hidden: self.cfg.network.n_hidden,
                incarnation: self.incarnation,
                ..Default::default()
            };
            self.io.weights.publish(header, &params)?;
            self.summary.weights_version = version;
        }
        self.dirty = true;
        if p.done && !self.training_done {
            self.training_done = true;
            // The final counter tells the workers the run is over.
            self.io.counter.set(self.rate_counter())?;
            self.last_arrival = Instant::now();
        }
        Ok(())
    }

    /// The counter and the acknowledgement, when something changed or every 250 ms.
    fn publish(&mut self, arrived: bool) -> Result<(), LearnerError> {
        if self.dirty || arrived || self.report.last.elapsed() >= Duration::from_millis(250) {
            self.io.counter.set(self.rate_counter())?;
            self.io.acks.send(self.ack)?;
            self.dirty = false;
        }
        self.io.counter.tick()?;
        self.io.weights.tick()?;
        self.io.acks.tick()?;
        Ok(())
    }

    /// The live workers as the stall report shows them.
    fn live_workers(&self) -> Vec<WorkerView> {
        self.workers
            .iter()
            .enumerate()
            .filter_map(|(w, s)| s.map(|s| (w, s)))
            .filter(|(_, s)| {
                !matches!(s.state, WorkerState::Dead | WorkerState::Stopped)
                    && s.heard.elapsed() < WORKER_SILENT
            })
            .map(|(w, s)| WorkerView {
                worker_id: w as u32,
                waiting: s.waiting,
                unacked: s.unacked,
                outbox_capacity: s.outbox_capacity,
                acked: self.ack.for_worker(w as u32),
            })
            .collect()
    }

    /// Seconds the run has been stalled (0 while it moves); logs the report once per timeout
    /// and stops a run that cannot go on.
    fn watch_stall(&mut self) -> f32 {
        if self.training_done {
            return 0.0;
        }
        let live = self.live_workers();
        let (sgd, stored) = (self.summary.sgd_steps, self.summary.stored);
        let waiting = self.report.learner_waiting;
        let st = &mut self.stalls;
        let Some(stall) = st.watch.observe(Instant::now(), sgd, stored, waiting, live) else {
            return 0.0;
        };
        if st.last_log.is_none_or(|t| t.elapsed() >= st.timeout) {
            let report = schemas::stall::explain(&stall);
            tracing::warn!("run stalled: {report}");
            st.last_log = Some(Instant::now());
            if stall.cannot_go_on() && st.cannot_go_on.is_none() {
                tracing::error!("the run cannot go on: stopping with a final checkpoint");
                st.cannot_go_on = Some(report);
                self.controls.stop.store(true, Ordering::Relaxed);
            }
        }
        stall.secs as f32
    }

    /// The learner's stats for the monitors, and its log line.
    fn report(&mut self) -> Result<(), LearnerError> {
        let stalled_s = self.watch_stall();
        let (cfg, summary, r) = (self.cfg, &self.summary, &mut self.report);
        let dt = r.window.1.elapsed().as_secs_f32();
        if dt >= 5.0 {
            r.sgd_rate = (summary.sgd_steps - r.window.0) as f32 / dt;
            r.window = (summary.sgd_steps, Instant::now());
        }
        let s = r.stats.unwrap_or(UpdateStats {
            critic_loss: f64::NAN,
            actor_loss: None,
            alpha_loss: None,
            alpha: cfg.sac.init_alpha,
            entropy: None,
            q_mean: f64::NAN,
            demo_loss: None,
        });
        // NaN is the report's "not measured" (before the first update, or the actor's side
        // during the critic warm-up).
        let or_nan = |v: Option<f64>| v.map_or(f32::NAN, |v| v as f32);
        self.io.stats.send(LearnerStats {
            sgd_steps: summary.sgd_steps,
            max_train_steps: cfg.run.max_train_steps,
            env_steps_stored: summary.stored,
            buffer_len: r.buffer_len,
            weights_version: summary.weights_version,
            sgd_steps_per_s: r.sgd_rate,
            update_to_data: summary.sgd_steps as f32 / (summary.agent_steps.max(1)) as f32,
            critic_loss: s.critic_loss as f32,
            actor_loss: or_nan(s.actor_loss),
            alpha_loss: or_nan(s.alpha_loss),
            alpha: s.alpha as f32,
            entropy: or_nan(s.entropy),
            q_mean: s.q_mean as f32,
            demo_loss: or_nan(s.demo_loss),
            waiting: r.learner_waiting as u32,
            stalled_s,
            ..Default::default()
        })?;
        self.io.stats.tick()?;
        tracing::info!(
            sgd = summary.sgd_steps,
            stored = summary.stored,
            agent_steps = summary.agent_steps,
            critic_loss = s.critic_loss,
            alpha = s.alpha,
            "learner"
        );
        r.last = Instant::now();
        Ok(())
    }

    /// After the end, once every worker has stopped and everything it sent is in (or after a
    /// long silence, or at once for a run that cannot go on), closes the channel: the SGD
    /// thread stores what is left, checkpoints — which acknowledges it all — saves and
    /// finishes.
    fn close_when_everything_is_in(&mut self) {
        if !self.training_done {
            return;
        }
        let caught_up = self.workers.iter().enumerate().all(|(w, s)| match s {
            None => true,
            Some(s) if s.state == WorkerState::Dead => true,
            Some(s) if s.state == WorkerState::Stopped => self.ack.next_seq[w] >= s.next_seq,
            Some(_) => false,
        });
        let quiet = self.last_arrival.elapsed();
        if (caught_up && quiet > Duration::from_millis(500))
            || quiet > Duration::from_secs(30)
            || self.stalls.cannot_go_on.is_some()
        {
            self.to_sgd = None;
        }
    }
}
