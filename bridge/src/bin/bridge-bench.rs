//! `bridge-bench`: the bus between hosts on loopback. Two bus domains on this machine stand
//! for two hosts, each with its `bus-bridge` process; this process is a worker on one and the
//! learner on the other. Prints a Markdown table, one row per transport (plain TCP, TLS with a
//! lab key made for the bench):
//! - transitions per second, worker → learner, sent as fast as the lossless path allows
//!   (128 × 128 depth images, obs and next obs: 131 KB each), from the first send to the last
//!   receipt;
//! - each bridge's CPU over that phase (cores: its user + system time / wall time);
//! - the latency from a weights publication on the learner's bus to its arrival on the worker
//!   host's bus (what a worker's hot swap waits for; the swap itself is the worker's copy),
//!   median and 90th percentile, for 1.2 MB and 5 MB of weights.
//!
//! `cargo build --release -p bridge && target/release/bridge-bench`

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use bus::{Bus, BusOptions, Role};
use clap::Parser;
use schemas::{RunConfig, TransitionHeader, WeightsHeader};

/// Benchmarks two bus bridges on loopback.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Transitions per throughput measurement.
    #[arg(long, default_value_t = 3000)]
    transitions: u64,
    /// Weights publications per latency measurement.
    #[arg(long, default_value_t = 30)]
    weights: u64,
}

const SIDE: usize = 128;

fn main() -> Result<()> {
    let args = Args::parse();
    bus::quiet_iceoryx2_logs();
    let tmp = tempfile::tempdir()?;
    let key = tmp.path().join("lab-key");
    bridge::lab_key::make(&key, &["127.0.0.1".to_owned()])?;
    println!(
        "| transport | transitions/s (131 KB each) | MB/s | bridge CPU, worker host | bridge CPU, learner host | weights 1.2 MB → worker host, p50 / p90 | weights 5 MB, p50 / p90 |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (name, lab_key) in [("TCP", None), ("TLS (lab key)", Some(key.as_path()))] {
        let row = measure(&args, tmp.path(), lab_key)
            .with_context(|| format!("measuring over {name}"))?;
        println!("| {name} | {row} |");
    }
    Ok(())
}

/// Both bridges of one run and what this process holds on each host's bus.
struct Hosts {
    bridges: [Child; 2],
    domains: [String; 2],
    worker: Bus,
    learner: Bus,
}

impl Drop for Hosts {
    /// Stops each bridge as Ctrl-C would, so that it leaves nothing in shared memory.
    fn drop(&mut self) {
        for b in &mut self.bridges {
            // SAFETY: kill(2) on the pid of our own child, which we have not waited for yet.
            unsafe { libc::kill(b.id() as i32, libc::SIGINT) };
            let deadline = Instant::now() + Duration::from_secs(5);
            while matches!(b.try_wait(), Ok(None)) && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = b.kill();
            let _ = b.wait();
        }
        for d in &self.domains {
            let _ = bus::reap_all_dead(Some(d));
        }
    }
}

fn measure(args: &Args, dir: &Path, lab_key: Option<&Path>) -> Result<String> {
    let run = format!(
        "bridge-bench-{}-{}",
        std::process::id(),
        lab_key.is_some() as u8
    );
    let hosts = start(dir, &run, lab_key)?;
    let (rate, cpu) = transitions(&hosts, args.transitions)?;
    let mb = rate * (TransitionHeader::payload_len(SIDE) * 4) as f64 / 1e6;
    let mut cells = vec![
        format!("{rate:.0}"),
        format!("{mb:.0}"),
        format!("{:.2}", cpu[0]),
        format!("{:.2}", cpu[1]),
    ];
    for floats in [300_000, 1_300_000] {
        let (p50, p90) = weights(&hosts, args.weights, floats)?;
        cells.push(format!("{p50:.1} ms / {p90:.1} ms"));
    }
    Ok(cells.join(" | "))
}

