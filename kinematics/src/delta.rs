//! Clavel's Delta robot in the sensor frames (eq. 7-8): three revolute
//! actuators, each turning an arm of length l_i; a parallelogram forearm of
//! length L_i joins the arm's elbow to the nacelle. The parallelograms keep
//! the nacelle's orientation fixed: it only translates.
//!
//! Per leg i, with `fixed_from_mobile = (R, t)`:
//! the elbow is `C_i(q_i) = A_i + l_i (cos q_i x_i + sin q_i y_i)` (fixed
//! frame) and the implicit model is `‖R B_i + t − C_i(q_i)‖ = L_i` (eq. 8).

use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, Matrix3x6, Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::robot::{Actuator, ActuatorModel};
use crate::{FkOptions, FkSolution, KinematicsError, ParallelMechanism};

/// Number of arms of a Delta robot.
pub const DELTA_LEGS: usize = 3;

/// A Delta robot in the sensor frames (eq. 8). The parameters of leg i,
/// ξ_i = {A_i, x_i, y_i, B_i, l_i, L_i}, are those of eq. 8: `a`, `x`, `y`
/// in the fixed frame, `b` in the mobile frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Delta {
    /// Actuator point A_i (the arm's centre of rotation), fixed frame, metres.
    pub a: [Vector3<f64>; DELTA_LEGS],
    /// Unit vectors of the arm's rotation plane, fixed frame: the arm points
    /// along x_i at q_i = 0 and along y_i at q_i = π/2, so q_i turns about the
    /// actuator axis x_i × y_i.
    pub x: [Vector3<f64>; DELTA_LEGS],
    pub y: [Vector3<f64>; DELTA_LEGS],
    /// Forearm attachment point B_i on the nacelle, mobile frame, metres.
    pub b: [Vector3<f64>; DELTA_LEGS],
    /// Arm length l_i (A_i to the elbow C_i), metres.
    pub arm: [f64; DELTA_LEGS],
    /// Forearm length L_i (C_i to B_i), metres.
    pub forearm: [f64; DELTA_LEGS],
}

/// A symmetric Delta as drawn: the design frames are the base frame (origin
/// at the centre of the actuator circle, z up, the nacelle hanging below)
/// and the nacelle frame (origin at the nacelle centre, axes parallel to
/// the base's). Leg i sits at azimuth φ_i = 120°·i: A_i at `base_radius`
/// along (cos φ_i, sin φ_i, 0), its axis tangent to that circle, x_i radial
/// outwards, y_i straight down (so q_i > 0 lowers the arm); B_i at
/// `nacelle_radius` along the same azimuth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DeltaDesign {
    pub base_radius: f64,
    pub nacelle_radius: f64,
    pub arm: f64,
    pub forearm: f64,
}

impl DeltaDesign {
    pub fn validate(&self) -> Result<(), KinematicsError> {
        let fields = [
            ("base_radius", self.base_radius),
            ("nacelle_radius", self.nacelle_radius),
            ("arm", self.arm),
            ("forearm", self.forearm),
        ];
        for (name, v) in fields {
            // A nacelle of radius 0 (all forearms meeting at one point) is a
            // valid, if unbuildable, limit case.
            let (ok, rule) = if name == "nacelle_radius" { (v >= 0.0, ">= 0") } else { (v > 0.0, "> 0") };
            if !(ok && v.is_finite()) {
                return Err(KinematicsError::InvalidParameter { name, reason: format!("must be finite and {rule}, got {v}") });
            }
        }
        Ok(())
    }

    /// `base_from_nacelle` with every arm at angle `q0`, the nacelle below
    /// the elbows (the working assembly mode); refused where the forearm
    /// cannot reach or the arms would be elbow-in (the IKM's other branch).
    pub fn home(&self, q0: f64) -> Result<Isometry3<f64>, KinematicsError> {
        self.validate()?;
        // Radial and vertical offsets from the elbow to B_i, the same on
        // every leg by symmetry: the nacelle stays on the axis.
        let radial = self.base_radius + self.arm * q0.cos() - self.nacelle_radius;
        let vertical2 = self.forearm * self.forearm - radial * radial;
        if !(q0.is_finite() && vertical2 >= 0.0) {
            return Err(KinematicsError::InvalidParameter { name: "home angle", reason: format!("the forearm cannot reach the nacelle at q0 = {q0} rad") });
        }
        // w·∂C/∂q of the IKM's branch rule, in the leg's (radial, down) plane.
        if q0.sin() * radial + q0.cos() * vertical2.sqrt() <= 0.0 {
            return Err(KinematicsError::InvalidParameter { name: "home angle", reason: format!("the arms are elbow-in at q0 = {q0} rad") });
        }
        let depth = self.arm * q0.sin() + vertical2.sqrt();
        Ok(Isometry3::from_parts(Translation3::new(0.0, 0.0, -depth), nalgebra::UnitQuaternion::identity()))
    }
}

/// Coordinates in a new frame: points by the whole isometry, directions by
/// its rotation only.
fn moved(v: &[Vector3<f64>; DELTA_LEGS], frame: &Isometry3<f64>, is_point: bool) -> [Vector3<f64>; DELTA_LEGS] {
    v.map(|p| if is_point { frame.transform_point(&p.into()).coords } else { frame.transform_vector(&p) })
}

