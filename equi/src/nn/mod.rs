//! Equivariant layers: each maps a [`GeometricTensor`] of its input field type to one of its
//! output field type, and checks what it is given.
//!
//! ```
//! use equi::field::{FieldType, GeometricTensor};
//! use equi::group::Group;
//! use equi::nn::{EquivariantModule, R2Conv, R2ConvConfig, ReLU, Sequential};
//! let vs = tch::nn::VarStore::new(tch::Device::Cpu);
//! let d4 = Group::Dihedral(4);
//! let (t, r) = (FieldType::trivial(d4, 2), FieldType::regular(d4, 4).unwrap());
//! let net = Sequential::new(vec![
//!     Box::new(R2Conv::new(&(vs.root() / "conv1"), &t, &r, R2ConvConfig::new(3, 1)).unwrap()),
//!     Box::new(ReLU::new(&r).unwrap()),
//! ]).unwrap();
//! let x = GeometricTensor::new(tch::Tensor::randn([1, 2, 9, 9], tch::kind::FLOAT_CPU), t).unwrap();
//! let g = d4.element(true, 1); // flip, then a quarter turn
//! let lhs = net.forward(&x.transform(&g).unwrap()).unwrap();
//! let rhs = net.forward(&x).unwrap().transform(&g).unwrap();
//! assert!(lhs.tensor().allclose(rhs.tensor(), 1e-4, 1e-5, false));
//! ```

pub mod conv;
pub mod norm;
pub mod pointwise;

pub use conv::{Compute, R2Conv, R2ConvConfig, to_onednn};
pub use norm::{GatedNonLinearity, NormMaxPool, NormPool};
pub use pointwise::{GroupPooling, PointwiseMaxPool, ReLU};

use crate::error::{EquiError, Result};
use crate::field::{FieldType, GeometricTensor};

/// A layer that maps fields equivariantly.
pub trait EquivariantModule: Send + std::fmt::Debug {
    fn in_type(&self) -> &FieldType;
    fn out_type(&self) -> &FieldType;
    fn forward(&self, x: &GeometricTensor) -> Result<GeometricTensor>;
    /// Inference mode: cache expanded filters (layers without filters ignore it).
    fn set_cache(&self, _enabled: bool) {}
    /// Precision and memory layout of convolutions (layers without them ignore it).
    fn set_compute(&self, _compute: Compute) {}
}

impl EquivariantModule for R2Conv {
    fn in_type(&self) -> &FieldType {
        R2Conv::in_type(self)
    }
    fn out_type(&self) -> &FieldType {
        R2Conv::out_type(self)
    }
    fn forward(&self, x: &GeometricTensor) -> Result<GeometricTensor> {
        R2Conv::forward(self, x)
    }
    fn set_cache(&self, enabled: bool) {
        R2Conv::set_cache(self, enabled);
    }
    fn set_compute(&self, compute: Compute) {
        R2Conv::set_compute(self, compute);
    }
}

macro_rules! same_type_module {
    ($t:ty, $field:ident) => {
        impl EquivariantModule for $t {
            fn in_type(&self) -> &FieldType {
                &self.$field
            }
            fn out_type(&self) -> &FieldType {
                &self.$field
            }
            fn forward(&self, x: &GeometricTensor) -> Result<GeometricTensor> {
                <$t>::forward(self, x)
            }
        }
    };
}
same_type_module!(ReLU, ftype);
same_type_module!(PointwiseMaxPool, ftype);
same_type_module!(NormMaxPool, ftype);

macro_rules! typed_module {
    ($t:ty) => {
        impl EquivariantModule for $t {
            fn in_type(&self) -> &FieldType {
                &self.in_type
            }
            fn out_type(&self) -> &FieldType {
                &self.out_type
            }
            fn forward(&self, x: &GeometricTensor) -> Result<GeometricTensor> {
                <$t>::forward(self, x)
            }
        }
    };
}
typed_module!(GatedNonLinearity);
typed_module!(NormPool);

impl EquivariantModule for GroupPooling {
    fn in_type(&self) -> &FieldType {
        &self.in_type
    }
    fn out_type(&self) -> &FieldType {
        GroupPooling::out_type(self)
    }
    fn forward(&self, x: &GeometricTensor) -> Result<GeometricTensor> {
        GroupPooling::forward(self, x)
    }
}

/// Layers applied in order; consecutive types must match.
#[derive(Debug)]
pub struct Sequential {
    layers: Vec<Box<dyn EquivariantModule>>,
}

impl Sequential {
    pub fn new(layers: Vec<Box<dyn EquivariantModule>>) -> Result<Sequential> {
        if layers.is_empty() {
            return Err(EquiError::Unsupported(
                "Sequential needs at least one layer".into(),
            ));
        }
        for pair in layers.windows(2) {
            if pair[0].out_type() != pair[1].in_type() {
                return Err(EquiError::FieldTypeMismatch {
                    layer: format!("Sequential: {:?}", pair[1])
                        .chars()
                        .take(80)
                        .collect(),
                    expected: pair[1].in_type().clone(),
                    got: pair[0].out_type().clone(),
                });
            }
        }
        Ok(Sequential { layers })
    }

    pub fn layers(&self) -> &[Box<dyn EquivariantModule>] {
        &self.layers
    }
}

impl EquivariantModule for Sequential {
    fn in_type(&self) -> &FieldType {
        self.layers[0].in_type()
    }
    fn out_type(&self) -> &FieldType {
        self.layers[self.layers.len() - 1].out_type()
    }
    fn forward(&self, x: &GeometricTensor) -> Result<GeometricTensor> {
        let mut y = self.layers[0].forward(x)?;
        for layer in &self.layers[1..] {
            y = layer.forward(&y)?;
        }
        Ok(y)
    }
    fn set_cache(&self, enabled: bool) {
        for layer in &self.layers {
            layer.set_cache(enabled);
        }
    }
    fn set_compute(&self, compute: Compute) {
        for layer in &self.layers {
            layer.set_compute(compute);
        }
    }
}
