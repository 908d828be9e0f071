//! Dashboard client (port 29999, docs/ROBOT.md §4): one `\n`-terminated command, one reply
//! line. Replies are matched against the strings of the e-Series/CB3 ("G5") table.
//!
//! ```no_run
//! use robot_worker::ur::dashboard::Dashboard;
//! # fn main() -> Result<(), robot_worker::ur::dashboard::DashboardError> {
//! let addr = "192.168.1.102:29999".parse().expect("literal address");
//! let mut d = Dashboard::connect(addr, std::time::Duration::from_secs(2))?;
//! println!("{:?} {:?}", d.robot_mode()?, d.safety_status()?);
//! # Ok(()) }
//! ```

use std::io::{self, Write};

use crate::ur::reply::{ReplyError, ReplyReader};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use crate::ur::status::{RobotMode, SafetyStatus};

/// A dashboard conversation that failed.
#[derive(Debug, thiserror::Error)]
pub enum DashboardError {
    /// No connection: check the address and that the controller is on.
    #[error("dashboard({addr}): cannot connect: {source}")]
    Connect {
        addr: SocketAddr,
        #[source]
        source: io::Error,
    },
    /// The conversation broke: reconnect.
    #[error("dashboard: `{cmd}`: {source}")]
    Io {
        cmd: String,
        #[source]
        source: io::Error,
    },
    /// No reply in time (a hung controller): reconnect; the next reply may belong to this
    /// command.
    #[error("dashboard: no reply to `{cmd}` within {after:?}")]
    Timeout { cmd: String, after: Duration },
    /// The controller closed the connection: reconnect.
    #[error("dashboard: connection closed during `{cmd}`")]
    Closed { cmd: String },
    /// A reply that does not mean success for this command: read it, it says why.
    #[error("dashboard: `{cmd}` answered {reply:?}")]
    Unexpected { cmd: String, reply: String },
}

/// What `unlock protective stop` achieved.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum UnlockReply {
    /// `Protective stop releasing`.
    Released,
    /// The 5-second rule: try again later.
    TooEarly,
    /// Anything else (e.g. not protective-stopped).
    Refused(String),
}

/// A connected dashboard.
pub struct Dashboard {
    addr: SocketAddr,
    timeout: Duration,
    writer: TcpStream,
    reader: ReplyReader,
}

impl Dashboard {
    /// Connects and reads the welcome line.
    pub fn connect(addr: SocketAddr, timeout: Duration) -> Result<Self, DashboardError> {
        let stream = TcpStream::connect_timeout(&addr, timeout)
            .map_err(|source| DashboardError::Connect { addr, source })?;
        let io_err = |source| DashboardError::Io {
            cmd: "<connect>".into(),
            source,
        };
        stream.set_write_timeout(Some(timeout)).map_err(io_err)?;
        let reader = ReplyReader::new(stream.try_clone().map_err(io_err)?);
        let mut d = Dashboard {
            addr,
            timeout,
            writer: stream,
            reader,
        };
        let welcome = d.read_line("<welcome>")?;
        if !welcome.starts_with("Connected") {
            return Err(DashboardError::Unexpected {
                cmd: "<welcome>".into(),
                reply: welcome,
            });
        }
        Ok(d)
    }

    /// The server's address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// One reply, ended by a newline or, from a server that sends none, by a pause.
    fn read_line(&mut self, cmd: &str) -> Result<String, DashboardError> {
        self.reader
            .read(self.timeout, |_| false)
            .map_err(|e| match e {
                ReplyError::Closed => DashboardError::Closed { cmd: cmd.into() },
                ReplyError::Timeout => DashboardError::Timeout {
                    cmd: cmd.into(),
                    after: self.timeout,
                },
                ReplyError::Io(source) => DashboardError::Io {
                    cmd: cmd.into(),
                    source,
                },
            })
    }

    /// Sends one command and returns the reply line.
    pub fn command(&mut self, cmd: &str) -> Result<String, DashboardError> {
        self.writer
            .write_all(format!("{cmd}\n").as_bytes())
            .map_err(|source| DashboardError::Io {
                cmd: cmd.into(),
                source,
            })?;
        let reply = self.read_line(cmd)?;
        tracing::debug!(cmd, reply, "dashboard");
        Ok(reply)
    }

