//! The line protocols' server loop (the dashboard's and the Robotiq URCap's): lines in,
//! replies out, with the fake's faults (hang, dropped connections) and shutdown seen.

use std::net::TcpStream;
use std::thread;
use std::time::Duration;

use super::{Conn, Gate, Shared, gate};

/// Reads `\n`-terminated lines with a short timeout so that faults and shutdown are seen.
struct LineReader {
    buf: Vec<u8>,
}

/// One step of a line-protocol connection.
enum LineEvent {
    Line(String),
    Idle,
    Closed,
}

impl LineReader {
    fn new() -> Self {
        LineReader { buf: Vec::new() }
    }

    fn next(&mut self, stream: &mut TcpStream) -> LineEvent {
        use std::io::Read;
        loop {
            if let Some(i) = self.buf.iter().position(|b| *b == b'\n') {
                let line: Vec<u8> = self.buf.drain(..=i).collect();
                return LineEvent::Line(String::from_utf8_lossy(&line).trim().to_owned());
            }
            if self.buf.len() > 64 * 1024 {
                return LineEvent::Closed;
            }
            let mut chunk = [0u8; 1024];
            match stream.read(&mut chunk) {
                Ok(0) => return LineEvent::Closed,
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e) if crate::ur::reply::is_timeout(&e) => {
                    return LineEvent::Idle;
                }
                Err(_) => return LineEvent::Closed,
            }
        }
    }
}

/// A line-protocol server loop shared by the dashboard and the gripper: `answer` returns the
/// reply (without its end) and whether to close afterwards; `end` follows each reply.
pub(super) fn serve_lines(
    mut stream: TcpStream,
    shared: &Shared,
    conn: Conn,
    greeting: Option<&str>,
    end: &str,
    mut answer: impl FnMut(&Shared, &str) -> (String, bool),
) {
    use std::io::Write;
    if stream
        .set_read_timeout(Some(Duration::from_millis(20)))
        .is_err()
    {
        return;
    }
    if let Some(g) = greeting
        && stream.write_all(format!("{g}\n").as_bytes()).is_err()
    {
        return;
    }
    let mut lines = LineReader::new();
    loop {
        match gate(shared, conn.generation) {
            Gate::Close => break,
            Gate::Hang => {
                thread::sleep(Duration::from_millis(20));
                continue;
            }
            Gate::Open => {}
        }
        match lines.next(&mut stream) {
            LineEvent::Line(line) if line.is_empty() => {}
            LineEvent::Line(line) => {
                // A hang that began while this line was in flight swallows it.
                match gate(shared, conn.generation) {
                    Gate::Close => break,
                    Gate::Hang => continue,
                    Gate::Open => {}
                }
                let (reply, close) = answer(shared, &line);
                if stream
                    .write_all(format!("{reply}{end}").as_bytes())
                    .is_err()
                    || close
                {
                    break;
                }
            }
            LineEvent::Idle => {}
            LineEvent::Closed => break,
        }
    }
    let _ = stream.shutdown(std::net::Shutdown::Both);
}
