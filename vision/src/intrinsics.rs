//! The camera's intrinsics and distortion from many views of the planar dot
//! pattern: a bundle adjustment over the camera (fx fy cx cy k1 k2 p1 p2 k3,
//! OpenCV's model) and every view's pose, whose residual is each measured
//! centroid minus the modelled area centroid of the projected, distorted
//! disc ([`project_disc`]). The perspective bias of a disc's centroid is in
//! the model, so it does not leak into the intrinsics (it does when circle
//! centres are taken as projected points, as OpenCV's `calibrateCamera` does).
//!
//! # Frames and units
//! - Poses are `camera_from_pattern` (pattern dots in its z = 0 plane), as
//!   [`crate::estimate_pose`] gives them; a pose step is the left
//!   perturbation `exp(δ)·T`, δ = (δt m, δθ rad) ([`PosePerturbation::Left`]).
//! - Pixels follow OpenCV ((0, 0) the centre of the top-left pixel);
//!   centroids are measured, distorted pixels; covariances px².
//! - Intrinsics in the order of [`INTRINSIC_NAMES`]: fx fy cx cy in px,
//!   k1 k2 p1 p2 k3 unitless (OpenCV's distortion order).
//!
//! # What it takes and gives
//! [`estimate_intrinsics`] takes, per view, the identified dots (centroid,
//! covariance, pattern id) and a starting pose, the pattern, a starting
//! camera (a rough guess: 5 % off in focal length with zero distortion
//! converges) and which intrinsics are held fixed; it gives the camera, its
//! 1σ, the refined poses, the residual RMS per view and overall, and the
//! condition number of the intrinsics' information. It refuses, saying why:
//! too few usable views, views that do not separate the intrinsics (too
//! little tilt: the focal length trades with the distance), and a fit that
//! does not converge or keeps large residuals (a guess too far off).
//!
//! [`estimate_jointly`] is the same with further residuals per view over
//! parameters of their own ([`ViewConstraints`]: the robot's joint-limit
//! constraints, for `jointfree calibrate --camera estimate`), in one
//! problem: they enter the Schur complement beside the intrinsics.
//!
//! # Solver and uncertainty
//! Levenberg-Marquardt on the Gauss-Newton normal equations, the poses
//! eliminated by the Schur complement (9 + 6 N unknowns; a 9x9 system per
//! step, 9 + extra with constraints, Jacobi-scaled before Cholesky). Each dot's Jacobian is the analytic one of its projected centre
//! plus central differences of the (small, smooth) perspective bias
//! `centroid - centre`. The 1σ are the square roots of the diagonal of the
//! inverse (Cholesky) of the intrinsics' information with the poses
//! eliminated (so it carries the poses' uncertainty), scaled by χ²/dof at
//! the optimum: vision's centroid covariances set the relative weights, the
//! residuals their overall scale, up or down.

use jointfree_kinematics::se3::exp_twist;
use jointfree_scene::{Camera, Pattern, PosePerturbation};
use std::ops::{AddAssign, SubAssign};

use nalgebra::{DMatrix, DVector, Isometry3, Matrix2, Matrix6, Point2, Point3, SMatrix, SVector, Vector2, Vector6};

use crate::geometry::project_disc;
use crate::{IdentifiedDot, VisionError};

/// The estimated camera parameters, in the order of every array here.
pub const INTRINSIC_NAMES: [&str; 9] = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];

/// The fewest dots a view needs to take part (6 pose unknowns; fewer dots
/// add almost nothing on the intrinsics).
pub const MIN_VIEW_DOTS: usize = 6;

type Mat2x9 = SMatrix<f64, 2, 9>;
type Mat9 = SMatrix<f64, 9, 9>;
type Mat9x6 = SMatrix<f64, 9, 6>;
type Vec9 = SVector<f64, 9>;

/// One view of the pattern: its identified dots and a starting pose.
#[derive(Debug, Clone, PartialEq)]
pub struct IntrinsicsView {
    pub dots: Vec<IdentifiedDot>,
    /// Starting `camera_from_pattern` (vision's, through the starting camera).
    pub camera_from_pattern: Isometry3<f64>,
}

/// Parameters of [`estimate_intrinsics`].
#[derive(Debug, Clone, PartialEq)]
pub struct IntrinsicsParams {
    /// Which of [`INTRINSIC_NAMES`] are held at the starting camera's value.
    pub fixed: [bool; 9],
    /// The fewest usable views (at least [`MIN_VIEW_DOTS`] dots each).
    pub min_images: usize,
    pub max_iterations: usize,
    /// The largest condition number of the intrinsics' information (poses
    /// eliminated, scaled to a unit diagonal) that is accepted. It grows as
    /// 1/tilt² as the views turn fronto-parallel (30 views of a 3x3 grid at
    /// 1 m: 8e2 with tilts up to 26° per axis, 9e3 at 11°, 5e5 at 3.4°, 6e6
    /// at 1.7°, where σ(fx) is 4 % and fx 100 px off): 1e6 refuses views
    /// tilted by less than about 2.5°.
    pub max_condition: f64,
    /// The fit is refused when its residual RMS exceeds this, px.
    pub max_rms_px: f64,
    /// Floor on each centroid's standard deviation, px (noise-free images).
    pub min_sigma_px: f64,
}

