//! Per-leg calibration: data selection, closed-form start, weighted and
//! robust Levenberg-Marquardt passes, uncertainties and diagnostics.

use std::time::Instant;

use jointfree_kinematics::limits::LegState;
use jointfree_kinematics::{Vector3, LEGS};
use levenberg_marquardt::{LevenbergMarquardt, MinimizationReport};
use nalgebra::{DMatrix, DVector, Isometry3, Matrix6, Vector6};
use rayon::prelude::*;

use crate::linear::closed_form;
use crate::model::*;
use crate::problem::{LegProblem, Row};
use crate::CalibError;

/// Gradient of the leg length with respect to the pose error (δt, δθ).
pub(crate) fn length_gradient(row: &Row, a: &Vector3<f64>, b: &Vector3<f64>) -> Vector6<f64> {
    let d = row.leg_vector(a, b);
    let u = d / d.norm();
    let c = (row.r * b).cross(&u);
    Vector6::new(u.x, u.y, u.z, c.x, c.y, c.z)
}

pub(crate) fn check_inputs(obs: &[Observation]) -> Result<(), CalibError> {
    for (image, o) in obs.iter().enumerate() {
        check_measured_pose(image, &o.fixed_from_mobile, o.covariance.as_ref())?;
        if let Some(j) = o.joints {
            if j.iter().any(|v| !v.is_finite()) {
                return Err(CalibError::NonFinite { image, what: "joint reading" });
            }
        }
    }
    Ok(())
}

/// A measured pose is finite and its covariance, if any, a finite
/// symmetric positive semi-definite matrix (to rounding).
pub(crate) fn check_measured_pose(image: usize, p: &Isometry3<f64>, covariance: Option<&Matrix6<f64>>) -> Result<(), CalibError> {
    if !(p.translation.vector.iter().all(|v| v.is_finite()) && p.rotation.coords.iter().all(|v| v.is_finite())) {
        return Err(CalibError::NonFinite { image, what: "pose" });
    }
    if let Some(c) = covariance {
        if c.iter().any(|v| !v.is_finite()) {
            return Err(CalibError::NonFinite { image, what: "pose covariance" });
        }
        let asym = (c - c.transpose()).abs().max();
        let eig = c.symmetric_eigenvalues();
        if asym > 1e-9 * c.abs().max().max(1e-300) || eig.min() < -1e-9 * eig.max().abs().max(1e-300) {
            return Err(CalibError::BadCovariance { image });
        }
    }
    Ok(())
}

/// The rows of one leg and the names of its limit sides.
pub(crate) fn select_rows(obs: &[Observation], leg: usize, params: &CalibParams) -> (Vec<Row>, Vec<LegState>) {
    let sides = params.method.sides(obs, leg);
    let rows = obs
        .iter()
        .enumerate()
        .filter_map(|(image, o)| {
            let (side, q) = params.method.reading(o, leg, &sides, params.nominal_limits)?;
            let p = &o.fixed_from_mobile;
            Some(Row {
                image,
                r: *p.rotation.to_rotation_matrix().matrix(),
                t: p.translation.vector,
                side,
                q,
                w: 1.0,
                pose_var: 0.0,
                cov: if params.use_covariances { o.covariance } else { None },
            })
        })
        .collect();
    (rows, sides)
}

/// The variance component σ_e² ≥ 0 for which Σ e²/(σ_e² + v) = dof.
fn variance_component(e: &DVector<f64>, rows: &[Row], dof: f64) -> f64 {
    let chi2 = |s: f64| e.iter().zip(rows).map(|(e, r)| e * e / (s + r.pose_var).max(1e-300)).sum::<f64>();
    if rows.iter().all(|r| r.pose_var <= 0.0) {
        return e.norm_squared() / dof;
    }
    if chi2(0.0) <= dof {
        return 0.0;
    }
    let hi = e.norm_squared() / dof + rows.iter().map(|r| r.pose_var).fold(0.0, f64::max);
    bisect_down(0.0, hi, 100, |s2| chi2(s2) > dof)
}

