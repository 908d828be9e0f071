//! Field types (direct sums of representations) and tensors that carry theirs.
//!
//! A feature map of field type ρ = ρ_1 ⊕ … ⊕ ρ_n is a `[batch, Σ dim ρ_i, height, width]`
//! tensor. The group acts on it by moving the base space and the fibres together:
//! (g·F)(x) = ρ(g) F(g⁻¹x). Rotations by multiples of 90° and the flips move pixels exactly;
//! other angles interpolate bilinearly (zero outside the image).
//!
//! ```
//! use equi::field::{FieldType, GeometricTensor};
//! use equi::group::Group;
//! let c4 = Group::Cyclic(4);
//! let ty = FieldType::new(c4, vec![c4.regular(); 2]).unwrap();
//! let x = GeometricTensor::new(tch::Tensor::randn([1, 8, 5, 5], tch::kind::FLOAT_CPU), ty).unwrap();
//! let g = c4.element(false, 1);
//! let back = x.transform(&g).unwrap().transform(&c4.inverse(&g)).unwrap();
//! assert!(back.tensor().allclose(x.tensor(), 1e-6, 1e-6, false));
//! ```

use std::fmt;

use tch::{Kind, Tensor};

use crate::error::{EquiError, Result};
use crate::group::{Element, Group, Rep};

/// A direct sum of representations of one group, in channel order.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct FieldType {
    group: Group,
    reps: Vec<Rep>,
}

impl FieldType {
    /// Every rep must belong to `group` and exist (no regular rep for SO(2)/O(2)).
    pub fn new(group: Group, reps: Vec<Rep>) -> Result<FieldType> {
        for rep in &reps {
            if rep.group != group {
                return Err(EquiError::Unsupported(format!(
                    "{rep} of {} in a field type of {group}",
                    rep.group
                )));
            }
            if rep.dim() == 0 {
                return Err(EquiError::Unsupported(format!(
                    "{group} has no {rep} representation"
                )));
            }
        }
        Ok(FieldType { group, reps })
    }

    /// `n` copies of the trivial representation (e.g. the 2 input channels depth + holding).
    pub fn trivial(group: Group, n: usize) -> FieldType {
        FieldType {
            group,
            reps: vec![group.trivial(); n],
        }
    }

    /// `n` copies of the regular representation of a finite group.
    pub fn regular(group: Group, n: usize) -> Result<FieldType> {
        FieldType::new(group, vec![group.regular(); n])
    }

    pub fn group(&self) -> Group {
        self.group
    }

    pub fn reps(&self) -> &[Rep] {
        &self.reps
    }

    /// The number of channels.
    pub fn size(&self) -> usize {
        self.reps.iter().map(Rep::dim).sum()
    }

    /// The first channel of each field.
    pub fn offsets(&self) -> Vec<usize> {
        self.reps
            .iter()
            .scan(0, |acc, r| {
                let start = *acc;
                *acc += r.dim();
                Some(start)
            })
            .collect()
    }

    /// `self ⊕ other`.
    pub fn concat(&self, other: &FieldType) -> Result<FieldType> {
        let mut reps = self.reps.clone();
        reps.extend_from_slice(&other.reps);
        FieldType::new(self.group, reps)
    }

    /// ρ(g) of the whole sum, a block-diagonal row-major `size × size` matrix.
    pub fn matrix(&self, g: &Element) -> Vec<f64> {
        let n = self.size();
        let mut m = vec![0.0; n * n];
        for (rep, off) in self.reps.iter().zip(self.offsets()) {
            let d = rep.dim();
            let block = rep.matrix(g);
            for i in 0..d {
                for j in 0..d {
                    m[(off + i) * n + off + j] = block[i * d + j];
                }
            }
        }
        m
    }

    /// Whether every field is a permutation representation (trivial or regular).
    pub fn is_permutation(&self) -> bool {
        self.reps.iter().all(Rep::is_permutation)
    }
}

impl fmt::Display for FieldType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}[", self.group)?;
        let mut i = 0;
        let mut first = true;
        while i < self.reps.len() {
            let run = self.reps[i..]
                .iter()
                .take_while(|r| **r == self.reps[i])
                .count();
            if !first {
                write!(f, " ⊕ ")?;
            }
            write!(f, "{run}×{}", self.reps[i])?;
            first = false;
            i += run;
        }
        write!(f, "]")
    }
}

/// A `[batch, channels, height, width]` tensor and the field type of its channels.
#[derive(Debug)]
pub struct GeometricTensor {
    tensor: Tensor,
    ftype: FieldType,
}

impl GeometricTensor {
    /// Fails unless `tensor` is 4-D with `ftype.size()` channels.
    pub fn new(tensor: Tensor, ftype: FieldType) -> Result<GeometricTensor> {
        let size = tensor.size();
        if size.len() != 4 || size[1] != ftype.size() as i64 {
            return Err(EquiError::Shape {
                what: format!("tensor of field type {ftype}"),
                expected: format!("[batch, {}, height, width]", ftype.size()),
                got: size,
            });
        }
        Ok(GeometricTensor { tensor, ftype })
    }

    pub fn tensor(&self) -> &Tensor {
        &self.tensor
    }

    pub fn into_tensor(self) -> Tensor {
        self.tensor
    }

    pub fn field_type(&self) -> &FieldType {
        &self.ftype
    }

