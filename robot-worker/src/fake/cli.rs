//! The command line of the fake, shared by `fake-ur5` and `robot-worker fake-ur5`.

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
