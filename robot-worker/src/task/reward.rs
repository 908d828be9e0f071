//! The success checks of Block Pushing and Block in Bowl on the robot, from the cameras.
//!
//! The simulator reads object poses; the robot has only its depth cameras. So each step the
//! frames of the observation are fused once more into a [`BinMap`]: a top-down map of the
//! active bin's heights above its floor, centred on the bin (not on the gripper) and with the
//! gripper cut out — every point inside the gripper's footprint ([`GRIPPER_HALF_LENGTH_M`] ×
//! [`GRIPPER_HALF_WIDTH_M`] around the TCP, turned by its yaw) from its fingertips up, and
//! every point higher than [`CEILING_M`] above the floor (the arm). What lies under the
//! fingertips, such as the block being pushed, stays. The checks then follow
//! docs/REFERENCE.md §4.3 with what a height map can tell:
//!
//! - **Block Pushing** ([`pushing_success`]): the block — the pixels higher than the
//!   configured `empty_height_m` — has its centre within [`PUSH_SUCCESS_RADIUS_M`] of the
//!   goal, it rests on the floor (its top no higher than [`BLOCK_SIZE_M`] +
//!   [`REST_TOLERANCE_M`]: the reference's "block z < 0.03") and the gripper does not hold it.
//!   The goal is a point of the bin chosen at reset ([`sample_goal`]) and drawn into the
//!   observation as the sim does (a 22-pixel patch 2 cm deeper).
//! - **Block in Bowl** ([`bowl_success`]): the bowl (16 × 16 × 7 cm, paper app. B) is found by
//!   its rim, the pixels higher than [`RIM_MIN_HEIGHT_M`] outside [`BOWL_INNER_RADIUS_M`] of
//!   their centre (a block inside may stand as high); it is upright when the rim is a ring of
//!   the bowl's radius and nothing of it stands higher than its height +
//!   [`REST_TOLERANCE_M`] (the reference: |roll|, |pitch| < 20°). The block is in it when, inside
//!   [`BOWL_INNER_RADIUS_M`] of the rim's centre, pixels higher than [`BLOCK_IN_BOWL_MIN_M`]
//!   have their centre within [`BOWL_SUCCESS_RADIUS_M`] of it (the reference's 0.03 m), their
//!   top no higher than a block wedged against the bowl's wall can be (the reference's
//!   "touches the bowl": a block that is not held and not stacked rests on the bowl), and the
//!   gripper does not hold it.
//!
//! The map is not hole-filled: inside a bowl the cameras miss part of the floor, and filling
//! it from the rim would raise it to the rim's height.
//!
//! ```
//! use robot_worker::task::reward::{BinMap, pushing_success};
//! // A 0.3 m bin at the origin, 128 px, with a 5 cm block at (0.05, 0).
//! let mut map = BinMap::flat([0.0, 0.0], 0.3, 128);
//! map.add_box([0.05, 0.0], [0.025, 0.025], 0.05);
//! assert!(pushing_success(&map, [0.06, 0.01], false, 0.025, 20));
//! assert!(!pushing_success(&map, [-0.05, 0.0], false, 0.025, 20));
//! ```

use heightmap::{View, project_sparse};

use crate::camera::{CameraFrame, Crop, FusionError};

