//! RTDE wire format (docs/ROBOT.md §2.1): the 3-byte header (`u16 size` counting the header,
//! `u8 type`), the payload layouts of protocol version 2, the field types and their big-endian
//! encodings. Shared by the client and the fake UR5 so that both read the same table.

use super::RtdeError;

/// The RTDE protocol version this crate speaks.
pub const PROTOCOL_VERSION: u16 = 2;

/// Bytes in a packet header: `u16 size` + `u8 type`.
pub const HEADER_LEN: usize = 3;

/// The package types, by their ASCII letter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PacketType {
    /// `V`: request protocol version.
    RequestProtocolVersion,
    /// `v`: get URControl version.
    GetUrcontrolVersion,
    /// `M`: text message.
    TextMessage,
    /// `U`: data package (inputs or outputs).
    DataPackage,
    /// `O`: set up the output recipe.
    SetupOutputs,
    /// `I`: set up an input recipe.
    SetupInputs,
    /// `S`: start streaming.
    Start,
    /// `P`: pause streaming.
    Pause,
}

impl PacketType {
    /// The ASCII letter on the wire.
    pub fn byte(self) -> u8 {
        match self {
            PacketType::RequestProtocolVersion => b'V',
            PacketType::GetUrcontrolVersion => b'v',
            PacketType::TextMessage => b'M',
            PacketType::DataPackage => b'U',
            PacketType::SetupOutputs => b'O',
            PacketType::SetupInputs => b'I',
            PacketType::Start => b'S',
            PacketType::Pause => b'P',
        }
    }

    /// The type for a wire letter, `None` for letters RTDE does not define.
    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b {
            b'V' => PacketType::RequestProtocolVersion,
            b'v' => PacketType::GetUrcontrolVersion,
            b'M' => PacketType::TextMessage,
            b'U' => PacketType::DataPackage,
            b'O' => PacketType::SetupOutputs,
            b'I' => PacketType::SetupInputs,
            b'S' => PacketType::Start,
            b'P' => PacketType::Pause,
            _ => return None,
        })
    }
}

/// One packet: its type letter and payload (the header removed).
#[derive(Clone, Debug, PartialEq)]
pub struct Packet {
    /// The raw type byte (see [`PacketType::from_byte`]).
    pub kind: u8,
    /// The payload after the header.
    pub payload: Vec<u8>,
}

impl Packet {
    /// A packet of a known type.
    pub fn new(kind: PacketType, payload: Vec<u8>) -> Self {
        Packet {
            kind: kind.byte(),
            payload,
        }
    }

    /// Header + payload, ready to write.
    pub fn encode(&self) -> Result<Vec<u8>, RtdeError> {
        let size = HEADER_LEN + self.payload.len();
        let size16 = u16::try_from(size).map_err(|_| RtdeError::PacketTooLarge { size })?;
        let mut out = Vec::with_capacity(size);
        out.extend_from_slice(&size16.to_be_bytes());
        out.push(self.kind);
        out.extend_from_slice(&self.payload);
        Ok(out)
    }

    /// The payload's type letter as a printable character, for messages.
    pub fn kind_char(&self) -> char {
        char::from(self.kind)
    }
}

/// Splits a byte stream into packets: a stream can hold several packets or part of one.
#[derive(Debug, Default)]
pub struct FrameBuffer {
    buf: Vec<u8>,
}

impl FrameBuffer {
    /// Appends bytes read from the socket.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next complete packet, if one has fully arrived.
    pub fn pop(&mut self) -> Result<Option<Packet>, RtdeError> {
        if self.buf.len() < HEADER_LEN {
            return Ok(None);
        }
        let size = usize::from(u16::from_be_bytes([self.buf[0], self.buf[1]]));
        if size < HEADER_LEN {
            return Err(RtdeError::Malformed {
                packet: char::from(self.buf[2]),
                what: format!("header size {size} is smaller than the header itself"),
            });
        }
        if self.buf.len() < size {
            return Ok(None);
        }
        let kind = self.buf[2];
        let payload = self.buf[HEADER_LEN..size].to_vec();
        self.buf.drain(..size);
        Ok(Some(Packet { kind, payload }))
    }
}

/// Reads big-endian values out of a payload; every error names the packet and the field.
#[derive(Debug)]
pub struct PayloadReader<'a> {
    bytes: &'a [u8],
    pos: usize,
    packet: char,
}

