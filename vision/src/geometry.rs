//! The image of a dot (its area centroid, which is not the image of its
//! centre), the centroid's Cramér-Rao bound, and homographies. Projection and
//! its Jacobians are `jointfree_scene::Camera`'s, shared with the renderer.

use jointfree_scene::{pattern::Dot, Camera};
use nalgebra::{Isometry3, Matrix2, Matrix3, Point2, Point3, Vector2, Vector3};

/// The image of one dot at a pose: where its centre projects, and the area
/// centroid, area and second central moments of the projected (distorted)
/// disc. The centroid is what a grey-level estimator measures; the
/// difference `centroid - center` is the perspective bias.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscProjection {
    pub center: Point2<f64>,
    pub centroid: Point2<f64>,
    pub area: f64,
    /// Second central moments of the projected disc, px² (a uniform ellipse
    /// with these moments has its boundary at Mahalanobis distance 2).
    pub moments: Matrix2<f64>,
}

/// Boundary samples of [`project_disc`]. The area, centroid and moments
/// are Green's-theorem integrals of the smooth, periodic image of the
/// circle, so the trapezoid rule on it converges geometrically: 16 samples
/// agree with a 16384-gon to 1e-9 px here (tested), where a polygon
/// needed 64 vertices for 1e-4 px. This runs for every dot at every
/// bias-correction round of every frame.
pub const DISC_SAMPLES: usize = 16;

/// Projects one dot's disc at `camera_from_pattern`; `None` when any part
/// of it is behind the camera.
pub fn project_disc(camera: &Camera, camera_from_pattern: &Isometry3<f64>, dot: &Dot) -> Option<DiscProjection> {
    let origin = camera_from_pattern * Point3::new(dot.x, dot.y, 0.0);
    let center = camera.project(&origin)?;
    let rot = camera_from_pattern.rotation.to_rotation_matrix();
    let rm = rot.matrix();
    let ex = rm.column(0) * dot.r;
    let ey = rm.column(1) * dot.r;
    let step = std::f64::consts::TAU / DISC_SAMPLES as f64;
    let (c, s) = (step.cos(), step.sin());
    let (mut ca, mut sa) = (1.0f64, 0.0f64);
    // Sums of x y' - y x', x² y', y² x', x³ y', y³ x', x² y y' over the
    // boundary (x, y relative to the centre's image, ' = d/dθ).
    let (mut a2, mut mx2, mut my2, mut ixx3, mut iyy3, mut ixy2) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for _ in 0..DISC_SAMPLES {
        let p = origin + ex * ca + ey * sa;
        let tangent = ey * ca - ex * sa;
        let (q, j) = camera.project_with_jacobian(&p)?;
        let dq = j * tangent;
        let (x, y) = (q.x - center.x, q.y - center.y);
        let (xd, yd) = (dq.x, dq.y);
        a2 += x * yd - y * xd;
        mx2 += x * x * yd;
        my2 += y * y * xd;
        ixx3 += x * x * x * yd;
        iyy3 += y * y * y * xd;
        ixy2 += x * x * y * yd;
        let nc = ca * c - sa * s;
        sa = sa * c + ca * s;
        ca = nc;
    }
    // ∮ of each, by the trapezoid rule; signed by the boundary's orientation.
    let area = 0.5 * a2 * step;
    if area.is_nan() || area.abs() < 1e-12 {
        return None;
    }
    let mx = 0.5 * mx2 * step / area;
    let my = -0.5 * my2 * step / area;
    let sxx = ixx3 * step / (3.0 * area) - mx * mx;
    let syy = -iyy3 * step / (3.0 * area) - my * my;
    let sxy = 0.5 * ixy2 * step / area - mx * my;
    Some(DiscProjection {
        center,
        centroid: center + Vector2::new(mx, my),
        area: area.abs(),
        moments: Matrix2::new(sxx, sxy, sxy, syy),
    })
}