impl Delta {
    /// A Delta from its eq. 8 parameters, refused unless every length is
    /// finite and positive and each (x_i, y_i) is orthonormal.
    pub fn new(
        a: [Vector3<f64>; DELTA_LEGS],
        x: [Vector3<f64>; DELTA_LEGS],
        y: [Vector3<f64>; DELTA_LEGS],
        b: [Vector3<f64>; DELTA_LEGS],
        arm: [f64; DELTA_LEGS],
        forearm: [f64; DELTA_LEGS],
    ) -> Result<Self, KinematicsError> {
        let d = Self { a, x, y, b, arm, forearm };
        d.validate()?;
        Ok(d)
    }

    /// The design placed in the sensor frames: `fixed_from_base` and
    /// `mobile_from_nacelle` are where the design frames sit in them.
    pub fn from_design(
        design: &DeltaDesign,
        fixed_from_base: &Isometry3<f64>,
        mobile_from_nacelle: &Isometry3<f64>,
    ) -> Result<Self, KinematicsError> {
        design.validate()?;
        let azimuth = |i: usize| {
            let phi = i as f64 * 2.0 * std::f64::consts::PI / 3.0;
            Vector3::new(phi.cos(), phi.sin(), 0.0)
        };
        let in_base = Self {
            a: std::array::from_fn(|i| azimuth(i) * design.base_radius),
            x: std::array::from_fn(azimuth),
            y: [-Vector3::z(); DELTA_LEGS],
            b: std::array::from_fn(|i| azimuth(i) * design.nacelle_radius),
            arm: [design.arm; DELTA_LEGS],
            forearm: [design.forearm; DELTA_LEGS],
        };
        let d = in_base.in_frames(fixed_from_base, mobile_from_nacelle);
        d.validate()?;
        Ok(d)
    }

