use thiserror::Error;

/// Why a calibration could not be computed. Data problems name the image
/// (its index in the input) or the leg.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CalibError {
    #[error("leg {leg}: {found} usable images for method {method}, at least {needed} needed")]
    TooFewObservations { leg: usize, method: &'static str, found: usize, needed: usize },
    #[error("image {image}: {what} is not finite")]
    NonFinite { image: usize, what: &'static str },
    #[error("image {image}: pose covariance is not symmetric positive semi-definite")]
    BadCovariance { image: usize },
    #[error("leg {leg}: the data do not determine the parameters (condition number {condition:.3e}); the poses vary too little")]
    Degenerate { leg: usize, condition: f64 },
    #[error("leg {leg}: the closed-form start failed: {reason}")]
    StartFailed { leg: usize, reason: String },
    #[error("leg {leg}: Levenberg-Marquardt failed: {reason}")]
    SolverFailed { leg: usize, reason: String },
    /// The joint refinement of the six legs together (pose covariances given).
    #[error("the joint refinement of the six legs failed: {reason}")]
    JointRefinementFailed { reason: String },
    /// The Delta (`delta`): too few images with this arm at this stop.
    #[error("arm {arm}: {found} images at its {stop} stop, at least {needed} needed")]
    TooFewAtStop { arm: usize, stop: &'static str, found: usize, needed: usize },
    /// The Delta: the points of this stop lie on one plane (within the pose
    /// noise), so the elbow (a sphere's centre) is not determined.
    #[error("arm {arm}: the images at its {stop} stop are coplanar (out-of-plane RMS {out_of_plane:.3e} m, pose noise {noise:.3e} m): the elbow is not determined")]
    CoplanarStop { arm: usize, stop: &'static str, out_of_plane: f64, noise: f64 },
    /// The Delta: the 7x7 information of an arm is singular.
    #[error("arm {arm}: the stop images do not determine the elbows and forearm (condition number {condition:.3e} of the information)")]
    ArmDegenerate { arm: usize, condition: f64 },
    /// The Delta: the identified elbows do not fit the CAD arm.
    #[error("arm {arm}: {reason}")]
    ArmGeometry { arm: usize, reason: String },
    #[error("invalid parameter {name}: {reason}")]
    InvalidParameter { name: &'static str, reason: String },
    /// Synthetic data (`synth`): a pose the truth cannot reach.
    #[error(transparent)]
    Kinematics(#[from] jointfree_kinematics::KinematicsError),
    /// Synthetic data (`synth`): the pattern's dots do not fix the pose of
    /// this image (singular Fisher information), so it has no covariance.
    #[error("image {image}: the pattern's dots do not fix the pose (singular Fisher information), no covariance")]
    UndeterminedPose { image: usize },
}
