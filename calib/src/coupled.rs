//! Joint refinement of the six legs by generalised least squares.
//!
//! An image's pose error `n_j` (covariance Σ_j) moves the six modelled
//! lengths together, by `G_j n_j` with `G_j` the rows `∂q_i/∂pose`. The six
//! residuals of image j therefore have the covariance
//! `C_j = diag(σ_e,i²) + G_j Σ_j G_jᵀ`, not a diagonal one: whitening each
//! image's residual vector by `C_j^{-1/2}` lets the other legs of the same
//! image cancel the shared pose error in its poorly measured directions
//! (depth and tilt for a camera), which per-leg weights cannot do. The
//! per-leg solutions are the start; `σ_e,i` (stop repeatability, encoder
//! noise) are their variance components.

use nalgebra::{DMatrix, DVector};

use crate::problem::{leg_eval, Row};
use crate::solve::{identifiability_from_covariance, length_gradient};
use crate::{CalibError, CalibParams, ImageResidual, LegCalibration, Method, Observation};

#[derive(Debug)]
struct Group {
    /// (leg, row index in that leg's rows)
    entries: Vec<(usize, usize)>,
    linv: DMatrix<f64>,
    /// The weight matrix C⁻¹ = L⁻ᵀ L⁻¹.
    w: DMatrix<f64>,
    /// Marginal standard deviation of each entry's residual.
    sd: Vec<f64>,
}

#[derive(Debug)]
pub(crate) struct CoupledProblem<'a> {
    rows: &'a [Vec<Row>],
    groups: &'a [Group],
    offsets: Vec<usize>,
    method: Method,
    x: DVector<f64>,
    m: usize,
}

impl CoupledProblem<'_> {
    fn evaluate(&self, want_jacobian: bool) -> (DVector<f64>, Option<DMatrix<f64>>) {
        let p = self.x.len();
        let mut res = DVector::zeros(self.m);
        let mut jac = want_jacobian.then(|| DMatrix::zeros(self.m, p));
        let mut at = 0;
        for g in self.groups {
            let n = g.entries.len();
            let mut e = DVector::zeros(n);
            for (k, &(leg, r)) in g.entries.iter().enumerate() {
                let off = self.offsets[leg];
                let (ek, grad, extra) = leg_eval(&self.rows[leg][r], self.method, &self.x.as_slice()[off..]);
                e[k] = ek;
                if let Some(jac) = jac.as_mut() {
                    // Whitened Jacobian: column c gets linv[:, k] * ∂e_k/∂x_c.
                    for row in 0..n {
                        let l = g.linv[(row, k)];
                        if l == 0.0 {
                            continue;
                        }
                        for (c, gc) in grad.iter().enumerate() {
                            jac[(at + row, off + c)] += l * gc;
                        }
                        if let Some(xc) = extra {
                            jac[(at + row, off + xc)] -= l;
                        }
                    }
                }
            }
            res.rows_mut(at, n).copy_from(&(&g.linv * e));
            at += n;
        }
        (res, jac)
    }
}

impl CoupledProblem<'_> {
    /// Cost ½ Σ eᵀWe, normal matrix JᵀWJ and gradient JᵀWe, from the block
    /// structure (each raw residual depends on its own leg's 6 + 1 parameters).
    fn normal_equations(&self) -> (f64, DMatrix<f64>, DVector<f64>) {
        let p = self.x.len();
        let mut h = DMatrix::zeros(p, p);
        let mut g = DVector::zeros(p);
        let mut cost = 0.0;
        for grp in self.groups {
            let n = grp.entries.len();
            let mut e = DVector::zeros(n);
            let mut idx = vec![[0usize; 7]; n];
            let mut val = vec![[0.0f64; 7]; n];
            let mut cnt = vec![6usize; n];
            for (k, &(leg, r)) in grp.entries.iter().enumerate() {
                let off = self.offsets[leg];
                let (ek, grad, extra) = leg_eval(&self.rows[leg][r], self.method, &self.x.as_slice()[off..]);
                e[k] = ek;
                for c in 0..6 {
                    idx[k][c] = off + c;
                    val[k][c] = grad[c];
                }
                if let Some(xc) = extra {
                    idx[k][6] = off + xc;
                    val[k][6] = -1.0;
                    cnt[k] = 7;
                }
            }
            let we = &grp.w * &e;
            cost += 0.5 * e.dot(&we);
            for a in 0..n {
                for s in 0..cnt[a] {
                    g[idx[a][s]] += val[a][s] * we[a];
                }
                for b in 0..n {
                    let wab = grp.w[(a, b)];
                    for s in 0..cnt[a] {
                        let f = wab * val[a][s];
                        for t in 0..cnt[b] {
                            h[(idx[a][s], idx[b][t])] += f * val[b][t];
                        }
                    }
                }
            }
        }
        (cost, h, g)
    }

    fn cost(&self) -> f64 {
        0.5 * self.evaluate(false).0.norm_squared()
    }
}

