//! The fake's RTDE server: protocols 1 and 2, V/v/O/I/S/P and input packages, output packages
//! streamed at the asked frequency from the controller clock, every field of the controller's
//! table ([`crate::ur::rtde::fields`]), `NOT_FOUND` for the rest and `IN_USE` for inputs another
//! connection (or, when configured, a fieldbus on registers 0..=23) owns.

use std::io::{Read, Write};
use std::net::{Shutdown, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::Duration;

use super::{Conn, Gate, Shared, World, gate};
use crate::ur::rtde::fields::{self, Register};
use crate::ur::rtde::wire::{
    self, FieldType, FrameBuffer, Packet, PacketType, PayloadReader, Value,
};
use crate::ur::status::{POWER_ON_BIT, PROGRAM_RUNNING_BIT, RobotMode};

type Writer = Arc<Mutex<TcpStream>>;

fn send(writer: &Writer, kind: PacketType, payload: Vec<u8>) -> bool {
    let Ok(bytes) = Packet::new(kind, payload).encode() else {
        return false;
    };
    let mut w = writer.lock().unwrap_or_else(|e| e.into_inner());
    w.write_all(&bytes).is_ok()
}

struct Streamer {
    on: Arc<AtomicBool>,
    handle: JoinHandle<()>,
}

/// Protocol 1's fixed output rate, Hz.
const V1_FREQUENCY_HZ: f64 = 125.0;

struct Session {
    /// The protocol version agreed (1 until a client asks for 2).
    protocol: u16,
    output: Option<(f64, Vec<(String, FieldType)>)>,
    inputs: Vec<(u8, Vec<(String, FieldType)>)>,
    streamer: Option<Streamer>,
}

impl Default for Session {
    fn default() -> Self {
        Session {
            protocol: 1,
            output: None,
            inputs: Vec::new(),
            streamer: None,
        }
    }
}

impl Session {
    fn stop_streaming(&mut self) {
        if let Some(s) = self.streamer.take() {
            s.on.store(false, Ordering::SeqCst);
            if s.handle.join().is_err() {
                tracing::error!("fake-ur5: rtde streamer panicked");
            }
        }
    }
}

pub(super) fn serve(mut stream: TcpStream, shared: Arc<Shared>, conn: Conn) {
    let _ = stream.set_nodelay(true);
    if stream
        .set_read_timeout(Some(Duration::from_millis(20)))
        .is_err()
    {
        return;
    }
    let Ok(w) = stream.try_clone() else {
        return;
    };
    let writer: Writer = Arc::new(Mutex::new(w));
    let mut session = Session::default();
    let mut frames = FrameBuffer::default();
    let mut buf = [0u8; 4096];
    'conn: loop {
        match gate(&shared, conn.generation) {
            Gate::Close => break,
            Gate::Hang => {
                thread::sleep(Duration::from_millis(20));
                continue;
            }
            Gate::Open => {}
        }
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => frames.push(&buf[..n]),
            Err(e) if crate::ur::reply::is_timeout(&e) => {
                continue;
            }
            Err(_) => break,
        }
        loop {
            match frames.pop() {
                Ok(Some(p)) => {
                    // A hang that began while this package was in flight swallows it.
                    if !matches!(gate(&shared, conn.generation), Gate::Open) {
                        continue;
                    }
                    if !handle(&p, &shared, conn, &writer, &mut session) {
                        break 'conn;
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!("fake-ur5 rtde: {e}");
                    break 'conn;
                }
            }
        }
    }
    session.stop_streaming();
    shared
        .world()
        .input_owners
        .retain(|(_, owner)| *owner != conn.id);
    let _ = stream.shutdown(Shutdown::Both);
}

/// Answers one package; `false` closes the connection.
fn handle(p: &Packet, shared: &Arc<Shared>, conn: Conn, writer: &Writer, s: &mut Session) -> bool {
    let mut r = PayloadReader::new(p);
    match PacketType::from_byte(p.kind) {
        Some(PacketType::RequestProtocolVersion) => {
            let asked = r.u16("protocol version").ok();
            let ok = match asked {
                Some(1) => true,
                Some(2) => shared.cfg.protocol_v2,
                _ => false,
            };
            if ok && let Some(v) = asked {
                s.protocol = v;
            }
            send(
                writer,
                PacketType::RequestProtocolVersion,
                vec![u8::from(ok)],
            )
        }
        Some(PacketType::GetUrcontrolVersion) => {
            let v = shared.cfg.controller.version();
            let mut out = Vec::new();
            for n in [v.major, v.minor, v.bugfix, v.build] {
                out.extend_from_slice(&n.to_be_bytes());
            }
            send(writer, PacketType::GetUrcontrolVersion, out)
        }
        Some(PacketType::SetupOutputs) => setup_outputs(&mut r, shared, writer, s),
        Some(PacketType::SetupInputs) => setup_inputs(&mut r, shared, conn, writer, s),
        Some(PacketType::Start) => start(shared, conn, writer, s),
        Some(PacketType::Pause) => {
            s.stop_streaming();
            send(writer, PacketType::Pause, vec![1])
        }
        Some(PacketType::DataPackage) => take_inputs(&mut r, shared, s),
        _ => {
            let msg = wire::encode_text_message(
                &format!("unknown package type '{}'", p.kind_char()),
                "fake-ur5",
                1,
            );
            send(writer, PacketType::TextMessage, msg)
        }
    }
}