impl<'a> PayloadReader<'a> {
    /// A reader over `packet`'s payload.
    pub fn new(packet: &'a Packet) -> Self {
        PayloadReader {
            bytes: &packet.payload,
            pos: 0,
            packet: packet.kind_char(),
        }
    }

    fn take<const N: usize>(&mut self, field: &str) -> Result<[u8; N], RtdeError> {
        let end = self.pos + N;
        let slice = self
            .bytes
            .get(self.pos..end)
            .ok_or_else(|| RtdeError::Malformed {
                packet: self.packet,
                what: format!(
                    "payload ends after {} bytes while reading `{field}` ({N} bytes)",
                    self.bytes.len()
                ),
            })?;
        let mut out = [0u8; N];
        out.copy_from_slice(slice);
        self.pos = end;
        Ok(out)
    }

    /// One byte.
    pub fn u8(&mut self, field: &str) -> Result<u8, RtdeError> {
        Ok(self.take::<1>(field)?[0])
    }
    /// Big-endian u16.
    pub fn u16(&mut self, field: &str) -> Result<u16, RtdeError> {
        Ok(u16::from_be_bytes(self.take(field)?))
    }
    /// Big-endian u32.
    pub fn u32(&mut self, field: &str) -> Result<u32, RtdeError> {
        Ok(u32::from_be_bytes(self.take(field)?))
    }
    /// Big-endian i32.
    pub fn i32(&mut self, field: &str) -> Result<i32, RtdeError> {
        Ok(i32::from_be_bytes(self.take(field)?))
    }
    /// Big-endian u64.
    pub fn u64(&mut self, field: &str) -> Result<u64, RtdeError> {
        Ok(u64::from_be_bytes(self.take(field)?))
    }
    /// Big-endian IEEE-754 double.
    pub fn f64(&mut self, field: &str) -> Result<f64, RtdeError> {
        Ok(f64::from_be_bytes(self.take(field)?))
    }

    /// `len` bytes as text (a length-prefixed string of a text message).
    pub fn string(&mut self, len: usize, field: &str) -> Result<String, RtdeError> {
        let end = self.pos + len;
        let slice = self
            .bytes
            .get(self.pos..end)
            .ok_or_else(|| RtdeError::Malformed {
                packet: self.packet,
                what: format!("payload ends inside `{field}` ({len} bytes announced)"),
            })?;
        self.pos = end;
        Ok(String::from_utf8_lossy(slice).into_owned())
    }

    /// Everything not read yet, as text.
    pub fn rest_string(&mut self) -> String {
        let s = String::from_utf8_lossy(&self.bytes[self.pos..]).into_owned();
        self.pos = self.bytes.len();
        s
    }

    /// Fails when bytes are left over: a recipe that disagrees with the data.
    pub fn finish(&self, what: &str) -> Result<(), RtdeError> {
        if self.pos == self.bytes.len() {
            Ok(())
        } else {
            Err(RtdeError::Malformed {
                packet: self.packet,
                what: format!(
                    "{} bytes left over after {what}",
                    self.bytes.len() - self.pos
                ),
            })
        }
    }
}

/// The RTDE field types and their wire sizes (docs/ROBOT.md §2.3).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FieldType {
    Bool,
    Uint8,
    Uint32,
    Int32,
    Uint64,
    Double,
    Vector3d,
    Vector6d,
    Vector6Int32,
    Vector6Uint32,
}

impl FieldType {
    const ALL: [FieldType; 10] = [
        FieldType::Bool,
        FieldType::Uint8,
        FieldType::Uint32,
        FieldType::Int32,
        FieldType::Uint64,
        FieldType::Double,
        FieldType::Vector3d,
        FieldType::Vector6d,
        FieldType::Vector6Int32,
        FieldType::Vector6Uint32,
    ];

