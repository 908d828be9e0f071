//! Depth frames over the bus (docs/ROBOT.md §9.1): [`BusCameras`], the worker's
//! [`CameraSource`] reading the camera bridge's streams, and [`run_bridge`], the publishing
//! side that a bridge (or the fake UR5's rendered cameras) runs.
//!
//! The bridge is a small process next to the camera drivers (no vendor SDK is linked into
//! the worker). For each `[[cameras]]` entry of `deploy/robot.toml` it publishes on the
//! service `equiloop/<run>/<stream>` a [`schemas::camera::DepthFrameHeader`] (camera id,
//! per-camera sequence, capture time, intrinsics, the extrinsics it was given) as the user
//! header of an `f32` slice of z-depths in metres, row-major. The service keeps the newest
//! frame (history 1) and overwrites when a reader is slow, so the bridge never waits.
//!
//! ```no_run
//! use robot_worker::camera::bridge::BusCameras;
//! use robot_worker::camera::CameraSource;
//! use robot_worker::config::RobotConfig;
//! let cfg = RobotConfig::load("deploy/robot.toml".as_ref()).unwrap();
//! let mut cams = BusCameras::open("my-run").unwrap();
//! let frame = cams.newest(&cfg.cameras[0], std::time::Duration::from_secs(1)).unwrap();
//! println!("{} x {}", frame.header.intrinsics.width, frame.header.intrinsics.height);
//! ```

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bus::{Bus, BusError, CameraPublisher, CameraSubscriber, Role};

use crate::camera::{CameraError, CameraFrame, CameraSource};
use crate::config::CameraConfig;

/// How often a waiting reader looks for a new frame.
const POLL: Duration = Duration::from_millis(1);
/// The largest frame a camera stream holds, pixels (640 × 480).
pub const MAX_PIXELS: usize = 640 * 480;

/// The camera bridge's streams of a run, read over the bus.
pub struct BusCameras {
    bus: Bus,
    streams: HashMap<String, CameraSubscriber>,
}

impl BusCameras {
    /// Joins the bus of `run` (the worker's run).
    pub fn open(run: &str) -> Result<Self, BusError> {
        Ok(BusCameras {
            bus: Bus::open(run, Role::Tool("robot-cameras"))?,
            streams: HashMap::new(),
        })
    }
}

impl CameraSource for BusCameras {
    fn newest(
        &mut self,
        camera: &CameraConfig,
        timeout: Duration,
    ) -> Result<CameraFrame, CameraError> {
        let closed = |e: BusError| CameraError::Closed {
            stream: camera.stream.clone(),
            detail: e.to_string(),
        };
        let sub = match self.streams.entry(camera.stream.clone()) {
            std::collections::hash_map::Entry::Occupied(o) => o.into_mut(),
            std::collections::hash_map::Entry::Vacant(v) => {
                v.insert(self.bus.camera_subscriber(&camera.stream).map_err(closed)?)
            }
        };
        // Only a frame captured after this call began shows the arm where it is now.
        let begun = schemas::unix_ns_now();
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = sub.newest().map_err(closed)?
                && s.header().timestamp_ns >= begun
            {
                return CameraFrame::new(*s.header(), s.depth().to_vec());
            }
            if Instant::now() >= deadline {
                return Err(CameraError::Timeout {
                    stream: camera.stream.clone(),
                    after: timeout,
                });
            }
            std::thread::sleep(POLL);
        }
    }
}

/// Why the bridge stopped.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error("camera bridge bus: {0}")]
    Bus(#[from] BusError),
    #[error("camera bridge source: {0}")]
    Camera(#[from] CameraError),
    /// `robot-worker camera-bridge` runs each camera's `source` command.
    #[error(
        "camera '{camera}' has no `source` in the robot configuration: set it to the command \
         that writes its EQDF frames (deploy/cameras/README.md), or run another bridge"
    )]
    NoSource { camera: String },
    #[error("camera '{camera}': its source failed {failures} times in a row, the last: {failure}")]
    Source {
        camera: String,
        failures: u32,
        failure: Box<crate::camera::sidecar::SourceFailure>,
    },
}

/// Each camera's `source` command, for `robot-worker camera-bridge`; the first camera
/// without one is the error.
pub fn sources(cameras: &[CameraConfig]) -> Result<Vec<&str>, BridgeError> {
    cameras
        .iter()
        .map(|c| {
            c.source.as_deref().ok_or_else(|| BridgeError::NoSource {
                camera: c.name.clone(),
            })
        })
        .collect()
}

/// Publishes a frame of every camera in `cameras`, taken from `source`, every `period` until
/// `stop` is set; returns the frames published. Call it on the thread that owns the bridge
/// (bus endpoints stay on the thread that made them).
pub fn run_bridge(
    run: &str,
    cameras: &[CameraConfig],
    source: &mut impl CameraSource,
    period: Duration,
    stop: &AtomicBool,
) -> Result<u64, BridgeError> {
    let bus = Bus::open(run, Role::Tool("camera-bridge"))?;
    let mut publishers: Vec<CameraPublisher> = cameras
        .iter()
        .map(|c| bus.camera_publisher(&c.stream, MAX_PIXELS))
        .collect::<Result<_, _>>()?;
    let mut published = 0;
    while !stop.load(Ordering::Relaxed) {
        let tick = Instant::now();
        for (cam, publisher) in cameras.iter().zip(&mut publishers) {
            let frame = source.newest(cam, period.max(Duration::from_secs(1)))?;
            publisher.publish(frame.header, frame.depth())?;
            published += 1;
        }
        std::thread::sleep(period.saturating_sub(tick.elapsed()));
    }
    Ok(published)
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::config::RobotConfig;
    use crate::fake::cameras::FakeCameras;
    use crate::fake::{FakeConfig, FakeUr5};

    /// Frames published by the bridge arrive intact, checked against the configuration, and a
    /// silent stream times out with its name.
    #[test]
    fn frames_cross_the_bus_intact_and_a_silent_stream_times_out() {
        let cfg = RobotConfig::from_toml_str(include_str!("../../../deploy/robot.toml")).unwrap();
        let run = format!("bridge-test-{}", std::process::id());
        let fake = FakeUr5::start(FakeConfig::for_tests()).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let bridge = {
            let (run, cams, scene, stop) =
                (run.clone(), cfg.cameras.clone(), fake.scene(), stop.clone());
            std::thread::spawn(move || {
                let mut source = FakeCameras::new(scene, 48);
                run_bridge(&run, &cams, &mut source, Duration::from_millis(20), &stop)
            })
        };
        let mut cams = BusCameras::open(&run).unwrap();
        let mut direct = FakeCameras::new(fake.scene(), 48);
        for cam in &cfg.cameras {
            let got = cams.newest(cam, Duration::from_secs(5)).unwrap();
            got.check_against(cam).unwrap();
            let want = direct.newest(cam, Duration::from_secs(1)).unwrap();
            assert_eq!(got.header.camera_id, cam.id);
            assert_eq!(got.header.intrinsics, want.header.intrinsics);
            assert_eq!(got.depth(), want.depth(), "{}: depth differs", cam.stream);
        }
        stop.store(true, Ordering::Relaxed);
        assert!(bridge.join().unwrap().unwrap() >= cfg.cameras.len() as u64);

        let silent = CameraConfig {
            stream: "camera/none/depth".into(),
            ..cfg.cameras[0].clone()
        };
        let err = cams.newest(&silent, Duration::from_millis(50)).unwrap_err();
        assert!(
            matches!(&err, CameraError::Timeout { stream, .. } if stream == "camera/none/depth"),
            "{err}"
        );
    }
}
