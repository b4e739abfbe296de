//! The pose of the pattern from identified dots: OpenCV IPPE (both planar
//! solutions), OpenCV's LM refinement, then a Gauss-Newton weighted by each
//! dot's noise covariance on the model of the projected discs' area
//! centroids (perspective-bias correction), and the covariance.

use jointfree_kinematics::se3::exp_twist;
use jointfree_scene::{Camera, Pattern, PosePerturbation};
use nalgebra::{Isometry3, Matrix2, Matrix6, Point2, Point3, Translation3, UnitQuaternion, Vector2, Vector3, Vector6};
use opencv::core::{Mat, Point2d, Point3d, TermCriteria, Vector};
use opencv::prelude::*;

use crate::geometry::project_disc;
use crate::VisionError;

/// Parameters of [`estimate_pose`].
#[derive(Debug, Clone, PartialEq)]
pub struct PoseParams {
    /// Correct the perspective bias (model area centroids, not centres).
    pub bias_correction: bool,
    /// Rounds of bias correction (each re-models the discs at the new pose).
    pub bias_rounds: usize,
    /// Gauss-Newton iterations per solve.
    pub max_iterations: usize,
    /// A dot whose residual exceeds this many px (and 8 σ) is dropped as an outlier.
    pub outlier_px: f64,
    /// The pose is rejected when the reprojection RMS exceeds this, px.
    pub max_rms_px: f64,
    /// Floor on each dot's centroid standard deviation, px (noise-free images).
    pub min_sigma_px: f64,
    /// Run OpenCV's solvePnPRefineLM before the weighted refinement. Off
    /// by default: the weighted Gauss-Newton that follows reaches the same
    /// minimum from IPPE's solution (the vision tests' figures within 5e-7
    /// of each other), and the refinement was a fifth of the pose's time.
    pub opencv_refine: bool,
    /// With a prior pose (tracking), start from it alone: no IPPE, no
    /// OpenCV refinement (the prior is in the right basin).
    pub trust_prior: bool,
}

impl Default for PoseParams {
    fn default() -> Self {
        Self { bias_correction: true, bias_rounds: 2, max_iterations: 20, outlier_px: 0.75, max_rms_px: 1.0, min_sigma_px: 1e-4, opencv_refine: false, trust_prior: true }
    }
}

/// One dot with its identity: the input of [`estimate_pose`] and, with the
/// fit's figures filled in, part of its output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentifiedDot {
    /// Index in `pattern.dots`.
    pub id: usize,
    /// Measured area centroid, distorted pixels.
    pub centroid: Point2<f64>,
    /// Its noise covariance, px².
    pub covariance: Matrix2<f64>,
    /// Measured area, px².
    pub area: f64,
    /// Perspective bias at the final pose (disc centroid - projected centre), px.
    pub bias: Vector2<f64>,
    /// Measured minus modelled centroid at the final pose, px.
    pub residual: Vector2<f64>,
    /// The edge width the centroid measured (see [`crate::RefinedDot::edge_extra_px`]).
    pub edge_extra_px: Option<f64>,
    /// The point-spread function its blurred-edge fit found or held.
    pub psf: Option<crate::FittedPsf>,
    /// Its background ring's plane, for the frame's brightness (the
    /// tracker holds it for the next frame).
    pub plate: Option<crate::PlateFit>,
}

impl IdentifiedDot {
    pub fn new(id: usize, centroid: Point2<f64>, covariance: Matrix2<f64>, area: f64) -> Self {
        Self { id, centroid, covariance, area, bias: Vector2::zeros(), residual: Vector2::zeros(), edge_extra_px: None, psf: None, plate: None }
    }
    /// The measured centroid with the perspective bias removed: where the
    /// dot's centre projects.
    pub fn corrected(&self) -> Point2<f64> {
        self.centroid - self.bias
    }
}

/// How the pose was reached.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseDiagnostics {
    /// Gauss-Newton iterations, all solves together.
    pub iterations: usize,
    pub bias_rounds: usize,
    /// The pose before the bias correction (centroids taken as centres).
    pub uncorrected: Isometry3<f64>,
    pub uncorrected_rms_px: f64,
    /// Weighted sum of squared residuals and its degrees of freedom.
    pub chi2: f64,
    pub dof: usize,
    /// The other planar (IPPE) solution's reprojection RMS, px, when it saw the right face.
    pub alternative_rms_px: Option<f64>,
    /// Dots dropped as outliers.
    pub outliers: Vec<usize>,
    /// Factor (>= 1) applied to the covariance from the measured residual.
    pub covariance_scale: f64,
}

