//! Joint-free calibration of the Delta robot from the images taken with
//! arms pressed against their stops (the Delta counterpart of eq. 30).
//!
//! The nacelle only translates: R is the same R0 in every image. At a stop
//! the elbow is a fixed point E_i^s, so each image j with arm i at stop s
//! gives `‖R_j B_i + t_j − E_i^s‖ = L_i`: the point `R_j B_i + t_j` lies on
//! one of two spheres of the same radius L_i. Since R is constant, B_i only
//! enters as `E_i^s − R0 B_i` (a gauge: the start model's B_i is kept), so
//! per arm exactly 7 numbers are identified: E^min, E^max (in that gauge)
//! and L_i. The arm's circle through the two elbow points is not: its
//! radius l_i and the tilt of its plane about the chord E^min E^max leave
//! every stop residual unchanged, and with no joint readings the joint zero
//! is a gauge. Those come from the start (CAD) model (see
//! [`arm_through_elbows`]).
//!
//! What those cost control (tests/delta.rs, sample Delta, l = 0.25 m):
//! D_inv's rows scale as 1/l_i, so its relative error (translation
//! columns) is δl/l (measured 1.00-1.02 δl/l for δl of 0.1-3 mm) plus
//! 0.031 per radian of tilt about the chord (3e-5 at 1 mrad); what the data
//! identify adds about 6e-5. A CAD l_i to 0.3 mm is a 1.2e-3 gain error.
//!
//! Per arm: a closed-form sphere fit (linear in (E, L² − ‖E‖²) per stop),
//! then weighted Gauss-Newton on the 7 unknowns with analytic Jacobians; the
//! residual variance is the pose covariance projected on the forearm plus a
//! stop-scatter component `s² (u·τ)²` (s: the elbow's scatter along the
//! arm's tangent τ, estimated from the residuals); gross outliers (e.g. a
//! wrong stop label) are removed one at a time by their robust normalised
//! residual.

use jointfree_kinematics::{ArmLimits, Delta, Isometry3, Matrix6, Vector3, DELTA_LEGS};
use nalgebra::{Matrix4, SMatrix, SVector, UnitQuaternion, Vector4, Vector6};

use crate::CalibError;

/// 7x7 matrices over an arm's unknowns (E^min, E^max, L).
pub type Matrix7 = SMatrix<f64, 7, 7>;
pub type Vector7 = SVector<f64, 7>;

/// Fewest images at each stop: the closed form has 4 unknowns per stop.
pub const MIN_IMAGES_PER_STOP: usize = 4;

/// One image of the Delta's nacelle and which arms are pressed against a stop.
#[derive(Debug, Clone, PartialEq)]
pub struct DeltaObservation {
    /// The measured pose of the mobile (pattern) frame in the fixed frame.
    pub fixed_from_mobile: Isometry3<f64>,
    /// Covariance of the pose error over (δt, δθ), translation first, fixed
    /// frame (the crate's convention).
    pub covariance: Option<Matrix6<f64>>,
    /// Per arm: `Some(true)` at its upper stop, `Some(false)` at its lower
    /// stop, `None` anywhere between (unused for that arm).
    pub stops: [Option<bool>; DELTA_LEGS],
}

/// One stop of one arm as identified.
#[derive(Debug, Clone, PartialEq)]
pub struct StopFit {
    /// The elbow E^s at this stop, fixed frame, in the gauge B_i = the start
    /// model's B_i, metres.
    pub elbow: Vector3<f64>,
    /// The gauge-free combination E^s − R0 B_i (R0: the mean measured
    /// rotation), metres.
    pub centre: Vector3<f64>,
    /// 1σ of each coordinate of `elbow` (equally of `centre`), metres.
    pub sigma: Vector3<f64>,
    /// The images used at this stop (indices in the input).
    pub images: Vec<usize>,
}