/// How the coupled problem is minimised from its current `x`, given the
/// tolerance and the iteration budget: returns (iterations, converged, why).
pub(crate) type Minimizer = fn(&mut CoupledProblem<'_>, f64, usize) -> (usize, bool, String);

/// Marquardt's method on the normal equations (P x P): the problem's
/// Jacobian is block-sparse before whitening, so this is an order of
/// magnitude cheaper than a dense QR of the 384 x 48 whitened Jacobian
/// (the `levenberg-marquardt` crate's way, the cross-check in the tests).
pub(crate) fn marquardt(problem: &mut CoupledProblem<'_>, tol: f64, max_iterations: usize) -> (usize, bool, String) {
    let mut lambda = 1e-4;
    let (mut cost, mut h, mut g) = problem.normal_equations();
    for it in 1..=max_iterations {
        let x_old = problem.x.clone();
        let step = loop {
            let mut a = h.clone();
            for i in 0..a.nrows() {
                a[(i, i)] += lambda * h[(i, i)].max(1e-300);
            }
            let Some(ch) = a.cholesky() else {
                lambda *= 10.0;
                if lambda > 1e12 {
                    return (it, false, "normal equations not positive definite".into());
                }
                continue;
            };
            let delta = ch.solve(&(-&g));
            problem.x = &x_old + &delta;
            let c = problem.cost();
            if c.is_finite() && c <= cost {
                lambda = (lambda * 0.1).max(1e-12);
                break Some((delta, c));
            }
            problem.x.copy_from(&x_old);
            lambda *= 10.0;
            if lambda > 1e12 {
                break None;
            }
        };
        let Some((delta, c)) = step else {
            // No decrease possible: at the minimum to machine precision.
            return (it, true, "converged (no further decrease)".into());
        };
        let decrease = cost - c;
        let (c2, h2, g2) = problem.normal_equations();
        cost = c2;
        h = h2;
        g = g2;
        if delta.norm() <= tol * (x_old.norm() + tol) || decrease <= tol * cost {
            return (it, true, "converged".into());
        }
    }
    (max_iterations, false, "iteration limit".into())
}

pub(crate) fn refine(
    obs: &[Observation],
    params: &CalibParams,
    legs: &mut [LegCalibration],
    rows: &[Vec<Row>],
    minimize: Minimizer,
) -> Result<(), CalibError> {
    let mut offsets = Vec::with_capacity(legs.len());
    let mut x = Vec::new();
    for l in legs.iter() {
        offsets.push(x.len());
        x.extend(l.parameters.iter());
    }
    let x = DVector::from_vec(x);
    // Group the rows by image.
    let mut by_image: Vec<Vec<(usize, usize)>> = vec![Vec::new(); obs.len()];
    for (leg, rs) in rows.iter().enumerate() {
        for (k, r) in rs.iter().enumerate() {
            by_image[r.image].push((leg, k));
        }
    }
    // Pose part of each image's residual covariance, P_j = G_j Σ_j G_jᵀ.
    let entries: Vec<Vec<(usize, usize)>> = by_image.into_iter().filter(|e| !e.is_empty()).collect();
    let pose_parts: Vec<DMatrix<f64>> = entries
        .iter()
        .map(|entries| {
            let n = entries.len();
            let grads: Vec<_> = entries
                .iter()
                .map(|&(leg, k)| {
                    let l = &legs[leg];
                    length_gradient(&rows[leg][k], &l.a, &l.b)
                })
                .collect();
            let cov = rows[entries[0].0][entries[0].1].cov;
            DMatrix::from_fn(n, n, |i, j| cov.map_or(0.0, |s| (grads[i].transpose() * s * grads[j])[0]))
        })
        .collect();
    // One variance component σ_e² common to the legs (the stops, or the
    // encoders, are alike), found so that χ² = dof in the coupled model:
    // with P_j = Q Λ Qᵀ, χ²_j(σ²) = Σ_k (Qᵀe_j)_k² / (σ² + λ_k).
    let raw = |x: &DVector<f64>| -> Vec<DVector<f64>> {
        entries
            .iter()
            .map(|en| {
                DVector::from_iterator(
                    en.len(),
                    en.iter().map(|&(leg, r)| leg_eval(&rows[leg][r], params.method, &x.as_slice()[offsets[leg]..]).0),
                )
            })
            .collect()
    };
    let eigs: Vec<_> = pose_parts.iter().map(|p| p.clone().symmetric_eigen()).collect();
    let m: usize = entries.iter().map(|e| e.len()).sum();
    let p = x.len();
    let dof = (m - p) as f64;
    let variance_component = |e: &[DVector<f64>]| -> f64 {
        let proj: Vec<(DVector<f64>, DVector<f64>)> =
            eigs.iter().zip(e).map(|(eg, e)| ((eg.eigenvectors.transpose() * e).map(|v| v * v), eg.eigenvalues.map(|l| l.max(0.0)))).collect();
        let chi2 = |s2: f64| proj.iter().map(|(q, l)| q.iter().zip(l.iter()).map(|(q, l)| q / (s2 + l).max(1e-300)).sum::<f64>()).sum::<f64>();
        let total: f64 = e.iter().map(|v| v.norm_squared()).sum();
        let hi = total / dof + 1e-300;
        if chi2(hi) > dof {
            return hi;
        }
        crate::solve::bisect_down(0.0, hi, 200, |s2| chi2(s2) > dof)
    };
    let build = |s2: f64| -> Result<Vec<Group>, CalibError> {
        entries
            .iter()
            .zip(&pose_parts)
            .map(|(en, pp)| {
                let n = en.len();
                let mut c = pp.clone();
                for i in 0..n {
                    c[(i, i)] += s2;
                }
                let reg = 1e-12 * c.diagonal().max().max(1e-30);
                for i in 0..n {
                    c[(i, i)] += reg;
                }
                let sd = (0..n).map(|i| c[(i, i)].sqrt()).collect();
                let image = rows[en[0].0][en[0].1].image;
                let failed = |what: &str| CalibError::JointRefinementFailed { reason: format!("image {image}: {what}") };
                let chol = c.cholesky().ok_or_else(|| failed("residual covariance not positive definite"))?;
                let linv = chol.l().try_inverse().ok_or_else(|| failed("singular residual covariance"))?;
                let w = linv.transpose() * &linv;
                Ok(Group { entries: en.clone(), linv, w, sd })
            })
            .collect()
    };
    let mut x = x;
    let mut s2e = variance_component(&raw(&x));
    let mut iterations = 0;
    let mut groups = build(s2e)?;
    let mut outcome = (false, String::new());
    // Two rounds: solve with the current σ_e², re-estimate it at the solution.
    for round in 0..2 {
        let mut problem = CoupledProblem { rows, groups: &groups, offsets: offsets.clone(), method: params.method, x: x.clone(), m };
        let (it, ok, why) = minimize(&mut problem, params.tolerance, params.patience);
        iterations += it;
        outcome = (ok, why);
        x = problem.x;
        if round == 0 {
            s2e = variance_component(&raw(&x));
            groups = build(s2e)?;
        }
    }
    for l in legs.iter_mut() {
        l.extra_sigma = s2e.sqrt();
    }
    let problem = CoupledProblem { rows, groups: &groups, offsets: offsets.clone(), method: params.method, x, m };
    let (cost, h, _) = problem.normal_equations();
    let s2 = 2.0 * cost / dof;
    // Covariance s² (JᵀWJ)⁻¹, by eigen-decomposition so that a direction the
    // data miss shows up as a huge σ rather than a failure.
    let eig = h.symmetric_eigen();
    let lmax = eig.eigenvalues.max();
    let mut cov = DMatrix::zeros(p, p);
    for k in 0..p {
        let l = eig.eigenvalues[k];
        if l > 1e-14 * lmax {
            let v = eig.eigenvectors.column(k);
            cov += v * v.transpose() * (s2 / l);
        }
    }
    let x = problem.x.clone();
    let (converged, why) = outcome;
    for (leg, l) in legs.iter_mut().enumerate() {
        let off = offsets[leg];
        let pl = l.parameters.len();
        l.set_solution(x.rows(off, pl).into_owned(), cov.view((off, off), (pl, pl)).into_owned(), obs, params.method);
        l.sigma0 = s2.sqrt();
        l.identifiability = identifiability_from_covariance(&l.covariance, l.sigma0, &l.unknowns);
        l.iterations += iterations;
        l.converged = l.converged && converged;
        l.termination = format!("{} (joint refinement: {why})", l.termination);
    }
    // Residuals, normalised by their marginal standard deviations.
    let s = s2.sqrt();
    let mut sq = vec![0.0; legs.len()];
    for g in &groups {
        for (k, &(leg, r)) in g.entries.iter().enumerate() {
            let off = offsets[leg];
            let (e, _, _) = leg_eval(&rows[leg][r], params.method, &x.as_slice()[off..]);
            let normalized = if s > 0.0 { e / (g.sd[k] * s) } else { 0.0 };
            let out = &mut legs[leg].residuals[r];
            *out = ImageResidual { image: out.image, residual: e, normalized, outlier: normalized.abs() > params.outlier_threshold };
            sq[leg] += e * e;
        }
    }
    for (leg, l) in legs.iter_mut().enumerate() {
        l.rms_residual = (sq[leg] / l.residuals.len().max(1) as f64).sqrt();
    }
    if x.iter().chain(cov.iter()).any(|v| !v.is_finite()) {
        return Err(CalibError::JointRefinementFailed { reason: "non-finite solution".into() });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::central_differences;
    use crate::solve::{calibrate_leg_impl, lm_pass};
    use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
    use nalgebra::{Dyn, Owned};
    use std::cell::Cell;

    /// The coupled problem for the `levenberg-marquardt` crate, on the
    /// whitened residuals: the cross-check of [`marquardt`].
    struct Crate<'p, 'a> {
        p: &'p mut CoupledProblem<'a>,
        jacobians: Cell<usize>,
    }

    impl LeastSquaresProblem<f64, Dyn, Dyn> for Crate<'_, '_> {
        type ResidualStorage = Owned<f64, Dyn>;
        type JacobianStorage = Owned<f64, Dyn, Dyn>;
        type ParameterStorage = Owned<f64, Dyn>;
        fn set_params(&mut self, x: &DVector<f64>) {
            self.p.x.copy_from(x);
        }
        fn params(&self) -> DVector<f64> {
            self.p.x.clone()
        }
        fn residuals(&self) -> Option<DVector<f64>> {
            Some(self.p.evaluate(false).0)
        }
        fn jacobian(&self) -> Option<DMatrix<f64>> {
            self.jacobians.set(self.jacobians.get() + 1);
            self.p.evaluate(true).1
        }
    }

    /// A [`Minimizer`] by the crate.
    fn crate_lm(problem: &mut CoupledProblem<'_>, tol: f64, patience: usize) -> (usize, bool, String) {
        let lm = LevenbergMarquardt::new().with_ftol(tol).with_xtol(tol).with_gtol(tol).with_patience(patience);
        let (done, rep) = lm.minimize(Crate { p: problem, jacobians: Cell::new(0) });
        (done.jacobians.get(), rep.termination.was_successful(), format!("{:?}", rep.termination))
    }
    use crate::synth::{limit_observations, PnpNoise, SynthSpec};

    fn setup(method: Method) -> (Vec<Observation>, CalibParams, Vec<LegCalibration>, Vec<Vec<Row>>) {
        let s = jointfree_scene::Scenario::default_scenario();
        let spec = SynthSpec { pnp: Some(PnpNoise { camera: s.camera_model(), pattern: s.pattern(), pixel_sigma: 0.01 }), seed: 3, ..SynthSpec::default() };
        let d = limit_observations(&s.true_model(), &s.true_limits(), &s.home_pose(), &spec).expect("reachable");
        let params = CalibParams { method, ..CalibParams::default() };
        let (legs, rows) = (0..6).map(|i| calibrate_leg_impl(&d.observations, i, &params, lm_pass).expect("leg")).unzip();
        (d.observations, params, legs, rows)
    }

    /// Mutation: the limit length's derivative +1 for −1 in
    /// `normal_equations` fails JᵀWJ against the dense product (1e-10).
    #[test]
    fn normal_equations_match_the_whitened_jacobian_and_finite_differences() {
        for method in [Method::JointFree, Method::Joints] {
            let (obs, params, mut legs, rows) = setup(method);
            refine(&obs, &params, &mut legs, &rows, marquardt).expect("refines");
            // Rebuild a problem at a perturbed point and compare the three.
            let mut offsets = vec![];
            let mut x = vec![];
            for l in &legs {
                offsets.push(x.len());
                x.extend(l.parameters.iter().map(|v| v + 1e-5));
            }
            let mut by_image = vec![vec![]; obs.len()];
            for (leg, rs) in rows.iter().enumerate() {
                for (k, r) in rs.iter().enumerate() {
                    by_image[r.image].push((leg, k));
                }
            }
            // An arbitrary SPD weight per image exercises the coupling.
            let groups: Vec<Group> = by_image
                .into_iter()
                .map(|entries| {
                    let n = entries.len();
                    let c = DMatrix::from_fn(n, n, |i, j| if i == j { 2e-10 } else { 0.5e-10 / (1.0 + (i + j) as f64) });
                    let linv = c.clone().cholesky().expect("spd").l().try_inverse().expect("invertible");
                    let w = linv.transpose() * &linv;
                    Group { entries, linv, w, sd: vec![1.0; n] }
                })
                .collect();
            let m = groups.iter().map(|g| g.entries.len()).sum();
            let mut p = CoupledProblem { rows: &rows, groups: &groups, offsets, method, x: DVector::from_vec(x), m };
            let (res, jac) = p.evaluate(true);
            let jac = jac.expect("jacobian");
            let x0 = p.x.clone();
            let fd = central_differences(&x0, |x| {
                p.x.copy_from(x);
                p.evaluate(false).0
            });
            p.x.copy_from(&x0);
            let rel = (&jac - &fd).norm() / jac.norm();
            assert!(rel < 1e-6, "{method}: whitened Jacobian vs finite differences {rel:e}");
            let (cost, h, g) = p.normal_equations();
            assert!((cost - 0.5 * res.norm_squared()).abs() <= 1e-10 * cost);
            let h_dense = jac.transpose() * &jac;
            let g_dense = jac.transpose() * &res;
            assert!((&h - &h_dense).norm() <= 1e-10 * h_dense.norm(), "{method}: JᵀWJ");
            assert!((&g - &g_dense).norm() <= 1e-9 * g_dense.norm(), "{method}: JᵀWe");
        }
    }

    /// Mutation: Marquardt's step up the gradient (`solve(g)` for
    /// `solve(−g)`) stops at its start, away from the crate's minimum (1e-9 m): fails.
    #[test]
    fn marquardt_and_the_crate_reach_the_same_minimum() {
        for method in [Method::JointFree, Method::Joints] {
            let (obs, params, legs, rows) = setup(method);
            let mut a = legs.clone();
            let mut b = legs;
            refine(&obs, &params, &mut a, &rows, marquardt).expect("normal");
            refine(&obs, &params, &mut b, &rows, crate_lm).expect("crate");
            for (la, lb) in a.iter().zip(&b) {
                let d = (&la.parameters - &lb.parameters).norm();
                assert!(d < 1e-9, "{method} leg {}: solvers differ by {d:e} m", la.leg);
                let ds = (la.sigma_a - lb.sigma_a).norm() / la.sigma_a.norm();
                assert!(ds < 1e-6, "{method} leg {}: σ differ by {ds:e}", la.leg);
            }
        }
    }
}
