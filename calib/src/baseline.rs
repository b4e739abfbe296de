//! Baselines, for benchmarks and cross-checks: the paper's literal eq. 30
//! over all pairs at the same limit, and the production solver with a
//! finite-difference Jacobian. (Built for the tests and with the `bench`
//! feature.)

use std::time::Instant;

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DMatrix, DVector, Dyn, Owned, Vector3};
use rayon::prelude::*;

use crate::linear::closed_form;
use crate::problem::{central_differences, LegProblem, Row};
use crate::solve::{calibrate_with, check_inputs, levenberg_marquardt, select_rows, Passes};
use crate::{CalibError, CalibParams, CalibrationEstimate, Method, Observation};
use jointfree_kinematics::LEGS;

/// The production solver with central finite differences in place of the
/// analytic Jacobian.
pub fn calibrate_finite_differences(obs: &[Observation], params: &CalibParams) -> Result<CalibrationEstimate, CalibError> {
    calibrate_with(obs, params, finite_difference_pass)
}

/// [`crate::solve::lm_pass`] on the finite-difference Jacobian.
fn finite_difference_pass(problem: LegProblem<'_>, params: &CalibParams, passes: &mut Passes) -> DVector<f64> {
    let (p, report) = levenberg_marquardt(params).minimize(FiniteDifferenceProblem(problem));
    passes.record(p.0.jacobians.get(), &report);
    p.0.x
}

/// The same problem with a central finite-difference Jacobian: the
/// benchmark's baseline.
#[derive(Debug, Clone)]
struct FiniteDifferenceProblem<'a>(LegProblem<'a>);

impl LeastSquaresProblem<f64, Dyn, Dyn> for FiniteDifferenceProblem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.0.x.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.0.x.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        Some(self.0.evaluate(false).0)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        self.0.jacobians.set(self.0.jacobians.get() + 1);
        let mut p = self.0.clone();
        Some(central_differences(&self.0.x, |x| {
            p.x.copy_from(x);
            p.evaluate(false).0
        }))
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{limit_observations, SynthSpec};
    use crate::calibrate;
    use jointfree_scene::Scenario;

    /// Mutation: ∂|d|²/∂A with the wrong sign (`2 d` for `−2 d` in
    /// `PairsProblem::eval`) leaves leg 0 1.14σ from ours on A: fails 0.5σ.
    #[test]
    fn literal_eq30_over_pairs_finds_the_same_parameters() {
        // Eq. 30 over all 2 x 496 pairs is least squares on squared lengths with
        // free L_s²; ours fits the lengths (the ML weighting for stop scatter).
        // On the same data they agree well inside the uncertainty.
        let s = Scenario::default_scenario();
        let d = limit_observations(&s.true_model(), &s.true_limits(), &s.home_pose(), &SynthSpec { seed: 5, ..SynthSpec::default() }).expect("limit poses reachable");
        let obs = d.with_true_poses();
        let ours = calibrate(&obs, &CalibParams { method: Method::JointFree, ..CalibParams::default() }).expect("calibrates");
        let (pairs, _) = eq30_pairs_all(&obs, 1e-12).expect("pairs");
        for (l, p) in ours.legs.iter().zip(&pairs) {
            assert_eq!(p.pairs, 2 * 32 * 31 / 2);
            let da = (l.a - p.a).norm() / l.sigma_a.norm();
            let db = (l.b - p.b).norm() / l.sigma_b.norm();
            assert!(da < 0.5 && db < 0.5, "leg {}: eq. 30 differs by {da:.2}σ on A, {db:.2}σ on B", l.leg);
        }
        // And finite-difference Jacobians reach the same minimum.
        let fd = calibrate_finite_differences(&obs, &CalibParams::default()).expect("fd");
        for (l, f) in ours.legs.iter().zip(&fd.legs) {
            assert!((l.a - f.a).norm() < 1e-8 && (l.b - f.b).norm() < 1e-8);
        }
    }
}
