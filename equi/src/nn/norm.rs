//! Nonlinearities and pooling for fields of any orthogonal representation (the SO(2)/O(2)
//! networks): the gated nonlinearity, norm max pooling and norm pooling. Each uses only the
//! field's norm, which every ρ(g) preserves.

use tch::{Kind, Tensor, nn};

use crate::error::Result;
use crate::field::{FieldType, GeometricTensor, wide_kind};
use crate::nn::conv::check_type;

/// `GatedNonLinearity1`: the input is `n` trivial gates followed by `n` fields; field i is
/// multiplied by sigmoid(gate i + b_i), b a learned bias; the gates are dropped.
#[derive(Debug)]
pub struct GatedNonLinearity {
    pub(crate) in_type: FieldType,
    pub(crate) out_type: FieldType,
    n_gates: i64,
    /// For each gated channel, the index of its gate.
    gate_of_channel: Tensor,
    bias: Tensor,
}

impl GatedNonLinearity {
    /// `gated` is the output type; the input type is `n` trivial gates ⊕ `gated`.
    pub fn new(p: &nn::Path, gated: &FieldType) -> Result<GatedNonLinearity> {
        let n = gated.reps().len();
        let in_type = FieldType::trivial(gated.group(), n).concat(gated)?;
        let idx: Vec<i64> = gated
            .reps()
            .iter()
            .enumerate()
            .flat_map(|(i, r)| std::iter::repeat_n(i as i64, r.dim()))
            .collect();
        Ok(GatedNonLinearity {
            in_type,
            out_type: gated.clone(),
            n_gates: n as i64,
            gate_of_channel: Tensor::from_slice(&idx).to_device(p.device()),
            bias: p.zeros("bias", &[n as i64]),
        })
    }

    /// The type the conv before it must produce.
    pub fn in_type(&self) -> &FieldType {
        &self.in_type
    }

    pub fn forward(&self, x: &GeometricTensor) -> Result<GeometricTensor> {
        check_type("GatedNonLinearity", &self.in_type, x)?;
        let t = x.tensor();
        let gates = t.f_narrow(1, 0, self.n_gates)?;
        let fields = t.f_narrow(1, self.n_gates, t.size()[1] - self.n_gates)?;
        let b = self.bias.to_kind(t.kind()).f_reshape([1, -1, 1, 1])?;
        let gates = (gates + b)
            .f_sigmoid()?
            .f_index_select(1, &self.gate_of_channel)?;
        GeometricTensor::new(fields * gates, self.out_type.clone())
    }
}

/// Channels of the fields of one dimension: (dim, channel indices field-major, field count).
fn fields_by_dim(ty: &FieldType) -> Vec<(i64, Vec<i64>, i64)> {
    let mut groups: Vec<(i64, Vec<i64>, i64)> = Vec::new();
    for (rep, off) in ty.reps().iter().zip(ty.offsets()) {
        let d = rep.dim() as i64;
        let ch = (off as i64..off as i64 + d).collect::<Vec<_>>();
        match groups.iter_mut().find(|g| g.0 == d) {
            Some(g) => {
                g.1.extend(ch);
                g.2 += 1;
            }
            None => groups.push((d, ch, 1)),
        }
    }
    groups
}

/// Gathers per-dimension results back into the field type's channel order.
#[derive(Debug)]
struct DimGroups {
    groups: Vec<(i64, Tensor, i64)>,
    /// `None` when the grouped order is already the channel order.
    inverse: Option<Tensor>,
}

impl DimGroups {
    fn new(ty: &FieldType, device: tch::Device) -> DimGroups {
        let groups = fields_by_dim(ty);
        let order: Vec<i64> = groups.iter().flat_map(|g| g.1.iter().copied()).collect();
        let inverse = if order.iter().enumerate().all(|(i, &c)| i as i64 == c) {
            None
        } else {
            let mut inv = vec![0i64; order.len()];
            for (pos, &c) in order.iter().enumerate() {
                inv[c as usize] = pos as i64;
            }
            Some(Tensor::from_slice(&inv).to_device(device))
        };
        let groups = groups
            .into_iter()
            .map(|(d, ch, n)| (d, Tensor::from_slice(&ch).to_device(device), n))
            .collect();
        DimGroups { groups, inverse }
    }
}

/// Spatial max pooling by field norm (kernel = stride): each window keeps the field vector of
/// largest norm.
#[derive(Debug)]
pub struct NormMaxPool {
    pub(crate) ftype: FieldType,
    kernel: i64,
    dims: DimGroups,
}

