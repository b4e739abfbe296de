//! The exponential map of SE(3) for body twists, and small pose helpers.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3, Vector6};

/// Skew-symmetric matrix `[w]×` such that `[w]× v = w × v`.
pub fn skew(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// `exp(τ)` for a twist `τ = (v, ω)`: the rigid motion after one unit of time
/// at constant body twist. `fixed_from_mobile * exp(τ t)` is the screw motion.
pub fn exp_twist(twist: &Vector6<f64>) -> Isometry3<f64> {
    let v = Vector3::new(twist[0], twist[1], twist[2]);
    let w = Vector3::new(twist[3], twist[4], twist[5]);
    let theta = w.norm();
    let k = skew(&w);
    // Coefficients of V = I + a [w] + b [w]^2, with series near zero to keep
    // full precision for small rotations.
    let (a, b) = if theta < 1e-5 {
        let t2 = theta * theta;
        (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        let t2 = theta * theta;
        ((1.0 - theta.cos()) / t2, (theta - theta.sin()) / (t2 * theta))
    };
    let big_v = Matrix3::identity() + k * a + k * k * b;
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

/// Translation distance and rotation angle between two poses.
pub fn pose_distance(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = a.inverse() * b;
    (
        (a.translation.vector - b.translation.vector).norm(),
        d.rotation.angle(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn twist_strategy() -> impl Strategy<Value = Vector6<f64>> {
        prop::array::uniform6(-1.5f64..1.5).prop_map(Vector6::from)
    }

    proptest! {
        #[test]
        fn log_inverts_exp(t in twist_strategy()) {
            let back = log_pose(&exp_twist(&t));
            prop_assert!((back - t).norm() < 1e-9, "{back} vs {t}");
        }

        #[test]
        fn pose_times_inverse_is_identity(t in twist_strategy()) {
            let p = exp_twist(&t);
            let id = p * p.inverse();
            prop_assert!(id.translation.vector.norm() < 1e-12);
            prop_assert!(id.rotation.angle() < 1e-12);
        }

        #[test]
        fn exp_is_a_one_parameter_group(t in twist_strategy(), s in 0.0f64..1.0) {
            // exp(s τ) exp((1-s) τ) = exp(τ): motion along a screw composes.
            let lhs = exp_twist(&(t * s)) * exp_twist(&(t * (1.0 - s)));
            let rhs = exp_twist(&t);
            prop_assert!((lhs.translation.vector - rhs.translation.vector).norm() < 1e-12);
            prop_assert!((lhs.rotation.inverse() * rhs.rotation).angle() < 1e-12);
        }
    }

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
}
