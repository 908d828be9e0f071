//! Robotiq 2F-85 client over the URCap socket (port 63352, docs/ROBOT.md §6): activation,
//! moves with speed and force, and the grasp signal: success = `OBJ 2` (stopped on contact
//! while closing) once the fingers stop, checked again after lifting to catch slips.
//!
//! ```no_run
//! use robot_worker::gripper::{Gripper, GripperConfig};
//! # fn main() -> Result<(), robot_worker::gripper::GripperError> {
//! let mut g = Gripper::connect(GripperConfig::new("192.168.1.102:63352".parse().expect("literal")))?;
//! g.activate()?;
//! let holding = g.grasp()?;
//! # Ok(()) }
//! ```

use std::io::{self, Write};

use crate::ur::reply::{ReplyError, ReplyReader};
use std::net::{SocketAddr, TcpStream};
use std::thread;
use std::time::{Duration, Instant};

/// Finger position when fully closed.
pub const CLOSED: u8 = 255;
/// Finger position when fully open.
pub const OPEN: u8 = 0;
/// The 2F-85's stroke: the gap between the fingers when fully open, metres.
pub const STROKE_M: f64 = 0.085;

/// The gripper's address and motion settings.
#[derive(Clone, Debug, PartialEq)]
pub struct GripperConfig {
    pub addr: SocketAddr,
    /// Connect and reply timeout.
    pub timeout: Duration,
    /// Finger speed 0..=255.
    pub speed: u8,
    /// Grip force 0..=255.
    pub force: u8,
    /// Longest a finger move may take.
    pub move_timeout: Duration,
    /// Longest the activation may take.
    pub activation_timeout: Duration,
    /// Pause between status polls.
    pub poll: Duration,
}

impl GripperConfig {
    /// Defaults for a gripper at `addr`.
    pub fn new(addr: SocketAddr) -> Self {
        GripperConfig {
            addr,
            timeout: Duration::from_secs(2),
            speed: 255,
            force: 100,
            move_timeout: Duration::from_secs(2),
            activation_timeout: Duration::from_secs(5),
            poll: Duration::from_millis(20),
        }
    }
}

/// `OBJ`: what stopped the fingers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObjectStatus {
    /// 0: moving, no object detected yet.
    Moving,
    /// 1: stopped on contact while opening (outer grip).
    ContactOpening,
    /// 2: stopped on contact while closing: an object is held.
    ContactClosing,
    /// 3: reached the requested position: no object (or it was lost).
    AtPosition,
}

impl ObjectStatus {
    fn from_code(v: u8) -> Option<Self> {
        Some(match v {
            0 => ObjectStatus::Moving,
            1 => ObjectStatus::ContactOpening,
            2 => ObjectStatus::ContactClosing,
            3 => ObjectStatus::AtPosition,
            _ => return None,
        })
    }
}

/// A gripper conversation that failed.
#[derive(Debug, thiserror::Error)]
pub enum GripperError {
    /// No connection: check the URCap is installed and the gripper set up.
    #[error("gripper({addr}): cannot connect: {source}")]
    Connect {
        addr: SocketAddr,
        #[source]
        source: io::Error,
    },
    /// The conversation broke: reconnect.
    #[error("gripper: `{cmd}`: {source}")]
    Io {
        cmd: String,
        #[source]
        source: io::Error,
    },
    /// No reply, or the fingers did not get there, in time.
    #[error("gripper: {what} not done within {after:?}")]
    Timeout { what: String, after: Duration },
    /// A `SET` was not acknowledged: the value or variable is wrong.
    #[error("gripper: `{cmd}` answered {reply:?} instead of ack")]
    Nack { cmd: String, reply: String },
    /// A reply that does not parse as `<VAR> <int>`.
    #[error("gripper: `{cmd}` answered {reply:?}")]
    Malformed { cmd: String, reply: String },
    /// A value outside the variable's range: firmware mismatch or a fault.
    #[error("gripper: {var} = {value} is outside its range 0..={max}")]
    OutOfRange { var: String, value: i64, max: u8 },
    /// The gripper reports a fault (FLT): a human should look (0x07 = not activated).
    #[error("gripper: fault code {code:#04x}")]
    Fault { code: u8 },
}

