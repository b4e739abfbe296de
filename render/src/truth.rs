//! Ground truth of the projected dots, on the CPU in f64.

use jointfree_scene::{Camera, Dot, Pattern};
use nalgebra::{Isometry3, Matrix2, Matrix3, Point2, Point3, Vector2, Vector3};

/// What is true about one dot in one image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DotTruth {
    /// Index in `pattern.dots`.
    pub id: usize,
    /// Projection of the dot's centre, with distortion (what OpenCV's
    /// `projectPoints` gives for the centre).
    pub center_px: Point2<f64>,
    /// True area centroid of the projected (distorted) disc: where an ideal
    /// intensity centroid lands. It differs from `center_px` by the
    /// perspective (and distortion) bias.
    pub centroid_px: Point2<f64>,
    /// Area of the projected disc, pixels².
    pub area_px: f64,
    /// Fully inside the image, printed face towards the camera, and (in
    /// scene renders) not hidden by the robot.
    pub visible: bool,
}

/// The truth of one rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameTruth {
    pub camera_from_pattern: Isometry3<f64>,
    pub dots: Vec<DotTruth>,
}

/// Points of the dot's rim used for visibility tests.
pub(crate) const RIM_SAMPLES: usize = 64;
/// Trapezoid nodes of the boundary integrals: periodic and analytic, so the
/// rule converges geometrically (256 nodes reach f64 precision).
const BOUNDARY_NODES: usize = 256;

/// A point of the dot's rim in the camera frame.
pub(crate) fn rim_point(dot: &Dot, camera_from_pattern: &Isometry3<f64>, theta: f64) -> Point3<f64> {
    camera_from_pattern * Point3::new(dot.x + dot.r * theta.cos(), dot.y + dot.r * theta.sin(), 0.0)
}

/// Area and centroid of the projected disc from Green's theorem on its
/// boundary curve, lens distortion included: A = ½∮(x dy − y dx),
/// A·c̄x = ½∮x² dy, A·c̄y = −½∮y² dx, with coordinates relative to `origin`
/// to keep full precision. `None` when part of the rim is behind the camera.
pub(crate) fn disc_moments(camera: &Camera, dot: &Dot, camera_from_pattern: &Isometry3<f64>, origin: Point2<f64>) -> Option<(f64, Point2<f64>)> {
    let rot = camera_from_pattern.rotation.to_rotation_matrix();
    let (mut a, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for k in 0..BOUNDARY_NODES {
        let t = 2.0 * std::f64::consts::PI * k as f64 / BOUNDARY_NODES as f64;
        let x = rim_point(dot, camera_from_pattern, t);
        let (p, j) = camera.project_with_jacobian(&x)?;
        let dx_dt = rot * Vector3::new(-dot.r * t.sin(), dot.r * t.cos(), 0.0);
        let dp = j * dx_dt;
        let (u, v) = (p.x - origin.x, p.y - origin.y);
        a += 0.5 * (u * dp.y - v * dp.x);
        sx += 0.5 * u * u * dp.y;
        sy -= 0.5 * v * v * dp.x;
    }
    let h = 2.0 * std::f64::consts::PI / BOUNDARY_NODES as f64;
    let (a, sx, sy) = (a * h, sx * h, sy * h);
    if !(a.is_finite() && a.abs() > 0.0) {
        return None;
    }
    Some((a.abs(), Point2::new(origin.x + sx / a, origin.y + sy / a)))
}

/// Analytic centre and area of the ellipse a circle projects to through an
/// undistorted pinhole: the image conic C = G⁻ᵀ Q G⁻¹ of the circle's conic
/// Q under the plane-to-image homography G = K [r1 r2 t]. The area centroid
/// of a filled ellipse is its centre. `None` when the conic is not an
/// ellipse (the disc crosses the camera's focal plane).
pub(crate) fn ellipse_of_disc(camera: &Camera, dot: &Dot, camera_from_pattern: &Isometry3<f64>) -> Option<(f64, Point2<f64>)> {
    let r = camera_from_pattern.rotation.to_rotation_matrix();
    let t = camera_from_pattern.translation.vector;
    let m = r.matrix();
    let g = camera.k() * Matrix3::from_columns(&[m.column(0).into_owned(), m.column(1).into_owned(), t]);
    let q = Matrix3::new(1.0, 0.0, -dot.x, 0.0, 1.0, -dot.y, -dot.x, -dot.y, dot.x * dot.x + dot.y * dot.y - dot.r * dot.r);
    let gi = g.try_inverse()?;
    let mut c = gi.transpose() * q * gi;
    // Normalise the sign so that the quadratic part is positive definite.
    if c[(0, 0)] < 0.0 {
        c = -c;
    }
    let m2 = Matrix2::new(c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]);
    let det_m = m2.determinant();
    if det_m <= 0.0 {
        return None;
    }
    let centre = m2.try_inverse()? * -Vector2::new(c[(0, 2)], c[(1, 2)]);
    let area = std::f64::consts::PI * c.determinant().abs() / det_m.powf(1.5);
    Some((area, Point2::from(centre)))
}