/// Side of the bin map, pixels.
pub const BIN_MAP_SIDE: usize = 128;
/// Points higher than this above the floor are the arm, not objects, metres.
pub const CEILING_M: f32 = 0.15;
/// Half the gripper's footprint along its closing axis (the 2F-85's body), metres.
pub const GRIPPER_HALF_LENGTH_M: f32 = 0.075;
/// Half the gripper's footprint across its closing axis, metres.
pub const GRIPPER_HALF_WIDTH_M: f32 = 0.035;
/// Points this far below the fingertips still belong to the gripper (noise), metres.
const FINGERTIP_MARGIN_M: f32 = 0.005;
/// Edge of the block, metres (the reference's 5 cm cube).
pub const BLOCK_SIZE_M: f32 = 0.05;
/// How much higher than its resting height an object may read and still rest, metres.
pub const REST_TOLERANCE_M: f32 = 0.015;
/// Block Pushing succeeds within this distance of the goal, metres (reference 0.05).
pub const PUSH_SUCCESS_RADIUS_M: f32 = 0.05;
/// The goal is at least this far from the block at reset, metres (reference 0.09).
pub const GOAL_MIN_DISTANCE_M: f32 = 0.09;
/// The goal keeps this far from the bin's edges, metres (the sim's ±8.5 cm in a 30 cm bin).
pub const GOAL_PADDING_M: f32 = 0.065;
/// The bowl: rim radius and height, metres (16 × 16 × 7 cm).
pub const BOWL_RIM_RADIUS_M: f32 = 0.08;
pub const BOWL_HEIGHT_M: f32 = 0.07;
/// Pixels higher than this above the floor are the bowl's rim, metres.
pub const RIM_MIN_HEIGHT_M: f32 = 0.06;
/// The block is looked for inside this radius of the bowl's centre, metres (inside the wall).
pub const BOWL_INNER_RADIUS_M: f32 = 0.055;
/// Inside the bowl, pixels higher than this are the block, metres.
pub const BLOCK_IN_BOWL_MIN_M: f32 = 0.035;
/// Block in Bowl succeeds with the block's centre within this of the bowl's, metres.
pub const BOWL_SUCCESS_RADIUS_M: f32 = 0.03;
/// Fewest rim pixels that make a bowl.
const MIN_RIM_PIXELS: usize = 30;

/// The gripper as the bin map cuts it out: TCP position (base frame, metres) and yaw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripperPose {
    pub position: [f32; 3],
    pub yaw: f32,
    /// How far the fingertips reach below the TCP, metres (`gripper.fingertips_below_tcp_m`).
    pub fingertips_below_tcp_m: f32,
}

impl GripperPose {
    /// True when `p` is part of the gripper: inside its turned footprint, from its
    /// fingertips up.
    pub fn covers(&self, p: [f32; 3]) -> bool {
        if p[2] < self.position[2] - self.fingertips_below_tcp_m - FINGERTIP_MARGIN_M {
            return false;
        }
        let (dx, dy) = (p[0] - self.position[0], p[1] - self.position[1]);
        let (s, c) = self.yaw.sin_cos();
        let along = c * dx + s * dy;
        let across = -s * dx + c * dy;
        along.abs() <= GRIPPER_HALF_LENGTH_M && across.abs() <= GRIPPER_HALF_WIDTH_M
    }
}

/// Heights above the bin floor on a bin-centred top-down grid (row = base +x, column =
/// base +y, as the observation).
#[derive(Clone, Debug, PartialEq)]
pub struct BinMap {
    /// The bin centre (x, y), base frame, metres: the grid's centre.
    pub center: [f32; 2],
    pub view: View,
    /// Row-major heights above the floor, metres; NaN where no camera saw anything.
    pub heights: Vec<f32>,
}

impl BinMap {
    /// A map of `side` pixels covering `extent_m` around `center` with nothing on the floor.
    pub fn flat(center: [f32; 2], extent_m: f32, side: usize) -> Self {
        let view = View {
            side,
            resolution_m: extent_m / side as f32,
            // The map's own crop (`fuse`) keeps everything below its ceiling.
            floor_z: f32::NEG_INFINITY,
        };
        BinMap {
            center,
            view,
            heights: vec![0.0; view.len()],
        }
    }

    /// Fuses `frames` over the bin `crop` with `gripper` cut out (see the module doc).
    pub fn fuse(
        frames: &[CameraFrame],
        crop: &Crop,
        gripper: &GripperPose,
    ) -> Result<Self, FusionError> {
        let extent = crop.size[0].max(crop.size[1]) + 0.02;
        let mut map = BinMap::flat(crop.center, extent, BIN_MAP_SIDE);
        let floor = crop.floor_z;
        let top = floor + CEILING_M + heightmap::CROP_BELOW_GRIPPER_M;
        let mut cloud = Vec::new();
        for f in frames {
            let hm = f.to_heightmap()?;
            cloud.extend(hm.points()?.filter(|p| {
                p[2] >= floor - 0.02
                    && p[2] <= floor + CEILING_M
                    && crop.contains(p[0], p[1])
                    && !gripper.covers(*p)
            }));
        }
        for row in 0..map.view.side {
            for col in 0..map.view.side {
                let [x, y] = map.xy(row, col);
                if !crop.contains(x, y) {
                    cloud.push([x, y, floor]);
                }
            }
        }
        // Not hole-filled: inside a bowl the cameras miss part of the floor, and filling it
        // from the rim would raise it to the rim's height.
        let depth = project_sparse(&map.view, [crop.center[0], crop.center[1], top], cloud);
        if depth.iter().all(|d| d.is_nan()) {
            return Err(FusionError::HeightMap(
                heightmap::HeightMapError::NoPoints {
                    side: map.view.side,
                },
            ));
        }
        map.heights = depth.into_iter().map(|d| top - d - floor).collect();
        Ok(map)
    }

