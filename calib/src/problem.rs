//! The per-leg least-squares problem: residuals, analytic Jacobian, and the
//! Huber loss in square-root form so that Levenberg-Marquardt minimises the
//! robust cost itself.

use std::cell::Cell;

use levenberg_marquardt::LeastSquaresProblem;
use nalgebra::{DMatrix, DVector, Dyn, Matrix3, Owned, Vector3};

use crate::Method;

/// One image as seen by one leg.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Row {
    /// Index of the image in the input.
    pub image: usize,
    pub r: Matrix3<f64>,
    pub t: Vector3<f64>,
    /// Joint-free: index of the limit's length among the extra parameters.
    pub side: usize,
    /// Joint value (Joints, InverseModel).
    pub q: f64,
    /// 1 / σ of the residual.
    pub w: f64,
    /// Variance of the residual due to the pose error, m².
    pub pose_var: f64,
    /// Pose covariance (δt, δθ) if known.
    pub cov: Option<nalgebra::Matrix6<f64>>,
}

impl Row {
    /// Leg vector `R B + t − A` in the fixed frame.
    #[inline]
    pub fn leg_vector(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> Vector3<f64> {
        self.r * b + self.t - a
    }
}

/// Number of extra (non-point) parameters.
pub(crate) fn extra_count(method: Method, sides: usize) -> usize {
    match method {
        Method::JointFree => sides,
        Method::Joints => 1,
        Method::InverseModel => 0,
    }
}

/// Square-root Huber: `r̃ = sign(e)·sqrt(2ρ(e))`, so `½ r̃²` is the Huber cost,
/// with `dr̃/de`.
#[inline]
pub(crate) fn huber_sqrt(e: f64, k: Option<f64>) -> (f64, f64) {
    match k {
        Some(k) if e.abs() > k => {
            let rt = (2.0 * k * e.abs() - k * k).sqrt();
            (rt.copysign(e), k / rt)
        }
        _ => (e, 1.0),
    }
}

#[derive(Debug, Clone)]
pub(crate) struct LegProblem<'a> {
    pub rows: &'a [Row],
    pub method: Method,
    pub x: DVector<f64>,
    /// Huber threshold in weighted-residual units.
    pub huber: Option<f64>,
    pub jacobians: Cell<usize>,
}

impl<'a> LegProblem<'a> {
    pub fn new(rows: &'a [Row], method: Method, x: DVector<f64>, huber: Option<f64>) -> Self {
        Self { rows, method, x, huber, jacobians: Cell::new(0) }
    }

    fn a(&self) -> Vector3<f64> {
        Vector3::new(self.x[0], self.x[1], self.x[2])
    }
    fn b(&self) -> Vector3<f64> {
        Vector3::new(self.x[3], self.x[4], self.x[5])
    }

    /// What the leg length should be in this row.
    #[inline]
    fn target(&self, row: &Row) -> f64 {
        match self.method {
            Method::JointFree => self.x[6 + row.side],
            Method::Joints => row.q + self.x[6],
            Method::InverseModel => row.q,
        }
    }

    /// Unweighted residuals (modelled minus expected length), metres.
    pub fn raw_residuals(&self) -> DVector<f64> {
        let (a, b) = (self.a(), self.b());
        DVector::from_iterator(self.rows.len(), self.rows.iter().map(|row| row.leg_vector(&a, &b).norm() - self.target(row)))
    }

    /// Weighted, robustified residuals and optionally their Jacobian.
    pub fn evaluate(&self, want_jacobian: bool) -> (DVector<f64>, Option<DMatrix<f64>>) {
        let (a, b) = (self.a(), self.b());
        let m = self.rows.len();
        let n = self.x.len();
        let mut res = DVector::zeros(m);
        let mut jac = if want_jacobian { Some(DMatrix::zeros(m, n)) } else { None };
        for (j, row) in self.rows.iter().enumerate() {
            let d = row.leg_vector(&a, &b);
            let len = d.norm();
            let e = row.w * (len - self.target(row));
            let (rt, de) = huber_sqrt(e, self.huber);
            res[j] = rt;
            if let Some(jac) = jac.as_mut() {
                let u = d / len;
                let s = row.w * de;
                // ∂|d|/∂A = −uᵀ, ∂|d|/∂B = uᵀR.
                let ub = row.r.transpose() * u;
                for k in 0..3 {
                    jac[(j, k)] = -s * u[k];
                    jac[(j, 3 + k)] = s * ub[k];
                }
                match self.method {
                    Method::JointFree => jac[(j, 6 + row.side)] = -s,
                    Method::Joints => jac[(j, 6)] = -s,
                    Method::InverseModel => {}
                }
            }
        }
        (res, jac)
    }

}

