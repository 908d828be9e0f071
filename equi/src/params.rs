//! Parameters as files and as one flat vector: safetensors checkpoints (PyTorch reads them),
//! the flat `f32` vector published over the bus, and target-network updates.
//!
//! The flat layout is every variable of the store, sorted by name, each flattened row-major.
//! A safetensors file also holds [`BASIS_TENSOR`], the kernel basis its coefficients are on,
//! so that weights trained on another basis are refused instead of silently meaning other
//! filters.
//!
//! ```
//! let vs = tch::nn::VarStore::new(tch::Device::Cpu);
//! let _ = vs.root().randn_standard("w", &[2, 3]);
//! let flat = equi::params::to_flat(&vs).unwrap();
//! assert_eq!(flat.len(), 6);
//! let mut other = tch::nn::VarStore::new(tch::Device::Cpu);
//! let _ = other.root().zeros("w", &[2, 3]);
//! equi::params::load_flat(&mut other, &flat).unwrap();
//! assert_eq!(equi::params::to_flat(&other).unwrap(), flat);
//! ```

use std::path::Path;

use tch::nn::VarStore;
use tch::{Kind, Tensor};

use crate::error::{EquiError, Result};

/// The safetensors entry that names the kernel basis ([`crate::basis::BASIS_VERSION`]).
pub const BASIS_TENSOR: &str = "equi.kernel_basis_version";

/// (name, shape) of every variable, in flat-vector order.
pub fn layout(vs: &VarStore) -> Vec<(String, Vec<i64>)> {
    let mut vars: Vec<(String, Vec<i64>)> = vs
        .variables()
        .into_iter()
        .map(|(n, t)| (n, t.size()))
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

/// The number of scalars in the store.
pub fn num_parameters(vs: &VarStore) -> i64 {
    vs.variables().values().map(|t| t.numel() as i64).sum()
}

/// Every variable with its name, in name order: the store's own map order differs from run to
/// run, so anything that walks the variables (a flat vector, random draws in a test) uses this.
pub fn variables_by_name(vs: &VarStore) -> Vec<(String, Tensor)> {
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

/// Every variable, in [`layout`] order, as one `f32` vector: concatenated where the store
/// lives, then copied to the host once (the weights a learner publishes, in one copy).
pub fn to_flat(vs: &VarStore) -> Result<Vec<f32>> {
    let vars = variables_by_name(vs);
    if vars.is_empty() {
        return Ok(Vec::new());
    }
    let parts: Vec<Tensor> = vars
        .iter()
        .map(|(_, t)| t.detach().to_kind(Kind::Float).reshape([-1]))
        .collect();
    let flat = Tensor::f_cat(&parts, 0)?.to_device(tch::Device::Cpu);
    Ok(Vec::<f32>::try_from(&flat)?)
}

/// Writes a vector from [`to_flat`] back (converting to each variable's kind and device).
pub fn load_flat(vs: &mut VarStore, flat: &[f32]) -> Result<()> {
    let vars = variables_by_name(vs);
    let total: i64 = vars.iter().map(|(_, t)| t.numel() as i64).sum();
    if total != flat.len() as i64 {
        return Err(EquiError::ParamLayout(format!(
            "{} values for a model of {total} parameters",
            flat.len()
        )));
    }
    // One copy to the store's device (the first variable's), then slices of it.
    let device = vars.first().map_or(tch::Device::Cpu, |(_, t)| t.device());
    let src = Tensor::from_slice(flat).to_device(device);
    let _guard = tch::no_grad_guard();
    let mut offset = 0i64;
    for (_, mut t) in vars {
        let n = t.numel() as i64;
        let part = src
            .f_narrow(0, offset, n)?
            .f_reshape(t.size())?
            .to_kind(t.kind())
            .to_device(t.device());
        t.f_copy_(&part)?;
        offset += n;
    }
    Ok(())
}

/// target ← τ·source + (1 − τ)·target, matched by name (the SAC target-critic update).
pub fn soft_update(target: &mut VarStore, source: &VarStore, tau: f64) -> Result<()> {
    soft_update_each(target, source, |_| tau)
}

/// [`soft_update`] with each variable's own rate, `tau(name)` (FERM's encoder moves faster).
pub fn soft_update_each(
    target: &mut VarStore,
    source: &VarStore,
    tau: impl Fn(&str) -> f64,
) -> Result<()> {
    let src = source.variables();
    let _guard = tch::no_grad_guard();
    for (name, mut t) in target.variables() {
        let s = src.get(&name).ok_or_else(|| {
            EquiError::ParamLayout(format!("soft update: source has no variable {name}"))
        })?;
        let tau = tau(&name);
        let mixed = s.to_kind(t.kind()) * tau + &t * (1.0 - tau);
        t.f_copy_(&mixed)?;
    }
    Ok(())
}

/// Writes the store as safetensors (names as in the store, e.g. `actor.enc.conv1.weight`,
/// and [`BASIS_TENSOR`]).
pub fn save_safetensors(vs: &VarStore, path: &Path) -> Result<()> {
    let vars = variables_by_name(vs);
    let mut named: Vec<(&str, Tensor)> = vars
        .iter()
        .map(|(n, t)| (n.as_str(), t.detach().to_device(tch::Device::Cpu)))
        .collect();
    named.push((
        BASIS_TENSOR,
        Tensor::from_slice(&[crate::basis::BASIS_VERSION]),
    ));
    Tensor::write_safetensors(&named, path)?;
    Ok(())
}

/// Loads a safetensors file written by [`save_safetensors`] into a store of the same model.
pub fn load_safetensors(vs: &mut VarStore, path: &Path) -> Result<()> {
    let mut file = Tensor::read_safetensors(path)?;
    let version = file
        .iter()
        .position(|(n, _)| n == BASIS_TENSOR)
        .map(|i| file.swap_remove(i).1.int64_value(&[0]));
    if version != Some(crate::basis::BASIS_VERSION) {
        let found = version.map_or("1 (no version entry)".to_string(), |v| v.to_string());
        return Err(EquiError::ParamLayout(format!(
            "{}: weights on kernel basis {found}, this build's are on basis {}: \
             the coefficients would mean other filters; retrain, or use the build that wrote it",
            path.display(),
            crate::basis::BASIS_VERSION
        )));
    }
    let vars = vs.variables();
    if file.len() != vars.len() {
        return Err(EquiError::ParamLayout(format!(
            "{}: {} tensors for a model of {} variables",
            path.display(),
            file.len(),
            vars.len()
        )));
    }
    let _guard = tch::no_grad_guard();
    for (name, value) in file {
        let mut t = vars
            .get(&name)
            .ok_or_else(|| {
                EquiError::ParamLayout(format!("{}: unknown variable {name}", path.display()))
            })?
            .shallow_clone();
        if t.size() != value.size() {
            return Err(EquiError::ParamLayout(format!(
                "{}: {name} has shape {:?}, the model {:?}",
                path.display(),
                value.size(),
                t.size()
            )));
        }
        t.f_copy_(&value.to_kind(t.kind()).to_device(t.device()))?;
    }
    Ok(())
}
