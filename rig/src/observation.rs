//! The observation adapter: a measured `camera_from_pattern` with its
//! (δt, δθ) covariance → the sensor pose `fixed_from_mobile` that
//! calibration and control take, with the covariance of that pose (the
//! same convention; eye-in-hand, of the inverse). Written once here;
//! `jointfree calibrate`, the loop and the tests all call it.

use jointfree_kinematics::se3::covariance_of_inverse;
use jointfree_kinematics::{Isometry3, Matrix6};
use jointfree_scene::Configuration;
use jointfree_vision::PoseEstimate;

/// A sensor pose as calibration and control take it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorPose {
    /// `fixed_from_mobile` (eq. 16-17).
    pub fixed_from_mobile: Isometry3<f64>,
    /// Covariance of the fixed-frame error (δt, δθ), translation first: the
    /// true pose is `(exp([δθ]×)·R, t + δt)`. `None` when the sensor gives none.
    pub covariance: Option<Matrix6<f64>>,
}

impl SensorPose {
    /// From a measured `camera_from_pattern` and, where known, the
    /// covariance of its camera-frame error (δt, δθ), as vision gives it
    /// ([`PoseEstimate::covariance`]).
    pub fn from_camera(configuration: Configuration, camera_from_pattern: &Isometry3<f64>, covariance: Option<&Matrix6<f64>>) -> Self {
        let covariance = covariance.map(|c| match configuration {
            Configuration::EyeToHand => *c,
            Configuration::EyeInHand => covariance_of_inverse(camera_from_pattern, c),
        });
        Self { fixed_from_mobile: configuration.fixed_from_mobile(camera_from_pattern), covariance }
    }

    /// From vision's estimate.
    pub fn from_estimate(configuration: Configuration, estimate: &PoseEstimate) -> Self {
        Self::from_camera(configuration, &estimate.camera_from_pattern, Some(&estimate.covariance))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_kinematics::se3::pose_from_vectors;
    use jointfree_kinematics::Vector3;

    /// Mutation: eye-in-hand passing the camera's covariance on unchanged
    /// (`EyeInHand => *c` in `from_camera`) gives variance 0 as 1e-10 against the
    /// sampled 1.63e-8: fails 5 %.
    #[test]
    fn eye_in_hand_inverts_the_pose_and_carries_the_covariance_through_the_inverse() {
        let cp = pose_from_vectors(Vector3::new(0.02, -0.01, 0.9), Vector3::new(3.0, 0.1, -0.2));
        let cov = Matrix6::from_diagonal(&jointfree_kinematics::Vector6::new(1e-10, 2e-10, 4e-9, 1e-8, 2e-8, 5e-9));
        let e2h = SensorPose::from_camera(Configuration::EyeToHand, &cp, Some(&cov));
        let e2h_cov = e2h.covariance.expect("covariance");
        assert_eq!((e2h.fixed_from_mobile, e2h_cov), (cp, cov), "eye-to-hand: the measurement itself");
        let eih = SensorPose::from_camera(Configuration::EyeInHand, &cp, Some(&cov));
        assert!((eih.fixed_from_mobile * cp).to_homogeneous().relative_eq(&nalgebra::Matrix4::identity(), 1e-12, 1e-12));
        let eih_cov = eih.covariance.expect("covariance");
        // Independent check of the inverse's covariance by sampling: draw
        // fixed-frame errors of cp, invert, measure the inverse's errors.
        use rand::SeedableRng;
        use rand_distr::Distribution;
        let chol = e2h_cov.cholesky().expect("positive definite");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 20_000;
        let mut acc = Matrix6::zeros();
        let inv0 = cp.inverse();
        for _ in 0..n {
            let z = jointfree_kinematics::Vector6::from_fn(|_, _| rand_distr::StandardNormal.sample(&mut rng));
            let d = chol.l() * z;
            let p = Isometry3::from_parts(
                nalgebra::Translation3::from(cp.translation.vector + d.fixed_rows::<3>(0)),
                nalgebra::UnitQuaternion::from_scaled_axis(d.fixed_rows::<3>(3).into_owned()) * cp.rotation,
            );
            let inv = p.inverse();
            let dt = inv.translation.vector - inv0.translation.vector;
            let dth = (inv.rotation * inv0.rotation.inverse()).scaled_axis();
            let e = jointfree_kinematics::Vector6::new(dt.x, dt.y, dt.z, dth.x, dth.y, dth.z);
            acc += e * e.transpose();
        }
        let sampled = acc / n as f64;
        for i in 0..6 {
            let rel = (sampled[(i, i)] - eih_cov[(i, i)]).abs() / eih_cov[(i, i)];
            // 20 000 draws: a variance's relative sd is sqrt(2/n) = 1 %.
            assert!(rel < 0.05, "variance {i}: sampled {:e}, adapter {:e}", sampled[(i, i)], eih_cov[(i, i)]);
        }
        assert!(SensorPose::from_camera(Configuration::EyeToHand, &cp, None).covariance.is_none());
    }
}
