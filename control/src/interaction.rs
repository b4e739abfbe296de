//! The servo error of eq. 10 and its interaction matrix (eq. 12-13).

use jointfree_kinematics::se3::skew;
use nalgebra::{Isometry3, Matrix3, Matrix6, Vector3, Vector6};

/// Below this angle the closed forms are replaced by their Taylor series
/// (the closed forms lose digits as θ → 0).
const SMALL_ANGLE: f64 = 1e-5;

/// The servo error `s = (ᵐt_m*, u·θ)` of eq. 10: the goal frame m* seen
/// from the current mobile frame m, `m_from_goal = fixed_from_mobile⁻¹ ·
/// fixed_from_goal`, as its translation and rotation vector (θ ∈ [0, π]).
pub fn servo_error(fixed_from_mobile: &Isometry3<f64>, fixed_from_goal: &Isometry3<f64>) -> Vector6<f64> {
    error_of(&(fixed_from_mobile.inverse() * fixed_from_goal))
}

/// `s` from `m_from_goal` directly.
pub fn error_of(m_from_goal: &Isometry3<f64>) -> Vector6<f64> {
    let t = m_from_goal.translation.vector;
    let r = m_from_goal.rotation.scaled_axis();
    Vector6::new(t.x, t.y, t.z, r.x, r.y, r.z)
}

/// The translation part `ᵐt_m*` of `s`.
pub fn translation_part(s: &Vector6<f64>) -> Vector3<f64> {
    Vector3::new(s[0], s[1], s[2])
}

/// The rotation part `u·θ` of `s`.
pub fn rotation_part(s: &Vector6<f64>) -> Vector3<f64> {
    Vector3::new(s[3], s[4], s[5])
}

/// `L_ω(u·θ) = I − θ/2 [u]× + (1 − sinc θ / sinc²(θ/2)) [u]×²`: the rate of
/// change of `u·θ` is `−L_ω ω` for the mobile-frame angular velocity ω (the
/// goal is fixed, so m* turns by −ω in m). It is the inverse of the left
/// Jacobian of SO(3).
pub fn rotation_interaction(theta_u: &Vector3<f64>) -> Matrix3<f64> {
    let theta = theta_u.norm();
    let k = skew(theta_u);
    // In terms of φ = u·θ: I − [φ]×/2 + c [φ]×², c = (1 − (θ/2) cot(θ/2)) / θ².
    let c = if theta < SMALL_ANGLE {
        1.0 / 12.0 + theta * theta / 720.0
    } else {
        let half = 0.5 * theta;
        (1.0 - half * half.cos() / half.sin()) / (theta * theta)
    };
    Matrix3::identity() - k * 0.5 + k * k * c
}

/// The closed-form inverse of [`rotation_interaction`]: the left Jacobian
/// `I + (1 − cos θ)/θ² [φ]× + (θ − sin θ)/θ³ [φ]×²`. It maps `u·θ` to itself.
pub fn rotation_interaction_inverse(theta_u: &Vector3<f64>) -> Matrix3<f64> {
    let theta = theta_u.norm();
    let k = skew(theta_u);
    let (a, b) = if theta < SMALL_ANGLE {
        let t2 = theta * theta;
        (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        let t2 = theta * theta;
        ((1.0 - theta.cos()) / t2, (theta - theta.sin()) / (t2 * theta))
    };
    Matrix3::identity() + k * a + k * k * b
}

/// The interaction matrix of eq. 12, `ds/dt = L(s) τ` for the mobile-frame
/// twist `τ = (v, ω)`: `L = [[−I, [t]×], [0, −L_ω]]`.
pub fn interaction_matrix(s: &Vector6<f64>) -> Matrix6<f64> {
    let t = translation_part(s);
    let mut l = Matrix6::zeros();
    l.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-Matrix3::identity()));
    l.fixed_view_mut::<3, 3>(0, 3).copy_from(&skew(&t));
    l.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-rotation_interaction(&rotation_part(s))));
    l
}

/// The closed-form inverse of [`interaction_matrix`]:
/// `L⁻¹ = [[−I, −[t]× L_ω⁻¹], [0, −L_ω⁻¹]]`.
pub fn interaction_matrix_inverse(s: &Vector6<f64>) -> Matrix6<f64> {
    let t = translation_part(s);
    let w_inv = rotation_interaction_inverse(&rotation_part(s));
    let mut l = Matrix6::zeros();
    l.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-Matrix3::identity()));
    l.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-skew(&t) * w_inv));
    l.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-w_inv));
    l
}

