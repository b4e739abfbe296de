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
    #[error("reading the frame back from the GPU failed: {reason}")]
    Readback { reason: String },
}

impl RenderError {
    pub(crate) fn invalid(what: impl Into<String>, reason: impl Into<String>) -> Self {
        RenderError::InvalidInput { what: what.into(), reason: reason.into() }
    }
}
