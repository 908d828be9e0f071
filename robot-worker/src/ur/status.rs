//! The controller's modes and safety states, as RTDE numbers and as dashboard words
//! (docs/ROBOT.md §2.6, §4.2, §5.2), and the one place that decides which stops may be recovered
//! automatically: only a protective stop.

/// `robot_mode` (RTDE INT32) / dashboard `robotmode`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RobotMode {
    NoController,
    Disconnected,
    ConfirmSafety,
    Booting,
    PowerOff,
    PowerOn,
    Idle,
    Backdrive,
    Running,
    UpdatingFirmware,
}

impl RobotMode {
    const TABLE: [(i32, &'static str, RobotMode); 10] = [
        (-1, "NO_CONTROLLER", RobotMode::NoController),
        (0, "DISCONNECTED", RobotMode::Disconnected),
        (1, "CONFIRM_SAFETY", RobotMode::ConfirmSafety),
        (2, "BOOTING", RobotMode::Booting),
        (3, "POWER_OFF", RobotMode::PowerOff),
        (4, "POWER_ON", RobotMode::PowerOn),
        (5, "IDLE", RobotMode::Idle),
        (6, "BACKDRIVE", RobotMode::Backdrive),
        (7, "RUNNING", RobotMode::Running),
        (8, "UPDATING_FIRMWARE", RobotMode::UpdatingFirmware),
    ];

    /// The mode for an RTDE number, `None` outside −1..=8.
    pub fn from_code(code: i32) -> Option<Self> {
        Self::TABLE.iter().find(|r| r.0 == code).map(|r| r.2)
    }
    /// The RTDE number.
    pub fn code(self) -> i32 {
        Self::TABLE.iter().find(|r| r.2 == self).map_or(-1, |r| r.0)
    }
    /// The mode for a dashboard word.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::TABLE.iter().find(|r| r.1 == name).map(|r| r.2)
    }
    /// The dashboard word.
    pub fn name(self) -> &'static str {
        Self::TABLE
            .iter()
            .find(|r| r.2 == self)
            .map_or("NO_CONTROLLER", |r| r.1)
    }
}

/// `safety_status` / dashboard `safetystatus`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SafetyStatus {
    Normal,
    Reduced,
    ProtectiveStop,
    Recovery,
    SafeguardStop,
    SystemEmergencyStop,
    RobotEmergencyStop,
    Violation,
    Fault,
    ValidateJointId,
    Undefined,
    AutomaticModeSafeguardStop,
    SystemThreePositionEnablingStop,
}

impl SafetyStatus {
    const TABLE: [(i32, &'static str, SafetyStatus); 13] = [
        (1, "NORMAL", SafetyStatus::Normal),
        (2, "REDUCED", SafetyStatus::Reduced),
        (3, "PROTECTIVE_STOP", SafetyStatus::ProtectiveStop),
        (4, "RECOVERY", SafetyStatus::Recovery),
        (5, "SAFEGUARD_STOP", SafetyStatus::SafeguardStop),
        (
            6,
            "SYSTEM_EMERGENCY_STOP",
            SafetyStatus::SystemEmergencyStop,
        ),
        (7, "ROBOT_EMERGENCY_STOP", SafetyStatus::RobotEmergencyStop),
        (8, "VIOLATION", SafetyStatus::Violation),
        (9, "FAULT", SafetyStatus::Fault),
        (10, "VALIDATE_JOINT_ID", SafetyStatus::ValidateJointId),
        (11, "UNDEFINED_SAFETY_MODE", SafetyStatus::Undefined),
        (
            12,
            "AUTOMATIC_MODE_SAFEGUARD_STOP",
            SafetyStatus::AutomaticModeSafeguardStop,
        ),
        (
            13,
            "SYSTEM_THREE_POSITION_ENABLING_STOP",
            SafetyStatus::SystemThreePositionEnablingStop,
        ),
    ];

    /// The status for a number, `None` outside the table.
    pub fn from_code(code: i32) -> Option<Self> {
        Self::TABLE.iter().find(|r| r.0 == code).map(|r| r.2)
    }
    /// The dashboard word.
    pub fn name(self) -> &'static str {
        Self::TABLE
            .iter()
            .find(|r| r.2 == self)
            .map_or("UNDEFINED_SAFETY_MODE", |r| r.1)
    }
    /// The RTDE number.
    pub fn code(self) -> i32 {
        Self::TABLE.iter().find(|r| r.2 == self).map_or(11, |r| r.0)
    }
    /// The status for a dashboard word.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::TABLE.iter().find(|r| r.1 == name).map(|r| r.2)
    }

    /// What the worker may do about this status.
    pub fn condition(self) -> SafetyCondition {
        match self {
            SafetyStatus::Normal | SafetyStatus::Reduced => SafetyCondition::Normal,
            SafetyStatus::ProtectiveStop => SafetyCondition::ProtectiveStop,
            SafetyStatus::SystemEmergencyStop | SafetyStatus::RobotEmergencyStop => {
                SafetyCondition::EmergencyStop
            }
            SafetyStatus::SafeguardStop
            | SafetyStatus::AutomaticModeSafeguardStop
            | SafetyStatus::SystemThreePositionEnablingStop => SafetyCondition::SafeguardStop,
            SafetyStatus::Recovery
            | SafetyStatus::Violation
            | SafetyStatus::Fault
            | SafetyStatus::ValidateJointId
            | SafetyStatus::Undefined => SafetyCondition::Fault,
        }
    }
}

