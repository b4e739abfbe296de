//! A calibrated pinhole camera with Brown-Conrady distortion, in OpenCV's
//! model and pixel convention, shared by the renderer and the estimator:
//! projection, its Jacobians (by the point and by the pose), and the Fisher
//! information of a pose seen through it.

use jointfree_kinematics::se3::skew;
use nalgebra::{Isometry3, Matrix2, Matrix2x3, Matrix2x6, Matrix3, Matrix3x6, Matrix6, Point2, Point3, Vector2};
use serde::{Deserialize, Serialize};

use crate::{Pattern, SceneError};

/// How a small pose error δ = (δt, δθ) (metres, radians) moves
/// `camera_from_pattern`; a pose's Jacobian, information or covariance means
/// something only with it. Either way a pattern point p moves, to first
/// order, by δt + δθ × lever, the lever named below.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PosePerturbation {
    /// exp(δ)·camera_from_pattern (`jointfree_kinematics::se3::exp_twist`):
    /// the rotation is about the camera's centre; lever = the point in the
    /// camera frame. What the pose estimator steps in.
    Left,
    /// (t + δt, exp(δθ)·R): translation added, rotation about the pattern's
    /// origin; lever = R p. The (δt, δθ) of a calibration observation.
    TranslationRotation,
}

/// The largest condition number of a pose's Fisher information that
/// [`invert_information`] inverts: beyond it the inverse is rounding noise
/// (a collinear pattern's gave variances of 1e13 rad², some negative).
pub const MAX_INFORMATION_CONDITION: f64 = 1e12;

/// The Cramér-Rao covariance of a pose: the inverse of its Fisher
/// information `h` ([`Camera::pose_information`]), in the same
/// perturbation. `None` when `h` is singular to working precision (condition
/// number above [`MAX_INFORMATION_CONDITION`], or not finite): the dots do not
/// fix the pose, and no covariance, not even a zero one, describes that.
pub fn invert_information(h: &Matrix6<f64>) -> Option<Matrix6<f64>> {
    if !h.iter().all(|v| v.is_finite()) {
        return None;
    }
    let e = h.symmetric_eigenvalues();
    let (lo, hi) = (e.min(), e.max());
    // Written so that a NaN eigenvalue refuses too.
    if !(hi > 0.0 && lo > hi / MAX_INFORMATION_CONDITION) {
        return None;
    }
    h.try_inverse()
}

/// Depth below which [`Camera::project`] and
/// [`Camera::project_with_jacobian`] say "behind the camera". One guard for
/// both, so that a point has a pixel exactly when it has a Jacobian (the
/// estimator's disc model took its centre from one and its rim from the
/// other). The estimator's copy used 1e-9 m, the renderer's 0. They differ
/// only for a point within a nanometre in front of the focal plane, whose
/// pixel is some 1e9 focal lengths off the image: no view the estimator or
/// the renderer meets has one (its outputs on the baseline data are
/// bit-identical), and z > 0 is what "in front" means.
const MIN_DEPTH: f64 = 0.0;

/// Intrinsics and distortion (OpenCV order k1 k2 p1 p2 k3). Pixel (0, 0) is
/// the centre of the top-left pixel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default)]
    pub distortion: [f64; 5],
}

