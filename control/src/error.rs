use thiserror::Error;

/// What the control crate can refuse. Runtime safety stops are not errors:
/// they come back in [`crate::Command::status`].
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ControlError {
    #[error("invalid controller setting {key}: {reason}")]
    InvalidConfig { key: &'static str, reason: String },
    #[error("non-finite value in {what}")]
    NonFinite { what: &'static str },
}
