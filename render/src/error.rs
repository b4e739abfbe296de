use jointfree_scene::SceneError;
use thiserror::Error;

/// Everything that can go wrong while rendering.
#[derive(Debug, Error)]
pub enum RenderError {
    #[error("no wgpu adapter found (install Mesa's lavapipe, mesa-vulkan-drivers, for headless rendering): {reason}")]
    NoAdapter { reason: String },
    #[error("the wgpu device could not be opened on {adapter}: {reason}")]
    NoDevice { adapter: String, reason: String },
    #[error("invalid input `{what}`: {reason}")]
    InvalidInput { what: String, reason: String },
    #[error("image {width}x{height} exceeds the adapter's limit of {limit} pixels per side")]
    TooLarge { width: u32, height: u32, limit: u32 },
    #[error("the Delta's arm {arm} cannot reach the pose: {reason}")]
    Unreachable { arm: usize, reason: String },
    #[error("reading the frame back from the GPU failed: {reason}")]
    Readback { reason: String },
}

impl RenderError {
    pub(crate) fn invalid(what: impl Into<String>, reason: impl Into<String>) -> Self {
        RenderError::InvalidInput { what: what.into(), reason: reason.into() }
    }

    /// A value its own scene type refused (`Camera::validate`...), named as
    /// the input `prefix` + its key (`camera.` + `fx`).
    pub(crate) fn of_value(prefix: &str, e: SceneError) -> Self {
        match e {
            SceneError::InvalidValue { key, reason } => RenderError::invalid(format!("{prefix}{key}"), reason),
            other => RenderError::invalid(prefix.trim_end_matches('.'), other.to_string()),
        }
    }
}
