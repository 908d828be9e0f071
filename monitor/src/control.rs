//! `monitor --run R control <command>`: one [`schemas::Control`] command to a live run (the
//! learner obeys `pause`, `resume`, `checkpoint` and `stop`).

use std::time::{Duration, Instant};

use bus::{Bus, Role};
use schemas::{Command, Control};

use crate::live::MonitorError;

/// How long the command waits for a receiver before it says none listens.
const REACH: Duration = Duration::from_secs(3);
/// How long the publisher stays after a delivery.
const LINGER: Duration = Duration::from_millis(500);

/// Sends `command` to `target` (a worker id, [`schemas::TARGET_LEARNER`] or
/// [`schemas::TARGET_ALL`]) on run `run`; returns how many processes it reached.
pub fn send(run: &str, command: Command, target: u32) -> Result<usize, MonitorError> {
    let bus = Bus::open(run, Role::Tool("control"))?;
    let mut publisher = bus.publisher::<Control>()?;
    let nonce = schemas::unix_ns_now();
    let started = Instant::now();
    loop {
        // A subscriber that joined is connected only after an update; a send that reached
        // nobody delivered nothing, so sending again cannot repeat the command.
        publisher.update_connections()?;
        let reached = publisher.send(Control::new(bus.run_id(), command, target, nonce))?;
        if reached > 0 {
            // The sample lives in this publisher's memory: stay until the receivers, which
            // poll every few milliseconds, have taken it.
            std::thread::sleep(LINGER);
            return Ok(reached);
        }
        if started.elapsed() > REACH {
            return Err(MonitorError::NoReceiver {
                run: run.to_owned(),
                secs: REACH.as_secs(),
            });
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