/// The pattern's pose with its uncertainty.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseEstimate {
    pub camera_from_pattern: Isometry3<f64>,
    /// Covariance of the camera-frame error (δt, δθ) of `camera_from_pattern`,
    /// translation (m) first: the true pose is `(exp([δθ]×)·R, t + δt)`, the
    /// convention calibration and control take (see the crate's Conventions).
    pub covariance: Matrix6<f64>,
    /// The same uncertainty as OpenCV states it: the covariance of
    /// (tvec m, rvec rad) of `camera_from_pattern` (what `jointfree detect
    /// --json` writes).
    pub covariance_tvec_rvec: Matrix6<f64>,
    pub dots: Vec<IdentifiedDot>,
    /// RMS of the residuals, px.
    pub reprojection_rms_px: f64,
    /// Dots detected in the image (before identification).
    pub dots_found: usize,
    pub dots_identified: usize,
    pub mode: crate::PoseSource,
    pub diagnostics: PoseDiagnostics,
}

impl PoseEstimate {
    pub fn translation(&self) -> Vector3<f64> {
        self.camera_from_pattern.translation.vector
    }
    pub fn rotation_vector(&self) -> Vector3<f64> {
        self.camera_from_pattern.rotation.scaled_axis()
    }
}

fn to_iso(r: Vector3<f64>, t: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(r))
}

fn mat_vec3(m: &Mat) -> Result<Vector3<f64>, VisionError> {
    Ok(Vector3::new(*m.at::<f64>(0)?, *m.at::<f64>(1)?, *m.at::<f64>(2)?))
}

fn k_mat(camera: &Camera) -> Result<Mat, VisionError> {
    Ok(Mat::from_slice_2d(&[[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]])?)
}

/// Candidate poses from OpenCV IPPE on undistorted points (both solutions).
fn ippe(camera: &Camera, pattern: &Pattern, dots: &[IdentifiedDot]) -> Result<Vec<Isometry3<f64>>, VisionError> {
    let obj: Vector<Point3d> = dots.iter().map(|d| Point3d::new(pattern.dots[d.id].x, pattern.dots[d.id].y, 0.0)).collect();
    let img: Vector<Point2d> = dots
        .iter()
        .map(|d| {
            let u = camera.undistort_pixel(&d.centroid);
            Point2d::new(u.x, u.y)
        })
        .collect();
    let k = k_mat(camera)?;
    let dist = Mat::from_slice(&[0.0f64; 5])?.try_clone()?;
    let mut rvecs: Vector<Mat> = Vector::new();
    let mut tvecs: Vector<Mat> = Vector::new();
    let mut reproj = Mat::default();
    let n = opencv::calib3d::solve_pnp_generic(
        &obj,
        &img,
        &k,
        &dist,
        &mut rvecs,
        &mut tvecs,
        false,
        opencv::calib3d::SolvePnPMethod::SOLVEPNP_IPPE,
        &opencv::core::no_array(),
        &opencv::core::no_array(),
        &mut reproj,
    )?;
    let mut out = Vec::new();
    for i in 0..n.max(0) as usize {
        let r = mat_vec3(&rvecs.get(i)?)?;
        let t = mat_vec3(&tvecs.get(i)?)?;
        if r.iter().chain(t.iter()).all(|v| v.is_finite()) {
            out.push(to_iso(r, t));
        }
    }
    Ok(out)
}

fn opencv_refine(camera: &Camera, pattern: &Pattern, dots: &[IdentifiedDot], pose: &Isometry3<f64>) -> Result<Isometry3<f64>, VisionError> {
    let obj: Vector<Point3d> = dots.iter().map(|d| Point3d::new(pattern.dots[d.id].x, pattern.dots[d.id].y, 0.0)).collect();
    let img: Vector<Point2d> = dots.iter().map(|d| Point2d::new(d.centroid.x, d.centroid.y)).collect();
    let k = k_mat(camera)?;
    let dist = Mat::from_slice(&camera.distortion)?.try_clone()?;
    let r0 = pose.rotation.scaled_axis();
    let t0 = pose.translation.vector;
    let mut rvec = Mat::from_slice(&[r0.x, r0.y, r0.z])?.try_clone()?;
    let mut tvec = Mat::from_slice(&[t0.x, t0.y, t0.z])?.try_clone()?;
    let crit = TermCriteria::new(opencv::core::TermCriteria_COUNT + opencv::core::TermCriteria_EPS, 20, f64::EPSILON)?;
    opencv::calib3d::solve_pnp_refine_lm(&obj, &img, &k, &dist, &mut rvec, &mut tvec, crit)?;
    // OpenCV returns a row or column vector; read it flat.
    let r = Vector3::new(*rvec.at::<f64>(0)?, *rvec.at::<f64>(1)?, *rvec.at::<f64>(2)?);
    let t = Vector3::new(*tvec.at::<f64>(0)?, *tvec.at::<f64>(1)?, *tvec.at::<f64>(2)?);
    Ok(to_iso(r, t))
}

