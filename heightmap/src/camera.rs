//! Pinhole depth cameras and their fusion into one height map.
//!
//! Camera frame as in OpenCV: x right, y down, z forward (the optical axis); pixel `(u, v)` is
//! column `u`, row `v`, with pixel centres at integer coordinates. A depth value is the
//! z-coordinate in the camera frame (what depth cameras report), metres.

use crate::{HeightMapError, View, fill_holes, project_sparse};

/// Pinhole intrinsics, pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub width: usize,
    pub height: usize,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

/// A depth camera: intrinsics and its pose (camera → world).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    /// Columns are the camera's x, y and z axes in world coordinates.
    pub rotation: [[f32; 3]; 3],
    /// The optical centre in the world, metres.
    pub position: [f32; 3],
}

/// One depth image and the camera that took it. Non-finite or non-positive depths are
/// missing measurements.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthFrame {
    pub camera: Camera,
    /// Row-major, `height × width`, metres.
    pub depth: Vec<f32>,
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalized(a: [f32; 3]) -> [f32; 3] {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

impl Camera {
    /// A camera at `eye` looking at `target`, with world `up` pointing up in the image, a
    /// vertical field of view of `vfov_rad` and square pixels.
    pub fn look_at(
        eye: [f32; 3],
        target: [f32; 3],
        up: [f32; 3],
        vfov_rad: f32,
        width: usize,
        height: usize,
    ) -> Camera {
        let z = normalized(sub(target, eye));
        let x = normalized(cross(z, up));
        let y = cross(z, x);
        let f = (height as f32 / 2.0) / (vfov_rad / 2.0).tan();
        Camera {
            intrinsics: Intrinsics {
                width,
                height,
                fx: f,
                fy: f,
                cx: (width as f32 - 1.0) / 2.0,
                cy: (height as f32 - 1.0) / 2.0,
            },
            rotation: [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]],
            position: eye,
        }
    }

    /// World direction of pixel `(u, v)`'s ray, scaled so that its camera-frame z is 1: the
    /// world point at depth `d` is `position + d · ray(u, v)`.
    pub fn ray(&self, u: usize, v: usize) -> [f32; 3] {
        let k = &self.intrinsics;
        let d = [(u as f32 - k.cx) / k.fx, (v as f32 - k.cy) / k.fy, 1.0];
        let r = &self.rotation;
        std::array::from_fn(|i| r[i][0] * d[0] + r[i][1] * d[1] + r[i][2] * d[2])
    }
}

impl DepthFrame {
    /// The frame's valid measurements as world points.
    pub fn points(&self) -> Result<impl Iterator<Item = [f32; 3]> + '_, HeightMapError> {
        let k = &self.camera.intrinsics;
        if self.depth.len() != k.width * k.height {
            return Err(HeightMapError::FrameSize {
                width: k.width,
                height: k.height,
                len: self.depth.len(),
            });
        }
        let p = self.camera.position;
        Ok(self.depth.iter().enumerate().filter_map(move |(i, &d)| {
            if !d.is_finite() || d <= 0.0 {
                return None;
            }
            let ray = self.camera.ray(i % k.width, i / k.width);
            Some(std::array::from_fn(|j| p[j] + d * ray[j]))
        }))
    }
}

/// Fuses depth frames into the gripper-centred height map of `view` (docs/REFERENCE.md §4.2): every
/// frame is back-projected to world points and the union projected as by [`crate::project_points`].
pub fn fuse(
    view: &View,
    gripper: [f32; 3],
    frames: &[DepthFrame],
) -> Result<Vec<f32>, HeightMapError> {
    let mut depth = fuse_sparse(view, gripper, frames)?;
    fill_holes(view.side, &mut depth)?;
    Ok(depth)
}

/// [`fuse`] without the hole filling: NaN where no camera saw the pixel.
pub fn fuse_sparse(
    view: &View,
    gripper: [f32; 3],
    frames: &[DepthFrame],
) -> Result<Vec<f32>, HeightMapError> {
    let mut cloud = Vec::new();
    for f in frames {
        cloud.extend(f.points()?);
    }
    Ok(project_sparse(view, gripper, cloud))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera looking down at a flat table at z = 0 sees it at depth = its height.
    #[test]
    fn back_projection_of_a_flat_table_lands_on_the_table() {
        let cam = Camera::look_at(
            [0.4, 0.3, 0.6],
            [0.4, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            1.0,
            64,
            48,
        );
        // Ray-plane intersection gives each pixel's z-depth.
        let mut depth = Vec::new();
        for v in 0..48 {
            for u in 0..64 {
                let r = cam.ray(u, v);
                depth.push(-cam.position[2] / r[2]);
            }
        }
        let frame = DepthFrame { camera: cam, depth };
        for p in frame.points().unwrap() {
            assert!(p[2].abs() < 1e-5, "{p:?}");
        }
        // The image centre looks at the target.
        let c = cam.ray(32, 24);
        let t = -cam.position[2] / c[2];
        assert!((cam.position[0] + t * c[0] - 0.4).abs() < 0.01);
        assert!((cam.position[1] + t * c[1]).abs() < 0.01);
        // Up in the world is up in the image: row 0 looks farther away (+y side is the camera).
        assert!(cam.ray(32, 0)[2] > cam.ray(32, 47)[2]);
    }

    #[test]
    fn fusion_rejects_a_frame_of_the_wrong_size() {
        let cam = Camera::look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 1.0, 4, 4);
        let frame = DepthFrame {
            camera: cam,
            depth: vec![1.0; 15],
        };
        let err = fuse(&View::new(0.3, 16), [0.0, 0.0, 0.2], &[frame]).unwrap_err();
        assert!(matches!(err, HeightMapError::FrameSize { len: 15, .. }));
    }
}
