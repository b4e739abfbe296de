use nalgebra::{DVector, Isometry3, Vector6};

use crate::se3::exp_twist;
use crate::{KinematicsError, ParallelMechanism};

/// Settings of the Newton iteration on the inverse model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FkOptions {
    /// Converged when every leg-length residual is below this, metres.
    pub tolerance: f64,
    pub max_iterations: usize,
    /// The solution must stay within this distance of the guess (metres,
    /// radians): a larger jump means Newton went to another assembly mode.
    pub max_jump: f64,
    pub max_jump_angle: f64,
}

impl Default for FkOptions {
    fn default() -> Self {
        Self { tolerance: 1e-13, max_iterations: 50, max_jump: 0.5, max_jump_angle: 1.5 }
    }
}

/// A forward-kinematics solution with its diagnostics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FkSolution {
    pub fixed_from_mobile: Isometry3<f64>,
    pub iterations: usize,
    /// Largest leg-length residual at the solution, metres.
    pub residual: f64,
}

/// Forward kinematics of a six-legged mechanism by Newton on its inverse
/// model: `D_inv δ = q − IKM(pose)`, then `pose ← pose · exp(δ)`. The guess
/// picks the assembly branch; leaving it (a sign change of det D_inv, or a
/// jump larger than the options allow) is an error, not a silent answer.
pub fn forward_kinematics<M: ParallelMechanism + ?Sized>(
    mechanism: &M,
    q: &[f64],
    guess: &Isometry3<f64>,
    options: &FkOptions,
) -> Result<FkSolution, KinematicsError> {
    if mechanism.leg_count() != 6 || q.len() != 6 {
        return Err(KinematicsError::WrongLegCount { expected: 6, got: q.len() });
    }
    if q.iter().any(|x| !x.is_finite()) {
        return Err(KinematicsError::NonFinite { what: "joint values" });
    }
    let target = DVector::from_row_slice(q);
    let det0 = mechanism.differential_inverse(guess).determinant();
    let mut pose = *guess;
    let mut residual = f64::INFINITY;
    for iteration in 0..=options.max_iterations {
        let r = &target - mechanism.inverse_kinematics(&pose);
        residual = r.amax();
        if !residual.is_finite() {
            break;
        }
        if residual <= options.tolerance {
            let det = mechanism.differential_inverse(&pose).determinant();
            let d = guess.inverse() * pose;
            let jump = d.translation.vector.norm();
            let jump_angle = d.rotation.angle();
            if det * det0 <= 0.0 || jump > options.max_jump || jump_angle > options.max_jump_angle {
                return Err(KinematicsError::FkLeftBranch { jump, jump_angle });
            }
            return Ok(FkSolution { fixed_from_mobile: pose, iterations: iteration, residual });
        }
        if iteration == options.max_iterations {
            break;
        }
        let d = mechanism.differential_inverse(&pose);
        let Some(step) = d.lu().solve(&r) else {
            return Err(KinematicsError::Singular { condition: f64::INFINITY });
        };
        let step = Vector6::from_iterator(step.iter().copied());
        // Damp very large steps: far from the solution the linear model lies.
        let scale = (0.2 / step.norm()).min(1.0);
        pose *= exp_twist(&(step * scale));
    }
    Err(KinematicsError::FkNotConverged { iterations: options.max_iterations, residual })
}
