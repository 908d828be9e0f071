//! RTDE client (docs/ROBOT.md §2): protocol-v2 handshake and version check, one output recipe
//! streamed by the controller, any number of input recipes, start/pause, and reconnection.
//!
//! Std TCP and one reader thread per connection. The reader keeps only the newest output
//! package (as UR's Python client does: stale packages are of no use to a 1–2 Hz RL loop) and
//! turns a silent stream into [`RtdeError::Timeout`] after [`RtdeConfig::stale_after`].
//!
//! ```no_run
//! use robot_worker::ur::rtde::{Recipes, RtdeClient, RtdeConfig};
//! # fn main() -> Result<(), robot_worker::ur::rtde::RtdeError> {
//! let recipes = Recipes {
//!     outputs: vec!["timestamp".into(), "actual_TCP_pose".into()],
//!     inputs: vec![vec!["input_int_register_24".into()]],
//! };
//! let addr = "192.168.1.102:30004".parse().expect("literal address");
//! let client = RtdeClient::connect(addr, RtdeConfig::default(), recipes)?;
//! let sample = client.next_sample(0)?;
//! println!("pose {:?}", sample.get("actual_TCP_pose"));
//! # Ok(()) }
//! ```

pub mod fields;
mod handshake;
mod reader;
pub mod wire;