    /// (g·F)(x) = ρ(g) F(g⁻¹x): exact for 90° multiples and flips, bilinear otherwise.
    pub fn transform(&self, g: &Element) -> Result<GeometricTensor> {
        let moved = transform_image(&self.tensor, g)?;
        let fibres = act_on_fibres(&moved, &self.ftype.matrix(g), self.ftype.size())?;
        GeometricTensor::new(fibres, self.ftype.clone())
    }
}

/// Applies a row-major `c × c` matrix to the channels of `[b, c, h, w]`.
pub fn act_on_fibres(x: &Tensor, m: &[f64], c: usize) -> Result<Tensor> {
    let m = Tensor::from_slice(m)
        .f_reshape([c as i64, c as i64])?
        .to_kind(x.kind())
        .to_device(x.device());
    Ok(Tensor::f_einsum("oi,bihw->bohw", &[&m, x], None::<&[i64]>)?)
}

/// Moves the pixels of `[.., h, w]` (square) so that content at offset (a, b) lands at g·(a, b).
pub fn transform_image(x: &Tensor, g: &Element) -> Result<Tensor> {
    let size = x.size();
    let n = size.len();
    if n < 2 || size[n - 1] != size[n - 2] {
        return Err(EquiError::Shape {
            what: "image to transform".into(),
            expected: "[.., side, side] (square)".into(),
            got: size,
        });
    }
    let (rows, cols) = (n as i64 - 2, n as i64 - 1);
    let flipped = if g.flip {
        x.f_flip([cols])?
    } else {
        x.shallow_clone()
    };
    match g.quarter_turns() {
        Some(q) => Ok(flipped.f_rot90(i64::from(q), [rows, cols])?),
        None => rotate_bilinear(&flipped, g.angle()),
    }
}

/// The kind to compute or return results in for inputs of `kind`: f64 stays f64 (exact
/// checks run in it), anything narrower (bf16 convolutions) is widened to f32.
pub(crate) fn wide_kind(kind: Kind) -> Kind {
    if kind == Kind::Double {
        Kind::Double
    } else {
        Kind::Float
    }
}

/// Rotation by θ about the image centre with bilinear interpolation and zeros outside.
pub fn rotate_bilinear(x: &Tensor, theta: f64) -> Result<Tensor> {
    let size = x.size();
    let n = size.len();
    let side = size[n - 1];
    let flat = x.f_reshape([-1, 1, side, side])?;
    let c = (side as f64 - 1.0) / 2.0;
    let (s, co) = theta.sin_cos();
    let mut grid = Vec::with_capacity((side * side * 2) as usize);
    for i in 0..side {
        for j in 0..side {
            let (a, b) = (i as f64 - c, j as f64 - c);
            // The output pixel at p samples the input at R(−θ)p.
            let (sa, sb) = (co * a + s * b, -s * a + co * b);
            let norm = if c > 0.0 { c } else { 1.0 };
            grid.push((sb / norm) as f32);
            grid.push((sa / norm) as f32);
        }
    }
    let grid = Tensor::from_slice(&grid)
        .f_reshape([1, side, side, 2])?
        .to_device(x.device())
        .to_kind(wide_kind(x.kind()))
        .f_expand([flat.size()[0], side, side, 2], false)?;
    let input = flat.to_kind(grid.kind());
    let out = input.f_grid_sampler(&grid, 0, 0, true)?.to_kind(x.kind());
    Ok(out.f_reshape(size)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_action_matches_the_plane_action() {
        // A single bright pixel at offset (a, b) must land at g·(a, b).
        let side = 7;
        let c = 3;
        let d4 = Group::Dihedral(4);
        for g in d4.elements().unwrap() {
            let img = Tensor::zeros([side, side], tch::kind::FLOAT_CPU);
            let _ = img.get(c + 2).get(c + 1).fill_(1.0);
            let out = transform_image(&img, &g).unwrap();
            let p = g.act_on_point([2.0, 1.0]);
            let (i, j) = (c + p[0].round() as i64, c + p[1].round() as i64);
            assert_eq!(out.double_value(&[i, j]), 1.0, "{g:?}");
            assert_eq!(out.sum(Kind::Float).double_value(&[]), 1.0);
        }
    }

    #[test]
    fn bilinear_rotation_agrees_with_the_exact_one_at_90_degrees() {
        let x = Tensor::randn([2, 3, 9, 9], tch::kind::FLOAT_CPU);
        let exact = x.rot90(1, [2, 3]);
        let interp = rotate_bilinear(&x, std::f64::consts::FRAC_PI_2).unwrap();
        let err = (&exact - &interp).abs().max().double_value(&[]);
        assert!(err < 1e-5, "{err}");
    }

    #[test]
    fn wrong_channel_count_is_a_clear_error() {
        let ty = FieldType::regular(Group::Cyclic(4), 2).unwrap();
        let err = GeometricTensor::new(Tensor::zeros([1, 7, 3, 3], tch::kind::FLOAT_CPU), ty)
            .unwrap_err();
        assert!(
            err.to_string().contains("[batch, 8, height, width]"),
            "{err}"
        );
        assert!(FieldType::regular(Group::So2 { max_freq: 3 }, 1).is_err());
    }

    #[test]
    fn display_groups_runs() {
        let d4 = Group::Dihedral(4);
        let mut reps = vec![d4.regular(); 3];
        reps.push(d4.trivial());
        reps.push(d4.rho1().unwrap());
        let ty = FieldType::new(d4, reps).unwrap();
        assert_eq!(ty.to_string(), "D4[3×regular ⊕ 1×trivial ⊕ 1×irrep(1,1)]");
        assert_eq!(ty.size(), 27);
    }
}