impl Default for IntrinsicsParams {
    fn default() -> Self {
        Self { fixed: [false; 9], min_images: 8, max_iterations: 100, max_condition: 1e6, max_rms_px: 0.5, min_sigma_px: 1e-3 }
    }
}

/// The estimated camera and how well it is known.
#[derive(Debug, Clone, PartialEq)]
pub struct IntrinsicsEstimate {
    pub camera: Camera,
    /// 1σ of each of [`INTRINSIC_NAMES`] (0 where fixed).
    pub sigma: [f64; 9],
    /// Their covariance (rows and columns of fixed ones zero).
    pub covariance: Mat9,
    /// The refined `camera_from_pattern` of every view, in the input's order.
    pub poses: Vec<Isometry3<f64>>,
    /// Residual RMS of each view, px (|measured − modelled centroid|).
    pub image_rms_px: Vec<f64>,
    pub rms_px: f64,
    /// Weighted sum of squared residuals and its degrees of freedom.
    pub chi2: f64,
    pub dof: usize,
    /// sqrt(χ²/dof): the factor applied to the 1σ from the information.
    pub sigma_scale: f64,
    /// Condition number of the intrinsics' information at the optimum
    /// (poses eliminated, free parameters scaled to a unit diagonal).
    pub condition_number: f64,
    /// The least determined combination of the free parameters (its
    /// components over 0.25, largest first).
    pub weakest: Vec<(&'static str, f64)>,
    pub iterations: usize,
}

/// The 9 parameters of a camera, in the order of [`INTRINSIC_NAMES`].
pub fn intrinsics_of(camera: &Camera) -> [f64; 9] {
    let [k1, k2, p1, p2, k3] = camera.distortion;
    [camera.fx, camera.fy, camera.cx, camera.cy, k1, k2, p1, p2, k3]
}

/// A camera with the size of `camera` and the parameters `p`.
pub fn camera_with(camera: &Camera, p: &[f64; 9]) -> Camera {
    Camera { fx: p[0], fy: p[1], cx: p[2], cy: p[3], distortion: [p[4], p[5], p[6], p[7], p[8]], ..*camera }
}

/// Central-difference steps of the bias by each parameter: small against
/// the parameters' scale, large against rounding of a 0.1 px bias.
const BIAS_STEP: [f64; 9] = [1e-2, 1e-2, 1e-2, 1e-2, 1e-5, 1e-5, 1e-6, 1e-6, 1e-5];
const BIAS_POSE_STEP: f64 = 1e-6;

fn bias(camera: &Camera, pose: &Isometry3<f64>, dot: &jointfree_scene::Dot) -> Option<Vector2<f64>> {
    project_disc(camera, pose, dot).map(|d| d.centroid - d.center)
}

/// The modelled centroid of `dot` at `pose` through `camera`, and its
/// Jacobians by the 9 intrinsics and by the pose's left perturbation.
/// `None` when the disc is (partly) behind the camera.
pub fn centroid_jacobian(camera: &Camera, pose: &Isometry3<f64>, dot: &jointfree_scene::Dot) -> Option<(Point2<f64>, Mat2x9, SMatrix<f64, 2, 6>)> {
    let disc = project_disc(camera, pose, dot)?;
    let p = Point3::new(dot.x, dot.y, 0.0);
    let (_, mut jp) = camera.project_with_pose_jacobian(pose, &p, PosePerturbation::Left)?;
    let pc = pose * p;
    let (x, y) = (pc.x / pc.z, pc.y / pc.z);
    let r2 = x * x + y * y;
    let d = camera.distort(Vector2::new(x, y));
    // u = fx·xd + cx, v = fy·yd + cy, (xd, yd) OpenCV's distortion of (x, y).
    let mut jc = Mat2x9::zeros();
    jc[(0, 0)] = d.x;
    jc[(1, 1)] = d.y;
    jc[(0, 2)] = 1.0;
    jc[(1, 3)] = 1.0;
    for (col, pow) in [(4, r2), (5, r2 * r2), (8, r2 * r2 * r2)] {
        jc[(0, col)] = camera.fx * x * pow;
        jc[(1, col)] = camera.fy * y * pow;
    }
    jc[(0, 6)] = camera.fx * 2.0 * x * y;
    jc[(1, 6)] = camera.fy * (r2 + 2.0 * y * y);
    jc[(0, 7)] = camera.fx * (r2 + 2.0 * x * x);
    jc[(1, 7)] = camera.fy * 2.0 * x * y;
    // The perspective bias's own dependence, by central differences.
    let base = intrinsics_of(camera);
    for k in 0..9 {
        let (mut a, mut b) = (base, base);
        a[k] += BIAS_STEP[k];
        b[k] -= BIAS_STEP[k];
        let db = (bias(&camera_with(camera, &a), pose, dot)? - bias(&camera_with(camera, &b), pose, dot)?) / (2.0 * BIAS_STEP[k]);
        jc[(0, k)] += db.x;
        jc[(1, k)] += db.y;
    }
    for k in 0..6 {
        let mut t = Vector6::zeros();
        t[k] = BIAS_POSE_STEP;
        let db = (bias(camera, &(exp_twist(&t) * pose), dot)? - bias(camera, &(exp_twist(&(-t)) * pose), dot)?) / (2.0 * BIAS_POSE_STEP);
        jp[(0, k)] += db.x;
        jp[(1, k)] += db.y;
    }
    Some((disc.centroid, jc, jp))
}

/// Further residuals of a view that tie its pose to parameters of their
/// own (the joint-limit constraints of the robot, for calibrating camera
/// and robot in one problem): each view's residuals `e` (whitened: unit
/// variance each), with de/dδ (rows x 6, the pose's left perturbation) and
/// de/d(extra) (rows x `len()`). `None` when they cannot be formed.
pub trait ViewConstraints {
    /// How many extra parameters.
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn residuals(&self, view: usize, camera_from_pattern: &Isometry3<f64>, extra: &[f64]) -> Option<(DVector<f64>, DMatrix<f64>, DMatrix<f64>)>;
}

/// The extra parameters of [`estimate_jointly`] at the optimum.
#[derive(Debug, Clone, PartialEq)]
pub struct JointExtra {
    pub values: Vec<f64>,
    /// Their covariance (with the intrinsics and poses eliminated), scaled
    /// like the intrinsics' by χ²/dof.
    pub covariance: DMatrix<f64>,
    /// χ² of the constraints' residuals alone, and their number.
    pub chi2: f64,
    pub count: usize,
}

/// One view's share of the normal equations, over the n = 9 + extra
/// global parameters and the view's 6 pose parameters.
struct Blocks {
    hcc: DMatrix<f64>,
    hcp: DMatrix<f64>,
    hpp: Matrix6<f64>,
    gc: DVector<f64>,
    gp: Vector6<f64>,
}

struct Eval {
    chi2: f64,
    chi2_extra: f64,
    sq: Vec<(f64, usize)>,
    blocks: Vec<Blocks>,
}

fn weight(d: &IdentifiedDot, min_sigma: f64) -> Matrix2<f64> {
    // The cost sees only the symmetric part of a covariance.
    let c = (d.covariance + d.covariance.transpose()) * 0.5 + Matrix2::identity() * (min_sigma * min_sigma);
    c.try_inverse().unwrap_or_else(|| Matrix2::identity() / (min_sigma * min_sigma))
}

struct Problem<'a> {
    pattern: &'a Pattern,
    views: &'a [IntrinsicsView],
    w: Vec<Vec<Matrix2<f64>>>,
    constraints: Option<&'a dyn ViewConstraints>,
    n: usize,
}