use std::io::{self, Write};
use std::net::{Shutdown, SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use self::handshake::{Handshake, handshake};
use self::reader::reader_loop;
use fields::Series;
use wire::{FieldType, Packet, PacketType, Value};

/// Everything that can go wrong talking RTDE.
#[derive(Debug, Clone, thiserror::Error)]
pub enum RtdeError {
    /// No TCP connection: check the robot's address, that it is on, and the network.
    #[error("rtde({addr}): cannot connect: {source}")]
    Connect {
        addr: SocketAddr,
        #[source]
        source: Arc<io::Error>,
    },
    /// A read or write failed on an open connection: reconnect.
    #[error("rtde: {what}: {source}")]
    Io {
        what: String,
        #[source]
        source: Arc<io::Error>,
    },
    /// The controller did not answer or stopped streaming in time (hung or overloaded):
    /// reconnect, and stop the episode if it persists.
    #[error("rtde: no {what} within {after:?}")]
    Timeout { what: String, after: Duration },
    /// The controller refused protocol version 2 (CB3 older than 3.2.19171): update it.
    #[error("rtde: the controller refused protocol version {version}: update the controller")]
    ProtocolVersionRefused { version: u16 },
    /// The output frequency asked for is above the controller's clock: lower it.
    #[error(
        "rtde: frequency {asked} Hz is above this {series:?} controller's {max} Hz: set the \
         RTDE frequency to at most {max}"
    )]
    FrequencyTooHigh {
        asked: f64,
        series: Series,
        max: f64,
    },
    /// A recipe names a field this controller does not know (misspelt, or too old a
    /// firmware): fix the recipe.
    #[error("rtde: {recipe} field `{field}` is NOT_FOUND on this controller")]
    FieldNotFound { recipe: &'static str, field: String },
    /// An input register is owned by another RTDE client or a fieldbus: use registers
    /// 24–47, or stop the other client.
    #[error("rtde: input field `{field}` is IN_USE by another client or a fieldbus")]
    FieldInUse { field: String },
    /// The controller reports another type than the one this crate expects: firmware
    /// mismatch, check the field.
    #[error("rtde: field `{field}` has type {got}, expected {expected}")]
    TypeMismatch {
        field: String,
        expected: &'static str,
        got: String,
    },
    /// A setup reply that cannot be matched to the request.
    #[error("rtde: the {recipe} recipe was rejected: {detail}")]
    RecipeRejected {
        recipe: &'static str,
        detail: String,
    },
    /// Bytes that do not parse as the protocol says: report it, reconnect.
    #[error("rtde: malformed '{packet}' package: {what}")]
    Malformed { packet: char, what: String },
    /// A reply of the wrong type during the handshake.
    #[error("rtde: expected a '{expected}' reply, got '{got}'")]
    UnexpectedPacket { expected: char, got: char },
    /// A request too large for the u16 size field: shorten the recipe.
    #[error("rtde: a {size}-byte package exceeds the 65535-byte frame")]
    PacketTooLarge { size: usize },
    /// The controller answered `accepted = 0` to start or pause.
    #[error("rtde: the controller refused to {what}")]
    Refused { what: &'static str },
    /// The connection ended (controller stopped, cable, or fault injected): reconnect.
    #[error("rtde: stream lost: {reason}")]
    StreamLost { reason: String },
    /// Values handed to [`RtdeClient::send_inputs`] that do not fit the recipe: a bug in the
    /// caller.
    #[error("rtde: input recipe {recipe}: {detail}")]
    BadInputs { recipe: usize, detail: String },
    /// The output recipe lacks a field the caller asked for: add it to the recipe.
    #[error("rtde: field `{field}` is not in the output recipe")]
    FieldMissing { field: String },
    /// A field holds a value outside its documented range: firmware mismatch or a fault.
    #[error("rtde: field `{field}` = {value} is outside its documented range")]
    OutOfRange { field: &'static str, value: String },
    /// Every reconnection attempt failed: the robot is gone; ask a human.
    #[error("rtde({addr}): reconnection failed after {attempts} attempts: {last}")]
    ReconnectFailed {
        addr: SocketAddr,
        attempts: u32,
        last: Box<RtdeError>,
    },
}

impl RtdeError {
    fn io(what: impl Into<String>, e: io::Error) -> Self {
        RtdeError::Io {
            what: what.into(),
            source: Arc::new(e),
        }
    }

    /// Errors that a new connection cannot fix (the recipe or the firmware must change).
    /// `IN_USE` is not one: right after a drop the controller may still hold our old
    /// session's registers, so reconnection retries it.
    pub fn is_configuration(&self) -> bool {
        matches!(
            self,
            RtdeError::ProtocolVersionRefused { .. }
                | RtdeError::FrequencyTooHigh { .. }
                | RtdeError::FieldNotFound { .. }
                | RtdeError::TypeMismatch { .. }
                | RtdeError::RecipeRejected { .. }
                | RtdeError::PacketTooLarge { .. }
        )
    }
}

/// Timing and retry settings.
#[derive(Clone, Debug, PartialEq)]
pub struct RtdeConfig {
    /// Output frequency asked for, Hz (CB3 at most 125, e-Series 500).
    pub frequency_hz: f64,
    /// TCP connect timeout.
    pub connect_timeout: Duration,
    /// How long a handshake reply may take.
    pub reply_timeout: Duration,
    /// A stream silent for this long counts as hung.
    pub stale_after: Duration,
    /// Connection attempts made by [`RtdeClient::reconnect`].
    pub reconnect_attempts: u32,
    /// Wait before reconnection attempt n is n × this.
    pub reconnect_backoff: Duration,
}

impl Default for RtdeConfig {
    fn default() -> Self {
        RtdeConfig {
            frequency_hz: 125.0,
            connect_timeout: Duration::from_secs(2),
            reply_timeout: Duration::from_secs(2),
            stale_after: Duration::from_millis(500),
            reconnect_attempts: 5,
            reconnect_backoff: Duration::from_millis(200),
        }
    }
}

/// The field names of the output recipe and of each input recipe.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Recipes {
    /// Output (robot → us) fields, in package order.
    pub outputs: Vec<String>,
    /// Input (us → robot) recipes, each with its own id on the controller.
    pub inputs: Vec<Vec<String>>,
}

/// The controller's software version (`v` reply).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ControllerVersion {
    pub major: u32,
    pub minor: u32,
    pub bugfix: u32,
    pub build: u32,
}

impl ControllerVersion {
    /// e-Series (5.x) and later; CB3 is 3.x.
    pub fn is_e_series(&self) -> bool {
        self.major >= 5
    }
}

impl std::fmt::Display for ControllerVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}.{}.{}.{}",
            self.major, self.minor, self.bugfix, self.build
        )
    }
}

/// One output package with its recipe.
#[derive(Clone, Debug)]
pub struct Sample {
    recipe: Arc<Vec<(String, FieldType)>>,
    /// The values in recipe order.
    pub values: Vec<Value>,
    /// When the package arrived.
    pub received: Instant,
    /// Packages received on this connection so far (this one included).
    pub count: u64,
}

