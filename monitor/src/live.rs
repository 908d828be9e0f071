//! Attaching to a live run: read the bus, keep the state, write metrics and plots.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use bus::{Bus, BusOptions, Role, TransitionSample};
use schemas::{EpisodeStats, LearnerStats, TransitionFlags, WorkerStatus};

use crate::metrics::{self, MetricsWriter};
use crate::plot;
use crate::state::RunState;

/// What `monitor --run` does.
#[derive(Clone, Debug)]
pub struct AttachConfig {
    pub run: String,
    /// Folder for `metrics.jsonl` and the PNG figures.
    pub out: PathBuf,
    /// Worker whose latest observation is drawn.
    pub worker: u32,
    /// How often the figures are redrawn.
    pub plot_every: Duration,
    /// How often the status line is printed.
    pub status_every: Duration,
    /// Bins of the learning curves.
    pub bins: usize,
}

/// How the monitor failed.
#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    /// The bus cannot be joined or read: see the bus error.
    #[error(transparent)]
    Bus(#[from] bus::BusError),
    /// The metrics file cannot be written or read.
    #[error(transparent)]
    Metrics(#[from] metrics::MetricsError),
    /// A figure cannot be written.
    #[error(transparent)]
    Plot(#[from] plot::PlotError),
    /// A control command reached no process of the run.
    #[error(
        "no process of run '{run}' listens for control commands (waited {secs} s): is the run's learner running under that name?"
    )]
    NoReceiver { run: String, secs: u64 },
}

/// What an attach session saw, returned when it detaches.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Summary {
    pub episodes: u64,
    pub learner_reports: u64,
    pub records: u64,
}

/// How often the bus is polled. Every service the monitor reads overwrites or skips it
/// when it lags, so the poll rate only decides how much it sees, never the run's speed.
const POLL: Duration = Duration::from_millis(10);

/// Attaches to `cfg.run` until Ctrl-C / SIGTERM (or `stop()` returns true), then writes
/// the figures once more and detaches.
pub fn attach(cfg: &AttachConfig, mut stop: impl FnMut() -> bool) -> Result<Summary, MonitorError> {
    let bus = Bus::open_with(
        &cfg.run,
        Role::Monitor,
        BusOptions {
            handle_signals: true,
            ..Default::default()
        },
    )?;
    let mut episodes = bus.subscriber::<EpisodeStats>()?;
    let mut learner = bus.subscriber::<LearnerStats>()?;
    let mut workers = bus.subscriber::<WorkerStatus>()?;
    let mut transitions = bus.transition_subscriber()?;
    let metrics_path = cfg.out.join("metrics.jsonl");
    let mut writer = MetricsWriter::append(&metrics_path)?;
    tracing::info!(run = %cfg.run, out = %cfg.out.display(), "monitor attached");

    let tty = std::io::stdout().is_terminal();
    let start = Instant::now();
    let (mut last_status, mut last_plot) = (start, start);
    let mut state = RunState::default();
    let mut summary = Summary {
        episodes: 0,
        learner_reports: 0,
        records: 0,
    };
    let mut newest_obs: Option<TransitionSample> = None;
    let mut drawn_seq = None;

    while bus.wait(POLL) && !stop() {
        let wall = start.elapsed().as_secs_f64();
        for e in episodes.drain()? {
            for r in state.on_episode(&e, wall) {
                writer.write(&r)?;
                summary.records += 1;
            }
            summary.episodes += 1;
        }
        for l in learner.drain()? {
            for r in state.on_learner(&l, wall) {
                writer.write(&r)?;
                summary.records += 1;
            }
            summary.learner_reports += 1;
        }
        for w in workers.drain()? {
            state.on_worker(&w);
        }
        while let Some(t) = transitions.try_recv()? {
            state.on_transition(t.header().worker_id, t.header().seq);
            if t.header().worker_id == cfg.worker {
                newest_obs = Some(t);
            }
        }

        if last_status.elapsed() >= cfg.status_every {
            last_status = Instant::now();
            state.workers_alive = bus
                .participants()?
                .iter()
                .filter(|p| p.alive && p.worker_id().is_some())
                .count();
            let line = state.status_line();
            let mut out = std::io::stdout().lock();
            // A closed terminal must not stop the monitor from writing its files.
            let _ = if tty {
                write!(out, "\r\x1b[2K{line}")
            } else {
                writeln!(out, "{line}")
            };
            let _ = out.flush();
        }
        if last_plot.elapsed() >= cfg.plot_every {
            last_plot = Instant::now();
            writer.flush()?;
            render(cfg, &metrics_path, newest_obs.as_ref(), &mut drawn_seq)?;
        }
    }
    writer.flush()?;
    render(cfg, &metrics_path, newest_obs.as_ref(), &mut drawn_seq)?;
    if tty {
        println!();
    }
    tracing::info!(run = %cfg.run, ?summary, "monitor detached");
    Ok(summary)
}

fn render(
    cfg: &AttachConfig,
    metrics_path: &std::path::Path,
    obs: Option<&TransitionSample>,
    drawn_seq: &mut Option<u64>,
) -> Result<(), MonitorError> {
    let records = metrics::read(metrics_path)?;
    match plot::learning_curves(&[records], &cfg.out, cfg.bins) {
        Ok(_) | Err(plot::PlotError::Empty { .. }) => {}
        Err(e) => return Err(e.into()),
    }
    if let Some(t) = obs
        && *drawn_seq != Some(t.header().seq)
        && let Ok(v) = t.view()
    {
        let h = v.header;
        let holding = if h.flags.contains(TransitionFlags::HOLDING) {
            ", holding"
        } else {
            ""
        };
        let title = format!(
            "worker {} · episode {} step {}{holding}",
            h.worker_id, h.episode, h.step
        );
        let path = cfg
            .out
            .join(format!("observation_worker{}.png", h.worker_id));
        plot::observation(&path, h.side as usize, v.obs, &title)?;
        *drawn_seq = Some(h.seq);
    }
    Ok(())
}
