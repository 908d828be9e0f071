//! The RTDE handshake: protocol version, controller version, the output recipe and the input
//! recipes, each one request and one reply of the same type within the timeout.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::fields::Series;
use super::wire::{FieldType, FrameBuffer, Packet, PacketType, PayloadReader, TextMessage};
use super::{ControllerVersion, Recipes, RtdeConfig, RtdeError, fields, wire};
use crate::ur::reply::is_timeout;

pub(super) struct Handshake {
    pub(super) stream: TcpStream,
    pub(super) frames: FrameBuffer,
    pub(super) version: ControllerVersion,
    pub(super) output: Vec<(String, FieldType)>,
    pub(super) output_id: u8,
    pub(super) inputs: Vec<(u8, Vec<(String, FieldType)>)>,
}

/// The handshake's connection: one request, one reply of the same type, within `timeout`.
pub(super) struct HandshakeConn {
    pub(super) stream: TcpStream,
    pub(super) frames: FrameBuffer,
    pub(super) timeout: Duration,
}

impl HandshakeConn {
    pub(super) fn open(addr: SocketAddr, cfg: &RtdeConfig) -> Result<Self, RtdeError> {
        let stream = TcpStream::connect_timeout(&addr, cfg.connect_timeout).map_err(|e| {
            RtdeError::Connect {
                addr,
                source: Arc::new(e),
            }
        })?;
        stream
            .set_nodelay(true)
            .map_err(|e| RtdeError::io("set TCP_NODELAY", e))?;
        stream
            .set_write_timeout(Some(cfg.reply_timeout))
            .map_err(|e| RtdeError::io("set write timeout", e))?;
        Ok(HandshakeConn {
            stream,
            frames: FrameBuffer::default(),
            timeout: cfg.reply_timeout,
        })
    }

    /// Sends a `kind` packet and waits for the controller's `kind` reply (text messages in
    /// between are logged).
    pub(super) fn ask(&mut self, kind: PacketType, payload: Vec<u8>) -> Result<Packet, RtdeError> {
        let packet = Packet::new(kind, payload);
        let bytes = packet.encode()?;
        self.stream
            .write_all(&bytes)
            .map_err(|e| RtdeError::io(format!("send '{}'", packet.kind_char()), e))?;
        let deadline = Instant::now() + self.timeout;
        loop {
            if let Some(p) = self.reply(kind)? {
                return Ok(p);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(RtdeError::Timeout {
                    what: format!("'{}' reply", char::from(kind.byte())),
                    after: self.timeout,
                });
            }
            self.read_some(kind, left)?;
        }
    }

    /// The `kind` reply if one has arrived; an error for any other packet but text.
    pub(super) fn reply(&mut self, kind: PacketType) -> Result<Option<Packet>, RtdeError> {
        while let Some(p) = self.frames.pop()? {
            if p.kind == kind.byte() {
                return Ok(Some(p));
            }
            if p.kind == PacketType::TextMessage.byte() {
                log_text(&p);
                continue;
            }
            return Err(RtdeError::UnexpectedPacket {
                expected: char::from(kind.byte()),
                got: p.kind_char(),
            });
        }
        Ok(None)
    }

    /// Reads what arrives within `left` into the frame buffer.
    pub(super) fn read_some(&mut self, kind: PacketType, left: Duration) -> Result<(), RtdeError> {
        let mut buf = [0u8; 4096];
        self.stream
            .set_read_timeout(Some(left))
            .map_err(|e| RtdeError::io("set read timeout", e))?;
        match self.stream.read(&mut buf) {
            Ok(0) => Err(RtdeError::StreamLost {
                reason: format!(
                    "controller closed the connection while we waited for '{}'",
                    char::from(kind.byte())
                ),
            }),
            Ok(n) => {
                self.frames.push(&buf[..n]);
                Ok(())
            }
            Err(e) if is_timeout(&e) => Ok(()),
            Err(e) => Err(RtdeError::io("read handshake reply", e)),
        }
    }