impl Problem<'_> {
    /// χ², per-view (Σ|r|², n) and, with `jac`, the normal equations' blocks.
    fn evaluate(&self, camera: &Camera, extra: &[f64], poses: &[Isometry3<f64>], jac: bool) -> Option<Eval> {
        let n = self.n;
        let (mut chi2, mut chi2_extra) = (0.0, 0.0);
        let mut sq = Vec::with_capacity(self.views.len());
        let mut blocks = Vec::with_capacity(if jac { self.views.len() } else { 0 });
        for (i, ((v, pose), wv)) in self.views.iter().zip(poses).zip(&self.w).enumerate() {
            let (mut hcc, mut hcp, mut hpp, mut gc, mut gp) = (Mat9::zeros(), Mat9x6::zeros(), Matrix6::zeros(), Vec9::zeros(), Vector6::zeros());
            let mut s = 0.0;
            for (d, wd) in v.dots.iter().zip(wv) {
                let dot = &self.pattern.dots[d.id];
                let (r, jc, jp) = if jac {
                    let (c, jc, jp) = centroid_jacobian(camera, pose, dot)?;
                    (d.centroid - c, jc, jp)
                } else {
                    (d.centroid - project_disc(camera, pose, dot)?.centroid, Mat2x9::zeros(), SMatrix::<f64, 2, 6>::zeros())
                };
                if !(r.x.is_finite() && r.y.is_finite()) {
                    return None;
                }
                chi2 += (r.transpose() * wd * r)[0];
                s += r.norm_squared();
                if jac {
                    let jcw = jc.transpose() * wd;
                    let jpw = jp.transpose() * wd;
                    hcc += jcw * jc;
                    hcp += jcw * jp;
                    hpp += jpw * jp;
                    gc += jcw * r;
                    gp += jpw * r;
                }
            }
            sq.push((s, v.dots.len()));
            let mut b = Blocks { hcc: DMatrix::zeros(n, n), hcp: DMatrix::zeros(n, 6), hpp, gc: DVector::zeros(n), gp };
            if jac {
                b.hcc.view_mut((0, 0), (9, 9)).copy_from(&hcc);
                b.hcp.view_mut((0, 0), (9, 6)).copy_from(&hcp);
                b.gc.rows_mut(0, 9).copy_from(&gc);
            }
            if let Some(c) = self.constraints {
                let (e, jp, jx) = c.residuals(i, pose, extra)?;
                if e.iter().any(|x| !x.is_finite()) {
                    return None;
                }
                chi2_extra += e.norm_squared();
                if jac && !e.is_empty() {
                    // Residual e = model - 0: the step solves H δ = -Jᵀe.
                    let m = n - 9;
                    let jxt = jx.transpose();
                    b.hcc.view_mut((9, 9), (m, m)).add_assign(&(&jxt * &jx));
                    b.hcp.view_mut((9, 0), (m, 6)).add_assign(&(&jxt * &jp));
                    b.gc.rows_mut(9, m).sub_assign(&(&jxt * &e));
                    let jpt = jp.transpose();
                    b.hpp += nalgebra::Matrix6::from_iterator((&jpt * &jp).iter().copied());
                    b.gp -= Vector6::from_iterator((&jpt * &e).iter().copied());
                }
            }
            if jac {
                blocks.push(b);
            }
        }
        Some(Eval { chi2: chi2 + chi2_extra, chi2_extra, sq, blocks })
    }
}

