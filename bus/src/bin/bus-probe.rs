//! `bus-probe`: a small process that plays one side of the bus for the multi-process system
//! tests (`tests/tests/bus_*.rs`). It prints one `key value` line per event, flushed.

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use bus::{Bus, BusOptions, Role};
use clap::{Parser, Subcommand};
use schemas::TransitionHeader;

/// Plays one side of an equiloop bus for tests.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Run name (bus namespace).
    #[arg(long)]
    run: String,
    /// Schema version to claim (tests of the mismatch error).
    #[arg(long, default_value_t = schemas::SCHEMA_VERSION)]
    schema_version: u32,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Publish transitions as worker `worker`, with pixel values `expected_value(..)`.
    Worker {
        /// Worker id.
        #[arg(long)]
        worker: u32,
        /// Transitions to send (0 = until killed).
        #[arg(long, default_value_t = 0)]
        count: u64,
        /// Image sides to cycle through.
        #[arg(long, value_delimiter = ',', default_value = "128")]
        sides: Vec<usize>,
    },
    /// Play the learner: drain transitions, check every pixel, report counts.
    Learner,
    /// Wait for the newest weights and print their version and checksum check.
    WeightsLatest {
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 10.0)]
        timeout_s: f64,
    },
    /// Open every service of the run, print `opened` or the error, and stay until killed.
    Open,
    /// Remove the stale nodes of every dead equiloop process (any run) and list them.
    ReapAll,
}

/// Depth value of pixel `i` of image `img` (0 = obs, 1 = next_obs) of transition `seq` of
/// `worker`: exact in f32, different for every neighbouring pixel, image and transition.
pub fn expected_value(worker: u32, seq: u64, img: usize, i: usize) -> f32 {
    let k = (seq as usize * 7919 + i * 31 + img * 17 + worker as usize * 1_000_003) % 65_521;
    k as f32 * 1e-5
}

fn say(key: &str, value: impl std::fmt::Display) {
    let mut out = std::io::stdout().lock();
    // A closed stdout (the test stopped reading) must not stop the probe.
    let _ = writeln!(out, "{key} {value}");
    let _ = out.flush();
}

fn main() -> Result<()> {
    let args = Args::parse();
    let opts = BusOptions {
        schema_version: args.schema_version,
        ..Default::default()
    };
    let open = |role| Bus::open_with(&args.run, role, opts).context("open bus");
    match args.cmd {
        Cmd::Worker {
            worker,
            count,
            sides,
        } => send(&open(Role::Worker(worker))?, worker, count, &sides),
        Cmd::Learner => receive(&open(Role::Learner)?),
        Cmd::WeightsLatest { timeout_s } => newest_weights(&open(Role::Worker(0))?, timeout_s),
        Cmd::ReapAll => {
            for name in bus::reap_all_dead(bus::BusOptions::default().domain.as_deref())? {
                say("reaped", name);
            }
            Ok(())
        }
        Cmd::Open => hold_open(&open(Role::Tool("probe"))?),
    }
}

/// A worker: `count` transitions (0: forever) of the given sides, each value known from
/// (worker, seq, which, index).
fn send(bus: &Bus, worker: u32, count: u64, sides: &[usize]) -> Result<()> {
    let mut out = bus.transition_publisher().context("transition publisher")?;
    say("ready", worker);
    let mut obs = Vec::new();
    let mut next = Vec::new();
    let mut last = Instant::now();
    let mut seq = 0u64;
    while count == 0 || seq < count {
        let side = sides[seq as usize % sides.len()];
        obs.clear();
        next.clear();
        obs.extend((0..side * side).map(|i| expected_value(worker, seq, 0, i)));
        next.extend((0..side * side).map(|i| expected_value(worker, seq, 1, i)));
        let header = TransitionHeader {
            worker_id: worker,
            seq,
            reward: seq as f32,
            ..Default::default()
        };
        out.send(header, &obs, &next).context("send")?;
        seq += 1;
        if last.elapsed() >= Duration::from_millis(100) {
            last = Instant::now();
            say("sent", seq);
        }
    }
    say("sent", seq);
    say("done", seq);
    Ok(())
}

/// The learner: receives forever, counting transitions and those whose bytes are not the
/// expected ones, and publishes the count as the rate counter.
fn receive(bus: &Bus) -> Result<()> {
    let mut counter = bus.counter_writer().context("counter")?;
    let mut sub = bus
        .learner_transition_subscriber(&mut counter)
        .context("subscriber")?;
    say("ready", 0);
    let mut received = 0u64;
    let mut bad = 0u64;
    let mut last = Instant::now();
    loop {
        counter.tick()?;
        let n = sub.drain(usize::MAX, |t| {
            let h = t.header;
            let intact = |which: usize, values: &[f32]| {
                values
                    .iter()
                    .enumerate()
                    .all(|(i, v)| *v == expected_value(h.worker_id, h.seq, which, i))
            };
            if !(intact(0, t.obs) && intact(1, t.next_obs)) {
                bad += 1;
            }
            received += 1;
        })?;
        if n == 0 {
            std::thread::sleep(Duration::from_micros(50));
        }
        if last.elapsed() >= Duration::from_millis(100) {
            last = Instant::now();
            counter.set(schemas::RateCounter {
                env_steps_stored: received,
                ..Default::default()
            })?;
            say("received", received);
            say("bad", bad);
        }
    }
}

/// The newest published weights, within `timeout_s`: version, size, checksum verified.
fn newest_weights(bus: &Bus, timeout_s: f64) -> Result<()> {
    let mut sub = bus.weights_subscriber().context("weights subscriber")?;
    let deadline = Instant::now() + Duration::from_secs_f64(timeout_s);
    loop {
        if let Some(w) = sub.newest()? {
            say("version", w.header().version);
            say("params", w.params().len());
            say("verified", w.header().verify(w.params()).is_ok());
            return Ok(());
        }
        anyhow::ensure!(Instant::now() < deadline, "no weights within {timeout_s} s");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Opens a run's services as a tool and keeps them open (exit 3 when they cannot be opened).
fn hold_open(bus: &Bus) -> Result<()> {
    let result = (|| -> Result<_, bus::BusError> {
        let t = bus.transition_subscriber()?;
        let w = bus.weights_publisher(16)?;
        let a = bus.publisher::<schemas::Ack>()?;
        Ok((t, w, a))
    })();
    match result {
        Ok(kept) => {
            say("opened", 1);
            loop {
                std::thread::sleep(Duration::from_millis(50));
                let _ = &kept;
            }
        }
        Err(e) => {
            say("error", &e);
            std::process::exit(3);
        }
    }
}
