use nalgebra::{DMatrix, DVector, Isometry3, Matrix6, Unit, Vector3};
use serde::{Deserialize, Serialize};

use crate::{forward_kinematics, FkOptions, FkSolution, KinematicsError, ParallelMechanism, LEGS};

/// A Gough-Stewart platform in the sensor frames (section 5.1): `a[i]` is
/// the base joint centre A_i in the fixed frame, `b[i]` the platform joint
/// centre B_i in the mobile frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoughStewart {
    pub a: [Vector3<f64>; LEGS],
    pub b: [Vector3<f64>; LEGS],
}

/// Joint limits of the six legs, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LegLimits {
    pub min: [f64; LEGS],
    pub max: [f64; LEGS],
}

impl LegLimits {
    /// The same stroke on every leg.
    pub fn uniform(min: f64, max: f64) -> Self {
        Self { min: [min; LEGS], max: [max; LEGS] }
    }

    /// Middle of each stroke.
    pub fn mid(&self) -> [f64; LEGS] {
        std::array::from_fn(|i| 0.5 * (self.min[i] + self.max[i]))
    }

    /// Error on the first leg outside its limits.
    pub fn check(&self, q: &[f64; LEGS]) -> Result<(), KinematicsError> {
        for (i, &length) in q.iter().enumerate() {
            if !(self.min[i]..=self.max[i]).contains(&length) {
                return Err(KinematicsError::LegOutOfLimits {
                    leg: i,
                    length,
                    min: self.min[i],
                    max: self.max[i],
                });
            }
        }
        Ok(())
    }

    /// Smallest distance of any leg to one of its limits (negative outside).
    pub fn margin(&self, q: &[f64; LEGS]) -> f64 {
        (0..LEGS)
            .map(|i| (q[i] - self.min[i]).min(self.max[i] - q[i]))
            .fold(f64::INFINITY, f64::min)
    }
}

impl GoughStewart {
    pub fn new(a: [Vector3<f64>; LEGS], b: [Vector3<f64>; LEGS]) -> Self {
        Self { a, b }
    }

    /// The leg vectors `q_i u_i = B_i − mRf·A_i − mtf` in the mobile frame
    /// (eq. 24).
    pub fn leg_vectors(&self, fixed_from_mobile: &Isometry3<f64>) -> [Vector3<f64>; LEGS] {
        let mobile_from_fixed = fixed_from_mobile.inverse();
        std::array::from_fn(|i| self.b[i] - mobile_from_fixed.transform_point(&self.a[i].into()).coords)
    }

    /// Leg lengths `q_i` (eq. 23).
    pub fn leg_lengths(&self, fixed_from_mobile: &Isometry3<f64>) -> [f64; LEGS] {
        self.leg_vectors(fixed_from_mobile).map(|l| l.norm())
    }

    /// Unit vectors `u_i` from A_i to B_i, in the mobile frame (eq. 27).
    pub fn unit_vectors(&self, fixed_from_mobile: &Isometry3<f64>) -> [Unit<Vector3<f64>>; LEGS] {
        self.leg_vectors(fixed_from_mobile).map(Unit::new_normalize)
    }

    /// `D_inv` with rows `[u_iᵀ, (B_i × u_i)ᵀ]` (eq. 26): `q̇ = D_inv τ` for the
    /// mobile-frame twist τ = (v, ω).
    pub fn d_inv(&self, fixed_from_mobile: &Isometry3<f64>) -> Matrix6<f64> {
        let u = self.unit_vectors(fixed_from_mobile);
        let mut d = Matrix6::zeros();
        for i in 0..LEGS {
            let c = self.b[i].cross(&u[i]);
            for k in 0..3 {
                d[(i, k)] = u[i][k];
                d[(i, k + 3)] = c[k];
            }
        }
        d
    }