impl Sample {
    /// The value of a named field.
    pub fn get(&self, field: &str) -> Option<Value> {
        self.recipe
            .iter()
            .position(|(n, _)| n == field)
            .and_then(|i| self.values.get(i).copied())
    }

    /// The value of a named field, or [`RtdeError::FieldMissing`].
    pub fn require(&self, field: &str) -> Result<Value, RtdeError> {
        self.get(field).ok_or_else(|| RtdeError::FieldMissing {
            field: field.to_owned(),
        })
    }
}

#[derive(Default)]
struct Inbox {
    latest: Option<Sample>,
    count: u64,
    fault: Option<RtdeError>,
    start_ack: Option<bool>,
    pause_ack: Option<bool>,
}

struct Shared {
    inbox: Mutex<Inbox>,
    changed: Condvar,
    streaming: AtomicBool,
    stop: AtomicBool,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Inbox> {
        // A panicking reader thread must not take the client down with it.
        self.inbox.lock().unwrap_or_else(|e| e.into_inner())
    }
}

struct InputRecipe {
    id: u8,
    fields: Vec<(String, FieldType)>,
    last: Option<Vec<Value>>,
}

struct InputChannel {
    writer: TcpStream,
    recipes: Vec<InputRecipe>,
}

/// Sends input packages; cheap to clone and usable from another thread (the watchdog
/// heartbeat), also across reconnections.
#[derive(Clone)]
pub struct InputSender {
    channel: Arc<Mutex<InputChannel>>,
}

impl InputSender {
    fn lock(&self) -> MutexGuard<'_, InputChannel> {
        self.channel.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Sends the values of input recipe `recipe` (its index in [`Recipes::inputs`]). The
    /// controller keeps them until they are overwritten.
    pub fn send(&self, recipe: usize, values: &[Value]) -> Result<(), RtdeError> {
        let mut ch = self.lock();
        let r = ch.recipes.get(recipe).ok_or_else(|| RtdeError::BadInputs {
            recipe,
            detail: "no such input recipe".into(),
        })?;
        if r.fields.len() != values.len() {
            return Err(RtdeError::BadInputs {
                recipe,
                detail: format!("{} values for {} fields", values.len(), r.fields.len()),
            });
        }
        for ((name, ty), v) in r.fields.iter().zip(values) {
            if v.field_type() != *ty {
                return Err(RtdeError::BadInputs {
                    recipe,
                    detail: format!("`{name}` is {} but got {:?}", ty.name(), v),
                });
            }
        }
        let mut payload = vec![r.id];
        values.iter().for_each(|v| v.encode(&mut payload));
        let bytes = Packet::new(PacketType::DataPackage, payload).encode()?;
        ch.recipes[recipe].last = Some(values.to_vec());
        ch.writer
            .write_all(&bytes)
            .map_err(|e| RtdeError::io("send input package", e))
    }

    fn write_raw(&self, kind: PacketType) -> Result<(), RtdeError> {
        let bytes = Packet::new(kind, Vec::new()).encode()?;
        self.lock()
            .writer
            .write_all(&bytes)
            .map_err(|e| RtdeError::io(format!("send '{}'", char::from(kind.byte())), e))
    }
}

struct Session {
    stream: TcpStream,
    shared: Arc<Shared>,
    reader: Option<JoinHandle<()>>,
}

impl Session {
    fn close(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        // Unblocks the reader at once; an error only means the socket is already gone.
        let _ = self.stream.shutdown(Shutdown::Both);
        if let Some(h) = self.reader.take()
            && h.join().is_err()
        {
            tracing::error!("rtde reader thread panicked");
        }
    }
}

/// An RTDE connection that streams outputs and accepts inputs.
pub struct RtdeClient {
    addr: SocketAddr,
    cfg: RtdeConfig,
    recipes: Recipes,
    version: ControllerVersion,
    session: Session,
    inputs: InputSender,
}

