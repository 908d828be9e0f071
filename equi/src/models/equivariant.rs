//! The equivariant encoder, actor and critic: docs/REFERENCE.md §1.2–1.4 for C_N and D_N (regular
//! fields, ReLU, max pooling), §1.6 for SO(2) and O(2) (copies of every irrep up to the maximum
//! frequency, gated nonlinearities, norm max pooling, norm pooling in the Q heads).

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use tch::{Kind, Tensor, nn};

use crate::error::{EquiError, Result};
use crate::field::{FieldType, GeometricTensor, wide_kind};
use crate::group::{Group, Rep};
use crate::models::{SacActor, SacCritic, check_action, check_obs, clamp_log_std};
use crate::nn::{
    Compute, EquivariantModule, GatedNonLinearity, GroupPooling, NormMaxPool, NormPool,
    PointwiseMaxPool, R2Conv, R2ConvConfig, ReLU, Sequential, to_onednn,
};

/// The field multipliers of the seven encoder layers (× n_hidden / 8), their padding, and
/// whether a 2×2 max pool follows.
const LAYERS: [(i64, i64, bool); 7] = [
    (1, 1, true),
    (2, 1, true),
    (4, 1, true),
    (8, 1, true),
    (16, 1, false),
    (8, 0, true),
    (8, 0, false),
];

fn check_group(group: Group) -> Result<()> {
    match group {
        Group::Cyclic(n) | Group::Dihedral(n) if n >= 3 => Ok(()),
        Group::Cyclic(_) | Group::Dihedral(_) => Err(EquiError::Unsupported(format!(
            "{group}: the SAC networks need N ≥ 3 (for N ≤ 2, ρ₁ is not two-dimensional)"
        ))),
        Group::So2 { max_freq } | Group::O2 { max_freq } if max_freq >= 1 => Ok(()),
        Group::So2 { .. } | Group::O2 { .. } => Err(EquiError::Unsupported(format!(
            "{group}: the SAC networks need maximum frequency ≥ 1 for ρ₁"
        ))),
    }
}

fn check_width(n_hidden: i64) -> Result<()> {
    if n_hidden < 8 || n_hidden % 8 != 0 {
        return Err(EquiError::Unsupported(format!(
            "n_hidden {n_hidden}: must be a positive multiple of 8"
        )));
    }
    Ok(())
}

/// The representation of dθ: trivial (the reference) or the sign rep.
fn dtheta_rep(group: Group, sign: bool) -> Result<Rep> {
    if sign && group.has_flip() {
        group.sign()
    } else {
        Ok(group.trivial())
    }
}

/// The hidden field type of `n` "copies": n regular fields for C_N and D_N, n copies of
/// [every irrep up to the maximum frequency] for SO(2) and O(2) (7 or 8 channels each for
/// frequency 3).
pub fn hidden_type(group: Group, n: usize) -> Result<FieldType> {
    if group.order().is_some() {
        FieldType::regular(group, n)
    } else {
        let copy = group.irreps();
        FieldType::new(group, (0..n).flat_map(|_| copy.iter().copied()).collect())
    }
}

/// conv → nonlinearity (ReLU, or the gate for SO(2)/O(2)), with a 2×2 max pool when `pool`
/// (pointwise on regular fields, by norm otherwise).
fn conv_block(
    p: &nn::Path,
    in_type: &FieldType,
    out: &FieldType,
    config: R2ConvConfig,
    pool: bool,
) -> Result<Vec<Box<dyn EquivariantModule>>> {
    let mut block: Vec<Box<dyn EquivariantModule>> = Vec::new();
    if out.is_permutation() {
        block.push(Box::new(R2Conv::new(p, in_type, out, config)?));
        // Pointwise ReLU and max pooling commute on regular fields: pooling first is the same
        // function with a quarter of the ReLU work.
        if pool {
            block.push(Box::new(PointwiseMaxPool::new(out, 2)?));
        }
        block.push(Box::new(ReLU::new(out)?));
    } else {
        // Gates do not commute with the norm pool: it pools the gated fields.
        let gate = GatedNonLinearity::new(&(p / "gate"), out)?;
        block.push(Box::new(R2Conv::new(p, in_type, gate.in_type(), config)?));
        block.push(Box::new(gate));
        if pool {
            block.push(Box::new(NormMaxPool::new(out, 2)));
        }
    }
    Ok(block)
}

