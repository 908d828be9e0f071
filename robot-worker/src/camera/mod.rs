//! Depth cameras: the frame message the camera bridge sends, the [`CameraSource`] the `Env`
//! reads frames from, the extrinsics format of `deploy/robot.toml`, and the fusion of all
//! cameras into the gripper-centred height map of the observation (docs/ROBOT.md §9).
//!
//! No vendor SDK is linked here: a small bridge process next to the camera drivers publishes
//! [`CameraFrame`]s (on the bus, later; the header is plain `#[repr(C)]` data and the depth a
//! flat `f32` slice, so it travels zero-copy as a typed header beside a slice).
//!
//! # Frames and units
//! - Camera frame as in OpenCV (and [`heightmap::Camera`]): x right, y down, z forward along
//!   the optical axis; pixel `(u, v)` = column `u`, row `v`, pixel centres at integers.
//! - Depth: z-depth in the camera frame (what depth cameras report, not the ray length),
//!   metres, row-major `height × width`; `0`, negative or non-finite = no measurement.
//!   A bridge for a camera with 16-bit millimetres multiplies by 0.001.
//! - Extrinsics: camera → robot base. `rotation` holds, **by columns**, the camera's x, y and
//!   z axes in base coordinates (`p_base = rotation · p_cam + position`); `position` is the
//!   optical centre in the base frame, metres. If depth is registered to colour, the colour
//!   camera's intrinsics and extrinsics apply.
//!
//! # The extrinsics file format
//! The extrinsics live in `deploy/robot.toml`, one `[cameras.extrinsics]` table under each
//! `[[cameras]]` entry (unknown keys are refused), from hand-eye or checkerboard calibration:
//!
//! ```toml
//! [[cameras]]
//! name = "structure"
//! id = 0                           # the bridge's camera id, unique
//! stream = "camera/structure/depth"
//! [cameras.extrinsics]
//! rotation = [[0.0, -0.7071, 0.7071], [-1.0, 0.0, 0.0], [0.0, -0.7071, -0.7071]]
//! position = [-0.50, -0.55, 0.45]
//! ```
//!
//! The bridge stamps each frame with the extrinsics it was given; the worker refuses a frame
//! whose extrinsics differ from the configured ones by more than 1 mm or 0.001 in any matrix
//! entry, so a stale calibration on either side is caught rather than fused.
//!
//! # Fusion
//! [`fuse_observation`] back-projects every frame ([`heightmap::DepthFrame::points`]), keeps
//! the points inside the active bin's rectangle (and above the floor minus 2 cm), adds a fake
//! floor at the bin floor's height on every map pixel outside the bin (so what the cameras
//! cannot see there is floor, not noise), projects top-down with [`heightmap::project_points`]
//! (points above the gripper − 1 cm removed, highest point per cell, holes filled from the
//! nearest pixel) and draws the fingers with [`heightmap::Fingers::draw`]: the format of the
//! sim's observation (`schemas::Observation`, row = base +x, column = base +y, depth =
//! gripper z − surface z).
//!
//! ```
//! use robot_worker::camera::{CameraFrame, DepthFrameHeader, Extrinsics, FrameIntrinsics};
//! let header = DepthFrameHeader {
//!     camera_id: 0,
//!     sequence: 1,
//!     timestamp_ns: 0,
//!     intrinsics: FrameIntrinsics { width: 2, height: 1, fx: 1.0, fy: 1.0, cx: 0.5, cy: 0.0 },
//!     extrinsics: Extrinsics::IDENTITY,
//!     ..Default::default()
//! };
//! let frame = CameraFrame::new(header, vec![1.0, 1.0]).unwrap();
//! let points: Vec<_> = frame.to_heightmap().unwrap().points().unwrap().collect();
//! assert_eq!(points, vec![[-0.5, 0.0, 1.0], [0.5, 0.0, 1.0]]);
//! ```

pub mod bridge;
pub mod sidecar;

use std::time::Duration;

use heightmap::{Camera, DepthFrame, Fingers, HeightMapError, Intrinsics, View};

pub use schemas::camera::{DepthFrameHeader, Extrinsics, FrameIntrinsics};

use crate::config::{BinConfig, CameraConfig};

/// Points this far below the bin floor are noise (or the table under a bin edge), metres.
const BELOW_FLOOR_M: f32 = 0.02;

/// The extrinsics of a [`heightmap::Camera`]'s pose.
pub fn extrinsics_of(c: &Camera) -> Extrinsics {
    Extrinsics {
        rotation: c.rotation,
        position: c.position,
    }
}

/// One depth image from the bridge: the header and `width × height` depths (metres, row-major).
#[derive(Clone, Debug, PartialEq)]
pub struct CameraFrame {
    pub header: DepthFrameHeader,
    depth: Vec<f32>,
}