    /// Requests protocol 2 and the controller's version.
    pub(super) fn version(&mut self) -> Result<ControllerVersion, RtdeError> {
        let reply = self.ask(
            PacketType::RequestProtocolVersion,
            wire::PROTOCOL_VERSION.to_be_bytes().to_vec(),
        )?;
        if PayloadReader::new(&reply).u8("accepted")? != 1 {
            return Err(RtdeError::ProtocolVersionRefused {
                version: wire::PROTOCOL_VERSION,
            });
        }
        let reply = self.ask(PacketType::GetUrcontrolVersion, Vec::new())?;
        let mut r = PayloadReader::new(&reply);
        let version = ControllerVersion {
            major: r.u32("major")?,
            minor: r.u32("minor")?,
            bugfix: r.u32("bugfix")?,
            build: r.u32("build")?,
        };
        r.finish("the controller version")?;
        Ok(version)
    }
}

pub(super) fn log_text(p: &Packet) {
    match TextMessage::decode(p) {
        Ok(m) if m.level <= 1 => {
            tracing::error!(source = %m.source, level = m.level, "controller: {}", m.message)
        }
        Ok(m) => tracing::info!(source = %m.source, level = m.level, "controller: {}", m.message),
        Err(e) => tracing::warn!("unreadable text message: {e}"),
    }
}

/// Matches a setup reply's types against the names asked for.
pub(super) fn parse_setup_reply(
    recipe: &'static str,
    names: &[String],
    reply: &Packet,
    expected: impl Fn(&str) -> Option<FieldType>,
) -> Result<(u8, Vec<(String, FieldType)>), RtdeError> {
    let mut r = PayloadReader::new(reply);
    let id = r.u8("recipe id")?;
    let types = r.rest_string();
    let got = fields::recipe_names(&types);
    if got.len() != names.len() {
        return Err(RtdeError::RecipeRejected {
            recipe,
            detail: format!(
                "asked for {} fields, the reply lists {} types ({types:?})",
                names.len(),
                got.len()
            ),
        });
    }
    let mut fields = Vec::with_capacity(names.len());
    for (name, ty) in names.iter().zip(got) {
        match ty {
            "NOT_FOUND" => {
                return Err(RtdeError::FieldNotFound {
                    recipe,
                    field: name.clone(),
                });
            }
            "IN_USE" => {
                return Err(RtdeError::FieldInUse {
                    field: name.clone(),
                });
            }
            _ => {}
        }
        let parsed = FieldType::parse(ty).ok_or_else(|| RtdeError::Malformed {
            packet: reply.kind_char(),
            what: format!("unknown type {ty:?} for `{name}`"),
        })?;
        if let Some(want) = expected(name)
            && want != parsed
        {
            return Err(RtdeError::TypeMismatch {
                field: name.clone(),
                expected: want.name(),
                got: ty.to_owned(),
            });
        }
        fields.push((name.clone(), parsed));
    }
    if id == 0 {
        return Err(RtdeError::RecipeRejected {
            recipe,
            detail: "the controller returned recipe id 0".into(),
        });
    }
    Ok((id, fields))
}

pub(super) fn handshake(
    addr: SocketAddr,
    cfg: &RtdeConfig,
    recipes: &Recipes,
) -> Result<Handshake, RtdeError> {
    let mut session = HandshakeConn::open(addr, cfg)?;
    let version = session.version()?;
    let series = Series::of(&version);
    if cfg.frequency_hz > series.max_frequency_hz() {
        return Err(RtdeError::FrequencyTooHigh {
            asked: cfg.frequency_hz,
            series,
            max: series.max_frequency_hz(),
        });
    }

    let mut payload = cfg.frequency_hz.to_be_bytes().to_vec();
    payload.extend_from_slice(recipes.outputs.join(",").as_bytes());
    let reply = session.ask(PacketType::SetupOutputs, payload)?;
    let (output_id, output) = parse_setup_reply("output", &recipes.outputs, &reply, |n| {
        fields::output_field_type(n, series)
    })?;
    let mut inputs = Vec::with_capacity(recipes.inputs.len());
    for names in &recipes.inputs {
        let reply = session.ask(PacketType::SetupInputs, names.join(",").into_bytes())?;
        inputs.push(parse_setup_reply("input", names, &reply, |n| {
            fields::input_field_type(n, series)
        })?);
    }

    let reply = session.ask(PacketType::Start, Vec::new())?;
    if PayloadReader::new(&reply).u8("accepted")? != 1 {
        return Err(RtdeError::Refused {
            what: "start streaming",
        });
    }
    Ok(Handshake {
        stream: session.stream,
        frames: session.frames,
        version,
        output,
        output_id,
        inputs,
    })
}