/// [`open_session`], retried while an input field is `IN_USE`: a controller frees a closed
/// session's registers only once it notices the close (a worker restarted at once, or a
/// check followed by the run), so `IN_USE` is final only after the reconnect attempts.
fn open_session_when_free(
    addr: SocketAddr,
    cfg: &RtdeConfig,
    recipes: &Recipes,
) -> Result<(Session, Handshake), RtdeError> {
    let mut attempt = 0;
    loop {
        match open_session(addr, cfg, recipes) {
            Err(RtdeError::FieldInUse { field }) if attempt < cfg.reconnect_attempts => {
                attempt += 1;
                tracing::info!(%field, attempt, "rtde: an input is still IN_USE: retrying");
                thread::sleep(cfg.reconnect_backoff * attempt);
            }
            other => return other,
        }
    }
}

fn open_session(
    addr: SocketAddr,
    cfg: &RtdeConfig,
    recipes: &Recipes,
) -> Result<(Session, Handshake), RtdeError> {
    let mut hs = handshake(addr, cfg, recipes)?;
    let shared = Arc::new(Shared {
        inbox: Mutex::new(Inbox::default()),
        changed: Condvar::new(),
        streaming: AtomicBool::new(true),
        stop: AtomicBool::new(false),
    });
    let read_half = hs
        .stream
        .try_clone()
        .map_err(|e| RtdeError::io("clone the socket for the reader", e))?;
    let recipe = Arc::new(hs.output.clone());
    let (sh, id, stale) = (Arc::clone(&shared), hs.output_id, cfg.stale_after);
    // Output packages may have arrived in the same read as the start reply.
    let frames = std::mem::take(&mut hs.frames);
    let reader = thread::Builder::new()
        .name("rtde-reader".into())
        .spawn(move || reader_loop(read_half, frames, sh, recipe, id, stale))
        .map_err(|e| RtdeError::io("spawn the reader thread", e))?;
    let stream = hs
        .stream
        .try_clone()
        .map_err(|e| RtdeError::io("clone the socket", e))?;
    Ok((
        Session {
            stream,
            shared,
            reader: Some(reader),
        },
        hs,
    ))
}

impl RtdeClient {
    /// Connects, checks the protocol version, sets up the recipes and starts streaming.
    pub fn connect(addr: SocketAddr, cfg: RtdeConfig, recipes: Recipes) -> Result<Self, RtdeError> {
        let (session, mut hs) = open_session_when_free(addr, &cfg, &recipes)?;
        let writer = hs
            .stream
            .try_clone()
            .map_err(|e| RtdeError::io("clone the socket for writing", e))?;
        let input_recipes = std::mem::take(&mut hs.inputs)
            .into_iter()
            .map(|(id, fields)| InputRecipe {
                id,
                fields,
                last: None,
            })
            .collect();
        tracing::info!(%addr, version = %hs.version, "rtde connected");
        Ok(RtdeClient {
            addr,
            cfg,
            recipes,
            version: hs.version,
            session,
            inputs: InputSender {
                channel: Arc::new(Mutex::new(InputChannel {
                    writer,
                    recipes: input_recipes,
                })),
            },
        })
    }

    /// The controller's version, read during the handshake.
    pub fn controller_version(&self) -> ControllerVersion {
        self.version
    }

    /// The address this client talks to.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// A handle that sends input packages, valid across reconnections.
    pub fn input_sender(&self) -> InputSender {
        self.inputs.clone()
    }

    /// Sends input recipe `recipe`'s values (see [`InputSender::send`]).
    pub fn send_inputs(&self, recipe: usize, values: &[Value]) -> Result<(), RtdeError> {
        self.inputs.send(recipe, values)
    }

    /// The newest output package, failing if the stream broke or went silent.
    pub fn latest(&self) -> Result<Sample, RtdeError> {
        let inbox = self.session.shared.lock();
        if let Some(f) = &inbox.fault {
            return Err(f.clone());
        }
        match &inbox.latest {
            Some(s) if s.received.elapsed() <= self.cfg.stale_after => Ok(s.clone()),
            _ => Err(RtdeError::Timeout {
                what: "fresh output package".into(),
                after: self.cfg.stale_after,
            }),
        }
    }

    /// Waits for a package newer than number `after` (0: any), at most `stale_after`.
    pub fn next_sample(&self, after: u64) -> Result<Sample, RtdeError> {
        self.wait_inbox(self.cfg.stale_after, "output package", |inbox| {
            // A fault wins over a package that came before it.
            if let Some(f) = &inbox.fault {
                return Some(Err(f.clone()));
            }
            let s = inbox.latest.as_ref().filter(|s| s.count > after)?;
            Some(Ok(s.clone()))
        })
    }

