//! Nonlinearities and pooling for permutation representations (trivial and regular fields):
//! pointwise ReLU, spatial max pooling, and group pooling.

use tch::Tensor;

use crate::error::{EquiError, Result};
use crate::field::{FieldType, GeometricTensor};
use crate::nn::conv::check_type;

fn require_permutation(layer: &str, ty: &FieldType) -> Result<()> {
    if !ty.is_permutation() {
        return Err(EquiError::Unsupported(format!(
            "{layer} commutes only with permutation representations (trivial, regular); {ty} has others: \
             use a gated or norm nonlinearity"
        )));
    }
    Ok(())
}

/// Pointwise ReLU on trivial and regular fields.
#[derive(Debug)]
pub struct ReLU {
    pub(crate) ftype: FieldType,
}

impl ReLU {
    pub fn new(ftype: &FieldType) -> Result<ReLU> {
        require_permutation("ReLU", ftype)?;
        Ok(ReLU {
            ftype: ftype.clone(),
        })
    }

    pub fn forward(&self, x: &GeometricTensor) -> Result<GeometricTensor> {
        check_type("ReLU", &self.ftype, x)?;
        GeometricTensor::new(x.tensor().f_relu()?, self.ftype.clone())
    }
}

/// Spatial max pooling (kernel = stride) on trivial and regular fields. It commutes with 90°
/// turns about the centre when the input side is a multiple of the kernel.
#[derive(Debug)]
pub struct PointwiseMaxPool {
    pub(crate) ftype: FieldType,
    kernel: i64,
}

impl PointwiseMaxPool {
    pub fn new(ftype: &FieldType, kernel: i64) -> Result<PointwiseMaxPool> {
        require_permutation("PointwiseMaxPool", ftype)?;
        Ok(PointwiseMaxPool {
            ftype: ftype.clone(),
            kernel,
        })
    }

    pub fn forward(&self, x: &GeometricTensor) -> Result<GeometricTensor> {
        check_type("PointwiseMaxPool", &self.ftype, x)?;
        let k = self.kernel;
        GeometricTensor::new(
            x.tensor()
                .f_max_pool2d([k, k], [k, k], [0, 0], [1, 1], false)?,
            self.ftype.clone(),
        )
    }
}

/// The maximum over the |G| channels of each regular field: one invariant per field. Trivial
/// fields pass through.
#[derive(Debug)]
pub struct GroupPooling {
    pub(crate) in_type: FieldType,
    out_type: FieldType,
    /// Runs of consecutive fields of one kind: (first channel, fields, |G| or 1).
    runs: Vec<(i64, i64, i64)>,
}

impl GroupPooling {
    pub fn new(in_type: &FieldType) -> Result<GroupPooling> {
        require_permutation("GroupPooling", in_type)?;
        let mut runs: Vec<(i64, i64, i64)> = Vec::new();
        // Fields are trivial (dim 1) or regular (dim |G|): consecutive fields of one dim form a run.
        for (rep, off) in in_type.reps().iter().zip(in_type.offsets()) {
            let d = rep.dim() as i64;
            match runs.last_mut() {
                Some((_, n, dim)) if *dim == d => *n += 1,
                _ => runs.push((off as i64, 1, d)),
            }
        }
        let out_type = FieldType::trivial(in_type.group(), in_type.reps().len());
        Ok(GroupPooling {
            in_type: in_type.clone(),
            out_type,
            runs,
        })
    }

    pub fn out_type(&self) -> &FieldType {
        &self.out_type
    }

    pub fn forward(&self, x: &GeometricTensor) -> Result<GeometricTensor> {
        check_type("GroupPooling", &self.in_type, x)?;
        let t = x.tensor();
        let size = t.size();
        let (b, h, w) = (size[0], size[2], size[3]);
        let mut parts = Vec::with_capacity(self.runs.len());
        for &(start, n, d) in &self.runs {
            let slice = t.f_narrow(1, start, n * d)?;
            parts.push(if d == 1 {
                slice
            } else {
                slice.f_reshape([b, n, d, h, w])?.f_amax([2], false)?
            });
        }
        let y = if parts.len() == 1 {
            parts.remove(0)
        } else {
            Tensor::f_cat(&parts, 1)?
        };
        GeometricTensor::new(y, self.out_type.clone())
    }
}