    /// Base-frame (x, y) of pixel `(row, col)`'s centre.
    pub fn xy(&self, row: usize, col: usize) -> [f32; 2] {
        let (dx, dy) = self.view.pixel_offset(row, col);
        [self.center[0] + dx, self.center[1] + dy]
    }

    /// Raises the pixels of an axis-aligned box (centre, half sizes) to `height` (tests and
    /// docs).
    pub fn add_box(&mut self, center: [f32; 2], half: [f32; 2], height: f32) {
        for row in 0..self.view.side {
            for col in 0..self.view.side {
                let [x, y] = self.xy(row, col);
                if (x - center[0]).abs() <= half[0] && (y - center[1]).abs() <= half[1] {
                    let h = &mut self.heights[row * self.view.side + col];
                    *h = h.max(height);
                }
            }
        }
    }

    /// Seen pixels whose height passes `keep`, as (x, y, height).
    pub fn pixels(&self, keep: impl Fn([f32; 2], f32) -> bool) -> Vec<([f32; 2], f32)> {
        let side = self.view.side;
        (0..side * side)
            .filter_map(|i| {
                let xy = self.xy(i / side, i % side);
                let h = self.heights[i];
                (!h.is_nan() && keep(xy, h)).then_some((xy, h))
            })
            .collect()
    }
}

/// The centre of some pixels and their highest height.
fn centroid(pixels: &[([f32; 2], f32)]) -> Option<([f32; 2], f32)> {
    if pixels.is_empty() {
        return None;
    }
    let n = pixels.len() as f32;
    let (mut sx, mut sy, mut top) = (0.0, 0.0, f32::MIN);
    for ([x, y], h) in pixels {
        sx += x;
        sy += y;
        top = top.max(*h);
    }
    Some(([sx / n, sy / n], top))
}

fn distance(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The object on the floor: the centre and top of the pixels higher than `min_height`, when
/// there are at least `min_pixels` of them.
pub fn object(map: &BinMap, min_height: f32, min_pixels: usize) -> Option<([f32; 2], f32)> {
    let px = map.pixels(|_, h| h > min_height);
    if px.len() < min_pixels {
        return None;
    }
    centroid(&px)
}

/// Block Pushing's success test (see the module doc); `min_height` and `min_pixels` are the
/// configured emptiness test's.
pub fn pushing_success(
    map: &BinMap,
    goal: [f32; 2],
    holding: bool,
    min_height: f32,
    min_pixels: usize,
) -> bool {
    let Some((c, top)) = object(map, min_height, min_pixels) else {
        return false;
    };
    !holding && distance(c, goal) < PUSH_SUCCESS_RADIUS_M && top < BLOCK_SIZE_M + REST_TOLERANCE_M
}

/// The bowl as the map shows it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BowlSighting {
    /// The rim's centre (x, y), base frame, metres.
    pub center: [f32; 2],
    /// Mean distance of the rim pixels from it, metres.
    pub rim_radius: f32,
    /// Highest point of the bowl's wall (between the inner radius and the rim's + 2 cm),
    /// metres above the floor.
    pub top: f32,
}

impl BowlSighting {
    /// Upright: the rim is a ring of the bowl's radius and nothing stands higher than it.
    pub fn upright(&self) -> bool {
        (self.rim_radius - BOWL_RIM_RADIUS_M).abs() < 0.02
            && self.top < BOWL_HEIGHT_M + REST_TOLERANCE_M
    }
}

