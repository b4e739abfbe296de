//! Kinematic models of parallel kinematic machines expressed in the frames of
//! an exteroceptive sensor (Andreff & Martinet 2009, sections 2 and 5.1).
//!
//! # Conventions
//! - Frames: `f` is the sensor's fixed frame (the camera frame eye-to-hand,
//!   the pattern frame eye-in-hand) and `m` is its mobile frame (the pattern,
//!   or the camera). A pose is an [`Isometry3<f64>`] named `a_from_b`: it maps
//!   b-coordinates to a-coordinates, so `fixed_from_mobile * b_m` is the point
//!   `b_m` of the mobile frame seen in the fixed frame.
//! - Kinematic parameters: `A_i` (base joint centres) in the fixed frame and
//!   `B_i` (platform joint centres) in the mobile frame. Leg `i` has length
//!   `q_i = ‖B_i − mRf·A_i − mtf‖` (eq. 22-24).
//! - Twists are mobile-frame body twists `τ = (v, ω)`: `v` is the velocity of
//!   the mobile origin and `ω` the angular velocity, both in `m` coordinates.
//!   A constant twist moves the pose along `fixed_from_mobile · exp(τ t)`.
//! - Units: metres, radians, seconds. Rotations as rotation vectors u·θ.
//! - Delta robot ([`Delta`], eq. 7-8): leg `i` has the actuator point `A_i`
//!   and the orthonormal pair `x_i, y_i` spanning its arm's rotation plane in
//!   the fixed frame, the nacelle point `B_i` in the mobile frame, the arm
//!   length `l_i` and the forearm length `L_i` (metres). The joint `q_i`
//!   (radians) puts the elbow at `C_i = A_i + l_i (cos q_i x_i + sin q_i y_i)`
//!   (so it turns about `x_i × y_i`, `q_i = 0` along `x_i`) and the model is
//!   `‖fRm B_i + ftm − C_i‖ = L_i`. Its IKM takes the elbow-out root (see
//!   [`Delta::joint_angles`]); its `D_inv` is 3 x 6 on the same twists; its
//!   nacelle only translates, so FK keeps the rotation it is given. Its
//!   actuators' [`robot::ActuatorModel`] reads in rad and rad/s.
//!
//! # What it takes and gives
//! [`GoughStewart`] gives the inverse kinematic model, the unit vectors of the
//! legs (eq. 27), the differential inverse kinematic model `D_inv` (eq. 25-26)
//! and forward kinematics by Newton ([`forward_kinematics`]). The
//! [`limits`] module builds the 2^6 joint-limit configurations used by the
//! joint-free calibration (eq. 30). [`robot::SimulatedRobot`] is a rig with
//! imperfect actuators: it takes six leg-velocity commands and yields the pose
//! a camera would see; its true parameters serve ground truth only.
//! [`Delta`] gives the Delta robot's IKM, `D_inv` and FK; [`DeltaDesign`]
//! builds one from its nominal dimensions placed in given sensor frames;
//! [`SimulatedDelta`] is its rig (three arm-velocity commands in, the
//! nacelle pose out, arms driven against their stops for calibration).

pub mod delta;
mod error;
mod forward;
mod gough_stewart;
pub mod limits;
mod mechanism;
pub mod robot;
pub mod se3;

pub use delta::{ArmLimits, Delta, DeltaDesign, DeltaErrors, SimulatedDelta, DELTA_LEGS};
pub use error::KinematicsError;
pub use forward::{forward_kinematics, FkOptions, FkSolution};
pub use gough_stewart::{GoughStewart, LegLimits};
pub use mechanism::ParallelMechanism;

pub use nalgebra::{Isometry3, Matrix6, Vector3, Vector6};

/// Number of legs of a Gough-Stewart platform.
pub const LEGS: usize = 6;

#[cfg(test)]
pub(crate) mod test_support {
    use crate::se3::pose_from_vectors;
    use crate::GoughStewart;
    use nalgebra::{Isometry3, Vector3};
    use std::f64::consts::PI;

    /// A symmetric hexapod: base radius 0.2 m, platform radius 0.12 m, the
    /// platform 0.35 m above the base. Legs 2k and 2k+1 are mirror images
    /// about the axis at 120°·k, so all legs have one length at home.
    pub(crate) fn sample_robot() -> (GoughStewart, Isometry3<f64>) {
        let side = |i: usize| if i % 2 == 0 { -1.0 } else { 1.0 };
        let a = std::array::from_fn(|i| {
            let ang = (i / 2) as f64 * 2.0 * PI / 3.0 + side(i) * 0.2;
            Vector3::new(0.2 * ang.cos(), 0.2 * ang.sin(), 0.0)
        });
        let b = std::array::from_fn(|i| {
            let ang = (i / 2) as f64 * 2.0 * PI / 3.0 + side(i) * (PI / 3.0 - 0.2);
            Vector3::new(0.12 * ang.cos(), 0.12 * ang.sin(), 0.0)
        });
        let home = pose_from_vectors(Vector3::new(0.0, 0.0, 0.35), Vector3::zeros());
        (GoughStewart::new(a, b), home)
    }

    /// Any pose within 2 m and 2 rad (frame changes for invariance tests).
    pub(crate) fn any_pose() -> impl proptest::strategy::Strategy<Value = Isometry3<f64>> {
        use proptest::prelude::*;
        (prop::array::uniform3(-2.0f64..2.0), prop::array::uniform3(-2.0f64..2.0))
            .prop_map(|(t, r)| pose_from_vectors(t.into(), r.into()))
    }
}
