//! Fake depth cameras for the fake UR5: a [`CameraSource`] that renders each configured
//! camera's z-depth image of the fake's scene from the configured extrinsics, exactly (no
//! noise), on every call. With the kinematic arm the scene is the floor plane at `floor_z`,
//! the block, and the gripper as a box above the TCP; with a physical world
//! ([`super::physics::Physics`]) the world renders itself. A camera can be stopped to test the
//! timeout.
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
/// Half the side of the gripper's box around the TCP, metres.
const GRIPPER_HALF_M: f64 = 0.045;
/// Height of the gripper's box above the TCP, metres.
const GRIPPER_HEIGHT_M: f64 = 0.15;
/// Rays that meet nothing within this distance see nothing, metres.
const MAX_RANGE_M: f64 = 3.0;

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
        if let Some(depth) = self.scene.render(&camera) {
            return depth;
        }
        let snap = self.scene.snapshot();
        let floor = self.scene.floor_z();
        let tcp = snap.pose;
        let gripper = (
            [tcp[0] - GRIPPER_HALF_M, tcp[1] - GRIPPER_HALF_M, tcp[2]],
            [
                tcp[0] + GRIPPER_HALF_M,
                tcp[1] + GRIPPER_HALF_M,
                tcp[2] + GRIPPER_HEIGHT_M,
            ],
        );
        let mut boxes = vec![gripper];
        boxes.extend(snap.block.map(|b| b.aabb()));
        let o = extrinsics.position.map(f64::from);
        let mut depth = Vec::with_capacity(self.side * self.side);
        for v in 0..self.side {
            for u in 0..self.side {
                // Camera-frame z of `ray` is 1, so the hit's ray parameter is its z-depth.
                let ray = camera.ray(u, v).map(f64::from);
                let mut t = MAX_RANGE_M;
                if ray[2] < 0.0 {
                    t = t.min((floor - o[2]) / ray[2]);
                }
                for (lo, hi) in &boxes {
                    if let Some(hit) = slab(o, ray, *lo, *hi) {
                        t = t.min(hit);
                    }
                }
                depth.push(if t < MAX_RANGE_M { t as f32 } else { f32::NAN });
            }
        }
        depth
    }
}

/// The entry parameter of a ray into an axis-aligned box, if it enters ahead of the origin.
fn slab(o: [f64; 3], d: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> Option<f64> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for i in 0..3 {
        if d[i].abs() < 1e-12 {
            if o[i] < lo[i] || o[i] > hi[i] {
                return None;
            }
            continue;
        }
        let (a, b) = ((lo[i] - o[i]) / d[i], (hi[i] - o[i]) / d[i]);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t0 <= t1 && t0 > 0.0).then_some(t0)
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
