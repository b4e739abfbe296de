use std::path::PathBuf;
use thiserror::Error;

/// Errors of the scenario and data-set files. Each names the file and,
/// where there is one, the key.
#[derive(Debug, Error)]
pub enum SceneError {
    #[error("cannot read or write {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: key `{key}`: {reason}")]
    Invalid { path: PathBuf, key: String, reason: String },
    #[error("{path}: unknown format {found:?}, expected {expected:?}")]
    Format { path: PathBuf, found: String, expected: &'static str },
}

impl SceneError {
    pub(crate) fn invalid(path: &std::path::Path, key: impl Into<String>, reason: impl Into<String>) -> Self {
        SceneError::Invalid { path: path.to_path_buf(), key: key.into(), reason: reason.into() }
    }
}