    /// The type string used in setup replies.
    pub fn name(self) -> &'static str {
        match self {
            FieldType::Bool => "BOOL",
            FieldType::Uint8 => "UINT8",
            FieldType::Uint32 => "UINT32",
            FieldType::Int32 => "INT32",
            FieldType::Uint64 => "UINT64",
            FieldType::Double => "DOUBLE",
            FieldType::Vector3d => "VECTOR3D",
            FieldType::Vector6d => "VECTOR6D",
            FieldType::Vector6Int32 => "VECTOR6INT32",
            FieldType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// The type for a setup-reply string.
    pub fn parse(s: &str) -> Option<Self> {
        FieldType::ALL.into_iter().find(|t| t.name() == s)
    }

    /// Bytes on the wire.
    pub fn size(self) -> usize {
        match self {
            FieldType::Bool | FieldType::Uint8 => 1,
            FieldType::Uint32 | FieldType::Int32 => 4,
            FieldType::Uint64 | FieldType::Double => 8,
            FieldType::Vector3d => 24,
            FieldType::Vector6d => 48,
            FieldType::Vector6Int32 | FieldType::Vector6Uint32 => 24,
        }
    }
}

/// One field's value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Value {
    Bool(bool),
    Uint8(u8),
    Uint32(u32),
    Int32(i32),
    Uint64(u64),
    Double(f64),
    Vector3d([f64; 3]),
    Vector6d([f64; 6]),
    Vector6Int32([i32; 6]),
    Vector6Uint32([u32; 6]),
}

impl Value {
    /// This value's wire type.
    pub fn field_type(&self) -> FieldType {
        match self {
            Value::Bool(_) => FieldType::Bool,
            Value::Uint8(_) => FieldType::Uint8,
            Value::Uint32(_) => FieldType::Uint32,
            Value::Int32(_) => FieldType::Int32,
            Value::Uint64(_) => FieldType::Uint64,
            Value::Double(_) => FieldType::Double,
            Value::Vector3d(_) => FieldType::Vector3d,
            Value::Vector6d(_) => FieldType::Vector6d,
            Value::Vector6Int32(_) => FieldType::Vector6Int32,
            Value::Vector6Uint32(_) => FieldType::Vector6Uint32,
        }
    }

    /// The all-zero value of a type (a register nobody wrote yet).
    pub fn zero(ty: FieldType) -> Self {
        match ty {
            FieldType::Bool => Value::Bool(false),
            FieldType::Uint8 => Value::Uint8(0),
            FieldType::Uint32 => Value::Uint32(0),
            FieldType::Int32 => Value::Int32(0),
            FieldType::Uint64 => Value::Uint64(0),
            FieldType::Double => Value::Double(0.0),
            FieldType::Vector3d => Value::Vector3d([0.0; 3]),
            FieldType::Vector6d => Value::Vector6d([0.0; 6]),
            FieldType::Vector6Int32 => Value::Vector6Int32([0; 6]),
            FieldType::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
        }
    }

    /// Appends the big-endian encoding.
    pub fn encode(&self, out: &mut Vec<u8>) {
        match self {
            Value::Bool(b) => out.push(u8::from(*b)),
            Value::Uint8(v) => out.push(*v),
            Value::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Vector3d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Int32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Uint32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
        }
    }

    /// Reads one value of type `ty` for the field `field`.
    pub fn decode(
        ty: FieldType,
        r: &mut PayloadReader<'_>,
        field: &str,
    ) -> Result<Value, RtdeError> {
        Ok(match ty {
            FieldType::Bool => match r.u8(field)? {
                0 => Value::Bool(false),
                1 => Value::Bool(true),
                other => {
                    return Err(RtdeError::Malformed {
                        packet: r.packet,
                        what: format!("`{field}` is a BOOL but holds {other}"),
                    });
                }
            },
            FieldType::Uint8 => Value::Uint8(r.u8(field)?),
            FieldType::Uint32 => Value::Uint32(r.u32(field)?),
            FieldType::Int32 => Value::Int32(r.i32(field)?),
            FieldType::Uint64 => Value::Uint64(r.u64(field)?),
            FieldType::Double => Value::Double(r.f64(field)?),
            FieldType::Vector3d => {
                let mut v = [0.0; 3];
                for x in &mut v {
                    *x = r.f64(field)?;
                }
                Value::Vector3d(v)
            }
            FieldType::Vector6d => {
                let mut v = [0.0; 6];
                for x in &mut v {
                    *x = r.f64(field)?;
                }
                Value::Vector6d(v)
            }
            FieldType::Vector6Int32 => {
                let mut v = [0; 6];
                for x in &mut v {
                    *x = r.i32(field)?;
                }
                Value::Vector6Int32(v)
            }
            FieldType::Vector6Uint32 => {
                let mut v = [0; 6];
                for x in &mut v {
                    *x = r.u32(field)?;
                }
                Value::Vector6Uint32(v)
            }
        })
    }
}

