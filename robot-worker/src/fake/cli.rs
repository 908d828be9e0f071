//! The command line of the fake: `robot-worker fake-ur5` (kinematic), and the controller part
//! of the physics-backed `fake-ur5` binary (the `fake-ur5` crate).

use std::io;
use std::time::Duration;

use super::{FakeConfig, FakePorts, FakeUr5};

/// Run a fake UR5 (RTDE, script port, dashboard, Robotiq socket) on 127.0.0.1; it stops by
/// itself after `--seconds`.
#[derive(clap::Args, Debug, Clone)]
pub struct FakeArgs {
    /// Stop after this many seconds.
    #[arg(long, default_value_t = 600)]
    pub seconds: u64,
    /// Bind free ports instead of the robot's (30004, 30002, 29999, 63352).
    #[arg(long)]
    pub ephemeral: bool,
    /// Refuse to unlock a protective stop earlier than this, milliseconds (UR: 5000).
    #[arg(long, default_value_t = 5000)]
    pub unlock_delay_ms: u64,
    /// Answer `is in remote control` with false (the pendant in local control).
    #[arg(long)]
    pub local_control: bool,
    /// Start powered off (before `power on` and `brake release`).
    #[arg(long)]
    pub powered_off: bool,
    /// Place a 4 cm block on the floor at this x,y (metres, base frame).
    #[arg(long, value_parser = parse_xy)]
    pub block: Option<[f64; 2]>,
}

fn parse_xy(s: &str) -> Result<[f64; 2], String> {
    let (x, y) = s
        .split_once(',')
        .ok_or_else(|| format!("'{s}': expected x,y"))?;
    let num = |v: &str| v.trim().parse::<f64>().map_err(|e| format!("'{v}': {e}"));
    Ok([num(x)?, num(y)?])
}

impl FakeArgs {
    /// The fake's configuration for these flags.
    pub fn config(&self) -> FakeConfig {
        FakeConfig {
            ports: if self.ephemeral {
                FakePorts::EPHEMERAL
            } else {
                FakePorts::STANDARD
            },
            lifetime: Duration::from_secs(self.seconds),
            unlock_delay: Duration::from_millis(self.unlock_delay_ms),
            remote_control: !self.local_control,
            powered_off: self.powered_off,
            block: self
                .block
                .map(|center| super::FakeBlock { center, size: 0.04 }),
            ..FakeConfig::default()
        }
    }
}

/// Starts the fake, prints its ports on one stdout line, and waits until its lifetime ends.
pub fn run(args: &FakeArgs) -> io::Result<()> {
    let fake = FakeUr5::start(args.config())?;
    let p = fake.ports();
    println!(
        "fake-ur5 on 127.0.0.1: rtde={} script={} dashboard={} gripper={} (kinematic arm, {} s)",
        p.rtde, p.script, p.dashboard, p.gripper, args.seconds
    );
    fake.wait();
    Ok(())
}
