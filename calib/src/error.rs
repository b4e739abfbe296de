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