/// Finds the bowl by its rim, if the map shows one.
pub fn bowl(map: &BinMap) -> Option<BowlSighting> {
    let high = map.pixels(|_, h| h > RIM_MIN_HEIGHT_M);
    if high.len() < MIN_RIM_PIXELS {
        return None;
    }
    // A block inside may stand as high as the rim: drop what is well inside the first guess.
    let (guess, _) = centroid(&high)?;
    let rim: Vec<_> = high
        .into_iter()
        .filter(|(p, _)| distance(*p, guess) > BOWL_INNER_RADIUS_M)
        .collect();
    if rim.len() < MIN_RIM_PIXELS {
        return None;
    }
    let (center, _) = centroid(&rim)?;
    let rim_radius = rim.iter().map(|(p, _)| distance(*p, center)).sum::<f32>() / rim.len() as f32;
    let top = map
        .pixels(|p, _| {
            let r = distance(p, center);
            r > BOWL_INNER_RADIUS_M && r < BOWL_RIM_RADIUS_M + 0.02
        })
        .iter()
        .map(|(_, h)| *h)
        .fold(0.0, f32::max);
    Some(BowlSighting {
        center,
        rim_radius,
        top,
    })
}

/// Block in Bowl's success test (see the module doc); `min_pixels` is the configured
/// emptiness test's.
pub fn bowl_success(map: &BinMap, holding: bool, min_pixels: usize) -> bool {
    if holding {
        return false;
    }
    let Some(b) = bowl(map) else {
        return false;
    };
    if !b.upright() {
        return false;
    }
    let inside =
        map.pixels(|p, h| distance(p, b.center) < BOWL_INNER_RADIUS_M && h > BLOCK_IN_BOWL_MIN_M);
    if inside.len() < min_pixels {
        return false;
    }
    let Some((c, top)) = centroid(&inside) else {
        return false;
    };
    // In the bowl, on its floor or wedged against its wall (tilted up to the reference's
    // limit), not stacked or lifted.
    let resting = top > BLOCK_SIZE_M - 0.01 && top < BOWL_HEIGHT_M + 0.03;
    distance(c, b.center) < BOWL_SUCCESS_RADIUS_M && resting
}

