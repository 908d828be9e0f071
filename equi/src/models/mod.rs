//! The SAC networks: the equivariant actor and twin-Q critic (Wang et al., CoRL 2022;
//! `docs/REFERENCE.md` §1.2–1.6), the plain CNN baseline (§1.7) and the FERM encoder (§1.8).
//!
//! Every network reads observations `[batch, 2, 128, 128]` (depth, holding-flag plane) and
//! actions `[batch, 5]` in the order `[p, dx, dy, dz, dθ]`, in [−1, 1].
//!
//! ```
//! use equi::group::Group;
//! use equi::models::{self, Architecture, NetConfig};
//! let d4 = Architecture::Equivariant(Group::Dihedral(4));
//! let cfg = NetConfig { actor_arch: d4, critic_arch: d4, n_hidden: 8, ..Default::default() };
//! let vs = tch::nn::VarStore::new(tch::Device::Cpu);
//! let actor = models::actor(&(vs.root() / "actor"), &cfg).unwrap();
//! let critic = models::critic(&(vs.root() / "critic"), &cfg).unwrap();
//! let obs = tch::Tensor::rand([2, 2, 128, 128], tch::kind::FLOAT_CPU);
//! tch::manual_seed(0);
//! let s = actor.sample(&obs).unwrap();
//! let (q1, q2) = critic.forward(&obs, &s.action).unwrap();
//! assert_eq!(s.action.size(), [2, 5]);
//! assert_eq!(s.log_prob.size(), [2, 1]);
//! assert_eq!(q1.size(), [2, 1]);
//! assert_eq!(q2.size(), [2, 1]);
//! ```

pub mod cnn;
pub mod equivariant;
mod from_config;

pub use from_config::net_config;

use tch::{Kind, Tensor, nn};

use crate::error::{EquiError, Result};
use crate::group::{Element, Group};
use crate::nn::Compute;

pub use cnn::{CnnActor, CnnCritic, FERM_FEATURE, FermActor, FermCritic, FermEncoder};
pub use equivariant::{EquiActor, EquiCritic, EquiEncoder};

/// log-std bounds of the reference (LOG_SIG_MIN, LOG_SIG_MAX).
pub const LOG_STD_MIN: f64 = -20.0;
pub const LOG_STD_MAX: f64 = 2.0;
/// The observation side every network is built for.
pub const OBS_SIDE: i64 = 128;
/// Observation channels: depth and the holding flag.
pub const OBS_CHANNELS: i64 = 2;
/// Action dimensions `[p, dx, dy, dz, dθ]`.
pub const ACTION_DIM: i64 = 5;

/// Which network family.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Architecture {
    /// Equivariant SAC for C_N, D_N (N ≥ 3), SO(2) or O(2).
    Equivariant(Group),
    /// Plain CNN SAC (docs/REFERENCE.md §1.7).
    Cnn,
    /// The FERM networks (docs/REFERENCE.md §1.8): conv encoder to 50-d + LayerNorm, MLP heads.
    Ferm,
}

/// How to build an actor or a critic.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NetConfig {
    /// The actor's network family.
    pub actor_arch: Architecture,
    /// The critic's: the same as the actor's but in the paper's mixed models (`equi_actor`:
    /// an equivariant actor with a CNN critic; `equi_critic`: the reverse).
    pub critic_arch: Architecture,
    /// Width of the equivariant encoder (the reference's 64; must be a multiple of 8).
    pub n_hidden: i64,
    /// Treat dθ as the sign representation under reflections (geometrically right); the
    /// reference keeps it invariant (false).
    pub dtheta_sign: bool,
    /// Precision and layout of the equivariant encoder's convolutions (the heads stay fp32).
    /// The default is [`fast_compute`] on the CPU: bf16 where this CPU computes it natively,
    /// fp32 where it would be emulated (~10× slower), channels-last and oneDNN inference
    /// either way. `Compute::default()` is plain fp32 NCHW.
    pub compute: Compute,
    /// Subtracted from the depth channel before the first layer, metres (0 = none, the
    /// reference); the equivariant networks only ([`EquiEncoder::with_depth_offset`]).
    pub depth_offset: f64,
}