/// Payload of a v2 text message: `u8 len, msg, u8 len, source, u8 level`.
pub fn encode_text_message(message: &str, source: &str, level: u8) -> Vec<u8> {
    let clip = |s: &str| -> Vec<u8> { s.bytes().take(usize::from(u8::MAX)).collect() };
    let (m, s) = (clip(message), clip(source));
    let mut out = Vec::with_capacity(m.len() + s.len() + 3);
    out.push(u8::try_from(m.len()).unwrap_or(u8::MAX));
    out.extend_from_slice(&m);
    out.push(u8::try_from(s.len()).unwrap_or(u8::MAX));
    out.extend_from_slice(&s);
    out.push(level);
    out
}

/// A text message from the controller.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TextMessage {
    /// The message text.
    pub message: String,
    /// Who sent it.
    pub source: String,
    /// 0 exception, 1 error, 2 warning, 3 info.
    pub level: u8,
}

impl TextMessage {
    /// Parses a v2 text-message payload.
    pub fn decode(packet: &Packet) -> Result<Self, RtdeError> {
        let mut r = PayloadReader::new(packet);
        let mlen = usize::from(r.u8("message length")?);
        let message = r.string(mlen, "message")?;
        let slen = usize::from(r.u8("source length")?);
        let source = r.string(slen, "source")?;
        let level = r.u8("level")?;
        r.finish("the text message")?;
        Ok(TextMessage {
            message,
            source,
            level,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_size_counts_the_header_and_is_big_endian() {
        let bytes = Packet::new(PacketType::RequestProtocolVersion, vec![0, 2])
            .encode()
            .unwrap();
        assert_eq!(bytes, vec![0, 5, b'V', 0, 2]);
    }

    #[test]
    fn frame_buffer_splits_joined_and_partial_packets() {
        let a = Packet::new(PacketType::Start, vec![1]).encode().unwrap();
        let b = Packet::new(PacketType::DataPackage, vec![1, 2, 3, 4])
            .encode()
            .unwrap();
        let mut stream = a.clone();
        stream.extend_from_slice(&b);
        let mut fb = FrameBuffer::default();
        fb.push(&stream[..2]);
        assert_eq!(fb.pop().unwrap(), None);
        fb.push(&stream[2..6]);
        assert_eq!(fb.pop().unwrap().unwrap().kind, b'S');
        assert_eq!(fb.pop().unwrap(), None);
        fb.push(&stream[6..]);
        let p = fb.pop().unwrap().unwrap();
        assert_eq!((p.kind, p.payload), (b'U', vec![1, 2, 3, 4]));
        assert_eq!(fb.pop().unwrap(), None);
    }

    #[test]
    fn a_header_smaller_than_itself_is_malformed() {
        let mut fb = FrameBuffer::default();
        fb.push(&[0, 2, b'U']);
        assert!(matches!(fb.pop(), Err(RtdeError::Malformed { .. })));
    }

    #[test]
    fn values_round_trip_through_their_encoding() {
        let values = [
            Value::Bool(true),
            Value::Uint8(7),
            Value::Uint32(0xdead_beef),
            Value::Int32(-5),
            Value::Uint64(1 << 40),
            Value::Double(-0.125),
            Value::Vector3d([1.0, -2.0, 3.5]),
            Value::Vector6d([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]),
            Value::Vector6Int32([1, -2, 3, -4, 5, -6]),
            Value::Vector6Uint32([1, 2, 3, 4, 5, u32::MAX]),
        ];
        let mut payload = Vec::new();
        for v in &values {
            let before = payload.len();
            v.encode(&mut payload);
            assert_eq!(payload.len() - before, v.field_type().size());
        }
        let packet = Packet::new(PacketType::DataPackage, payload);
        let mut r = PayloadReader::new(&packet);
        for v in &values {
            assert_eq!(Value::decode(v.field_type(), &mut r, "f").unwrap(), *v);
        }
        r.finish("all fields").unwrap();
    }

    #[test]
    fn a_short_payload_names_the_field_it_was_reading() {
        let packet = Packet::new(PacketType::DataPackage, vec![0; 10]);
        let mut r = PayloadReader::new(&packet);
        let err = Value::decode(FieldType::Vector6d, &mut r, "actual_q").unwrap_err();
        assert!(err.to_string().contains("actual_q"), "{err}");
    }

    #[test]
    fn text_messages_round_trip() {
        let payload = encode_text_message("hello", "fake", 3);
        let m = TextMessage::decode(&Packet::new(PacketType::TextMessage, payload)).unwrap();
        assert_eq!(
            (m.message.as_str(), m.source.as_str(), m.level),
            ("hello", "fake", 3)
        );
    }
}
