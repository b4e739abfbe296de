use thiserror::Error;

/// Everything that can go wrong in the kinematic models.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum KinematicsError {
    #[error("forward kinematics did not converge in {iterations} iterations (leg-length residual {residual:.3e} m)")]
    FkNotConverged { iterations: usize, residual: f64 },
    #[error("forward kinematics left the assembly branch (det D_inv changed sign or the pose jumped by {jump:.3} m / {jump_angle:.3} rad)")]
    FkLeftBranch { jump: f64, jump_angle: f64 },
    #[error("D_inv is singular or ill-conditioned (condition number {condition:.3e})")]
    Singular { condition: f64 },
    #[error("leg {leg} length {length:.6} m is outside its limits [{min:.6}, {max:.6}] m")]
    LegOutOfLimits { leg: usize, length: f64, min: f64, max: f64 },
    #[error("leg {leg} cannot reach the pose: the forearm's sphere misses the arm's circle (discriminant {discriminant:.3e} < 0)")]
    Unreachable { leg: usize, discriminant: f64 },
    #[error("arm {joint} angle {angle:.6} rad is outside its limits [{min:.6}, {max:.6}] rad")]
    JointOutOfLimits { joint: usize, angle: f64, min: f64, max: f64 },
    #[error("expected {expected} leg values, got {got}")]
    WrongLegCount { expected: usize, got: usize },
    #[error("non-finite value in {what}")]
    NonFinite { what: &'static str },
    #[error("invalid parameter {name}: {reason}")]
    InvalidParameter { name: &'static str, reason: String },
}