struct Fit {
    pose: Isometry3<f64>,
    chi2: f64,
    h: Matrix6<f64>,
    iterations: usize,
}

fn weights(dots: &[IdentifiedDot], min_sigma: f64) -> Vec<Matrix2<f64>> {
    dots.iter()
        .map(|d| {
            // The cost sees only the symmetric part: a weight that is not
            // symmetric gives Gauss-Newton steps that are not the cost's.
            let c = (d.covariance + d.covariance.transpose()) * 0.5 + Matrix2::identity() * (min_sigma * min_sigma);
            c.try_inverse().unwrap_or_else(|| Matrix2::identity() / (min_sigma * min_sigma))
        })
        .collect()
}

/// Weighted Gauss-Newton (with LM damping) of `centroid_i ≈ project(T P_i) + bias_i`.
fn gauss_newton(camera: &Camera, pattern: &Pattern, dots: &[IdentifiedDot], w: &[Matrix2<f64>], bias: &[Vector2<f64>], start: &Isometry3<f64>, max_it: usize) -> Option<Fit> {
    let eval = |pose: &Isometry3<f64>, want_h: bool| -> Option<(f64, Matrix6<f64>, Vector6<f64>)> {
        let mut chi2 = 0.0;
        let mut h = Matrix6::zeros();
        let mut g = Vector6::zeros();
        for (i, d) in dots.iter().enumerate() {
            let dot = &pattern.dots[d.id];
            let (px, j) = camera.project_with_pose_jacobian(pose, &Point3::new(dot.x, dot.y, 0.0), PosePerturbation::Left)?;
            let r = d.centroid - (px + bias[i]);
            let r = Vector2::new(r.x, r.y);
            chi2 += (r.transpose() * w[i] * r)[0];
            if want_h {
                let jtw = j.transpose() * w[i];
                h += jtw * j;
                g += jtw * r;
            }
        }
        Some((chi2, h, g))
    };
    let mut pose = *start;
    let (mut chi2, mut h, mut g) = eval(&pose, true)?;
    let mut lambda = 1e-6;
    let mut it = 0;
    while it < max_it {
        it += 1;
        let mut a = h;
        for k in 0..6 {
            a[(k, k)] += lambda * h[(k, k)].max(1e-12);
        }
        let Some(delta) = a.cholesky().map(|c| c.solve(&g)) else {
            lambda *= 10.0;
            continue;
        };
        // Converged: what the step could still gain (δᵀg) is at the
        // rounding of χ². Without this test a converged fit spent its
        // remaining iterations raising λ on rounding-noise rejections.
        if delta.dot(&g) <= 1e-12 * chi2 || delta.norm() < 1e-13 {
            break;
        }
        let cand = exp_twist(&delta) * pose;
        match eval(&cand, true) {
            Some((c2, h2, g2)) if c2 <= chi2 => {
                let small = delta.norm() < 1e-13 || (chi2 - c2) <= 1e-14 * chi2.max(1e-300);
                pose = cand;
                chi2 = c2;
                h = h2;
                g = g2;
                lambda = (lambda * 0.1).max(1e-12);
                if small {
                    break;
                }
            }
            _ => {
                lambda *= 10.0;
                if lambda > 1e8 {
                    break;
                }
            }
        }
    }
    Some(Fit { pose, chi2, h, iterations: it })
}

fn rms_px(camera: &Camera, pattern: &Pattern, dots: &[IdentifiedDot], bias: &[Vector2<f64>], pose: &Isometry3<f64>) -> f64 {
    let mut s = 0.0;
    for (i, d) in dots.iter().enumerate() {
        let dot = &pattern.dots[d.id];
        let p = camera.project(&(pose * Point3::new(dot.x, dot.y, 0.0)));
        s += match p {
            Some(p) => (d.centroid - (p + bias[i])).norm_squared(),
            None => 1e12,
        };
    }
    (s / dots.len().max(1) as f64).sqrt()
}

fn biases(camera: &Camera, pattern: &Pattern, dots: &[IdentifiedDot], pose: &Isometry3<f64>) -> Vec<Vector2<f64>> {
    dots.iter()
        .map(|d| match project_disc(camera, pose, &pattern.dots[d.id]) {
            Some(p) => p.centroid - p.center,
            None => Vector2::zeros(),
        })
        .collect()
}

