//! # heightmap
//!
//! Owns the observation geometry shared by the simulator and the real robot (paper §4;
//! `docs/REFERENCE.md` §4.2, `render_center`):
//!
//! - [`View`]: the gripper-centred orthographic grid — pixel size, which pixel sees which world
//!   point (row = world +x, column = world +y, the gripper at pixel `(side/2, side/2)`).
//! - [`project_points`]: a point cloud → the height map (depth below the gripper; points above
//!   gripper z − 1 cm removed; the highest point of a pixel wins; empty pixels filled from their
//!   nearest filled neighbour); [`project_sparse`] and [`fill_holes`] are its two halves.
//! - [`Camera`], [`DepthFrame`] and [`fuse`] / [`fuse_sparse`]: depth cameras with intrinsics
//!   and extrinsics (OpenCV camera frame, z-depth), back-projected and fused into the same map —
//!   the path the robot's two real cameras take.
//! - [`Fingers::draw`]: the gripper's two fingers drawn in at depth 0 with the measured aperture
//!   and yaw; [`add_goal_patch`]: Block Pushing's virtual goal.
//!
//! Must not know: physics engines, robot protocols, networks. All lengths are metres, angles
//! radians, positions in the world frame (z up).
//!
//! ```
//! use heightmap::{project_points, Fingers, View};
//!
//! // A 5 cm cube on the table, 3 cm in front (+x) of a gripper at 0.2 m.
//! let view = View::new(0.3, 128);
//! let gripper = [0.45, 0.0, 0.2];
//! let mut cloud = vec![];
//! for i in -60..=60 {
//!     for j in -60..=60 {
//!         let (x, y) = (0.45 + i as f32 * 0.0025, j as f32 * 0.0025);
//!         let on_cube = (x - 0.48).abs() <= 0.025 && y.abs() <= 0.025;
//!         cloud.push([x, y, if on_cube { 0.05 } else { 0.0 }]);
//!     }
//! }
//! let mut depth = project_points(&view, gripper, cloud).unwrap();
//! Fingers::PANDA.draw(&view, &mut depth, 0.0, 0.04);
//! let (row, col) = view.pixel_of(0.03, 0.0).unwrap();
//! assert!((depth[row * 128 + col] - 0.15).abs() < 1e-6); // the cube's top, 15 cm below
//! assert_eq!(depth[64 * 128 + (64 + 30)], 0.2); // the table beside the fingers
//! ```

mod camera;
mod fingers;

pub use camera::{Camera, DepthFrame, Intrinsics, fuse, fuse_sparse};
pub use fingers::{Fingers, add_goal_patch};

/// Points higher than the gripper minus this are removed (docs/REFERENCE.md §4.2 step 2), metres.
pub const CROP_BELOW_GRIPPER_M: f32 = 0.01;

/// ... but never below this height above the floor (the reference's max(gripper_z − 0.01,
/// 0.05)): an object a low gripper is about to grasp stays in view, instead of the whole map
/// going flat once the fingers are near the table. Metres.
pub const CROP_FLOOR_M: f32 = 0.05;

/// The side in pixels the reference's resolution is defined for: a view of `view_m` metres has
/// pixels of `view_m / 128` metres whatever the side (142-pixel maps see a wider area).
pub const REFERENCE_SIDE: usize = 128;

/// Why a height map could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HeightMapError {
    /// No point of the cloud fell inside the view below the crop height: the cameras see
    /// nothing there. Check the cameras' extrinsics and that the gripper is over the workspace.
    #[error("no point of the cloud lies inside the {side}x{side} view below the crop height")]
    NoPoints { side: usize },
    /// A depth frame's buffer does not match its intrinsics; fix the frame's producer.
    #[error("depth frame has {len} values, its intrinsics say {width}x{height}")]
    FrameSize {
        width: usize,
        height: usize,
        len: usize,
    },
}

/// The square, gripper-centred, axis-aligned grid of an observation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    /// Pixels per side (128, or 142 for the crop baselines).
    pub side: usize,
    /// Pixel size, metres.
    pub resolution_m: f32,
    /// Height of the floor (table or bin floor) in the frame of the points, metres: the crop
    /// keeps [`CROP_FLOOR_M`] above it in view.
    pub floor_z: f32,
}

impl View {
    /// A `side`-pixel view whose pixels are `view_m / 128` metres (0.3 m for Block Picking and
    /// Clutter Grasping, 0.45 m for Block Pushing and Block in Bowl).
    pub fn new(view_m: f32, side: usize) -> Self {
        View {
            side,
            resolution_m: view_m / REFERENCE_SIDE as f32,
            floor_z: 0.0,
        }
    }

