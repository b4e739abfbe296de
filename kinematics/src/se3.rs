//! The exponential map of SE(3) for body twists, and small pose helpers.

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

/// Skew-symmetric matrix `[w]×` such that `[w]× v = w × v`.
pub fn skew(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// The left Jacobian of SO(3), `J_l(w) = I + a [w]× + b [w]×²`: the `V` of
/// SE(3)'s exponential, and the map from a rotation vector's perturbation
/// to the fixed-frame rotation error. Series near zero keep full precision
/// for small rotations.
pub fn left_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta = w.norm();
    let k = skew(w);
    let t2 = theta * theta;
    let (a, b) = if theta < 1e-5 { (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0) } else { ((1.0 - theta.cos()) / t2, (theta - theta.sin()) / (t2 * theta)) };
    Matrix3::identity() + k * a + k * k * b
}

/// `exp(τ)` for a twist `τ = (v, ω)`: the rigid motion after one unit of time
/// at constant body twist. `fixed_from_mobile * exp(τ t)` is the screw motion.
pub fn exp_twist(twist: &Vector6<f64>) -> Isometry3<f64> {
    let v = Vector3::new(twist[0], twist[1], twist[2]);
    let w = Vector3::new(twist[3], twist[4], twist[5]);
    let big_v = left_jacobian(&w);
    Isometry3::from_parts(
        Translation3::from(big_v * v),
        UnitQuaternion::from_scaled_axis(w),
    )
}

/// The inverse of [`exp_twist`]: the twist that moves identity to `pose` in
/// unit time, rotation angle in [0, π].
pub fn log_pose(pose: &Isometry3<f64>) -> Vector6<f64> {
    let w = pose.rotation.scaled_axis();
    let theta = w.norm();
    let k = skew(&w);
    // V^-1 = I - [w]/2 + c [w]^2
    let c = if theta < 1e-5 {
        1.0 / 12.0 + theta * theta / 720.0
    } else {
        (1.0 - theta * theta.sin() / (2.0 * (1.0 - theta.cos()))) / (theta * theta)
    };
    let v_inv = Matrix3::identity() - k * 0.5 + k * k * c;
    let v = v_inv * pose.translation.vector;
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// Pose from a translation and a rotation vector u·θ (OpenCV's tvec, rvec).
pub fn pose_from_vectors(translation: Vector3<f64>, rotation: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(translation),
        UnitQuaternion::from_scaled_axis(rotation),
    )
}

/// The pose moved by a fixed-frame error e = (δt, δθ): (t + δt, exp(δθ)·R),
/// the rotation about the moving frame's origin. The (δt, δθ) of a pose
/// covariance in every crate (calib's observations, vision's estimates);
/// [`translation_rotation_error`] is its inverse.
pub fn perturb_translation_rotation(pose: &Isometry3<f64>, e: &Vector6<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector + e.fixed_rows::<3>(0)),
        UnitQuaternion::from_scaled_axis(Vector3::new(e[3], e[4], e[5])) * pose.rotation,
    )
}

/// The fixed-frame error (δt, δθ) that takes `truth` to `pose`
/// (δθ with |δθ| ≤ π): the inverse of [`perturb_translation_rotation`].
pub fn translation_rotation_error(pose: &Isometry3<f64>, truth: &Isometry3<f64>) -> Vector6<f64> {
    let dt = pose.translation.vector - truth.translation.vector;
    let dr = (pose.rotation * truth.rotation.inverse()).scaled_axis();
    Vector6::new(dt.x, dt.y, dt.z, dr.x, dr.y, dr.z)
}

/// Translation distance and rotation angle between two poses.
pub fn pose_distance(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = a.inverse() * b;
    (
        (a.translation.vector - b.translation.vector).norm(),
        d.rotation.angle(),
    )
}

/// Converts a pose covariance of OpenCV's (tvec, rvec) into the (δt, δθ)
/// fixed-frame tangent covariance that calib's `Observation::covariance` takes:
/// `exp(φ + δφ) ≈ exp(J_l(φ) δφ) exp(φ)`, with `J_l` the left Jacobian of SO(3).
pub fn covariance_from_rvec(rvec: &Vector3<f64>, cov_tvec_rvec: &Matrix6<f64>) -> Matrix6<f64> {
    let jl = left_jacobian(rvec);
    let mut t = Matrix6::identity();
    t.fixed_view_mut::<3, 3>(3, 3).copy_from(&jl);
    t * cov_tvec_rvec * t.transpose()
}