/// The same from an equal-area polygon of `n` vertices: the independent
/// reference the tests check [`project_disc`] against.
#[cfg(test)]
pub(crate) fn project_disc_n(camera: &Camera, camera_from_pattern: &Isometry3<f64>, dot: &Dot, n: usize) -> Option<DiscProjection> {
    let center = camera.project(&(camera_from_pattern * Point3::new(dot.x, dot.y, 0.0)))?;
    let step = 2.0 * std::f64::consts::PI / n as f64;
    // Equal-area polygon: (n/2) r'^2 sin(2pi/n) = pi r^2.
    let rp = dot.r * (step / step.sin()).sqrt();
    let (c, s) = (step.cos(), step.sin());
    let rot = camera_from_pattern.rotation.to_rotation_matrix();
    let rm = rot.matrix();
    let origin = camera_from_pattern * Point3::new(dot.x, dot.y, 0.0);
    let ex = rm.column(0) * rp;
    let ey = rm.column(1) * rp;
    let (mut ca, mut sa) = (1.0f64, 0.0f64);
    let mut pts: Vec<Vector2<f64>> = vec![Vector2::zeros(); n];
    for pt in pts.iter_mut().take(n) {
        let p = origin + ex * ca + ey * sa;
        let q = camera.project(&p)?;
        *pt = q - center;
        let nc = ca * c - sa * s;
        sa = sa * c + ca * s;
        ca = nc;
    }
    let (mut a2, mut cx6, mut cy6, mut ixx, mut iyy, mut ixy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for i in 0..n {
        let p = pts[i];
        let q = pts[(i + 1) % n];
        let cr = p.x * q.y - q.x * p.y;
        a2 += cr;
        cx6 += (p.x + q.x) * cr;
        cy6 += (p.y + q.y) * cr;
        ixx += (p.x * p.x + p.x * q.x + q.x * q.x) * cr;
        iyy += (p.y * p.y + p.y * q.y + q.y * q.y) * cr;
        ixy += (p.x * q.y + 2.0 * p.x * p.y + 2.0 * q.x * q.y + q.x * p.y) * cr;
    }
    let area = 0.5 * a2;
    if area.abs() < 1e-12 {
        return None;
    }
    let mx = cx6 / (6.0 * area);
    let my = cy6 / (6.0 * area);
    let sxx = ixx / (12.0 * area) - mx * mx;
    let syy = iyy / (12.0 * area) - my * my;
    let sxy = ixy / (24.0 * area) - mx * my;
    Some(DiscProjection {
        center,
        centroid: center + Vector2::new(mx, my),
        area: area.abs(),
        moments: Matrix2::new(sxx, sxy, sxy, syy),
    })
}

/// The Cramér-Rao bound (2x2 covariance, px²) of the centroid of one
/// sharp-edged dot of grey-level `contrast` in white noise of σ `sigma`
/// (same units): the inverse of `(contrast/σ)² Σ_p v_p v_pᵀ`, where `v_p`
/// is the outward normal integrated along the part of the projected edge
/// inside pixel p (d coverage_p / d shift). `None` when degenerate.
pub fn centroid_crb(camera: &Camera, camera_from_pattern: &Isometry3<f64>, dot: &Dot, contrast: f64, sigma: f64) -> Option<Matrix2<f64>> {
    let n = 4096;
    let pts: Vec<Point2<f64>> = (0..n)
        .map(|k| {
            let a = k as f64 / n as f64 * std::f64::consts::TAU;
            camera.project(&(camera_from_pattern * Point3::new(dot.x + dot.r * a.cos(), dot.y + dot.r * a.sin(), 0.0)))
        })
        .collect::<Option<_>>()?;
    let mut area2 = 0.0;
    for k in 0..n {
        let (p, q) = (pts[k], pts[(k + 1) % n]);
        area2 += p.x * q.y - q.x * p.y;
    }
    let orient = area2.signum();
    // Ordered by pixel, so that the sum below is the same in every run.
    let mut acc: std::collections::BTreeMap<(i64, i64), Vector2<f64>> = std::collections::BTreeMap::new();
    for k in 0..n {
        let (p, q) = (pts[k], pts[(k + 1) % n]);
        let d = q - p;
        // Outward normal times length for a counter-clockwise (orient > 0) polygon.
        let nv = Vector2::new(d.y, -d.x) * orient;
        let m = p + d * 0.5;
        *acc.entry((m.x.round() as i64, m.y.round() as i64)).or_insert_with(Vector2::zeros) += nv;
    }
    let mut info = Matrix2::zeros();
    for v in acc.values() {
        info += v * v.transpose();
    }
    (info * (contrast / sigma).powi(2)).try_inverse()
}

/// Homography (pattern plane → ideal pixels) by normalised DLT from at
/// least 4 pairs; `None` when degenerate.
pub fn fit_homography(src: &[Vector2<f64>], dst: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    let n = src.len();
    if n < 4 || dst.len() != n {
        return None;
    }
    let norm = |pts: &[Vector2<f64>]| {
        let m = pts.iter().sum::<Vector2<f64>>() / pts.len() as f64;
        let s = pts.iter().map(|p| (p - m).norm()).sum::<f64>() / pts.len() as f64;
        let k = if s > 0.0 { std::f64::consts::SQRT_2 / s } else { 1.0 };
        Matrix3::new(k, 0.0, -k * m.x, 0.0, k, -k * m.y, 0.0, 0.0, 1.0)
    };
    let ts = norm(src);
    let td = norm(dst);
    // Normal equations of the 2n x 9 DLT system; smallest eigenvector.
    let mut ata = nalgebra::SMatrix::<f64, 9, 9>::zeros();
    for (s, d) in src.iter().zip(dst) {
        let a = ts * Vector3::new(s.x, s.y, 1.0);
        let b = td * Vector3::new(d.x, d.y, 1.0);
        let (x, y, u, v) = (a.x / a.z, a.y / a.z, b.x / b.z, b.y / b.z);
        let r1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r2 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        // r1 r1ᵀ + r2 r2ᵀ on the lower triangle (the products commute: the
        // upper is the same to the bit), without two 9x9 temporaries.
        for j in 0..9 {
            for i in j..9 {
                ata[(i, j)] += r1[i] * r1[j] + r2[i] * r2[j];
            }
        }
    }
    ata.fill_upper_triangle_with_lower_triangle();
    let h = smallest_eigenvector(&ata)?;
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let hm = td.try_inverse()? * hn * ts;
    let s = hm[(2, 2)];
    if !s.is_finite() || s.abs() < 1e-300 {
        return None;
    }
    Some(hm / s)
}

/// The unit eigenvector of a symmetric positive semi-definite 9x9 matrix
/// for its smallest eigenvalue (up to sign). By inverse iteration, a few
/// Cholesky solves: the DLT's smallest eigenvalue lies orders of magnitude
/// below the next, so each solve takes that ratio off the error (the full
/// eigen-decomposition was most of identification's arithmetic, a
/// hypothesis at a time). Where the two are close (a degenerate point set)
/// and the iteration does not settle, the eigen-decomposition decides.
fn smallest_eigenvector(a: &nalgebra::SMatrix<f64, 9, 9>) -> Option<nalgebra::SVector<f64, 9>> {
    if let Some(x) = inverse_iteration(a) {
        return Some(x);
    }
    let eig = a.symmetric_eigen();
    let (imin, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    Some(eig.eigenvectors.column(imin).into_owned())
}

/// [`smallest_eigenvector`]'s inverse iteration; `None` where it does not
/// settle to 1e-13 within 8 solves.
fn inverse_iteration(a: &nalgebra::SMatrix<f64, 9, 9>) -> Option<nalgebra::SVector<f64, 9>> {
    let scale = a.trace() / 9.0;
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    // The shift keeps the factorisation regular where the fit is exact
    // (smallest eigenvalue 0); it moves no eigenvector.
    let ch = (a + nalgebra::SMatrix::<f64, 9, 9>::identity() * (1e-12 * scale)).cholesky()?;
    // The identity homography between the normalised point sets, tilted
    // off every axis: near the answer in practice.
    let mut x = nalgebra::SVector::<f64, 9>::from_column_slice(&[1.0, 0.1, 0.1, 0.1, 1.0, 0.1, 0.1, 0.1, 1.0]).normalize();
    for _ in 0..8 {
        let mut y = ch.solve(&x);
        let n = y.norm();
        if !(n > 0.0 && n.is_finite()) {
            return None;
        }
        y /= n;
        if y.dot(&x) < 0.0 {
            y = -y;
        }
        let change = (y - x).norm();
        x = y;
        if change < 1e-13 {
            return Some(x);
        }
    }
    None
}

/// Applies a homography to a point.
pub fn apply_homography(h: &Matrix3<f64>, p: &Vector2<f64>) -> Option<Vector2<f64>> {
    let q = h * Vector3::new(p.x, p.y, 1.0);
    (q.z.abs() > 1e-12).then(|| Vector2::new(q.x / q.z, q.y / q.z))
}

/// Local linear map (2x2 Jacobian) of a homography at a point.
pub fn homography_jacobian(h: &Matrix3<f64>, p: &Vector2<f64>) -> Matrix2<f64> {
    let q = h * Vector3::new(p.x, p.y, 1.0);
    let w2 = q.z * q.z;
    Matrix2::new(
        (h[(0, 0)] * q.z - q.x * h[(2, 0)]) / w2,
        (h[(0, 1)] * q.z - q.x * h[(2, 1)]) / w2,
        (h[(1, 0)] * q.z - q.y * h[(2, 0)]) / w2,
        (h[(1, 1)] * q.z - q.y * h[(2, 1)]) / w2,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_kinematics::se3::pose_from_vectors;

    /// The DLT's normal matrix of a homography seen through `noise_px` of
    /// pixel noise on a 3x3 grid (a pseudo-random draw per `seed`).
    fn dlt_matrix(seed: u64, noise_px: f64) -> nalgebra::SMatrix<f64, 9, 9> {
        let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let mut rnd = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let h = Matrix3::new(900.0 + 200.0 * rnd(), 150.0 * rnd(), 640.0, 150.0 * rnd(), 900.0 + 200.0 * rnd(), 512.0, 0.3 * rnd(), 0.3 * rnd(), 1.0);
        let mut ata = nalgebra::SMatrix::<f64, 9, 9>::zeros();
        for i in 0..9 {
            let p = Vector2::new((i % 3) as f64 * 0.05 - 0.05, (i / 3) as f64 * 0.05 - 0.05);
            let q = apply_homography(&h, &p).expect("in front") + Vector2::new(rnd(), rnd()) * noise_px;
            let (x, y, u, v) = (p.x * 20.0, p.y * 20.0, (q.x - 640.0) / 60.0, (q.y - 512.0) / 60.0);
            let r1 = nalgebra::SVector::<f64, 9>::from_column_slice(&[-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u]);
            let r2 = nalgebra::SVector::<f64, 9>::from_column_slice(&[0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]);
            ata += r1 * r1.transpose() + r2 * r2.transpose();
        }
        ata
    }

    /// Against the eigen-decomposition, exact and noisy: the inverse
    /// iteration settles (no fallback) and gives its vector to 1e-10.
    /// Mutation: no shift (Cholesky of the exact fit's singular matrix)
    /// leaves the exact cases to the fallback: fails `settles`.
    #[test]
    fn inverse_iteration_gives_the_smallest_eigenvector() {
        for seed in 0..50 {
            for noise in [0.0, 0.05, 1.0] {
                let a = dlt_matrix(seed, noise);
                let x = inverse_iteration(&a);
                assert!(x.is_some(), "settles: seed {seed}, noise {noise}");
                let x = x.expect("checked");
                let eig = a.symmetric_eigen();
                let (imin, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).expect("nine");
                let e = eig.eigenvectors.column(imin).into_owned();
                let diff = (x - e).norm().min((x + e).norm());
                assert!(diff < 1e-10, "seed {seed}, noise {noise}: {diff:e}");
            }
        }
    }

    fn cam() -> Camera {
        Camera { width: 1280, height: 1024, fx: 2200.0, fy: 2190.0, cx: 641.3, cy: 509.8, distortion: [-0.1, 0.05, 0.001, -0.0005, 0.0] }
    }

    /// Mutations: the boundary tangent's sign flipped (`ey cos + ex sin`) puts
    /// the centroid at (−900, −4556) for (974, 624): fails; 8 boundary samples
    /// for 16 are 6.1e-7 px off the 16384-gon (bound 1e-8): fails (12 pass: the
    /// trapezoid rule converges that fast).
    #[test]
    fn disc_centroid_converges_and_differs_from_centre_under_tilt() {
        let c = cam();
        let pose = pose_from_vectors(Vector3::new(0.08, 0.05, 0.8), Vector3::new(0.6, 0.3, 0.1));
        let dot = Dot { x: 0.04, y: -0.02, r: 0.01 };
        let std = project_disc(&c, &pose, &dot).expect("std");
        // Against a 16384-gon (its own error is below 1e-9 px here), for
        // this tilted, distorted dot and a large one near the image corner.
        for (pose, dot) in [(pose, dot), (pose_from_vectors(Vector3::new(0.25, 0.2, 0.6), Vector3::new(-0.7, 0.5, 0.3)), Dot { x: 0.03, y: 0.02, r: 0.02 })] {
            let fine = project_disc_n(&c, &pose, &dot, 16384).expect("fine");
            let fast = project_disc(&c, &pose, &dot).expect("fast");
            assert!((fine.centroid - fast.centroid).norm() < 1e-8, "{} vs {}", fine.centroid, fast.centroid);
            assert!((fine.area - fast.area).abs() < 1e-9 * fine.area, "{} vs {}", fine.area, fast.area);
            assert!((fine.moments - fast.moments).norm() < 1e-8 * fine.moments.norm(), "{} vs {}", fine.moments, fast.moments);
        }
        // The perspective bias of a tilted 1 cm dot at 0.8 m is well above 0.01 px.
        assert!((std.centroid - std.center).norm() > 0.01);
        // Without tilt, dot on the axis: no bias.
        let front = pose_from_vectors(Vector3::new(0.0, 0.0, 0.8), Vector3::zeros());
        let c0 = Camera { distortion: [0.0; 5], cx: 0.0, cy: 0.0, ..c };
        let d0 = project_disc(&c0, &front, &Dot { x: 0.0, y: 0.0, r: 0.01 }).expect("front");
        assert!((d0.centroid - d0.center).norm() < 1e-9);
        let r_px = 0.01 / 0.8 * 2200.0;
        assert!((d0.moments[(0, 0)] - r_px * r_px / 4.0).abs() < 1e-3 * r_px * r_px);
    }

    /// Mutation: `q.y h₂₀` for `q.x h₂₀` in `homography_jacobian` fails the
    /// finite differences (1e-5).
    #[test]
    fn homography_recovers_a_projective_map() {
        let h = Matrix3::new(900.0, 30.0, 600.0, -20.0, 880.0, 500.0, 0.3, -0.2, 1.0);
        let src: Vec<Vector2<f64>> = (0..9).map(|i| Vector2::new((i % 3) as f64 * 0.05 - 0.05, (i / 3) as f64 * 0.05 - 0.05)).collect();
        let dst: Vec<Vector2<f64>> = src.iter().map(|p| apply_homography(&h, p).expect("finite")).collect();
        let f = fit_homography(&src, &dst).expect("fit");
        for (s, d) in src.iter().zip(&dst) {
            assert!((apply_homography(&f, s).expect("finite") - d).norm() < 1e-8);
        }
        let p = Vector2::new(0.01, 0.02);
        let e = 1e-7;
        let fd = (apply_homography(&h, &(p + Vector2::new(e, 0.0))).expect("a") - apply_homography(&h, &(p - Vector2::new(e, 0.0))).expect("b")) / (2.0 * e);
        assert!((fd - homography_jacobian(&h, &p).column(0)).norm() < 1e-5);
    }
}
