//! # robot-worker
//!
//! Owns the real robot as an `Env`: RTDE, dashboard and Robotiq clients, the URScript control
//! program, camera fusion, safety limits, automatic resets, the `robot-worker` binary and a
//! fake UR5 for tests.
//!
//! Must not know: the learner's internals.

/// The lab's limit on tool speed for learning moves (spec/ROBOT.md), metres per second.
pub const MAX_TOOL_SPEED_M_S: f64 = 0.25;

/// A configured speed is refused unless it is positive and within the lab's limit.
pub fn check_tool_speed(speed_m_s: f64) -> Result<f64, UnsafeSetting> {
    if speed_m_s.is_finite() && speed_m_s > 0.0 && speed_m_s <= MAX_TOOL_SPEED_M_S {
        Ok(speed_m_s)
    } else {
        Err(UnsafeSetting {
            name: "tool_speed_m_s",
            value: speed_m_s,
            limit: MAX_TOOL_SPEED_M_S,
        })
    }
}

/// A configuration value outside the lab's safe range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{name} = {value} is outside the safe range (0, {limit}]: fix deploy/robot.toml")]
pub struct UnsafeSetting {
    pub name: &'static str,
    pub value: f64,
    pub limit: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unsafe_speeds_are_refused_with_the_setting_named() {
        assert_eq!(check_tool_speed(0.1), Ok(0.1));
        for bad in [0.0, -0.1, 0.3, f64::NAN] {
            let err = check_tool_speed(bad).unwrap_err().to_string();
            assert!(err.contains("tool_speed_m_s"), "{err}");
        }
    }
}
