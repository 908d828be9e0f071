//! `bus-bench`: one-way latency and throughput of transitions between two processes, and
//! the broadcast of 5 MB weights to 4 subscriber processes. Prints a Markdown table.
//!
//! `cargo run --release -p bus --bin bus-bench`
//!
//! Latency is from the start of `send` (stamp taken, then loan and the worker writing the
//! whole observation into shared memory) to the moment the busy-polling receiver holds
//! the sample, on `CLOCK_REALTIME`, which all processes of the host share; one transition
//! is in flight at a time (the receiver acknowledges each). Throughput is measured
//! separately, with the worker sending as fast as the lossless learner path allows.

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use bus::{Bus, Role};
use clap::{Parser, Subcommand};
use schemas::{TransitionHeader, WeightsHeader, unix_ns_now};

/// Benchmarks the equiloop bus between processes.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Transitions per latency measurement.
    #[arg(long, default_value_t = 5000)]
    latency_samples: u64,
    /// Transitions per throughput measurement.
    #[arg(long, default_value_t = 20000)]
    throughput_samples: u64,
    /// Weights publications to the subscribers.
    #[arg(long, default_value_t = 40)]
    weights_samples: u64,
    #[command(subcommand)]
    role: Option<ChildRole>,
}

#[derive(Subcommand, Debug)]
enum ChildRole {
    /// (internal) The learner side: receive `count` transitions, print latency or rate.
    ReceiveTransitions {
        #[arg(long)]
        run: String,
        #[arg(long)]
        count: u64,
        /// Acknowledge every transition (the sender waits for it: one in flight).
        #[arg(long)]
        ack: bool,
    },
    /// (internal) A worker's weights subscriber: receive until `last` version, print latencies.
    ReceiveWeights {
        #[arg(long)]
        run: String,
        #[arg(long)]
        id: u32,
        #[arg(long)]
        last: u64,
    },
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

fn summary(mut lat_us: Vec<f64>) -> String {
    lat_us.sort_by(f64::total_cmp);
    format!(
        "{:.2} {:.2} {:.2} {}",
        percentile(&lat_us, 0.5),
        percentile(&lat_us, 0.99),
        lat_us.last().copied().unwrap_or(f64::NAN),
        lat_us.len()
    )
}

fn receive_transitions(run: &str, count: u64, ack: bool) -> Result<()> {
    let bus = Bus::open(run, Role::Learner)?;
    let mut counter = bus.counter_writer()?;
    let mut sub = bus.learner_transition_subscriber(&mut counter)?;
    let mut acks = bus.publisher::<schemas::Ack>()?;
    let mut a = schemas::Ack::none(bus.run_id());
    println!("ready");
    std::io::stdout().flush()?;
    let mut lat = Vec::with_capacity(count as usize);
    let mut got = 0;
    let mut first = None;
    let mut sum = 0.0f64;
    while got < count {
        counter.tick()?;
        if let Some(s) = sub.try_recv()? {
            let now = unix_ns_now();
            first.get_or_insert_with(Instant::now);
            let h = s.header();
            lat.push(now.saturating_sub(h.stamp.sent_unix_ns) as f64 / 1e3);
            // Touch the observation so the receiver really reads it.
            if let Ok(v) = s.view() {
                sum += f64::from(v.obs[v.obs.len() / 2]);
            }
            if ack {
                a.highest_stored_seq[0] = h.seq;
                acks.send(a)?;
            }
            got += 1;
        }
    }
    let elapsed = first.map_or(0.0, |t| t.elapsed().as_secs_f64());
    println!("latency {}", summary(lat));
    println!(
        "rate {:.0}",
        (count.saturating_sub(1)) as f64 / elapsed.max(1e-9)
    );
    println!("checksum {sum}");
    Ok(())
}

fn receive_weights(run: &str, id: u32, last: u64) -> Result<()> {
    let bus = Bus::open(run, Role::Worker(id))?;
    let mut sub = bus.weights_subscriber()?;
    println!("ready");
    std::io::stdout().flush()?;
    let mut lat = Vec::new();
    loop {
        if let Some(w) = sub.newest()? {
            // newest() verified the checksum over all 5 MB before returning.
            lat.push(unix_ns_now().saturating_sub(w.header().stamp.sent_unix_ns) as f64 / 1e3);
            if w.header().version >= last {
                break;
            }
        } else {
            std::thread::sleep(Duration::from_micros(20));
        }
    }
    println!("latency {}", summary(lat));
    Ok(())
}

struct ChildProc {
    child: Child,
    out: BufReader<std::process::ChildStdout>,
    run: String,
}

impl ChildProc {
    /// Starts this binary as `role` on `run`.
    fn spawn(role: &str, run: &str, args: &[String]) -> Result<Self> {
        let exe = std::env::current_exe()?;
        let mut child = Command::new(exe)
            .arg(role)
            .args(["--run", run])
            .args(args)
            .stdout(Stdio::piped())
            .spawn()
            .context("spawn child")?;
        let out = BufReader::new(child.stdout.take().context("child stdout")?);
        Ok(ChildProc {
            child,
            out,
            run: run.to_owned(),
        })
    }