/// One arm's calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmCalibration {
    pub arm: usize,
    pub lower: StopFit,
    pub upper: StopFit,
    /// Forearm length L_i, metres, and its 1σ.
    pub forearm: f64,
    pub sigma_forearm: f64,
    /// Covariance of (E^min, E^max, L), m².
    pub covariance: Matrix7,
    /// Condition number of the 7x7 information matrix JᵀWJ (ratio of its
    /// extreme eigenvalues; all unknowns are in metres).
    pub condition_number: f64,
    /// 1σ along the weakest direction (the information's smallest
    /// eigenvalue), metres, and that direction (unit, over E^min, E^max, L).
    pub weakest_sigma: f64,
    pub weakest_direction: Vector7,
    /// RMS of the residuals `‖R_j B_i + t_j − E^s‖ − L_i`, metres.
    pub rms_residual: f64,
    /// Residual per image used, (image, metres).
    pub residuals: Vec<(usize, f64)>,
    /// Images dropped as outliers (robust normalised residual above
    /// [`OUTLIER_THRESHOLD`]).
    pub outliers: Vec<usize>,
    /// The stop-scatter component: 1σ of the elbow's position along the
    /// arm's tangent at a stop, metres (divide by l_i for radians).
    pub stop_scatter: f64,
    /// Σ e²/σ² over the images used with the final variances, and its
    /// degrees of freedom (equal unless the pose covariances alone exceed
    /// the scatter: then the scatter component is 0 and χ² ≤ dof).
    pub chi2: f64,
    pub dof: usize,
    /// RMS residual of the closed-form start, metres.
    pub start_rms: f64,
    pub iterations: usize,
    /// The joint angle of the upper stop in the calibrated model (the lower
    /// one is the CAD's by the joint-zero gauge), radians.
    pub upper_angle: f64,
}

/// The Delta's calibration: per arm the identified numbers and the model.
#[derive(Debug, Clone, PartialEq)]
pub struct DeltaCalibration {
    pub arms: Vec<ArmCalibration>,
    /// The mean measured nacelle rotation R0.
    pub rotation: UnitQuaternion<f64>,
    /// The calibrated model: per arm the circle of the CAD radius through
    /// the two identified elbows, in the plane through the chord nearest the
    /// CAD's, B_i from the start model, L_i identified; the lower stop at the
    /// CAD's lower stop angle.
    pub model: Delta,
    /// The arm limits in the calibrated model (lower: the CAD's; upper:
    /// [`ArmCalibration::upper_angle`]).
    pub limits: ArmLimits,
}

/// Robust normalised residual above which an image is an outlier.
pub const OUTLIER_THRESHOLD: f64 = 5.0;

/// One image as seen by one arm.
#[derive(Debug, Clone)]
struct Row {
    image: usize,
    /// `R_j B_i + t_j`, fixed frame.
    p: Vector3<f64>,
    /// `R_j B_i`, for the rotation part of the pose-noise gradient.
    rb: Vector3<f64>,
    upper: bool,
    cov: Option<Matrix6<f64>>,
    /// Residual variance from the pose covariance, m².
    pose_var: f64,
    /// (u·τ)², the stop scatter's gain on this residual.
    gain: f64,
}

fn stop_name(upper: bool) -> &'static str {
    if upper {
        "upper"
    } else {
        "lower"
    }
}

fn check_inputs(obs: &[DeltaObservation]) -> Result<(), CalibError> {
    for (image, o) in obs.iter().enumerate() {
        crate::solve::check_measured_pose(image, &o.fixed_from_mobile, o.covariance.as_ref())?;
    }
    Ok(())
}

/// The mean rotation (quaternions sign-aligned to the first, averaged, normalised).
fn mean_rotation(obs: &[DeltaObservation]) -> UnitQuaternion<f64> {
    let q0 = obs[0].fixed_from_mobile.rotation.coords;
    let sum = obs.iter().fold(Vector4::zeros(), |acc, o| {
        let q = o.fixed_from_mobile.rotation.coords;
        acc + if q.dot(&q0) < 0.0 { -q } else { q }
    });
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(sum))
}

