//! Where the gripper may go: an axis-aligned box of TCP positions, metres. The simulator keeps
//! it in `f32` (rapier's precision, world frame), the robot in `f64` (its base frame, from
//! `deploy/robot.toml`); both clip every target into it.
//!
//! ```
//! use schemas::Workspace;
//! let ws = Workspace::<f32>::default(); // the reference's, world frame
//! assert_eq!(ws.clip([0.7, 0.0, -1.0]), [0.60, 0.0, 0.01]);
//! let [cx, cy] = ws.centre();
//! assert!((cx - 0.45).abs() < 1e-6 && cy == 0.0);
//! assert!(ws.contains([0.62, 0.0, 0.1], 0.05) && !ws.contains([0.62, 0.0, 0.1], 0.0));
//! ```

use std::ops::{Add, Div, Sub};

use serde::{Deserialize, Serialize};

/// A coordinate type a [`Workspace`] can hold: `f32` or `f64`.
pub trait Coord:
    Copy + PartialOrd + Add<Output = Self> + Sub<Output = Self> + Div<Output = Self> + From<f32>
{
    fn is_finite(self) -> bool;
}

impl Coord for f32 {
    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
}

impl Coord for f64 {
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
}

/// An axis-aligned box, metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Workspace<T> {
    /// Lowest x, y, z.
    pub min: [T; 3],
    /// Highest x, y, z.
    pub max: [T; 3],
}

impl Default for Workspace<f32> {
    /// The reference's workspace (docs/REFERENCE.md §4.1): x ∈ [0.30, 0.60],
    /// y ∈ [−0.15, 0.15], z ∈ [0.01, 0.25], world frame.
    fn default() -> Self {
        Workspace {
            min: [0.30, -0.15, 0.01],
            max: [0.60, 0.15, 0.25],
        }
    }
}

impl<T: Coord> Workspace<T> {
    /// The nearest point of the box: where a target outside it is sent.
    pub fn clip(&self, p: [T; 3]) -> [T; 3] {
        std::array::from_fn(|i| clamp(p[i], self.min[i], self.max[i]))
    }

    /// The (x, y) centre.
    pub fn centre(&self) -> [T; 2] {
        let two = T::from(2.0);
        [
            (self.min[0] + self.max[0]) / two,
            (self.min[1] + self.max[1]) / two,
        ]
    }

    /// True when `p` lies inside the box grown by `margin` on every side (boundary included).
    pub fn contains(&self, p: [T; 3], margin: T) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] - margin && p[i] <= self.max[i] + margin)
    }

    /// True when the box is well formed: finite, min < max on every axis.
    pub fn is_valid(&self) -> bool {
        (0..3).all(|i| {
            self.min[i].is_finite() && self.max[i].is_finite() && self.min[i] < self.max[i]
        })
    }
}

/// `v` clamped to [lo, hi] (NaN stays NaN, as `f32::clamp` keeps it).
fn clamp<T: PartialOrd>(v: T, lo: T, hi: T) -> T {
    if v < lo {
        lo
    } else if v > hi {
        hi
    } else {
        v
    }
}