    /// Waits for the controller's reply that `pick` takes from the inbox.
    fn wait_ack(
        &self,
        pick: fn(&mut Inbox) -> Option<bool>,
        what: &'static str,
    ) -> Result<(), RtdeError> {
        self.wait_inbox(
            self.cfg.reply_timeout,
            &format!("reply to {what}"),
            |inbox| pick(inbox).map(|ok| ok.then_some(()).ok_or(RtdeError::Refused { what })),
        )
    }

    /// Waits on the reader's inbox until `ready` has an answer, the reader reports a fault, or
    /// `timeout` passes (a timeout waiting for `what`).
    fn wait_inbox<T>(
        &self,
        timeout: Duration,
        what: &str,
        mut ready: impl FnMut(&mut Inbox) -> Option<Result<T, RtdeError>>,
    ) -> Result<T, RtdeError> {
        let deadline = Instant::now() + timeout;
        let shared = &self.session.shared;
        let mut inbox = shared.lock();
        loop {
            if let Some(answer) = ready(&mut inbox) {
                return answer;
            }
            if let Some(f) = &inbox.fault {
                return Err(f.clone());
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(RtdeError::Timeout {
                    what: what.into(),
                    after: timeout,
                });
            }
            inbox = shared
                .changed
                .wait_timeout(inbox, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// Pauses the output stream (`P`).
    pub fn pause(&self) -> Result<(), RtdeError> {
        self.session.shared.streaming.store(false, Ordering::SeqCst);
        self.session.shared.lock().pause_ack = None;
        self.inputs.write_raw(PacketType::Pause)?;
        self.wait_ack(|i| i.pause_ack.take(), "pause streaming")
    }

    /// Resumes the output stream after [`RtdeClient::pause`] (`S`).
    pub fn resume(&self) -> Result<(), RtdeError> {
        self.session.shared.lock().start_ack = None;
        self.inputs.write_raw(PacketType::Start)?;
        self.wait_ack(|i| i.start_ack.take(), "start streaming")?;
        self.session.shared.streaming.store(true, Ordering::SeqCst);
        Ok(())
    }

    /// Drops the connection and connects again with the same recipes, up to
    /// [`RtdeConfig::reconnect_attempts`] times; the last input values are sent again.
    pub fn reconnect(&mut self) -> Result<(), RtdeError> {
        self.session.close();
        let mut last = None;
        for attempt in 1..=self.cfg.reconnect_attempts {
            thread::sleep(self.cfg.reconnect_backoff * attempt);
            match open_session(self.addr, &self.cfg, &self.recipes) {
                Ok((session, hs)) => {
                    let writer = hs
                        .stream
                        .try_clone()
                        .map_err(|e| RtdeError::io("clone the socket for writing", e))?;
                    self.session = session;
                    self.version = hs.version;
                    let resend = {
                        let mut ch = self.inputs.lock();
                        ch.writer = writer;
                        for (r, (id, fields)) in ch.recipes.iter_mut().zip(hs.inputs) {
                            r.id = id;
                            r.fields = fields;
                        }
                        ch.recipes
                            .iter()
                            .enumerate()
                            .filter_map(|(i, r)| r.last.clone().map(|v| (i, v)))
                            .collect::<Vec<_>>()
                    };
                    for (i, values) in resend {
                        self.inputs.send(i, &values)?;
                    }
                    tracing::info!(addr = %self.addr, attempt, "rtde reconnected");
                    return Ok(());
                }
                Err(e) if e.is_configuration() => return Err(e),
                Err(e) => {
                    tracing::warn!(addr = %self.addr, attempt, "rtde reconnection failed: {e}");
                    last = Some(e);
                }
            }
        }
        Err(RtdeError::ReconnectFailed {
            addr: self.addr,
            attempts: self.cfg.reconnect_attempts,
            last: Box::new(last.unwrap_or(RtdeError::StreamLost {
                reason: "no attempt was made (reconnect_attempts = 0)".into(),
            })),
        })
    }
}

impl Drop for RtdeClient {
    fn drop(&mut self) {
        self.session.close();
    }
}
