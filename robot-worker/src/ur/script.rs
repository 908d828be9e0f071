//! Our URScript control program (`scripts/control.script`, docs/ROBOT.md §3.3): the register
//! layout it shares with the RTDE recipes, the parameters substituted into it, the parser the
//! fake UR5 uses to follow it, and the upload over the secondary interface (port 30002).
//!
//! ```
//! use robot_worker::ur::script::{RegisterMap, ScriptParams};
//! let params = ScriptParams::new(RegisterMap::default(), 0.1, 0.5, 0.5, 125.0);
//! let program = params.render();
//! assert!(program.starts_with("def equiloop_control():"));
//! assert_eq!(ScriptParams::parse(&program).unwrap(), params);
//! ```

use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpStream};
use std::time::Duration;

/// The program text with `{{name}}` placeholders.
pub const TEMPLATE: &str = include_str!("../../scripts/control.script");

/// The program's name (its `def` line).
pub const PROGRAM_NAME: &str = "equiloop_control";

/// Statements the program must contain for the fake UR5 (and our protocol) to hold: the
/// move, the acknowledgement, the watchdog stop and the per-tick `sync()`.
pub const REQUIRED_STATEMENTS: [&str; 8] = [
    "read_input_integer_register(SEQ_REG)",
    "read_input_integer_register(HEARTBEAT_REG)",
    "read_input_float_register(POSE_REG + 5)",
    "movel(target, a=TOOL_ACC, v=TOOL_SPEED)",
    "write_output_integer_register(ACK_REG, pending_ack)",
    "write_output_integer_register(STATE_REG, STATE_WATCHDOG)",
    "stopl(STOP_ACC)",
    "sync()",
];

/// What output int register `state_reg` holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScriptState {
    /// Not written yet (no program ran since power-on).
    Unknown,
    /// Waiting for a new sequence number.
    Ready,
    /// Executing a move.
    Moving,
    /// The watchdog stopped the arm and ended the program: re-upload it.
    WatchdogStopped,
}

impl ScriptState {
    /// The register's value decoded; unknown numbers are `Unknown`.
    pub fn from_register(v: i32) -> Self {
        match v {
            1 => ScriptState::Ready,
            2 => ScriptState::Moving,
            3 => ScriptState::WatchdogStopped,
            _ => ScriptState::Unknown,
        }
    }
    /// The register value the program writes.
    pub fn register(self) -> i32 {
        match self {
            ScriptState::Unknown => 0,
            ScriptState::Ready => 1,
            ScriptState::Moving => 2,
            ScriptState::WatchdogStopped => 3,
        }
    }
}

/// Which RTDE registers carry the protocol: all in 24..=47, the range meant for external
/// clients, so a fieldbus on 0..=23 never makes them `IN_USE`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RegisterMap {
    /// First register used; int `base` = sequence, int `base + 1` = heartbeat, double
    /// `base..base + 6` = target pose; outputs: int `base` = ack, int `base + 1` = state.
    pub base: u8,
}

impl Default for RegisterMap {
    fn default() -> Self {
        RegisterMap { base: 24 }
    }
}

impl RegisterMap {
    /// Lowest allowed base (registers below 24 belong to fieldbuses).
    pub const MIN_BASE: u8 = 24;
    /// Highest allowed base: the six pose registers must end at 47.
    pub const MAX_BASE: u8 = 42;

    /// Input int register holding the command sequence number.
    pub fn seq(&self) -> u8 {
        self.base
    }
    /// Input int register the heartbeat changes.
    pub fn heartbeat(&self) -> u8 {
        self.base + 1
    }
    /// First of the six input double registers holding the target pose.
    pub fn pose(&self) -> u8 {
        self.base
    }
    /// Output int register with the last executed sequence number.
    pub fn ack(&self) -> u8 {
        self.base
    }
    /// Output int register with the [`ScriptState`].
    pub fn state(&self) -> u8 {
        self.base + 1
    }
}

/// The program's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScriptParams {
    /// The register layout.
    pub registers: RegisterMap,
    /// movel speed, m/s.
    pub tool_speed_m_s: f64,
    /// movel acceleration, m/s².
    pub tool_acc_m_s2: f64,
    /// stopl deceleration when the watchdog fires, m/s².
    pub stop_acc_m_s2: f64,
    /// Control ticks without a heartbeat change before the arm stops.
    pub watchdog_ticks: u32,
}