/// `O`: the output recipe. Protocol 1 has no frequency (125 Hz) and no recipe id in the reply.
fn setup_outputs(r: &mut PayloadReader, shared: &Shared, writer: &Writer, s: &mut Session) -> bool {
    let series = shared.cfg.controller.series();
    let freq = if s.protocol >= 2 {
        let Ok(f) = r.f64("frequency") else {
            return false;
        };
        f
    } else {
        V1_FREQUENCY_HZ
    };
    let names = r.rest_string();
    let mut types = Vec::new();
    let mut fields = Vec::new();
    for name in fields::recipe_names(&names) {
        match fields::output_field_type(name, series) {
            Some(t) => {
                types.push(t.name());
                fields.push((name.to_owned(), t));
            }
            None => types.push("NOT_FOUND"),
        }
    }
    let ok = !fields.is_empty()
        && fields.len() == types.len()
        && freq > 0.0
        && freq <= series.max_frequency_hz();
    if ok {
        s.output = Some((freq, fields));
    }
    let mut out = if s.protocol >= 2 {
        vec![u8::from(ok)]
    } else {
        Vec::new()
    };
    out.extend_from_slice(types.join(",").as_bytes());
    send(writer, PacketType::SetupOutputs, out)
}

/// `I`: an input recipe; its fields are this connection's until it closes.
fn setup_inputs(
    r: &mut PayloadReader,
    shared: &Shared,
    conn: Conn,
    writer: &Writer,
    s: &mut Session,
) -> bool {
    let series = shared.cfg.controller.series();
    let names = r.rest_string();
    let mut w = shared.world();
    let mut types = Vec::new();
    let mut fields = Vec::new();
    for name in fields::recipe_names(&names) {
        let owned = w
            .input_owners
            .iter()
            .any(|(n, owner)| n == name && *owner != conn.id);
        let fieldbus = shared.cfg.fieldbus_registers
            && matches!(
                Register::parse(name, "input"),
                Some(Register::Int(i) | Register::Double(i)) if i < 24
            );
        match fields::input_field_type(name, series) {
            None => types.push("NOT_FOUND"),
            Some(_) if owned || fieldbus => types.push("IN_USE"),
            Some(t) => {
                types.push(t.name());
                fields.push((name.to_owned(), t));
            }
        }
    }
    let id = if !fields.is_empty() && fields.len() == types.len() {
        for (n, _) in &fields {
            w.input_owners.push((n.clone(), conn.id));
        }
        let id = u8::try_from(s.inputs.len() + 1).unwrap_or(0);
        s.inputs.push((id, fields));
        id
    } else {
        0
    };
    drop(w);
    let mut out = vec![id];
    out.extend_from_slice(types.join(",").as_bytes());
    send(writer, PacketType::SetupInputs, out)
}

/// `S`: starts streaming the output recipe from the controller clock.
fn start(shared: &Arc<Shared>, conn: Conn, writer: &Writer, s: &mut Session) -> bool {
    s.stop_streaming();
    let Some((freq, fields)) = s.output.clone() else {
        return send(writer, PacketType::Start, vec![0]);
    };
    if !send(writer, PacketType::Start, vec![1]) {
        return false;
    }
    let on = Arc::new(AtomicBool::new(true));
    let (sh, w, flag) = (Arc::clone(shared), Arc::clone(writer), Arc::clone(&on));
    let tick_s = shared.cfg.controller.tick_s();
    let every = ((1.0 / (freq * tick_s)).round() as u64).max(1);
    let with_id = s.protocol >= 2;
    match thread::Builder::new()
        .name("fake-ur5-rtde-stream".into())
        .spawn(move || stream_outputs(&sh, conn, &w, &fields, every, with_id, &flag))
    {
        Ok(handle) => {
            s.streamer = Some(Streamer { on, handle });
            true
        }
        Err(_) => false,
    }
}