    /// The same view over a floor at `floor_z` (the default is 0, the simulator's table).
    pub fn with_floor(self, floor_z: f32) -> Self {
        View { floor_z, ..self }
    }

    /// Points above this height are removed from a map taken with the gripper at height
    /// `gripper_z` (docs/REFERENCE.md §4.2 step 2): what is above the fingers, except near the
    /// floor.
    pub fn crop_height(&self, gripper_z: f32) -> f32 {
        (gripper_z - CROP_BELOW_GRIPPER_M).max(self.floor_z + CROP_FLOOR_M)
    }

    /// The centre pixel index on each axis, where the gripper is.
    pub fn centre(&self) -> usize {
        self.side / 2
    }

    /// Offset `(dx, dy)` in metres from the gripper of the centre of pixel `(row, col)`.
    pub fn pixel_offset(&self, row: usize, col: usize) -> (f32, f32) {
        let c = self.centre() as f32;
        (
            (row as f32 - c) * self.resolution_m,
            (col as f32 - c) * self.resolution_m,
        )
    }

    /// The pixel whose square holds the point at offset `(dx, dy)` from the gripper, if any.
    pub fn pixel_of(&self, dx: f32, dy: f32) -> Option<(usize, usize)> {
        let c = self.centre() as f32;
        let r = (dx / self.resolution_m + c).round();
        let k = (dy / self.resolution_m + c).round();
        let inside = |v: f32| v >= 0.0 && v < self.side as f32;
        (inside(r) && inside(k)).then_some((r as usize, k as usize))
    }

    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.side * self.side
    }

    /// True for a zero-sized view.
    pub fn is_empty(&self) -> bool {
        self.side == 0
    }
}

/// Projects world points top-down onto `view` around the gripper at `gripper` (x, y, z).
///
/// Returns row-major depths `gripper_z − z` of each pixel's highest point, at least 0; points
/// higher than [`View::crop_height`] are dropped, and pixels no point reached take the value of
/// the nearest pixel that one did ([`fill_holes`]). (The reference clips depths below 0 when it
/// stores them but acts on them unclipped; clipping here keeps training and acting alike.)
pub fn project_points(
    view: &View,
    gripper: [f32; 3],
    points: impl IntoIterator<Item = [f32; 3]>,
) -> Result<Vec<f32>, HeightMapError> {
    let mut depth = project_sparse(view, gripper, points);
    fill_holes(view.side, &mut depth)?;
    Ok(depth)
}

/// [`project_points`] without the hole filling: NaN where no point landed.
pub fn project_sparse(
    view: &View,
    gripper: [f32; 3],
    points: impl IntoIterator<Item = [f32; 3]>,
) -> Vec<f32> {
    let crop = view.crop_height(gripper[2]);
    let mut top = vec![f32::NEG_INFINITY; view.len()];
    for [x, y, z] in points {
        if z.is_nan() || z > crop {
            continue;
        }
        if let Some((r, c)) = view.pixel_of(x - gripper[0], y - gripper[1]) {
            let t = &mut top[r * view.side + c];
            *t = t.max(z);
        }
    }
    top.into_iter()
        .map(|z| {
            if z.is_finite() {
                (gripper[2] - z).max(0.0)
            } else {
                f32::NAN
            }
        })
        .collect()
}

/// Gives every NaN pixel of a `side`×`side` map the value of its nearest non-NaN pixel
/// (Euclidean distance in pixels, ties broken by scan order).
pub fn fill_holes(side: usize, values: &mut [f32]) -> Result<(), HeightMapError> {
    if values.iter().all(|v| !v.is_nan()) {
        return Ok(());
    }
    if values.iter().all(|v| v.is_nan()) {
        return Err(HeightMapError::NoPoints { side });
    }
    // Exact search in growing rings: the holes are a few pixels wide (camera shadows).
    let source = values.to_vec();
    for r in 0..side {
        for c in 0..side {
            if source[r * side + c].is_nan() {
                values[r * side + c] = nearest_filled(&source, side, r, c);
            }
        }
    }
    Ok(())
}