/// The point in [lo, hi] where `above` turns false, by bisection: `above`
/// holds below it (for a χ² that falls as the variance it assumes grows).
pub(crate) fn bisect_down(mut lo: f64, mut hi: f64, iterations: usize, above: impl Fn(f64) -> bool) -> f64 {
    for _ in 0..iterations {
        let mid = 0.5 * (lo + hi);
        if above(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

fn median_abs(v: &DVector<f64>) -> f64 {
    let mut a: Vec<f64> = v.iter().map(|x| x.abs()).collect();
    a.sort_by(f64::total_cmp);
    let n = a.len();
    if n == 0 {
        0.0
    } else if n % 2 == 1 {
        a[n / 2]
    } else {
        0.5 * (a[n / 2 - 1] + a[n / 2])
    }
}

/// What a leg's Levenberg-Marquardt passes did, summed over the passes.
pub(crate) struct Passes {
    iterations: usize,
    evaluations: usize,
    converged: bool,
    termination: String,
}

impl Passes {
    /// Adds one pass: its Jacobian evaluations and the crate's report.
    pub(crate) fn record(&mut self, jacobians: usize, report: &MinimizationReport<f64>) {
        self.iterations += jacobians;
        self.evaluations += report.number_of_evaluations;
        self.converged = report.termination.was_successful();
        self.termination = format!("{:?}", report.termination);
    }
}

/// One Levenberg-Marquardt pass on a leg's problem from its current
/// unknowns, giving the solution: [`lm_pass`] in [`calibrate`]; the
/// benchmark's baseline runs the same solve with another pass.
pub(crate) type LmPass = fn(LegProblem<'_>, &CalibParams, &mut Passes) -> DVector<f64>;

/// The solver with the tolerances and budget of `params`.
pub(crate) fn levenberg_marquardt(params: &CalibParams) -> LevenbergMarquardt<f64> {
    LevenbergMarquardt::new()
        .with_ftol(params.tolerance)
        .with_xtol(params.tolerance)
        .with_gtol(params.tolerance)
        .with_patience(params.patience)
}

/// The pass on the analytic Jacobian.
pub(crate) fn lm_pass(problem: LegProblem<'_>, params: &CalibParams, passes: &mut Passes) -> DVector<f64> {
    let (p, report) = levenberg_marquardt(params).minimize(problem);
    passes.record(p.jacobians.get(), &report);
    p.x
}

/// Calibrates one leg.
pub fn calibrate_leg(obs: &[Observation], leg: usize, params: &CalibParams) -> Result<LegCalibration, CalibError> {
    calibrate_leg_impl(obs, leg, params, lm_pass).map(|(l, _)| l)
}

/// One leg's solution and its rows with the final weights and pose variances.
pub(crate) fn calibrate_leg_impl(obs: &[Observation], leg: usize, params: &CalibParams, run_lm: LmPass) -> Result<(LegCalibration, Vec<Row>), CalibError> {
    if leg >= LEGS {
        return Err(CalibError::InvalidParameter { name: "leg", reason: format!("{leg} is not a leg index (0..{LEGS})") });
    }
    let method = params.method;
    let (mut rows, sides) = select_rows(obs, leg, params);
    let n_extra = method.extra_count(sides.len());
    let p = 6 + n_extra;
    let needed = p + 3;
    if rows.len() < needed || (method == Method::JointFree && sides.is_empty()) {
        return Err(CalibError::TooFewObservations { leg, method: method.as_str(), found: rows.len(), needed });
    }

    // Start point.
    let x0 = match &params.start {
        Start::ClosedForm => {
            let s = closed_form(&rows, method, sides.len()).map_err(|reason| CalibError::StartFailed { leg, reason })?;
            let mut x = vec![s.a.x, s.a.y, s.a.z, s.b.x, s.b.y, s.b.z];
            x.extend(s.extras);
            DVector::from_vec(x)
        }
        Start::Nominal(model) => {
            let (a, b) = (model.a[leg], model.b[leg]);
            let len: Vec<f64> = rows.iter().map(|r| r.leg_vector(&a, &b).norm()).collect();
            let mut x = vec![a.x, a.y, a.z, b.x, b.y, b.z];
            x.extend(method.extras_from_lengths(&rows, &len, sides.len()));
            DVector::from_vec(x)
        }
    };
    if x0.iter().any(|v| !v.is_finite()) {
        return Err(CalibError::StartFailed { leg, reason: "non-finite start".into() });
    }
    let start_rms = {
        let pr = LegProblem::new(&rows, method, x0.clone(), None);
        (pr.raw_residuals().norm_squared() / rows.len() as f64).sqrt()
    };

    let mut passes = Passes { iterations: 0, evaluations: 0, converged: false, termination: String::new() };
    let dof = (rows.len() - p) as f64;
    // Pass 1: unit weights.
    let mut x = run_lm(LegProblem::new(&rows, method, x0, None), params, &mut passes);
    let has_cov = rows.iter().any(|r| r.cov.is_some());
    let mut extra_var;
    // Reweighting passes: the pose covariance projected on the leg, plus one
    // variance component for what the covariances do not describe.
    let reweights = if has_cov { 2 } else { 1 };
    for _ in 0..reweights {
        let a = Vector3::new(x[0], x[1], x[2]);
        let b = Vector3::new(x[3], x[4], x[5]);
        for r in rows.iter_mut() {
            r.pose_var = match r.cov {
                Some(c) => {
                    let g = length_gradient(r, &a, &b);
                    (g.transpose() * c * g)[0].max(0.0)
                }
                None => 0.0,
            };
        }
        let e = LegProblem::new(&rows, method, x.clone(), None).raw_residuals();
        extra_var = variance_component(&e, &rows, dof);
        let floor = 1e-30_f64.max(1e-12 * extra_var);
        for r in rows.iter_mut() {
            r.w = 1.0 / (extra_var + r.pose_var).max(floor).sqrt();
        }
        if has_cov {
            x = run_lm(LegProblem::new(&rows, method, x, None), params, &mut passes);
        }
    }
    let e = LegProblem::new(&rows, method, x.clone(), None).raw_residuals();
    extra_var = variance_component(&e, &rows, dof);

    // Robust pass: Huber in units of the robust (MAD) scale.
    let mut huber_k = None;
    if let Some(k) = params.huber {
        if !(k.is_finite() && k > 0.0) {
            return Err(CalibError::InvalidParameter { name: "huber", reason: format!("must be > 0, got {k}") });
        }
        let we = DVector::from_iterator(rows.len(), e.iter().zip(&rows).map(|(e, r)| e * r.w));
        let scale = 1.4826 * median_abs(&we);
        if scale > 0.0 {
            huber_k = Some(k * scale);
            x = run_lm(LegProblem::new(&rows, method, x, huber_k), params, &mut passes);
        }
    }

    // Uncertainty and identifiability at the solution.
    let problem = LegProblem::new(&rows, method, x.clone(), huber_k);
    let (res, jac) = problem.evaluate(true);
    let jac = jac.unwrap_or_else(|| DMatrix::zeros(rows.len(), p));
    let s2 = res.norm_squared() / dof;
    let svd = jac.clone().svd(false, true);
    let v_t = svd.v_t.as_ref().ok_or_else(|| CalibError::SolverFailed { leg, reason: "SVD failed".into() })?;
    let sv = &svd.singular_values;
    let mut order: Vec<usize> = (0..sv.len()).collect();
    order.sort_by(|&i, &j| sv[j].total_cmp(&sv[i]));
    let smax = sv[order[0]];
    let smin = sv[order[sv.len() - 1]];
    let condition = if smin > 0.0 { smax / smin } else { f64::INFINITY };
    if condition.is_nan() || condition >= 1e10 {
        return Err(CalibError::Degenerate { leg, condition });
    }
    let mut cov = DMatrix::zeros(p, p);
    for &k in &order {
        let v = v_t.row(k).transpose();
        cov += &v * v.transpose() * (s2 / (sv[k] * sv[k]));
    }
    let unknowns = method.unknowns(&sides);
    let weak_directions = order
        .iter()
        .rev()
        .take(2)
        .map(|&k| {
            let v = v_t.row(k);
            let mut comps: Vec<(&'static str, f64)> = (0..p).map(|c| (unknowns[c].name(), v[c])).filter(|(_, c)| c.abs() >= 0.1).collect();
            comps.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
            WeakDirection { sigma: s2.sqrt() / sv[k], singular_value: sv[k], components: comps }
        })
        .collect();
    let identifiability = Identifiability {
        singular_values: order.iter().map(|&k| sv[k]).collect(),
        condition_number: condition,
        weak_directions,
    };

    // Residuals per image.
    let e = problem.raw_residuals();
    let s = if let Some(k) = huber_k {
        // The robust scale the Huber threshold was set from.
        k / params.huber.unwrap_or(1.0)
    } else {
        s2.sqrt()
    };
    let residuals: Vec<ImageResidual> = rows
        .iter()
        .zip(e.iter())
        .map(|(r, &e)| {
            let normalized = if s > 0.0 { e * r.w / s } else { 0.0 };
            ImageResidual { image: r.image, residual: e, normalized, outlier: normalized.abs() > params.outlier_threshold }
        })
        .collect();
    let rms_residual = (e.norm_squared() / rows.len() as f64).sqrt();

    // A, B, the limit lengths and the offset are read off the solution by set_solution.
    let mut out = LegCalibration {
        leg,
        a: Vector3::zeros(),
        b: Vector3::zeros(),
        sigma_a: Vector3::zeros(),
        sigma_b: Vector3::zeros(),
        q_min: None,
        q_max: None,
        sigma_q_min: None,
        sigma_q_max: None,
        q0: None,
        sigma_q0: None,
        unknowns,
        parameters: DVector::zeros(0),
        covariance: DMatrix::zeros(0, 0),
        residuals,
        rms_residual,
        sigma0: s2.sqrt(),
        extra_sigma: extra_var.sqrt(),
        identifiability,
        start_rms,
        iterations: passes.iterations,
        evaluations: passes.evaluations,
        converged: passes.converged,
        termination: passes.termination,
    };
    out.set_solution(x, cov, obs, method);
    if out.parameters.iter().chain(out.covariance.iter()).any(|v| !v.is_finite()) {
        return Err(CalibError::SolverFailed { leg, reason: "non-finite result".into() });
    }
    Ok((out, rows))
}

/// Mean modelled length of a leg over the images where it is at limit `s`.
pub(crate) fn limit_mean(obs: &[Observation], leg: usize, a: &Vector3<f64>, b: &Vector3<f64>, s: LegState) -> Option<f64> {
    let v: Vec<f64> = obs
        .iter()
        .filter(|o| o.legs[leg] == s)
        .map(|o| (o.fixed_from_mobile.rotation * b + o.fixed_from_mobile.translation.vector - a).norm())
        .collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Identifiability from a parameter covariance: the weak directions are its
/// largest eigenvectors; singular values are those of the weighted Jacobian
/// it came from (`σ0 / sqrt(λ)`).
pub(crate) fn identifiability_from_covariance(cov: &DMatrix<f64>, sigma0: f64, unknowns: &[Param]) -> Identifiability {
    let eig = cov.clone().symmetric_eigen();
    let n = cov.nrows();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
    let lam = |k: usize| eig.eigenvalues[k].max(1e-300);
    let weak_directions = order
        .iter()
        .take(2)
        .map(|&k| {
            let v = eig.eigenvectors.column(k);
            let mut comps: Vec<(&'static str, f64)> = (0..n).map(|c| (unknowns[c].name(), v[c])).filter(|(_, c)| c.abs() >= 0.1).collect();
            comps.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
            WeakDirection { sigma: lam(k).sqrt(), singular_value: sigma0 / lam(k).sqrt(), components: comps }
        })
        .collect();
    Identifiability {
        singular_values: order.iter().rev().map(|&k| sigma0 / lam(k).sqrt()).collect(),
        condition_number: (lam(order[0]) / lam(order[n - 1])).sqrt(),
        weak_directions,
    }
}

/// Calibrates the six legs (independent problems, solved in parallel when
/// `params.parallel`).
pub fn calibrate(obs: &[Observation], params: &CalibParams) -> Result<CalibrationEstimate, CalibError> {
    calibrate_with(obs, params, lm_pass)
}

/// [`calibrate`] with the per-leg passes run by `run_lm`.
pub(crate) fn calibrate_with(obs: &[Observation], params: &CalibParams, run_lm: LmPass) -> Result<CalibrationEstimate, CalibError> {
    if params.outlier_threshold.is_nan() || params.outlier_threshold <= 0.0 {
        return Err(CalibError::InvalidParameter {
            name: "outlier_threshold",
            reason: format!("must be > 0, got {}", params.outlier_threshold),
        });
    }
    check_inputs(obs)?;
    let t0 = Instant::now();
    let legs: Result<Vec<_>, _> = if params.parallel {
        (0..LEGS).into_par_iter().map(|leg| calibrate_leg_impl(obs, leg, params, run_lm)).collect()
    } else {
        (0..LEGS).map(|leg| calibrate_leg_impl(obs, leg, params, run_lm)).collect()
    };
    let (mut legs, rows): (Vec<_>, Vec<_>) = legs?.into_iter().unzip();
    // A pose error moves all six legs of an image together: with pose
    // covariances the six problems are coupled, and a joint generalised
    // least squares over the 6x6 covariance of each image's residuals
    // removes the poorly measured pose directions (depth, tilt).
    let coupled = params.coupled && params.huber.is_none() && rows.iter().flatten().any(|r| r.cov.is_some());
    if coupled {
        crate::coupled::refine(obs, params, &mut legs, &rows, crate::coupled::marquardt)?;
    }
    Ok(CalibrationEstimate { method: params.method, legs, images: obs.len(), coupled, solve_seconds: t0.elapsed().as_secs_f64() })
}
