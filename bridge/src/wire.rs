//! What crosses hosts, as bytes. Every zenoh payload opens with a header: the magic `EQB`,
//! this format's version, the sending build's schema version, the kind of message and the
//! sending host's name. The message's own bytes follow: a fixed message as it lies in shared
//! memory (the `schemas` wire structs are `#[repr(C)]` over plain numbers without padding,
//! and every bit pattern is a valid value), a transition's header and then its two images,
//! a weights header and then the parameters. Both hosts are little-endian (x86-64, AArch64);
//! a big-endian host is refused when the bridge starts.

use schemas::{
    Ack, Control, EpisodeStats, RateCounter, TransitionHeader, WeightsHeader, WorkerStatus,
};

const MAGIC: &[u8; 3] = b"EQB";
/// This byte format's version: another one is refused, naming both.
pub const FORMAT: u8 = 1;
/// Longest host name a frame carries.
pub const MAX_HOST: usize = 64;

/// One message between hosts.
#[derive(Clone, Debug, PartialEq)]
pub enum Msg {
    Transition {
        header: TransitionHeader,
        obs: Vec<f32>,
        next_obs: Vec<f32>,
    },
    Weights {
        header: WeightsHeader,
        params: Vec<f32>,
    },
    Ack(Ack),
    Counter(RateCounter),
    Worker(WorkerStatus),
    Episode(EpisodeStats),
    Control(Control),
}

/// A message with the host that sent it.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub host: String,
    pub msg: Msg,
}

/// Why bytes from another host are not a frame. Each says which side to fix.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error(
        "not an equiloop bridge frame (no EQB magic): is another program publishing on the run's keys?"
    )]
    Magic,
    #[error(
        "bridge frame format {theirs}, this bridge reads {FORMAT}: run the same equiloop version on every host"
    )]
    Format { theirs: u8 },
    #[error(
        "host '{host}' speaks schema v{theirs}, this host v{ours}: run the same equiloop version on every host"
    )]
    Schema {
        host: String,
        theirs: u32,
        ours: u32,
    },
    #[error("bridge frame of unknown kind {0}: run the same equiloop version on every host")]
    Kind(u8),
    #[error("bridge frame too short or malformed: {0}")]
    Malformed(&'static str),
}

/// Plain `schemas` wire structs: `#[repr(C)]` over numbers and fixed arrays, no padding,
/// every bit pattern valid (the promise `bus::wire` makes for shared memory).
trait Plain: Copy {}
impl Plain for TransitionHeader {}
impl Plain for WeightsHeader {}
impl Plain for Ack {}
impl Plain for RateCounter {}
impl Plain for WorkerStatus {}
impl Plain for EpisodeStats {}
impl Plain for Control {}

fn put_plain<T: Plain>(out: &mut Vec<u8>, v: &T) {
    // SAFETY: `T: Plain` has no padding, so all size_of::<T>() bytes are initialised.
    let bytes = unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), size_of::<T>()) };
    out.extend_from_slice(bytes);
}

fn take_plain<T: Plain>(b: &mut &[u8]) -> Result<T, WireError> {
    let (head, rest) = b
        .split_at_checked(size_of::<T>())
        .ok_or(WireError::Malformed("a message shorter than its type"))?;
    *b = rest;
    // SAFETY: `head` holds size_of::<T>() bytes, and every bit pattern is a valid `T`
    // (`T: Plain`); read_unaligned needs no alignment.
    Ok(unsafe { std::ptr::read_unaligned(head.as_ptr().cast::<T>()) })
}

