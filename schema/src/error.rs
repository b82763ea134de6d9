//! Typed errors of the dataset contract. Every variant names the file it concerns.

use std::path::PathBuf;

/// What went wrong while writing or reading a dataset.
#[derive(Debug, thiserror::Error)]
pub enum SchemaError {
    /// The I/O error's description is part of the message (without "(os error
    /// N)"), so it is not also a `source`: chains would print it twice.
    #[error("{path}: {}", crate::bounded::io_reason(error))]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{path}: parquet: {source}")]
    Parquet {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error("{path}: arrow: {source}")]
    Arrow {
        path: PathBuf,
        #[source]
        source: arrow::error::ArrowError,
    },
    #[error("{path}: JSON: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}: GIF: {reason}")]
    Gif { path: PathBuf, reason: String },
    #[error("{path}: schema_version {found} is not supported by this reader (it reads schema_version {supported})")]
    UnsupportedSchemaVersion { path: PathBuf, found: u64, supported: String },
    #[error("{path}: field `{field}`: {reason}")]
    Invalid { path: PathBuf, field: String, reason: String },
    #[error("{what}: {reason}")]
    Input { what: String, reason: String },
}

/// Result alias for the schema crate.
pub type Result<T, E = SchemaError> = std::result::Result<T, E>;

impl SchemaError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), error: source }
    }
    pub(crate) fn parquet(path: impl Into<PathBuf>, source: parquet::errors::ParquetError) -> Self {
        Self::Parquet { path: path.into(), source }
    }
    pub(crate) fn arrow(path: impl Into<PathBuf>, source: arrow::error::ArrowError) -> Self {
        Self::Arrow { path: path.into(), source }
    }
    pub(crate) fn json(path: impl Into<PathBuf>, source: serde_json::Error) -> Self {
        Self::Json { path: path.into(), source }
    }
    pub(crate) fn invalid(path: impl Into<PathBuf>, field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid { path: path.into(), field: field.into(), reason: reason.into() }
    }
    pub(crate) fn input(what: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Input { what: what.into(), reason: reason.into() }
    }
}
