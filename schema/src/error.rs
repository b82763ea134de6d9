//! Typed errors of the dataset contract. Every variant names the file it concerns.

use std::path::PathBuf;

/// What went wrong while writing or reading a dataset.
#[derive(Debug, thiserror::Error)]
pub enum SchemaError {
    /// Reading or writing a file failed at the operating-system level.
    ///
    /// The I/O error's description is part of the message (without "(os error
    /// N)"), so it is not also a `source`: chains would print it twice.
    #[error("{path}: {}", io_reason(error))]
    Io {
        /// The file or folder concerned.
        path: PathBuf,
        /// The underlying I/O error.
        error: std::io::Error,
    },
    /// A parquet file could not be written or read.
    #[error("{path}: parquet: {source}")]
    Parquet {
        /// The parquet file concerned.
        path: PathBuf,
        /// The parquet library's error.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// Building or reading arrow data for a file failed (e.g. a column of the
    /// wrong type or length).
    #[error("{path}: arrow: {source}")]
    Arrow {
        /// The file the arrow data belongs to.
        path: PathBuf,
        /// The arrow library's error.
        #[source]
        source: arrow::error::ArrowError,
    },
    /// A JSON meta file could not be serialised, parsed or mapped onto its type.
    #[error("{path}: JSON: {source}")]
    Json {
        /// The JSON file concerned.
        path: PathBuf,
        /// The `serde_json` error.
        #[source]
        source: serde_json::Error,
    },
    /// A GIF video could not be decoded, or is not what the dataset says (screen
    /// size other than the camera's, a frame outside the screen, more frames than
    /// the episode has).
    #[error("{path}: GIF: {reason}")]
    Gif {
        /// The GIF file concerned.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// `meta/bricklay.json` declares a `schema_version` this reader does not know;
    /// the reader refuses the dataset rather than misread it.
    #[error("{path}: schema_version {found} is not supported by this reader (it reads schema_version {supported})")]
    UnsupportedSchemaVersion {
        /// The `meta/bricklay.json` read.
        path: PathBuf,
        /// The `schema_version` the file declares.
        found: u64,
        /// The versions this reader supports, comma-separated (from
        /// [`crate::meta::SUPPORTED_SCHEMA_VERSIONS`]).
        supported: String,
    },
    /// A file was read, but one of its fields, columns or parts is missing or
    /// holds a value the contract does not allow.
    #[error("{path}: field `{field}`: {reason}")]
    Invalid {
        /// The file concerned.
        path: PathBuf,
        /// The field, column or part of the file at fault (e.g. a column name).
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The caller's input is unusable: a path that is not a dataset folder or not
    /// a regular file, a file over its size limit, episode data that cannot be
    /// written, and the like.
    #[error("{what}: {reason}")]
    Input {
        /// What the input is (a path, or a description such as `depth images`).
        what: String,
        /// What is wrong with it.
        reason: String,
    },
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

/// What an I/O error says, without the "(os error N)" that follows the
/// description of an OS error.
pub fn io_reason(e: &std::io::Error) -> String {
    let text = e.to_string();
    match text.rfind(" (os error ") {
        Some(i) if text.ends_with(')') => text[..i].to_string(),
        _ => text,
    }
}
