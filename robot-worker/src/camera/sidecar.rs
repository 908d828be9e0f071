//! The camera bridge for real cameras (`robot-worker camera-bridge`): each `[[cameras]]` entry
//! of `deploy/robot.toml` names a `source`, a command run with `sh -c` that talks to the
//! camera's driver (a vendor SDK, a ROS topic) and writes **EQDF frames** to its stdout; the
//! bridge reads them, stamps the camera's id and configured extrinsics, and publishes every
//! frame on the camera's bus stream as soon as it arrives ([`crate::camera::bridge`]). No vendor SDK is
//! linked into Rust, and a source is a few lines of Python (`deploy/cameras/`).
//!
//! An EQDF frame is a 48-byte little-endian header, then `width × height` depths, row-major:
//!
//! | offset | type | field |
//! |---|---|---|
//! | 0 | 4 bytes | magic `EQDF` |
//! | 4 | u32 | format version, [`EQDF_VERSION`] |
//! | 8, 12 | u32 | width, height (pixels; at most [`MAX_PIXELS`](crate::camera::bridge::MAX_PIXELS) in all) |
//! | 16, 20, 24, 28 | f32 | fx, fy, cx, cy (pixels) |
//! | 32 | u64 | capture time, ns since the Unix epoch on this host (0: the bridge stamps the receipt) |
//! | 40 | u32 | encoding: 1 = u16 depths × scale, 2 = f32 depths in metres |
//! | 44 | f32 | scale, metres per u16 unit (0.001 for millimetres); 1 for f32 |
//!
//! Depths are z-depths along the optical axis (OpenCV camera frame); 0 or NaN marks no depth.
//! A source's environment names its camera: `EQUILOOP_CAMERA_NAME`, `EQUILOOP_CAMERA_ID`, and
//! the configured extrinsics as comma-separated numbers, `EQUILOOP_CAMERA_ROTATION` (row-major
//! 3×3, camera → base) and `EQUILOOP_CAMERA_POSITION` (metres), so a source needs no TOML.
//! A source whose output is not a frame, whose clock is not this host's, or that exits, is
//! restarted after [`RESTART_WAIT`]; after [`MAX_FAILURES`] failures in a row without a frame
//! the bridge stops with the reason.
//!
//! ```
//! use robot_worker::camera::sidecar::{EqdfHeader, Encoding, read_frame};
//! use schemas::camera::FrameIntrinsics;
//! let intrinsics = FrameIntrinsics { width: 2, height: 1, fx: 100.0, fy: 100.0, cx: 1.0, cy: 0.5 };
//! let h = EqdfHeader { intrinsics, capture_ns: 0, encoding: Encoding::U16, scale: 0.001 };
//! let mut bytes = h.to_bytes().to_vec();
//! bytes.extend([500u16, 0].iter().flat_map(|d| d.to_le_bytes()));
//! let (header, depth) = read_frame(&mut bytes.as_slice()).unwrap().unwrap();
//! assert_eq!(header.intrinsics.width, 2);
//! assert_eq!(depth[0], 0.5);
//! ```

use std::io::{self, BufReader, Read};
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bus::{Bus, CameraPublisher, Role};
use schemas::camera::{DepthFrameHeader, FrameIntrinsics};

use crate::camera::bridge::{BridgeError, MAX_PIXELS, sources};
use crate::camera::{CameraError, CameraFrame};
use crate::config::CameraConfig;

/// The frame format's magic bytes.
pub const EQDF_MAGIC: [u8; 4] = *b"EQDF";
/// The frame format version this bridge reads.
pub const EQDF_VERSION: u32 = 1;
/// Size of the frame header, bytes.
pub const EQDF_HEADER_BYTES: usize = 48;
/// A capture time further than this from the host's clock is another clock's.
pub const MAX_CLOCK_OFFSET: Duration = Duration::from_secs(5);
/// Wait before a failed source is started again.
pub const RESTART_WAIT: Duration = Duration::from_secs(1);
/// Failures in a row, without a frame in between, after which the bridge gives up.
pub const MAX_FAILURES: u32 = 5;