    fn expect_prefix(&mut self, cmd: &str, prefix: &str) -> Result<String, DashboardError> {
        let reply = self.command(cmd)?;
        if reply.starts_with(prefix) {
            Ok(reply)
        } else {
            Err(DashboardError::Unexpected {
                cmd: cmd.into(),
                reply,
            })
        }
    }

    /// `robotmode`.
    pub fn robot_mode(&mut self) -> Result<RobotMode, DashboardError> {
        let reply = self.expect_prefix("robotmode", "Robotmode: ")?;
        reply
            .strip_prefix("Robotmode: ")
            .and_then(|m| RobotMode::from_name(m.trim()))
            .ok_or(DashboardError::Unexpected {
                cmd: "robotmode".into(),
                reply,
            })
    }

    /// `safetystatus` (PolyScope ≥ 3.10 / 5.4).
    pub fn safety_status(&mut self) -> Result<SafetyStatus, DashboardError> {
        let reply = self.expect_prefix("safetystatus", "Safetystatus: ")?;
        reply
            .strip_prefix("Safetystatus: ")
            .and_then(|m| SafetyStatus::from_name(m.trim()))
            .ok_or(DashboardError::Unexpected {
                cmd: "safetystatus".into(),
                reply,
            })
    }

    /// `programState`: the state word and the program name.
    pub fn program_state(&mut self) -> Result<(String, String), DashboardError> {
        let reply = self.command("programState")?;
        match reply.split_once(' ') {
            Some((state, name)) if matches!(state, "STOPPED" | "PLAYING" | "PAUSED") => {
                Ok((state.to_owned(), name.to_owned()))
            }
            _ => Err(DashboardError::Unexpected {
                cmd: "programState".into(),
                reply,
            }),
        }
    }

    /// `running`.
    pub fn running(&mut self) -> Result<bool, DashboardError> {
        let reply = self.expect_prefix("running", "Program running: ")?;
        // CB3 writes `True`, the e-Series `true`.
        Ok(reply.to_ascii_lowercase().ends_with("true"))
    }

    /// `PolyscopeVersion`: the software version, e.g. `5.11.1.108318`.
    pub fn polyscope_version(&mut self) -> Result<String, DashboardError> {
        let reply = self.expect_prefix("PolyscopeVersion", "URSoftware ")?;
        let version = reply
            .strip_prefix("URSoftware ")
            .and_then(|r| r.split_whitespace().next())
            .unwrap_or_default();
        Ok(version.to_owned())
    }

    /// `get robot model` (`UR5` for a UR5 and a UR5e); `None` where the controller lacks the
    /// command (before 3.12 and 5.6).
    pub fn robot_model(&mut self) -> Result<Option<String>, DashboardError> {
        let reply = self.command("get robot model")?;
        Ok(reply.starts_with("UR").then_some(reply))
    }

    /// `is in remote control`; `None` where the controller lacks the command (CB3, and
    /// e-Series before 5.6, which have no remote-control mode).
    pub fn is_in_remote_control(&mut self) -> Result<Option<bool>, DashboardError> {
        let reply = self.command("is in remote control")?;
        Ok(match reply.as_str() {
            "true" => Some(true),
            "false" => Some(false),
            _ => None,
        })
    }

    /// `close safety popup`.
    pub fn close_safety_popup(&mut self) -> Result<(), DashboardError> {
        self.expect_prefix("close safety popup", "closing safety popup")
            .map(drop)
    }

    /// `unlock protective stop`.
    pub fn unlock_protective_stop(&mut self) -> Result<UnlockReply, DashboardError> {
        let reply = self.command("unlock protective stop")?;
        Ok(if reply.starts_with("Protective stop releasing") {
            UnlockReply::Released
        } else if reply.starts_with("Cannot unlock protective stop until 5s") {
            UnlockReply::TooEarly
        } else {
            UnlockReply::Refused(reply)
        })
    }

    /// `load <file.urp>`.
    pub fn load(&mut self, file: &str) -> Result<(), DashboardError> {
        self.expect_prefix(&format!("load {file}"), "Loading program")
            .map(drop)
    }

    /// `play`.
    pub fn play(&mut self) -> Result<(), DashboardError> {
        self.expect_prefix("play", "Starting program").map(drop)
    }

    /// `stop`.
    pub fn stop(&mut self) -> Result<(), DashboardError> {
        self.expect_prefix("stop", "Stopped").map(drop)
    }
}