impl LeastSquaresProblem<f64, Dyn, Dyn> for LegProblem<'_> {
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
        Some(self.evaluate(false).0)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        self.jacobians.set(self.jacobians.get() + 1);
        self.evaluate(true).1
    }
}

/// The same problem with a central finite-difference Jacobian: the
/// benchmark's baseline and an independent check of the analytic one.
#[derive(Debug, Clone)]
pub(crate) struct FiniteDifferenceProblem<'a>(pub LegProblem<'a>);

/// Central differences of `f` at `x` with steps scaled to the parameters.
pub(crate) fn central_differences(x: &DVector<f64>, mut f: impl FnMut(&DVector<f64>) -> DVector<f64>) -> DMatrix<f64> {
    let m = f(x).len();
    let mut jac = DMatrix::zeros(m, x.len());
    let mut xp = x.clone();
    for k in 0..x.len() {
        let h = 1e-6 * x[k].abs().max(1e-2);
        xp[k] = x[k] + h;
        let fp = f(&xp);
        xp[k] = x[k] - h;
        let fm = f(&xp);
        xp[k] = x[k];
        jac.set_column(k, &((fp - fm) / (2.0 * h)));
    }
    jac
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_kinematics::se3::pose_from_vectors;
    use rand::{Rng, SeedableRng};

    fn rows(method: Method) -> Vec<Row> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        (0..20)
            .map(|j| {
                let t = Vector3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), 1.0 + rng.random_range(-0.05..0.05));
                let w = Vector3::new(3.1 + rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1));
                let p = pose_from_vectors(t, w);
                Row {
                    image: j,
                    r: *p.rotation.to_rotation_matrix().matrix(),
                    t: p.translation.vector,
                    side: j % 2,
                    q: if method == Method::JointFree { 0.0 } else { rng.random_range(0.2..0.4) },
                    w: rng.random_range(0.5..2.0) * 1e5,
                    pose_var: 0.0,
                    cov: None,
                }
            })
            .collect()
    }

    #[test]
    fn analytic_jacobian_matches_finite_differences() {
        for method in [Method::JointFree, Method::Joints, Method::InverseModel] {
            for huber in [None, Some(1.0)] {
                let rows = rows(method);
                let mut x = vec![0.15, -0.1, 1.3, 0.1, 0.12, 0.01];
                x.extend([0.33, 0.36][..extra_count(method, 2)].iter());
                let p = LegProblem::new(&rows, method, DVector::from_vec(x), huber);
                let (_, jac) = p.evaluate(true);
                let jac = jac.expect("asked for it");
                let mut q = p.clone();
                let fd = central_differences(&p.x, |x| {
                    q.x.copy_from(x);
                    q.evaluate(false).0
                });
                let rel = (&jac - &fd).norm() / jac.norm();
                assert!(rel < 1e-7, "{method} huber {huber:?}: relative Jacobian error {rel:e}");
                // With a 1 m threshold nothing is clipped; with 1.0 in weighted
                // units (10 µm) most rows are: both branches were exercised.
                if huber.is_some() {
                    let clipped = p.raw_residuals().iter().zip(&rows).filter(|(e, r)| (*e * r.w).abs() > 1.0).count();
                    assert!(clipped > 5, "{clipped} rows in the Huber tail");
                }
                // And the crate's own numerical differentiation agrees.
                let mut c = p.clone();
                let nd = levenberg_marquardt::differentiate_numerically(&mut c).expect("finite");
                let rel = (&jac - &nd).norm() / jac.norm();
                assert!(rel < 1e-6, "{method}: crate finite differences differ by {rel:e}");
            }
        }
    }

    #[test]
    fn huber_sqrt_gives_the_huber_cost() {
        let k = 1.5;
        for e in [-4.0, -1.5, -0.3, 0.0, 0.7, 1.5, 2.0, 10.0] {
            let (rt, d) = huber_sqrt(e, Some(k));
            let rho: f64 = if e.abs() <= k { 0.5 * e * e } else { k * e.abs() - 0.5 * k * k };
            assert!((0.5 * rt * rt - rho).abs() < 1e-12, "e = {e}");
            let h = 1e-6;
            let fd = (huber_sqrt(e + h, Some(k)).0 - huber_sqrt(e - h, Some(k)).0) / (2.0 * h);
            assert!((fd - d).abs() < 1e-6, "derivative at {e}: {d} vs {fd}");
        }
    }
}