/// A goal for Block Pushing in the bin around `center` (half sizes `half`), at least
/// [`GOAL_MIN_DISTANCE_M`] from `block`: uniform within the bin shrunk by
/// [`GOAL_PADDING_M`], from `uniform` (values in [−1, 1)); after 100 tries the farthest one.
pub fn sample_goal(
    center: [f32; 2],
    half: [f32; 2],
    block: Option<[f32; 2]>,
    mut uniform: impl FnMut() -> f32,
) -> [f32; 2] {
    let reach = [
        (half[0] - GOAL_PADDING_M).max(0.0),
        (half[1] - GOAL_PADDING_M).max(0.0),
    ];
    let mut best = center;
    let mut best_d = -1.0;
    for _ in 0..100 {
        let g = [
            center[0] + uniform() * reach[0],
            center[1] + uniform() * reach[1],
        ];
        let d = block.map_or(f32::INFINITY, |b| distance(b, g));
        if d >= GOAL_MIN_DISTANCE_M {
            return g;
        }
        if d > best_d {
            best = g;
            best_d = d;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    const EMPTY_H: f32 = 0.025;
    const MIN_PX: usize = 20;

    fn bin() -> BinMap {
        BinMap::flat([-0.5, -0.2], 0.32, 128)
    }

    /// An upright bowl ring at `c`: rim pixels between the inner face at 6 cm and the outer
    /// wall, 7 cm high, the wall sloping to the floor inside.
    fn add_bowl(map: &mut BinMap, c: [f32; 2]) {
        let side = map.view.side;
        for i in 0..side * side {
            let p = map.xy(i / side, i % side);
            let r = distance(p, c);
            let h = if r < 0.045 {
                0.006
            } else if r < 0.085 {
                0.006 + ((r - 0.045) / 0.035).min(1.0) * 0.064
            } else {
                0.0
            };
            map.heights[i] = map.heights[i].max(h);
        }
    }

    #[test]
    fn a_block_on_the_floor_near_the_goal_is_pushed_home_and_one_away_is_not() {
        let mut map = bin();
        map.add_box([-0.47, -0.18], [0.025, 0.025], 0.05);
        assert!(pushing_success(
            &map,
            [-0.47, -0.15],
            false,
            EMPTY_H,
            MIN_PX
        ));
        assert!(pushing_success(
            &map,
            [-0.44, -0.21],
            false,
            EMPTY_H,
            MIN_PX
        ));
        assert!(!pushing_success(
            &map,
            [-0.47, -0.12],
            false,
            EMPTY_H,
            MIN_PX
        ));
        assert!(
            !pushing_success(&map, [-0.47, -0.15], true, EMPTY_H, MIN_PX),
            "held"
        );
        let mut lifted = bin();
        lifted.add_box([-0.47, -0.18], [0.025, 0.025], 0.09);
        assert!(!pushing_success(
            &lifted,
            [-0.47, -0.18],
            false,
            EMPTY_H,
            MIN_PX
        ));
        assert!(
            !pushing_success(&bin(), [-0.5, -0.2], false, EMPTY_H, MIN_PX),
            "no block"
        );
    }

    #[test]
    fn a_block_resting_in_an_upright_bowl_succeeds_and_beside_it_does_not() {
        let c = [-0.52, -0.22];
        let mut bowl_only = bin();
        add_bowl(&mut bowl_only, c);
        let seen = bowl(&bowl_only).unwrap();
        assert!(distance(seen.center, c) < 0.005, "{seen:?}");
        assert!(seen.upright(), "{seen:?}");
        assert!(!bowl_success(&bowl_only, false, MIN_PX), "empty bowl");

        let mut inside = bowl_only.clone();
        inside.add_box([c[0] + 0.01, c[1] - 0.01], [0.025, 0.025], 0.056);
        assert!(bowl_success(&inside, false, MIN_PX));
        assert!(!bowl_success(&inside, true, MIN_PX), "still held");

        let mut beside = bowl_only.clone();
        beside.add_box([c[0] + 0.0, c[1] + 0.13], [0.025, 0.025], 0.05);
        assert!(!bowl_success(&beside, false, MIN_PX));

        // Wedged against the wall, its top as high as the rim: still in.
        let mut wedged = bowl_only.clone();
        wedged.add_box([c[0] + 0.01, c[1]], [0.025, 0.025], 0.074);
        assert!(bowl_success(&wedged, false, MIN_PX));
        // Carried 6 cm above the rim: not in.
        let mut above = bowl_only.clone();
        above.add_box(c, [0.025, 0.025], 0.13);
        assert!(!bowl_success(&above, false, MIN_PX));
        // The bowl's floor unseen (NaN) does not fake a block.
        let mut unseen = bowl_only.clone();
        for (i, h) in unseen.heights.iter_mut().enumerate() {
            let side = 128;
            let p = bowl_only.xy(i / side, i % side);
            if distance(p, c) < 0.04 {
                *h = f32::NAN;
            }
        }
        assert!(bowl(&unseen).unwrap().upright());
        assert!(!bowl_success(&unseen, false, MIN_PX));
    }

    #[test]
    fn a_bowl_on_its_side_is_not_upright() {
        let mut map = bin();
        // Lying on its side: a 16 cm tall, 7 cm deep hump, no ring.
        map.add_box([-0.5, -0.2], [0.035, 0.08], 0.16);
        let seen = bowl(&map).unwrap();
        assert!(!seen.upright(), "{seen:?}");
        map.add_box([-0.5, -0.2], [0.025, 0.025], 0.16);
        assert!(!bowl_success(&map, false, MIN_PX));
    }

    #[test]
    fn the_gripper_footprint_covers_the_fingers_but_not_what_is_under_the_fingertips() {
        let g = GripperPose {
            position: [-0.5, -0.2, -0.07],
            yaw: std::f32::consts::FRAC_PI_2,
            fingertips_below_tcp_m: 0.01,
        };
        // Turned 90°: the closing axis is base y.
        assert!(g.covers([-0.5, -0.2 + 0.06, -0.06]));
        assert!(!g.covers([-0.5 + 0.06, -0.2, -0.06]));
        assert!(!g.covers([-0.5, -0.2, -0.09]), "below the fingertips");
    }

    #[test]
    fn goals_keep_away_from_the_block_and_inside_the_padded_bin() {
        let mut s: u32 = 7;
        let mut uniform = move || {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (s >> 8) as f32 / (1u32 << 23) as f32 - 1.0
        };
        for _ in 0..50 {
            let block = [-0.5 + uniform() * 0.09, -0.2 + uniform() * 0.09];
            let g = sample_goal([-0.5, -0.2], [0.15, 0.15], Some(block), &mut uniform);
            assert!(distance(g, block) >= GOAL_MIN_DISTANCE_M, "{g:?} {block:?}");
            assert!((g[0] + 0.5).abs() <= 0.085 + 1e-6 && (g[1] + 0.2).abs() <= 0.085 + 1e-6);
        }
    }
}