    pub fn validate(&self) -> Result<(), KinematicsError> {
        let vectors = self.a.iter().chain(&self.x).chain(&self.y).chain(&self.b);
        if vectors.flat_map(|v| v.iter()).any(|c| !c.is_finite()) {
            return Err(KinematicsError::NonFinite { what: "Delta parameters" });
        }
        for i in 0..DELTA_LEGS {
            for (name, v) in [("arm", self.arm[i]), ("forearm", self.forearm[i])] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(KinematicsError::InvalidParameter { name, reason: format!("leg {i}: must be finite and > 0, got {v}") });
                }
            }
            let (x, y) = (self.x[i], self.y[i]);
            let off = [(x.norm() - 1.0).abs(), (y.norm() - 1.0).abs(), x.dot(&y).abs()];
            if off.iter().any(|e| *e > 1e-9) {
                return Err(KinematicsError::InvalidParameter { name: "x, y", reason: format!("leg {i}: the rotation plane's basis is not orthonormal (|x| − 1, |y| − 1, x·y = {off:?})") });
            }
        }
        Ok(())
    }

    /// The same machine described in other sensor frames: `new_fixed_from_fixed`
    /// re-expresses A_i, x_i, y_i, `new_mobile_from_mobile` the B_i; the
    /// lengths do not change, nor do the joint angles for the correspondingly
    /// changed pose (eq. 7 → 8).
    pub fn in_frames(&self, new_fixed_from_fixed: &Isometry3<f64>, new_mobile_from_mobile: &Isometry3<f64>) -> Self {
        Self {
            a: moved(&self.a, new_fixed_from_fixed, true),
            x: moved(&self.x, new_fixed_from_fixed, false),
            y: moved(&self.y, new_fixed_from_fixed, false),
            b: moved(&self.b, new_mobile_from_mobile, true),
            arm: self.arm,
            forearm: self.forearm,
        }
    }

    /// The elbow C_i(q_i) in the fixed frame.
    pub fn elbow(&self, leg: usize, q: f64) -> Vector3<f64> {
        self.a[leg] + (self.x[leg] * q.cos() + self.y[leg] * q.sin()) * self.arm[leg]
    }

    /// The forearm vectors `w_i = R B_i + t − C_i(q_i)`, fixed frame: on the
    /// mechanism ‖w_i‖ = L_i.
    pub fn forearm_vectors(&self, fixed_from_mobile: &Isometry3<f64>, q: &[f64; DELTA_LEGS]) -> [Vector3<f64>; DELTA_LEGS] {
        std::array::from_fn(|i| fixed_from_mobile.transform_point(&self.b[i].into()).coords - self.elbow(i, q[i]))
    }

    /// `‖w_i‖ − L_i`, metres: zero when the pose and the joint angles agree.
    /// At an actuator stop (q_i known) it is the calibration's constraint.
    pub fn constraint_residuals(&self, fixed_from_mobile: &Isometry3<f64>, q: &[f64; DELTA_LEGS]) -> [f64; DELTA_LEGS] {
        let w = self.forearm_vectors(fixed_from_mobile, q);
        std::array::from_fn(|i| w[i].norm() - self.forearm[i])
    }

    /// The IKM of one leg (eq. 8 solved for q_i). With p = R B_i + t − A_i,
    /// eq. 8 squared is `E cos q + F sin q + G = 0` with E = −2 l p·x,
    /// F = −2 l p·y, G = ‖p‖² + l² − L²; in t = tan(q/2) it is the quadratic
    /// `(G − E) t² + 2 F t + (G + E) = 0` of discriminant 4Δ, Δ = E² + F² − G².
    ///
    /// The branch: see [`Delta::joint_angles`].
    fn leg_angle(&self, leg: usize, fixed_from_mobile: &Isometry3<f64>) -> Result<f64, KinematicsError> {
        let p = fixed_from_mobile.transform_point(&self.b[leg].into()).coords - self.a[leg];
        let (l, big_l) = (self.arm[leg], self.forearm[leg]);
        let e = -2.0 * l * p.dot(&self.x[leg]);
        let f = -2.0 * l * p.dot(&self.y[leg]);
        let g = p.norm_squared() + l * l - big_l * big_l;
        let disc = e * e + f * f - g * g;
        if !disc.is_finite() {
            return Err(KinematicsError::NonFinite { what: "pose" });
        }
        if disc < 0.0 {
            return Err(KinematicsError::Unreachable { leg, discriminant: disc });
        }
        let s = disc.sqrt();
        // The same root written two ways, (−F − √Δ)/(G − E) = (G + E)/(−F + √Δ):
        // take the one whose √Δ term does not cancel, and atan2 so that
        // t = ∞ (q = π) needs no division.
        let (mut num, mut den) = if f >= 0.0 { (-f - s, g - e) } else { (g + e, -f + s) };
        if num == 0.0 && den == 0.0 {
            (num, den) = if f >= 0.0 { (g + e, -f + s) } else { (-f - s, g - e) };
        }
        if den < 0.0 {
            // t = num/den unchanged; keeps q = 2 atan(t) in [−π, π].
            (num, den) = (-num, -den);
        }
        Ok(2.0 * num.atan2(den))
    }

    /// The joint angles `q = IKM(fixed_from_mobile)` (eq. 8), radians, in
    /// [−π, π]; the first unreachable leg is an error
    /// ([`KinematicsError::Unreachable`], discriminant Δ < 0).
    ///
    /// Branch, elbow-out, the same on every leg and pose: the root
    /// `t = (−F − √Δ) / (G − E)`, where `f(q) = E cos q + F sin q + G`
    /// decreases (f′ = −√Δ), i.e. w_i·∂C_i/∂q_i > 0:
    /// B_i lies counter-clockwise of the arm about the actuator axis x_i × y_i.
    /// In the nominal design that is the elbow pointing away from the
    /// nacelle, the working mode of the robot.
    pub fn joint_angles(&self, fixed_from_mobile: &Isometry3<f64>) -> Result<[f64; DELTA_LEGS], KinematicsError> {
        let mut q = [0.0; DELTA_LEGS];
        for (i, qi) in q.iter_mut().enumerate() {
            *qi = self.leg_angle(i, fixed_from_mobile)?;
        }
        Ok(q)
    }

    /// `D_inv` (3 x 6): `q̇ = D_inv τ` for the mobile-frame body twist τ = (v, ω),
    /// the hexapod's convention (eq. 9). Differentiating ‖w_i‖² = L_i² with
    /// the point B_i moving at `ṗ = R (v + ω × B_i)`:
    /// `w_i·ṗ = l_i (w_i·∂u_i/∂q) q̇_i`, so row i is
    /// `[w_mᵀ, (B_i × w_m)ᵀ] / (l_i w_i·(−sin q_i x_i + cos q_i y_i))` with
    /// w_m = Rᵀ w_i. A true Delta's nacelle only translates (ω = 0), so only
    /// the first three columns act on it; the rotation columns are still
    /// exact for any twist, for a model whose nacelle could turn.
    pub fn d_inv(&self, fixed_from_mobile: &Isometry3<f64>) -> Result<Matrix3x6<f64>, KinematicsError> {
        let q = self.joint_angles(fixed_from_mobile)?;
        let w = self.forearm_vectors(fixed_from_mobile, &q);
        let mobile_from_fixed = fixed_from_mobile.rotation.inverse();
        let mut d = Matrix3x6::zeros();
        for i in 0..DELTA_LEGS {
            let tangent = self.y[i] * q[i].cos() - self.x[i] * q[i].sin();
            let den = self.arm[i] * w[i].dot(&tangent);
            // On the elbow-out branch den = √Δ / 2 ≥ 0: zero is the arm and
            // forearm aligned (a serial singularity, q̇ unbounded); past a
            // condition of 1e12 the row is rounding noise.
            let condition = self.arm[i] * w[i].norm() / den;
            if !(den > 0.0 && condition.is_finite() && condition < 1e12) {
                return Err(KinematicsError::Singular { condition: if den > 0.0 { condition } else { f64::INFINITY } });
            }
            let wm = mobile_from_fixed * w[i];
            let c = self.b[i].cross(&wm);
            for k in 0..3 {
                d[(i, k)] = wm[k] / den;
                d[(i, k + 3)] = c[k] / den;
            }
        }
        Ok(d)
    }

    /// Forward kinematics by Newton on the three constraints
    /// `‖R B_i + t − C_i(q_i)‖ = L_i` over the translation t only: the
    /// rotation R is the guess's (the parallelograms fix it; a calibrated
    /// rig knows it from one image). The guess also picks the assembly mode
    /// (the nacelle on one side of the three sphere centres); ending on the
    /// other one (det[w_1 w_2 w_3] changed sign) or farther than
    /// `options.max_jump` from the guess is an error. The residual is in metres.
    pub fn forward(&self, q: &[f64; DELTA_LEGS], guess: &Isometry3<f64>, options: &FkOptions) -> Result<FkSolution, KinematicsError> {
        if q.iter().any(|x| !x.is_finite()) {
            return Err(KinematicsError::NonFinite { what: "joint values" });
        }
        if !(guess.translation.vector.iter().all(|x| x.is_finite()) && guess.rotation.coords.iter().all(|x| x.is_finite())) {
            return Err(KinematicsError::NonFinite { what: "FK guess" });
        }
        let mut pose = *guess;
        let det0 = Matrix3::from_columns(&self.forearm_vectors(&pose, q)).determinant();
        let mut residual = f64::INFINITY;
        for iteration in 0..=options.max_iterations {
            let w = self.forearm_vectors(&pose, q);
            let r = Vector3::from_fn(|i, _| self.forearm[i] - w[i].norm());
            residual = r.amax();
            if !residual.is_finite() {
                break;
            }
            if residual <= options.tolerance {
                let det = Matrix3::from_columns(&w).determinant();
                let jump = (pose.translation.vector - guess.translation.vector).norm();
                if det * det0 <= 0.0 || jump > options.max_jump {
                    return Err(KinematicsError::FkLeftBranch { jump, jump_angle: 0.0 });
                }
                return Ok(FkSolution { fixed_from_mobile: pose, iterations: iteration, residual });
            }
            if iteration == options.max_iterations {
                break;
            }
            // ∂‖w_i‖/∂t = w_iᵀ/‖w_i‖: the forearm's unit vector.
            let jacobian = Matrix3::from_rows(&std::array::from_fn::<_, DELTA_LEGS, _>(|i| (w[i] / w[i].norm()).transpose()));
            let Some(step) = jacobian.lu().solve(&r) else {
                return Err(KinematicsError::Singular { condition: f64::INFINITY });
            };
            // Damp very large steps: far from the solution the linear model lies.
            let scale = (0.2 / step.norm()).min(1.0);
            pose.translation.vector += step * scale;
        }
        Err(KinematicsError::FkNotConverged { iterations: options.max_iterations, residual })
    }
}