/// How the depths of a frame are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    /// u16 × scale metres (what depth drivers deliver: z16, 16UC1).
    U16,
    /// f32 metres (32FC1).
    F32,
}

impl Encoding {
    fn code(self) -> u32 {
        match self {
            Encoding::U16 => 1,
            Encoding::F32 => 2,
        }
    }
}

/// The header of one EQDF frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EqdfHeader {
    /// Size and pinhole intrinsics, pixels.
    pub intrinsics: FrameIntrinsics,
    /// Nanoseconds since the Unix epoch; 0 lets the bridge stamp the receipt time.
    pub capture_ns: u64,
    pub encoding: Encoding,
    /// Metres per u16 unit (1 for f32).
    pub scale: f32,
}

impl EqdfHeader {
    /// The header as the source writes it.
    pub fn to_bytes(&self) -> [u8; EQDF_HEADER_BYTES] {
        let mut b = [0u8; EQDF_HEADER_BYTES];
        b[0..4].copy_from_slice(&EQDF_MAGIC);
        b[4..8].copy_from_slice(&EQDF_VERSION.to_le_bytes());
        let k = &self.intrinsics;
        b[8..12].copy_from_slice(&k.width.to_le_bytes());
        b[12..16].copy_from_slice(&k.height.to_le_bytes());
        for (i, v) in [k.fx, k.fy, k.cx, k.cy].iter().enumerate() {
            b[16 + 4 * i..20 + 4 * i].copy_from_slice(&v.to_le_bytes());
        }
        b[32..40].copy_from_slice(&self.capture_ns.to_le_bytes());
        b[40..44].copy_from_slice(&self.encoding.code().to_le_bytes());
        b[44..48].copy_from_slice(&self.scale.to_le_bytes());
        b
    }
}

/// Why a source's output cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SidecarError {
    #[error(
        "the output is not an EQDF frame (it begins with {got:?}): the source must write only \
         frames to stdout, and its logs to stderr"
    )]
    Magic { got: [u8; 4] },
    #[error(
        "EQDF format version {got}, this bridge reads version {EQDF_VERSION}: update the source"
    )]
    Version { got: u32 },
    #[error("EQDF encoding {got} is unknown: 1 = u16 × scale, 2 = f32 metres")]
    Encoding { got: u32 },
    #[error("u16 depth scale {scale} m per unit: it must be finite and > 0 (0.001 for mm)")]
    Scale { scale: f32 },
    #[error(
        "a {width}x{height} frame is larger than a camera stream's {MAX_PIXELS} pixels: \
         downscale it in the source"
    )]
    TooLarge { width: u32, height: u32 },
    #[error(
        "the capture time is {offset_s:.1} s away from this host's clock: send nanoseconds since \
         the Unix epoch on this host, or 0 to have the bridge stamp the receipt time"
    )]
    Clock { offset_s: f64 },
    #[error("the output ended in the middle of a frame: {0}")]
    Truncated(io::Error),
    #[error("reading the output: {0}")]
    Io(io::Error),
    #[error(transparent)]
    Frame(#[from] CameraError),
}

