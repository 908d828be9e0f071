//! Fake depth cameras for the fake UR5: a [`CameraSource`] that renders each configured
//! camera's z-depth image of the fake's scene from the configured extrinsics, exactly (no
//! noise), on every call: the fake's world ([`super::physics::Physics`]) renders itself. A
//! camera can be stopped to test the timeout.
//!
//! ```
//! use robot_worker::camera::CameraSource;
//! use robot_worker::config::RobotConfig;
//! use robot_worker::fake::cameras::FakeCameras;
//! use robot_worker::fake::{FakeConfig, FakeUr5};
//! let cfg = RobotConfig::from_toml_str(include_str!("../../../deploy/robot.toml")).unwrap();
//! let fake = FakeUr5::start(FakeConfig::for_tests()).unwrap();
//! let mut cams = FakeCameras::new(fake.scene(), 64);
//! let frame = cams.newest(&cfg.cameras[0], std::time::Duration::from_secs(1)).unwrap();
//! assert_eq!(frame.depth().len(), 64 * 64);
//! ```

use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use heightmap::Camera;

use super::FakeScene;
use crate::camera::{
    CameraError, CameraFrame, CameraSource, DepthFrameHeader, Extrinsics, FrameIntrinsics,
};
use crate::config::CameraConfig;

/// Vertical (and horizontal) field of view of the fake cameras, radians (the sim's).
pub const FOV_RAD: f32 = 1.15;

/// Streams stopped on purpose: their frames stop coming.
#[derive(Clone, Default)]
pub struct Stopper(Arc<Mutex<HashSet<String>>>);

impl Stopper {
    /// Stops (or restarts) the camera on `stream`.
    pub fn set_stopped(&self, stream: &str, stopped: bool) {
        let mut s = self.0.lock().unwrap_or_else(|e| e.into_inner());
        if stopped {
            s.insert(stream.to_owned());
        } else {
            s.remove(stream);
        }
    }

    fn is_stopped(&self, stream: &str) -> bool {
        self.0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .contains(stream)
    }
}

/// Renders the fake's scene for each configured camera.
pub struct FakeCameras {
    scene: FakeScene,
    side: usize,
    sequence: u64,
    stopper: Stopper,
}

impl FakeCameras {
    /// Square `side`-pixel cameras with [`FOV_RAD`], each at its configured extrinsics.
    pub fn new(scene: FakeScene, side: usize) -> Self {
        FakeCameras {
            scene,
            side,
            sequence: 0,
            stopper: Stopper::default(),
        }
    }

    /// A handle that stops and restarts streams.
    pub fn stopper(&self) -> Stopper {
        self.stopper.clone()
    }

    /// The intrinsics every fake camera has.
    pub fn intrinsics(&self) -> FrameIntrinsics {
        let f = (self.side as f32 / 2.0) / (FOV_RAD / 2.0).tan();
        let c = (self.side as f32 - 1.0) / 2.0;
        FrameIntrinsics {
            width: self.side as u32,
            height: self.side as u32,
            fx: f,
            fy: f,
            cx: c,
            cy: c,
        }
    }

    /// The z-depth image `extrinsics` sees now (NaN where nothing is within range).
    pub fn render(&self, extrinsics: &Extrinsics) -> Vec<f32> {
        let k = self.intrinsics();
        let camera = Camera {
            intrinsics: heightmap::Intrinsics {
                width: self.side,
                height: self.side,
                fx: k.fx,
                fy: k.fy,
                cx: k.cx,
                cy: k.cy,
            },
            rotation: extrinsics.rotation,
            position: extrinsics.position,
        };
        self.scene.render(&camera)
    }
}

impl CameraSource for FakeCameras {
    fn newest(
        &mut self,
        camera: &CameraConfig,
        timeout: Duration,
    ) -> Result<CameraFrame, CameraError> {
        if self.stopper.is_stopped(&camera.stream) {
            thread::sleep(timeout);
            return Err(CameraError::Timeout {
                stream: camera.stream.clone(),
                after: timeout,
            });
        }
        self.sequence += 1;
        let header = DepthFrameHeader {
            camera_id: camera.id,
            sequence: self.sequence,
            timestamp_ns: SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64),
            intrinsics: self.intrinsics(),
            extrinsics: camera.extrinsics,
            ..Default::default()
        };
        CameraFrame::new(header, self.render(&camera.extrinsics))
    }
}
