//! # equi
//!
//! Owns the equivariant network library: groups, representations, steerable kernel bases,
//! equivariant layers and the SAC networks (equivariant and CNN), plus the choice of compute
//! device ([`device`]).
//!
//! Must not know: the bus, environments, configs of other crates.

pub mod device;