impl Camera {
    /// The 3x3 camera matrix K.
    pub fn k(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    pub fn has_distortion(&self) -> bool {
        self.distortion.iter().any(|&d| d != 0.0)
    }

    /// Applies the lens distortion to ideal normalised coordinates.
    pub fn distort(&self, n: Vector2<f64>) -> Vector2<f64> {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        Vector2::new(
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// Inverts [`Camera::distort`] by Newton with the analytic Jacobian;
    /// converges to machine precision inside the image for realistic lenses.
    pub fn undistort(&self, d: Vector2<f64>) -> Vector2<f64> {
        let mut n = d;
        for _ in 0..20 {
            let e = self.distort(n) - d;
            let j = self.distortion_jacobian(n);
            let (j00, j01, j10, j11) = (j[(0, 0)], j[(0, 1)], j[(1, 0)], j[(1, 1)]);
            let det = j00 * j11 - j01 * j10;
            if det.abs() < 1e-15 {
                break;
            }
            let step = Vector2::new(j11 * e.x - j01 * e.y, -j10 * e.x + j00 * e.y) / det;
            n -= step;
            if step.norm() < 1e-16 {
                break;
            }
        }
        n
    }

    /// Pixel of a point in the camera frame, with distortion; `None` behind
    /// the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        if p.z <= MIN_DEPTH {
            return None;
        }
        let d = self.distort(Vector2::new(p.x / p.z, p.y / p.z));
        Some(self.normalized_to_pixel(d))
    }

    /// Ideal (undistorted) pixel of a point in the camera frame.
    pub fn project_ideal(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        (p.z > MIN_DEPTH).then(|| self.normalized_to_pixel(Vector2::new(p.x / p.z, p.y / p.z)))
    }

    /// Distorted pixel of a camera-frame point and d(pixel)/d(point); `None`
    /// behind the camera (as [`Camera::project`]).
    ///
    /// The normalised point is p·(1/z), as the pose estimator always formed
    /// it (its poses stay bit-identical); it may differ from
    /// [`Camera::project`]'s p/z in the last bit.
    pub fn project_with_jacobian(&self, p: &Point3<f64>) -> Option<(Point2<f64>, Matrix2x3<f64>)> {
        if p.z <= MIN_DEPTH {
            return None;
        }
        let iz = 1.0 / p.z;
        let n = Vector2::new(p.x * iz, p.y * iz);
        let d = self.distort(n);
        let jd = self.distortion_jacobian(n);
        let dn_dp = Matrix2x3::new(iz, 0.0, -p.x * iz * iz, 0.0, iz, -p.y * iz * iz);
        let k = Matrix2::new(self.fx, 0.0, 0.0, self.fy);
        Some((self.normalized_to_pixel(d), k * jd * dn_dp))
    }

    /// d(distorted normalised)/d(ideal normalised) of OpenCV's model.
    pub fn distortion_jacobian(&self, n: Vector2<f64>) -> Matrix2<f64> {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2); // d radial / d r2
        let j01 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y;
        Matrix2::new(
            radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x,
            j01,
            j01,
            radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x,
        )
    }

