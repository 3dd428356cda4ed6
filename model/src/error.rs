//! The one error type of the `model` crate.

/// What went wrong in a model operation. Every input a peer or a user can influence (batch
/// columns, weight bytes, files, device names) is checked and reported through this type.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A column or tensor has the wrong length or shape.
    #[error("{what}: expected {expected} values, got {got}")]
    Dimension {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// A NaN or infinity in an input.
    #[error("{what}: non-finite value {value} at index {index}")]
    NonFinite {
        what: &'static str,
        index: usize,
        value: f32,
    },
    /// A terminal flag that is neither 0 nor 1.
    #[error("terminal: value {value} at index {index} is neither 0 nor 1")]
    BadTerminal { index: usize, value: f32 },
    /// An empty batch.
    #[error("empty batch")]
    EmptyBatch,
    /// A configuration value out of range.
    #[error("invalid config: {0}")]
    Config(String),
    /// Weight bytes or a state file that cannot be decoded or does not fit this model.
    #[error("bad weights: {0}")]
    Weights(String),
    /// A device that is not available on this machine.
    #[error("device {requested:?} requested, but {reason}")]
    Device { requested: String, reason: String },
    /// A file could not be read or written.
    #[error(transparent)]
    Io(#[from] durable::IoError),
    /// libtorch reported an error.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

pub type Result<T, E = ModelError> = std::result::Result<T, E>;

/// Checks that `values` holds `expected` finite numbers.
pub(crate) fn check_column(what: &'static str, values: &[f32], expected: usize) -> Result<()> {
    if values.len() != expected {
        return Err(ModelError::Dimension {
            what,
            expected,
            got: values.len(),
        });
    }
    if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(ModelError::NonFinite { what, index, value });
    }
    Ok(())
}
