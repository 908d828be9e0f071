//! # equi
//!
//! Group-equivariant (steerable) CNNs on tch, and the SAC networks of Equivariant SAC (Wang et
//! al.), equivariant and CNN.
//!
//! Owns: groups and their representations ([`group`]), field types and tensors that carry
//! them ([`field`]), steerable kernel bases ([`basis`]), equivariant layers ([`nn`]), the SAC
//! actors and critics ([`models`]), parameter files and flat vectors ([`params`]), and the
//! choice of compute device ([`device`]).
//!
//! Must not know: the bus, environments, configs of other crates.
//!
//! Conventions (`docs/EQUIVARIANCE.md` §1–§2): images are `[row, col]` with row = world +x,
//! col = world +y; a rotation moves the content at offset (a, b) to R(θ)(a, b); the flip of
//! D_N and O(2) maps (a, b) → (a, −b).
//!
//! ## What a learner does with it
//!
//! ```
//! use equi::group::Group;
//! use equi::models::{self, Architecture, NetConfig};
//! use equi::params;
//! use tch::nn::{OptimizerConfig, VarStore};
//! use tch::{Device, Kind, Tensor};
//!
//! tch::manual_seed(0);
//! // Defaults: the reference's dθ (invariant), channels-last encoder convolutions in bf16
//! // where the CPU has it natively, else fp32 (models::fast_compute), oneDNN inference.
//! let d4 = Architecture::Equivariant(Group::Dihedral(4));
//! let cfg = NetConfig { actor_arch: d4, critic_arch: d4, n_hidden: 8, ..Default::default() };
//! // Readable, stable parameter names: "actor.enc.conv1.weight", "critic.q1.conv2.bias", ...
//! let actor_vs = VarStore::new(Device::Cpu);
//! let actor = models::actor(&(actor_vs.root() / "actor"), &cfg).unwrap();
//! let critic_vs = VarStore::new(Device::Cpu);
//! let critic = models::critic(&(critic_vs.root() / "critic"), &cfg).unwrap();
//! let mut target_vs = VarStore::new(Device::Cpu);
//! let target = models::critic(&(target_vs.root() / "critic"), &cfg).unwrap();
//! target_vs.copy(&critic_vs).unwrap();
//!
//! let obs = Tensor::rand([2, 2, 128, 128], (Kind::Float, Device::Cpu)); // depth, holding plane
//! let sample = actor.sample(&obs).unwrap(); // action in (−1, 1), log π with the tanh correction
//! let (q1, q2) = critic.forward(&obs, &sample.action.detach()).unwrap();
//! let (t1, t2) = tch::no_grad(|| target.forward(&obs, &sample.action).unwrap());
//! let mut opt = tch::nn::Adam::default().build(&critic_vs, 1e-3).unwrap();
//! let y = t1.min_other(&t2).detach();
//! opt.backward_step(&((q1 - &y).square().mean(Kind::Float) + (q2 - &y).square().mean(Kind::Float)));
//! params::soft_update(&mut target_vs, &critic_vs, 0.01).unwrap();
//!
//! // Publish the actor as one flat vector; an acting process loads it and acts greedily with
//! // cached filters (a plain convolution per layer).
//! let flat = params::to_flat(&actor_vs).unwrap();
//! let mut worker_vs = VarStore::new(Device::Cpu);
//! let worker = models::actor(&(worker_vs.root() / "actor"), &cfg).unwrap();
//! params::load_flat(&mut worker_vs, &flat).unwrap();
//! worker.set_inference(true);
//! let a = tch::no_grad(|| worker.greedy(&obs.narrow(0, 0, 1)).unwrap());
//! let b = actor.greedy(&obs.narrow(0, 0, 1)).unwrap();
//! // oneDNN's and the dense kernels round differently in bf16 (~4e-3 relative).
//! let tol = if cfg.compute.bf16 { 2e-2 } else { 1e-5 };
//! assert!(a.allclose(&b, tol, tol, false));
//! ```

pub mod basis;
pub mod device;
pub mod error;
pub mod field;
pub mod group;
pub mod models;
pub mod nn;
pub mod params;
pub mod testing;

pub use error::{EquiError, Result};