fn put_f32s(out: &mut Vec<u8>, v: &[f32]) {
    out.reserve(v.len() * 4);
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

fn take_f32s(b: &mut &[u8], n: usize) -> Result<Vec<f32>, WireError> {
    let (head, rest) = b
        .split_at_checked(n * 4)
        .ok_or(WireError::Malformed("fewer values than its header says"))?;
    *b = rest;
    Ok(head
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

impl Msg {
    fn kind(&self) -> u8 {
        match self {
            Msg::Transition { .. } => 1,
            Msg::Weights { .. } => 2,
            Msg::Ack(_) => 3,
            Msg::Counter(_) => 4,
            Msg::Worker(_) => 5,
            Msg::Episode(_) => 6,
            Msg::Control(_) => 7,
        }
    }
}

impl Frame {
    /// The frame's bytes; a host name longer than [`MAX_HOST`] is cut.
    pub fn encode(&self) -> Vec<u8> {
        let host = &self.host.as_bytes()[..self.host.len().min(MAX_HOST)];
        let mut out = Vec::with_capacity(16 + host.len());
        out.extend_from_slice(MAGIC);
        out.push(FORMAT);
        out.extend_from_slice(&schemas::SCHEMA_VERSION.to_le_bytes());
        out.push(self.msg.kind());
        out.push(host.len() as u8);
        out.extend_from_slice(host);
        match &self.msg {
            Msg::Transition {
                header,
                obs,
                next_obs,
            } => {
                put_plain(&mut out, header);
                out.extend_from_slice(&(obs.len() as u32).to_le_bytes());
                put_f32s(&mut out, obs);
                put_f32s(&mut out, next_obs);
            }
            Msg::Weights { header, params } => {
                put_plain(&mut out, header);
                out.extend_from_slice(&(params.len() as u32).to_le_bytes());
                put_f32s(&mut out, params);
            }
            Msg::Ack(m) => put_plain(&mut out, m),
            Msg::Counter(m) => put_plain(&mut out, m),
            Msg::Worker(m) => put_plain(&mut out, m),
            Msg::Episode(m) => put_plain(&mut out, m),
            Msg::Control(m) => put_plain(&mut out, m),
        }
        out
    }

    /// Reads a frame, refusing another format or schema version and trailing bytes.
    pub fn decode(mut b: &[u8]) -> Result<Frame, WireError> {
        let short = WireError::Malformed("shorter than the frame header");
        let (head, rest) = b.split_at_checked(10).ok_or(short.clone())?;
        if &head[..3] != MAGIC {
            return Err(WireError::Magic);
        }
        if head[3] != FORMAT {
            return Err(WireError::Format { theirs: head[3] });
        }
        let schema = u32::from_le_bytes([head[4], head[5], head[6], head[7]]);
        let (kind, host_len) = (head[8], usize::from(head[9]));
        let (host, rest) = rest.split_at_checked(host_len).ok_or(short)?;
        let host = String::from_utf8_lossy(host).into_owned();
        if schema != schemas::SCHEMA_VERSION {
            return Err(WireError::Schema {
                host,
                theirs: schema,
                ours: schemas::SCHEMA_VERSION,
            });
        }
        b = rest;
        let msg = match kind {
            1 => {
                let header = take_plain(&mut b)?;
                let n = take_len(&mut b)?;
                let obs = take_f32s(&mut b, n)?;
                let next_obs = take_f32s(&mut b, n)?;
                Msg::Transition {
                    header,
                    obs,
                    next_obs,
                }
            }
            2 => {
                let header = take_plain(&mut b)?;
                let n = take_len(&mut b)?;
                Msg::Weights {
                    header,
                    params: take_f32s(&mut b, n)?,
                }
            }
            3 => Msg::Ack(take_plain(&mut b)?),
            4 => Msg::Counter(take_plain(&mut b)?),
            5 => Msg::Worker(take_plain(&mut b)?),
            6 => Msg::Episode(take_plain(&mut b)?),
            7 => Msg::Control(take_plain(&mut b)?),
            k => return Err(WireError::Kind(k)),
        };
        if !b.is_empty() {
            return Err(WireError::Malformed("bytes after the message"));
        }
        Ok(Frame { host, msg })
    }
}

fn take_len(b: &mut &[u8]) -> Result<usize, WireError> {
    let (head, rest) = b
        .split_at_checked(4)
        .ok_or(WireError::Malformed("no value count"))?;
    *b = rest;
    Ok(u32::from_le_bytes([head[0], head[1], head[2], head[3]]) as usize)
}

#[cfg(test)]
mod tests {
    use super::*;
    use schemas::{RunId, Stamp};

    fn frames() -> Vec<Frame> {
        let stamp = Stamp::now(RunId::of("wire"));
        let header = TransitionHeader {
            stamp,
            worker_id: 3,
            seq: 77,
            reward: 1.0,
            side: 2,
            ..Default::default()
        };
        let msgs = vec![
            Msg::Transition {
                header,
                obs: vec![0.25, -1.5, 3.0, f32::MIN_POSITIVE],
                next_obs: vec![9.0, 8.0, 7.0, 6.0],
            },
            Msg::Weights {
                header: WeightsHeader {
                    stamp,
                    version: 12,
                    sgd_step: 300,
                    ..Default::default()
                },
                params: (0..1000).map(|i| i as f32 * 0.5).collect(),
            },
            Msg::Ack(Ack::none(RunId::of("wire"))),
            Msg::Counter(RateCounter {
                stamp,
                sgd_steps: 5,
                incarnation: 9,
                ..Default::default()
            }),
            Msg::Worker(WorkerStatus::dead(RunId::of("wire"), 2, 4242)),
            Msg::Episode(EpisodeStats {
                stamp,
                worker_id: 1,
                success: 1,
                ..Default::default()
            }),
            Msg::Control(Control::new(
                RunId::of("wire"),
                schemas::Command::Pause,
                schemas::TARGET_ALL,
                4,
            )),
        ];
        msgs.into_iter()
            .map(|msg| Frame {
                host: "workstation-ur5".into(),
                msg,
            })
            .collect()
    }

    #[test]
    fn every_message_arrives_intact() {
        for f in frames() {
            assert_eq!(Frame::decode(&f.encode()).unwrap(), f);
        }
    }

    #[test]
    fn foreign_truncated_and_padded_bytes_are_refused_by_name() {
        let bytes = frames()[0].encode();
        assert_eq!(Frame::decode(b"hello world!"), Err(WireError::Magic));
        let mut format = bytes.clone();
        format[3] = FORMAT + 1;
        assert_eq!(
            Frame::decode(&format),
            Err(WireError::Format { theirs: FORMAT + 1 })
        );
        let mut schema = bytes.clone();
        schema[4] ^= 0xff;
        let e = Frame::decode(&schema).unwrap_err();
        assert!(
            matches!(&e, WireError::Schema { host, .. } if host == "workstation-ur5"),
            "{e}"
        );
        assert!(e.to_string().contains("same equiloop version"), "{e}");
        for cut in [5, 20, bytes.len() - 1] {
            assert!(
                matches!(Frame::decode(&bytes[..cut]), Err(WireError::Malformed(_))),
                "cut at {cut}"
            );
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(matches!(
            Frame::decode(&longer),
            Err(WireError::Malformed(_))
        ));
        let mut kind = bytes;
        kind[8] = 99;
        assert_eq!(Frame::decode(&kind), Err(WireError::Kind(99)));
    }
}
