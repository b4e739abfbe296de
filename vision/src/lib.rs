//! jointfree-vision: from the pixels of one camera image to the pose of the
//! dot pattern in the camera frame, `camera_from_pattern`, with its
//! covariance; or a clear reason why there is no pose.
//!
//! # Conventions
//! - Frames: `camera` is OpenCV's (x right, y down, z forward); `pattern`
//!   has its dots in the z = 0 plane. The result is `camera_from_pattern`
//!   (maps pattern coordinates to camera coordinates). Eye-to-hand it is
//!   `fixed_from_mobile`, eye-in-hand its inverse.
//! - Pixels follow OpenCV: (0, 0) is the centre of the top-left pixel.
//!   Measured centroids are in *distorted* pixels (where they are seen);
//!   the camera model ([`jointfree_scene::Camera`]) maps them.
//! - Units: metres, radians, pixels; grey levels on the image's own scale
//!   (`0..=max_value`) unless a field says otherwise.
//! - Covariances of a pose are 6x6, translation (m) first, over the
//!   fixed-frame error (δt, δθ): the true pose is `(exp([δθ]×)·R, t + δt)`,
//!   the one convention of every crate (calib and control take the same
//!   over `fixed_from_mobile`; `jointfree_rig::SensorPose` does the
//!   eye-in-hand inverse). [`PoseEstimate::covariance_tvec_rvec`] gives
//!   OpenCV's (tvec, rvec) form beside it; the conversion is
//!   `jointfree_kinematics::se3::covariance_from_rvec`.
//! - `viewed_from` decides which of a planar match and its mirror image is
//!   the pattern: only poses that see the printed face from that side are
//!   returned.
//!
//! # What it takes and gives
//! - [`detect_dots`]: image → sub-pixel dot centroids, each with its noise
//!   covariance: a decimated local-mean threshold finds candidates; each is
//!   refined at full resolution from its grey levels against a background
//!   plane fitted to a ring of plate around it ([`CentroidMethod`]: the
//!   maximum-likelihood edge fit on sharp images; on blurred ones the
//!   maximum-likelihood fit of the blurred disc, its point-spread function
//!   a Gaussian on the pixel area and a 3-tap kernel on the pixel grid,
//!   both fitted; measured against the grey-weighted and binary centroids
//!   and against [`bound`], the Cramér-Rao bound of the image formation
//!   itself, in the tests). Under vignetting or uneven light the plate's
//!   brightness is one quadratic field fitted to every dot's ring at once
//!   ([`Illumination`], used where it varies significantly), from which
//!   each dot takes its plate slope, and its ink's slope as the plate's
//!   times the ink's ratio (fitted over the frame's dots where their
//!   levels show an offset: a black level, glare); a dot on a plate clipped all round
//!   gets a censored edge fit (the plate's true level fitted, clipped
//!   pixels out of the likelihood). Each
//!   centroid's covariance carries the noise's correlation area measured
//!   on the ring, and no less noise than the rounding to whole grey levels
//!   (1/12 level², which a flat plate under half a level of noise hides);
//!   a dot whose edge is still spread at [`MAX_EDGE_SPREAD_PX`] is refused (an image out of focus). Every
//!   refused candidate is counted by its [`DotRefusal`] in
//!   [`DetectionDiagnostics::refused`].
//! - [`identify`]: dots → which pattern dot each one is (any coplanar
//!   pattern without rotational symmetry; missing dots, extra blobs, any
//!   in-plane rotation), verified by a homography and dot sizes; matches
//!   that the dots leave in contention are settled by a predicted pose or,
//!   with [`identify_in_image`], by predicted dots missing from clear
//!   plate, or refused as ambiguous. Dots an occluder's edge cuts are
//!   identified but not handed to the pose.
//! - [`estimate_pose`]: identified dots → pose (OpenCV IPPE, both planar
//!   solutions tried, then a weighted Gauss-Newton on
//!   the model of each projected disc's *area centroid*: the perspective
//!   bias correction), with covariance from the Jacobian and the measured
//!   residual.
//! - [`estimate_intrinsics`] ([`intrinsics`]): many views' identified dots →
//!   the camera's intrinsics and distortion with their 1σ, by a bundle
//!   adjustment on the same disc-centroid model (`jointfree camera`).
//! - [`locate_pattern`]: the three in a row; [`Tracker`]: the same, fed by
//!   the previous pose (prediction windows), falling back to detection.
//! - With the `bench` feature only: `baseline`, the plain OpenCV pipeline
//!   (SimpleBlobDetector + solvePnP ITERATIVE) that benchmarks compare
//!   against, and `bench::bench_figures`, the figures `jointfree bench`
//!   reports.
//! - `synthetic` (the `test-fixtures` feature): an analytic, supersampled
//!   CPU image of the pattern, for tests that need no GPU; [`overlay`]: the
//!   inspection picture.

#[cfg(feature = "bench")]
pub mod baseline;
#[cfg(feature = "bench")]
pub mod bench;
mod centroid;
mod detect;
mod error;
pub mod bound;
mod evidence;
pub mod geometry;
mod identify;
pub mod intrinsics;
pub mod overlay;
mod pose;
#[cfg(any(test, feature = "test-fixtures"))]
pub mod synthetic;
mod tracker;

pub use centroid::{refine_dot, CentroidMethod, CentroidParams, DotRefusal, Ellipse, FittedPsf, Illumination, PlateFit, RefinedDot, MAX_EDGE_SPREAD_PX};
pub use detect::{detect_dots, Detection, DetectionDiagnostics, DotParams, Refusals};
pub use error::VisionError;
pub use geometry::{project_disc, DiscProjection};
pub use intrinsics::{estimate_intrinsics, estimate_jointly, IntrinsicsEstimate, IntrinsicsParams, IntrinsicsView, JointExtra, ViewConstraints, INTRINSIC_NAMES};
pub use identify::{identify, identify_in_image, Identification, IdentifyParams};
pub use pose::{estimate_pose, pose_information_bound, IdentifiedDot, PoseDiagnostics, PoseEstimate, PoseParams};
pub use tracker::{locate_pattern, locate_pattern_with_prior, PoseSource, Tracker, VisionParams};

pub use jointfree_scene::{Camera, GrayImage, Pattern};

/// The fewest identified dots a pose is computed from.
pub const MIN_DOTS: usize = 4;