/// Sphere fit of one stop, closed form: `‖p − E‖² = r²` is linear in
/// (E, k = r² − ‖E‖²): `2 p·E + k = ‖p‖²`, solved about the points' mean
/// for conditioning. Returns (E, r²).
fn sphere_closed_form(points: &[Vector3<f64>]) -> Option<(Vector3<f64>, f64)> {
    let mean = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let (mut n, mut rhs) = (Matrix4::zeros(), Vector4::zeros());
    for p in points {
        let d = p - mean;
        let a = Vector4::new(2.0 * d.x, 2.0 * d.y, 2.0 * d.z, 1.0);
        n += a * a.transpose();
        rhs += a * d.norm_squared();
    }
    let z = n.cholesky()?.solve(&rhs);
    let e = Vector3::new(z[0], z[1], z[2]);
    let r2 = z[3] + e.norm_squared();
    (r2 > 0.0 && z.iter().all(|v| v.is_finite())).then_some((e + mean, r2))
}

/// RMS distance of the points to their best-fit plane, and their RMS spread
/// within it (largest principal direction), metres.
fn planarity(points: &[Vector3<f64>]) -> (f64, f64) {
    let mean = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let s = points.iter().fold(nalgebra::Matrix3::zeros(), |acc, p| acc + (p - mean) * (p - mean).transpose()) / points.len() as f64;
    let eig = s.symmetric_eigenvalues();
    (eig.min().max(0.0).sqrt(), eig.max().max(0.0).sqrt())
}

/// The arm's unknowns x = (E^min, E^max, L): residuals and Jacobian rows.
fn residual(row: &Row, x: &Vector7) -> (f64, Vector3<f64>) {
    let e = if row.upper { x.fixed_rows::<3>(3).into_owned() } else { x.fixed_rows::<3>(0).into_owned() };
    let d = row.p - e;
    let n = d.norm();
    (n - x[6], d / n)
}

fn jacobian_row(row: &Row, u: &Vector3<f64>) -> Vector7 {
    let mut j = Vector7::zeros();
    let off = if row.upper { 3 } else { 0 };
    for k in 0..3 {
        j[off + k] = -u[k];
    }
    j[6] = -1.0;
    j
}

/// Weighted Gauss-Newton from `x` with fixed variances `var`: (solution,
/// iterations). Step halving guards the rare non-decreasing step.
fn gauss_newton(rows: &[Row], var: &[f64], mut x: Vector7) -> (Vector7, usize) {
    let cost = |x: &Vector7| rows.iter().zip(var).map(|(r, v)| residual(r, x).0.powi(2) / v).sum::<f64>();
    let mut c = cost(&x);
    for it in 1..=50 {
        let (mut info, mut g) = (Matrix7::zeros(), Vector7::zeros());
        for (r, v) in rows.iter().zip(var) {
            let (e, u) = residual(r, &x);
            let j = jacobian_row(r, &u);
            info += j * j.transpose() / *v;
            g += j * (e / *v);
        }
        let Some(ch) = info.cholesky() else { return (x, it) };
        let step = -ch.solve(&g);
        let mut t = 1.0;
        let mut accepted = false;
        for _ in 0..30 {
            let xn = x + step * t;
            let cn = cost(&xn);
            if cn <= c {
                x = xn;
                c = cn;
                accepted = true;
                break;
            }
            t *= 0.5;
        }
        if !accepted || step.norm() * t <= 1e-14 * (1.0 + x.norm()) {
            return (x, it);
        }
    }
    (x, 50)
}

