//! The core's typed error.

use thiserror::Error;

/// Everything the core can reject. Messages are lower case and name the
/// offending field and value.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CoreError {
    /// A parameter or input value is out of its domain.
    #[error("invalid {field}: {reason}")]
    Invalid {
        /// The field, e.g. `camera.fov_deg[0]`.
        field: String,
        /// What was wrong with it.
        reason: String,
    },
    /// A mesh file could not be parsed.
    #[error("malformed {format} mesh at line {line}: {reason}")]
    Mesh {
        /// `obj` or `stl`.
        format: &'static str,
        /// 1-based line (or, for binary STL, triangle) number.
        line: usize,
        /// What was wrong.
        reason: String,
    },
    /// A linear-algebra step failed (e.g. a kernel matrix not positive definite).
    #[error("numerical failure in {0}")]
    Numerical(String),
}

impl CoreError {
    /// Shorthand for [`CoreError::Invalid`].
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        CoreError::Invalid { field: field.into(), reason: reason.into() }
    }
}
