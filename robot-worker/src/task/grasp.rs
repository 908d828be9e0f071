//! Where Block Picking's and Clutter Grasping's experts grasp, planned on the scene's height
//! map around the gripper (row = +x, column = +y, [`heightmap::View`]).
//!
//! - [`top_face`]: the highest object's top, as the pixels within a band of the highest one
//!   *connected to it*. In a pile several objects stand about as high; the band alone took
//!   them all, and the grasp went to the middle of their centres, between the objects.
//! - [`clearest_yaw`]: of evenly spaced yaws from a (seeded, random) start, the first with the
//!   fewest pixels under the open fingers that stand above the grasp height (the fingers'
//!   footprint as [`heightmap::Fingers`] draws it, at the 2F-85's full opening), then the
//!   narrowest grip across the face. Clutter Grasping's reference expert turns to a random
//!   yaw; the random start keeps some of that noise among the yaws that do not land a finger
//!   on a neighbour or on the object's own far end (a protective stop each time).
//!
//! ```
//! use heightmap::View;
//! use robot_worker::task::grasp::{clearest_yaw, top_face};
//!
//! // A 4 cm cube under the gripper and a 6 cm one 6 cm away along +y.
//! let view = View::new(0.3, 128);
//! let heights: Vec<f32> = (0..128 * 128)
//!     .map(|i| {
//!         let (x, y) = view.pixel_offset(i / 128, i % 128);
//!         if x.abs() < 0.02 && y.abs() < 0.02 {
//!             0.07
//!         } else if x.abs() < 0.03 && (y - 0.06).abs() < 0.015 {
//!             0.06
//!         } else {
//!             0.0
//!         }
//!     })
//!     .collect();
//! let face = top_face(&view, &heights, 0.01, 0.01).unwrap();
//! assert!(face.pixels.len() > 200 && face.centre[1].abs() < 0.002);
//! // Closing along y would put a finger on the neighbour: the fingers close along x. The TCP
//! // goes 2 cm below the top, the fingertips 1 cm further.
//! let yaw = clearest_yaw(&view, &heights, &face, face.top - 0.03, 0.3, 8);
//! assert!(yaw.sin().abs() < 0.4);
//! ```

use std::f64::consts::PI;

use heightmap::View;

use crate::gripper::STROKE_M;
use crate::task::env::FINGERS;

/// A pixel under a finger is in the way when it stands within this of the fingertips' lowest
/// point, metres.
pub const FINGER_CLEARANCE_M: f32 = 0.005;

/// The highest object's top face.
#[derive(Clone, Debug, PartialEq)]
pub struct TopFace {
    /// Its pixels (row-major indices).
    pub pixels: Vec<usize>,
    /// Their mean offset from the gripper, metres (x, y).
    pub centre: [f32; 2],
    /// The highest pixel's height, metres.
    pub top: f32,
}

/// The pixels within `band_m` below the highest pixel of `heights` (metres, row-major, the
/// view's side squared) that are 4-connected to it, ignoring pixels below `above_m`.
/// `None` when no pixel is above `above_m`.
pub fn top_face(view: &View, heights: &[f32], above_m: f32, band_m: f32) -> Option<TopFace> {
    let side = view.side;
    let (seed, &top) = heights
        .iter()
        .enumerate()
        .filter(|(_, z)| **z > above_m)
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    let low = (top - band_m).max(above_m);
    let mut taken = vec![false; heights.len()];
    taken[seed] = true;
    let mut pixels = vec![seed];
    let mut next = 0;
    while next < pixels.len() {
        let i = pixels[next];
        next += 1;
        let (r, c) = (i / side, i % side);
        let neighbours = [
            (r > 0).then(|| i - side),
            (r + 1 < side).then(|| i + side),
            (c > 0).then(|| i - 1),
            (c + 1 < side).then(|| i + 1),
        ];
        for j in neighbours.into_iter().flatten() {
            if !taken[j] && heights[j] > low {
                taken[j] = true;
                pixels.push(j);
            }
        }
    }
    let n = pixels.len() as f32;
    let (sx, sy) = pixels.iter().fold((0.0, 0.0), |(sx, sy), i| {
        let (dx, dy) = view.pixel_offset(i / side, i % side);
        (sx + dx, sy + dy)
    });
    Some(TopFace {
        pixels,
        centre: [sx / n, sy / n],
        top,
    })
}

/// How many pixels the fully open fingers, centred at `centre` (offset from the gripper,
/// metres) and closing along the yaw `yaw`, would meet on their way down with the fingertips
/// to `tips_z` (the TCP's grasp height less `gripper.fingertips_below_tcp_m`).
pub fn finger_obstruction(
    view: &View,
    heights: &[f32],
    centre: [f32; 2],
    yaw: f64,
    tips_z: f32,
) -> usize {
    let under = FINGERS.footprint(yaw as f32, (STROKE_M / 2.0) as f32);
    let side = view.side;
    heights
        .iter()
        .enumerate()
        .filter(|(i, z)| {
            let (px, py) = view.pixel_offset(i / side, i % side);
            **z > tips_z + FINGER_CLEARANCE_M && under(px - centre[0], py - centre[1])
        })
        .count()
}

