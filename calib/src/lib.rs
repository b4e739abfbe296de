//! Kinematic calibration of a Gough-Stewart platform from measured poses,
//! without joint readings (Andreff & Martinet 2009, eq. 30) and with them
//! (eq. 28-29, eq. 20), for comparison.
//!
//! # Conventions
//! - Frames as in the paper: `f` fixed (the camera, eye-to-hand), `m` mobile
//!   (the pattern). Poses are `fixed_from_mobile: Isometry3<f64>`; A_i is in
//!   the fixed frame, B_i in the mobile frame. Leg i has length
//!   `‖R_j B_i + t_j − A_i‖` in image j.
//! - Units: metres, radians. Residuals are leg-length residuals in metres
//!   (modelled minus expected).
//! - Pose covariances are 6x6 over (δt, δθ), translation first: the true
//!   pose is `(exp([δθ]×)·R, t + δt)`, both in the fixed frame.
//!   This is the one convention of every crate: vision's `PoseEstimate`
//!   gives it, and `jointfree_rig::SensorPose` carries it to
//!   `fixed_from_mobile` (the inverse's, eye-in-hand).
//!
//! # What it takes and gives
//! [`calibrate`] takes one [`Observation`] per image (pose, optional
//! covariance, which limit each leg is at, optional encoder readings) and
//! [`CalibParams`], and gives a [`CalibrationEstimate`]: per leg A_i, B_i, the limit
//! lengths or the joint offset, their covariance and 1σ, residuals per image
//! with outliers flagged, an [`Identifiability`] report and the solver's
//! iterations. The six legs are independent problems, solved in parallel.
//!
//! # Formulation
//! The joint-free method gives each leg one unknown length per limit,
//! `L_min` and `L_max`, and fits `‖R_j B + t_j − A‖ − L_s` over the images.
//! The paper's eq. 30 sums `(d_j² − d_k²)²` over all 32·31/2 pairs at the
//! same limit; since `Σ_{j<k} (x_j − x_k)² = n Σ_j (x_j − x̄)²`, that is
//! exactly least squares on `d_j² − L_s²` with `L_s²` free. Fitting the
//! distances instead of their squares makes it the maximum-likelihood
//! estimate for stop scatter (which is in length units, the same on both
//! limits), uses 64 residuals instead of 992 correlated ones, and gives an
//! honest covariance and the limit lengths as by-products. The literal
//! eq. 30 is kept in `baseline` for comparison.
//!
//! Per leg, Levenberg-Marquardt (crate `levenberg-marquardt`) runs on
//! analytic Jacobians from a closed-form linear start (see `linear.rs`) or
//! a CAD model; pose covariances become per-residual weights with one
//! extra variance component (stop scatter, encoder noise) estimated from
//! the residuals; the Huber loss is minimised in square-root form; 1σ
//! comes from `s² (JᵀJ)⁻¹`.
//!
//! A pose error is shared by the six legs of an image, so where pose
//! covariances are given the legs are not independent: a joint refinement
//! (`coupled.rs`, [`CalibParams::coupled`]) then minimises the generalised
//! least squares over each image's 6x6 residual covariance
//! `σ_e² I + G Σ Gᵀ`, which cancels the poorly measured pose directions
//! (depth, tilt) across legs. It starts from the per-leg solutions and
//! takes Marquardt steps on the block-assembled 48 x 48 normal equations
//! (cross-checked against the crate in a unit test).
//!
//! # From motion: the monitor and the differential method (eq. 18-19)
//! - [`drive`] predicts each leg's displacement over a frame from the
//!   commanded velocities (first-order lag, dead band, saturation,
//!   backlash; one frame of command latency) and says which frames carry
//!   information: at rest, in the dead band or taking up the backlash a
//!   leg says nothing about its A_i, B_i.
//! - [`monitor`] tests, on line, each leg's measured length change
//!   `Δ‖R B_i + t − A_i‖` (from vision's poses, with their covariance)
//!   against that prediction over a sliding window (default 1 s): a χ²
//!   test of the fitted parameter shift (δA_i, δB_i, 6 unknowns, with a
//!   prior of the calibration's 1σ) and of the fit itself. An alarm names
//!   the leg, the time (s) and the change point, and gives the shift of
//!   B_i (metres, pattern frame) with its 3x3 covariance and the
//!   directions the motion leaves undetermined.
//! - [`differential`] fits A_i, B_i to whole recorded runs the same way
//!   (Gauss-Newton per leg, from a start model), with the condition number
//!   and the weakest direction.
//!
//! # The Delta robot
//! [`delta`] calibrates Clavel's Delta (`jointfree_kinematics::Delta`)
//! from images with arms pressed against their stops
//! ([`DeltaObservation`]: pose, covariance, which arm is at which stop).
//! The nacelle only translates, so B_i cannot be told from the elbow: per
//! arm the identified numbers are the elbows at the two stops in the gauge
//! B_i = the start model's (only E^s − R0 B_i is gauge-free) and L_i, a
//! two-sphere fit of shared radius. The arm's radius l_i and the tilt of its
//! plane about the chord between the two elbows are not identified (nor the
//! joint zero): [`calibrate_delta`] takes them from the CAD model. Units and
//! the pose covariance convention are the hexapod's.
//!
//! `synth` (the `test-fixtures` feature) makes joint-limit data with known
//! truth. With the `bench`
//! feature, `bench::run` gives the solve-time figures for `jointfree
//! bench`, beside the baselines of `baseline`.

mod coupled;
pub mod delta;
pub mod differential;
pub mod drive;
pub mod mechanism;
mod error;
mod linear;
mod model;
pub mod monitor;
mod problem;
mod solve;
mod stats;

#[cfg(any(test, feature = "bench"))]
pub mod baseline;
#[cfg(feature = "bench")]
pub mod bench;
#[cfg(any(test, feature = "test-fixtures"))]
pub mod synth;

pub use delta::{arm_through_elbows, calibrate_delta, ArmCalibration, ArmGeometry, DeltaCalibration, DeltaObservation, StopFit};
pub use error::CalibError;
pub use mechanism::{JointFreeCalibration, JointFreeResult, StopImage};
pub use model::{
    CalibParams, CalibrationEstimate, Identifiability, ImageResidual, LegCalibration, Method, Observation, Param, Start, WeakDirection,
};
pub use solve::{calibrate, calibrate_leg};
pub use stats::chi2_sf;