/// A camera that cannot be read or a frame that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// No new frame within the timeout: check that the camera bridge runs and publishes on
    /// this stream (and that the camera is plugged in).
    #[error("camera stream {stream}: no new depth frame within {after:?}")]
    Timeout { stream: String, after: Duration },
    /// The depth buffer does not match the header's size: fix the bridge.
    #[error("camera {camera_id}: depth has {len} values, header says {width}x{height}")]
    Size {
        camera_id: u32,
        width: u32,
        height: u32,
        len: usize,
    },
    /// The frame's intrinsics are not usable (zero or non-finite focal length, empty image).
    #[error("camera {camera_id}: unusable intrinsics {intrinsics:?}")]
    Intrinsics {
        camera_id: u32,
        intrinsics: FrameIntrinsics,
    },
    /// The frame came from another camera than the stream's configured id: fix the bridge's ids.
    #[error("camera stream {stream}: frame from camera {got}, expected {expected}")]
    WrongCamera {
        stream: String,
        expected: u32,
        got: u32,
    },
    /// The bridge and `deploy/robot.toml` disagree on the calibration: recalibrate or update
    /// one of them; fusing with either would misplace every point.
    #[error(
        "camera stream {stream}: the frame's extrinsics differ from deploy/robot.toml \
         (frame {frame:?}, configured {configured:?})"
    )]
    ExtrinsicsMismatch {
        stream: String,
        frame: Extrinsics,
        configured: Extrinsics,
    },
    /// The source is closed (the bridge went away for good): restart the bridge.
    #[error("camera stream {stream}: closed ({detail})")]
    Closed { stream: String, detail: String },
}

impl CameraFrame {
    /// A frame, checked for its size and intrinsics.
    pub fn new(header: DepthFrameHeader, depth: Vec<f32>) -> Result<Self, CameraError> {
        let k = header.intrinsics;
        let n = k.width as usize * k.height as usize;
        if depth.len() != n {
            return Err(CameraError::Size {
                camera_id: header.camera_id,
                width: k.width,
                height: k.height,
                len: depth.len(),
            });
        }
        let focal_ok = |f: f32| f.is_finite() && f > 0.0;
        if n == 0 || !focal_ok(k.fx) || !focal_ok(k.fy) || !k.cx.is_finite() || !k.cy.is_finite() {
            return Err(CameraError::Intrinsics {
                camera_id: header.camera_id,
                intrinsics: k,
            });
        }
        Ok(CameraFrame { header, depth })
    }

    /// Depths, metres, row-major.
    pub fn depth(&self) -> &[f32] {
        &self.depth
    }

    /// The frame as the `heightmap` crate's type (the depth is copied).
    pub fn to_heightmap(&self) -> Result<DepthFrame, CameraError> {
        let k = self.header.intrinsics;
        let e = self.header.extrinsics;
        Ok(DepthFrame {
            camera: Camera {
                intrinsics: Intrinsics {
                    width: k.width as usize,
                    height: k.height as usize,
                    fx: k.fx,
                    fy: k.fy,
                    cx: k.cx,
                    cy: k.cy,
                },
                rotation: e.rotation,
                position: e.position,
            },
            depth: self.depth.clone(),
        })
    }

    /// Refuses a frame that is not the configured camera's or carries another calibration.
    pub fn check_against(&self, cam: &CameraConfig) -> Result<(), CameraError> {
        if self.header.camera_id != cam.id {
            return Err(CameraError::WrongCamera {
                stream: cam.stream.clone(),
                expected: cam.id,
                got: self.header.camera_id,
            });
        }
        if !self.header.extrinsics.matches(&cam.extrinsics) {
            return Err(CameraError::ExtrinsicsMismatch {
                stream: cam.stream.clone(),
                frame: self.header.extrinsics,
                configured: cam.extrinsics,
            });
        }
        Ok(())
    }
}

/// Where the `Env` gets its depth frames: the camera bridge (over the bus) on the robot, or
/// rendered frames against the fake UR5.
pub trait CameraSource {
    /// The newest frame of `camera` captured after this call began (so after the arm
    /// stopped), waiting at most `timeout`; [`CameraError::Timeout`] names the stream.
    fn newest(
        &mut self,
        camera: &CameraConfig,
        timeout: Duration,
    ) -> Result<CameraFrame, CameraError>;
}

/// Why the fused height map could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FusionError {
    /// A frame could not be used: see the camera error.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// The height map failed (no point in view, a frame of the wrong size): check the
    /// extrinsics and that the gripper is over the bin.
    #[error("height map: {0}")]
    HeightMap(#[from] HeightMapError),
}

/// Where the gripper is, for the map: TCP position (base frame, metres), yaw about base +z
/// (radians) and each finger's distance from the gripper axis (metres, measured).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripperView {
    pub position: [f32; 3],
    pub yaw: f32,
    pub finger_offset_m: f32,
}

/// The scene the map is cropped to: the active bin and its floor height.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Crop {
    /// Bin centre x, y, metres.
    pub center: [f32; 2],
    /// Bin inner size along x, y, metres.
    pub size: [f32; 2],
    /// The bin floor's height, base frame, metres.
    pub floor_z: f32,
}