/// The variance component s² ≥ 0 for which Σ e²/(v_j + s² g_j) = dof
/// (bisection: that χ² falls as s² grows).
fn scatter_component(e: &[f64], rows: &[Row], dof: f64) -> f64 {
    let chi2 = |s2: f64| e.iter().zip(rows).map(|(e, r)| e * e / (r.pose_var + s2 * r.gain).max(1e-300)).sum::<f64>();
    let hi = e.iter().zip(rows).map(|(e, r)| e * e / r.gain).sum::<f64>() / dof;
    if rows.iter().all(|r| r.pose_var <= 0.0) {
        return hi;
    }
    if chi2(0.0) <= dof {
        return 0.0;
    }
    crate::solve::bisect_down(0.0, hi, 100, |s2| chi2(s2) > dof)
}

/// Residual variances: the pose covariance on the forearm gradient
/// (u; R B × u) plus s² (u·τ)²; floored so that exact data stay finite.
fn variances(rows: &mut [Row], x: &Vector7, tangents: &[Vector3<f64>; 2], s2: Option<f64>) -> (Vec<f64>, f64) {
    for r in rows.iter_mut() {
        let (_, u) = residual(r, x);
        r.pose_var = r.cov.map_or(0.0, |c| {
            let c2 = r.rb.cross(&u);
            let g = Vector6::new(u.x, u.y, u.z, c2.x, c2.y, c2.z);
            (g.transpose() * c * g)[0].max(0.0)
        });
        // A forearm square to the tangent would give no scatter; floored.
        r.gain = u.dot(&tangents[usize::from(r.upper)]).powi(2).max(1e-6);
    }
    let e: Vec<f64> = rows.iter().map(|r| residual(r, x).0).collect();
    let dof = (rows.len() - 7) as f64;
    let s2 = s2.unwrap_or_else(|| scatter_component(&e, rows, dof));
    let raw: Vec<f64> = rows.iter().map(|r| r.pose_var + s2 * r.gain).collect();
    let floor = 1e-30_f64.max(1e-12 * raw.iter().fold(0.0, |a: f64, b| a.max(*b)));
    (raw.iter().map(|v| v.max(floor)).collect(), s2)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Calibrates the Delta from stop images. `start` gives B_i (the gauge),
/// l_i, the arm planes and, with `cad_limits`, the stop tangents (for the
/// scatter's weights) and the lower stop angles (the joint-zero gauge).
pub fn calibrate_delta(obs: &[DeltaObservation], start: &Delta, cad_limits: &ArmLimits) -> Result<DeltaCalibration, CalibError> {
    start.validate()?;
    cad_limits.check(&cad_limits.min).map_err(|e| CalibError::InvalidParameter { name: "cad_limits", reason: e.to_string() })?;
    if obs.is_empty() {
        return Err(CalibError::TooFewAtStop { arm: 0, stop: "lower", found: 0, needed: MIN_IMAGES_PER_STOP });
    }
    check_inputs(obs)?;
    let rotation = mean_rotation(obs);
    let mut arms = Vec::with_capacity(DELTA_LEGS);
    let mut model = start.clone();
    let mut limits = *cad_limits;
    for arm in 0..DELTA_LEGS {
        let c = calibrate_arm(obs, arm, start, cad_limits, &rotation)?;
        let geo = arm_through_elbows(start, cad_limits, arm, &c.lower.elbow, &c.upper.elbow)?;
        model.a[arm] = geo.a;
        model.x[arm] = geo.x;
        model.y[arm] = geo.y;
        model.forearm[arm] = c.forearm;
        limits.max[arm] = geo.upper_angle;
        arms.push(ArmCalibration { upper_angle: geo.upper_angle, ..c });
    }
    model.validate()?;
    Ok(DeltaCalibration { arms, rotation, model, limits })
}

fn calibrate_arm(obs: &[DeltaObservation], arm: usize, start: &Delta, cad: &ArmLimits, rotation: &UnitQuaternion<f64>) -> Result<ArmCalibration, CalibError> {
    let b = start.b[arm];
    let mut rows: Vec<Row> = obs
        .iter()
        .enumerate()
        .filter_map(|(image, o)| {
            let upper = o.stops[arm]?;
            let rb = o.fixed_from_mobile.rotation * b;
            Some(Row { image, p: rb + o.fixed_from_mobile.translation.vector, rb, upper, cov: o.covariance, pose_var: 0.0, gain: 1.0 })
        })
        .collect();
    let tangent = |q: f64| start.y[arm] * q.cos() - start.x[arm] * q.sin();
    let tangents = [tangent(cad.min[arm]), tangent(cad.max[arm])];

    // Data checks per stop: enough images, not coplanar (a sphere's centre
    // is not fixed by points on one circle).
    let points = |rows: &[Row], upper: bool| rows.iter().filter(|r| r.upper == upper).map(|r| r.p).collect::<Vec<_>>();
    for upper in [false, true] {
        let pts = points(&rows, upper);
        if pts.len() < MIN_IMAGES_PER_STOP {
            return Err(CalibError::TooFewAtStop { arm, stop: stop_name(upper), found: pts.len(), needed: MIN_IMAGES_PER_STOP });
        }
        let (out, spread) = planarity(&pts);
        // Measurement noise as large as the out-of-plane spread makes the
        // points coplanar for all the data can tell.
        let noise = rows
            .iter()
            .filter(|r| r.upper == upper)
            .filter_map(|r| r.cov.map(|c| (c[(0, 0)] + c[(1, 1)] + c[(2, 2)]) / 3.0))
            .fold(0.0, f64::max)
            .sqrt();
        if out <= (3.0 * noise).max(1e-9 * spread) {
            return Err(CalibError::CoplanarStop { arm, stop: stop_name(upper), out_of_plane: out, noise });
        }
    }

    // Closed-form start: each stop's sphere, the shared radius their mean.
    // A gross outlier (a wrong stop label) drags it anywhere: the CAD's
    // elbows and forearm are the other start, and the one of smaller median
    // residual is taken.
    let closed = (|| {
        let mut x = Vector7::zeros();
        let mut r2 = 0.0;
        for upper in [false, true] {
            let (e, r) = sphere_closed_form(&points(&rows, upper))?;
            x.fixed_rows_mut::<3>(if upper { 3 } else { 0 }).copy_from(&e);
            r2 += 0.5 * r;
        }
        x[6] = r2.sqrt();
        Some(x)
    })();
    let mut cad_x = Vector7::zeros();
    cad_x.fixed_rows_mut::<3>(0).copy_from(&start.elbow(arm, cad.min[arm]));
    cad_x.fixed_rows_mut::<3>(3).copy_from(&start.elbow(arm, cad.max[arm]));
    cad_x[6] = start.forearm[arm];
    let median_residual = |x: &Vector7| median(rows.iter().map(|r| residual(r, x).0.abs()).collect());
    let mut x = match closed {
        Some(c) if median_residual(&c) <= median_residual(&cad_x) => c,
        _ => cad_x,
    };
    if x.iter().any(|v| !v.is_finite()) {
        return Err(CalibError::StartFailed { leg: arm, reason: "non-finite start".into() });
    }
    let start_rms = (rows.iter().map(|r| residual(r, &x).0.powi(2)).sum::<f64>() / rows.len() as f64).sqrt();

    // Screening: a first fit without the images far off the start (5 robust
    // σ of its residuals), then every image judged against that fit.
    let mut outliers = Vec::new();
    let mut iterations = 0;
    let e0: Vec<f64> = rows.iter().map(|r| residual(r, &x).0).collect();
    let s0 = 1.4826 * median(e0.iter().map(|e| e.abs()).collect());
    let suspect: Vec<bool> = e0.iter().map(|e| e.abs() > (OUTLIER_THRESHOLD * s0).max(1e-9)).collect();
    if suspect.iter().any(|s| *s) {
        let clean: Vec<Row> = rows.iter().zip(&suspect).filter(|(_, s)| !**s).map(|(r, _)| r.clone()).collect();
        let enough = [false, true].iter().all(|u| clean.iter().filter(|r| r.upper == *u).count() >= MIN_IMAGES_PER_STOP) && clean.len() > 8;
        if enough {
            let mut clean = clean;
            for _ in 0..3 {
                let (var, _) = variances(&mut clean, &x, &tangents, None);
                let (xn, it) = gauss_newton(&clean, &var, x);
                x = xn;
                iterations += it;
            }
            let (var_clean, s2) = variances(&mut clean, &x, &tangents, None);
            let scale = 1.4826 * median(clean.iter().zip(&var_clean).map(|(r, v)| residual(r, &x).0.abs() / v.sqrt()).collect());
            let (var_all, _) = variances(&mut rows, &x, &tangents, Some(s2));
            let keep: Vec<bool> = rows.iter().zip(&var_all).map(|(r, v)| residual(r, &x).0.abs() / v.sqrt() <= OUTLIER_THRESHOLD * scale).collect();
            let mut k = keep.iter();
            rows.retain(|r| {
                let kept = *k.next().unwrap_or(&true);
                if !kept {
                    outliers.push(r.image);
                }
                kept
            });
        }
    }

    // Gauss-Newton with variances re-estimated at each solution, dropping
    // the worst image while its robust normalised residual is gross.
    let (mut var, mut s2);
    loop {
        (var, s2) = variances(&mut rows, &x, &tangents, None);
        for _ in 0..3 {
            let (xn, it) = gauss_newton(&rows, &var, x);
            x = xn;
            iterations += it;
            (var, s2) = variances(&mut rows, &x, &tangents, None);
        }
        let z: Vec<f64> = rows.iter().zip(&var).map(|(r, v)| residual(r, &x).0 / v.sqrt()).collect();
        let scale = 1.4826 * median(z.iter().map(|v| v.abs()).collect());
        let (worst, zmax) = z.iter().enumerate().fold((0, 0.0), |(k, m), (j, v)| if v.abs() > m { (j, v.abs()) } else { (k, m) });
        let upper = rows[worst].upper;
        let left = rows.iter().filter(|r| r.upper == upper).count();
        // Below a nanometre a residual is rounding, never an outlier.
        let gross = residual(&rows[worst], &x).0.abs() > 1e-9;
        if scale > 0.0 && gross && zmax > OUTLIER_THRESHOLD * scale && left > MIN_IMAGES_PER_STOP && rows.len() > 8 {
            outliers.push(rows.remove(worst).image);
            continue;
        }
        break;
    }
    if x.iter().any(|v| !v.is_finite()) {
        return Err(CalibError::SolverFailed { leg: arm, reason: "non-finite solution".into() });
    }

    // Information, covariance, identifiability at the solution.
    let mut info = Matrix7::zeros();
    let mut chi2 = 0.0;
    let mut residuals = Vec::with_capacity(rows.len());
    for (r, v) in rows.iter().zip(&var) {
        let (e, u) = residual(r, &x);
        let j = jacobian_row(r, &u);
        info += j * j.transpose() / *v;
        chi2 += e * e / v;
        residuals.push((r.image, e));
    }
    let eig = info.symmetric_eigen();
    let (mut kmin, mut kmax) = (0, 0);
    for k in 0..7 {
        if eig.eigenvalues[k] < eig.eigenvalues[kmin] {
            kmin = k;
        }
        if eig.eigenvalues[k] > eig.eigenvalues[kmax] {
            kmax = k;
        }
    }
    let condition = if eig.eigenvalues[kmin] > 0.0 { eig.eigenvalues[kmax] / eig.eigenvalues[kmin] } else { f64::INFINITY };
    if condition.is_nan() || condition >= 1e14 {
        return Err(CalibError::ArmDegenerate { arm, condition });
    }
    let covariance = info.try_inverse().ok_or(CalibError::ArmDegenerate { arm, condition })?;
    if covariance.iter().any(|v| !v.is_finite()) {
        return Err(CalibError::SolverFailed { leg: arm, reason: "non-finite covariance".into() });
    }
    let sigma = |o: usize| Vector3::from_fn(|k, _| covariance[(o + k, o + k)].max(0.0).sqrt());
    let fit = |upper: bool| {
        let elbow: Vector3<f64> = x.fixed_rows::<3>(if upper { 3 } else { 0 }).into_owned();
        StopFit {
            elbow,
            centre: elbow - rotation * b,
            sigma: sigma(if upper { 3 } else { 0 }),
            images: rows.iter().filter(|r| r.upper == upper).map(|r| r.image).collect(),
        }
    };
    let rms = (residuals.iter().map(|(_, e)| e * e).sum::<f64>() / rows.len() as f64).sqrt();
    Ok(ArmCalibration {
        arm,
        lower: fit(false),
        upper: fit(true),
        forearm: x[6],
        sigma_forearm: covariance[(6, 6)].max(0.0).sqrt(),
        covariance,
        condition_number: condition,
        weakest_sigma: 1.0 / eig.eigenvalues[kmin].sqrt(),
        weakest_direction: eig.eigenvectors.column(kmin).into_owned(),
        rms_residual: rms,
        residuals,
        outliers,
        stop_scatter: s2.max(0.0).sqrt(),
        chi2,
        dof: rows.len() - 7,
        start_rms,
        iterations,
        upper_angle: f64::NAN,
    })
}

/// An arm's circle rebuilt through two elbow points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmGeometry {
    /// Centre A_i and the plane's basis x_i, y_i (fixed frame).
    pub a: Vector3<f64>,
    pub x: Vector3<f64>,
    pub y: Vector3<f64>,
    /// The angle of the upper elbow (the lower one is at `cad_limits.min`).
    pub upper_angle: f64,
}