/// `safety_status_bits` (RTDE UINT32), bit numbers as in ur_rtde.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SafetyBits(pub u32);

impl SafetyBits {
    pub const NORMAL: u32 = 1 << 0;
    pub const REDUCED: u32 = 1 << 1;
    pub const PROTECTIVE_STOPPED: u32 = 1 << 2;
    pub const RECOVERY: u32 = 1 << 3;
    pub const SAFEGUARD_STOPPED: u32 = 1 << 4;
    pub const SYSTEM_EMERGENCY_STOPPED: u32 = 1 << 5;
    pub const ROBOT_EMERGENCY_STOPPED: u32 = 1 << 6;
    pub const EMERGENCY_STOPPED: u32 = 1 << 7;
    pub const VIOLATION: u32 = 1 << 8;
    pub const FAULT: u32 = 1 << 9;
    pub const STOPPED_DUE_TO_SAFETY: u32 = 1 << 10;
    /// Bits 0..=10 are defined; anything above means a firmware this crate does not know.
    pub const KNOWN: u32 = (1 << 11) - 1;

    /// The most severe condition the bits report; e-stops and faults win over a protective
    /// stop so that they are never "recovered" by an unlock.
    pub fn condition(self) -> SafetyCondition {
        let b = self.0;
        if b & (Self::SYSTEM_EMERGENCY_STOPPED
            | Self::ROBOT_EMERGENCY_STOPPED
            | Self::EMERGENCY_STOPPED)
            != 0
        {
            SafetyCondition::EmergencyStop
        } else if b & (Self::VIOLATION | Self::FAULT | Self::RECOVERY) != 0 {
            SafetyCondition::Fault
        } else if b & Self::SAFEGUARD_STOPPED != 0 {
            SafetyCondition::SafeguardStop
        } else if b & Self::PROTECTIVE_STOPPED != 0 {
            SafetyCondition::ProtectiveStop
        } else if b & (Self::NORMAL | Self::REDUCED) != 0 {
            SafetyCondition::Normal
        } else {
            SafetyCondition::Fault
        }
    }
}

/// The four things the worker does about safety.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SafetyCondition {
    /// Moving is allowed.
    Normal,
    /// Recoverable by the worker after ≥ 5 s: unlock, re-upload, lift.
    ProtectiveStop,
    /// A safeguard input (fence, light curtain) is open: wait for a human, never unlock.
    SafeguardStop,
    /// An emergency stop: only a human may release it.
    EmergencyStop,
    /// Fault, violation or recovery mode: a human must inspect and restart safety.
    Fault,
}

/// `runtime_state` (RTDE UINT32).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RuntimeState {
    Stopping,
    Stopped,
    Playing,
    Pausing,
    Paused,
    Resuming,
}

impl RuntimeState {
    /// The state for an RTDE number, `None` outside 0..=5.
    pub fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            0 => RuntimeState::Stopping,
            1 => RuntimeState::Stopped,
            2 => RuntimeState::Playing,
            3 => RuntimeState::Pausing,
            4 => RuntimeState::Paused,
            5 => RuntimeState::Resuming,
            _ => return None,
        })
    }
    /// The RTDE number.
    pub fn code(self) -> u32 {
        match self {
            RuntimeState::Stopping => 0,
            RuntimeState::Stopped => 1,
            RuntimeState::Playing => 2,
            RuntimeState::Pausing => 3,
            RuntimeState::Paused => 4,
            RuntimeState::Resuming => 5,
        }
    }
}

/// `robot_status_bits`: bit 1 = a program is running.
pub const PROGRAM_RUNNING_BIT: u32 = 1 << 1;
/// `robot_status_bits`: bit 0 = power on.
pub const POWER_ON_BIT: u32 = 1 << 0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_and_names_round_trip() {
        for (code, name, mode) in RobotMode::TABLE {
            assert_eq!(RobotMode::from_code(code), Some(mode));
            assert_eq!(RobotMode::from_name(name), Some(mode));
            assert_eq!((mode.code(), mode.name()), (code, name));
        }
        assert_eq!(RobotMode::from_code(9), None);
        for (code, name, s) in SafetyStatus::TABLE {
            assert_eq!(SafetyStatus::from_code(code), Some(s));
            assert_eq!(SafetyStatus::from_name(name), Some(s));
        }
        for c in 0..6 {
            assert_eq!(RuntimeState::from_code(c).map(RuntimeState::code), Some(c));
        }
    }

    #[test]
    fn an_emergency_stop_is_never_classed_as_a_protective_stop() {
        let both = SafetyBits(SafetyBits::PROTECTIVE_STOPPED | SafetyBits::ROBOT_EMERGENCY_STOPPED);
        assert_eq!(both.condition(), SafetyCondition::EmergencyStop);
        let ps = SafetyBits(SafetyBits::PROTECTIVE_STOPPED | SafetyBits::STOPPED_DUE_TO_SAFETY);
        assert_eq!(ps.condition(), SafetyCondition::ProtectiveStop);
        assert_eq!(
            SafetyBits(SafetyBits::NORMAL).condition(),
            SafetyCondition::Normal
        );
        assert_eq!(
            SafetyBits(SafetyBits::FAULT).condition(),
            SafetyCondition::Fault
        );
        assert_eq!(SafetyBits(0).condition(), SafetyCondition::Fault);
        assert_eq!(
            SafetyStatus::SystemEmergencyStop.condition(),
            SafetyCondition::EmergencyStop
        );
    }
}