/// A program text the fake UR5 (or a reader) cannot follow.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScriptError {
    /// The text is not `def equiloop_control(): … end`: upload the right program.
    #[error("urscript: not the {PROGRAM_NAME} program ({0})")]
    NotOurProgram(String),
    /// A parameter line is missing or does not parse: regenerate the program.
    #[error("urscript: parameter {name}: {detail}")]
    BadParameter { name: &'static str, detail: String },
    /// A protocol statement is missing: the template and the fake disagree.
    #[error("urscript: the program lacks `{0}`")]
    MissingStatement(&'static str),
}

/// The upload failed.
#[derive(Debug, thiserror::Error)]
#[error("urscript upload to {addr}: {what}: {source}")]
pub struct UploadError {
    /// The secondary interface's address: check it and that the robot is in remote control.
    pub addr: SocketAddr,
    pub what: &'static str,
    #[source]
    pub source: io::Error,
}

impl ScriptParams {
    /// Parameters from physical settings; `control_hz` is the controller's tick rate (125 on
    /// CB3, 500 on e-Series).
    pub fn new(
        registers: RegisterMap,
        tool_speed_m_s: f64,
        tool_acc_m_s2: f64,
        watchdog_s: f64,
        control_hz: f64,
    ) -> Self {
        let ticks = (watchdog_s * control_hz)
            .round()
            .clamp(1.0, f64::from(u32::MAX));
        ScriptParams {
            registers,
            tool_speed_m_s,
            tool_acc_m_s2,
            // Stopping harder than moving, as a watchdog should.
            stop_acc_m_s2: (tool_acc_m_s2 * 2.0).max(0.5),
            // A float in [1, u32::MAX] after the clamp, so the cast is exact.
            watchdog_ticks: ticks as u32,
        }
    }

    /// The program text with every parameter substituted.
    pub fn render(&self) -> String {
        let r = self.registers;
        let subs = [
            ("{{seq_reg}}", r.seq().to_string()),
            ("{{heartbeat_reg}}", r.heartbeat().to_string()),
            ("{{pose_reg}}", r.pose().to_string()),
            ("{{ack_reg}}", r.ack().to_string()),
            ("{{state_reg}}", r.state().to_string()),
            ("{{tool_speed}}", format!("{:.4}", self.tool_speed_m_s)),
            ("{{tool_acc}}", format!("{:.4}", self.tool_acc_m_s2)),
            ("{{stop_acc}}", format!("{:.4}", self.stop_acc_m_s2)),
            ("{{watchdog_ticks}}", self.watchdog_ticks.to_string()),
        ];
        let mut text = TEMPLATE.to_owned();
        for (k, v) in subs {
            text = text.replace(k, &v);
        }
        text
    }

    /// Reads the parameters back out of a program and checks the protocol statements are
    /// there: how the fake UR5 knows what to emulate.
    pub fn parse(text: &str) -> Result<Self, ScriptError> {
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let first = lines.next().unwrap_or("");
        if first.trim() != format!("def {PROGRAM_NAME}():") {
            return Err(ScriptError::NotOurProgram(format!("first line {first:?}")));
        }
        if lines.next_back().map(str::trim) != Some("end") {
            return Err(ScriptError::NotOurProgram("no final `end`".into()));
        }
        for s in REQUIRED_STATEMENTS {
            if !text.contains(s) {
                return Err(ScriptError::MissingStatement(s));
            }
        }
        fn param(text: &str, name: &'static str) -> Result<String, ScriptError> {
            let prefix = format!("{name} = ");
            text.lines()
                .map(str::trim)
                .find_map(|l| l.strip_prefix(&prefix))
                .map(str::to_owned)
                .ok_or(ScriptError::BadParameter {
                    name,
                    detail: "missing".into(),
                })
        }
        fn num<T: std::str::FromStr>(text: &str, name: &'static str) -> Result<T, ScriptError> {
            let v = param(text, name)?;
            v.parse().map_err(|_| ScriptError::BadParameter {
                name,
                detail: format!("{v:?} is not a number"),
            })
        }
        let base: u8 = num(text, "SEQ_REG")?;
        let registers = RegisterMap { base };
        for (name, want) in [
            ("HEARTBEAT_REG", registers.heartbeat()),
            ("POSE_REG", registers.pose()),
            ("ACK_REG", registers.ack()),
            ("STATE_REG", registers.state()),
        ] {
            let got: u8 = num(text, name)?;
            if got != want {
                return Err(ScriptError::BadParameter {
                    name,
                    detail: format!("{got} does not follow the register map (expected {want})"),
                });
            }
        }
        let p = ScriptParams {
            registers,
            tool_speed_m_s: num(text, "TOOL_SPEED")?,
            tool_acc_m_s2: num(text, "TOOL_ACC")?,
            stop_acc_m_s2: num(text, "STOP_ACC")?,
            watchdog_ticks: num(text, "WATCHDOG_TICKS")?,
        };
        Ok(p)
    }
}

/// Sends a program to the secondary interface; it replaces whatever program runs.
pub fn upload(addr: SocketAddr, program: &str, timeout: Duration) -> Result<(), UploadError> {
    let err = |what| move |source| UploadError { addr, what, source };
    let mut s = TcpStream::connect_timeout(&addr, timeout).map_err(err("connect"))?;
    s.set_write_timeout(Some(timeout))
        .map_err(err("set timeout"))?;
    s.write_all(program.as_bytes()).map_err(err("send"))?;
    if !program.ends_with('\n') {
        s.write_all(b"\n").map_err(err("send"))?;
    }
    s.flush().map_err(err("flush"))?;
    // Tells the controller the program is complete.
    s.shutdown(Shutdown::Write).map_err(err("close"))?;
    // UR: read at least 79 bytes of what the controller sends back before closing, or the
    // close may reset the connection and the program be discarded before it runs.
    drain(&mut s, ORDERLY_CLOSE_BYTES, timeout).map_err(err("read the controller's reply"))?;
    Ok(())
}

/// Bytes a client reads from the primary or secondary interface before it closes (UR's
/// script manual, "Connecting to URControl").
pub const ORDERLY_CLOSE_BYTES: usize = 79;

/// Reads and drops what `s` sends until `at_least` bytes came, the peer closed, or `timeout`
/// passed; the bytes read.
fn drain(s: &mut TcpStream, at_least: usize, timeout: Duration) -> std::io::Result<usize> {
    let deadline = std::time::Instant::now() + timeout;
    let mut got = 0;
    let mut buf = [0u8; 1024];
    while got < at_least {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        if left.is_zero() {
            break;
        }
        s.set_read_timeout(Some(left))?;
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if crate::ur::reply::is_timeout(&e) => {
                break;
            }
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

#[cfg(test)]
mod drain_tests {
    use super::*;
    use std::net::TcpListener;

    #[test]
    fn the_upload_reads_79_bytes_of_the_controllers_stream_before_it_closes() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        let server = std::thread::spawn(move || {
            let (mut c, _) = l.accept().unwrap();
            // A version message, then a robot state a little later, as a controller sends.
            c.write_all(&[0u8; 55]).unwrap();
            std::thread::sleep(Duration::from_millis(30));
            c.write_all(&[0u8; 60]).unwrap();
            let mut program = String::new();
            c.read_to_string(&mut program).unwrap();
            // Nothing left unread on the client's side: its close is orderly, not a reset.
            let mut rest = [0u8; 16];
            let after = c.read(&mut rest);
            (program, after.map_err(|e| e.kind()))
        });
        let t0 = std::time::Instant::now();
        upload(addr, "def p():\n  sync()\nend", Duration::from_secs(2)).unwrap();
        assert!(t0.elapsed() < Duration::from_secs(1), "{:?}", t0.elapsed());
        let (program, after) = server.join().unwrap();
        assert_eq!(program, "def p():\n  sync()\nend\n");
        assert_eq!(after, Ok(0));
    }

    #[test]
    fn a_silent_controller_delays_the_close_by_the_timeout_at_most() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        let server = std::thread::spawn(move || {
            let (mut c, _) = l.accept().unwrap();
            let mut program = String::new();
            c.read_to_string(&mut program).unwrap();
            std::thread::sleep(Duration::from_millis(400));
            program
        });
        let t0 = std::time::Instant::now();
        upload(addr, "def p():\nend\n", Duration::from_millis(200)).unwrap();
        let took = t0.elapsed();
        assert!(
            took >= Duration::from_millis(200) && took < Duration::from_millis(390),
            "{took:?}"
        );
        assert_eq!(server.join().unwrap(), "def p():\nend\n");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> ScriptParams {
        ScriptParams::new(RegisterMap::default(), 0.1, 0.5, 0.4, 125.0)
    }

    #[test]
    fn the_rendered_program_has_every_placeholder_substituted() {
        let text = params().render();
        assert!(!text.contains("{{"), "{text}");
        assert!(text.contains("SEQ_REG = 24"));
        assert!(text.contains("HEARTBEAT_REG = 25"));
        assert!(text.contains("WATCHDOG_TICKS = 50"));
        assert!(text.contains("TOOL_SPEED = 0.1000"));
        assert!(text.trim_end().ends_with("end"));
    }

    #[test]
    fn the_program_contains_what_the_fake_expects_and_parses_back() {
        let p = params();
        let text = p.render();
        for s in REQUIRED_STATEMENTS {
            assert!(text.contains(s), "missing {s}");
        }
        assert_eq!(ScriptParams::parse(&text).unwrap(), p);
    }

    #[test]
    fn foreign_or_damaged_programs_are_refused() {
        assert!(matches!(
            ScriptParams::parse("def other():\n  sync()\nend\n"),
            Err(ScriptError::NotOurProgram(_))
        ));
        let text = params().render().replace("stopl(STOP_ACC)", "");
        assert_eq!(
            ScriptParams::parse(&text),
            Err(ScriptError::MissingStatement("stopl(STOP_ACC)"))
        );
        let text = params().render().replace("ACK_REG = 24", "ACK_REG = 3");
        assert!(matches!(
            ScriptParams::parse(&text),
            Err(ScriptError::BadParameter {
                name: "ACK_REG",
                ..
            })
        ));
    }

    #[test]
    fn script_states_round_trip_through_the_register() {
        for s in [
            ScriptState::Ready,
            ScriptState::Moving,
            ScriptState::WatchdogStopped,
        ] {
            assert_eq!(ScriptState::from_register(s.register()), s);
        }
        assert_eq!(ScriptState::from_register(77), ScriptState::Unknown);
    }
}