impl NormMaxPool {
    pub fn new(ftype: &FieldType, kernel: i64) -> NormMaxPool {
        NormMaxPool {
            ftype: ftype.clone(),
            kernel,
            dims: DimGroups::new(ftype, tch::Device::Cpu),
        }
    }

    pub fn forward(&self, x: &GeometricTensor) -> Result<GeometricTensor> {
        check_type("NormMaxPool", &self.ftype, x)?;
        let t = x.tensor();
        let size = t.size();
        let (b, h, w) = (size[0], size[2], size[3]);
        let k = self.kernel;
        let mut parts = Vec::with_capacity(self.dims.groups.len());
        for (d, channels, n) in &self.dims.groups {
            let xs = t
                .f_index_select(1, &channels.to_device(t.device()))?
                .f_reshape([b, *n, *d, h, w])?;
            // bf16 norms would tie far more often than f32 ones; f64 stays f64.
            let norms =
                xs.f_square()?
                    .f_sum_dim_intlist([2i64].as_slice(), false, wide_kind(t.kind()))?;
            let (_, idx) =
                norms.f_max_pool2d_with_indices([k, k], [k, k], [0, 0], [1, 1], false)?;
            let (ho, wo) = (idx.size()[2], idx.size()[3]);
            let idx = idx
                .f_reshape([b, *n, 1, ho * wo])?
                .f_expand([b, *n, *d, ho * wo], false)?;
            let picked = xs.f_reshape([b, *n, *d, h * w])?.f_gather(3, &idx, false)?;
            parts.push(picked.f_reshape([b, n * d, ho, wo])?);
        }
        let mut y = if parts.len() == 1 {
            parts.remove(0)
        } else {
            Tensor::f_cat(&parts, 1)?
        };
        if let Some(inv) = &self.dims.inverse {
            y = y.f_index_select(1, &inv.to_device(y.device()))?;
        }
        GeometricTensor::new(y, self.ftype.clone())
    }
}

/// Each field → its Euclidean norm: one invariant per field, in field order.
#[derive(Debug)]
pub struct NormPool {
    pub(crate) in_type: FieldType,
    pub(crate) out_type: FieldType,
    dims: DimGroups,
    /// Field order of the grouped norms → original field order.
    field_inverse: Option<Tensor>,
}

impl NormPool {
    pub fn new(in_type: &FieldType) -> NormPool {
        let dims = DimGroups::new(in_type, tch::Device::Cpu);
        // The fields of each dim group, in order, give the grouped field order.
        let mut field_order: Vec<i64> = Vec::new();
        for (d, _, _) in &dims.groups {
            field_order.extend(
                in_type
                    .reps()
                    .iter()
                    .enumerate()
                    .filter(|(_, r)| r.dim() as i64 == *d)
                    .map(|(i, _)| i as i64),
            );
        }
        let field_inverse = if field_order.iter().enumerate().all(|(i, &f)| i as i64 == f) {
            None
        } else {
            let mut inv = vec![0i64; field_order.len()];
            for (pos, &f) in field_order.iter().enumerate() {
                inv[f as usize] = pos as i64;
            }
            Some(Tensor::from_slice(&inv))
        };
        let out_type = FieldType::trivial(in_type.group(), in_type.reps().len());
        NormPool {
            in_type: in_type.clone(),
            out_type,
            dims,
            field_inverse,
        }
    }

    pub fn out_type(&self) -> &FieldType {
        &self.out_type
    }

    pub fn forward(&self, x: &GeometricTensor) -> Result<GeometricTensor> {
        check_type("NormPool", &self.in_type, x)?;
        let t = x.tensor();
        let size = t.size();
        let (b, h, w) = (size[0], size[2], size[3]);
        let mut parts = Vec::with_capacity(self.dims.groups.len());
        for (d, channels, n) in &self.dims.groups {
            let xs = t
                .f_index_select(1, &channels.to_device(t.device()))?
                .f_reshape([b, *n, *d, h, w])?;
            // ε keeps the gradient finite at a zero field.
            let sq = xs
                .f_square()?
                .f_sum_dim_intlist([2i64].as_slice(), false, None::<Kind>)?;
            parts.push((sq + 1e-12).f_sqrt()?);
        }
        let mut y = if parts.len() == 1 {
            parts.remove(0)
        } else {
            Tensor::f_cat(&parts, 1)?
        };
        if let Some(inv) = &self.field_inverse {
            y = y.f_index_select(1, &inv.to_device(y.device()))?;
        }
        GeometricTensor::new(y, self.out_type.clone())
    }
}
