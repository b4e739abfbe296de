//! What the system knows about its world: the scenario (robot, camera,
//! pattern, actuators, noise), the camera model shared by the renderer and
//! the estimator, the dot pattern, and the files of the data-set contract
//! (`dataset.toml`, `truth.toml`, `calib.toml`, see `shared/formats.md`).
//!
//! # Conventions
//! - Frames: `base` and `platform` are the robot's CAD frames (z up from the
//!   base joints); `camera` is OpenCV's (x right, y down, z forward);
//!   `pattern` has the dots in its z = 0 plane. The sensor frames of the paper
//!   are `fixed` and `mobile`: eye-to-hand, fixed = camera and mobile =
//!   pattern; eye-in-hand, fixed = pattern (on the base) and mobile = camera.
//! - Poses are `Isometry3<f64>` named `a_from_b`. Units are SI; rotations
//!   are rotation vectors u·θ.
//! - Pixels follow OpenCV: (0, 0) is the centre of the top-left pixel.
//! - A point is in front of the camera when z > 0 ([`Camera::project`] and
//!   its Jacobians share the guard). A pose's Jacobian, information or
//!   covariance is of its small error δ = (δt, δθ) as [`PosePerturbation`]
//!   names it: `Left` (exp(δ)·T, the estimator's steps) or
//!   `TranslationRotation` (t + δt, exp(δθ)·R).
//!
//! # What it takes and gives
//! [`Scenario::from_toml_str`] / [`Scenario::load`] read a scenario and name
//! any bad key; [`Scenario::default_scenario`] is the built-in desktop
//! hexapod seen through a realistic camera (blur, shot noise, vignetting,
//! 8 bits), [`Scenario::sharp_scenario`] the same through an ideal lens. [`Scenario::nominal_model`] and [`Scenario::true_model`] give
//! the kinematic parameters in the sensor frames. [`dataset`] reads and writes
//! the contract's files, atomically. [`Camera`] projects (with distortion)
//! and gives the projection's Jacobians by the point and by the pose, and
//! the pose's Fisher information from dot covariances
//! ([`Camera::pose_information`]): the renderer's truth, the estimator and
//! the synthetic calibration data all use these. `validate` of [`Camera`],
//! [`Pattern`] and [`scenario::ImageSpec`] is the one check of each, with
//! errors that name the key ([`SceneError::InvalidValue`]).

pub mod camera;
pub mod dataset;
pub mod delta;
pub mod image;
mod error;
pub mod pattern;
pub mod scenario;

pub use camera::{invert_information, Camera, PosePerturbation};
pub use image::GrayImage;
pub use error::SceneError;
pub use pattern::{Dot, Face, Pattern, Polarity};
pub use scenario::{AnyScenario, Configuration, Mechanism, Scenario};

/// Writes `bytes` to `path` atomically: a temporary file in the same folder,
/// synced, then renamed over the target, so a reader never sees half a file.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<(), SceneError> {
    use std::io::Write;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let io_err = |source| SceneError::Io { path: path.to_path_buf(), source };
    std::fs::create_dir_all(&dir).map_err(io_err)?;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io_err)
}