impl ParallelMechanism for Delta {
    fn leg_count(&self) -> usize {
        DELTA_LEGS
    }

    /// The trait has no error path: an unreachable leg reads NaN, which
    /// callers' finiteness checks catch ([`Delta::joint_angles`] says why).
    fn inverse_kinematics(&self, fixed_from_mobile: &Isometry3<f64>) -> DVector<f64> {
        DVector::from_fn(DELTA_LEGS, |i, _| self.leg_angle(i, fixed_from_mobile).unwrap_or(f64::NAN))
    }

    /// NaN where [`Delta::d_inv`] is an error (unreachable or singular).
    fn differential_inverse(&self, fixed_from_mobile: &Isometry3<f64>) -> DMatrix<f64> {
        match self.d_inv(fixed_from_mobile) {
            Ok(d) => DMatrix::from_fn(DELTA_LEGS, 6, |r, c| d[(r, c)]),
            Err(_) => DMatrix::from_element(DELTA_LEGS, 6, f64::NAN),
        }
    }
}

/// Manufacturing errors of a Delta (1σ, drawn independently).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DeltaErrors {
    /// Per coordinate of A_i and B_i, metres.
    pub points: f64,
    /// Of each arm l_i and forearm L_i, metres.
    pub lengths: f64,
    /// Of each arm plane's orientation (x_i, y_i turned by a small rotation
    /// of this 1σ per fixed-frame axis), radians.
    pub axes: f64,
    /// Of each stop angle, radians.
    pub stops: f64,
}

impl Default for DeltaErrors {
    fn default() -> Self {
        Self { points: 3e-4, lengths: 3e-4, axes: 1e-3, stops: 2e-3 }
    }
}

/// A true Delta: `cad` with the errors of `errors`, and its true stops.
pub fn perturbed_delta(cad: &Delta, cad_limits: &ArmLimits, errors: &DeltaErrors, seed: u64) -> Result<(Delta, ArmLimits), KinematicsError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v = |s: f64| Vector3::from_fn(|_, _| s * rng.sample::<f64, _>(rand_distr::StandardNormal));
    let mut t = cad.clone();
    let mut limits = *cad_limits;
    for i in 0..DELTA_LEGS {
        t.a[i] += v(errors.points);
        t.b[i] += v(errors.points);
        let turn = nalgebra::Rotation3::new(v(errors.axes));
        t.x[i] = turn * t.x[i];
        t.y[i] = turn * t.y[i];
        let d = v(errors.lengths);
        t.arm[i] += d.x;
        t.forearm[i] += d.y;
        let s = v(errors.stops);
        limits.min[i] += s.x;
        limits.max[i] += s.y;
    }
    t.validate()?;
    Ok((t, limits))
}

/// The Delta's joint-free calibration images, as a sequence: for each arm and each of its stops, the
/// other two arms' target angles over an `n` x `n` grid `margin` inside
/// `limits`; then the 8 all-stop combinations (targets unused). Each entry
/// is (the stops to press, the targets of the free arms).
pub fn stop_sequence(limits: &ArmLimits, n: usize, margin: f64) -> Vec<([Option<bool>; DELTA_LEGS], [f64; DELTA_LEGS])> {
    let mut sequence = Vec::new();
    for arm in 0..DELTA_LEGS {
        for at_max in [false, true] {
            for g in 0..n * n {
                let mut stops = [None; DELTA_LEGS];
                stops[arm] = Some(at_max);
                let mut target = [0.0; DELTA_LEGS];
                for (o, k) in (0..DELTA_LEGS).filter(|k| *k != arm).enumerate() {
                    let step = if o == 0 { g % n } else { g / n };
                    let (lo, hi) = (limits.min[k] + margin, limits.max[k] - margin);
                    target[k] = lo + (hi - lo) * step as f64 / (n - 1) as f64;
                }
                sequence.push((stops, target));
            }
        }
    }
    for bits in 0..8u8 {
        sequence.push((std::array::from_fn(|i| Some(bits & (1 << i) != 0)), [0.0; DELTA_LEGS]));
    }
    sequence
}

/// Joint limits of the three arms, radians.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArmLimits {
    pub min: [f64; DELTA_LEGS],
    pub max: [f64; DELTA_LEGS],
}

