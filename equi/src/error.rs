//! The one error type of the library.

use crate::field::FieldType;

/// Why an `equi` call failed.
#[derive(Debug, thiserror::Error)]
pub enum EquiError {
    /// A layer was given a tensor of another field type. Feed it the output of the layer built
    /// for this input type (or build the layer for the type you have).
    #[error("{layer}: expected input of field type {expected}, got {got}")]
    FieldTypeMismatch {
        layer: String,
        expected: FieldType,
        got: FieldType,
    },
    /// A plain tensor does not have the shape its field type or the model needs. Check the
    /// batch layout (`[batch, channels, height, width]`) and the channel count.
    #[error("{what}: expected shape {expected}, got {got:?}")]
    Shape {
        what: String,
        expected: String,
        got: Vec<i64>,
    },
    /// A representation, group or layer was asked for something the theory does not allow
    /// (an irrep that does not exist, ReLU on a non-permutation field, a mixed-group sum).
    /// Choose another representation or layer.
    #[error("{0}")]
    Unsupported(String),
    /// A flat parameter vector does not match the model it is loaded into. Load only vectors
    /// exported from a model of the same kind, group and width.
    #[error("parameter vector: {0}")]
    ParamLayout(String),
    /// libtorch reported an error (out of memory, a file it cannot read, a kind mismatch).
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, EquiError>;