/// A connected gripper.
pub struct Gripper {
    cfg: GripperConfig,
    writer: TcpStream,
    reader: ReplyReader,
}

/// The finger position for an open ratio in [0, 1] (1 = open); non-finite means open.
pub fn pos_for_open_ratio(open_ratio: f32) -> u8 {
    let a = if open_ratio.is_finite() {
        open_ratio.clamp(0.0, 1.0)
    } else {
        1.0
    };
    // In [0, 255] after the clamp, so the cast is exact.
    ((1.0 - a) * 255.0).round() as u8
}

fn max_of(var: &str) -> u8 {
    match var {
        "ACT" | "GTO" => 1,
        "STA" | "OBJ" => 3,
        "FLT" => 15,
        _ => 255,
    }
}

impl Gripper {
    /// Connects (activation is separate: [`Gripper::activate`]).
    pub fn connect(cfg: GripperConfig) -> Result<Self, GripperError> {
        let addr = cfg.addr;
        let stream = TcpStream::connect_timeout(&addr, cfg.timeout)
            .map_err(|source| GripperError::Connect { addr, source })?;
        let io_err = |source| GripperError::Io {
            cmd: "<connect>".into(),
            source,
        };
        stream
            .set_write_timeout(Some(cfg.timeout))
            .map_err(io_err)?;
        let _ = stream.set_nodelay(true);
        let reader = ReplyReader::new(stream.try_clone().map_err(io_err)?);
        Ok(Gripper {
            cfg,
            writer: stream,
            reader,
        })
    }

    /// Sends `cmd` and reads its reply: the URCap ends none with a newline, so a reply is
    /// whole once `complete` accepts it (or the socket goes quiet).
    fn exchange(
        &mut self,
        cmd: &str,
        complete: impl Fn(&str) -> bool,
    ) -> Result<String, GripperError> {
        self.writer
            .write_all(format!("{cmd}\n").as_bytes())
            .map_err(|source| GripperError::Io {
                cmd: cmd.into(),
                source,
            })?;
        self.reader
            .read(self.cfg.timeout, complete)
            .map_err(|e| match e {
                ReplyError::Closed => GripperError::Io {
                    cmd: cmd.into(),
                    source: io::Error::new(io::ErrorKind::UnexpectedEof, "connection closed"),
                },
                ReplyError::Timeout => GripperError::Timeout {
                    what: format!("reply to `{cmd}`"),
                    after: self.cfg.timeout,
                },
                ReplyError::Io(source) => GripperError::Io {
                    cmd: cmd.into(),
                    source,
                },
            })
    }

    /// `GET <VAR>`, range-checked.
    pub fn get(&mut self, var: &str) -> Result<u8, GripperError> {
        let cmd = format!("GET {var}");
        let value_of =
            |reply: &str| -> Option<i64> { reply.strip_prefix(var)?.trim().parse().ok() };
        let reply = self.exchange(&cmd, |r| value_of(r).is_some())?;
        let value = value_of(&reply).ok_or_else(|| GripperError::Malformed {
            cmd: cmd.clone(),
            reply: reply.clone(),
        })?;
        let max = max_of(var);
        u8::try_from(value)
            .ok()
            .filter(|v| *v <= max)
            .ok_or(GripperError::OutOfRange {
                var: var.into(),
                value,
                max,
            })
    }

    /// `SET <VAR> <n> …`, expecting `ack`.
    pub fn set(&mut self, pairs: &[(&str, u8)]) -> Result<(), GripperError> {
        let mut cmd = String::from("SET");
        for (var, v) in pairs {
            cmd.push_str(&format!(" {var} {v}"));
        }
        let reply = self.exchange(&cmd, |r| r == "ack")?;
        if reply == "ack" {
            Ok(())
        } else {
            Err(GripperError::Nack { cmd, reply })
        }
    }