fn nearest_filled(source: &[f32], side: usize, r: usize, c: usize) -> f32 {
    let (r, c) = (r as isize, c as isize);
    let n = side as isize;
    let mut best: Option<(isize, f32)> = None;
    for radius in 1..n {
        // Ring of Chebyshev radius `radius`: any pixel beyond radius·√2 cannot beat a hit here.
        for dr in -radius..=radius {
            for dc in -radius..=radius {
                if dr.abs() != radius && dc.abs() != radius {
                    continue;
                }
                let (rr, cc) = (r + dr, c + dc);
                if rr < 0 || cc < 0 || rr >= n || cc >= n {
                    continue;
                }
                let v = source[(rr * n + cc) as usize];
                let d2 = dr * dr + dc * dc;
                if !v.is_nan() && best.is_none_or(|(b, _)| d2 < b) {
                    best = Some((d2, v));
                }
            }
        }
        if let Some((d2, v)) = best {
            // A farther ring can only be closer if its radius² < d2.
            if (radius + 1) * (radius + 1) > d2 {
                return v;
            }
        }
    }
    best.map_or(f32::NAN, |(_, v)| v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_resolutions() {
        assert!((View::new(0.3, 128).resolution_m - 0.002_343_75).abs() < 1e-9);
        assert!((View::new(0.45, 128).resolution_m - 0.003_515_625).abs() < 1e-9);
        // The crop baselines' 142 px keep the pixel size and see farther.
        assert_eq!(
            View::new(0.3, 142).resolution_m,
            View::new(0.3, 128).resolution_m
        );
    }

    #[test]
    fn rows_follow_world_x_and_columns_world_y() {
        let v = View::new(0.3, 128);
        let r = v.resolution_m;
        assert_eq!(v.pixel_of(0.0, 0.0), Some((64, 64)));
        assert_eq!(v.pixel_of(10.0 * r, 0.0), Some((74, 64)));
        assert_eq!(v.pixel_of(0.0, -5.0 * r), Some((64, 59)));
        assert_eq!(v.pixel_of(0.2, 0.0), None);
        let (dx, dy) = v.pixel_offset(74, 59);
        assert!((dx - 10.0 * r).abs() < 1e-7 && (dy + 5.0 * r).abs() < 1e-7);
    }

    #[test]
    fn a_low_gripper_still_sees_what_stands_near_the_floor() {
        let v = View::new(0.3, 8);
        let r = v.resolution_m;
        // Fingers 1.5 cm above the table of a 5 cm block: the block's top is above them.
        let g = [0.0, 0.0, 0.015];
        let pts = [[0.0, 0.0, 0.05], [r, 0.0, 0.0], [0.0, 0.0, 0.08]];
        let d = project_points(&v, g, pts).unwrap();
        assert_eq!(d[4 * 8 + 4], 0.0, "the block, clipped at depth 0");
        assert!((d[5 * 8 + 4] - 0.015).abs() < 1e-6, "the table");
        assert_eq!(v.crop_height(0.015), CROP_FLOOR_M);
        assert!((v.crop_height(0.2) - 0.19).abs() < 1e-6);
        // The floor rule follows the floor: a bin floor 10 cm below the frame's zero.
        let bin = v.with_floor(-0.1);
        assert!((bin.crop_height(-0.085) - (-0.05)).abs() < 1e-6);
        let d = project_points(
            &bin,
            [0.0, 0.0, -0.085],
            [[0.0, 0.0, -0.05], [r, 0.0, -0.1]],
        )
        .unwrap();
        assert_eq!(d[4 * 8 + 4], 0.0);
        assert!((d[5 * 8 + 4] - 0.015).abs() < 1e-6);
    }

    #[test]
    fn highest_point_wins_crop_removes_points_above_the_fingers_and_holes_fill() {
        let v = View::new(0.3, 8);
        let r = v.resolution_m;
        let g = [0.0, 0.0, 0.1];
        let pts = [
            [0.0, 0.0, 0.02],
            [0.0, 0.0, 0.03],
            [0.0, 0.0, 0.095], // above z − 1 cm: removed
            [r, 0.0, 0.01],
        ];
        let d = project_points(&v, g, pts).unwrap();
        assert!((d[4 * 8 + 4] - 0.07).abs() < 1e-6);
        assert!((d[5 * 8 + 4] - 0.09).abs() < 1e-6);
        // Row 7 is nearest to the pixel at row 5.
        assert!((d[7 * 8 + 4] - 0.09).abs() < 1e-6);
        assert!((d[0] - 0.07).abs() < 1e-6);
        assert_eq!(
            project_points(&v, g, [[0.0, 0.0, 0.5]]),
            Err(HeightMapError::NoPoints { side: 8 })
        );
    }
}
