//! The two renderers of the observation's height map, and the top view for pictures.
//!
//! - [`Renderer::RayCast`]: one vertical ray per pixel from gripper z − 1 cm down, skipping the
//!   gripper's colliders — the orthographic map directly.
//! - [`Renderer::Cameras`]: two perspective depth cameras at 45° elevation on either side of
//!   the workspace (the reference's `render_center` places two side cameras), each frame
//!   ray-cast pixel by pixel and then fused by [`heightmap::fuse`] — the same code the robot's
//!   real cameras go through.

use heightmap::{Camera, DepthFrame, HeightMapError, View};

use crate::scene::Scene;

/// Which renderer makes the observation's height map.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Renderer {
    /// Vertical ray casts (fast; the default).
    #[default]
    RayCast,
    /// Two 45° perspective depth cameras fused into the map.
    Cameras,
}

/// Image side of each simulated depth camera, pixels.
pub const CAMERA_PIXELS: usize = 480;
/// Distance of each camera from the workspace centre, metres.
const CAMERA_DISTANCE_M: f32 = 0.75;
/// Vertical field of view, radians (covers the 0.45 m view around any gripper position).
const CAMERA_FOV_RAD: f32 = 1.15;

/// Orthographic ray-cast depth below the gripper at `gripper`, row-major.
pub fn raycast(scene: &Scene, view: &View, gripper: [f32; 3]) -> Vec<f32> {
    let query = scene.query();
    let top = view.crop_height(gripper[2]);
    let mut depth = Vec::with_capacity(view.len());
    for row in 0..view.side {
        for col in 0..view.side {
            let (dx, dy) = view.pixel_offset(row, col);
            let z = scene.surface_z(&query, gripper[0] + dx, gripper[1] + dy, top);
            depth.push((gripper[2] - z).max(0.0));
        }
    }
    depth
}

/// The two cameras: at 45° elevation on the +y and −y sides of the workspace centre, looking at
/// it with world +z up in the image.
pub fn cameras(centre: [f32; 2]) -> [Camera; 2] {
    let d = CAMERA_DISTANCE_M * std::f32::consts::FRAC_1_SQRT_2;
    let target = [centre[0], centre[1], 0.0];
    [1.0f32, -1.0].map(|side| {
        Camera::look_at(
            [centre[0], centre[1] + side * d, d],
            target,
            [0.0, 0.0, 1.0],
            CAMERA_FOV_RAD,
            CAMERA_PIXELS,
            CAMERA_PIXELS,
        )
    })
}

/// What `camera` sees of the scene without the gripper: z-depth per pixel, NaN where a ray
/// meets nothing within 3 m.
pub fn depth_frame(scene: &Scene, camera: Camera) -> DepthFrame {
    let query = scene.query();
    let k = camera.intrinsics;
    let mut depth = Vec::with_capacity(k.width * k.height);
    for v in 0..k.height {
        for u in 0..k.width {
            let hit = Scene::cast(&query, camera.position, camera.ray(u, v), 3.0);
            depth.push(hit.unwrap_or(f32::NAN));
        }
    }
    DepthFrame { camera, depth }
}

/// The height map from the two cameras, fused (NaN-free).
pub fn fused(scene: &Scene, view: &View, gripper: [f32; 3]) -> Result<Vec<f32>, HeightMapError> {
    let frames = cameras(scene.workspace().centre()).map(|c| depth_frame(scene, c));
    heightmap::fuse(view, gripper, &frames)
}

/// A top-down height picture of `extent_m` × `extent_m` around the workspace centre at
/// `side` pixels, gripper included: heights in metres above the table.
pub fn top_view(scene: &Scene, side: usize, extent_m: f32) -> Vec<f32> {
    let query = scene.query_all();
    let c = scene.workspace().centre();
    let res = extent_m / side as f32;
    let mut out = Vec::with_capacity(side * side);
    for row in 0..side {
        for col in 0..side {
            let x = c[0] + (row as f32 + 0.5 - side as f32 / 2.0) * res;
            let y = c[1] + (col as f32 + 0.5 - side as f32 / 2.0) * res;
            out.push(scene.surface_z(&query, x, y, 0.5));
        }
    }
    out
}