/// A rotation vector equivalent to `r`, the one closest to `reference`
/// (rotation vectors flip at θ = π).
pub(crate) fn unwrap_rotvec(r: Vector3<f64>, reference: &Vector3<f64>) -> Vector3<f64> {
    let th = r.norm();
    if th < 1e-12 {
        return r;
    }
    let alt = r * (1.0 - 2.0 * std::f64::consts::PI / th);
    if (alt - reference).norm() < (r - reference).norm() {
        alt
    } else {
        r
    }
}

/// d(t, r)/dδ for the left perturbation exp(δ)·T, by central differences.
pub(crate) fn perturbation_to_vectors(pose: &Isometry3<f64>) -> Matrix6<f64> {
    let r0 = pose.rotation.scaled_axis();
    let h = 1e-7;
    let mut g = Matrix6::zeros();
    for k in 0..6 {
        let mut d = Vector6::zeros();
        d[k] = h;
        let p = exp_twist(&d) * pose;
        let m = exp_twist(&(-d)) * pose;
        let dt = (p.translation.vector - m.translation.vector) / (2.0 * h);
        let dr = (unwrap_rotvec(p.rotation.scaled_axis(), &r0) - unwrap_rotvec(m.rotation.scaled_axis(), &r0)) / (2.0 * h);
        for j in 0..3 {
            g[(j, k)] = dt[j];
            g[(j + 3, k)] = dr[j];
        }
    }
    g
}

