//! SO(2) rotation of observations and actions (docs/REFERENCE.md §3.1, `augmentTransitionSO2`),
//! and the crop baselines' crops and shifts (§1.8–1.9).
//!
//! A pixel at centred offset (a, b) = (row − c, col − c), c = (S − 1)/2, moves to R(θ)(a, b);
//! the action's (dx, dy) is rotated by the same R(θ), then clipped elementwise to [−1, 1]
//! as in the reference. Images are resampled bilinearly with edge replication.
//!
//! One deliberate difference: the reference pivots at S/2 (64 for 128 px); we pivot at the
//! image centre (S − 1)/2, the point the equivariant networks' 90° rotations fix, so that a
//! 90° augmentation is exactly the group action the network is equivariant to.

/// Rotates a row-major `side`×`side` image by `theta` radians into `out` (bilinear, edge
/// replicate). `out[q] = src[R(−θ) q]`, so content at offset p appears at R(θ) p.
pub fn rotate_image(src: &[f32], side: usize, theta: f32, out: &mut [f32]) {
    debug_assert_eq!(src.len(), side * side);
    debug_assert_eq!(out.len(), side * side);
    let c = (side as f32 - 1.0) / 2.0;
    let (s, co) = theta.sin_cos();
    let max = side as f32 - 1.0;
    for row in 0..side {
        for col in 0..side {
            let a = row as f32 - c;
            let b = col as f32 - c;
            // Inverse rotation R(−θ) = [[cos, sin], [−sin, cos]].
            let sa = (co * a + s * b + c).clamp(0.0, max);
            let sb = (-s * a + co * b + c).clamp(0.0, max);
            let r0 = sa.floor() as usize;
            let c0 = sb.floor() as usize;
            let r1 = (r0 + 1).min(side - 1);
            let c1 = (c0 + 1).min(side - 1);
            let fr = sa - r0 as f32;
            let fc = sb - c0 as f32;
            let v = |r: usize, cc: usize| src[r * side + cc];
            out[row * side + col] = (1.0 - fr) * ((1.0 - fc) * v(r0, c0) + fc * v(r0, c1))
                + fr * ((1.0 - fc) * v(r1, c0) + fc * v(r1, c1));
        }
    }
}

/// Translates a row-major `side`×`side` image as DrQ's shift does (docs/REFERENCE.md §1.9):
/// pad by `pad` pixels replicating the edge, then take the `side` window at (`dr`, `dc`), so
/// `out[r][c] = src[r + dr − pad][c + dc − pad]` clamped to the image; (`pad`, `pad`) is the
/// identity.
pub fn shift_image(src: &[f32], side: usize, pad: usize, dr: usize, dc: usize, out: &mut [f32]) {
    debug_assert_eq!(src.len(), side * side);
    debug_assert_eq!(out.len(), side * side);
    let at = |i: usize, d: usize| (i + d).saturating_sub(pad).min(side - 1);
    for r in 0..side {
        let row = at(r, dr) * side;
        for c in 0..side {
            out[r * side + c] = src[row + at(c, dc)];
        }
    }
}

/// Cuts the `out_side` window at (`r0`, `c0`) out of a row-major `side`×`side` image into
/// `out` (RAD's and FERM's crop, docs/REFERENCE.md §1.8–1.9).
pub fn crop_image(
    src: &[f32],
    side: usize,
    r0: usize,
    c0: usize,
    out_side: usize,
    out: &mut [f32],
) {
    debug_assert_eq!(src.len(), side * side);
    debug_assert_eq!(out.len(), out_side * out_side);
    debug_assert!(r0 + out_side <= side && c0 + out_side <= side);
    for (r, row) in out.chunks_exact_mut(out_side).enumerate() {
        let from = (r0 + r) * side + c0;
        row.copy_from_slice(&src[from..from + out_side]);
    }
}

