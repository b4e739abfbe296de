//! Pose-based visual servoing of a parallel kinematic machine through its
//! differential inverse kinematic model (Andreff & Martinet 2009, section 3,
//! eq. 10-17, with the Gough-Stewart D_inv of eq. 25-27).
//!
//! # Conventions
//! - Frames as in the paper: `f` the sensor's fixed frame (the camera
//!   eye-to-hand, the pattern eye-in-hand), `m` its mobile frame, `m*` the
//!   mobile frame at the goal. Poses are `Isometry3<f64>` named `a_from_b`;
//!   the controller takes `fixed_from_mobile` (eq. 16: the measured
//!   `camera_from_pattern` eye-to-hand; eq. 17: its inverse eye-in-hand).
//! - The servo error is `s = (ᵐt_m*, u·θ)` (eq. 10) from `m_from_goal =
//!   fixed_from_mobile⁻¹ · fixed_from_goal`, θ ∈ [0, π].
//! - Twists `τ = (v, ω)` are mobile-frame body twists (as in
//!   `jointfree_kinematics`): the pose moves along `fixed_from_mobile · exp(τ t)`.
//!   `ds/dt = L(s) τ` with `L = [[−I, [t]×], [0, −L_ω]]` (eq. 12).
//! - Units: metres, radians, seconds; leg velocities in m/s.
//!
//! # What it takes and gives
//! [`servo_error`], [`interaction_matrix`] and its closed-form inverse,
//! [`pbvs_twist`] (`τ = −λ L⁻¹ s`, eq. 13), and the [`Controller`]: each
//! frame it takes the measured pose (or none) and gives a [`Command`] of six
//! leg velocities `q̇ = D_inv(ᶠT_m, ξ) τ` (eq. 15) computed with the
//! calibrated model ξ, with the gain ([`Gain`], constant or adaptive), the
//! saturation and the safety stops (joint limits, conditioning, lost pose)
//! in its [`Status`].
//!
//! The law is written once for every mechanism through [`ServoModel`]: the
//! Gough-Stewart platform (six legs, m, m/s) drives the whole error
//! ([`Task::Full`]); the Delta robot (three arms, rad, rad/s) cannot turn
//! its nacelle, so it drives the translation only ([`Task::Translation`]:
//! `τ = (λ ᵐt_m*, 0)`, the rotation part of `s` reported, never commanded,
//! and left out of the gain and the convergence test). [`Controller`]'s
//! defaults are the hexapod's: `Controller` is `Controller<GoughStewart, 6>`.

mod controller;
mod error;
mod gain;
mod interaction;
mod mechanism;

pub use controller::{Command, Controller, ControllerConfig, Status, StopReason};
pub use error::ControlError;
pub use gain::Gain;
pub use mechanism::{JointLimits, ServoModel, Task};
pub use interaction::{
    error_of, interaction_matrix, interaction_matrix_inverse, pbvs_twist, rotation_interaction,
    rotation_interaction_inverse, rotation_part, servo_error, translation_part,
};

#[cfg(test)]
mod closed_loop_tests;
#[cfg(test)]
mod delta_tests;