    /// 2-norm condition number of `D_inv` at this pose (infinite when singular).
    pub fn condition_number(&self, fixed_from_mobile: &Isometry3<f64>) -> f64 {
        condition_number(&self.d_inv(fixed_from_mobile))
    }

    /// The same machine described in other sensor frames: `new_fixed_from_fixed`
    /// re-expresses the A_i, `new_mobile_from_mobile` the B_i. Leg lengths are
    /// unchanged for the correspondingly changed pose (eq. 22 → 23).
    pub fn in_frames(
        &self,
        new_fixed_from_fixed: &Isometry3<f64>,
        new_mobile_from_mobile: &Isometry3<f64>,
    ) -> Self {
        Self {
            a: self.a.map(|p| new_fixed_from_fixed.transform_point(&p.into()).coords),
            b: self.b.map(|p| new_mobile_from_mobile.transform_point(&p.into()).coords),
        }
    }

    /// Forward kinematics from a guess on the wanted assembly branch.
    pub fn forward(
        &self,
        q: &[f64; LEGS],
        guess: &Isometry3<f64>,
    ) -> Result<FkSolution, KinematicsError> {
        forward_kinematics(self, q, guess, &FkOptions::default())
    }

    /// Checks a pose against the leg limits and a bound on the condition
    /// number of `D_inv`.
    pub fn check_workspace(
        &self,
        fixed_from_mobile: &Isometry3<f64>,
        limits: &LegLimits,
        max_condition: f64,
    ) -> Result<(), KinematicsError> {
        limits.check(&self.leg_lengths(fixed_from_mobile))?;
        let condition = self.condition_number(fixed_from_mobile);
        if condition.is_finite() && condition <= max_condition {
            Ok(())
        } else {
            Err(KinematicsError::Singular { condition })
        }
    }
}

/// 2-norm condition number of a square matrix, infinite when singular.
pub(crate) fn condition_number(m: &Matrix6<f64>) -> f64 {
    let s = m.singular_values();
    let max = s.max();
    let min = s.min();
    if min > 0.0 && max.is_finite() {
        max / min
    } else {
        f64::INFINITY
    }
}

impl ParallelMechanism for GoughStewart {
    fn leg_count(&self) -> usize {
        LEGS
    }

    fn inverse_kinematics(&self, fixed_from_mobile: &Isometry3<f64>) -> DVector<f64> {
        DVector::from_row_slice(&self.leg_lengths(fixed_from_mobile))
    }

