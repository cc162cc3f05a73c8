//! Errors of mission and scenario files: each names the file, and the key.

use std::path::{Path, PathBuf};

use bestshot_core::CoreError;
use thiserror::Error;

/// A mission (or scenario) file that could not be loaded; every variant
/// names the file, and `Invalid` the key.
#[derive(Debug, Error)]
pub enum SpecError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// The file (mission, scenario or mesh).
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML or does not match the schema.
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: PathBuf,
        /// The parser's message (it names the line and key).
        message: String,
    },
    /// A value is out of its domain.
    #[error("{file}: {key}: {reason}")]
    Invalid {
        /// The file.
        file: PathBuf,
        /// The offending key.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
}

impl SpecError {
    /// A value out of its domain at `key` of `file`.
    pub fn invalid(file: &Path, key: impl Into<String>, reason: impl Into<String>) -> Self {
        SpecError::Invalid { file: file.to_path_buf(), key: key.into(), reason: reason.into() }
    }

    /// A core validation error, attributed to `file` (its field is the key).
    pub fn from_core(file: &Path, e: CoreError) -> Self {
        match e {
            CoreError::Invalid { field, reason } => SpecError::Invalid { file: file.to_path_buf(), key: field, reason },
            other => SpecError::Invalid { file: file.to_path_buf(), key: "target".into(), reason: other.to_string() },
        }
    }
}
