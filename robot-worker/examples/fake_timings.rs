//! Timings of the protocol against the fake UR5 on loopback: RTDE handshake, output package
//! interval, an acknowledged 1 mm move (one control tick plus the acknowledgement) and a
//! protective-stop recovery with a 0.3 s unlock rule. Prints a table.
//!
//! `cargo run -p robot-worker --example fake_timings`

use std::time::{Duration, Instant};

use anyhow::Context;
use robot_worker::fake::{FakeConfig, FakePorts, FakeUr5};
use robot_worker::safety::limits::WorkspaceBox;
use robot_worker::safety::recovery::{Recovery, RecoveryConfig};
use robot_worker::ur::arm::{self, Arm, ArmConfig, ArmError};
use robot_worker::ur::dashboard::Dashboard;
use robot_worker::ur::rtde::{RtdeClient, RtdeConfig};
use robot_worker::ur::script::RegisterMap;

fn stats(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    let median = v[v.len() / 2];
    let p95 = v[(v.len() * 95 / 100).min(v.len() - 1)];
    (median, p95, v[v.len() - 1])
}

fn main() -> anyhow::Result<()> {
    let fake = FakeUr5::start(FakeConfig::for_tests()).context("starting the fake")?;
    let p = fake.ports();
    let rtde_addr = FakePorts::addr(p.rtde);

    let mut handshakes = Vec::new();
    for _ in 0..20 {
        let t = Instant::now();
        let c = RtdeClient::connect(
            rtde_addr,
            RtdeConfig::default(),
            arm::recipes(RegisterMap { base: 30 }),
        )?;
        c.next_sample(0)?;
        handshakes.push(t.elapsed().as_secs_f64() * 1e3);
        drop(c);
        // The fake frees the registers when it sees the connection close.
        std::thread::sleep(Duration::from_millis(50));
    }

    let client = RtdeClient::connect(
        rtde_addr,
        RtdeConfig::default(),
        arm::recipes(RegisterMap { base: 36 }),
    )?;
    let mut last = client.next_sample(0)?;
    let mut intervals = Vec::new();
    for _ in 0..250 {
        let s = client.next_sample(last.count)?;
        intervals.push((s.received - last.received).as_secs_f64() * 1e3);
        last = s;
    }
    drop(client);

    let mut cfg = ArmConfig::new(rtde_addr, FakePorts::addr(p.script));
    cfg.tool_speed_m_s = 0.25;
    let mut arm = Arm::connect(cfg)?;
    let mut moves = Vec::new();
    for i in 0..50 {
        let mut target = arm.state()?.tcp_pose;
        target[0] += if i % 2 == 0 { 0.001 } else { -0.001 };
        let t = Instant::now();
        arm.move_to(target)?;
        moves.push(t.elapsed().as_secs_f64() * 1e3);
    }

    let mut dash = Dashboard::connect(FakePorts::addr(p.dashboard), Duration::from_secs(2))?;
    let here = arm.state()?.tcp_pose;
    let observed = match arm.move_to([here[0], here[1], -0.5, here[3], here[4], here[5]]) {
        Err(ArmError::ProtectiveStop { observed }) => observed,
        other => anyhow::bail!("expected a protective stop, got {other:?}"),
    };
    let ws = WorkspaceBox {
        min: [-0.8, -0.5, -0.2],
        max: [-0.2, 0.5, 0.3],
    };
    let rc = RecoveryConfig {
        unlock_wait: Duration::from_millis(300),
        unlock_retry: Duration::from_millis(100),
        ..RecoveryConfig::default()
    };
    let t = Instant::now();
    let r = Recovery::new(rc).recover(&mut arm, &mut dash, observed, &ws)?;
    let recovery_ms = t.elapsed().as_secs_f64() * 1e3;

    println!("| measurement (fake UR5, loopback) | median | p95 | max |");
    println!("|---|---|---|---|");
    for (name, v) in [
        ("RTDE handshake + first package, ms (20)", handshakes),
        ("output package interval, ms (250; 8 ms nominal)", intervals),
        ("acknowledged 1 mm move, ms (50)", moves),
    ] {
        let (m, p95, max) = stats(v);
        println!("| {name} | {m:.2} | {p95:.2} | {max:.2} |");
    }
    println!(
        "| protective-stop recovery (0.3 s wait, {} unlocks, re-upload, 1 cm lift), ms | {recovery_ms:.0} | | |",
        r.unlocks
    );
    Ok(())
}