impl ArmLimits {
    /// The same range on every arm.
    pub fn uniform(min: f64, max: f64) -> Self {
        Self { min: [min; DELTA_LEGS], max: [max; DELTA_LEGS] }
    }

    /// Error on the first arm outside its limits (or limits not min < max).
    pub fn check(&self, q: &[f64; DELTA_LEGS]) -> Result<(), KinematicsError> {
        for (joint, &angle) in q.iter().enumerate() {
            let (min, max) = (self.min[joint], self.max[joint]);
            if !(min < max && (min..=max).contains(&angle)) {
                return Err(KinematicsError::JointOutOfLimits { joint, angle, min, max });
            }
        }
        Ok(())
    }
}

/// A simulated Delta rig with imperfect actuators, as
/// [`crate::robot::SimulatedRobot`] for the hexapod: three arm-velocity
/// commands in (rad/s), the nacelle pose out. The [`ActuatorModel`] is read
/// in radians here: `friction_speed` and `max_speed` in rad/s, `backlash`
/// and `limit_repeatability` in rad. The nacelle keeps the orientation it
/// starts with. The true geometry is for ground truth.
#[derive(Debug, Clone)]
pub struct SimulatedDelta {
    truth: Delta,
    limits: ArmLimits,
    model: ActuatorModel,
    arms: [Actuator; DELTA_LEGS],
    pose: Isometry3<f64>,
    dt: f64,
    time: f64,
    rng: ChaCha8Rng,
}