    fn wait_for(
        &mut self,
        what: &str,
        timeout: Duration,
        mut done: impl FnMut(&mut Self) -> Result<bool, GripperError>,
    ) -> Result<(), GripperError> {
        let deadline = Instant::now() + timeout;
        loop {
            if done(self)? {
                return Ok(());
            }
            if Instant::now() > deadline {
                let code = self.get("FLT")?;
                if code != 0 {
                    return Err(GripperError::Fault { code });
                }
                return Err(GripperError::Timeout {
                    what: what.into(),
                    after: timeout,
                });
            }
            thread::sleep(self.cfg.poll);
        }
    }

    /// Activates the gripper unless it already is (STA = 3): reset, then activate.
    pub fn activate(&mut self) -> Result<(), GripperError> {
        if self.get("STA")? == 3 {
            return Ok(());
        }
        let t = self.cfg.activation_timeout;
        self.set(&[("ACT", 0)])?;
        self.wait_for("reset", t, |g| Ok(g.get("ACT")? == 0 && g.get("STA")? == 0))?;
        self.set(&[("ACT", 1)])?;
        self.wait_for("activation", t, |g| {
            Ok(g.get("ACT")? == 1 && g.get("STA")? == 3)
        })
    }

    /// Starts a move to `pos` and waits until the gripper took it (PRE = pos).
    pub fn move_to(&mut self, pos: u8, speed: u8, force: u8) -> Result<(), GripperError> {
        self.set(&[("POS", pos), ("SPE", speed), ("FOR", force), ("GTO", 1)])?;
        let t = self.cfg.timeout;
        self.wait_for("move accepted", t, |g| Ok(g.get("PRE")? == pos))
    }

    /// Waits until the fingers stop, and says why they stopped.
    pub fn wait_stopped(&mut self) -> Result<ObjectStatus, GripperError> {
        let mut status = ObjectStatus::Moving;
        let t = self.cfg.move_timeout;
        self.wait_for("finger move", t, |g| {
            let v = g.get("OBJ")?;
            // In range: `get` checked OBJ ≤ 3.
            status = ObjectStatus::from_code(v).unwrap_or(ObjectStatus::Moving);
            Ok(status != ObjectStatus::Moving)
        })?;
        Ok(status)
    }

    /// Closes with the configured speed and force; `true` when an object is held
    /// (`OBJ 2` once the fingers stopped).
    pub fn grasp(&mut self) -> Result<bool, GripperError> {
        self.move_to(CLOSED, self.cfg.speed, self.cfg.force)?;
        Ok(self.wait_stopped()? == ObjectStatus::ContactClosing)
    }

    /// Starts a move to an open ratio (1 = open) with the configured speed and force; the
    /// fingers move while the arm does.
    pub fn start_open_ratio(&mut self, open_ratio: f32) -> Result<(), GripperError> {
        self.move_to(
            pos_for_open_ratio(open_ratio),
            self.cfg.speed,
            self.cfg.force,
        )
    }

    /// Moves to an open ratio (1 = open) and waits for the fingers to stop.
    pub fn set_open_ratio(&mut self, open_ratio: f32) -> Result<ObjectStatus, GripperError> {
        self.start_open_ratio(open_ratio)?;
        self.wait_stopped()
    }

    /// Whether an object is held now (`OBJ 2`): call again after lifting to catch a slip.
    pub fn is_holding(&mut self) -> Result<bool, GripperError> {
        Ok(self.get("OBJ")? == 2)
    }

    /// The actual finger position (0 open … 255 closed).
    pub fn position(&mut self) -> Result<u8, GripperError> {
        self.get("POS")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open_ratio_maps_onto_finger_positions() {
        assert_eq!(pos_for_open_ratio(1.0), OPEN);
        assert_eq!(pos_for_open_ratio(0.0), CLOSED);
        assert_eq!(pos_for_open_ratio(0.5), 128);
        assert_eq!(pos_for_open_ratio(7.0), OPEN);
        assert_eq!(pos_for_open_ratio(-3.0), CLOSED);
        assert_eq!(pos_for_open_ratio(f32::NAN), OPEN);
    }
}