/// The pose of the pattern from identified dots (at least [`crate::MIN_DOTS`]).
/// `prior` (the previous pose, when tracking) joins the candidates and
/// settles the planar ambiguity when both solutions fit.
pub fn estimate_pose(dots: &[IdentifiedDot], camera: &Camera, pattern: &Pattern, prior: Option<&Isometry3<f64>>, params: &PoseParams) -> Result<PoseEstimate, VisionError> {
    let needed = crate::MIN_DOTS;
    if dots.len() < needed {
        return Err(VisionError::TooFewIdentified { identified: dots.len(), needed, found: dots.len() });
    }
    if let Some(d) = dots.iter().find(|d| d.id >= pattern.dots.len()) {
        return Err(VisionError::InvalidPattern { key: format!("dots[{}]", d.id), reason: format!("identified dot id beyond the pattern's {} dots", pattern.dots.len()) });
    }
    let face = pattern.viewed_from;
    let mut dots: Vec<IdentifiedDot> = dots.to_vec();
    let mut outliers = Vec::new();
    let mut total_it = 0;
    // Candidates: both IPPE solutions and the prior.
    let fast = params.trust_prior && prior.is_some();
    let mut cands = if fast { Vec::new() } else { ippe(camera, pattern, &dots)? };
    if let Some(p) = prior {
        cands.push(*p);
    }
    let mut w = weights(&dots, params.min_sigma_px);
    let zero: Vec<Vector2<f64>> = vec![Vector2::zeros(); dots.len()];
    let mut scored: Vec<(f64, Isometry3<f64>)> = Vec::new();
    for c in &cands {
        if !face.seen_from(c) {
            continue;
        }
        if let Some(f) = gauss_newton(camera, pattern, &dots, &w, &zero, c, params.max_iterations) {
            total_it += f.iterations;
            if face.seen_from(&f.pose) && f.chi2.is_finite() {
                scored.push((rms_px(camera, pattern, &dots, &zero, &f.pose), f.pose));
            }
        }
    }
    if scored.is_empty() {
        return Err(VisionError::WrongFace);
    }
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Distinct solutions (not the same one reached twice).
    let best_pose = scored[0].1;
    let alternative_rms_px = scored.iter().skip(1).find(|(_, p)| jointfree_kinematics::se3::pose_distance(p, &best_pose).1 > 1e-3).map(|s| s.0);
    let mut pose = best_pose;
    if let (Some(p), Some(alt)) = (prior, alternative_rms_px) {
        // Both planar solutions fit: the one nearer the previous pose wins.
        if alt < 1.5 * scored[0].0 {
            let near = scored.iter().min_by(|a, b| {
                jointfree_kinematics::se3::pose_distance(&a.1, p).1.total_cmp(&jointfree_kinematics::se3::pose_distance(&b.1, p).1)
            });
            if let Some(n) = near {
                pose = n.1;
            }
        }
    }
    if params.opencv_refine && !fast {
        if let Ok(p) = opencv_refine(camera, pattern, &dots, &pose) {
            if face.seen_from(&p) && rms_px(camera, pattern, &dots, &zero, &p) <= rms_px(camera, pattern, &dots, &zero, &pose) * 1.0001 {
                pose = p;
            }
        }
    }
    // Plain weighted fit, dropping outliers one at a time.
    let mut fit;
    loop {
        let zero: Vec<Vector2<f64>> = vec![Vector2::zeros(); dots.len()];
        fit = gauss_newton(camera, pattern, &dots, &w, &zero, &pose, params.max_iterations)
            .ok_or_else(|| VisionError::NoConvergence { reason: "a dot went behind the camera".into() })?;
        total_it += fit.iterations;
        pose = fit.pose;
        if dots.len() <= needed {
            break;
        }
        let b = if params.bias_correction { biases(camera, pattern, &dots, &pose) } else { zero.clone() };
        let worst = dots
            .iter()
            .enumerate()
            .filter_map(|(i, d)| {
                let dot = &pattern.dots[d.id];
                let p = camera.project(&(pose * Point3::new(dot.x, dot.y, 0.0)))?;
                let e = (d.centroid - (p + b[i])).norm();
                let sigma = d.covariance.trace().sqrt();
                (e > params.outlier_px.max(8.0 * sigma)).then_some((i, e))
            })
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match worst {
            Some((i, _)) => {
                outliers.push(dots[i].id);
                dots.remove(i);
                w.remove(i);
            }
            None => break,
        }
    }
    let zero: Vec<Vector2<f64>> = vec![Vector2::zeros(); dots.len()];
    let uncorrected = pose;
    let uncorrected_rms_px = rms_px(camera, pattern, &dots, &zero, &pose);
    let mut bias = zero.clone();
    let mut rounds = 0;
    if params.bias_correction {
        for _ in 0..params.bias_rounds {
            bias = biases(camera, pattern, &dots, &pose);
            fit = gauss_newton(camera, pattern, &dots, &w, &bias, &pose, params.max_iterations)
                .ok_or_else(|| VisionError::NoConvergence { reason: "a dot went behind the camera".into() })?;
            total_it += fit.iterations;
            pose = fit.pose;
            rounds += 1;
        }
        bias = biases(camera, pattern, &dots, &pose);
    }
    if !face.seen_from(&pose) {
        return Err(VisionError::WrongFace);
    }
    let rms = rms_px(camera, pattern, &dots, &bias, &pose);
    // Written so that a NaN RMS is rejected too.
    if rms.is_nan() || rms > params.max_rms_px {
        return Err(VisionError::PoseRejected { rms_px: rms, limit_px: params.max_rms_px });
    }
    let dof = 2 * dots.len() - 6;
    let scale = if dof > 0 { (fit.chi2 / dof as f64).max(1.0) } else { 1.0 };
    let cov_delta = fit.h.try_inverse().ok_or_else(|| VisionError::NoConvergence { reason: "singular normal matrix".into() })?;
    let g = perturbation_to_vectors(&pose);
    let covariance_tvec_rvec = g * cov_delta * g.transpose() * scale;
    let covariance = jointfree_kinematics::se3::covariance_from_rvec(&pose.rotation.scaled_axis(), &covariance_tvec_rvec);
    for (i, d) in dots.iter_mut().enumerate() {
        let dot = &pattern.dots[d.id];
        d.bias = bias[i];
        if let Some(p) = camera.project(&(pose * Point3::new(dot.x, dot.y, 0.0))) {
            d.residual = d.centroid - (p + bias[i]);
        }
    }
    let n = dots.len();
    Ok(PoseEstimate {
        camera_from_pattern: pose,
        covariance,
        covariance_tvec_rvec,
        dots,
        reprojection_rms_px: rms,
        dots_found: n,
        dots_identified: n,
        mode: crate::PoseSource::Detection,
        diagnostics: PoseDiagnostics {
            iterations: total_it,
            bias_rounds: rounds,
            uncorrected,
            uncorrected_rms_px,
            chi2: fit.chi2,
            dof,
            alternative_rms_px,
            outliers,
            covariance_scale: scale,
        },
    })
}

/// The Cramér-Rao bound of the pose (covariance of (t, r)) for dots with
/// the given centroid covariances: the inverse of the Fisher information
/// ([`Camera::pose_information`]) carried to (t, r). `None` when the
/// information is singular (the dots do not fix the pose) or undefined.
pub fn pose_information_bound(camera: &Camera, pattern: &Pattern, pose: &Isometry3<f64>, dots: &[(usize, Matrix2<f64>)]) -> Option<Matrix6<f64>> {
    let h = camera.pose_information(pattern, pose, dots, PosePerturbation::Left)?;
    let g = perturbation_to_vectors(pose);
    Some(g * jointfree_scene::invert_information(&h)? * g.transpose())
}
