//! The objects of the four tasks: the 5 cm block, the bowl (a compound of convex pieces) and
//! the generated clutter set that stands in for the reference's 3DNet household meshes.
//!
//! # The clutter set
//! The reference draws five of 76 household meshes (bottles, cups, boxes, toys; grasp success
//! above 97 %) at scale 0.8–1.0. Those meshes are not available, so each clutter object is drawn
//! from four generated families, every size then multiplied by a scale from {0.80, 0.82, …, 1.00}:
//!
//! | family | size before scaling | pose |
//! |---|---|---|
//! | box | sides 3–5 cm across, 3–6 cm tall | upright, random yaw |
//! | cylinder | radius 1.5–2.7 cm, 3–7 cm tall | upright |
//! | capsule | radius 1.2–1.8 cm, 4.4–7.2 cm long | lying, random yaw |
//! | convex hull | hull of 14 points on an ellipsoid of radii 1.8–2.8 × 1.8–2.8 × 1.5–3 cm | random yaw |
//!
//! Every object fits across the 8 cm opening of the gripper in any direction (the largest
//! horizontal extent is the box's diagonal, ≤ 7.1 cm), as the reference's curated set does.
//! Masses are 0.05–0.2 kg, lateral friction 0.6 (the reference's).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

/// Edge of the cube of Block Picking, Block Pushing and Block in Bowl, metres.
pub const BLOCK_SIZE_M: f32 = 0.05;

/// The bowl of Block in Bowl: a flat floor and a flared wall, 16 × 16 × 7 cm (paper, app. B).
pub mod bowl {
    /// Radius of the flat inner floor, metres.
    pub const FLOOR_RADIUS_M: f32 = 0.045;
    /// Radius of the rim, metres.
    pub const RIM_RADIUS_M: f32 = 0.08;
    /// Height of the rim above the bowl's base, metres.
    pub const HEIGHT_M: f32 = 0.07;
    /// Floor thickness, metres.
    pub const FLOOR_M: f32 = 0.006;
    /// Number of flat wall pieces around the circle.
    pub const PIECES: usize = 16;
    /// Wall thickness, metres.
    pub const WALL_M: f32 = 0.005;
}

/// What one object is, for the experts and the docs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Kind {
    Block,
    Bowl,
    Box,
    Cylinder,
    Capsule,
    Hull,
}

/// A shape ready to be given to a body, with its physical properties.
pub struct ShapeSpec {
    pub kind: Kind,
    pub shape: SharedShape,
    pub mass_kg: f32,
    pub friction: f32,
    /// Height of the body origin above the table when resting upright, metres.
    pub rest_height_m: f32,
}

/// The 5 cm cube: 0.1 kg, friction 1.0 (reference `cube.urdf`).
pub fn block() -> ShapeSpec {
    let h = BLOCK_SIZE_M / 2.0;
    ShapeSpec {
        kind: Kind::Block,
        shape: SharedShape::cuboid(h, h, h),
        mass_kg: 0.1,
        friction: 1.0,
        rest_height_m: h,
    }
}

/// A thin slab leaning outward about the z axis at `azimuth`: its inner face rises from
/// radius `r0` at height `z0` by `height` while moving out by `run`.
pub(crate) fn leaning_slab(
    r0: f32,
    z0: f32,
    height: f32,
    run: f32,
    length: f32,
    thickness: f32,
    azimuth: f32,
) -> (Pose, SharedShape) {
    let slant = (height * height + run * run).sqrt();
    let lean = run.atan2(height); // from vertical, top outward
    // Inner-face centre, then half a thickness outward along the face normal.
    let (s, c) = lean.sin_cos();
    let face = Vector::new(r0 + run / 2.0, 0.0, z0 + height / 2.0);
    let outward = Vector::new(c, 0.0, -s);
    let centre = face + outward * (thickness / 2.0);
    let local = Rotation::from_rotation_z(azimuth);
    let pose = Pose::from_parts(local * centre, local * Rotation::from_rotation_y(lean));
    (
        pose,
        SharedShape::cuboid(thickness / 2.0, length / 2.0, slant / 2.0),
    )
}

