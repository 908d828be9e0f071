//! The controller's RTDE field table (docs/ROBOT.md §2.6): every output and input name a UR
//! controller knows, its type, and which controllers have it. The client checks the types a
//! controller answers against it; the fake answers from it, so `NOT_FOUND` there means what
//! it means on a real controller.

use super::ControllerVersion;
use super::wire::FieldType;

/// Register numbers RTDE knows: 0..=47 (0..=23 are the fieldbus's by convention, 24..=47 an
/// external client's).
pub const REGISTER_COUNT: u8 = 48;

/// Bit registers addressable one by one: 64..=127 (0..=63 only as the two 32-bit words).
pub const BIT_REGISTERS: std::ops::RangeInclusive<u8> = 64..=127;

/// The controller generations whose field sets differ.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Series {
    /// CB3, software 3.x: 125 Hz.
    Cb3,
    /// e-Series, PolyScope 5.x: 500 Hz.
    ESeries,
}

impl Series {
    /// The series a version belongs to.
    pub fn of(v: &ControllerVersion) -> Series {
        if v.is_e_series() {
            Series::ESeries
        } else {
            Series::Cb3
        }
    }

    /// The controller's clock: the highest output frequency it accepts, Hz.
    pub fn max_frequency_hz(self) -> f64 {
        match self {
            Series::Cb3 => 125.0,
            Series::ESeries => 500.0,
        }
    }
}

/// Which controllers have a field.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum On {
    Both,
    ESeriesOnly,
}

impl On {
    fn has(self, s: Series) -> bool {
        self == On::Both || s == Series::ESeries
    }
}

use FieldType::*;

/// Outputs (robot → client) that are not registers, in the order of UR's RTDE guide.
const OUTPUTS: &[(&str, FieldType, On)] = &[
    ("timestamp", Double, On::Both),
    ("target_q", Vector6d, On::Both),
    ("target_qd", Vector6d, On::Both),
    ("target_qdd", Vector6d, On::Both),
    ("target_current", Vector6d, On::Both),
    ("target_moment", Vector6d, On::Both),
    ("actual_q", Vector6d, On::Both),
    ("actual_qd", Vector6d, On::Both),
    ("actual_current", Vector6d, On::Both),
    ("joint_control_output", Vector6d, On::Both),
    ("actual_TCP_pose", Vector6d, On::Both),
    ("actual_TCP_speed", Vector6d, On::Both),
    ("actual_TCP_force", Vector6d, On::Both),
    ("target_TCP_pose", Vector6d, On::Both),
    ("target_TCP_speed", Vector6d, On::Both),
    ("actual_digital_input_bits", Uint64, On::Both),
    ("joint_temperatures", Vector6d, On::Both),
    ("actual_execution_time", Double, On::Both),
    ("robot_mode", Int32, On::Both),
    ("joint_mode", Vector6Int32, On::Both),
    ("safety_mode", Int32, On::Both),
    ("safety_status", Int32, On::Both),
    ("actual_tool_accelerometer", Vector3d, On::Both),
    ("speed_scaling", Double, On::Both),
    ("target_speed_fraction", Double, On::Both),
    ("actual_momentum", Double, On::Both),
    ("actual_main_voltage", Double, On::Both),
    ("actual_robot_voltage", Double, On::Both),
    ("actual_robot_current", Double, On::Both),
    ("actual_joint_voltage", Vector6d, On::Both),
    ("actual_digital_output_bits", Uint64, On::Both),
    ("runtime_state", Uint32, On::Both),
    ("elbow_position", Vector3d, On::Both),
    ("elbow_velocity", Vector3d, On::Both),
    ("robot_status_bits", Uint32, On::Both),
    ("safety_status_bits", Uint32, On::Both),
    ("analog_io_types", Uint32, On::Both),
    ("standard_analog_input0", Double, On::Both),
    ("standard_analog_input1", Double, On::Both),
    ("standard_analog_output0", Double, On::Both),
    ("standard_analog_output1", Double, On::Both),
    ("io_current", Double, On::Both),
    ("euromap67_input_bits", Uint32, On::Both),
    ("euromap67_output_bits", Uint32, On::Both),
    ("euromap67_24V_voltage", Double, On::Both),
    ("euromap67_24V_current", Double, On::Both),
    ("tool_mode", Uint32, On::Both),
    ("tool_analog_input_types", Uint32, On::Both),
    ("tool_analog_input0", Double, On::Both),
    ("tool_analog_input1", Double, On::Both),
    ("tool_output_voltage", Int32, On::Both),
    ("tool_output_current", Double, On::Both),
    ("tool_temperature", Double, On::Both),
    ("tool_force_scalar", Double, On::Both),
    ("output_bit_registers0_to_31", Uint32, On::Both),
    ("output_bit_registers32_to_63", Uint32, On::Both),
    ("input_bit_registers0_to_31", Uint32, On::Both),
    ("input_bit_registers32_to_63", Uint32, On::Both),
    ("tcp_offset", Vector6d, On::Both),
    ("script_control_line", Uint32, On::Both),
    ("payload", Double, On::Both),
    ("payload_cog", Vector3d, On::Both),
    ("payload_inertia", Vector6d, On::Both),
    ("ft_raw_wrench", Vector6d, On::ESeriesOnly),
    ("tool_output_mode", Uint8, On::ESeriesOnly),
    ("tool_digital_output0_mode", Uint8, On::ESeriesOnly),
    ("tool_digital_output1_mode", Uint8, On::ESeriesOnly),
];