fn start(dir: &Path, run: &str, lab_key: Option<&Path>) -> Result<Hosts> {
    let mut cfg = RunConfig::default();
    cfg.run.name = run.to_owned();
    cfg.bridge.learner_host = "127.0.0.1".into();
    cfg.bridge.port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    cfg.bridge.lab_key = lab_key.map(|k| k.display().to_string()).unwrap_or_default();
    let config = dir.join(format!("{run}.toml"));
    std::fs::write(&config, cfg.to_toml())?;
    let domains = [format!("{run}-w"), format!("{run}-l")];
    let on = |d: &str| BusOptions {
        domain: Some(d.to_owned()),
        ..BusOptions::default()
    };
    // This process is the learner on the learner host's bus before its bridge joins it.
    let learner = Bus::open_with(run, Role::Learner, on(&domains[1]))?;
    let exe = std::env::current_exe()?.with_file_name("bus-bridge");
    let bridge = |side: &str, domain: &str| -> Result<Child> {
        Command::new(&exe)
            .args(["run", "--config"])
            .arg(&config)
            .args(["--side", side, "--host", side])
            .env(bus::DOMAIN_VAR, domain)
            .stdout(Stdio::null())
            .spawn()
            .with_context(|| format!("starting {}", exe.display()))
    };
    let bridges = [
        bridge("workers", &domains[0])?,
        bridge("learner", &domains[1])?,
    ];
    // The worker-side bridge takes the learner's role there; join as a worker once it has.
    std::thread::sleep(Duration::from_secs(2));
    let worker = Bus::open_with(run, Role::Worker(0), on(&domains[0]))?;
    Ok(Hosts {
        bridges,
        domains,
        worker,
        learner,
    })
}

/// Transitions per second, worker host → learner host, and the two bridges' CPU (cores).
fn transitions(hosts: &Hosts, count: u64) -> Result<(f64, [f64; 2])> {
    let mut counter = hosts.learner.counter_writer()?;
    let mut intake = hosts.learner.learner_transition_subscriber(&mut counter)?;
    let mut publisher = hosts.worker.transition_publisher()?;
    let image = vec![0.25_f32; SIDE * SIDE];
    // One transition first, until it arrives: the path is up.
    let header = |seq| TransitionHeader {
        seq,
        ..TransitionHeader::default()
    };
    let deadline = Instant::now() + Duration::from_secs(30);
    'up: loop {
        publisher.send(header(0), &image, &image)?;
        let sent = Instant::now();
        while sent.elapsed() < Duration::from_millis(500) {
            if intake.try_recv()?.is_some() {
                break 'up;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        if Instant::now() > deadline {
            bail!("no transition crossed the bridges within 30 s");
        }
    }
    while intake.try_recv()?.is_some() {}
    let cpu0 = hosts.bridges.each_ref().map(|b| cpu_seconds(b.id()));
    let t0 = Instant::now();
    let (mut sent, mut got) = (1, 0);
    while got < count {
        if sent <= count {
            publisher.send(header(sent), &image, &image)?;
            sent += 1;
        }
        while intake.try_recv()?.is_some() {
            got += 1;
        }
        if t0.elapsed() > Duration::from_secs(300) {
            bail!("{got} of {count} transitions arrived within 300 s");
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    let cpu = [0, 1].map(|i| (cpu_seconds(hosts.bridges[i].id()) - cpu0[i]) / wall);
    Ok((count as f64 / wall, cpu))
}

/// Median and 90th percentile (ms) from a weights publication on the learner host's bus to
/// its arrival on the worker host's bus, `count` publications of `floats` parameters.
fn weights(hosts: &Hosts, count: u64, floats: usize) -> Result<(f64, f64)> {
    let mut publisher = hosts.learner.weights_publisher(floats)?;
    let mut subscriber = hosts.worker.weights_subscriber()?;
    let params = vec![0.5_f32; floats];
    let mut ms = Vec::new();
    let base = u64::from(floats as u32) * 1000;
    for v in 1..=count {
        let header = WeightsHeader {
            version: base + v,
            ..WeightsHeader::default()
        };
        let t0 = Instant::now();
        publisher.publish(header, &params)?;
        loop {
            if let Some(w) = subscriber.newest()?
                && w.header().version == base + v
            {
                break;
            }
            if t0.elapsed() > Duration::from_secs(10) {
                bail!(
                    "weights v{} did not reach the worker host within 10 s",
                    base + v
                );
            }
            std::thread::sleep(Duration::from_micros(100));
        }
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
        std::thread::sleep(Duration::from_millis(100));
    }
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    Ok((at(0.5), at(0.9)))
}

/// User + system CPU seconds of process `pid` so far.
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command name (which is in parentheses and may hold spaces).
    let rest = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<f64> = rest
        .split_whitespace()
        .map(|x| x.parse().unwrap_or(0.0))
        .collect();
    // SAFETY: sysconf has no preconditions.
    let ticks = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    (f.get(11).copied().unwrap_or(0.0) + f.get(12).copied().unwrap_or(0.0)) / ticks.max(1.0)
}