/// The circle of `start`'s radius l_i through `lower` and `upper` (the
/// elbows at the two stops), in the plane through their chord nearest to
/// `start`'s arm plane, with its centre on the side of `start`'s centre;
/// x_i, y_i such that the lower elbow is at `cad_limits.min[arm]` and q
/// turns the same way as in `start` (about x_i × y_i). The two points fix
/// neither l_i nor the tilt about the chord: these are the CAD's.
pub fn arm_through_elbows(start: &Delta, cad_limits: &ArmLimits, arm: usize, lower: &Vector3<f64>, upper: &Vector3<f64>) -> Result<ArmGeometry, CalibError> {
    let l = start.arm[arm];
    let chord = upper - lower;
    let c = chord.norm();
    if !(c.is_finite() && c > 0.0 && c < 2.0 * l) {
        return Err(CalibError::ArmGeometry { arm, reason: format!("the elbows at the two stops are {c:.6} m apart: no circle of the CAD radius {l:.6} m passes through both") });
    }
    let d = chord / c;
    let n_cad = start.x[arm].cross(&start.y[arm]);
    // The plane through the chord whose normal is nearest the CAD's.
    let n = n_cad - d * n_cad.dot(&d);
    if n.norm() < 1e-6 {
        return Err(CalibError::ArmGeometry { arm, reason: "the chord between the stop elbows is along the CAD actuator axis".into() });
    }
    let n = n.normalize();
    let mid = (lower + upper) * 0.5;
    let mut e = n.cross(&d);
    if e.dot(&(start.a[arm] - mid)) < 0.0 {
        e = -e;
    }
    let a = mid + e * (l * l - 0.25 * c * c).sqrt();
    let u_lo = (lower - a) / l;
    let v_lo = n.cross(&u_lo);
    let q = cad_limits.min[arm];
    let x = u_lo * q.cos() - v_lo * q.sin();
    let y = u_lo * q.sin() + v_lo * q.cos();
    let u_hi = (upper - a) / l;
    let upper_angle = q + u_hi.dot(&v_lo).atan2(u_hi.dot(&u_lo));
    Ok(ArmGeometry { a, x, y, upper_angle })
}