/// `U` from the client: an input package, applied at once.
fn take_inputs(r: &mut PayloadReader, shared: &Shared, s: &Session) -> bool {
    let Ok(id) = r.u8("recipe id") else {
        return false;
    };
    let Some((_, fields)) = s.inputs.iter().find(|(i, _)| *i == id) else {
        tracing::warn!("fake-ur5 rtde: input package for unknown recipe {id}");
        return true;
    };
    let mut values = Vec::with_capacity(fields.len());
    for (name, ty) in fields {
        match Value::decode(*ty, r, name) {
            Ok(v) => values.push((name.as_str(), v)),
            Err(e) => {
                tracing::warn!("fake-ur5 rtde: {e}");
                return false;
            }
        }
    }
    shared.world().apply_inputs(&values);
    true
}

/// What the RTDE inputs set on the controller beside the int and double registers.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Io {
    /// Digital outputs: standard 0–7, configurable 8–15, tool 16–17.
    digital_out: u64,
    /// Standard analog outputs 0 and 1.
    analog_out: [f64; 2],
    /// The speed slider, 0–1.
    speed_fraction: f64,
    /// Input bit registers 0–127.
    input_bits: u128,
    /// The last `external_force_torque` written (e-Series).
    external_wrench: [f64; 6],
}

impl Default for Io {
    fn default() -> Self {
        Io {
            digital_out: 0,
            analog_out: [0.0; 2],
            speed_fraction: 1.0,
            input_bits: 0,
            external_wrench: [0.0; 6],
        }
    }
}

impl Io {
    fn set_bits(&mut self, values: &[(&str, Value)], mask: &str, bits: &str, shift: u32) {
        let get = |n: &str| {
            values.iter().find_map(|(name, v)| match v {
                Value::Uint8(x) if *name == n => Some(u64::from(*x)),
                _ => None,
            })
        };
        if let (Some(m), Some(b)) = (get(mask), get(bits)) {
            self.digital_out = (self.digital_out & !(m << shift)) | ((b & m) << shift);
        }
    }
}

impl World {
    /// One input package's values take effect.
    fn apply_inputs(&mut self, values: &[(&str, Value)]) {
        for (name, v) in values {
            match (Register::parse(name, "input"), v) {
                (Some(Register::Int(i)), Value::Int32(x)) => self.in_int[usize::from(i)] = *x,
                (Some(Register::Double(i)), Value::Double(x)) => {
                    self.in_double[usize::from(i)] = *x;
                }
                (Some(Register::Bit(i)), Value::Bool(b)) => {
                    self.io.input_bits = (self.io.input_bits & !(1 << i)) | (u128::from(*b) << i);
                }
                _ => self.apply_io_input(name, v, values),
            }
        }
        self.io.set_bits(
            values,
            "standard_digital_output_mask",
            "standard_digital_output",
            0,
        );
        self.io.set_bits(
            values,
            "configurable_digital_output_mask",
            "configurable_digital_output",
            8,
        );
        self.io.set_bits(
            values,
            "tool_digital_output_mask",
            "tool_digital_output",
            16,
        );
    }

    fn apply_io_input(&mut self, name: &str, v: &Value, values: &[(&str, Value)]) {
        let mask = |n: &str| {
            values.iter().find_map(|(name, v)| match v {
                Value::Uint8(x) if *name == n => Some(u32::from(*x)),
                Value::Uint32(x) if *name == n => Some(*x),
                _ => None,
            })
        };
        match (name, v) {
            ("input_bit_registers0_to_31", Value::Uint32(x)) => {
                self.io.input_bits = (self.io.input_bits & !0xffff_ffff) | u128::from(*x);
            }
            ("input_bit_registers32_to_63", Value::Uint32(x)) => {
                self.io.input_bits =
                    (self.io.input_bits & !(0xffff_ffff << 32)) | (u128::from(*x) << 32);
            }
            ("speed_slider_fraction", Value::Double(x)) if mask("speed_slider_mask") == Some(1) => {
                self.io.speed_fraction = x.clamp(0.0, 1.0);
            }
            ("standard_analog_output_0" | "standard_analog_output_1", Value::Double(x)) => {
                let i = usize::from(name.ends_with('1'));
                if mask("standard_analog_output_mask").is_some_and(|m| m & (1 << i) != 0) {
                    self.io.analog_out[i] = x.clamp(0.0, 1.0);
                }
            }
            ("external_force_torque", Value::Vector6d(x)) => self.io.external_wrench = *x,
            _ => {}
        }
    }
}