/// Reads one frame: its header and the depths in metres. `None` at a clean end of the
/// stream (between two frames).
pub fn read_frame(r: &mut impl Read) -> Result<Option<(EqdfHeader, Vec<f32>)>, SidecarError> {
    let mut b = [0u8; EQDF_HEADER_BYTES];
    let first = loop {
        match r.read(&mut b) {
            Ok(n) => break n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(SidecarError::Io(e)),
        }
    };
    if first == 0 {
        return Ok(None);
    }
    // The magic first: a source that prints text says so even if it prints little.
    if first < 4 {
        r.read_exact(&mut b[first..4])
            .map_err(SidecarError::Truncated)?;
    }
    if b[0..4] != EQDF_MAGIC {
        return Err(SidecarError::Magic {
            got: b[0..4].try_into().expect("4 bytes"),
        });
    }
    r.read_exact(&mut b[first.max(4)..])
        .map_err(SidecarError::Truncated)?;
    let u32_at = |i: usize| u32::from_le_bytes(b[i..i + 4].try_into().expect("4 bytes"));
    let f32_at = |i: usize| f32::from_le_bytes(b[i..i + 4].try_into().expect("4 bytes"));
    if u32_at(4) != EQDF_VERSION {
        return Err(SidecarError::Version { got: u32_at(4) });
    }
    let encoding = match u32_at(40) {
        1 => Encoding::U16,
        2 => Encoding::F32,
        got => return Err(SidecarError::Encoding { got }),
    };
    let header = EqdfHeader {
        intrinsics: FrameIntrinsics {
            width: u32_at(8),
            height: u32_at(12),
            fx: f32_at(16),
            fy: f32_at(20),
            cx: f32_at(24),
            cy: f32_at(28),
        },
        capture_ns: u64::from_le_bytes(b[32..40].try_into().expect("8 bytes")),
        encoding,
        scale: f32_at(44),
    };
    let (width, height) = (header.intrinsics.width, header.intrinsics.height);
    let pixels = width as usize * height as usize;
    if pixels > MAX_PIXELS {
        return Err(SidecarError::TooLarge { width, height });
    }
    let mut raw = vec![0u8; pixels * if encoding == Encoding::U16 { 2 } else { 4 }];
    r.read_exact(&mut raw).map_err(SidecarError::Truncated)?;
    let depth = match encoding {
        Encoding::U16 => {
            if !(header.scale.is_finite() && header.scale > 0.0) {
                return Err(SidecarError::Scale {
                    scale: header.scale,
                });
            }
            raw.chunks_exact(2)
                .map(|c| f32::from(u16::from_le_bytes([c[0], c[1]])) * header.scale)
                .collect()
        }
        Encoding::F32 => raw
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
    };
    Ok(Some((header, depth)))
}

/// The frame of `camera` from an EQDF frame received at `now_ns`: its id, the given sequence
/// number and the configured extrinsics stamped on it, the capture time checked against the
/// clock.
pub fn to_camera_frame(
    camera: &CameraConfig,
    sequence: u64,
    header: &EqdfHeader,
    depth: Vec<f32>,
    now_ns: u64,
) -> Result<CameraFrame, SidecarError> {
    let timestamp_ns = if header.capture_ns == 0 {
        now_ns
    } else {
        let offset_s = (header.capture_ns as f64 - now_ns as f64) / 1e9;
        if offset_s.abs() > MAX_CLOCK_OFFSET.as_secs_f64() {
            return Err(SidecarError::Clock { offset_s });
        }
        header.capture_ns
    };
    let frame = CameraFrame::new(
        DepthFrameHeader {
            camera_id: camera.id,
            sequence,
            timestamp_ns,
            intrinsics: header.intrinsics,
            extrinsics: camera.extrinsics,
            ..Default::default()
        },
        depth,
    )?;
    Ok(frame)
}

/// Why one source failed (it is restarted unless it failed [`MAX_FAILURES`] times in a row).
#[derive(Debug, thiserror::Error)]
pub enum SourceFailure {
    #[error("starting `sh -c {command:?}`: {error}")]
    Spawn { command: String, error: io::Error },
    #[error("`{command}` exited ({status}) (its stderr is in the bridge's log)")]
    Exited { command: String, status: ExitStatus },
    #[error("`{command}`: {error}")]
    Output {
        command: String,
        error: SidecarError,
    },
}

/// A frame of camera `index` of the bridge's list, or the failure that made its feed give up.
type Feed = (usize, Result<CameraFrame, BridgeError>);