/// The truth of every dot: projected centre, area centroid and area of the
/// projected disc (analytic for an undistorted camera, by boundary
/// integration through the lens otherwise) and visibility (in front of the
/// camera, printed face seen, whole rim inside the image). Occlusion by the
/// robot is added by [`crate::Renderer::render_scene`].
pub fn dot_truth(camera: &Camera, pattern: &Pattern, camera_from_pattern: &Isometry3<f64>) -> Vec<DotTruth> {
    let face = pattern.viewed_from.seen_from(camera_from_pattern);
    pattern
        .dots
        .iter()
        .enumerate()
        .map(|(id, dot)| {
            let centre = camera_from_pattern * Point3::new(dot.x, dot.y, 0.0);
            let center_px = camera.project(&centre).unwrap_or(Point2::new(f64::NAN, f64::NAN));
            let rim: Vec<Option<Point2<f64>>> = (0..RIM_SAMPLES)
                .map(|k| camera.project(&rim_point(dot, camera_from_pattern, 2.0 * std::f64::consts::PI * k as f64 / RIM_SAMPLES as f64)))
                .collect();
            let in_image = center_px.x.is_finite() && rim.iter().all(|p| p.is_some_and(|p| camera.contains(&p)));
            let moments = if camera.has_distortion() {
                disc_moments(camera, dot, camera_from_pattern, center_px)
            } else {
                ellipse_of_disc(camera, dot, camera_from_pattern)
            };
            let (area_px, centroid_px) = moments.unwrap_or((0.0, center_px));
            DotTruth { id, center_px, centroid_px, area_px, visible: face && in_image && moments.is_some() }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_kinematics::se3::pose_from_vectors;
    use jointfree_scene::Polarity;

    fn camera(distortion: [f64; 5]) -> Camera {
        Camera { width: 1280, height: 1024, fx: 2200.0, fy: 2190.0, cx: 641.3, cy: 509.8, distortion }
    }

    /// Mutation: `sy += ` for `sy -= ` in `disc_moments` (the y moment's sign)
    /// puts the centroid 0.20 px off the ellipse's in y: fails the 1e-9 bound.
    #[test]
    fn boundary_integral_matches_the_analytic_ellipse() {
        let cam = camera([0.0; 5]);
        let dot = Dot { x: 0.03, y: -0.02, r: 0.01 };
        for tilt in [0.0f64, 0.4, 0.8] {
            let pose = pose_from_vectors(Vector3::new(0.05, -0.04, 0.9), Vector3::new(tilt, 0.3 * tilt, 0.1));
            let (a1, c1) = ellipse_of_disc(&cam, &dot, &pose).expect("ellipse");
            let centre = cam.project(&(pose * Point3::new(dot.x, dot.y, 0.0))).expect("front");
            let (a2, c2) = disc_moments(&cam, &dot, &pose, centre).expect("moments");
            assert!((a1 - a2).abs() < 1e-9 * a1, "area {a1} vs {a2}");
            assert!((c1 - c2).norm() < 1e-9, "centroid {c1} vs {c2}");
            // The perspective bias: the centre's projection is not the centroid
            // once the disc is tilted.
            if tilt > 0.5 {
                assert!((c1 - centre).norm() > 0.01, "bias {}", (c1 - centre).norm());
            }
        }
    }

    /// Mutation: the ellipse's centre without its minus sign (`m2⁻¹ · (c02, c12)`
    /// in `ellipse_of_disc`) lands at −(cx, cy), 1.6e3 px off: fails 1e-12.
    #[test]
    fn fronto_parallel_disc_is_a_circle() {
        let cam = Camera { fy: 2200.0, ..camera([0.0; 5]) };
        let dot = Dot { x: 0.0, y: 0.0, r: 0.01 };
        let pose = pose_from_vectors(Vector3::new(0.0, 0.0, 1.0), Vector3::zeros());
        let (a, c) = ellipse_of_disc(&cam, &dot, &pose).expect("ellipse");
        let r_px = 0.01 * 2200.0;
        assert!((a - std::f64::consts::PI * r_px * r_px).abs() < 1e-9 * a);
        assert!((c - Point2::new(cam.cx, cam.cy)).norm() < 1e-12);
    }

    /// Mutation: the rim's tangent left in the pattern frame (no `rot *` on
    /// `dx_dt` in `disc_moments`) gives area 2292.9 px² against the polygon's
    /// 1951.7: fails the 1e-6 relative bound.
    #[test]
    fn boundary_integral_has_converged_with_distortion() {
        let cam = camera([-0.25, 0.12, 0.001, -0.0005, -0.02]);
        let dot = Dot { x: 0.1, y: 0.08, r: 0.012 };
        let pose = pose_from_vectors(Vector3::new(0.05, 0.0, 0.8), Vector3::new(0.6, -0.3, 0.2));
        let centre = cam.project(&(pose * Point3::new(dot.x, dot.y, 0.0))).expect("front");
        let (a, c) = disc_moments(&cam, &dot, &pose, centre).expect("moments");
        // An independent polygon with many vertices (second-order accurate).
        let n = 20000;
        let pts: Vec<Point2<f64>> = (0..n)
            .map(|k| cam.project(&rim_point(&dot, &pose, 2.0 * std::f64::consts::PI * k as f64 / n as f64)).expect("front"))
            .collect();
        let (mut pa, mut px, mut py) = (0.0, 0.0, 0.0);
        for k in 0..n {
            let (p, q) = (pts[k] - centre, pts[(k + 1) % n] - centre);
            let cr = p.x * q.y - q.x * p.y;
            pa += 0.5 * cr;
            px += (p.x + q.x) * cr / 6.0;
            py += (p.y + q.y) * cr / 6.0;
        }
        let pc = Point2::new(centre.x + px / pa, centre.y + py / pa);
        assert!((a - pa.abs()).abs() < 1e-6 * a, "area {a} vs polygon {pa}");
        assert!((c - pc).norm() < 1e-6, "centroid {c} vs polygon {pc}");
    }

    /// Mutation: the printed face dropped from `visible` (`in_image` alone in
    /// `dot_truth`) marks the back view's dots visible: fails.
    #[test]
    fn truth_marks_the_back_face_and_the_border() {
        let cam = camera([0.0; 5]);
        let p = Pattern::grid(3, 0.05, 0.008, 0.012, Polarity::Dark);
        // Pattern z towards the camera (rotated by pi about x): the printed
        // +z face is seen.
        let flip = Vector3::new(std::f64::consts::PI, 0.0, 0.0);
        let front = pose_from_vectors(Vector3::new(0.0, 0.0, 1.0), flip);
        assert!(dot_truth(&cam, &p, &front).iter().all(|d| d.visible));
        // Not flipped: the camera sees the unprinted back.
        let back = pose_from_vectors(Vector3::new(0.0, 0.0, 1.0), Vector3::zeros());
        assert!(dot_truth(&cam, &p, &back).iter().all(|d| !d.visible));
        // Shifted so that one column leaves the image (x is mirrored by the flip).
        let side = pose_from_vectors(Vector3::new(-0.27, 0.0, 1.0), flip);
        let t = dot_truth(&cam, &p, &side);
        assert!(!t[0].visible && t[2].visible, "{:?}", t.iter().map(|d| d.visible).collect::<Vec<_>>());
    }
}