    fn differential_inverse(&self, fixed_from_mobile: &Isometry3<f64>) -> DMatrix<f64> {
        let d = self.d_inv(fixed_from_mobile);
        DMatrix::from_fn(LEGS, 6, |r, c| d[(r, c)])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::exp_twist;
    use approx::assert_relative_eq;
    use nalgebra::Vector6;
    use proptest::prelude::*;

    use crate::test_support::{any_pose, sample_robot};

    fn small_motion() -> impl Strategy<Value = Vector6<f64>> {
        (prop::array::uniform3(-0.04f64..0.04), prop::array::uniform3(-0.2f64..0.2))
            .prop_map(|(t, r)| Vector6::new(t[0], t[1], t[2], r[0], r[1], r[2]))
    }

    proptest! {
        /// Mutation: the Newton residual negated (`IKM(pose) − q`, forward.rs)
        /// does not converge (residual 0.07-0.29 m after 50 iterations): fails.
        /// (Newton with the step applied in the fixed frame, `exp(δ)·pose`, still
        /// converges to 1e-10: a slower path to the same root, not a wrong answer.)
        #[test]
        fn inverse_then_forward_round_trip(m in small_motion()) {
            let (gs, home) = sample_robot();
            let pose = home * exp_twist(&m);
            let q = gs.leg_lengths(&pose);
            let sol = gs.forward(&q, &home).expect("reachable pose");
            let (dt, dr) = crate::se3::pose_distance(&sol.fixed_from_mobile, &pose);
            prop_assert!(dt <= 1e-10, "translation error {dt:e}");
            prop_assert!(dr <= 1e-10, "rotation error {dr:e}");
        }

        /// Mutation: the rotation columns `u × B` for `B × u` give a relative
        /// error of 2.0 (bound 1e-6): fails.
        #[test]
        fn d_inv_matches_finite_differences(m in small_motion(), dir in small_motion()) {
            let (gs, home) = sample_robot();
            let pose = home * exp_twist(&m);
            let d = gs.d_inv(&pose);
            let h = 1e-6;
            let qp = gs.leg_lengths(&(pose * exp_twist(&(dir * h))));
            let qm = gs.leg_lengths(&(pose * exp_twist(&(dir * -h))));
            let fd = nalgebra::Vector6::from_fn(|i, _| (qp[i] - qm[i]) / (2.0 * h));
            let an = d * dir;
            let rel = (fd - an).norm() / an.norm().max(1e-12);
            prop_assert!(rel <= 1e-6, "relative error {rel:e}");
        }

        /// Mutation: B re-expressed by the inverse of the frame change
        /// (`in_frames`) changes the lengths (bound 1e-12): fails.
        #[test]
        fn leg_lengths_invariant_to_frame_changes(
            m in small_motion(), new_f in any_pose(), new_m in any_pose()
        ) {
            // Same physical machine, other sensor frames: the pose changes to
            // new_f * fixed_from_mobile * new_m⁻¹ and the lengths do not (eq. 23).
            let (gs, home) = sample_robot();
            let pose = home * exp_twist(&m);
            let moved = gs.in_frames(&new_f, &new_m);
            let moved_pose = new_f * pose * new_m.inverse();
            let q0 = gs.leg_lengths(&pose);
            let q1 = moved.leg_lengths(&moved_pose);
            for i in 0..LEGS {
                prop_assert!((q0[i] - q1[i]).abs() < 1e-12);
            }
        }

        /// Mutation: the generic `differential_inverse` transposed fails the
        /// equality.
        #[test]
        fn generic_trait_agrees_with_fixed_size(m in small_motion()) {
            let (gs, home) = sample_robot();
            let pose = home * exp_twist(&m);
            let q = ParallelMechanism::inverse_kinematics(&gs, &pose);
            let d = ParallelMechanism::differential_inverse(&gs, &pose);
            let direct = gs.leg_lengths(&pose);
            prop_assert_eq!(q.as_slice(), &direct[..]);
            let d6 = gs.d_inv(&pose);
            prop_assert_eq!(d.as_slice(), d6.as_slice());
        }
    }

    /// Mutation: A carried into the mobile frame without the translation
    /// (`transform_vector`) gives 0.1391 m for 0.3918 m: fails.
    #[test]
    fn leg_lengths_equal_the_base_frame_distance() {
        // Independent computation of eq. 22: ‖fRm B + ftm − A‖ in the fixed frame.
        let (gs, home) = sample_robot();
        let pose = home * exp_twist(&Vector6::new(0.01, -0.02, 0.03, 0.1, 0.05, -0.1));
        let q = gs.leg_lengths(&pose);
        for (i, qi) in q.iter().enumerate() {
            let direct = (pose.transform_point(&gs.b[i].into()).coords - gs.a[i]).norm();
            assert_relative_eq!(*qi, direct, epsilon = 1e-14);
        }
    }

    /// Mutation: the refused leg named one-based (`leg: i + 1`) fails.
    #[test]
    fn limits_check_names_the_leg() {
        let lim = LegLimits::uniform(0.3, 0.4);
        let err = lim.check(&[0.35, 0.35, 0.41, 0.35, 0.35, 0.35]).expect_err("must be refused");
        assert!(matches!(err, KinematicsError::LegOutOfLimits { leg: 2, .. }), "{err}");
        assert!((lim.margin(&[0.35; 6]) - 0.05).abs() < 1e-15);
    }
}