impl Crop {
    /// The crop of a configured bin.
    pub fn of_bin(bin: &BinConfig, floor_z: f64) -> Self {
        Crop {
            center: [bin.center[0] as f32, bin.center[1] as f32],
            size: [bin.size[0] as f32, bin.size[1] as f32],
            floor_z: floor_z as f32,
        }
    }

    /// True when `(x, y)` lies inside the bin (boundary included).
    pub fn contains(&self, x: f32, y: f32) -> bool {
        (x - self.center[0]).abs() <= self.size[0] / 2.0
            && (y - self.center[1]).abs() <= self.size[1] / 2.0
    }
}

/// Fuses frames into the observation's height map (see the module doc), fingers drawn.
pub fn fuse_observation(
    view: &View,
    gripper: &GripperView,
    crop: &Crop,
    fingers: &Fingers,
    frames: &[CameraFrame],
) -> Result<Vec<f32>, FusionError> {
    let mut depth = fuse_scene(view, gripper.position, crop, frames)?;
    fingers.draw(view, &mut depth, gripper.yaw, gripper.finger_offset_m);
    Ok(depth)
}

/// [`fuse_observation`] without the fingers: the scene's depth below `gripper`.
pub fn fuse_scene(
    view: &View,
    gripper: [f32; 3],
    crop: &Crop,
    frames: &[CameraFrame],
) -> Result<Vec<f32>, FusionError> {
    let lowest = crop.floor_z - BELOW_FLOOR_M;
    let mut cloud = Vec::new();
    for f in frames {
        let hm = f.to_heightmap()?;
        cloud.extend(
            hm.points()?
                .filter(|p| p[2] >= lowest && crop.contains(p[0], p[1])),
        );
    }
    for row in 0..view.side {
        for col in 0..view.side {
            let (dx, dy) = view.pixel_offset(row, col);
            let (x, y) = (gripper[0] + dx, gripper[1] + dy);
            if !crop.contains(x, y) {
                cloud.push([x, y, crop.floor_z]);
            }
        }
    }
    Ok(heightmap::project_points(
        &view.with_floor(crop.floor_z),
        gripper,
        cloud,
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(w: u32, h: u32) -> DepthFrameHeader {
        DepthFrameHeader {
            camera_id: 3,
            sequence: 0,
            timestamp_ns: 0,
            intrinsics: FrameIntrinsics {
                width: w,
                height: h,
                fx: 10.0,
                fy: 10.0,
                cx: 1.0,
                cy: 1.0,
            },
            extrinsics: Extrinsics::IDENTITY,
            ..Default::default()
        }
    }

    #[test]
    fn frames_of_the_wrong_size_or_with_bad_intrinsics_are_refused() {
        assert!(matches!(
            CameraFrame::new(header(3, 3), vec![1.0; 8]),
            Err(CameraError::Size { len: 8, .. })
        ));
        let mut h = header(3, 3);
        h.intrinsics.fx = 0.0;
        assert!(matches!(
            CameraFrame::new(h, vec![1.0; 9]),
            Err(CameraError::Intrinsics { camera_id: 3, .. })
        ));
    }

    #[test]
    fn extrinsics_defects_are_named() {
        assert_eq!(Extrinsics::IDENTITY.defect(), None);
        let mut e = Extrinsics::IDENTITY;
        e.rotation[0][0] = -1.0;
        assert!(e.defect().unwrap().contains("reflection"));
        e.rotation[0][0] = 2.0;
        assert!(e.defect().unwrap().contains("orthonormal"));
        let far = Extrinsics {
            position: [5.0, 0.0, 0.0],
            ..Extrinsics::IDENTITY
        };
        assert!(far.defect().unwrap().contains("3 m"));
    }

    #[test]
    fn a_looking_down_camera_sees_a_flat_floor_at_its_height() {
        // A camera 0.5 m above the floor at z = −0.1, looking straight down.
        let cam = Camera::look_at(
            [0.0, 0.0, 0.4],
            [0.0, 0.0, -0.1],
            [1.0, 0.0, 0.0],
            1.2,
            64,
            64,
        );
        let k = cam.intrinsics;
        let h = DepthFrameHeader {
            camera_id: 0,
            sequence: 0,
            timestamp_ns: 0,
            intrinsics: FrameIntrinsics {
                width: 64,
                height: 64,
                fx: k.fx,
                fy: k.fy,
                cx: k.cx,
                cy: k.cy,
            },
            extrinsics: extrinsics_of(&cam),
            ..Default::default()
        };
        let f = CameraFrame::new(h, vec![0.5; 64 * 64]).unwrap();
        let view = View::new(0.3, 32);
        let crop = Crop {
            center: [0.0, 0.0],
            size: [0.1, 0.1],
            floor_z: -0.1,
        };
        let d = fuse_scene(&view, [0.0, 0.0, 0.1], &crop, &[f]).unwrap();
        assert!(d.iter().all(|v| (v - 0.2).abs() < 1e-4), "{d:?}");
    }
}