/// `EquivariantEncoder128` (and its SO(2)/O(2) versions): 2 trivial fields on 128×128 →
/// n_hidden hidden fields ([`hidden_type`]) on 1×1.
#[derive(Debug)]
pub struct EquiEncoder {
    net: Sequential,
    in_type: FieldType,
    /// Inference mode (cached filters).
    inference: AtomicBool,
    /// oneDNN inference failed once (and will not be tried again).
    onednn_failed: AtomicBool,
    compute: Mutex<Compute>,
    /// Subtracted from the depth channel before the first layer (metres; 0 = none).
    depth_offset: f64,
}

impl EquiEncoder {
    pub fn new(p: &nn::Path, group: Group, n_hidden: i64) -> Result<EquiEncoder> {
        check_group(group)?;
        check_width(n_hidden)?;
        let in_type = FieldType::trivial(group, 2);
        let mut layers: Vec<Box<dyn EquivariantModule>> = Vec::new();
        let mut ty = in_type.clone();
        for (i, &(mult, pad, pool)) in LAYERS.iter().enumerate() {
            let out = hidden_type(group, (mult * n_hidden / 8) as usize)?;
            let name = p / format!("conv{}", i + 1);
            layers.extend(conv_block(
                &name,
                &ty,
                &out,
                R2ConvConfig::new(3, pad),
                pool,
            )?);
            ty = out;
        }
        Ok(EquiEncoder {
            net: Sequential::new(layers)?,
            in_type,
            inference: AtomicBool::new(false),
            onednn_failed: AtomicBool::new(false),
            compute: Mutex::new(Compute::default()),
            depth_offset: 0.0,
        })
    }

    /// Feeds the network depth − `offset` (metres) instead of the depth. A constant shift
    /// keeps every equivariance and, with the first layer's biases, spans the same functions;
    /// what it changes is the start. A heightmap is ≥ 0 everywhere, so a first-layer field
    /// whose filter sums negative is dead on every input from initialisation on, and at a
    /// narrow width that can be half the layer: torch seed 1 at n_hidden 16 loses one of its
    /// two fields, and that actor never learns where the block is (docs/BENCHMARKS.md).
    /// Centred input (about the mean depth) leaves no filter negative on every input.
    pub fn with_depth_offset(mut self, offset: f64) -> Self {
        self.depth_offset = offset;
        self
    }

    pub fn out_type(&self) -> &FieldType {
        self.net.out_type()
    }

    /// `[batch, 2, 128, 128]` → n_hidden hidden fields at 1×1 (a dense tensor).
    pub fn forward(&self, obs: &Tensor) -> Result<GeometricTensor> {
        check_obs("EquiEncoder", obs)?;
        let shifted;
        let obs = if self.depth_offset == 0.0 {
            obs
        } else {
            let depth = obs.f_narrow(1, 0, 1)? - self.depth_offset;
            shifted = Tensor::f_cat(&[depth, obs.f_narrow(1, 1, obs.size()[1] - 1)?], 1)?;
            &shifted
        };
        // Only the C_N/D_N nets (permutation fields) are made of layers that take oneDNN
        // tensors; the SO(2)/O(2) gates and norm pools are not.
        if self.inference.load(Ordering::Relaxed)
            && self.out_type().is_permutation()
            && !self.onednn_failed.load(Ordering::Relaxed)
        {
            match self.forward_onednn(obs) {
                Ok(Some(y)) => return Ok(y),
                Ok(None) => {}
                // A CPU without oneDNN's bf16 kernels: the dense path works everywhere.
                Err(e) => {
                    tracing::warn!(
                        "EquiEncoder: oneDNN inference failed ({e}); using dense convolutions"
                    );
                    self.onednn_failed.store(true, Ordering::Relaxed);
                }
            }
        }
        self.net.forward(&GeometricTensor::new(
            obs.shallow_clone(),
            self.in_type.clone(),
        )?)
    }

