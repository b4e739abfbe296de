//! The per-leg least-squares problem: residuals, analytic Jacobian, and the
//! Huber loss in square-root form so that Levenberg-Marquardt minimises the
//! robust cost itself.

use std::cell::Cell;

use jointfree_kinematics::limits::LegState;
use jointfree_kinematics::LegLimits;
use levenberg_marquardt::LeastSquaresProblem;
use nalgebra::{DMatrix, DVector, Dyn, Matrix3, Owned, Vector3};

use crate::{Method, Observation, Param};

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

/// What the methods differ in, in one place: the images each can use,
/// its unknowns, and what each residual compares the leg length with.
/// (The closed-form start, `linear.rs`, has its own linearised design.)
impl Method {
    /// The joint limits a leg's lengths are unknowns for: those the leg is
    /// held at in some image (joint-free); none for the other methods.
    pub(crate) fn sides(self, obs: &[Observation], leg: usize) -> Vec<LegState> {
        match self {
            Method::JointFree => [LegState::Min, LegState::Max].into_iter().filter(|s| obs.iter().any(|o| o.legs[leg] == *s)).collect(),
            Method::Joints | Method::InverseModel => Vec::new(),
        }
    }

    /// What image `o` gives leg `leg`: the index of its limit among
    /// `sides` and the joint value; `None` where the method cannot use it
    /// (joint-free: the leg is not at a limit; joints: no reading; IKM:
    /// neither a reading nor a nominal limit value).
    pub(crate) fn reading(self, o: &Observation, leg: usize, sides: &[LegState], nominal_limits: Option<LegLimits>) -> Option<(usize, f64)> {
        match self {
            Method::JointFree => Some((sides.iter().position(|s| *s == o.legs[leg])?, 0.0)),
            Method::Joints => Some((0, o.joints?[leg])),
            Method::InverseModel => {
                let q = match (o.joints, o.legs[leg], nominal_limits) {
                    (Some(j), _, _) => j[leg],
                    (None, LegState::Min, Some(l)) => l.min[leg],
                    (None, LegState::Max, Some(l)) => l.max[leg],
                    _ => return None,
                };
                Some((0, q))
            }
        }
    }

    /// The unknowns of one leg in solver order: A, B, then the method's
    /// own (joint-free: one length per limit of `sides`, in that order).
    pub(crate) fn unknowns(self, sides: &[LegState]) -> Vec<Param> {
        let mut u = Param::POINTS.to_vec();
        match self {
            Method::JointFree => u.extend(sides.iter().map(|s| if *s == LegState::Min { Param::QMin } else { Param::QMax })),
            Method::Joints => u.push(Param::Q0),
            Method::InverseModel => {}
        }
        u
    }

    /// Number of unknowns beyond A and B, for `sides` limits.
    pub(crate) fn extra_count(self, sides: usize) -> usize {
        match self {
            Method::JointFree => sides,
            Method::Joints => 1,
            Method::InverseModel => 0,
        }
    }

    /// What the row's leg length should be at the leg's unknowns `x`, and
    /// the index of the unknown it moves with one for one (if any).
    #[inline]
    pub(crate) fn target(self, row: &Row, x: &[f64]) -> (f64, Option<usize>) {
        match self {
            Method::JointFree => (x[6 + row.side], Some(6 + row.side)),
            Method::Joints => (row.q + x[6], Some(6)),
            Method::InverseModel => (row.q, None),
        }
    }

    /// The extra unknowns that best fit the modelled `lengths` of the
    /// rows: each limit's mean length (joint-free), the mean of length
    /// minus reading (joints).
    pub(crate) fn extras_from_lengths(self, rows: &[Row], lengths: &[f64], sides: usize) -> Vec<f64> {
        let mean = |sel: &dyn Fn(&Row) -> bool, f: &dyn Fn(usize) -> f64| {
            let (mut s, mut n) = (0.0, 0usize);
            for (j, row) in rows.iter().enumerate() {
                if sel(row) {
                    s += f(j);
                    n += 1;
                }
            }
            s / n.max(1) as f64
        };
        match self {
            Method::JointFree => (0..sides).map(|s| mean(&|r: &Row| r.side == s, &|j| lengths[j])).collect(),
            Method::Joints => vec![mean(&|_| true, &|j| lengths[j] - rows[j].q)],
            Method::InverseModel => vec![],
        }
    }
}

/// One row's raw residual (modelled minus expected length, m) at the
/// leg's unknowns `x` (A, B, the method's extras), its gradient on A and
/// B, and the unknown whose derivative is −1 (if any). The per-leg and the
/// joint problems both evaluate their rows here.
#[inline]
pub(crate) fn leg_eval(row: &Row, method: Method, x: &[f64]) -> (f64, [f64; 6], Option<usize>) {
    let a = Vector3::new(x[0], x[1], x[2]);
    let b = Vector3::new(x[3], x[4], x[5]);
    let d = row.leg_vector(&a, &b);
    let len = d.norm();
    let (target, extra) = method.target(row, x);
    // ∂|d|/∂A = −uᵀ, ∂|d|/∂B = uᵀR.
    let u = d / len;
    let ub = row.r.transpose() * u;
    (len - target, [-u.x, -u.y, -u.z, ub.x, ub.y, ub.z], extra)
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

    /// Unweighted residuals (modelled minus expected length), metres.
    pub fn raw_residuals(&self) -> DVector<f64> {
        DVector::from_iterator(self.rows.len(), self.rows.iter().map(|row| leg_eval(row, self.method, self.x.as_slice()).0))
    }

    /// Weighted, robustified residuals and optionally their Jacobian.
    pub fn evaluate(&self, want_jacobian: bool) -> (DVector<f64>, Option<DMatrix<f64>>) {
        let m = self.rows.len();
        let n = self.x.len();
        let mut res = DVector::zeros(m);
        let mut jac = if want_jacobian { Some(DMatrix::zeros(m, n)) } else { None };
        for (j, row) in self.rows.iter().enumerate() {
            let (e, grad, extra) = leg_eval(row, self.method, self.x.as_slice());
            let (rt, de) = huber_sqrt(row.w * e, self.huber);
            res[j] = rt;
            if let Some(jac) = jac.as_mut() {
                let s = row.w * de;
                for (k, g) in grad.iter().enumerate() {
                    jac[(j, k)] = s * g;
                }
                if let Some(c) = extra {
                    jac[(j, c)] = -s;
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

/// Central differences of `f` at `x` with steps scaled to the parameters
/// (the tests' check of the analytic Jacobians, the baseline's Jacobian).
#[cfg(any(test, feature = "bench"))]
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

    /// Mutation: ∂|d|/∂B with `R u` for `Rᵀu` (`leg_eval`) fails the finite
    /// differences (1e-7).
    #[test]
    fn analytic_jacobian_matches_finite_differences() {
        for method in [Method::JointFree, Method::Joints, Method::InverseModel] {
            for huber in [None, Some(1.0)] {
                let rows = rows(method);
                let mut x = vec![0.15, -0.1, 1.3, 0.1, 0.12, 0.01];
                x.extend([0.33, 0.36][..method.extra_count(2)].iter());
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

    /// Mutation: the tail's derivative `1/r̃` for `k/r̃` fails the numerical
    /// derivative (1e-6).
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