/// The reduced matrix, its right-hand side, and each view's H_pp⁻¹.
type Reduced = (DMatrix<f64>, DVector<f64>, Vec<Matrix6<f64>>);

/// The reduced (poses eliminated) system over the free global parameters,
/// with Marquardt damping `lambda`. `None` when a view's pose block is
/// singular.
fn reduce(blocks: &[Blocks], free: &[usize], lambda: f64) -> Option<Reduced> {
    let m = free.len();
    let n = blocks.first().map(|b| b.gc.len()).unwrap_or(9);
    let mut s = DMatrix::<f64>::zeros(m, m);
    let mut rhs = DVector::<f64>::zeros(m);
    let mut hcc = DMatrix::<f64>::zeros(n, n);
    let mut gc = DVector::<f64>::zeros(n);
    let mut inv = Vec::with_capacity(blocks.len());
    let mut reduced_cc = DMatrix::<f64>::zeros(n, n);
    let mut reduced_g = DVector::<f64>::zeros(n);
    for b in blocks {
        hcc += &b.hcc;
        gc += &b.gc;
        let mut hpp = b.hpp;
        for k in 0..6 {
            hpp[(k, k)] += lambda * b.hpp[(k, k)].max(1e-12);
        }
        let hi = hpp.cholesky()?.inverse();
        let hid = DMatrix::from_iterator(6, 6, hi.iter().copied());
        let t = &b.hcp * &hid;
        reduced_cc += &t * b.hcp.transpose();
        reduced_g += &t * DVector::from_iterator(6, b.gp.iter().copied());
        inv.push(hi);
    }
    for (a, &i) in free.iter().enumerate() {
        rhs[a] = gc[i] - reduced_g[i];
        for (c, &j) in free.iter().enumerate() {
            s[(a, c)] = hcc[(i, j)] - reduced_cc[(i, j)];
        }
        s[(a, a)] += lambda * hcc[(i, i)].max(1e-300);
    }
    Some((s, rhs, inv))
}

/// Jacobi scaling of `s` (to a unit diagonal): the scale factors. The
/// global parameters' units differ by many orders (px, unitless, metres),
/// and Cholesky is run on the scaled matrix.
fn jacobi(s: &DMatrix<f64>) -> DVector<f64> {
    DVector::from_iterator(s.nrows(), (0..s.nrows()).map(|k| 1.0 / s[(k, k)].max(1e-300).sqrt()))
}

/// `s⁻¹ rhs` through the scaled Cholesky factor; `None` when not positive definite.
fn solve_scaled(s: &DMatrix<f64>, rhs: &DVector<f64>) -> Option<DVector<f64>> {
    let d = jacobi(s);
    let scaled = DMatrix::from_fn(s.nrows(), s.ncols(), |i, j| s[(i, j)] * d[i] * d[j]);
    let y = scaled.cholesky()?.solve(&rhs.component_mul(&d));
    Some(y.component_mul(&d))
}

/// `s⁻¹` through the scaled Cholesky factor.
fn inverse_scaled(s: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let d = jacobi(s);
    let scaled = DMatrix::from_fn(s.nrows(), s.ncols(), |i, j| s[(i, j)] * d[i] * d[j]);
    let inv = scaled.cholesky()?.inverse();
    Some(DMatrix::from_fn(s.nrows(), s.ncols(), |i, j| inv[(i, j)] * d[i] * d[j]))
}

/// Condition number of `s` scaled to a unit diagonal, and its weakest
/// direction's eigenvector.
fn scaled_condition(s: &DMatrix<f64>) -> (f64, DVector<f64>) {
    let m = s.nrows();
    let d = jacobi(s);
    let scaled = DMatrix::from_fn(m, m, |i, j| s[(i, j)] * d[i] * d[j]);
    let e = scaled.symmetric_eigen();
    let (imin, lo) = e.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).map(|(i, v)| (i, *v)).unwrap_or((0, 0.0));
    let hi = e.eigenvalues.iter().fold(0.0f64, |a, &b| a.max(b));
    let cond = if lo > 0.0 && hi.is_finite() { hi / lo } else { f64::INFINITY };
    (cond, e.eigenvectors.column(imin).into_owned())
}

