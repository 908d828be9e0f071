//! One reply of a line-oriented text protocol whose server may or may not end it with a
//! newline: the UR dashboard ends each reply with `\n`, the Robotiq URCap socket ends none
//! (`ack`, `POS 3`). Reading whole lines would wait forever on the URCap; reading one
//! `recv` would split a reply that arrives in two segments. A reply is complete at a `\n`
//! (`\r\n`), or when what arrived is a whole reply by the caller's test, or once the server
//! has sent nothing more for [`QUIET`].

use std::io::{self, Read};
use std::net::TcpStream;
use std::time::{Duration, Instant};

/// Silence after the last byte that ends a reply with no newline and no complete form.
pub const QUIET: Duration = Duration::from_millis(50);

/// Why no reply came.
#[derive(Debug)]
pub enum ReplyError {
    /// The server closed the connection.
    Closed,
    /// Nothing (or nothing complete) within the timeout.
    Timeout,
    /// The socket failed.
    Io(io::Error),
}

/// Reads replies from one connection, keeping bytes that arrive after a reply for the next.
pub struct ReplyReader {
    stream: TcpStream,
    buf: Vec<u8>,
}

/// A read that timed out (the two kinds a socket timeout reports).
pub fn is_timeout(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
    )
}

impl ReplyReader {
    /// Reads from `stream` (a clone of the writing side is fine).
    pub fn new(stream: TcpStream) -> Self {
        ReplyReader {
            stream,
            buf: Vec::new(),
        }
    }

    /// The next reply, trimmed of its line end. `complete` says whether text without a
    /// newline is already a whole reply.
    pub fn read(
        &mut self,
        timeout: Duration,
        complete: impl Fn(&str) -> bool,
    ) -> Result<String, ReplyError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(i) = self.buf.iter().position(|b| *b == b'\n') {
                let line: Vec<u8> = self.buf.drain(..=i).collect();
                return Ok(String::from_utf8_lossy(&line).trim().to_owned());
            }
            let text = String::from_utf8_lossy(&self.buf).trim().to_owned();
            if !text.is_empty() && complete(&text) {
                self.buf.clear();
                return Ok(text);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(ReplyError::Timeout);
            }
            let wait = if self.buf.is_empty() {
                left
            } else {
                left.min(QUIET)
            };
            self.stream
                .set_read_timeout(Some(wait))
                .map_err(ReplyError::Io)?;
            let mut chunk = [0u8; 1024];
            match self.stream.read(&mut chunk) {
                Ok(0) => return Err(ReplyError::Closed),
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e) if is_timeout(&e) && !self.buf.is_empty() => {
                    self.buf.clear();
                    return Ok(text);
                }
                Err(e) if is_timeout(&e) => return Err(ReplyError::Timeout),
                Err(e) => return Err(ReplyError::Io(e)),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;
    use std::net::TcpListener;
    use std::thread;

    /// A server that writes `chunks` with `gap` between them, then waits for the client.
    fn server(chunks: Vec<&'static [u8]>, gap: Duration) -> TcpStream {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        thread::spawn(move || {
            let (mut s, _) = l.accept().unwrap();
            for c in chunks {
                s.write_all(c).unwrap();
                thread::sleep(gap);
            }
            thread::sleep(Duration::from_millis(300));
        });
        TcpStream::connect(addr).unwrap()
    }

    const SECOND: Duration = Duration::from_secs(1);

    #[test]
    fn replies_with_and_without_a_newline_read_the_same() {
        let mut r = ReplyReader::new(server(vec![b"ack"], Duration::ZERO));
        assert_eq!(r.read(SECOND, |t| t == "ack").unwrap(), "ack");
        let mut r = ReplyReader::new(server(vec![b"ack\n"], Duration::ZERO));
        assert_eq!(r.read(SECOND, |t| t == "ack").unwrap(), "ack");
        let mut r = ReplyReader::new(server(vec![b"Robotmode: RUNNING\r\n"], Duration::ZERO));
        assert_eq!(r.read(SECOND, |_| false).unwrap(), "Robotmode: RUNNING");
    }

    #[test]
    fn a_reply_split_across_segments_is_joined() {
        let gap = Duration::from_millis(10);
        let mut r = ReplyReader::new(server(vec![b"Program run", b"ning: false"], gap));
        assert_eq!(r.read(SECOND, |_| false).unwrap(), "Program running: false");
        let mut r = ReplyReader::new(server(vec![b"Robotmode: ", b"RUNNING\n"], gap));
        assert_eq!(r.read(SECOND, |_| false).unwrap(), "Robotmode: RUNNING");
    }

    #[test]
    fn replies_queued_together_come_out_one_at_a_time() {
        let mut r = ReplyReader::new(server(vec![b"one\ntwo\n"], Duration::ZERO));
        assert_eq!(r.read(SECOND, |_| false).unwrap(), "one");
        assert_eq!(r.read(SECOND, |_| false).unwrap(), "two");
    }

    #[test]
    fn silence_is_a_timeout_and_a_close_is_closed() {
        let mut r = ReplyReader::new(server(vec![], Duration::ZERO));
        let t0 = Instant::now();
        assert!(matches!(
            r.read(Duration::from_millis(100), |_| false),
            Err(ReplyError::Timeout)
        ));
        assert!(t0.elapsed() >= Duration::from_millis(100));
        thread::sleep(Duration::from_millis(300));
        assert!(matches!(r.read(SECOND, |_| false), Err(ReplyError::Closed)));
    }
}