/// The 2F-85's mass (kg) and centre of gravity (m, flange frame), set as the payload.
const PAYLOAD_KG: f64 = 0.925;
const PAYLOAD_COG_M: [f64; 3] = [0.0, 0.0, 0.058];
/// Joint mode `JOINT_RUNNING_MODE` and `JOINT_POWER_OFF_MODE`.
const JOINT_RUNNING: i32 = 253;
const JOINT_POWER_OFF: i32 = 239;

fn output_value(w: &World, cfg: &super::FakeConfig, name: &str, ty: FieldType) -> Value {
    let powered = matches!(w.robot_mode, RobotMode::Running | RobotMode::Idle);
    let bits = |from: u32| Value::Uint32((w.io.input_bits >> from) as u32);
    match name {
        "timestamp" => Value::Double(w.time),
        "actual_q" | "target_q" => Value::Vector6d(w.q),
        "actual_TCP_pose" => Value::Vector6d(w.pose),
        "target_TCP_pose" => Value::Vector6d(w.motion.as_ref().map_or(w.pose, |m| m.to)),
        "actual_TCP_force" => Value::Vector6d(w.force),
        "tcp_offset" => Value::Vector6d(cfg.tcp_offset),
        "robot_mode" => Value::Int32(if w.out_of_range {
            42
        } else {
            w.robot_mode.code()
        }),
        "joint_mode" => Value::Vector6Int32(
            [if powered {
                JOINT_RUNNING
            } else {
                JOINT_POWER_OFF
            }; 6],
        ),
        "safety_mode" | "safety_status" => Value::Int32(w.safety.code()),
        "safety_status_bits" => Value::Uint32(w.safety_bits()),
        "robot_status_bits" => {
            let mut bits = if powered { POWER_ON_BIT } else { 0 };
            if w.program_running() {
                bits |= PROGRAM_RUNNING_BIT;
            }
            Value::Uint32(bits)
        }
        "runtime_state" => Value::Uint32(w.runtime.code()),
        "speed_scaling" | "target_speed_fraction" => Value::Double(w.io.speed_fraction),
        "actual_digital_output_bits" => Value::Uint64(w.io.digital_out),
        "standard_analog_output0" => Value::Double(w.io.analog_out[0]),
        "standard_analog_output1" => Value::Double(w.io.analog_out[1]),
        "input_bit_registers0_to_31" => bits(0),
        "input_bit_registers32_to_63" => bits(32),
        "actual_main_voltage" | "actual_robot_voltage" => {
            Value::Double(if powered { 48.0 } else { 0.0 })
        }
        "joint_temperatures" => Value::Vector6d([32.0; 6]),
        "tool_temperature" => Value::Double(33.0),
        "tool_output_voltage" => Value::Int32(24),
        "payload" => Value::Double(PAYLOAD_KG),
        "payload_cog" => Value::Vector3d(PAYLOAD_COG_M),
        _ => register_value(w, name).unwrap_or_else(|| Value::zero(ty)),
    }
}

fn register_value(w: &World, name: &str) -> Option<Value> {
    let out = Register::parse(name, "output").map(|r| (r, &w.out_int, &w.out_double));
    let inp = Register::parse(name, "input").map(|r| (r, &w.in_int, &w.in_double));
    let (reg, ints, doubles) = out.or(inp)?;
    Some(match reg {
        Register::Int(i) => Value::Int32(ints[usize::from(i)]),
        Register::Double(i) => Value::Double(doubles[usize::from(i)]),
        Register::Bit(i) => Value::Bool(w.io.input_bits >> i & 1 == 1),
    })
}

fn stream_outputs(
    shared: &Shared,
    conn: Conn,
    writer: &Writer,
    fields: &[(String, FieldType)],
    every: u64,
    with_id: bool,
    on: &AtomicBool,
) {
    let mut last_sent: Option<u64> = None;
    let mut w = shared.world();
    while on.load(Ordering::SeqCst) && !shared.stopping() {
        w = shared
            .ticked
            .wait_timeout(w, Duration::from_millis(50))
            .unwrap_or_else(|e| e.into_inner())
            .0;
        if w.drop_generation != conn.generation {
            break;
        }
        if w.hang {
            continue;
        }
        // Every `every`-th tick of the controller clock, as a real controller sends: a tick
        // this thread woke too late for is skipped, never sent off the beat.
        if !w.ticks.is_multiple_of(every) || last_sent == Some(w.ticks) {
            continue;
        }
        let mut payload = if with_id { vec![1u8] } else { Vec::new() };
        for (name, ty) in fields {
            output_value(&w, &shared.cfg, name, *ty).encode(&mut payload);
        }
        last_sent = Some(w.ticks);
        drop(w);
        if !send(writer, PacketType::DataPackage, payload) {
            return;
        }
        w = shared.world();
    }
}