/// Rotates the (dx, dy) part of a normalised `[p, dx, dy, dz, dθ]` action by `theta`, then
/// clips each component to [−1, 1] (the reference's behaviour; it distorts vectors near the
/// corners of the square, which the reference accepts).
pub fn rotate_action(action: [f32; 5], theta: f32) -> [f32; 5] {
    let (s, c) = theta.sin_cos();
    let [p, dx, dy, dz, dtheta] = action;
    let rx = (c * dx - s * dy).clamp(-1.0, 1.0);
    let ry = (s * dx + c * dy).clamp(-1.0, 1.0);
    [p, rx, ry, dz, dtheta]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::FRAC_PI_2;

    #[test]
    fn a_shift_translates_with_the_edge_replicated_and_pad_pad_is_the_identity() {
        let side = 5;
        let src: Vec<f32> = (0..side * side).map(|i| i as f32).collect();
        let mut out = vec![0.0; side * side];
        shift_image(&src, side, 2, 2, 2, &mut out);
        assert_eq!(out, src);
        // (0, 3): content moves 2 rows down and 1 column left; the top rows repeat row 0.
        shift_image(&src, side, 2, 0, 3, &mut out);
        for r in 0..side {
            for c in 0..side {
                let (sr, sc) = (r.saturating_sub(2), (c + 1).min(side - 1));
                assert_eq!(out[r * side + c], src[sr * side + sc], "({r},{c})");
            }
        }
    }

    #[test]
    fn a_crop_is_the_window_at_its_offset() {
        let side = 6;
        let src: Vec<f32> = (0..side * side).map(|i| i as f32).collect();
        let mut out = vec![0.0; 9];
        crop_image(&src, side, 2, 1, 3, &mut out);
        assert_eq!(out, [13.0, 14.0, 15.0, 19.0, 20.0, 21.0, 25.0, 26.0, 27.0]);
    }

    #[test]
    fn a_quarter_turn_is_an_exact_pixel_permutation_in_the_world_sense() {
        // +90° about world z takes world +x (rows) to world +y (columns):
        // (a, b) -> (−b, a), i.e. out[r][c] = in[c][S−1−r].
        let side = 6;
        let src: Vec<f32> = (0..side * side).map(|i| i as f32).collect();
        let mut out = vec![0.0; side * side];
        rotate_image(&src, side, FRAC_PI_2, &mut out);
        for r in 0..side {
            for c in 0..side {
                let expect = src[c * side + (side - 1 - r)];
                assert!((out[r * side + c] - expect).abs() < 1e-4, "({r},{c})");
            }
        }
    }

    #[test]
    fn image_and_action_rotate_in_the_same_sense() {
        // A bright pixel one step along +x from the centre of a 5x5 image, and an action
        // pointing along +x: after +90° both point along +y.
        let side = 5;
        let mut src = vec![0.0; side * side];
        src[3 * side + 2] = 1.0; // offset (a, b) = (1, 0)
        let mut out = vec![0.0; side * side];
        rotate_image(&src, side, FRAC_PI_2, &mut out);
        assert!(
            (out[2 * side + 3] - 1.0).abs() < 1e-5,
            "content moved to (0, +1)"
        );
        let a = rotate_action([0.0, 1.0, 0.0, 0.3, -0.2], FRAC_PI_2);
        assert!(a[1].abs() < 1e-6 && (a[2] - 1.0).abs() < 1e-6);
        assert_eq!((a[0], a[3], a[4]), (0.0, 0.3, -0.2));
    }

    #[test]
    fn rotated_actions_are_clipped_to_the_unit_square() {
        let a = rotate_action([0.0, 1.0, 1.0, 0.0, 0.0], 0.3);
        assert!(a[1..3].iter().all(|v| (-1.0..=1.0).contains(v)));
        assert_eq!(a[2], 1.0);
    }

    #[test]
    fn edges_are_replicated_not_zeroed() {
        let side = 8;
        let src = vec![0.25; side * side];
        let mut out = vec![0.0; side * side];
        rotate_image(&src, side, 0.7, &mut out);
        assert!(out.iter().all(|v| (v - 0.25).abs() < 1e-6));
    }
}