/// The (δt, δθ) covariance of `pose.inverse()` from that of `pose` (for
/// eye-in-hand, where fixed_from_mobile = camera_from_pattern⁻¹): to first
/// order δθ' = −Rᵀδθ and δt' = −Rᵀδt − Rᵀ[t]×δθ.
pub fn covariance_of_inverse(pose: &Isometry3<f64>, cov: &Matrix6<f64>) -> Matrix6<f64> {
    let rt = pose.rotation.to_rotation_matrix().matrix().transpose();
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-rt));
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-rt * skew(&pose.translation.vector)));
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-rt));
    m * cov * m.transpose()
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    /// The error of a perturbed pose is the perturbation (|δθ| < π), and
    /// the perturbation moves a point p by δt + δθ × (R p) to first order.
    /// Mutation: the rotation applied on the right (`R · exp(δθ)`) fails.
    #[test]
    fn translation_rotation_error_inverts_the_perturbation() {
        let pose = pose_from_vectors(Vector3::new(0.1, -0.2, 0.9), Vector3::new(0.3, -1.1, 2.0));
        let e = Vector6::new(1e-3, -2e-3, 3e-3, 0.4, -0.2, 0.7);
        assert_relative_eq!(translation_rotation_error(&perturb_translation_rotation(&pose, &e), &pose), e, epsilon = 1e-12);
        let small = e * 1e-6;
        let p = nalgebra::Point3::new(0.05, -0.03, 0.0);
        let moved = perturb_translation_rotation(&pose, &small) * p - pose * p;
        let predicted = small.fixed_rows::<3>(0) + Vector3::new(small[3], small[4], small[5]).cross(&(pose.rotation * p.coords));
        // The second-order term is |δθ|² |p| / 2, about 2e-14 m here.
        assert_relative_eq!(moved, predicted, epsilon = 1e-13);
    }

    fn twist_strategy() -> impl Strategy<Value = Vector6<f64>> {
        prop::array::uniform6(-1.5f64..1.5).prop_map(Vector6::from)
    }

    proptest! {
        /// Mutation: the left Jacobian's `[w]×` term negated (`I − a[w]× + b[w]×²`)
        /// brings back (1.01, 0, 0.28) for the translation (0, 0, 1.05): fails.
        #[test]
        fn log_inverts_exp(t in twist_strategy()) {
            let back = log_pose(&exp_twist(&t));
            prop_assert!((back - t).norm() < 1e-9, "{back} vs {t}");
        }

        /// exp(−τ) exp(τ) = I: running a screw backwards undoes it. (This
        /// was `p * p.inverse()`, nalgebra's inverse against itself, which
        /// no mutation of `exp_twist` could fail.) Mutation: the sign of the
        /// left Jacobian's `[w]×` term flipped (`I − a[w]× + b[w]×²`) gives
        /// a 0.41 m residual translation (bound 1e-12): fails; the old form passed under it.
        #[test]
        fn exp_of_the_negated_twist_is_the_inverse(t in twist_strategy()) {
            let id = exp_twist(&(-t)) * exp_twist(&t);
            prop_assert!(id.translation.vector.norm() < 1e-12, "{}", id.translation.vector.norm());
            prop_assert!(id.rotation.angle() < 1e-12);
        }

        /// Mutation: the same negated `[w]×` term in the left Jacobian breaks
        /// the composition's translation (bound 1e-12): fails.
        #[test]
        fn exp_is_a_one_parameter_group(t in twist_strategy(), s in 0.0f64..1.0) {
            // exp(s τ) exp((1-s) τ) = exp(τ): motion along a screw composes.
            let lhs = exp_twist(&(t * s)) * exp_twist(&(t * (1.0 - s)));
            let rhs = exp_twist(&t);
            prop_assert!((lhs.translation.vector - rhs.translation.vector).norm() < 1e-12);
            prop_assert!((lhs.rotation.inverse() * rhs.rotation).angle() < 1e-12);
        }
    }

    /// Mutation: the twist read as (ω, v) instead of (v, ω) in `exp_twist`
    /// gives the wrong velocity (bound 1e-8): fails.
    #[test]
    fn exp_derivative_at_zero_is_the_twist() {
        // Central finite difference of exp(h τ) at h = 0 gives (v, ω).
        let t = Vector6::new(0.1, -0.2, 0.3, 0.4, -0.5, 0.6);
        let h = 1e-6;
        let p = exp_twist(&(t * h));
        let m = exp_twist(&(t * -h));
        let dv = (p.translation.vector - m.translation.vector) / (2.0 * h);
        assert_relative_eq!(dv, Vector3::new(0.1, -0.2, 0.3), epsilon = 1e-8);
        let dw = (m.rotation.inverse() * p.rotation).scaled_axis() / (2.0 * h);
        assert_relative_eq!(dw, Vector3::new(0.4, -0.5, 0.6), epsilon = 1e-8);
    }

    /// The linear map M with Σ' = M Σ Mᵀ, recovered column by column from a
    /// covariance function applied to unit matrices.
    fn map_of(f: impl Fn(&Matrix6<f64>) -> Matrix6<f64>, probe: usize) -> Vector6<f64> {
        let mut e = Matrix6::zeros();
        e[(probe, probe)] = 1.0;
        // Σ = e_k e_kᵀ gives M e_k (M e_k)ᵀ: its diagonal's square root up to sign.
        let c = f(&e);
        let k = (0..6).max_by(|&i, &j| c[(i, i)].total_cmp(&c[(j, j)])).unwrap_or(0);
        Vector6::from_fn(|i, _| c[(i, k)] / c[(k, k)].sqrt())
    }

    /// Mutation: the left Jacobian's `[w]×` term negated fails column 3
    /// (bound 1e-6).
    #[test]
    fn rvec_covariance_maps_by_the_left_jacobian() {
        // Near π, as for a camera looking down at the pattern.
        let rvec = Vector3::new(3.0, 0.2, -0.1);
        let r0 = UnitQuaternion::from_scaled_axis(rvec);
        let h = 1e-7;
        for k in 3..6 {
            let mut d = Vector3::zeros();
            d[k - 3] = h;
            // δθ with exp(δθ)·R(φ) = R(φ + δφ).
            let dtheta = (UnitQuaternion::from_scaled_axis(rvec + d) * r0.inverse()).scaled_axis() / h;
            let m = map_of(|c| covariance_from_rvec(&rvec, c), k);
            let s = m.fixed_rows::<3>(3).dot(&dtheta).signum();
            assert!((m.fixed_rows::<3>(3) * s - dtheta).norm() < 1e-6, "column {k}: {m} vs {dtheta}");
        }
    }

    /// Mutation: `+Rᵀ[t]×` for `−Rᵀ[t]×` in `covariance_of_inverse` fails
    /// (bound 1e-5).
    #[test]
    fn inverse_pose_covariance_matches_perturbing_the_pose() {
        let pose = pose_from_vectors(Vector3::new(0.1, -0.05, 0.9), Vector3::new(2.9, 0.3, 0.1));
        let h = 1e-7;
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let (dt, dth) = (d.fixed_rows::<3>(0).into_owned(), d.fixed_rows::<3>(3).into_owned());
            let p = Isometry3::from_parts(Translation3::from(pose.translation.vector + dt), UnitQuaternion::from_scaled_axis(dth) * pose.rotation);
            let (inv0, inv1) = (pose.inverse(), p.inverse());
            let dt2 = (inv1.translation.vector - inv0.translation.vector) / h;
            let dth2 = (inv1.rotation * inv0.rotation.inverse()).scaled_axis() / h;
            let want = Vector6::new(dt2.x, dt2.y, dt2.z, dth2.x, dth2.y, dth2.z);
            let m = map_of(|c| covariance_of_inverse(&pose, c), k);
            let s = m.dot(&want).signum();
            assert!((m * s - want).norm() < 1e-5 * want.norm().max(1.0), "column {k}: {m} vs {want}");
        }
    }
}
