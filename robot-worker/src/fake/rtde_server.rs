//! The fake's RTDE server: V/v/O/I/S/P and input packages, output packages streamed at the
//! asked frequency from the controller clock, `NOT_FOUND` for unknown fields and `IN_USE`
//! for registers another connection (or the pretend fieldbus on 0..=23) owns.

use std::io::{Read, Write};
use std::net::{Shutdown, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::Duration;

use super::{Conn, Gate, Shared, TICK_S, World, gate};
use crate::rtde::wire::{self, FieldType, FrameBuffer, Packet, PacketType, PayloadReader, Value};
use crate::status::{POWER_ON_BIT, PROGRAM_RUNNING_BIT, RobotMode};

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

#[derive(Default)]
struct Session {
    output: Option<(f64, Vec<(String, FieldType)>)>,
    inputs: Vec<(u8, Vec<(String, FieldType)>)>,
    streamer: Option<Streamer>,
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
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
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
            let ok = shared.cfg.protocol_v2
                && r.u16("protocol version").ok() == Some(wire::PROTOCOL_VERSION);
            send(
                writer,
                PacketType::RequestProtocolVersion,
                vec![u8::from(ok)],
            )
        }
        Some(PacketType::GetUrcontrolVersion) => {
            let v = shared.cfg.version;
            let mut out = Vec::new();
            for n in [v.major, v.minor, v.bugfix, v.build] {
                out.extend_from_slice(&n.to_be_bytes());
            }
            send(writer, PacketType::GetUrcontrolVersion, out)
        }
        Some(PacketType::SetupOutputs) => {
            let Ok(freq) = r.f64("frequency") else {
                return false;
            };
            let names = r.rest_string();
            let mut types = Vec::new();
            let mut fields = Vec::new();
            for name in names.split(',') {
                match wire::output_field_type(name) {
                    Some(t) => {
                        types.push(t.name());
                        fields.push((name.to_owned(), t));
                    }
                    None => types.push("NOT_FOUND"),
                }
            }
            let ok = fields.len() == types.len() && freq > 0.0 && freq <= 500.0;
            if ok {
                s.output = Some((freq, fields));
            }
            let mut out = vec![u8::from(ok)];
            out.extend_from_slice(types.join(",").as_bytes());
            send(writer, PacketType::SetupOutputs, out)
        }
        Some(PacketType::SetupInputs) => {
            let names = r.rest_string();
            let mut w = shared.world();
            let mut types = Vec::new();
            let mut fields = Vec::new();
            for name in names.split(',') {
                let owned = w
                    .input_owners
                    .iter()
                    .any(|(n, owner)| n == name && *owner != conn.id);
                let fieldbus = shared.cfg.fieldbus_registers
                    && wire::input_register_index(name).is_some_and(|i| i < 24);
                match wire::input_field_type(name) {
                    None => types.push("NOT_FOUND"),
                    Some(_) if owned || fieldbus => types.push("IN_USE"),
                    Some(t) => {
                        types.push(t.name());
                        fields.push((name.to_owned(), t));
                    }
                }
            }
            let id = if fields.len() == types.len() {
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
        Some(PacketType::Start) => {
            s.stop_streaming();
            let Some((freq, fields)) = s.output.clone() else {
                return send(writer, PacketType::Start, vec![0]);
            };
            if !send(writer, PacketType::Start, vec![1]) {
                return false;
            }
            let on = Arc::new(AtomicBool::new(true));
            let (sh, w, flag) = (Arc::clone(shared), Arc::clone(writer), Arc::clone(&on));
            let every = ((1.0 / (freq * TICK_S)).round() as u64).max(1);
            match thread::Builder::new()
                .name("fake-ur5-rtde-stream".into())
                .spawn(move || stream_outputs(&sh, conn, &w, &fields, every, &flag))
            {
                Ok(handle) => {
                    s.streamer = Some(Streamer { on, handle });
                    true
                }
                Err(_) => false,
            }
        }
        Some(PacketType::Pause) => {
            s.stop_streaming();
            send(writer, PacketType::Pause, vec![1])
        }
        Some(PacketType::DataPackage) => {
            let Ok(id) = r.u8("recipe id") else {
                return false;
            };
            let Some((_, fields)) = s.inputs.iter().find(|(i, _)| *i == id) else {
                tracing::warn!("fake-ur5 rtde: input package for unknown recipe {id}");
                return true;
            };
            let mut values = Vec::with_capacity(fields.len());
            for (name, ty) in fields {
                match Value::decode(*ty, &mut r, name) {
                    Ok(v) => values.push((name.as_str(), v)),
                    Err(e) => {
                        tracing::warn!("fake-ur5 rtde: {e}");
                        return false;
                    }
                }
            }
            let mut w = shared.world();
            for (name, v) in values {
                let Some(i) = wire::input_register_index(name).map(usize::from) else {
                    continue;
                };
                match v {
                    Value::Int32(x) => w.in_int[i] = x,
                    Value::Double(x) => w.in_double[i] = x,
                    _ => {}
                }
            }
            true
        }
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

fn output_value(w: &World, name: &str, ty: FieldType) -> Value {
    let reg = |prefix: &str| {
        name.strip_prefix(prefix)
            .and_then(|n| n.parse::<usize>().ok())
            .filter(|n| *n < 48)
    };
    match name {
        "timestamp" => Value::Double(w.time),
        "actual_q" | "target_q" => Value::Vector6d(w.q),
        "actual_TCP_pose" => Value::Vector6d(w.pose),
        "target_TCP_pose" => Value::Vector6d(w.motion.as_ref().map_or(w.pose, |m| m.to)),
        "actual_TCP_force" => Value::Vector6d(w.force),
        "robot_mode" => Value::Int32(if w.out_of_range {
            42
        } else {
            w.robot_mode.code()
        }),
        "safety_mode" | "safety_status" => Value::Int32(w.safety.code()),
        "safety_status_bits" => Value::Uint32(w.safety_bits()),
        "robot_status_bits" => {
            let power = matches!(w.robot_mode, RobotMode::Running | RobotMode::Idle);
            let mut bits = if power { POWER_ON_BIT } else { 0 };
            if w.program_running() {
                bits |= PROGRAM_RUNNING_BIT;
            }
            Value::Uint32(bits)
        }
        "runtime_state" => Value::Uint32(w.runtime.code()),
        "speed_scaling" => Value::Double(1.0),
        _ => {
            if let Some(i) = reg("output_int_register_") {
                Value::Int32(w.out_int[i])
            } else if let Some(i) = reg("output_double_register_") {
                Value::Double(w.out_double[i])
            } else {
                Value::zero(ty)
            }
        }
    }
}

fn stream_outputs(
    shared: &Shared,
    conn: Conn,
    writer: &Writer,
    fields: &[(String, FieldType)],
    every: u64,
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
        if let Some(t) = last_sent
            && w.ticks < t + every
        {
            continue;
        }
        let mut payload = vec![1u8];
        for (name, ty) in fields {
            output_value(&w, name, *ty).encode(&mut payload);
        }
        last_sent = Some(w.ticks);
        drop(w);
        if !send(writer, PacketType::DataPackage, payload) {
            return;
        }
        w = shared.world();
    }
}