/// The bowl: a polygonal floor and `PIECES` flared wall slabs, 0.1 kg and friction 1.0 (the
/// reference's `bowl1.urdf`), origin at the base centre.
pub fn bowl() -> ShapeSpec {
    use bowl::*;
    let mut parts = Vec::new();
    let n = PIECES as f32;
    let floor_pts: Vec<Vector> = (0..PIECES)
        .flat_map(|k| {
            let a = k as f32 / n * std::f32::consts::TAU;
            let (s, c) = a.sin_cos();
            let r = FLOOR_RADIUS_M + WALL_M;
            [
                Vector::new(r * c, r * s, 0.0),
                Vector::new(r * c, r * s, FLOOR_M),
            ]
        })
        .collect();
    // INVARIANT: a prism over a regular 16-gon is a non-degenerate convex hull.
    let floor = SharedShape::convex_hull(&floor_pts).expect("regular prism hull");
    parts.push((Pose::IDENTITY, floor));
    let chord = 2.0 * RIM_RADIUS_M * (std::f32::consts::PI / n).tan() + 0.004;
    for k in 0..PIECES {
        let a = k as f32 / n * std::f32::consts::TAU;
        parts.push(leaning_slab(
            FLOOR_RADIUS_M,
            FLOOR_M,
            HEIGHT_M - FLOOR_M,
            RIM_RADIUS_M - FLOOR_RADIUS_M,
            chord,
            WALL_M,
            a,
        ));
    }
    ShapeSpec {
        kind: Kind::Bowl,
        shape: SharedShape::compound(parts),
        mass_kg: 0.1,
        friction: 1.0,
        rest_height_m: 0.0,
    }
}

/// One random clutter object (see the module docs for the families and ranges).
pub fn clutter(rng: &mut ChaCha8Rng) -> ShapeSpec {
    let scale = 0.8 + 0.02 * rng.random_range(0..=10) as f32;
    let family = rng.random_range(0..4);
    let mut u = |lo: f32, hi: f32| rng.random_range(lo..hi) * scale;
    let (kind, shape, rest) = match family {
        0 => {
            let (a, b, c) = (u(0.015, 0.025), u(0.015, 0.025), u(0.015, 0.03));
            (Kind::Box, SharedShape::cuboid(a, b, c), c)
        }
        1 => {
            let (r, h) = (u(0.015, 0.027), u(0.015, 0.035));
            // parry's cylinders stand along y; the body is rotated upright at placement.
            (Kind::Cylinder, SharedShape::cylinder(h, r), h)
        }
        2 => {
            let (r, h) = (u(0.012, 0.018), u(0.01, 0.018));
            (
                Kind::Capsule,
                SharedShape::capsule(Vector::new(-h, 0.0, 0.0), Vector::new(h, 0.0, 0.0), r),
                r,
            )
        }
        _ => {
            let radii = Vector::new(u(0.018, 0.028), u(0.018, 0.028), u(0.015, 0.03));
            let pts: Vec<Vector> = (0..14)
                .map(|_| {
                    // Uniform on the sphere by normalised Gaussians (Box–Muller), then stretched.
                    let g = Vector::new(gauss(rng), gauss(rng), gauss(rng));
                    g.normalize_or(Vector::Z) * radii
                })
                .collect();
            match SharedShape::convex_hull(&pts) {
                Some(hull) => {
                    let low = pts.iter().map(|p| p.z).fold(f32::INFINITY, f32::min);
                    (Kind::Hull, hull, -low)
                }
                None => (
                    Kind::Box,
                    SharedShape::cuboid(radii.x, radii.y, radii.z),
                    radii.z,
                ),
            }
        }
    };
    ShapeSpec {
        kind,
        shape,
        mass_kg: rng.random_range(0.05..0.2),
        friction: 0.6,
        rest_height_m: rest,
    }
}

fn gauss(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}
