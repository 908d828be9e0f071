//! The reader thread of an RTDE session: packages in until told to stop or the stream fails;
//! only the newest output package is kept, a silent stream becomes a timeout, and the
//! failure is left in the inbox for the client to report.

use std::io::Read;
use std::net::TcpStream;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use super::handshake::log_text;
use super::wire::{FieldType, FrameBuffer, Packet, PacketType, PayloadReader, Value};
use super::{RtdeError, Sample, Shared};
use crate::ur::reply::is_timeout;

/// Reads packages until told to stop or the stream fails; the failure is left in the inbox.
pub(super) fn reader_loop(
    mut stream: TcpStream,
    mut frames: FrameBuffer,
    shared: Arc<Shared>,
    recipe: Arc<Vec<(String, FieldType)>>,
    recipe_id: u8,
    stale_after: Duration,
) {
    let fault = read_until_fault(
        &mut stream,
        &mut frames,
        &shared,
        &recipe,
        recipe_id,
        stale_after,
    );
    if !shared.stop.load(Ordering::SeqCst) {
        tracing::warn!("{fault}");
    }
    shared.lock().fault = Some(fault);
    shared.changed.notify_all();
}

pub(super) fn read_until_fault(
    stream: &mut TcpStream,
    frames: &mut FrameBuffer,
    shared: &Shared,
    recipe: &Arc<Vec<(String, FieldType)>>,
    recipe_id: u8,
    stale_after: Duration,
) -> RtdeError {
    let poll = Duration::from_millis(20).min(stale_after);
    if let Err(e) = stream.set_read_timeout(Some(poll)) {
        return RtdeError::io("set read timeout", e);
    }
    let mut buf = [0u8; 8192];
    let mut last_rx = Instant::now();
    loop {
        if shared.stop.load(Ordering::SeqCst) {
            return RtdeError::StreamLost {
                reason: "connection closed by us".into(),
            };
        }
        match stream.read(&mut buf) {
            Ok(0) => {
                return RtdeError::StreamLost {
                    reason: "the controller closed the connection".into(),
                };
            }
            Ok(n) => {
                last_rx = Instant::now();
                frames.push(&buf[..n]);
            }
            Err(e) if is_timeout(&e) => {
                if shared.streaming.load(Ordering::SeqCst) && last_rx.elapsed() > stale_after {
                    return RtdeError::Timeout {
                        what: "output package".into(),
                        after: stale_after,
                    };
                }
                continue;
            }
            Err(e) => return RtdeError::io("read output stream", e),
        }
        loop {
            let packet = match frames.pop() {
                Ok(Some(p)) => p,
                Ok(None) => break,
                Err(e) => return e,
            };
            if let Err(e) = handle_packet(&packet, shared, recipe, recipe_id) {
                return e;
            }
        }
    }
}

pub(super) fn handle_packet(
    packet: &Packet,
    shared: &Shared,
    recipe: &Arc<Vec<(String, FieldType)>>,
    recipe_id: u8,
) -> Result<(), RtdeError> {
    match PacketType::from_byte(packet.kind) {
        Some(PacketType::DataPackage) => {
            let mut r = PayloadReader::new(packet);
            let id = r.u8("recipe id")?;
            if id != recipe_id {
                return Err(RtdeError::Malformed {
                    packet: 'U',
                    what: format!("recipe id {id}, expected the output recipe {recipe_id}"),
                });
            }
            let mut values = Vec::with_capacity(recipe.len());
            for (name, ty) in recipe.iter() {
                values.push(Value::decode(*ty, &mut r, name)?);
            }
            r.finish("the output recipe")?;
            let mut inbox = shared.lock();
            inbox.count += 1;
            inbox.latest = Some(Sample {
                recipe: Arc::clone(recipe),
                values,
                received: Instant::now(),
                count: inbox.count,
            });
        }
        Some(PacketType::TextMessage) => log_text(packet),
        Some(PacketType::Start) => {
            let ok = PayloadReader::new(packet).u8("accepted")? == 1;
            shared.lock().start_ack = Some(ok);
        }
        Some(PacketType::Pause) => {
            let ok = PayloadReader::new(packet).u8("accepted")? == 1;
            shared.lock().pause_ack = Some(ok);
        }
        _ => {
            tracing::warn!(
                "rtde: ignoring an unexpected '{}' package while streaming",
                packet.kind_char()
            );
            return Ok(());
        }
    }
    shared.changed.notify_all();
    Ok(())
}