    /// The net on oneDNN tensors, or `None` where oneDNN does not apply ([`to_onednn`]).
    fn forward_onednn(&self, obs: &Tensor) -> Result<Option<GeometricTensor>> {
        let compute = self.compute.lock().map(|c| *c).unwrap_or_default();
        let Some(x) = to_onednn(obs, compute)? else {
            return Ok(None);
        };
        let y = self
            .net
            .forward(&GeometricTensor::new(x, self.in_type.clone())?)?;
        let ty = y.field_type().clone();
        let dense = y.into_tensor().f_to_dense(None::<Kind>, false)?;
        Ok(Some(GeometricTensor::new(dense, ty)?))
    }

    /// Inference mode: cached filters and, with `Compute::onednn`, oneDNN tensors.
    pub fn set_cache(&self, enabled: bool) {
        self.net.set_cache(enabled);
        self.inference.store(enabled, Ordering::Relaxed);
    }

    pub fn set_compute(&self, compute: Compute) {
        self.net.set_compute(compute);
        if let Ok(mut c) = self.compute.lock() {
            *c = compute;
        }
    }
}

/// `EquivariantSACActor(Dihedral)`: the encoder and a 1×1 R2Conv to 1 ρ₁ (the (dx, dy) mean)
/// and 8 trivial fields (the p, dz, dθ means and the five log-stds). With `dtheta_sign`, the dθ
/// mean is a sign field.
#[derive(Debug)]
pub struct EquiActor {
    encoder: EquiEncoder,
    head: R2Conv,
}

impl EquiActor {
    pub fn new(p: &nn::Path, group: Group, n_hidden: i64, dtheta_sign: bool) -> Result<EquiActor> {
        let encoder = EquiEncoder::new(&(p / "enc"), group, n_hidden)?;
        let t = group.trivial();
        let mut reps = vec![group.rho1()?, t, t, dtheta_rep(group, dtheta_sign)?];
        reps.extend([t; 5]);
        let out = FieldType::new(group, reps)?;
        let head = R2Conv::new(
            &(p / "head"),
            encoder.out_type(),
            &out,
            R2ConvConfig::new(1, 0),
        )?;
        Ok(EquiActor { encoder, head })
    }

    /// See [`EquiEncoder::with_depth_offset`].
    pub fn with_depth_offset(mut self, offset: f64) -> Self {
        self.encoder = self.encoder.with_depth_offset(offset);
        self
    }
}

impl SacActor for EquiActor {
    fn forward(&self, obs: &Tensor) -> Result<(Tensor, Tensor)> {
        let h = self.encoder.forward(obs)?;
        let out = self.head.forward(&h)?.into_tensor().f_flatten(1, 3)?;
        let out = out.to_kind(wide_kind(out.kind())); // [B, 10]
        // [dx, dy | p, dz, dθ | log-stds] → mean [p, dx, dy, dz, dθ].
        let mean = Tensor::f_cat(
            &[
                out.f_narrow(1, 2, 1)?,
                out.f_narrow(1, 0, 2)?,
                out.f_narrow(1, 3, 2)?,
            ],
            1,
        )?;
        let log_std = clamp_log_std(&out.f_narrow(1, 5, 5)?)?;
        Ok((mean, log_std))
    }

    fn set_inference(&self, enabled: bool) {
        self.encoder.set_cache(enabled);
        self.head.set_cache(enabled);
    }

    /// Only the encoder: the 1×1 head (negligible work) stays fp32 so the outputs keep full
    /// precision.
    fn set_compute(&self, compute: Compute) {
        self.encoder.set_compute(compute);
    }
}

/// One Q head: 1×1 R2Conv to n_hidden hidden fields, ReLU and GroupPooling (or the gate and
/// NormPool for SO(2)/O(2)), 1×1 R2Conv to 1 trivial.
#[derive(Debug)]
struct QHead {
    net: Sequential,
}