/// Runs `robot-worker camera-bridge`: starts every camera's `source`, publishes each frame on
/// the camera's stream as it arrives, restarts a failing source, and returns the frames
/// published once `stop` is set (the sources are killed). Every camera needs a `source`.
pub fn run_sidecar_bridge(
    run: &str,
    cameras: &[CameraConfig],
    stop: &AtomicBool,
) -> Result<u64, BridgeError> {
    let commands: Vec<String> = sources(cameras)?.into_iter().map(String::from).collect();
    let bus = Bus::open(run, Role::Tool("camera-bridge"))?;
    let mut publishers: Vec<CameraPublisher> = cameras
        .iter()
        .map(|c| bus.camera_publisher(&c.stream, MAX_PIXELS))
        .collect::<Result<_, _>>()?;
    let (tx, rx) = mpsc::channel::<Feed>();
    let quit = Arc::new(AtomicBool::new(false));
    let children: Vec<Arc<Mutex<Option<Child>>>> =
        cameras.iter().map(|_| Arc::new(Mutex::new(None))).collect();
    let feeds: Vec<_> = cameras
        .iter()
        .zip(commands)
        .enumerate()
        .map(|(i, (cam, command))| {
            let (cam, tx, quit, child) =
                (cam.clone(), tx.clone(), quit.clone(), children[i].clone());
            std::thread::spawn(move || feed(i, &cam, &command, &tx, &quit, &child))
        })
        .collect();
    drop(tx);
    let mut published = 0u64;
    let result = loop {
        if stop.load(Ordering::Relaxed) {
            break Ok(published);
        }
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok((i, Ok(frame))) => {
                if let Err(e) = publishers[i].publish(frame.header, frame.depth()) {
                    break Err(e.into());
                }
                published += 1;
            }
            Ok((_, Err(e))) => break Err(e),
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break Ok(published),
        }
    };
    quit.store(true, Ordering::Relaxed);
    for child in &children {
        stop_source(child, Duration::ZERO);
    }
    for f in feeds {
        let _ = f.join();
    }
    result
}