    /// Pixel of the pattern point `p` seen at `camera_from_pattern`, and
    /// d(pixel)/dδ for the pose error δ = (δt, δθ) of `perturbation`;
    /// `None` behind the camera.
    pub fn project_with_pose_jacobian(&self, camera_from_pattern: &Isometry3<f64>, p: &Point3<f64>, perturbation: PosePerturbation) -> Option<(Point2<f64>, Matrix2x6<f64>)> {
        let pc = camera_from_pattern * p;
        let (px, jp) = self.project_with_jacobian(&pc)?;
        let lever = match perturbation {
            PosePerturbation::Left => pc.coords,
            PosePerturbation::TranslationRotation => camera_from_pattern.rotation * p.coords,
        };
        // d(point)/dδ = [I | −[lever]×].
        let mut jpose = Matrix3x6::<f64>::zeros();
        jpose.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::identity());
        jpose.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-skew(&lever)));
        Some((px, jp * jpose))
    }

    /// The Fisher information of `camera_from_pattern` (of its error δ, in
    /// `perturbation`) from the dots `(id, covariance of its centroid, px²)`
    /// of `pattern`: Σ Jᵢᵀ Cᵢ⁻¹ Jᵢ, lens included. Its inverse is the
    /// Cramér-Rao bound of the pose. `None` when an id is not in the pattern,
    /// a dot is behind the camera or a covariance is singular. The sum
    /// itself may be singular (too few or collinear dots): invert it with
    /// [`invert_information`], which refuses then.
    pub fn pose_information(&self, pattern: &Pattern, camera_from_pattern: &Isometry3<f64>, dots: &[(usize, Matrix2<f64>)], perturbation: PosePerturbation) -> Option<Matrix6<f64>> {
        let mut h = Matrix6::zeros();
        for (id, cov) in dots {
            let dot = pattern.dots.get(*id)?;
            let (_, j) = self.project_with_pose_jacobian(camera_from_pattern, &Point3::new(dot.x, dot.y, 0.0), perturbation)?;
            h += j.transpose() * cov.try_inverse()? * j;
        }
        Some(h)
    }

    pub fn normalized_to_pixel(&self, n: Vector2<f64>) -> Point2<f64> {
        Point2::new(self.fx * n.x + self.cx, self.fy * n.y + self.cy)
    }

    pub fn pixel_to_normalized(&self, p: &Point2<f64>) -> Vector2<f64> {
        Vector2::new((p.x - self.cx) / self.fx, (p.y - self.cy) / self.fy)
    }

    /// Ideal pixel of a distorted (measured) pixel.
    pub fn undistort_pixel(&self, p: &Point2<f64>) -> Point2<f64> {
        self.normalized_to_pixel(self.undistort(self.pixel_to_normalized(p)))
    }

    /// The squared distance from the principal point to the farthest image
    /// corner, px² (at least 1): vignetting's scale, which reaches its full
    /// loss there.
    pub fn farthest_corner2(&self) -> f64 {
        let (w, h) = (self.width as f64, self.height as f64);
        let corners = [(-0.5, -0.5), (w - 0.5, -0.5), (-0.5, h - 0.5), (w - 0.5, h - 0.5)];
        corners.iter().map(|&(x, y)| (x - self.cx).powi(2) + (y - self.cy).powi(2)).fold(1.0, f64::max)
    }

    /// Whether a pixel lies in the image (OpenCV convention: the image
    /// covers [-0.5, width - 0.5] x [-0.5, height - 0.5]).
    pub fn contains(&self, p: &Point2<f64>) -> bool {
        p.x >= -0.5 && p.y >= -0.5 && p.x <= self.width as f64 - 0.5 && p.y <= self.height as f64 - 0.5
    }

    /// Checks the values a camera must have; the error names the key
    /// ([`SceneError::InvalidValue`]).
    pub fn validate(&self) -> Result<(), SceneError> {
        if self.width == 0 || self.height == 0 {
            return Err(SceneError::value("width", format!("image size {}x{} is empty", self.width, self.height)));
        }
        for (key, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !v.is_finite() || v <= 0.0 {
                return Err(SceneError::value(key, format!("focal length must be finite and > 0, got {v}")));
            }
        }
        for (key, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(SceneError::value(key, format!("must be finite, got {v}")));
            }
        }
        if let Some(k) = self.distortion.iter().position(|d| !d.is_finite()) {
            return Err(SceneError::value(format!("distortion[{k}]"), "must be finite"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn lens() -> Camera {
        Camera {
            width: 1600,
            height: 1200,
            fx: 2000.0,
            fy: 2001.5,
            cx: 799.3,
            cy: 601.1,
            distortion: [-0.08, 0.03, 0.0004, -0.0003, 0.001],
        }
    }

    proptest! {
        /// Mutation: the Newton step of `undistort` added instead of subtracted
        /// fails the round trip (1e-14).
        #[test]
        fn undistort_inverts_distort(x in -0.45f64..0.45, y in -0.35f64..0.35) {
            let c = lens();
            let n = Vector2::new(x, y);
            let back = c.undistort(c.distort(n));
            prop_assert!((back - n).norm() < 1e-14);
        }
    }

    /// Mutation: pixels half a pixel off (`+ 0.5` in `normalized_to_pixel`) fails.
    #[test]
    fn principal_point_projects_to_cx_cy() {
        let c = lens();
        let p = c.project(&Point3::new(0.0, 0.0, 2.0)).expect("in front");
        assert!((p.x - c.cx).abs() < 1e-12 && (p.y - c.cy).abs() < 1e-12);
        assert!(c.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    /// Mutation: the tangential term `6 p2 x` as `2 p2 x` in
    /// `distortion_jacobian` is 6.7e-5 of the column off: fails the 1e-7 bound,
    /// passed the former 1e-4.
    #[test]
    fn projection_jacobian_matches_finite_differences() {
        let c = lens();
        let p = Point3::new(0.05, -0.03, 0.9);
        let (px, j) = c.project_with_jacobian(&p).expect("in front");
        assert!((px - c.project(&p).expect("in front")).norm() < 1e-9);
        let h = 1e-7;
        for k in 0..3 {
            let mut a = p;
            let mut b = p;
            a[k] += h;
            b[k] -= h;
            let fd = (c.project(&a).expect("a") - c.project(&b).expect("b")) / (2.0 * h);
            // Central differences at h = 1e-7 of pixels near 1000 carry
            // about 1e-6 px/m of rounding against columns of 2000: 1e-4 of
            // the column (as this was) let the tangential terms' 6 p2 x be
            // 2 p2 x (6.7e-5 off).
            let rel = (fd - j.column(k)).norm() / j.column(k).norm().max(1.0);
            assert!(rel < 1e-7, "column {k}: {fd} vs {}, relative {rel:e}", j.column(k));
        }
        // The same guard as project: a point has a pixel exactly when it has a Jacobian.
        for z in [0.0, -1e-12, 1e-12, 1e-6] {
            let q = Point3::new(0.01, 0.02, z);
            assert_eq!(c.project(&q).is_some(), c.project_with_jacobian(&q).is_some(), "z = {z}");
        }
    }

    fn pose() -> Isometry3<f64> {
        Isometry3::new(nalgebra::Vector3::new(0.04, -0.03, 0.8), nalgebra::Vector3::new(2.9, 0.2, -0.1))
    }

    /// Mutation: the `Left` lever taken as `R p` (the pattern frame's, not the
    /// camera's `pc`) puts column 3 at (−4.9, 18.2) px/rad against the finite
    /// difference's (1.1, −2000.3): fails the 1e-4 relative bound.
    #[test]
    fn pose_jacobian_matches_finite_differences_in_both_perturbations() {
        use nalgebra::{Translation3, UnitQuaternion, Vector3, Vector6};
        let (c, t) = (lens(), pose());
        let p = Point3::new(0.03, -0.02, 0.0);
        let moved = |d: &Vector6<f64>, how: PosePerturbation| {
            let (dt, dr) = (Vector3::new(d[0], d[1], d[2]), Vector3::new(d[3], d[4], d[5]));
            let q = match how {
                PosePerturbation::Left => jointfree_kinematics::se3::exp_twist(d) * t,
                PosePerturbation::TranslationRotation => Isometry3::from_parts(Translation3::from(t.translation.vector + dt), UnitQuaternion::from_scaled_axis(dr) * t.rotation),
            };
            c.project(&(q * p)).expect("in front")
        };
        for how in [PosePerturbation::Left, PosePerturbation::TranslationRotation] {
            let (_, j) = c.project_with_pose_jacobian(&t, &p, how).expect("in front");
            let h = 1e-7;
            for k in 0..6 {
                let mut d = Vector6::zeros();
                d[k] = h;
                let fd = (moved(&d, how) - moved(&(-d), how)) / (2.0 * h);
                assert!((fd - j.column(k)).norm() < 1e-4 * j.column(k).norm().max(1.0), "{how:?} column {k}: {fd} vs {}", j.column(k));
            }
        }
    }

    #[test]
    fn pose_information_is_singular_for_collinear_dots() {
        use crate::{Dot, Polarity};
        let (c, t) = (lens(), pose());
        let cov = Matrix2::identity() * 0.01;
        let grid = Pattern::grid(3, 0.05, 0.008, 0.012, Polarity::Dark);
        let ids: Vec<(usize, Matrix2<f64>)> = (0..9).map(|i| (i, cov)).collect();
        let h = c.pose_information(&grid, &t, &ids, PosePerturbation::Left).expect("all in front");
        let cov = invert_information(&h).expect("a grid fixes the pose");
        assert!((cov * h - Matrix6::identity()).norm() < 1e-6);
        // Rotation about the line of the dots is not seen: refused, in
        // either perturbation, though LU may still "invert" it.
        let line = Pattern { dots: (0..5).map(|i| Dot { x: 0.03 * i as f64, y: 0.0, r: 0.005 }).collect(), ..grid.clone() };
        for how in [PosePerturbation::Left, PosePerturbation::TranslationRotation] {
            let h = c.pose_information(&line, &t, &ids[..5], how).expect("all in front");
            let e = h.symmetric_eigenvalues();
            assert!(e.min() < 1e-12 * e.max(), "eigenvalues {e}");
            assert_eq!(invert_information(&h), None, "{how:?}");
        }
        assert_eq!(invert_information(&Matrix6::zeros()), None);
        // An id beyond the pattern is refused, not skipped.
        assert!(c.pose_information(&line, &t, &ids, PosePerturbation::Left).is_none());
    }

    #[test]
    fn validation_names_the_key() {
        let mut c = lens();
        c.fx = -1.0;
        assert!(matches!(c.validate().expect_err("must be refused"), SceneError::InvalidValue { key, .. } if key == "fx"));
    }
}
