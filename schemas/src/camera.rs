//! Depth frames from the camera bridge (docs/ROBOT.md §9): the header of one frame, its
//! pinhole intrinsics and its camera → robot-base extrinsics. The conventions (OpenCV camera
//! frame, z-depth in metres, rotation by columns) are documented with the fusion in
//! `robot-worker`'s `camera` module; the format of the extrinsics in `deploy/robot.toml` is
//! [`Extrinsics`] as TOML.
//!
//! ```
//! use schemas::camera::{DepthFrameHeader, Extrinsics};
//! let h = DepthFrameHeader { camera_id: 1, sequence: 7, ..Default::default() };
//! assert_eq!(h.extrinsics, Extrinsics::IDENTITY);
//! assert_eq!(std::mem::size_of::<DepthFrameHeader>(), 120);
//! ```

use serde::{Deserialize, Serialize};

use crate::Stamp;

/// Largest position difference between two extrinsics of the same calibration, metres.
pub const EXTRINSICS_POSITION_TOL_M: f32 = 1e-3;
/// Largest difference of one rotation matrix entry between two of the same calibration.
pub const EXTRINSICS_ROTATION_TOL: f32 = 1e-3;

/// Pinhole intrinsics of the depth image, pixels.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct FrameIntrinsics {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal lengths, pixels.
    pub fx: f32,
    pub fy: f32,
    /// Principal point, pixels (column, row).
    pub cx: f32,
    pub cy: f32,
}

/// Camera → robot base transform (see the module doc for the convention).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Extrinsics {
    /// Row-major 3×3; column j is the camera's axis j in base coordinates.
    pub rotation: [[f32; 3]; 3],
    /// The optical centre in the base frame, metres.
    pub position: [f32; 3],
}

impl Extrinsics {
    /// The camera frame is the base frame.
    pub const IDENTITY: Extrinsics = Extrinsics {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        position: [0.0; 3],
    };

    /// Why this is not a rigid transform (finite, orthonormal, det +1, within 3 m), if it is not.
    pub fn defect(&self) -> Option<String> {
        let r = &self.rotation;
        if r.iter()
            .flatten()
            .chain(&self.position)
            .any(|v| !v.is_finite())
        {
            return Some("not finite".into());
        }
        for i in 0..3 {
            for j in 0..3 {
                let dot: f32 = (0..3).map(|k| r[k][i] * r[k][j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                if (dot - want).abs() > 1e-3 {
                    return Some(format!(
                        "rotation columns {i} and {j} are not orthonormal (dot {dot:.4})"
                    ));
                }
            }
        }
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        if det < 0.0 {
            return Some("rotation is a reflection (det −1)".into());
        }
        if self.position.iter().any(|v| v.abs() > 3.0) {
            return Some(format!(
                "position {:?} is more than 3 m from the base",
                self.position
            ));
        }
        None
    }

    /// Equal within [`EXTRINSICS_POSITION_TOL_M`] and [`EXTRINSICS_ROTATION_TOL`]: the same
    /// calibration.
    pub fn matches(&self, other: &Extrinsics) -> bool {
        let rot = self
            .rotation
            .iter()
            .flatten()
            .zip(other.rotation.iter().flatten())
            .all(|(a, b)| (a - b).abs() <= EXTRINSICS_ROTATION_TOL);
        let pos = self
            .position
            .iter()
            .zip(&other.position)
            .all(|(a, b)| (a - b).abs() <= EXTRINSICS_POSITION_TOL_M);
        rot && pos
    }
}

/// The fixed-size part of a depth frame: who took it, when, and with which calibration. On
/// the bus it travels as the user header of a `[f32]` slice of `width × height` depths.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthFrameHeader {
    /// Filled in by the bus on send.
    pub stamp: Stamp,
    /// The bridge's camera id (`cameras[].id` in `deploy/robot.toml`).
    pub camera_id: u32,
    /// Reserved, always 0 (keeps `sequence` 8-byte aligned without implicit padding).
    pub reserved: u32,
    /// Per-camera frame counter, increasing by 1 per frame (a gap = dropped frames).
    pub sequence: u64,
    /// Capture time, nanoseconds since the Unix epoch (the bridge host's clock).
    pub timestamp_ns: u64,
    pub intrinsics: FrameIntrinsics,
    pub extrinsics: Extrinsics,
}

impl Default for DepthFrameHeader {
    fn default() -> Self {
        DepthFrameHeader {
            stamp: Stamp::default(),
            camera_id: 0,
            reserved: 0,
            sequence: 0,
            timestamp_ns: 0,
            intrinsics: FrameIntrinsics::default(),
            extrinsics: Extrinsics::IDENTITY,
        }
    }
}