/// One camera's feed: (re)starts its source and sends its frames until `quit`.
fn feed(
    index: usize,
    camera: &CameraConfig,
    command: &str,
    tx: &mpsc::Sender<Feed>,
    quit: &AtomicBool,
    slot: &Mutex<Option<Child>>,
) {
    let mut sequence = 0u64;
    let mut failures = 0u32;
    while !quit.load(Ordering::Relaxed) {
        let before = sequence;
        let failure = run_source(index, camera, command, &mut sequence, tx, quit, slot);
        if quit.load(Ordering::Relaxed) {
            return;
        }
        failures = if sequence > before { 1 } else { failures + 1 };
        tracing::warn!(
            camera = %camera.name,
            "camera source failed ({failures} of {MAX_FAILURES} in a row): {failure}"
        );
        if failures >= MAX_FAILURES {
            let _ = tx.send((
                index,
                Err(BridgeError::Source {
                    camera: camera.name.clone(),
                    failures,
                    failure: Box::new(failure),
                }),
            ));
            return;
        }
        let restart = Instant::now() + RESTART_WAIT;
        while Instant::now() < restart && !quit.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// `1,0,-0.5`: how a source's environment carries numbers (Rust's shortest exact form).
fn joined(values: &[f32]) -> String {
    values
        .iter()
        .map(f32::to_string)
        .collect::<Vec<_>>()
        .join(",")
}

/// Runs the source once, sending its frames, until it fails (or `quit`: then any failure).
fn run_source(
    index: usize,
    camera: &CameraConfig,
    command: &str,
    sequence: &mut u64,
    tx: &mpsc::Sender<Feed>,
    quit: &AtomicBool,
    slot: &Mutex<Option<Child>>,
) -> SourceFailure {
    let spawned = Command::new("sh")
        .arg("-c")
        .arg(command)
        .env("EQUILOOP_CAMERA_NAME", &camera.name)
        .env("EQUILOOP_CAMERA_ID", camera.id.to_string())
        .env(
            "EQUILOOP_CAMERA_ROTATION",
            joined(camera.extrinsics.rotation.as_flattened()),
        )
        .env(
            "EQUILOOP_CAMERA_POSITION",
            joined(&camera.extrinsics.position),
        )
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .process_group(0)
        .spawn();
    let mut child = match spawned {
        Ok(c) => c,
        Err(error) => {
            return SourceFailure::Spawn {
                command: command.into(),
                error,
            };
        }
    };
    let stdout = child.stdout.take().expect("stdout is piped");
    *slot.lock().expect("child lock") = Some(child);
    if quit.load(Ordering::Relaxed) {
        // The bridge stopped between the spawn and here: it will not stop this one.
        stop_source(slot, Duration::ZERO);
    }
    tracing::info!(camera = %camera.name, "camera source started: {command}");
    let mut out = BufReader::with_capacity(1 << 20, stdout);
    let error = loop {
        let frame = read_frame(&mut out).and_then(|f| {
            f.map(|(h, d)| to_camera_frame(camera, *sequence, &h, d, schemas::unix_ns_now()))
                .transpose()
        });
        match frame {
            Ok(Some(frame)) => {
                *sequence += 1;
                if tx.send((index, Ok(frame))).is_err() {
                    break None;
                }
            }
            Ok(None) => break None,
            Err(e) => break Some(e),
        }
    };
    let status = stop_source(
        slot,
        if error.is_some() {
            Duration::ZERO
        } else {
            Duration::from_secs(1)
        },
    );
    match (error, status) {
        (Some(error), _) => SourceFailure::Output {
            command: command.into(),
            error,
        },
        (None, Some(status)) => SourceFailure::Exited {
            command: command.into(),
            status,
        },
        (None, None) => SourceFailure::Output {
            command: command.into(),
            error: SidecarError::Io(io::Error::other("the source's exit status is unknown")),
        },
    }
}

/// Stops the slot's source, if it is there, and reaps it: a source that ended its output gets
/// `grace` to exit by itself, then its process group gets SIGTERM and, a second later, SIGKILL
/// (`sh -c` may run the camera's program as a child of its own).
fn stop_source(slot: &Mutex<Option<Child>>, grace: Duration) -> Option<ExitStatus> {
    let mut child = slot.lock().expect("child lock").take()?;
    let exited = |child: &mut Child, within: Duration| {
        let deadline = Instant::now() + within;
        loop {
            match child.try_wait() {
                Ok(Some(status)) => return Some(status),
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                _ => return None,
            }
        }
    };
    if let Some(status) = exited(&mut child, grace) {
        return Some(status);
    }
    let group = -(child.id() as libc::pid_t);
    // SAFETY: kill(2) on the source's own process group (made for it at spawn).
    unsafe { libc::kill(group, libc::SIGTERM) };
    if let Some(status) = exited(&mut child, Duration::from_secs(1)) {
        return Some(status);
    }
    // SAFETY: as above.
    unsafe { libc::kill(group, libc::SIGKILL) };
    child.wait().ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RobotConfig;

    fn header(encoding: Encoding) -> EqdfHeader {
        EqdfHeader {
            intrinsics: FrameIntrinsics {
                width: 3,
                height: 2,
                fx: 50.0,
                fy: 60.0,
                cx: 1.0,
                cy: 0.5,
            },
            capture_ns: 0,
            encoding,
            scale: if encoding == Encoding::U16 {
                0.001
            } else {
                1.0
            },
        }
    }

    fn bytes(h: &EqdfHeader, payload: &[u8]) -> Vec<u8> {
        let mut b = h.to_bytes().to_vec();
        b.extend_from_slice(payload);
        b
    }

    fn camera() -> CameraConfig {
        let cfg = RobotConfig::from_toml_str(include_str!("../../../deploy/robot.toml")).unwrap();
        cfg.cameras[1].clone()
    }

    /// Two frames back to back (u16 millimetres, f32 metres) read as sent, then a clean end.
    #[test]
    fn frames_read_back_as_written_and_the_stream_ends_cleanly() {
        let mm: Vec<u8> = [0u16, 1, 500, 999, 65535, 250]
            .iter()
            .flat_map(|d| d.to_le_bytes())
            .collect();
        let metres = [0.0f32, f32::NAN, 0.25, 1.5, 2.0, 0.001];
        let m: Vec<u8> = metres.iter().flat_map(|d| d.to_le_bytes()).collect();
        let mut stream = bytes(&header(Encoding::U16), &mm);
        stream.extend(bytes(&header(Encoding::F32), &m));
        let mut r = stream.as_slice();
        let (h, d) = read_frame(&mut r).unwrap().unwrap();
        assert_eq!(h, header(Encoding::U16));
        let want = [0.0, 0.001, 0.5, 0.999, 65.535, 0.25];
        for (got, want) in d.iter().zip(want) {
            assert!((got - want).abs() < 1e-6, "{d:?}");
        }
        let (h, d) = read_frame(&mut r).unwrap().unwrap();
        assert_eq!(h, header(Encoding::F32));
        assert_eq!(d[0], 0.0);
        assert!(d[1].is_nan());
        assert_eq!(&d[2..], &metres[2..]);
        assert!(read_frame(&mut r).unwrap().is_none());
    }

    /// Every malformed stream is refused with its own error.
    #[test]
    fn malformed_output_is_refused_with_the_reason() {
        let good = bytes(&header(Encoding::U16), &[0; 12]);
        let refuse = |b: Vec<u8>| read_frame(&mut b.as_slice()).unwrap_err();
        let mut text = b"camera started, waiting for frames...\n".to_vec();
        text.extend(&good);
        assert!(matches!(refuse(text), SidecarError::Magic { got } if &got == b"came"));
        let mut v = good.clone();
        v[4] = 2;
        assert!(matches!(refuse(v), SidecarError::Version { got: 2 }));
        let mut e = good.clone();
        e[40] = 7;
        assert!(matches!(refuse(e), SidecarError::Encoding { got: 7 }));
        let mut s = good.clone();
        s[44..48].copy_from_slice(&0f32.to_le_bytes());
        assert!(matches!(refuse(s), SidecarError::Scale { .. }));
        let mut big = header(Encoding::U16);
        (big.intrinsics.width, big.intrinsics.height) = (1280, 720);
        assert!(matches!(
            refuse(bytes(&big, &[])),
            SidecarError::TooLarge {
                width: 1280,
                height: 720
            }
        ));
        assert!(matches!(
            refuse(good[..good.len() - 1].to_vec()),
            SidecarError::Truncated(_)
        ));
        assert!(matches!(
            refuse(good[..20].to_vec()),
            SidecarError::Truncated(_)
        ));
        let msg = SidecarError::Magic { got: *b"came" }.to_string();
        assert!(msg.contains("only") && msg.contains("stderr"), "{msg}");
    }

    /// The frame gets the configured id and extrinsics; a capture time of 0 is the receipt
    /// time; a clock 10 s off and unusable intrinsics are refused.
    #[test]
    fn frames_are_stamped_with_the_configuration_and_the_clock_is_checked() {
        let cam = camera();
        let now = 1_800_000_000_000_000_000u64;
        let h = header(Encoding::F32);
        let f = to_camera_frame(&cam, 7, &h, vec![0.5; 6], now).unwrap();
        assert_eq!(f.header.camera_id, cam.id);
        assert_eq!(f.header.sequence, 7);
        assert_eq!(f.header.timestamp_ns, now);
        assert_eq!(f.header.extrinsics, cam.extrinsics);
        assert_eq!(f.header.intrinsics.fy, 60.0);
        f.check_against(&cam).unwrap();
        let stamped = EqdfHeader {
            capture_ns: now - 20_000_000,
            ..h
        };
        let f = to_camera_frame(&cam, 8, &stamped, vec![0.5; 6], now).unwrap();
        assert_eq!(f.header.timestamp_ns, now - 20_000_000);
        let off = EqdfHeader {
            capture_ns: now - 10_000_000_000,
            ..h
        };
        let err = to_camera_frame(&cam, 9, &off, vec![0.5; 6], now).unwrap_err();
        assert!(
            matches!(err, SidecarError::Clock { offset_s } if (offset_s + 10.0).abs() < 1e-6),
            "{err}"
        );
        let mut flat = h;
        flat.intrinsics.fx = 0.0;
        let err = to_camera_frame(&cam, 9, &flat, vec![0.5; 6], now).unwrap_err();
        assert!(matches!(
            err,
            SidecarError::Frame(CameraError::Intrinsics { .. })
        ));
    }
}
