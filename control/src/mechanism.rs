//! What the controller needs of a mechanism: its `D_inv` and joint values
//! at a pose, and which part of the servo error it can drive. The law is
//! the same for every parallel mechanism (section 3 of the paper); only
//! the task differs: a Gough-Stewart platform moves in all six directions,
//! a Delta's parallelograms keep the nacelle's orientation, so only the
//! translation is servoed.

use jointfree_kinematics::{ArmLimits, Delta, GoughStewart, LegLimits, DELTA_LEGS, LEGS};
use nalgebra::{Isometry3, SMatrix};

/// Which part of the servo error `s = (ᵐt_m*, u·θ)` the mechanism drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Task {
    /// All six: `τ = −λ L⁻¹ s` (eq. 13).
    Full,
    /// The translation only, for a mechanism whose platform cannot turn:
    /// `τ = (λ ᵐt_m*, 0)`. With ω = 0, `d(ᵐt_m*)/dt = −v` (eq. 12), so the
    /// translation error decays at rate λ exactly as under the full law.
    /// The rotation part of `s` is measured and reported but never
    /// commanded: the mechanism holds it (its value is the goal's
    /// orientation relative to the platform's, constant up to vision's
    /// noise), and convergence is judged on the translation alone.
    Translation,
}

/// A kinematic model the controller can drive with `N` actuators.
pub trait ServoModel<const N: usize> {
    fn task(&self) -> Task;
    /// `D_inv` (N x 6) at `fixed_from_mobile` on mobile-frame body twists;
    /// `None` where the model has no answer (out of its reach).
    fn d_inv_at(&self, fixed_from_mobile: &Isometry3<f64>) -> Option<SMatrix<f64, N, 6>>;
    /// The joint values the model gives at the pose (leg lengths in m,
    /// arm angles in rad); `None` out of its reach.
    fn joints_at(&self, fixed_from_mobile: &Isometry3<f64>) -> Option<[f64; N]>;
    /// Whether every parameter is finite.
    fn is_finite(&self) -> bool;
    /// The joints' unit, for messages: "m" (prismatic) or "rad" (revolute).
    fn joint_unit(&self) -> &'static str;
}

impl ServoModel<LEGS> for GoughStewart {
    fn task(&self) -> Task {
        Task::Full
    }

    fn d_inv_at(&self, fixed_from_mobile: &Isometry3<f64>) -> Option<SMatrix<f64, LEGS, 6>> {
        Some(self.d_inv(fixed_from_mobile))
    }

    fn joints_at(&self, fixed_from_mobile: &Isometry3<f64>) -> Option<[f64; LEGS]> {
        Some(self.leg_lengths(fixed_from_mobile))
    }

    fn is_finite(&self) -> bool {
        self.a.iter().chain(self.b.iter()).all(|p| p.iter().all(|v| v.is_finite()))
    }

    fn joint_unit(&self) -> &'static str {
        "m"
    }
}

impl ServoModel<DELTA_LEGS> for Delta {
    fn task(&self) -> Task {
        Task::Translation
    }

    fn d_inv_at(&self, fixed_from_mobile: &Isometry3<f64>) -> Option<SMatrix<f64, DELTA_LEGS, 6>> {
        self.d_inv(fixed_from_mobile).ok()
    }

    fn joints_at(&self, fixed_from_mobile: &Isometry3<f64>) -> Option<[f64; DELTA_LEGS]> {
        self.joint_angles(fixed_from_mobile).ok()
    }

    fn is_finite(&self) -> bool {
        self.validate().is_ok()
    }

    fn joint_unit(&self) -> &'static str {
        "rad"
    }
}

/// Joint limits of `N` actuators in the model's units (m or rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits<const N: usize> {
    pub min: [f64; N],
    pub max: [f64; N],
}

impl From<LegLimits> for JointLimits<LEGS> {
    fn from(l: LegLimits) -> Self {
        Self { min: l.min, max: l.max }
    }
}

impl From<ArmLimits> for JointLimits<DELTA_LEGS> {
    fn from(l: ArmLimits) -> Self {
        Self { min: l.min, max: l.max }
    }
}
