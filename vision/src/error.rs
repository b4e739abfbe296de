//! The one error type of the crate: every "no pose" says why.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum VisionError {
    #[error("image is {found_width}x{found_height} but the camera is {width}x{height}")]
    ImageSize { width: u32, height: u32, found_width: u32, found_height: u32 },
    #[error("image data holds {found} values, expected {expected}")]
    ImageData { expected: usize, found: usize },
    #[error("only {found} dots found, a pose needs {needed}")]
    TooFewDots { found: usize, needed: usize },
    #[error("image too blurred: the edges of {blurred} dots spread beyond {spread_px} px, where no sub-pixel centroid holds (only {found} dots measured, a pose needs {needed}); refocus the camera")]
    TooBlurred { blurred: usize, spread_px: f64, found: usize, needed: usize },
    #[error("only {identified} dots identified, a pose needs {needed} ({found} dots found)")]
    TooFewIdentified { identified: usize, needed: usize, found: usize },
    #[error("pattern not found: {found} dots found, no arrangement of them matches the pattern")]
    PatternNotFound { found: usize },
    #[error("identification is ambiguous: {candidates} matches of the pattern fit the {found} dots equally well (is the marker hidden?)")]
    Ambiguous { candidates: usize, found: usize },
    #[error("the pose solver found no solution that sees the pattern's printed face")]
    WrongFace,
    #[error("pose rejected: reprojection RMS {rms_px:.3} px exceeds {limit_px:.3} px")]
    PoseRejected { rms_px: f64, limit_px: f64 },
    #[error("pose did not converge: {reason}")]
    NoConvergence { reason: String },
    #[error("invalid pattern: {key}: {reason}")]
    InvalidPattern { key: String, reason: String },
    #[error("too few usable images: {usable} usable, a camera calibration needs at least {needed} (each with {min_dots} or more identified dots)")]
    TooFewImages { usable: usize, needed: usize, min_dots: usize },
    #[error("view {view} holds {dots} identified dots, a camera calibration needs {needed} per view")]
    ViewTooFewDots { view: usize, dots: usize, needed: usize },
    #[error("the {views} views do not determine the camera: condition number {condition:.3e} of the intrinsics' information (scaled, poses eliminated; limit {limit:.1e}), weakest direction {weakest}: {hint}")]
    IntrinsicsDegenerate { condition: f64, limit: f64, weakest: String, hint: String, views: usize },
    #[error("the camera fit did not converge from the starting camera ({guess}): residual RMS {rms_px:.3} px after {iterations} iterations; the guess is too far off")]
    IntrinsicsNotConverged { iterations: usize, rms_px: f64, guess: String },
    #[error("the camera fit keeps large residuals: RMS {rms_px:.3} px (limit {limit_px:.3} px); the starting camera is too far off, or the images are not of this pattern")]
    IntrinsicsResidual { rms_px: f64, limit_px: f64 },
    #[error("invalid camera: {0}")]
    InvalidCamera(String),
    #[error("OpenCV: {0}")]
    OpenCv(String),
}

impl From<opencv::Error> for VisionError {
    fn from(e: opencv::Error) -> Self {
        VisionError::OpenCv(e.to_string())
    }
}