/// bf16 convolutions in channels-last, oneDNN inference: the fastest where bf16 is native
/// (AMX on the development CPU, n_hidden 64: `examples/equi_bench.rs`; oneDNN cut batch-1
/// inference ~6× against dense bf16 channels-last). Outputs differ from fp32 by bf16 rounding
/// (~4e-3 relative); equivariance to 90° turns and flips still holds to 1e-4 (they permute
/// pixels, and rounding is pointwise).
pub const BF16_COMPUTE: Compute = Compute {
    bf16: true,
    channels_last: true,
    onednn: true,
};

/// fp32 convolutions in channels-last, oneDNN inference: the fastest on a CPU without native
/// bf16 (on an AVX2-only AMD EPYC, bf16 trained 10× slower than this; docs/BENCHMARKS.md).
pub const FP32_COMPUTE: Compute = Compute {
    bf16: false,
    channels_last: true,
    onednn: true,
};

/// The fastest compute on `device`: bf16 on a CUDA GPU and on a CPU with native bf16
/// (AVX512-BF16, which every AMX CPU also has), fp32 on any other CPU.
pub fn fast_compute(device: tch::Device) -> Compute {
    if device.is_cuda() || cpu_has_native_bf16() {
        BF16_COMPUTE
    } else {
        FP32_COMPUTE
    }
}

fn cpu_has_native_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

impl Default for NetConfig {
    fn default() -> Self {
        NetConfig {
            actor_arch: Architecture::Equivariant(Group::Dihedral(4)),
            critic_arch: Architecture::Equivariant(Group::Dihedral(4)),
            n_hidden: 64,
            dtheta_sign: false,
            compute: fast_compute(tch::Device::Cpu),
            depth_offset: 0.0,
        }
    }
}

/// A tanh-squashed Gaussian action, its log-probability and the greedy action.
#[derive(Debug)]
pub struct PolicySample {
    /// `[batch, 5]` in (−1, 1).
    pub action: Tensor,
    /// `[batch, 1]`: log π(a|s) with the tanh correction.
    pub log_prob: Tensor,
    /// `[batch, 5]`: tanh(mean).
    pub greedy: Tensor,
}

/// The policy side of SAC.
pub trait SacActor: Send + std::fmt::Debug {
    /// The Gaussian's mean (before tanh) and its log-std clamped to [−20, 2], each `[batch, 5]`.
    fn forward(&self, obs: &Tensor) -> Result<(Tensor, Tensor)>;

    /// Reparameterised sample with noise from torch's global generator (seed it with
    /// `tch::manual_seed`).
    fn sample(&self, obs: &Tensor) -> Result<PolicySample> {
        let (mean, log_std) = self.forward(obs)?;
        let noise = mean.f_randn_like()?;
        squashed_gaussian(&mean, &log_std, &noise)
    }

    /// tanh(mean): the evaluation action.
    fn greedy(&self, obs: &Tensor) -> Result<Tensor> {
        Ok(self.forward(obs)?.0.f_tanh()?)
    }

    /// Inference mode: cache expanded filters until the weights change (no gradients flow).
    fn set_inference(&self, _enabled: bool) {}

    /// Precision and layout of the convolutions (equivariant networks; the CNN baselines
    /// ignore it).
    fn set_compute(&self, _compute: Compute) {}
}

/// The twin Q functions of SAC: an image encoder that does not see the action, then the Q
/// heads on its features and the action.
pub trait SacCritic: Send + std::fmt::Debug {
    /// The encoder's features of `obs` (what [`SacCritic::q`] reads).
    fn encode(&self, obs: &Tensor) -> Result<Tensor>;

    /// (Q1, Q2), each `[batch, 1]`, from [`SacCritic::encode`]'s features and the action.
    fn q(&self, features: &Tensor, action: &Tensor) -> Result<(Tensor, Tensor)>;

    /// (Q1, Q2), each `[batch, 1]`.
    fn forward(&self, obs: &Tensor, action: &Tensor) -> Result<(Tensor, Tensor)> {
        self.q(&self.encode(obs)?, action)
    }

    /// Precision and layout of the convolutions (equivariant networks; the CNN baselines
    /// ignore it).
    fn set_compute(&self, _compute: Compute) {}
}

/// u = mean + std·ε, a = tanh(u), log π = Σ [log N(u; mean, std) − log(1 − a² + 1e-6)].
pub fn squashed_gaussian(mean: &Tensor, log_std: &Tensor, noise: &Tensor) -> Result<PolicySample> {
    let std = log_std.f_exp()?;
    let u = mean + &std * noise;
    let action = u.f_tanh()?;
    let log_normal = noise.f_square()? * -0.5 - log_std - 0.5 * (2.0 * std::f64::consts::PI).ln();
    let correction = (action.f_square()?.f_neg()? + 1.0 + 1e-6).f_log()?;
    let log_prob =
        (log_normal - correction).f_sum_dim_intlist([1i64].as_slice(), true, Kind::Float)?;
    Ok(PolicySample {
        action,
        log_prob,
        greedy: mean.f_tanh()?,
    })
}

