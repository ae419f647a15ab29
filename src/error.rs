//! The library's one error type. Every message names the file, field or frame it is about.

use std::path::PathBuf;

/// Errors raised by robct's library modules.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An operating-system error while reading or writing `path`. The OS error is part
    /// of the message and deliberately not a `#[source]`: anyhow's `{:#}` would print it a
    /// second time.
    #[error("{path}: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    /// A file that could be read but whose content is not what robct expects.
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
    /// Invalid input that is not tied to one file (arguments, values, geometry).
    #[error("{0}")]
    Invalid(String),
}

/// Result with robct's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            error: source,
        }
    }

    /// A content error in `path`.
    pub fn file(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::File {
            path: path.into(),
            message: message.into(),
        }
    }

    /// An invalid-input error.
    pub fn invalid(message: impl Into<String>) -> Self {
        Error::Invalid(message.into())
    }
}
