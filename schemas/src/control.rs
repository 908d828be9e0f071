//! Commands to the learner and the workers (from the monitor, a deploy script or a person).

use crate::stamp::{RunId, Stamp};

/// What a [`Control`] message asks for, as a `u32` code on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Command {
    /// Stop acting / stop SGD until `Resume`; keep every state.
    Pause = 0,
    /// Continue after `Pause`.
    Resume = 1,
    /// The learner writes a checkpoint now.
    Checkpoint = 2,
    /// Checkpoint, then exit cleanly.
    Stop = 3,
}

impl Command {
    pub const ALL: [Command; 4] = [
        Command::Pause,
        Command::Resume,
        Command::Checkpoint,
        Command::Stop,
    ];

    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|c| *c as u32 == code)
    }
}

/// Every process of the run (in [`Control::target`]).
pub const TARGET_ALL: u32 = u32::MAX;
/// The learner only (in [`Control::target`]).
pub const TARGET_LEARNER: u32 = u32::MAX - 1;

/// One command. Receivers ignore codes they do not know.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[repr(C)]
pub struct Control {
    pub stamp: Stamp,
    /// [`Command`] code.
    pub command: u32,
    /// Who must obey: [`TARGET_ALL`], [`TARGET_LEARNER`], or a worker id.
    pub target: u32,
    /// Increases with each command a sender issues, so that receivers can drop repeats.
    pub nonce: u64,
}

impl Control {
    pub fn new(run_id: RunId, command: Command, target: u32, nonce: u64) -> Self {
        Control {
            stamp: Stamp::now(run_id),
            command: command as u32,
            target,
            nonce,
        }
    }

    pub fn command(&self) -> Option<Command> {
        Command::from_code(self.command)
    }

    /// True when the process with this target id (a worker id or [`TARGET_LEARNER`]) must obey.
    pub fn applies_to(&self, me: u32) -> bool {
        self.target == TARGET_ALL || self.target == me
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_round_trip_and_targets_select() {
        for c in Command::ALL {
            assert_eq!(Command::from_code(c as u32), Some(c));
        }
        let c = Control::new(RunId(1), Command::Stop, 3, 0);
        assert!(c.applies_to(3) && !c.applies_to(4) && !c.applies_to(TARGET_LEARNER));
        assert!(Control::new(RunId(1), Command::Pause, TARGET_ALL, 1).applies_to(TARGET_LEARNER));
        assert_eq!(Control { command: 77, ..c }.command(), None);
    }
}