/// Inputs (client → robot) that are not registers.
const INPUTS: &[(&str, FieldType, On)] = &[
    ("speed_slider_mask", Uint32, On::Both),
    ("speed_slider_fraction", Double, On::Both),
    ("standard_digital_output_mask", Uint8, On::Both),
    ("standard_digital_output", Uint8, On::Both),
    ("configurable_digital_output_mask", Uint8, On::Both),
    ("configurable_digital_output", Uint8, On::Both),
    ("tool_digital_output_mask", Uint8, On::Both),
    ("tool_digital_output", Uint8, On::Both),
    ("standard_analog_output_mask", Uint8, On::Both),
    ("standard_analog_output_type", Uint8, On::Both),
    ("standard_analog_output_0", Double, On::Both),
    ("standard_analog_output_1", Double, On::Both),
    ("input_bit_registers0_to_31", Uint32, On::Both),
    ("input_bit_registers32_to_63", Uint32, On::Both),
    ("external_force_torque", Vector6d, On::Both),
];

/// A numbered register field.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Register {
    /// `…_int_register_N`, 0..=47.
    Int(u8),
    /// `…_double_register_N`, 0..=47.
    Double(u8),
    /// `…_bit_register_N`, 64..=127.
    Bit(u8),
}

impl Register {
    /// Its type on the wire.
    pub fn field_type(self) -> FieldType {
        match self {
            Register::Int(_) => Int32,
            Register::Double(_) => Double,
            Register::Bit(_) => Bool,
        }
    }

    /// The register `name` (with `prefix`, `input` or `output`) addresses.
    pub fn parse(name: &str, prefix: &str) -> Option<Register> {
        let rest = name.strip_prefix(prefix)?.strip_prefix('_')?;
        let number = |kind: &str| -> Option<u8> { rest.strip_prefix(kind)?.parse().ok() };
        if let Some(n) = number("int_register_") {
            return (n < REGISTER_COUNT).then_some(Register::Int(n));
        }
        if let Some(n) = number("double_register_") {
            return (n < REGISTER_COUNT).then_some(Register::Double(n));
        }
        let n = number("bit_register_")?;
        BIT_REGISTERS.contains(&n).then_some(Register::Bit(n))
    }
}

fn lookup(table: &[(&str, FieldType, On)], name: &str, series: Series) -> Option<FieldType> {
    table
        .iter()
        .find(|(n, _, _)| *n == name)
        .filter(|(_, _, on)| on.has(series))
        .map(|(_, t, _)| *t)
}

/// The type of an output field on `series`, `None` where the controller answers `NOT_FOUND`.
/// Input registers can be read back as outputs, as on a real controller.
pub fn output_field_type(name: &str, series: Series) -> Option<FieldType> {
    lookup(OUTPUTS, name, series).or_else(|| {
        Register::parse(name, "output")
            .or_else(|| Register::parse(name, "input"))
            .map(Register::field_type)
    })
}

/// The type of an input field on `series`, `None` where the controller answers `NOT_FOUND`.
pub fn input_field_type(name: &str, series: Series) -> Option<FieldType> {
    lookup(INPUTS, name, series)
        .or_else(|| Register::parse(name, "input").map(Register::field_type))
}

/// Every non-register output name `series` has, in the guide's order (what a client asks for
/// when it wants "everything").
pub fn output_names(series: Series) -> impl Iterator<Item = &'static str> {
    OUTPUTS
        .iter()
        .filter(move |(_, _, on)| on.has(series))
        .map(|(n, _, _)| *n)
}

/// Splits a recipe's comma-separated names. A trailing comma (as SDU's ur_rtde sends) adds no
/// field: a controller ignores it.
pub fn recipe_names(list: &str) -> Vec<&str> {
    let list = list.strip_suffix(',').unwrap_or(list);
    if list.is_empty() {
        return Vec::new();
    }
    list.split(',').collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_knows_the_guide_fields_and_refuses_misspellings() {
        let e = Series::ESeries;
        assert_eq!(output_field_type("actual_TCP_pose", e), Some(Vector6d));
        assert_eq!(output_field_type("output_int_register_47", e), Some(Int32));
        assert_eq!(
            output_field_type("input_double_register_30", e),
            Some(Double)
        );
        assert_eq!(output_field_type("output_int_register_48", e), None);
        assert_eq!(output_field_type("actual_tcp_pose", e), None);
        assert_eq!(
            input_field_type("input_double_register_24", e),
            Some(Double)
        );
        assert_eq!(input_field_type("input_bit_register_64", e), Some(Bool));
        assert_eq!(input_field_type("input_bit_register_63", e), None);
        assert_eq!(
            input_field_type("standard_digital_output_mask", e),
            Some(Uint8)
        );
        assert_eq!(
            Register::parse("input_int_register_30", "input"),
            Some(Register::Int(30))
        );
        assert_eq!(Register::parse("input_int_register_30", "output"), None);
    }

    #[test]
    fn e_series_fields_are_not_found_on_a_cb3() {
        for name in ["ft_raw_wrench", "tool_output_mode"] {
            assert!(output_field_type(name, Series::ESeries).is_some(), "{name}");
            assert_eq!(output_field_type(name, Series::Cb3), None, "{name}");
        }
        assert!(output_names(Series::Cb3).count() < output_names(Series::ESeries).count());
    }

    #[test]
    fn a_trailing_comma_adds_no_field() {
        assert_eq!(
            recipe_names("timestamp,actual_q,"),
            ["timestamp", "actual_q"]
        );
        assert_eq!(
            recipe_names("timestamp,actual_q"),
            ["timestamp", "actual_q"]
        );
        assert!(recipe_names("").is_empty());
        // An empty name inside the list is still a name the controller does not know.
        assert_eq!(recipe_names("a,,b"), ["a", "", "b"]);
    }
}
