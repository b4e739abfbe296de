//! A calibrated pinhole camera with Brown-Conrady distortion, in OpenCV's
//! model and pixel convention, shared by the renderer and the estimator.

use nalgebra::{Matrix3, Point2, Point3, Vector2};
use serde::{Deserialize, Serialize};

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
        let [k1, k2, p1, p2, k3] = self.distortion;
        let mut n = d;
        for _ in 0..20 {
            let (x, y) = (n.x, n.y);
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2); // d radial / d r2
            let e = self.distort(n) - d;
            let j00 = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x;
            let j01 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y;
            let j10 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y;
            let j11 = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x;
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
        if p.z <= 0.0 {
            return None;
        }
        let d = self.distort(Vector2::new(p.x / p.z, p.y / p.z));
        Some(self.normalized_to_pixel(d))
    }

    /// Ideal (undistorted) pixel of a point in the camera frame.
    pub fn project_ideal(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        (p.z > 0.0).then(|| self.normalized_to_pixel(Vector2::new(p.x / p.z, p.y / p.z)))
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

    /// Whether a pixel lies in the image (OpenCV convention: the image
    /// covers [-0.5, width - 0.5] x [-0.5, height - 0.5]).
    pub fn contains(&self, p: &Point2<f64>) -> bool {
        p.x >= -0.5 && p.y >= -0.5 && p.x <= self.width as f64 - 0.5 && p.y <= self.height as f64 - 0.5
    }

    /// Checks the values a camera must have; `Err((key, reason))`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        if self.width == 0 || self.height == 0 {
            return Err(("width".into(), format!("image size {}x{} is empty", self.width, self.height)));
        }
        for (key, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !v.is_finite() || v <= 0.0 {
                return Err((key.into(), format!("focal length must be finite and > 0, got {v}")));
            }
        }
        for (key, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err((key.into(), format!("must be finite, got {v}")));
            }
        }
        if let Some(k) = self.distortion.iter().position(|d| !d.is_finite()) {
            return Err((format!("distortion[{k}]"), "must be finite".into()));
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
        #[test]
        fn undistort_inverts_distort(x in -0.45f64..0.45, y in -0.35f64..0.35) {
            let c = lens();
            let n = Vector2::new(x, y);
            let back = c.undistort(c.distort(n));
            prop_assert!((back - n).norm() < 1e-14);
        }
    }

    #[test]
    fn principal_point_projects_to_cx_cy() {
        let c = lens();
        let p = c.project(&Point3::new(0.0, 0.0, 2.0)).expect("in front");
        assert!((p.x - c.cx).abs() < 1e-12 && (p.y - c.cy).abs() < 1e-12);
        assert!(c.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn validation_names_the_key() {
        let mut c = lens();
        c.fx = -1.0;
        assert_eq!(c.validate().expect_err("must be refused").0, "fx");
    }
}