/// Builds the actor for `cfg`.
pub fn actor(p: &nn::Path, cfg: &NetConfig) -> Result<Box<dyn SacActor>> {
    let actor: Box<dyn SacActor> = match cfg.actor_arch {
        Architecture::Equivariant(group) => Box::new(
            EquiActor::new(p, group, cfg.n_hidden, cfg.dtheta_sign)?
                .with_depth_offset(cfg.depth_offset),
        ),
        arch if cfg.depth_offset != 0.0 => return Err(no_depth_offset(cfg, arch)),
        Architecture::Cnn => Box::new(CnnActor::new(p)?),
        Architecture::Ferm => Box::new(FermActor::new(p)?),
    };
    actor.set_compute(cfg.compute);
    Ok(actor)
}

/// Builds the critic for `cfg`.
pub fn critic(p: &nn::Path, cfg: &NetConfig) -> Result<Box<dyn SacCritic>> {
    let critic: Box<dyn SacCritic> = match cfg.critic_arch {
        Architecture::Equivariant(group) => Box::new(
            EquiCritic::new(p, group, cfg.n_hidden, cfg.dtheta_sign)?
                .with_depth_offset(cfg.depth_offset),
        ),
        arch if cfg.depth_offset != 0.0 => return Err(no_depth_offset(cfg, arch)),
        Architecture::Cnn => Box::new(CnnCritic::new(p)?),
        Architecture::Ferm => Box::new(FermCritic::new(p)?),
    };
    critic.set_compute(cfg.compute);
    Ok(critic)
}

fn no_depth_offset(cfg: &NetConfig, arch: Architecture) -> EquiError {
    EquiError::Unsupported(format!(
        "a depth offset ({} m) is implemented for the equivariant networks only, not {arch:?}: \
         set network.depth_offset = 0",
        cfg.depth_offset
    ))
}

/// g acting on actions `[batch, 5]`: (dx, dy) by ρ₁(g); dθ negated by the flip when
/// `dtheta_sign`; p, dz unchanged.
pub fn act_on_action(g: &Element, action: &Tensor, dtheta_sign: bool) -> Result<Tensor> {
    check_action("act_on_action", action)?;
    let (s, c) = g.angle().sin_cos();
    let f = if g.flip { -1.0 } else { 1.0 };
    let dx = action.f_narrow(1, 1, 1)?;
    let dy = action.f_narrow(1, 2, 1)? * f;
    let new_dx = &dx * c - &dy * s;
    let new_dy = &dx * s + &dy * c;
    let dtheta = action.f_narrow(1, 4, 1)?;
    let dtheta = if dtheta_sign { dtheta * f } else { dtheta };
    Ok(Tensor::f_cat(
        &[
            action.f_narrow(1, 0, 1)?,
            new_dx,
            new_dy,
            action.f_narrow(1, 3, 1)?,
            dtheta,
        ],
        1,
    )?)
}

pub(crate) fn check_obs(what: &str, obs: &Tensor) -> Result<()> {
    let size = obs.size();
    if size.len() != 4 || size[1] != OBS_CHANNELS || size[2] != OBS_SIDE || size[3] != OBS_SIDE {
        return Err(EquiError::Shape {
            what: format!("{what} observation"),
            expected: format!("[batch, {OBS_CHANNELS}, {OBS_SIDE}, {OBS_SIDE}]"),
            got: size,
        });
    }
    Ok(())
}

pub(crate) fn check_action(what: &str, action: &Tensor) -> Result<()> {
    let size = action.size();
    if size.len() != 2 || size[1] != ACTION_DIM {
        return Err(EquiError::Shape {
            what: format!("{what} action"),
            expected: format!("[batch, {ACTION_DIM}]"),
            got: size,
        });
    }
    Ok(())
}

/// Clamps a log-std to [`LOG_STD_MIN`], [`LOG_STD_MAX`].
pub(crate) fn clamp_log_std(t: &Tensor) -> Result<Tensor> {
    Ok(t.f_clamp(LOG_STD_MIN, LOG_STD_MAX)?)
}
