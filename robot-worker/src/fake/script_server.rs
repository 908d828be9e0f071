//! The fake's URScript interfaces (primary 30001, secondary 30002, real-time 30003): each
//! receives one program per connection and, when it is ours, runs it (the emulation lives in
//! `World::step_program`). The primary and secondary ones also send what a controller sends
//! there ([`super::primary`]): the version message on connecting, then robot-state messages
//! every 100 ms until the client goes. The real-time one streams nothing.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::primary::{ModeData, robot_state, version_message};
use super::{Conn, Shared};
use crate::ur::script::ScriptParams;
use crate::ur::status::{RobotMode, RuntimeState, SafetyStatus};

/// Longest a client may take to send its program.
const RECEIVE_TIMEOUT: Duration = Duration::from_secs(2);
/// Larger texts are refused (ours is about 3 kB).
const MAX_PROGRAM_BYTES: usize = 64 * 1024;

/// Robot-state messages on the primary and secondary interfaces come this often.
const STATE_EVERY: Duration = Duration::from_millis(100);

/// The real-time interface: a program, no stream.
pub(super) fn serve_realtime(stream: TcpStream, shared: Arc<Shared>, conn: Conn) {
    serve_with(stream, shared, conn, false);
}

/// The primary or the secondary interface: a program, and the robot-state stream.
pub(super) fn serve(stream: TcpStream, shared: Arc<Shared>, conn: Conn) {
    serve_with(stream, shared, conn, true);
}

fn state_message(shared: &Shared) -> Vec<u8> {
    let w = shared.world();
    let data = ModeData {
        timestamp_ms: (w.time * 1e3) as u64,
        robot_mode: w.robot_mode,
        safety: w.safety,
        program_running: w.program_running(),
        program_paused: matches!(w.runtime, RuntimeState::Paused | RuntimeState::Pausing),
        speed_fraction: 1.0,
    };
    drop(w);
    robot_state(shared.cfg.controller, &data)
}

fn serve_with(mut stream: TcpStream, shared: Arc<Shared>, _conn: Conn, streams: bool) {
    if stream
        .set_read_timeout(Some(Duration::from_millis(20)))
        .is_err()
    {
        return;
    }
    if streams {
        let hello = version_message(shared.cfg.controller);
        if stream.write_all(&hello).is_err() {
            return;
        }
    }
    let deadline = Instant::now() + RECEIVE_TIMEOUT;
    let mut text = Vec::new();
    let mut chunk = [0u8; 4096];
    let (mut taken, mut eof) = (false, false);
    let mut last_state: Option<Instant> = None;
    while !shared.stopping() {
        // A program ends at EOF, or at an unindented `end` line for clients that keep the
        // socket; then the connection only streams (or, on the real-time port, closes).
        let complete = eof || text.ends_with(b"\nend\n") || text.len() > MAX_PROGRAM_BYTES;
        if !taken && (complete || Instant::now() >= deadline) {
            taken = true;
            take_program(&shared, &String::from_utf8_lossy(&text));
            if !streams {
                return;
            }
        }
        if streams && last_state.is_none_or(|t| t.elapsed() >= STATE_EVERY) {
            last_state = Some(Instant::now());
            if stream.write_all(&state_message(&shared)).is_err() {
                return;
            }
        }
        if eof {
            std::thread::sleep(Duration::from_millis(20));
            continue;
        }
        match stream.read(&mut chunk) {
            Ok(0) => eof = true,
            Ok(n) if !taken => text.extend_from_slice(&chunk[..n]),
            Ok(_) => {}
            Err(e) if crate::ur::reply::is_timeout(&e) => {}
            // A connection that breaks before its program is complete runs nothing.
            Err(_) => return,
        }
    }
}

/// Runs an uploaded program when it is ours and the robot can run it.
fn take_program(shared: &Shared, text: &str) {
    let mut w = shared.world();
    w.script_uploads += 1;
    if w.safety != SafetyStatus::Normal || w.robot_mode != RobotMode::Running {
        let why = format!(
            "program not started: safety {} / robot mode {}",
            w.safety.name(),
            w.robot_mode.name()
        );
        tracing::warn!("fake-ur5: {why}");
        w.last_script_error = Some(why);
        return;
    }
    match ScriptParams::parse(text) {
        Ok(params) => {
            tracing::info!(?params, "fake-ur5: control program started");
            w.last_script_error = None;
            w.load_program(params);
        }
        Err(e) => {
            // A foreign program replaces ours, and this fake cannot run it.
            tracing::warn!("fake-ur5: {e}");
            w.last_script_error = Some(e.to_string());
            w.program = None;
            w.motion = None;
            w.runtime = RuntimeState::Stopped;
        }
    }
}
