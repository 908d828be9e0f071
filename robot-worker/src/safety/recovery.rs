//! Protective-stop recovery (docs/ROBOT.md §5.3): wait ≥ 5 s after the stop, close the safety
//! popup, unlock (retrying while the controller says it is too early), wait for NORMAL,
//! re-upload our program, lift 1 cm. After `max_failures` failed attempts in a row a human is
//! asked. An emergency stop, a safeguard stop or a fault is never recovered automatically.

use std::thread;
use std::time::{Duration, Instant};

use crate::safety::limits::WorkspaceBox;
use crate::ur::arm::{Arm, ArmError};
use crate::ur::dashboard::{Dashboard, DashboardError, UnlockReply};
use crate::ur::status::{SafetyCondition, SafetyStatus};

/// Recovery timing and limits.
#[derive(Clone, Debug, PartialEq)]
pub struct RecoveryConfig {
    /// Wait after the stop before the first unlock. The controller refuses earlier than 5 s;
    /// the config refuses less than 5 s for the real robot, tests against the fake use less.
    pub unlock_wait: Duration,
    /// Pause between unlock attempts.
    pub unlock_retry: Duration,
    /// Unlock attempts per recovery attempt.
    pub unlock_attempts: u32,
    /// Longest wait for the safety status to become NORMAL after the unlock.
    pub normal_timeout: Duration,
    /// Failed recovery attempts in a row before [`RecoveryError::NeedsHuman`].
    pub max_failures: u32,
    /// Lift after the recovery, metres.
    pub lift_m: f64,
}

impl Default for RecoveryConfig {
    fn default() -> Self {
        RecoveryConfig {
            unlock_wait: Duration::from_secs(5),
            unlock_retry: Duration::from_secs(1),
            unlock_attempts: 10,
            normal_timeout: Duration::from_secs(5),
            max_failures: 3,
            lift_m: 0.01,
        }
    }
}

/// Why the worker did not recover.
#[derive(Debug, thiserror::Error)]
pub enum RecoveryError {
    /// An emergency stop: never released by software. A human releases it, checks the cell
    /// and restarts the worker.
    #[error("emergency stop: not recovering automatically; a human must release it")]
    EmergencyStop,
    /// A safeguard stop or a fault: a human must inspect the robot (and `restart safety`).
    #[error("safety status {}: not recoverable automatically; a human must inspect the robot", .0.name())]
    NotRecoverable(SafetyStatus),
    /// Repeated failures: stop the episode and ask a human.
    #[error(
        "protective stop not recovered after {failures} attempts (last: {last}); a human must help"
    )]
    NeedsHuman { failures: u32, last: String },
}

/// What a successful recovery did.
#[derive(Clone, Debug, PartialEq)]
pub struct Recovered {
    /// Recovery attempts used (1 = first try).
    pub attempts: u32,
    /// Unlock commands sent in the successful attempt.
    pub unlocks: u32,
    /// The pose after the lift.
    pub pose: [f64; 6],
}

enum AttemptError {
    /// Stop trying: a human is needed at once.
    Refuse(RecoveryError),
    /// This attempt failed; another may work. `restarted` is a new stop's time.
    Failed {
        reason: String,
        restarted: Option<Instant>,
    },
}

impl From<DashboardError> for AttemptError {
    fn from(e: DashboardError) -> Self {
        AttemptError::Failed {
            reason: e.to_string(),
            restarted: None,
        }
    }
}

fn classify(status: SafetyStatus) -> Result<(), AttemptError> {
    match status.condition() {
        SafetyCondition::Normal | SafetyCondition::ProtectiveStop => Ok(()),
        SafetyCondition::EmergencyStop => Err(AttemptError::Refuse(RecoveryError::EmergencyStop)),
        SafetyCondition::SafeguardStop | SafetyCondition::Fault => {
            Err(AttemptError::Refuse(RecoveryError::NotRecoverable(status)))
        }
    }
}

fn arm_failure(e: ArmError) -> AttemptError {
    match e {
        ArmError::EmergencyStop => AttemptError::Refuse(RecoveryError::EmergencyStop),
        ArmError::SafeguardStop => {
            AttemptError::Refuse(RecoveryError::NotRecoverable(SafetyStatus::SafeguardStop))
        }
        ArmError::Fault { .. } => {
            AttemptError::Refuse(RecoveryError::NotRecoverable(SafetyStatus::Fault))
        }
        ArmError::ProtectiveStop { observed } => AttemptError::Failed {
            reason: "protective stop again during the lift".into(),
            restarted: Some(observed),
        },
        other => AttemptError::Failed {
            reason: other.to_string(),
            restarted: None,
        },
    }
}

