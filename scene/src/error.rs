use std::path::PathBuf;
use thiserror::Error;

/// Errors of the scenario and data-set files, and of the values they hold.
/// Each names the file (where there is one) and the key.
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
    /// A value refused by a type's own check (`Camera::validate`,
    /// `Pattern::validate`, `ImageSpec::validate`, `Scenario::pattern_model`),
    /// before any file is known: `key` is relative to the checked value
    /// (`fx`, `dots[3].r`); [`SceneError::in_file`] places it in a file.
    #[error("key `{key}`: {reason}")]
    InvalidValue { key: String, reason: String },
}

impl SceneError {
    pub(crate) fn invalid(path: &std::path::Path, key: impl Into<String>, reason: impl Into<String>) -> Self {
        SceneError::Invalid { path: path.to_path_buf(), key: key.into(), reason: reason.into() }
    }

    pub(crate) fn value(key: impl Into<String>, reason: impl Into<String>) -> Self {
        SceneError::InvalidValue { key: key.into(), reason: reason.into() }
    }

    /// An [`SceneError::InvalidValue`] as found in `path` under `prefix`
    /// (`camera.` + `fx`); any other error is returned as it is.
    pub fn in_file(self, path: &std::path::Path, prefix: &str) -> Self {
        match self {
            SceneError::InvalidValue { key, reason } => SceneError::invalid(path, format!("{prefix}{key}"), reason),
            other => other,
        }
    }
}