/// The pseudo-control of eq. 13, `τ = −λ L⁻¹(s) s`. In closed form it is
/// `v = λ (t + t × u·θ)`, `ω = λ u·θ`: the rotation turns about the fixed
/// axis u and `ᵐt_m*` shrinks along its own direction (Thuilot et al. 2002).
pub fn pbvs_twist(s: &Vector6<f64>, lambda: f64) -> Vector6<f64> {
    -lambda * (interaction_matrix_inverse(s) * s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use jointfree_kinematics::se3::{exp_twist, pose_from_vectors};
    use proptest::prelude::*;

    fn pose() -> impl Strategy<Value = Isometry3<f64>> {
        (prop::array::uniform3(-0.3f64..0.3), prop::array::uniform3(-1.5f64..1.5))
            .prop_map(|(t, r)| pose_from_vectors(t.into(), r.into()))
    }

    fn twist() -> impl Strategy<Value = Vector6<f64>> {
        prop::array::uniform6(-1.0f64..1.0).prop_map(Vector6::from)
    }

    proptest! {
        /// ds/dt = L(s) τ, checked by central differences of s along the
        /// motion fixed_from_mobile · exp(τ h) with the goal held fixed.
        /// Mutation: the `[t]×` block of L negated fails against the finite
        /// differences (bound 1e-7).
        #[test]
        fn interaction_matrix_matches_finite_differences(
            current in pose(), goal in pose(), tau in twist()
        ) {
            let s = servo_error(&current, &goal);
            // Keep away from θ = π, where u·θ jumps.
            prop_assume!(rotation_part(&s).norm() < 3.0);
            let h = 1e-6;
            let sp = servo_error(&(current * exp_twist(&(tau * h))), &goal);
            let sm = servo_error(&(current * exp_twist(&(tau * -h))), &goal);
            let fd = (sp - sm) / (2.0 * h);
            let an = interaction_matrix(&s) * tau;
            let err = (fd - an).norm();
            prop_assert!(err <= 1e-7 * (1.0 + an.norm()), "FD {fd} vs L τ {an}: {err:e}");
        }

        /// Mutation: the closed form's `(θ − sin θ)/θ³` as `/θ²` fails L L⁻¹ = I
        /// (bound 1e-12).
        #[test]
        fn closed_form_inverse_is_the_inverse(current in pose(), goal in pose()) {
            let s = servo_error(&current, &goal);
            let prod = interaction_matrix(&s) * interaction_matrix_inverse(&s);
            prop_assert!((prod - Matrix6::identity()).norm() < 1e-12, "{prod}");
        }

        /// Mutation: the `−[t]× W⁻¹` block of L⁻¹ dropped fails `v = λ(t + t × θu)`
        /// (bound 1e-12).
        #[test]
        fn twist_has_the_closed_form(current in pose(), goal in pose(), lambda in 0.1f64..10.0) {
            let s = servo_error(&current, &goal);
            let tau = pbvs_twist(&s, lambda);
            let t = translation_part(&s);
            let r = rotation_part(&s);
            let v = (t + t.cross(&r)) * lambda;
            let w = r * lambda;
            prop_assert!((Vector3::new(tau[0], tau[1], tau[2]) - v).norm() < 1e-12);
            prop_assert!((Vector3::new(tau[3], tau[4], tau[5]) - w).norm() < 1e-12);
            // With it, ds/dt = −λ s exactly (eq. 13).
            let sdot = interaction_matrix(&s) * tau;
            prop_assert!((sdot + s * lambda).norm() < 1e-12 * (1.0 + s.norm() * lambda));
        }
    }

    /// Mutations: the series `c` = 1/6 for 1/12 (W) gives W W⁻¹ − I = 1.2e-11,
    /// the series `b` = 1/3 for 1/6 (W⁻¹) 2.4e-11 (bound 1e-14): fail. Both
    /// passed the continuity checks alone, which the series-inverse check was
    /// added for.
    #[test]
    fn series_and_closed_forms_agree_at_the_switch() {
        let u = Vector3::new(0.3, -0.5, 0.8).normalize();
        let below = rotation_interaction(&(u * (SMALL_ANGLE * 0.999)));
        let above = rotation_interaction(&(u * (SMALL_ANGLE * 1.001)));
        assert_relative_eq!(below, above, epsilon = 1e-8);
        let below = rotation_interaction_inverse(&(u * (SMALL_ANGLE * 0.999)));
        let above = rotation_interaction_inverse(&(u * (SMALL_ANGLE * 1.001)));
        assert_relative_eq!(below, above, epsilon = 1e-8);
        assert_eq!(interaction_matrix(&Vector6::zeros()), -Matrix6::identity());
        // The [w]x² coefficients weigh θ² = 1e-10 here, under the 1e-8 above:
        // a wrong series constant (c = 1/6 for 1/12) passed it. Below the
        // switch the two series must still be each other's inverse, where
        // such an error shows at 1e-11.
        let w = u * (SMALL_ANGLE * 0.999);
        let off = (rotation_interaction(&w) * rotation_interaction_inverse(&w) - Matrix3::identity()).norm();
        assert!(off < 1e-14, "series W W⁻¹ − I = {off:e}");
    }

    /// Mutation: the error of goal_from_mobile instead of mobile_from_goal
    /// (`servo_error`) fails the relative pose (1e-14).
    #[test]
    fn error_is_zero_at_the_goal_and_is_the_relative_pose() {
        let goal = pose_from_vectors(Vector3::new(0.1, 0.2, 0.9), Vector3::new(3.0, 0.1, 0.0));
        assert!(servo_error(&goal, &goal).norm() < 1e-15);
        let m_from_goal = pose_from_vectors(Vector3::new(0.09, 0.007, 0.02), Vector3::new(-0.06, 0.0, -0.3));
        let current = goal * m_from_goal.inverse();
        let s = servo_error(&current, &goal);
        assert_relative_eq!(s, error_of(&m_from_goal), epsilon = 1e-14);
    }
}
