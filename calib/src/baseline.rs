//! Baselines, for benchmarks and cross-checks: the paper's literal eq. 30
//! over all pairs at the same limit, and the production solver with a
//! finite-difference Jacobian.

use std::time::Instant;

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DMatrix, DVector, Dyn, Owned, Vector3};
use rayon::prelude::*;

use crate::linear::closed_form;
use crate::problem::Row;
use crate::solve::{check_inputs, select_rows};
use crate::{CalibError, CalibParams, Calibration, Method, Observation};
use jointfree_kinematics::LEGS;

/// The production solver with central finite differences in place of the
/// analytic Jacobian.
pub fn calibrate_finite_differences(obs: &[Observation], params: &CalibParams) -> Result<Calibration, CalibError> {
    crate::solve::calibrate_impl(obs, params, true)
}

/// One leg by the literal eq. 30.
#[derive(Debug, Clone, PartialEq)]
pub struct PairsLeg {
    pub a: Vector3<f64>,
    pub b: Vector3<f64>,
    /// Number of pairs (residuals).
    pub pairs: usize,
    pub iterations: usize,
    pub converged: bool,
}

#[derive(Debug)]
struct PairsProblem<'a> {
    rows: &'a [Row],
    pairs: Vec<(usize, usize)>,
    x: DVector<f64>,
    jacobians: usize,
}

impl PairsProblem<'_> {
    fn eval(&self, want_jacobian: bool) -> (DVector<f64>, Option<DMatrix<f64>>) {
        let a = Vector3::new(self.x[0], self.x[1], self.x[2]);
        let b = Vector3::new(self.x[3], self.x[4], self.x[5]);
        let d: Vec<Vector3<f64>> = self.rows.iter().map(|r| r.leg_vector(&a, &b)).collect();
        let res = DVector::from_iterator(self.pairs.len(), self.pairs.iter().map(|&(j, k)| d[j].norm_squared() - d[k].norm_squared()));
        let jac = want_jacobian.then(|| {
            // ∂|d|²/∂A = −2dᵀ, ∂|d|²/∂B = 2 (Rᵀd)ᵀ.
            let g: Vec<[f64; 6]> = self
                .rows
                .iter()
                .zip(&d)
                .map(|(r, d)| {
                    let rb = r.r.transpose() * d;
                    [-2.0 * d.x, -2.0 * d.y, -2.0 * d.z, 2.0 * rb.x, 2.0 * rb.y, 2.0 * rb.z]
                })
                .collect();
            DMatrix::from_fn(self.pairs.len(), 6, |p, c| {
                let (j, k) = self.pairs[p];
                g[j][c] - g[k][c]
            })
        });
        (res, jac)
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for PairsProblem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;
    fn set_params(&mut self, x: &DVector<f64>) {
        self.x.copy_from(x);
    }
    fn params(&self) -> DVector<f64> {
        self.x.clone()
    }
    fn residuals(&self) -> Option<DVector<f64>> {
        Some(self.eval(false).0)
    }
    fn jacobian(&self) -> Option<DMatrix<f64>> {
        // Interior mutability is not needed for a count kept by the caller.
        self.eval(true).1
    }
}

/// Eq. 30 for one leg, from the same closed-form start as [`crate::calibrate`].
pub fn eq30_pairs(obs: &[Observation], leg: usize, tolerance: f64) -> Result<PairsLeg, CalibError> {
    let params = CalibParams { method: Method::JointFree, use_covariances: false, ..CalibParams::default() };
    let (rows, sides) = select_rows(obs, leg, &params);
    let start = closed_form(&rows, Method::JointFree, sides.len()).map_err(|reason| CalibError::StartFailed { leg, reason })?;
    let mut pairs = Vec::new();
    for j in 0..rows.len() {
        for k in j + 1..rows.len() {
            if rows[j].side == rows[k].side {
                pairs.push((j, k));
            }
        }
    }
    if pairs.len() < 8 {
        return Err(CalibError::TooFewObservations { leg, method: "eq30-pairs", found: pairs.len(), needed: 8 });
    }
    let x = DVector::from_vec(vec![start.a.x, start.a.y, start.a.z, start.b.x, start.b.y, start.b.z]);
    let n_pairs = pairs.len();
    let problem = PairsProblem { rows: &rows, pairs, x, jacobians: 0 };
    let lm = LevenbergMarquardt::new().with_ftol(tolerance).with_xtol(tolerance).with_gtol(tolerance);
    let (p, report) = lm.minimize(problem);
    Ok(PairsLeg {
        a: Vector3::new(p.x[0], p.x[1], p.x[2]),
        b: Vector3::new(p.x[3], p.x[4], p.x[5]),
        pairs: n_pairs,
        iterations: report.number_of_evaluations + p.jacobians,
        converged: report.termination.was_successful(),
    })
}

/// Eq. 30 for the six legs, in parallel; also returns the wall time, seconds.
pub fn eq30_pairs_all(obs: &[Observation], tolerance: f64) -> Result<(Vec<PairsLeg>, f64), CalibError> {
    check_inputs(obs)?;
    let t0 = Instant::now();
    let legs: Result<Vec<_>, _> = (0..LEGS).into_par_iter().map(|leg| eq30_pairs(obs, leg, tolerance)).collect();
    Ok((legs?, t0.elapsed().as_secs_f64()))
}