impl SimulatedDelta {
    /// A robot of true geometry `truth` and arm limits `limits`, standing at
    /// `pose` (reachable and inside the limits), integrated at step `dt`.
    pub fn new(truth: Delta, limits: ArmLimits, model: ActuatorModel, pose: Isometry3<f64>, dt: f64, seed: u64) -> Result<Self, KinematicsError> {
        truth.validate()?;
        model.validate()?;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(KinematicsError::InvalidParameter { name: "dt", reason: format!("must be > 0, got {dt}") });
        }
        let q = truth.joint_angles(&pose)?;
        limits.check(&q)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let arms = std::array::from_fn(|i| Actuator::at_rest(q[i], (limits.min[i], limits.max[i]), &model, &mut rng));
        Ok(Self { truth, limits, model, arms, pose, dt, time: 0.0, rng })
    }

    /// Applies the three arm-velocity commands (rad/s) for `duration`
    /// seconds: the actuators at the fixed step, the pose by FK warm-started
    /// from the previous one.
    pub fn apply(&mut self, commands: &[f64; DELTA_LEGS], duration: f64) -> Result<(), KinematicsError> {
        if commands.iter().any(|c| !c.is_finite()) {
            return Err(KinematicsError::NonFinite { what: "arm-velocity command" });
        }
        if !(duration.is_finite() && duration > 0.0) {
            return Err(KinematicsError::InvalidParameter { name: "duration", reason: format!("must be > 0, got {duration}") });
        }
        let steps = (duration / self.dt).round().max(1.0) as usize;
        let h = duration / steps as f64;
        for _ in 0..steps {
            for (i, &command) in commands.iter().enumerate() {
                let nominal = (self.limits.min[i], self.limits.max[i]);
                self.arms[i].step(&self.model, command, h, nominal, &mut self.rng);
            }
            let sol = self.truth.forward(&self.joint_angles(), &self.pose, &FkOptions::default())?;
            self.pose = sol.fixed_from_mobile;
            self.time += h;
        }
        Ok(())
    }

    /// The calibration images' motion (issue #18 point 3): each arm with
    /// `stops[i] = Some(at_max)` is driven at `speed` rad/s into that stop and
    /// pressed there, after backing off a little so that the stop is a new
    /// arrival (its repeatability is per approach); meanwhile each arm with
    /// `None` turns by `moves[i]` radians (open loop, as commanded: lag and
    /// dead band make it less). Returns the pose reached.
    pub fn drive_to_stops(&mut self, stops: [Option<bool>; DELTA_LEGS], moves: [f64; DELTA_LEGS], speed: f64) -> Result<Isometry3<f64>, KinematicsError> {
        if !(speed.is_finite() && speed > 0.0) {
            return Err(KinematicsError::InvalidParameter { name: "speed", reason: format!("must be > 0, got {speed}") });
        }
        if moves.iter().any(|m| !m.is_finite()) {
            return Err(KinematicsError::NonFinite { what: "arm moves" });
        }
        let stroke = (0..DELTA_LEGS).map(|i| self.limits.max[i] - self.limits.min[i]).fold(0.0, f64::max);
        let backoff = (0.05 * stroke / speed).max(self.dt);
        let travel = 1.2 * stroke / speed;
        let toward = |sign: f64| stops.map(|s| s.map_or(0.0, |at_max| if at_max { sign * speed } else { -sign * speed }));
        let to = toward(1.0);
        let to_stops: [f64; DELTA_LEGS] = std::array::from_fn(|i| if stops[i].is_some() { to[i] } else { moves[i] / travel });
        let mut phases = vec![(to_stops, travel)];
        if stops.iter().any(Option::is_some) {
            phases.insert(0, (toward(-1.0), backoff));
        }
        // Large joint-space moves go in short slices so FK warm starts stay close.
        let slices = 200usize;
        for (cmd, duration) in phases {
            for _ in 0..slices {
                self.apply(&cmd, duration / slices as f64)?;
            }
        }
        Ok(self.pose)
    }

    /// The nacelle pose `fixed_from_mobile` a camera would see.
    pub fn pose(&self) -> Isometry3<f64> {
        self.pose
    }

    /// True arm angles, radians (ground truth, what encoders would read).
    pub fn joint_angles(&self) -> [f64; DELTA_LEGS] {
        self.arms.map(|a| a.position)
    }

    /// Which arms are pressed against a stop (`Some(true)`: the upper one).
    pub fn at_stop(&self) -> [Option<bool>; DELTA_LEGS] {
        self.arms.map(|a| a.at_stop())
    }

    /// Simulated time, seconds.
    pub fn time(&self) -> f64 {
        self.time
    }

    pub fn truth(&self) -> &Delta {
        &self.truth
    }

    pub fn limits(&self) -> &ArmLimits {
        &self.limits
    }

    pub fn model(&self) -> &ActuatorModel {
        &self.model
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::{exp_twist, pose_distance, pose_from_vectors};
    use crate::test_support::any_pose;
    use nalgebra::{Translation3, Vector6};
    use proptest::prelude::*;

    fn design() -> DeltaDesign {
        DeltaDesign { base_radius: 0.2, nacelle_radius: 0.05, arm: 0.25, forearm: 0.6 }
    }

    /// Eye-to-hand: the camera 1.4 m from the base and turned, the pattern
    /// frame offset and tilted on the nacelle, so no frame is a design frame.
    fn frames() -> (Isometry3<f64>, Isometry3<f64>) {
        let fixed_from_base = pose_from_vectors(Vector3::new(0.05, -0.1, 1.4), Vector3::new(2.8, 0.3, -0.2));
        let mobile_from_nacelle = pose_from_vectors(Vector3::new(0.01, 0.02, -0.03), Vector3::new(0.1, -0.2, 0.4));
        (fixed_from_base, mobile_from_nacelle)
    }

    /// The sample Delta in the sensor frames and its home pose (every arm at
    /// 0.5 rad), `fixed_from_mobile`.
    fn sample() -> (Delta, Isometry3<f64>) {
        let (fixed_from_base, mobile_from_nacelle) = frames();
        let delta = Delta::from_design(&design(), &fixed_from_base, &mobile_from_nacelle).expect("valid design");
        let home = design().home(0.5).expect("reachable home");
        (delta, fixed_from_base * home * mobile_from_nacelle.inverse())
    }

    /// Within 5 cm and 0.35 rad of home: every such pose is reachable.
    fn small_motion() -> impl Strategy<Value = Vector6<f64>> {
        (prop::array::uniform3(-0.05f64..0.05), prop::array::uniform3(-0.2f64..0.2))
            .prop_map(|(t, r)| Vector6::new(t[0], t[1], t[2], r[0], r[1], r[2]))
    }

    proptest! {
        /// Mutation: the Newton residual negated (`‖w‖ − L`, `forward`)
        /// walks away from the root (FkNotConverged, residual 1.7-4 m after
        /// 50 iterations): fails.
        #[test]
        fn ikm_then_fk_round_trip(m in small_motion()) {
            let (delta, home) = sample();
            let pose = home * exp_twist(&m);
            let q = delta.joint_angles(&pose).expect("reachable");
            // Warm start: the pose's rotation (FK keeps it), home's translation (up to 9 cm off).
            let guess = Isometry3::from_parts(home.translation, pose.rotation);
            let sol = delta.forward(&q, &guess, &FkOptions::default()).expect("FK converges");
            let (dt, dr) = pose_distance(&sol.fixed_from_mobile, &pose);
            prop_assert!(dt <= 1e-10 && dr <= 1e-12, "translation error {dt:e} m, rotation {dr:e} rad");
        }

        /// The IKM's angles against eq. 8 written out here, and its branch
        /// against the triangle's orientation. Mutation: l² dropped from G
        /// (`leg_angle`) gives a residual of 0.05 m (bound 1e-12): fails.
        #[test]
        fn ikm_angles_satisfy_the_implicit_model(m in small_motion()) {
            let (delta, home) = sample();
            let pose = home * exp_twist(&m);
            let q = delta.joint_angles(&pose).expect("reachable");
            for (i, qi) in q.iter().enumerate() {
                let c = delta.a[i] + delta.arm[i] * (qi.cos() * delta.x[i] + qi.sin() * delta.y[i]);
                let b = pose.rotation * delta.b[i] + pose.translation.vector;
                let residual = (b - c).norm() - delta.forearm[i];
                prop_assert!(residual.abs() <= 1e-12, "leg {i}: ‖RB + t − C‖ − L = {residual:e} m");
                let axis = delta.x[i].cross(&delta.y[i]);
                prop_assert!(axis.dot(&(c - delta.a[i]).cross(&(b - delta.a[i]))) > 0.0, "leg {i}: elbow-in");
            }
        }

        /// Mutations: the rotation columns `w_m × B` for `B × w_m` give a
        /// relative error of 2.0 (bound 1e-6): fails; w left in the fixed
        /// frame (no Rᵀ) gives 0.48: fails.
        #[test]
        fn d_inv_matches_finite_differences(m in small_motion(), dir in small_motion()) {
            let (delta, home) = sample();
            let pose = home * exp_twist(&m);
            let d = delta.d_inv(&pose).expect("regular pose");
            let h = 1e-6;
            let qp = delta.joint_angles(&(pose * exp_twist(&(dir * h)))).expect("reachable");
            let qm = delta.joint_angles(&(pose * exp_twist(&(dir * -h)))).expect("reachable");
            let fd = Vector3::from_fn(|i, _| (qp[i] - qm[i]) / (2.0 * h));
            let an = d * dir;
            let rel = (fd - an).norm() / an.norm().max(1e-12);
            prop_assert!(rel <= 1e-6, "relative error {rel:e}: {an} against {fd}");
        }

        /// Same machine, other sensor frames: the pose becomes
        /// new_f · pose · new_m⁻¹ and the angles stay; the trait gives the
        /// fixed-size answers. Mutations: the trait's D_inv filled from the
        /// column-major slice as rows fails the equality; x_i moved as
        /// points (with the translation) in `in_frames` is refused as not
        /// orthonormal (already by the sample's `from_design`): fails.
        #[test]
        fn angles_invariant_to_frame_changes(m in small_motion(), new_f in any_pose(), new_m in any_pose()) {
            let (delta, home) = sample();
            let pose = home * exp_twist(&m);
            let q0 = delta.joint_angles(&pose).expect("reachable");
            let moved = delta.in_frames(&new_f, &new_m);
            prop_assert!(moved.validate().is_ok(), "{:?}", moved.validate());
            let moved_pose = new_f * pose * new_m.inverse();
            let q1 = moved.joint_angles(&moved_pose).expect("reachable");
            for i in 0..DELTA_LEGS {
                prop_assert!((q0[i] - q1[i]).abs() < 1e-11, "leg {i}: {} against {}", q0[i], q1[i]);
            }
            let generic = ParallelMechanism::inverse_kinematics(&delta, &pose);
            prop_assert_eq!(generic.as_slice(), &q0[..]);
            let d = delta.d_inv(&pose).expect("regular");
            let generic_d = ParallelMechanism::differential_inverse(&delta, &pose);
            prop_assert_eq!(generic_d.as_slice(), d.as_slice());
        }
    }

    /// The design's home pose is built from the leg's triangle by hand
    /// (`DeltaDesign::home`); the IKM must give back its angle, on the
    /// elbow-out branch. Mutation: the other root (`+√Δ`, both forms)
    /// gives −2.49 rad for 0: fails.
    #[test]
    fn home_of_the_design_gives_its_angle() {
        let (fixed_from_base, mobile_from_nacelle) = frames();
        let delta = Delta::from_design(&design(), &fixed_from_base, &mobile_from_nacelle).expect("valid");
        for q0 in [0.0, 0.3, 0.5, 0.9, 1.3] {
            let home = design().home(q0).expect("reachable");
            let q = delta.joint_angles(&(fixed_from_base * home * mobile_from_nacelle.inverse())).expect("reachable");
            for (i, qi) in q.iter().enumerate() {
                assert!((qi - q0).abs() < 1e-12, "q0 {q0}, leg {i}: {qi}");
            }
        }
        // Folded up over the base (elbow-in), out of the forearm's reach, NaN.
        for (d, q0) in [(design(), -3.0), (DeltaDesign { forearm: 0.1, ..design() }, 0.0), (design(), f64::NAN)] {
            assert!(matches!(d.home(q0), Err(KinematicsError::InvalidParameter { .. })), "q0 {q0}");
        }
    }

    /// From 5 mm off (six directions) Newton converges quadratically.
    /// Mutation: the Jacobian rows w_i not normalised (a wrong scale of
    /// 0.6) converge linearly: FkNotConverged, residual 4e-12 m after 50
    /// iterations (tolerance 1e-13): fails.
    #[test]
    fn fk_converges_from_a_warm_start_5_mm_away() {
        let (delta, home) = sample();
        for k in 0..6 {
            let pose = home * exp_twist(&Vector6::new(0.02, -0.01, 0.03, 0.0, 0.0, 0.0));
            let q = delta.joint_angles(&pose).expect("reachable");
            let mut off = Vector3::zeros();
            off[k % 3] = if k < 3 { 5e-3 } else { -5e-3 };
            let guess = Translation3::from(off) * pose;
            let sol = delta.forward(&q, &guess, &FkOptions::default()).expect("converges");
            let (dt, _) = pose_distance(&sol.fixed_from_mobile, &pose);
            assert!(dt < 1e-12, "direction {k}: error {dt:e} m");
            assert!(sol.iterations <= 5, "direction {k}: {} iterations", sol.iterations);
            assert!(sol.residual <= 1e-13);
        }
    }

    /// Mutation: `disc < -1.0` for `disc < 0.0` in `leg_angle` returns
    /// `Ok([0.110, NaN, NaN])`: fails at `expect_err`.
    #[test]
    fn unreachable_poses_and_stalled_newton_are_errors() {
        let (fixed_from_base, mobile_from_nacelle) = frames();
        let (delta, home) = sample();
        // 0.6 m along leg 0's azimuth: legs 1 and 2 are 0.66 m beyond their
        // arm's circle, more than a forearm (0.6 m).
        let base_from_nacelle = Translation3::new(0.6, 0.0, 0.0) * design().home(0.5).expect("home");
        let far = fixed_from_base * base_from_nacelle * mobile_from_nacelle.inverse();
        let err = delta.joint_angles(&far).expect_err("unreachable");
        assert!(matches!(err, KinematicsError::Unreachable { leg: 1, discriminant } if discriminant < 0.0), "{err}");
        assert!(delta.d_inv(&far).is_err());
        assert!(ParallelMechanism::inverse_kinematics(&delta, &far)[1].is_nan());
        // A Newton capped at one iteration from 5 cm away has not converged.
        let q = delta.joint_angles(&home).expect("reachable");
        let guess = Translation3::new(0.05, 0.0, 0.0) * home;
        let capped = FkOptions { max_iterations: 1, ..FkOptions::default() };
        let err = delta.forward(&q, &guess, &capped).expect_err("capped");
        assert!(matches!(err, KinematicsError::FkNotConverged { iterations: 1, .. }), "{err}");
        assert!(matches!(delta.forward(&[f64::NAN, 0.0, 0.0], &home, &FkOptions::default()), Err(KinematicsError::NonFinite { .. })));
    }

    fn rig(model: ActuatorModel) -> SimulatedDelta {
        let (delta, home) = sample();
        SimulatedDelta::new(delta, ArmLimits::uniform(0.2, 0.8), model, home, 1e-3, 3).expect("valid rig")
    }

    /// Ideal actuators integrate the commands exactly, and the pose is the
    /// one the truth's IKM maps to those angles, at the start's rotation.
    /// Mutation: the step `h = dt` instead of `duration / steps` (`apply`)
    /// loses 4e-4 s of the 0.1234 s segment: fails (bound 1e-12).
    #[test]
    fn ideal_arms_follow_a_velocity_profile() {
        let mut r = rig(ActuatorModel::ideal());
        let start = r.pose();
        let mut expected = r.joint_angles();
        for (cmd, t) in [([0.2, -0.1, 0.05], 0.25), ([-0.3, 0.2, 0.0], 0.1234), ([0.0, 0.1, -0.4], 0.3)] {
            r.apply(&cmd, t).expect("inside the workspace");
            for i in 0..DELTA_LEGS {
                expected[i] += cmd[i] * t;
            }
        }
        let q = r.joint_angles();
        let through_pose = r.truth().joint_angles(&r.pose()).expect("reachable");
        for i in 0..DELTA_LEGS {
            assert!((q[i] - expected[i]).abs() < 1e-12, "arm {i}: {} against {}", q[i], expected[i]);
            assert!((through_pose[i] - q[i]).abs() < 1e-10, "arm {i}: the pose gives {}", through_pose[i]);
        }
        assert!((r.time() - 0.6734).abs() < 1e-12);
        assert_eq!(r.pose().rotation, start.rotation, "the nacelle translates");
        assert!(pose_distance(&r.pose(), &start).0 > 0.01);
    }

    /// Arm 0 driven into its upper stop stays there, pushed further, while
    /// the others move the nacelle: its elbow is a fixed point and
    /// ‖R B_0 + t − C_0‖ = L_0 holds in every image (the calibration's
    /// constraint). Mutation: the stopped arm commanded away from its stop
    /// in `drive_to_stops` (`to = toward(-1.0)`) ends at the lower stop
    /// (`at_stop` [Some(false), None, None]): fails.
    #[test]
    fn a_stop_holds_the_arm() {
        let mut r = rig(ActuatorModel::ideal());
        r.drive_to_stops([Some(true), None, None], [0.0, 0.1, -0.1], 0.5).expect("reachable");
        assert_eq!(r.at_stop(), [Some(true), None, None]);
        assert_eq!(r.joint_angles()[0], 0.8);
        let elbow = r.truth().elbow(0, 0.8);
        let before = r.pose();
        for cmd in [[0.5, 0.3, -0.2], [0.5, -0.4, 0.3]] {
            r.apply(&cmd, 0.3).expect("reachable");
            assert_eq!(r.joint_angles()[0], 0.8, "the stop holds");
            let b = r.pose() * nalgebra::Point3::from(r.truth().b[0]);
            assert!(((b.coords - elbow).norm() - r.truth().forearm[0]).abs() < 1e-12);
        }
        assert!(pose_distance(&r.pose(), &before).0 > 0.01, "the others moved the nacelle");
    }

    /// Mutation: the rig stepping its arms with `ActuatorModel::ideal()`
    /// instead of its model moves them under the slow commands: fails the
    /// first equality.
    #[test]
    fn dead_band_blocks_slow_commands() {
        let model = ActuatorModel { friction_speed: 0.02, ..ActuatorModel::ideal() };
        let mut r = rig(model);
        let q0 = r.joint_angles();
        r.apply(&[0.01, -0.015, 0.019], 0.5).expect("motion");
        assert_eq!(r.joint_angles(), q0);
        r.apply(&[0.05, 0.0, 0.0], 1.0).expect("motion");
        // Loses the friction speed: 0.03 rad/s for 1 s.
        assert!((r.joint_angles()[0] - q0[0] - 0.03).abs() < 1e-12);
    }

    /// Each stop is met where it is drawn on that approach: 20 approaches
    /// of each stop of arm 1 scatter by the repeatability (in rad) about
    /// its nominal angle. Mutation: the arms' stops redrawn about
    /// (min, min) (`apply`) drag the upper stop to 0.2 rad: fails at `at_stop`.
    #[test]
    fn stops_scatter_by_the_repeatability() {
        let sigma = 1e-4;
        let mut r = rig(ActuatorModel { limit_repeatability: sigma, ..ActuatorModel::ideal() });
        let mut reached = [Vec::new(), Vec::new()];
        for k in 0..40 {
            let at_max = k % 2 == 0;
            r.drive_to_stops([None, Some(at_max), None], [0.0; DELTA_LEGS], 1.0).expect("reachable");
            assert_eq!(r.at_stop()[1], Some(at_max));
            let nominal = if at_max { 0.8 } else { 0.2 };
            reached[usize::from(at_max)].push(r.joint_angles()[1] - nominal);
        }
        for (side, v) in ["min", "max"].iter().zip(&reached) {
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt();
            // 20 approaches: the sample σ is within 0.5-1.6 σ with > 99.9 %,
            // and the mean within 4σ/√20 of the nominal.
            assert!(sd > 0.5 * sigma && sd < 1.6 * sigma && mean.abs() < 4.0 * sigma / 20f64.sqrt(), "{side} stop: mean {mean:e}, scatter {sd:e} rad (σ {sigma:e})");
        }
    }
}