/// Of `candidates` yaws evenly spaced over π from `start` (radians), the first with the fewest
/// [`finger_obstruction`] pixels at `face`'s centre and, of those, the narrowest extent of the
/// face along the closing axis (to the pixel: a cube is taken square, a long object across).
/// Wrapped into [−π/2, π/2).
pub fn clearest_yaw(
    view: &View,
    heights: &[f32],
    face: &TopFace,
    tips_z: f32,
    start: f64,
    candidates: usize,
) -> f64 {
    let n = candidates.max(1);
    let side = view.side;
    let offsets: Vec<_> = face
        .pixels
        .iter()
        .map(|i| view.pixel_offset(i / side, i % side))
        .collect();
    let extent_px = |yaw: f64| {
        let (s, c) = (yaw as f32).sin_cos();
        let (lo, hi) = offsets
            .iter()
            .fold((f32::MAX, f32::MIN), |(lo, hi), (x, y)| {
                let u = c * x + s * y;
                (lo.min(u), hi.max(u))
            });
        ((hi - lo) / view.resolution_m).round() as i64
    };
    let best = (0..n)
        .map(|k| start + PI * k as f64 / n as f64)
        .min_by_key(|&yaw| {
            let blocked = finger_obstruction(view, heights, face.centre, yaw, tips_z);
            (blocked, extent_px(yaw))
        })
        .unwrap_or(start);
    (best + PI / 2.0).rem_euclid(PI) - PI / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIDE: usize = 128;

    fn map(f: impl Fn(f32, f32) -> f32) -> (View, Vec<f32>) {
        let view = View::new(0.3, SIDE);
        let h = (0..SIDE * SIDE)
            .map(|i| {
                let (x, y) = view.pixel_offset(i / SIDE, i % SIDE);
                f(x, y)
            })
            .collect();
        (view, h)
    }

    #[test]
    fn two_objects_of_one_height_are_two_faces_and_the_grasp_is_on_one_of_them() {
        // Two 4 cm cubes 8 cm apart, one 2 mm higher: the band (1 cm) holds both tops.
        let (view, h) = map(|x, y| {
            if x.abs() < 0.02 && (y + 0.04).abs() < 0.02 {
                0.042
            } else if x.abs() < 0.02 && (y - 0.04).abs() < 0.02 {
                0.04
            } else {
                0.0
            }
        });
        let face = top_face(&view, &h, 0.01, 0.01).unwrap();
        assert!((face.centre[1] + 0.04).abs() < 0.003, "{:?}", face.centre);
        assert!(face.centre[0].abs() < 0.003);
        assert!((face.top - 0.042).abs() < 1e-6);
        // The face is the one cube's top: about (4 cm / 2.34 mm)² pixels.
        let px = 0.04 / view.resolution_m;
        let n = face.pixels.len() as f32;
        assert!(
            (n - px * px).abs() < 3.0 * px,
            "{n} pixels, expected ~{}",
            px * px
        );
    }

    #[test]
    fn an_empty_map_has_no_face() {
        let (view, h) = map(|_, _| 0.0);
        assert_eq!(top_face(&view, &h, 0.01, 0.01), None);
    }

    #[test]
    fn the_fingers_are_turned_away_from_a_neighbour_whatever_the_start() {
        // A 3 cm cube 4 cm high at the centre, a neighbour 3.5 cm high (above the grasp
        // height, 2 cm, and the fingertips, 1 cm) 5.5 cm away along the diagonal x = y.
        let (view, h) = map(|x, y| {
            if x.abs() < 0.015 && y.abs() < 0.015 {
                0.04
            } else if (x - 0.039).hypot(y - 0.039) < 0.012 {
                0.035
            } else {
                0.0
            }
        });
        let face = top_face(&view, &h, 0.01, 0.01).unwrap();
        assert!(face.centre[0].abs() < 1e-3 && face.centre[1].abs() < 1e-3);
        // The TCP 2 cm below the top, the fingertips 1 cm below the TCP.
        let tips_z = face.top - 0.03;
        // Closing along the diagonal lands a finger on the neighbour; across it does not.
        assert!(finger_obstruction(&view, &h, face.centre, PI / 4.0, tips_z) > 10);
        assert_eq!(
            finger_obstruction(&view, &h, face.centre, -PI / 4.0, tips_z),
            0
        );
        for start in [-1.5, -0.7, 0.0, 0.5, 0.785, 1.2] {
            let yaw = clearest_yaw(&view, &h, &face, tips_z, start, 8);
            assert!((-PI / 2.0..PI / 2.0).contains(&yaw), "{yaw}");
            assert_eq!(
                finger_obstruction(&view, &h, face.centre, yaw, tips_z),
                0,
                "{yaw}"
            );
        }
    }

    #[test]
    fn an_object_wider_than_the_opening_one_way_is_grasped_the_other_way() {
        // A 10 × 3 cm bar along x: the open fingers (8.5 cm) only clear it closing along y.
        let (view, h) = map(|x, y| {
            if x.abs() < 0.05 && y.abs() < 0.015 {
                0.03
            } else {
                0.0
            }
        });
        let face = top_face(&view, &h, 0.01, 0.01).unwrap();
        let yaw = clearest_yaw(&view, &h, &face, face.top - 0.03, 0.1, 8);
        assert!((yaw.abs() - PI / 2.0).abs() < PI / 8.0 + 1e-9, "{yaw}");
    }
}