/// The intrinsics' own information (extra parameters eliminated too): the
/// block of the free intrinsics (the first `k` of `free`) after a second
/// Schur complement. With no extra parameters, `s` itself.
fn intrinsics_information(s: &DMatrix<f64>, k: usize) -> Option<DMatrix<f64>> {
    let m = s.nrows();
    if m == k {
        return Some(s.clone());
    }
    let see = s.view((k, k), (m - k, m - k)).into_owned();
    let sce = s.view((0, k), (k, m - k)).into_owned();
    let inv = inverse_scaled(&see)?;
    Some(s.view((0, 0), (k, k)).into_owned() - &sce * inv * sce.transpose())
}

fn weakest_names(free: &[usize], v: &DVector<f64>) -> Vec<(&'static str, f64)> {
    let mut w: Vec<(&'static str, f64)> = free.iter().zip(v.iter()).filter(|(_, c)| c.abs() > 0.25).map(|(&i, &c)| (INTRINSIC_NAMES[i], c)).collect();
    w.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
    w
}

fn degenerate(cond: f64, limit: f64, free: &[usize], v: &DVector<f64>, views: usize) -> VisionError {
    let weakest = weakest_names(free, v);
    let names: Vec<String> = weakest.iter().map(|(n, c)| format!("{c:+.2} {n}")).collect();
    let focal = weakest.iter().any(|(n, _)| *n == "fx" || *n == "fy");
    let hint = if focal {
        "too little tilt: the focal length trades with the pattern's distance; take views with the pattern tilted (10° or more, in different directions)".to_string()
    } else {
        "the views do not reach far enough into the image to tell these apart; hold some fixed (e.g. --fix-k3) or take views nearer the image's edges".to_string()
    };
    VisionError::IntrinsicsDegenerate { condition: cond, limit, weakest: names.join(" "), hint, views }
}

/// Camera intrinsics, distortion and every view's pose, from `views` of
/// `pattern`, starting from `initial` (module header).
pub fn estimate_intrinsics(views: &[IntrinsicsView], pattern: &Pattern, initial: &Camera, params: &IntrinsicsParams) -> Result<IntrinsicsEstimate, VisionError> {
    solve(views, pattern, initial, params, None, &[]).map(|(e, _)| e)
}

/// As [`estimate_intrinsics`], with each view's further residuals
/// `constraints` over extra parameters (starting at `extra`) in the same
/// problem: camera, poses and extra parameters estimated together.
pub fn estimate_jointly(views: &[IntrinsicsView], pattern: &Pattern, initial: &Camera, params: &IntrinsicsParams, constraints: &dyn ViewConstraints, extra: &[f64]) -> Result<(IntrinsicsEstimate, JointExtra), VisionError> {
    if extra.len() != constraints.len() {
        return Err(VisionError::NoConvergence { reason: format!("{} starting values for {} extra parameters", extra.len(), constraints.len()) });
    }
    solve(views, pattern, initial, params, Some(constraints), extra)
}

fn solve(views: &[IntrinsicsView], pattern: &Pattern, initial: &Camera, params: &IntrinsicsParams, constraints: Option<&dyn ViewConstraints>, extra0: &[f64]) -> Result<(IntrinsicsEstimate, JointExtra), VisionError> {
    initial.validate().map_err(|e| VisionError::InvalidCamera(e.to_string()))?;
    for v in views {
        if let Some(d) = v.dots.iter().find(|d| d.id >= pattern.dots.len()) {
            return Err(VisionError::InvalidPattern { key: format!("dots[{}]", d.id), reason: format!("identified dot id beyond the pattern's {} dots", pattern.dots.len()) });
        }
        if v.dots.iter().any(|d| !(d.centroid.x.is_finite() && d.centroid.y.is_finite() && d.covariance.iter().all(|c| c.is_finite()))) {
            return Err(VisionError::NoConvergence { reason: "a view holds a non-finite centroid or covariance".into() });
        }
    }
    if let Some((view, v)) = views.iter().enumerate().find(|(_, v)| v.dots.len() < MIN_VIEW_DOTS) {
        return Err(VisionError::ViewTooFewDots { view, dots: v.dots.len(), needed: MIN_VIEW_DOTS });
    }
    let usable = views.len();
    if usable < params.min_images {
        return Err(VisionError::TooFewImages { usable, needed: params.min_images, min_dots: MIN_VIEW_DOTS });
    }
    let m_extra = extra0.len();
    let n = 9 + m_extra;
    let free: Vec<usize> = (0..9).filter(|&k| !params.fixed[k]).chain(9..n).collect();
    let k_free = free.len() - m_extra;
    let w: Vec<Vec<Matrix2<f64>>> = views.iter().map(|v| v.dots.iter().map(|d| weight(d, params.min_sigma_px)).collect()).collect();
    let problem = Problem { pattern, views, w, constraints, n };

    let mut theta: Vec<f64> = intrinsics_of(initial).iter().copied().chain(extra0.iter().copied()).collect();
    let mut camera = *initial;
    let mut poses: Vec<Isometry3<f64>> = views.iter().map(|v| v.camera_from_pattern).collect();
    let no_model = || VisionError::NoConvergence { reason: "a dot of the starting poses projects behind the camera".into() };
    let mut cur = problem.evaluate(&camera, &theta[9..], &poses, true).ok_or_else(no_model)?;
    let n_extra_rows = match constraints {
        Some(c) => (0..views.len()).filter_map(|i| c.residuals(i, &poses[i], &theta[9..])).map(|(e, _, _)| e.len()).sum(),
        None => 0,
    };
    let n_obs: usize = views.iter().map(|v| 2 * v.dots.len()).sum::<usize>() + n_extra_rows;
    let n_unknowns = 6 * views.len() + free.len();
    if n_obs <= n_unknowns {
        return Err(VisionError::TooFewImages { usable, needed: params.min_images.max(usable + 1), min_dots: MIN_VIEW_DOTS });
    }
    let dof = n_obs - n_unknowns;
    let pose_block = || VisionError::NoConvergence { reason: "a view's pose is not determined by its dots".into() };
    let intrinsics_free: Vec<usize> = free[..k_free].to_vec();
    // A degenerate set of views is refused before any step wanders along it.
    {
        let (s, _, _) = reduce(&cur.blocks, &free, 0.0).ok_or_else(pose_block)?;
        let si = intrinsics_information(&s, k_free).ok_or_else(pose_block)?;
        let (cond, v) = scaled_condition(&si);
        // (A NaN condition is refused too.)
        if cond.is_nan() || cond > params.max_condition {
            return Err(degenerate(cond, params.max_condition, &intrinsics_free, &v, views.len()));
        }
    }
    let mut lambda = 1e-4;
    let mut iterations = 0;
    let mut converged = false;
    while iterations < params.max_iterations {
        iterations += 1;
        let Some((s, rhs, inv)) = reduce(&cur.blocks, &free, lambda) else {
            lambda *= 10.0;
            continue;
        };
        let Some(dc) = solve_scaled(&s, &rhs) else {
            lambda *= 10.0;
            continue;
        };
        let mut dfull = DVector::<f64>::zeros(n);
        for (a, &i) in free.iter().enumerate() {
            dfull[i] = dc[a];
        }
        // The step's gain δᵀg: what a Gauss-Newton step expects χ²/2 to drop by.
        let mut predicted = 0.0;
        let cand_theta: Vec<f64> = theta.iter().zip(dfull.iter()).map(|(t, d)| t + d).collect();
        let mut cand_poses = Vec::with_capacity(poses.len());
        for ((b, hi), pose) in cur.blocks.iter().zip(&inv).zip(&poses) {
            let coupling = b.hcp.transpose() * &dfull;
            let rhs_p = b.gp - Vector6::from_iterator(coupling.iter().copied());
            let dp = hi * rhs_p;
            predicted += dfull.dot(&b.gc) + dp.dot(&b.gp);
            cand_poses.push(exp_twist(&dp) * pose);
        }
        // Converged: what the step could still gain is at χ²'s rounding.
        if predicted <= 1e-12 * cur.chi2.max(1e-300) {
            converged = true;
            break;
        }
        let p9: [f64; 9] = std::array::from_fn(|k| cand_theta[k]);
        let cand_camera = camera_with(initial, &p9);
        let cand = if cand_camera.validate().is_ok() { problem.evaluate(&cand_camera, &cand_theta[9..], &cand_poses, true) } else { None };
        match cand {
            Some(c) if c.chi2 <= cur.chi2 => {
                let small = cur.chi2 - c.chi2 <= 1e-12 * cur.chi2;
                theta = cand_theta;
                camera = cand_camera;
                poses = cand_poses;
                cur = c;
                lambda = (lambda * 0.1).max(1e-12);
                if small {
                    converged = true;
                    break;
                }
            }
            _ => {
                lambda *= 10.0;
                if lambda > 1e10 {
                    // No step lowers χ²: at a minimum only if nothing is left to gain.
                    converged = predicted <= 1e-8 * cur.chi2;
                    break;
                }
            }
        }
    }
    let total_sq: f64 = cur.sq.iter().map(|s| s.0).sum();
    let rms_px = (total_sq / cur.sq.iter().map(|s| s.1).sum::<usize>().max(1) as f64).sqrt();
    let (s, _, _) = reduce(&cur.blocks, &free, 0.0).ok_or_else(pose_block)?;
    let si = intrinsics_information(&s, k_free).ok_or_else(pose_block)?;
    let (condition_number, weak) = scaled_condition(&si);
    if condition_number.is_nan() || condition_number > params.max_condition {
        return Err(degenerate(condition_number, params.max_condition, &intrinsics_free, &weak, views.len()));
    }
    if !converged {
        return Err(VisionError::IntrinsicsNotConverged { iterations, rms_px, guess: format!("fx {:.1} fy {:.1} cx {:.1} cy {:.1}", initial.fx, initial.fy, initial.cx, initial.cy) });
    }
    if rms_px.is_nan() || rms_px > params.max_rms_px {
        return Err(VisionError::IntrinsicsResidual { rms_px, limit_px: params.max_rms_px });
    }
    let inv = inverse_scaled(&s).ok_or_else(|| degenerate(f64::INFINITY, params.max_condition, &intrinsics_free, &weak, views.len()))?;
    let scale2 = cur.chi2 / dof as f64;
    let mut full = DMatrix::<f64>::zeros(n, n);
    for (a, &i) in free.iter().enumerate() {
        for (c, &j) in free.iter().enumerate() {
            full[(i, j)] = inv[(a, c)] * scale2;
        }
    }
    let covariance = Mat9::from_fn(|i, j| full[(i, j)]);
    let sigma: [f64; 9] = std::array::from_fn(|k| covariance[(k, k)].max(0.0).sqrt());
    if theta.iter().chain(sigma.iter()).any(|v| !v.is_finite()) {
        return Err(VisionError::NoConvergence { reason: "the camera fit gave non-finite values".into() });
    }
    let extra = JointExtra { values: theta[9..].to_vec(), covariance: full.view((9, 9), (m_extra, m_extra)).into_owned(), chi2: cur.chi2_extra, count: n_extra_rows };
    Ok((
        IntrinsicsEstimate {
            camera,
            sigma,
            covariance,
            poses,
            image_rms_px: cur.sq.iter().map(|&(s, n)| (s / n.max(1) as f64).sqrt()).collect(),
            rms_px,
            chi2: cur.chi2,
            dof,
            sigma_scale: scale2.sqrt(),
            condition_number,
            weakest: weakest_names(&intrinsics_free, &weak),
            iterations,
        },
        extra,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_scene::{Dot, Polarity};
    use nalgebra::{UnitQuaternion, Vector3};
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn truth() -> Camera {
        Camera { width: 1280, height: 1024, fx: 2200.0, fy: 2201.5, cx: 645.3, cy: 505.8, distortion: [-0.12, 0.08, 0.0004, -0.0003, 0.0] }
    }

    fn guess() -> Camera {
        Camera { fx: 2200.0 * 1.05, fy: 2200.0 * 1.05, cx: 640.0, cy: 512.0, distortion: [0.0; 5], ..truth() }
    }

    fn pattern() -> Pattern {
        Pattern::grid(3, 0.05, 0.008, 0.012, Polarity::Dark)
    }

    /// The poses of the robot's limit images, roughly: the pattern about
    /// 1.07 m away, up to 0.14 m off the axis, tilted by `tilt` rad at most.
    fn poses(n: usize, tilt: f64, seed: u64) -> Vec<Isometry3<f64>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let u = rand_distr::Uniform::new(-1.0f64, 1.0).expect("range");
        (0..n)
            .map(|_| {
                let t = Vector3::new(0.14 * u.sample(&mut rng), 0.11 * u.sample(&mut rng), 1.07 + 0.03 * u.sample(&mut rng));
                // Looking at the printed face (π about x), tilted, then turned in its plane.
                let tilted = UnitQuaternion::from_scaled_axis(Vector3::new(tilt * u.sample(&mut rng), tilt * u.sample(&mut rng), 0.0));
                let r = UnitQuaternion::from_scaled_axis(Vector3::x() * std::f64::consts::PI) * tilted * UnitQuaternion::from_scaled_axis(Vector3::z() * 0.5 * u.sample(&mut rng));
                Isometry3::from_parts(t.into(), r)
            })
            .collect()
    }

    /// Views of `pattern` at `poses` through `cam`: exact disc centroids plus
    /// white noise of σ `sigma` px; starting poses `pose_error` away.
    fn views(cam: &Camera, pat: &Pattern, poses: &[Isometry3<f64>], sigma: f64, seed: u64) -> Vec<IntrinsicsView> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, sigma).expect("sigma");
        poses
            .iter()
            .map(|pose| {
                let dots = pat
                    .dots
                    .iter()
                    .enumerate()
                    .map(|(id, dot)| {
                        let c = project_disc(cam, pose, dot).expect("in front").centroid + Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng));
                        IdentifiedDot::new(id, c, Matrix2::identity() * (sigma * sigma), 0.0)
                    })
                    .collect();
                // A start as vision's through the guess would be: the distance scaled with the focal length.
                let start = Isometry3::from_parts((pose.translation.vector * 1.05).into(), pose.rotation);
                IntrinsicsView { dots, camera_from_pattern: start }
            })
            .collect()
    }

    /// Mutations: `camera.fx * x * pow` as `x * pow` (the distortion columns
    /// without the focal length) fails column 4 by a factor 2200; the bias
    /// differences dropped (centre Jacobian only) fail the 1e-6 bound on the
    /// pose columns (0.3 px/m off at this tilt).
    #[test]
    fn centroid_jacobian_matches_finite_differences() {
        let cam = truth();
        let pose = Isometry3::new(Vector3::new(0.12, -0.08, 0.9), Vector3::new(2.7, 0.4, 0.3));
        let dot = Dot { x: 0.05, y: -0.05, r: 0.012 };
        let (c, jc, jp) = centroid_jacobian(&cam, &pose, &dot).expect("in front");
        assert!((c - project_disc(&cam, &pose, &dot).expect("in front").centroid).norm() < 1e-12);
        let base = intrinsics_of(&cam);
        let steps = [1e-3, 1e-3, 1e-3, 1e-3, 1e-6, 1e-6, 1e-7, 1e-7, 1e-6];
        for k in 0..9 {
            let (mut a, mut b) = (base, base);
            a[k] += steps[k];
            b[k] -= steps[k];
            let fd = (project_disc(&camera_with(&cam, &a), &pose, &dot).expect("a").centroid - project_disc(&camera_with(&cam, &b), &pose, &dot).expect("b").centroid) / (2.0 * steps[k]);
            let err = (fd - jc.column(k)).norm();
            assert!(err < 1e-6 * jc.column(k).norm().max(1.0), "{}: {fd} vs {}", INTRINSIC_NAMES[k], jc.column(k));
        }
        for k in 0..6 {
            let mut t = Vector6::zeros();
            t[k] = 1e-7;
            let fd = (project_disc(&cam, &(exp_twist(&t) * pose), &dot).expect("a").centroid - project_disc(&cam, &(exp_twist(&(-t)) * pose), &dot).expect("b").centroid) / 2e-7;
            let err = (fd - jp.column(k)).norm();
            assert!(err < 1e-6 * jp.column(k).norm().max(1.0), "pose {k}: {fd} vs {}, error {err:e}", jp.column(k));
        }
    }

    /// From a guess 5 % off in focal length with zero distortion, 40 views
    /// of exact disc centroids with 0.02 px noise: every error within 3σ
    /// over 4 noise draws, and the σ near the spread of the errors.
    /// Mutations: the model's centroid taken as the projected centre
    /// (`disc.center` for `disc.centroid`) puts fx 3.4σ off in draw 0:
    /// fails. (Not run: the σ without the χ²/dof scale would be those of the
    /// weights, twice the truth, and halve every z below the pooled bound.)
    #[test]
    fn recovers_the_camera_from_a_rough_guess() {
        let (cam, pat) = (truth(), pattern());
        let mut z2 = [0.0; 9];
        let draws = 12;
        for seed in 0..draws {
            let mut v = views(&cam, &pat, &poses(40, 0.35, 7), 0.02, seed);
            // Vision's covariances are taken as relative weights: twice the true σ here.
            for view in &mut v {
                for d in &mut view.dots {
                    d.covariance *= 4.0;
                }
            }
            let est = estimate_intrinsics(&v, &pat, &guess(), &IntrinsicsParams::default()).expect("converges");
            let got = intrinsics_of(&est.camera);
            let want = intrinsics_of(&cam);
            for k in 0..9 {
                let z = (got[k] - want[k]) / est.sigma[k];
                assert!(z.abs() < 3.0, "draw {seed}: {} = {} vs {} ({z:.2}σ, σ {})", INTRINSIC_NAMES[k], got[k], want[k], est.sigma[k]);
                z2[k] += z * z / draws as f64;
            }
            assert!((est.sigma_scale - 0.5).abs() < 0.05, "σ scale {}", est.sigma_scale);
            assert!(est.rms_px < 0.04, "rms {}", est.rms_px);
        }
        println!("RMS z per parameter over {draws} draws: {:?}", z2.map(|v| v.sqrt()));
        // 108 z values: their RMS is 1 within ±0.2 (2.9 of its standard
        // errors, 0.07) when the σ are honest.
        let pooled = (z2.iter().sum::<f64>() / 9.0).sqrt();
        assert!((0.8..1.2).contains(&pooled), "pooled RMS z {pooled}");
    }

    /// Nearly fronto-parallel views (tilt under 0.25°): the focal length
    /// trades with the distance, refused naming fx and the condition number.
    /// Mutation: the degeneracy checks removed, the fit wanders along the
    /// f-distance valley for 100 iterations and is refused as not converged
    /// (the wrong cause): fails.
    #[test]
    fn refuses_views_without_tilt() {
        let (cam, pat) = (truth(), pattern());
        let v = views(&cam, &pat, &poses(30, 0.003, 3), 0.02, 1);
        let e = estimate_intrinsics(&v, &pat, &guess(), &IntrinsicsParams::default()).expect_err("must refuse");
        let text = e.to_string();
        assert!(matches!(e, VisionError::IntrinsicsDegenerate { condition, .. } if condition > 1e6), "{text}");
        assert!(text.contains("fx") && text.contains("tilt"), "{text}");
    }

    #[test]
    fn refuses_too_few_views_and_a_guess_far_off() {
        let (cam, pat) = (truth(), pattern());
        let v = views(&cam, &pat, &poses(5, 0.45, 3), 0.02, 1);
        let e = estimate_intrinsics(&v, &pat, &guess(), &IntrinsicsParams::default()).expect_err("5 views");
        assert!(matches!(e, VisionError::TooFewImages { usable: 5, needed: 8, .. }), "{e}");
        let mut few = views(&cam, &pat, &poses(10, 0.45, 3), 0.02, 1);
        few[2].dots.truncate(5);
        let e = estimate_intrinsics(&few, &pat, &guess(), &IntrinsicsParams::default()).expect_err("5 dots");
        assert!(matches!(e, VisionError::ViewTooFewDots { view: 2, dots: 5, .. }), "{e}");
        // A principal point 600 px off and a wild distortion: no fit.
        let v = views(&cam, &pat, &poses(30, 0.45, 3), 0.02, 1);
        let far = Camera { cx: 1240.0, cy: 30.0, distortion: [3.0, 0.0, 0.0, 0.0, 0.0], ..guess() };
        let e = estimate_intrinsics(&v, &pat, &far, &IntrinsicsParams::default()).expect_err("far off");
        assert!(matches!(e, VisionError::IntrinsicsNotConverged { .. } | VisionError::IntrinsicsResidual { .. }), "{e}");
    }
}