/// Runs the recovery sequence.
pub struct Recovery {
    cfg: RecoveryConfig,
}

impl Recovery {
    pub fn new(cfg: RecoveryConfig) -> Self {
        Recovery { cfg }
    }

    /// Recovers from a protective stop first seen at `stopped_at`; the lift is clipped to
    /// `ws`. Tries up to `max_failures` times before asking a human.
    pub fn recover(
        &self,
        arm: &mut Arm,
        dashboard: &mut Dashboard,
        stopped_at: Instant,
        ws: &WorkspaceBox,
    ) -> Result<Recovered, RecoveryError> {
        let mut since = stopped_at;
        let mut last = String::from("no attempt made");
        for attempt in 1..=self.cfg.max_failures {
            match self.attempt(arm, dashboard, since, ws) {
                Ok((unlocks, pose)) => {
                    tracing::info!(attempt, unlocks, "protective stop recovered");
                    return Ok(Recovered {
                        attempts: attempt,
                        unlocks,
                        pose,
                    });
                }
                Err(AttemptError::Refuse(e)) => {
                    tracing::error!("{e}");
                    return Err(e);
                }
                Err(AttemptError::Failed { reason, restarted }) => {
                    tracing::warn!(attempt, "protective-stop recovery failed: {reason}");
                    last = reason;
                    if let Some(t) = restarted {
                        since = t;
                    }
                }
            }
        }
        let e = RecoveryError::NeedsHuman {
            failures: self.cfg.max_failures,
            last,
        };
        tracing::error!("{e}");
        Err(e)
    }

    fn attempt(
        &self,
        arm: &mut Arm,
        dashboard: &mut Dashboard,
        since: Instant,
        ws: &WorkspaceBox,
    ) -> Result<(u32, [f64; 6]), AttemptError> {
        let status = dashboard.safety_status()?;
        classify(status)?;
        // RTDE's bits are checked as well: an e-stop must never be unlocked because one
        // channel lagged.
        if let Ok(s) = arm.next_state() {
            match s.safety.condition() {
                SafetyCondition::EmergencyStop => {
                    return Err(AttemptError::Refuse(RecoveryError::EmergencyStop));
                }
                SafetyCondition::SafeguardStop | SafetyCondition::Fault => {
                    return Err(AttemptError::Refuse(RecoveryError::NotRecoverable(status)));
                }
                _ => {}
            }
        }
        let mut unlocks = 0;
        if status == SafetyStatus::ProtectiveStop {
            let ready = since + self.cfg.unlock_wait;
            let now = Instant::now();
            if ready > now {
                thread::sleep(ready - now);
            }
            dashboard.close_safety_popup()?;
            loop {
                unlocks += 1;
                match dashboard.unlock_protective_stop()? {
                    UnlockReply::Released => break,
                    UnlockReply::TooEarly if unlocks < self.cfg.unlock_attempts => {
                        thread::sleep(self.cfg.unlock_retry);
                    }
                    UnlockReply::TooEarly => {
                        return Err(AttemptError::Failed {
                            reason: format!("unlock refused as too early {unlocks} times"),
                            restarted: None,
                        });
                    }
                    UnlockReply::Refused(reply) => {
                        return Err(AttemptError::Failed {
                            reason: format!("unlock refused: {reply}"),
                            restarted: None,
                        });
                    }
                }
            }
            let deadline = Instant::now() + self.cfg.normal_timeout;
            loop {
                let s = dashboard.safety_status()?;
                classify(s)?;
                if s.condition() == SafetyCondition::Normal {
                    break;
                }
                if Instant::now() > deadline {
                    return Err(AttemptError::Failed {
                        reason: format!("safety status still {} after the unlock", s.name()),
                        restarted: None,
                    });
                }
                thread::sleep(Duration::from_millis(50));
            }
        }
        arm.upload_program().map_err(arm_failure)?;
        let here = arm.next_state().map_err(arm_failure)?.tcp_pose;
        let up = ws.clip([here[0], here[1], here[2] + self.cfg.lift_m]);
        let s = arm
            .move_to([up[0], up[1], up[2], here[3], here[4], here[5]])
            .map_err(arm_failure)?;
        Ok((unlocks, s.tcp_pose))
    }
}