    fn line(&mut self, key: &str) -> Result<String> {
        let mut line = String::new();
        loop {
            line.clear();
            if self.out.read_line(&mut line)? == 0 {
                bail!("child exited before printing '{key}'");
            }
            if let Some(rest) = line.trim().strip_prefix(key) {
                return Ok(rest.trim().to_owned());
            }
        }
    }
}

impl Drop for ChildProc {
    fn drop(&mut self) {
        // Let a child that is done exit on its own (and release its shared memory).
        let deadline = Instant::now() + Duration::from_secs(2);
        while Instant::now() < deadline && matches!(self.child.try_wait(), Ok(None)) {
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        // Joining the run removes what a killed child left behind.
        let _ = Bus::open(&self.run, Role::Tool("bench-reaper"));
    }
}

fn run_name(what: &str) -> String {
    format!(
        "bench-{what}-{}-{}",
        std::process::id(),
        unix_ns_now() % 1_000_000
    )
}

/// Sends `count` transitions of `side`², either one in flight (each waits for the
/// receiver's ack, so that a descheduled receiver delays one sample, not a queue of them)
/// or as fast as possible; returns (receiver's "p50 p99 max n" in µs, receiver's rate,
/// sender's rate).
fn transitions(side: usize, count: u64, one_in_flight: bool) -> Result<(String, f64, f64)> {
    let run = run_name("t");
    let mut args = vec!["--count".into(), count.to_string()];
    if one_in_flight {
        args.push("--ack".into());
    }
    let mut rx = ChildProc::spawn("receive-transitions", &run, &args)?;
    rx.line("ready")?;
    let bus = Bus::open(&run, Role::Worker(0))?;
    let mut tx = bus.transition_publisher()?;
    let mut acks = bus.subscriber::<schemas::Ack>()?;
    let deadline = Instant::now() + Duration::from_secs(10);
    while !tx.learner_known() {
        anyhow::ensure!(
            Instant::now() < deadline,
            "the receiver's id never reached the counter"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut obs = vec![0.0f32; side * side];
    let start = Instant::now();
    for seq in 0..count {
        // The worker writes a fresh observation each step; the bus copies it into the loan.
        obs[(seq as usize * 31) % (side * side)] = seq as f32;
        let h = TransitionHeader {
            worker_id: 0,
            seq,
            ..Default::default()
        };
        tx.send(h, &obs, &obs)?;
        if one_in_flight {
            let until = Instant::now() + Duration::from_secs(5);
            while acks.latest()?.and_then(|a| a.for_worker(0)) != Some(seq) {
                anyhow::ensure!(
                    Instant::now() < until,
                    "transition {seq} was not acknowledged"
                );
                std::hint::spin_loop();
            }
        }
    }
    let send_rate = count as f64 / start.elapsed().as_secs_f64();
    let lat = rx.line("latency")?;
    let rate: f64 = rx.line("rate")?.parse()?;
    Ok((lat, rate, send_rate))
}

/// Mean µs of one `send` (loan, write obs + next_obs, deliver) with no subscriber: the
/// worker's own cost, without any scheduling of a second process.
fn send_alone(side: usize, count: u64) -> Result<f64> {
    let run = run_name("s");
    let bus = Bus::open(&run, Role::Worker(0))?;
    let mut tx = bus.transition_publisher()?;
    let mut obs = vec![0.0f32; side * side];
    let h = TransitionHeader::default();
    tx.send(h, &obs, &obs)?;
    let start = Instant::now();
    for seq in 0..count {
        obs[(seq as usize * 31) % (side * side)] = seq as f32;
        tx.send(TransitionHeader { seq, ..h }, &obs, &obs)?;
    }
    Ok(start.elapsed().as_secs_f64() * 1e6 / count as f64)
}

/// p50 and p99 µs of send + receive in one thread (two nodes, one process): the whole
/// shared-memory path, observation write included, without any scheduling between processes.
fn same_thread(side: usize, count: u64) -> Result<(f64, f64)> {
    let run = run_name("l");
    let learner = Bus::open(&run, Role::Learner)?;
    let mut counter = learner.counter_writer()?;
    let mut sub = learner.learner_transition_subscriber(&mut counter)?;
    let worker = Bus::open(&run, Role::Worker(0))?;
    let mut tx = worker.transition_publisher()?;
    let mut obs = vec![0.0f32; side * side];
    let mut lat = Vec::with_capacity(count as usize);
    for seq in 0..count {
        obs[(seq as usize * 31) % (side * side)] = seq as f32;
        let t = Instant::now();
        tx.send(
            TransitionHeader {
                seq,
                ..Default::default()
            },
            &obs,
            &obs,
        )?;
        let s = sub.try_recv()?.context("sent transition not received")?;
        lat.push(t.elapsed().as_secs_f64() * 1e6);
        drop(s);
    }
    lat.sort_by(f64::total_cmp);
    Ok((percentile(&lat, 0.5), percentile(&lat, 0.99)))
}

fn weights(subscribers: u32, params: usize, count: u64) -> Result<(Vec<String>, f64)> {
    let run = run_name("w");
    let bus = Bus::open(&run, Role::Learner)?;
    let mut tx = bus.weights_publisher(params)?;
    let mut rx = Vec::new();
    for id in 0..subscribers {
        let mut c = ChildProc::spawn(
            "receive-weights",
            &run,
            &[
                "--id".into(),
                id.to_string(),
                "--last".into(),
                count.to_string(),
            ],
        )?;
        c.line("ready")?;
        rx.push(c);
    }
    let mut p = vec![0.0f32; params];
    let mut publish_s = Vec::new();
    for version in 1..=count {
        p[version as usize % params] = version as f32;
        let t = Instant::now();
        tx.publish(
            WeightsHeader {
                version,
                sgd_step: version,
                ..Default::default()
            },
            &p,
        )?;
        publish_s.push(t.elapsed().as_secs_f64());
        std::thread::sleep(Duration::from_millis(50));
    }
    let lines = rx
        .iter_mut()
        .map(|c| c.line("latency"))
        .collect::<Result<Vec<_>>>()?;
    let mean_publish_ms = publish_s.iter().sum::<f64>() / publish_s.len() as f64 * 1e3;
    Ok((lines, mean_publish_ms))
}

fn main() -> Result<()> {
    let args = Args::parse();
    match args.role {
        Some(ChildRole::ReceiveTransitions { run, count, ack }) => {
            return receive_transitions(&run, count, ack);
        }
        Some(ChildRole::ReceiveWeights { run, id, last }) => {
            return receive_weights(&run, id, last);
        }
        None => {}
    }
    println!(
        "| transition payload (obs + next_obs, f32) | 2 processes: one-way p50 µs | p99 µs | max µs | throughput, receiver msg/s | sender msg/s | send alone µs | 1 thread: send→receive p50 µs | p99 µs |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (label, side) in [
        ("64 KB (2 × 90²)", 90usize),
        ("128 KB (2 × 128², the real one)", 128),
        ("256 KB (2 × 181²)", 181),
    ] {
        let (lat, _, _) = transitions(side, args.latency_samples, true)?;
        let (_, rate, send_rate) = transitions(side, args.throughput_samples, false)?;
        let alone = send_alone(side, args.throughput_samples)?;
        let (p50, p99) = same_thread(side, args.latency_samples)?;
        let f: Vec<&str> = lat.split_whitespace().collect();
        println!(
            "| {label} | {} | {} | {} | {rate:.0} | {send_rate:.0} | {alone:.2} | {p50:.2} | {p99:.2} |",
            f[0], f[1], f[2]
        );
    }
    let params = 5 * 1024 * 1024 / 4;
    let (lines, publish_ms) = weights(4, params, args.weights_samples)?;
    println!();
    println!("| weights 5 MB → 4 subscriber processes | p50 µs | p99 µs | max µs | received |");
    println!("|---|---|---|---|---|");
    for (i, l) in lines.iter().enumerate() {
        let f: Vec<&str> = l.split_whitespace().collect();
        println!(
            "| subscriber {i} (publish → verified receipt) | {} | {} | {} | {}/{} |",
            f[0], f[1], f[2], f[3], args.weights_samples
        );
    }
    println!();
    println!("weights publish (loan + write 5 MB + checksum + send): mean {publish_ms:.2} ms");
    Ok(())
}
