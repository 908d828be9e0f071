//! What is drawn into the map on top of the scene: the fingers and Block Pushing's goal.

use crate::View;

/// The footprint of a parallel-jaw gripper's two fingers seen from above, in the gripper frame:
/// the fingers close along the gripper's local x axis, which is world x rotated by the yaw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fingers {
    /// Finger extent along the closing axis, metres.
    pub thickness_m: f32,
    /// Finger extent across the closing axis, metres.
    pub width_m: f32,
}

impl Fingers {
    /// Panda-like fingers, the size the reference draws (7×9 px at 2.34 mm/px).
    pub const PANDA: Fingers = Fingers {
        thickness_m: 0.015,
        width_m: 0.02,
    };

    /// Sets the pixels under the fingers to depth 0.
    ///
    /// `yaw` is the gripper's yaw about world +z; `offset_m` the distance from the gripper axis
    /// to each finger's inner face (0 closed, 0.04 fully open), as measured.
    pub fn draw(&self, view: &View, depth: &mut [f32], yaw: f32, offset_m: f32) {
        let under = self.footprint(yaw, offset_m);
        for row in 0..view.side {
            for col in 0..view.side {
                let (dx, dy) = view.pixel_offset(row, col);
                if under(dx, dy) {
                    depth[row * view.side + col] = 0.0;
                }
            }
        }
    }

    /// Whether the point at offset `(dx, dy)` from the gripper axis is under a finger, with
    /// `yaw` and `offset_m` as in [`Fingers::draw`].
    pub fn footprint(&self, yaw: f32, offset_m: f32) -> impl Fn(f32, f32) -> bool {
        let (s, c) = yaw.sin_cos();
        let (half_width, thickness) = (self.width_m / 2.0, self.thickness_m);
        move |dx, dy| {
            // Into the gripper frame: u along the closing axis, v across it.
            let u = c * dx + s * dy;
            let v = -s * dx + c * dy;
            v.abs() <= half_width && (0.0..=thickness).contains(&(u.abs() - offset_m))
        }
    }
}

/// Adds `height_m` to the depth of a `side_m`-wide square centred on the goal at offset
/// `(dx, dy)` from the gripper (Block Pushing: +2 cm over a 22-pixel square, docs/REFERENCE.md
/// §4.3). Pixels outside the view are skipped.
pub fn add_goal_patch(
    view: &View,
    depth: &mut [f32],
    dx: f32,
    dy: f32,
    side_m: f32,
    height_m: f32,
) {
    let half = side_m / 2.0;
    for row in 0..view.side {
        for col in 0..view.side {
            let (px, py) = view.pixel_offset(row, col);
            if (px - dx).abs() < half && (py - dy).abs() < half {
                depth[row * view.side + col] += height_m;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drawn(view: &View, yaw: f32, offset: f32) -> Vec<(usize, usize)> {
        let mut d = vec![1.0; view.len()];
        Fingers::PANDA.draw(view, &mut d, yaw, offset);
        (0..view.len())
            .filter(|i| d[*i] == 0.0)
            .map(|i| (i / view.side, i % view.side))
            .collect()
    }

    #[test]
    fn open_fingers_at_yaw_zero_sit_on_the_x_axis_at_the_aperture() {
        let v = View::new(0.3, 128);
        let px = drawn(&v, 0.0, 0.04);
        assert!(!px.is_empty());
        for (r, c) in &px {
            let (dx, dy) = v.pixel_offset(*r, *c);
            assert!((0.04..=0.055).contains(&dx.abs()), "{dx}");
            assert!(dy.abs() <= 0.01);
        }
        // Both fingers, symmetric about the centre.
        assert!(px.iter().any(|(r, _)| *r > 64) && px.iter().any(|(r, _)| *r < 64));
    }

    #[test]
    fn a_quarter_turn_moves_the_fingers_onto_the_y_axis() {
        let v = View::new(0.3, 128);
        let px = drawn(&v, std::f32::consts::FRAC_PI_2, 0.02);
        for (r, c) in &px {
            let (dx, dy) = v.pixel_offset(*r, *c);
            assert!(
                (0.02..=0.035).contains(&dy.abs()) && dx.abs() <= 0.01,
                "{dx} {dy}"
            );
        }
    }

    #[test]
    fn goal_patch_adds_height_only_around_the_goal() {
        let v = View::new(0.45, 128);
        let mut d = vec![0.1; v.len()];
        add_goal_patch(&v, &mut d, 0.1, -0.05, 0.077, 0.02);
        let (r, c) = v.pixel_of(0.1, -0.05).unwrap();
        assert!((d[r * 128 + c] - 0.12).abs() < 1e-6);
        assert_eq!(d[64 * 128 + 64], 0.1);
        let raised = d.iter().filter(|x| **x > 0.11).count();
        assert!((440..=530).contains(&raised), "{raised}"); // ≈ 22 × 22
    }
}