impl QHead {
    fn new(p: &nn::Path, in_type: &FieldType, n_hidden: i64) -> Result<QHead> {
        let group = in_type.group();
        let hidden = hidden_type(group, n_hidden as usize)?;
        let mut layers = conv_block(
            &(p / "conv1"),
            in_type,
            &hidden,
            R2ConvConfig::new(1, 0),
            false,
        )?;
        let pool: Box<dyn EquivariantModule> = if hidden.is_permutation() {
            Box::new(GroupPooling::new(&hidden)?)
        } else {
            Box::new(NormPool::new(&hidden))
        };
        let out = FieldType::trivial(group, 1);
        let last = R2Conv::new(
            &(p / "conv2"),
            pool.out_type(),
            &out,
            R2ConvConfig::new(1, 0),
        )?;
        layers.push(pool);
        layers.push(Box::new(last));
        Ok(QHead {
            net: Sequential::new(layers)?,
        })
    }
}

/// `EquivariantSACCritic(Dihedral)`: one encoder; the state's hidden fields are concatenated
/// with the action as [n_hidden hidden fields | p, dz, dθ | ρ₁ (dx, dy)]; two invariant Q heads.
#[derive(Debug)]
pub struct EquiCritic {
    encoder: EquiEncoder,
    joint_type: FieldType,
    q1: QHead,
    q2: QHead,
}

impl EquiCritic {
    pub fn new(p: &nn::Path, group: Group, n_hidden: i64, dtheta_sign: bool) -> Result<EquiCritic> {
        let encoder = EquiEncoder::new(&(p / "enc"), group, n_hidden)?;
        let t = group.trivial();
        let action_type = FieldType::new(
            group,
            vec![t, t, dtheta_rep(group, dtheta_sign)?, group.rho1()?],
        )?;
        let joint_type = encoder.out_type().concat(&action_type)?;
        let q1 = QHead::new(&(p / "q1"), &joint_type, n_hidden)?;
        let q2 = QHead::new(&(p / "q2"), &joint_type, n_hidden)?;
        Ok(EquiCritic {
            encoder,
            joint_type,
            q1,
            q2,
        })
    }

    /// See [`EquiEncoder::with_depth_offset`].
    pub fn with_depth_offset(mut self, offset: f64) -> Self {
        self.encoder = self.encoder.with_depth_offset(offset);
        self
    }
}

impl SacCritic for EquiCritic {
    fn encode(&self, obs: &Tensor) -> Result<Tensor> {
        let h = self.encoder.forward(obs)?.into_tensor();
        Ok(h.to_kind(wide_kind(h.kind())))
    }

    fn q(&self, h: &Tensor, action: &Tensor) -> Result<(Tensor, Tensor)> {
        check_action("EquiCritic", action)?;
        let b = action.size()[0];
        let a = action.to_kind(h.kind());
        let inv = Tensor::f_cat(&[a.f_narrow(1, 0, 1)?, a.f_narrow(1, 3, 2)?], 1)?;
        let joint = Tensor::f_cat(
            &[
                h.shallow_clone(),
                inv.f_reshape([b, 3, 1, 1])?,
                a.f_narrow(1, 1, 2)?.f_reshape([b, 2, 1, 1])?,
            ],
            1,
        )?;
        let joint = GeometricTensor::new(joint, self.joint_type.clone())?;
        let q1 = self.q1.net.forward(&joint)?.into_tensor().f_flatten(1, 3)?;
        let q2 = self.q2.net.forward(&joint)?.into_tensor().f_flatten(1, 3)?;
        Ok((
            q1.to_kind(wide_kind(q1.kind())),
            q2.to_kind(wide_kind(q2.kind())),
        ))
    }

    /// Only the encoder: the 1×1 Q heads stay fp32, so Q and the action keep full precision.
    fn set_compute(&self, compute: Compute) {
        self.encoder.set_compute(compute);
    }
}
