//! Error types. Every error that comes from user input names the file and the problem, so a
//! photographer can act on it; nothing here panics.

use std::path::{Path, PathBuf};

/// Result alias used throughout swatch.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong, and whose fault it is.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be opened, read or written.
    #[error("{}: {what}: {source}", path.display())]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// What swatch was doing with it.
        what: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A file was read but its content is unusable (bad format, wrong size, bad values).
    #[error("{}: {problem}", path.display())]
    InvalidInput {
        /// The file concerned.
        path: PathBuf,
        /// The problem, in words a user can act on.
        problem: String,
    },
    /// A command-line or configuration value is out of range or inconsistent.
    #[error("{0}")]
    Usage(String),
    /// An OpenCV call failed.
    #[error("OpenCV {op} failed: {source}")]
    Cv {
        /// The OpenCV operation.
        op: &'static str,
        /// OpenCV's error.
        #[source]
        source: opencv::Error,
    },
}

impl Error {
    /// A file whose content is unusable.
    pub fn invalid(path: impl AsRef<Path>, problem: impl Into<String>) -> Self {
        Error::InvalidInput { path: path.as_ref().to_path_buf(), problem: problem.into() }
    }

    /// An I/O failure on `path` while doing `what`.
    pub fn io(path: impl AsRef<Path>, what: &'static str, source: std::io::Error) -> Self {
        Error::Io { path: path.as_ref().to_path_buf(), what, source }
    }

    /// A wrapped OpenCV failure of operation `op`.
    pub fn cv(op: &'static str) -> impl FnOnce(opencv::Error) -> Self {
        move |source| Error::Cv { op, source }
    }
}
