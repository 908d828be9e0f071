//! # heightmap
//!
//! Owns the observation geometry shared by the simulator and the real robot: fusing depth
//! cameras (intrinsics + extrinsics) into a gripper-centred orthographic height map, and
//! drawing the gripper's fingers into it.
//!
//! Must not know: physics engines, robot protocols, networks.

/// Pixel size in metres of a `side`-pixel map covering `view_m` metres.
pub fn resolution_m(view_m: f32, side: usize) -> f32 {
    view_m / side as f32
}

#[cfg(test)]
mod tests {
    #[test]
    fn reference_resolutions() {
        assert!((super::resolution_m(0.3, 128) - 0.002_343_75).abs() < 1e-9);
    }
}
