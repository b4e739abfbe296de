//! Inputs, parameters and results of a calibration.

use std::str::FromStr;

use jointfree_kinematics::limits::LegState;
use jointfree_kinematics::{GoughStewart, Isometry3, LegLimits, Matrix6, Vector3, LEGS};
use nalgebra::{DMatrix, DVector};

use crate::CalibError;

/// One measured pose and what is known about the legs in it.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// The measured pose of the mobile frame in the fixed frame.
    pub fixed_from_mobile: Isometry3<f64>,
    /// Covariance of the pose error, order (δt, δθ): the true pose is
    /// `(exp([δθ]×)·R, t + δt)`, both perturbations in the fixed frame
    /// (vision's `PoseEstimate::covariance`, carried to `fixed_from_mobile` by `jointfree_rig::SensorPose`; `jointfree_kinematics::se3::covariance_from_rvec` converts OpenCV's (tvec, rvec) one).
    pub covariance: Option<Matrix6<f64>>,
    /// Which limit each leg is held at (`Free`: anywhere).
    pub legs: [LegState; LEGS],
    /// Encoder readings, each with an unknown constant offset.
    pub joints: Option<[f64; LEGS]>,
}

impl Observation {
    /// A pose with every leg at the limits given, no covariance, no joints.
    pub fn at_limits(fixed_from_mobile: Isometry3<f64>, legs: [LegState; LEGS]) -> Self {
        Self { fixed_from_mobile, covariance: None, legs, joints: None }
    }
}

/// The calibration methods of sections 4 and 5.2 of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Method {
    /// Joint-free (eq. 30): the leg has one unknown length per joint limit,
    /// so every pair of images at the same limit constrains A_i, B_i.
    /// Unknowns A_i, B_i, L_min, L_max.
    JointFree,
    /// Joint readings with an unknown offset (eq. 28-29): unknowns q0_i, A_i, B_i.
    Joints,
    /// Inverse-model residuals with roughly known joint values (eq. 20):
    /// unknowns A_i, B_i only; the joint values are taken as exact.
    InverseModel,
}

impl Method {
    pub fn as_str(self) -> &'static str {
        match self {
            Method::JointFree => "joint-free",
            Method::Joints => "joints",
            Method::InverseModel => "ikm",
        }
    }
}

/// One unknown of a leg's problem.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Param {
    /// A_i, fixed frame, m.
    Ax,
    Ay,
    Az,
    /// B_i, mobile frame, m.
    Bx,
    By,
    Bz,
    /// Leg length at the lower and the upper joint limit (joint-free), m.
    QMin,
    QMax,
    /// Joint offset (joints): true length = reading + q0, m.
    Q0,
}

impl Param {
    /// A_i and B_i, the unknowns every method has, in solver order.
    pub const POINTS: [Param; 6] = [Param::Ax, Param::Ay, Param::Az, Param::Bx, Param::By, Param::Bz];

    /// The name reports print.
    pub fn name(self) -> &'static str {
        match self {
            Param::Ax => "a.x",
            Param::Ay => "a.y",
            Param::Az => "a.z",
            Param::Bx => "b.x",
            Param::By => "b.y",
            Param::Bz => "b.z",
            Param::QMin => "q_min",
            Param::QMax => "q_max",
            Param::Q0 => "q0",
        }
    }
}

impl std::fmt::Display for Param {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Method {
    type Err = CalibError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "joint-free" => Ok(Method::JointFree),
            "joints" => Ok(Method::Joints),
            "ikm" => Ok(Method::InverseModel),
            other => Err(CalibError::InvalidParameter {
                name: "method",
                reason: format!("unknown method {other:?}: expected joint-free, joints or ikm"),
            }),
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Where Levenberg-Marquardt starts.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Start {
    /// The closed-form linear least-squares solution from the poses alone.
    #[default]
    ClosedForm,
    /// A nominal (CAD) model in the sensor frames.
    Nominal(Box<GoughStewart>),
}

/// Parameters of [`crate::calibrate`].
#[derive(Debug, Clone, PartialEq)]
pub struct CalibParams {
    pub method: Method,
    pub start: Start,
    /// Huber loss threshold in units of the robust residual scale (1.345 is
    /// the classical choice, 95 % efficient on Gaussian data); `None`: plain
    /// least squares.
    pub huber: Option<f64>,
    /// An image is flagged an outlier for a leg when its residual exceeds
    /// this many residual standard deviations.
    pub outlier_threshold: f64,
    /// Weight each residual by the pose covariance projected on the leg
    /// (plus a variance component for everything else, estimated from the
    /// residuals), where covariances are given.
    pub use_covariances: bool,
    /// For [`Method::InverseModel`]: the roughly known limit lengths, used
    /// for images at a limit without joint readings.
    pub nominal_limits: Option<LegLimits>,
    /// Relative tolerance of Levenberg-Marquardt on cost and step.
    pub tolerance: f64,
    /// Budget of Levenberg-Marquardt, in evaluations per parameter.
    pub patience: usize,
    /// Where pose covariances are given (and no Huber loss is asked for),
    /// refine the six legs jointly by generalised least squares over the
    /// full covariance of each image's six residuals (a pose error is shared
    /// by the six legs).
    pub coupled: bool,
    /// Solve the six legs on the rayon pool.
    pub parallel: bool,
}

impl Default for CalibParams {
    fn default() -> Self {
        Self {
            method: Method::JointFree,
            start: Start::ClosedForm,
            huber: None,
            outlier_threshold: 4.0,
            use_covariances: true,
            nominal_limits: None,
            tolerance: 1e-10,
            patience: 100,
            coupled: true,
            parallel: true,
        }
    }
}

/// One poorly observed direction of a leg's parameter space.
#[derive(Debug, Clone, PartialEq)]
pub struct WeakDirection {
    /// 1σ of the parameters along this unit direction, metres.
    pub sigma: f64,
    /// Singular value of the weighted Jacobian along it.
    pub singular_value: f64,
    /// The unit direction, by parameter name ([`Param::name`]), largest
    /// components first.
    pub components: Vec<(&'static str, f64)>,
}

/// How well the data determine a leg's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Identifiability {
    /// Singular values of the weighted Jacobian at the solution, largest
    /// first (all parameters are metres, so they compare directly).
    pub singular_values: Vec<f64>,
    /// Largest over smallest singular value.
    pub condition_number: f64,
    /// The two weakest directions.
    pub weak_directions: Vec<WeakDirection>,
}

/// Per-image residual of one leg.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageResidual {
    /// Index of the image in the input.
    pub image: usize,
    /// Modelled minus expected leg length, metres.
    pub residual: f64,
    /// The residual over its standard deviation (weights and scale applied).
    pub normalized: f64,
    pub outlier: bool,
}

/// The calibration of one leg.
#[derive(Debug, Clone, PartialEq)]
pub struct LegCalibration {
    pub leg: usize,
    /// A_i in the fixed frame, B_i in the mobile frame, metres.
    pub a: Vector3<f64>,
    pub b: Vector3<f64>,
    pub sigma_a: Vector3<f64>,
    pub sigma_b: Vector3<f64>,
    /// Leg lengths at the limits: parameters of the joint-free method,
    /// means of the modelled lengths otherwise.
    pub q_min: Option<f64>,
    pub q_max: Option<f64>,
    pub sigma_q_min: Option<f64>,
    pub sigma_q_max: Option<f64>,
    /// Joint offset (eq. 28): true length = reading + q0.
    pub q0: Option<f64>,
    pub sigma_q0: Option<f64>,
    /// The unknowns, their values and covariance, in solver order.
    pub unknowns: Vec<Param>,
    pub parameters: DVector<f64>,
    pub covariance: DMatrix<f64>,
    /// One per image this leg used.
    pub residuals: Vec<ImageResidual>,
    /// RMS of the residuals, metres.
    pub rms_residual: f64,
    /// A-posteriori standard deviation of unit weight (1 when the weights
    /// describe the noise).
    pub sigma0: f64,
    /// Variance component estimated on top of the pose covariances
    /// (limit repeatability, encoder noise, model error), as a 1σ in metres.
    pub extra_sigma: f64,
    pub identifiability: Identifiability,
    /// RMS residual at the start point, metres.
    pub start_rms: f64,
    /// Jacobian evaluations (LM iterations), summed over the passes.
    pub iterations: usize,
    /// Residual evaluations, summed over the passes.
    pub evaluations: usize,
    pub converged: bool,
    pub termination: String,
}

/// The calibration of the six legs as the solver estimated it: the
/// parameters with their uncertainties and the solve's diagnostics (the
/// calib.toml file form is [`jointfree_scene::dataset::Calibration`], from
/// [`CalibrationEstimate::to_contract`]).
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationEstimate {
    pub method: Method,
    pub legs: Vec<LegCalibration>,
    /// Number of input images.
    pub images: usize,
    /// Whether the joint (coupled) generalised least squares refined the legs.
    pub coupled: bool,
    /// Wall time of the solve, seconds.
    pub solve_seconds: f64,
}

impl LegCalibration {
    /// Sets the unknowns' values `x` and covariance and what is read off
    /// them: A, B and their σ, the limit lengths (unknowns of the
    /// joint-free method; otherwise the mean modelled length over the
    /// images of `obs` at each limit) and the joint offset.
    pub(crate) fn set_solution(&mut self, x: DVector<f64>, cov: DMatrix<f64>, obs: &[Observation], method: Method) {
        let sd = |k: usize| cov[(k, k)].max(0.0).sqrt();
        self.a = Vector3::new(x[0], x[1], x[2]);
        self.b = Vector3::new(x[3], x[4], x[5]);
        self.sigma_a = Vector3::new(sd(0), sd(1), sd(2));
        self.sigma_b = Vector3::new(sd(3), sd(4), sd(5));
        let (mut q_min, mut q_max, mut q0) = ((None, None), (None, None), (None, None));
        for (k, p) in self.unknowns.iter().enumerate() {
            let v = (Some(x[k]), Some(sd(k)));
            match p {
                Param::QMin => q_min = v,
                Param::QMax => q_max = v,
                Param::Q0 => q0 = v,
                _ => {}
            }
        }
        if method != Method::JointFree {
            q_min.0 = crate::solve::limit_mean(obs, self.leg, &self.a, &self.b, LegState::Min);
            q_max.0 = crate::solve::limit_mean(obs, self.leg, &self.a, &self.b, LegState::Max);
        }
        (self.q_min, self.sigma_q_min) = q_min;
        (self.q_max, self.sigma_q_max) = q_max;
        (self.q0, self.sigma_q0) = q0;
        self.parameters = x;
        self.covariance = cov;
    }
}

impl CalibrationEstimate {
    /// The identified kinematic model.
    pub fn model(&self) -> GoughStewart {
        GoughStewart::new(std::array::from_fn(|i| self.legs[i].a), std::array::from_fn(|i| self.legs[i].b))
    }

    /// Indices of the images used by at least one leg.
    pub fn images_used(&self) -> Vec<usize> {
        let mut used = vec![false; self.images];
        for l in &self.legs {
            for r in &l.residuals {
                used[r.image] = true;
            }
        }
        (0..self.images).filter(|&k| used[k]).collect()
    }

    /// Images flagged as outliers by any leg: (image, leg, normalized residual).
    pub fn outliers(&self) -> Vec<(usize, usize, f64)> {
        let mut out: Vec<_> = self
            .legs
            .iter()
            .flat_map(|l| l.residuals.iter().filter(|r| r.outlier).map(move |r| (r.image, l.leg, r.normalized)))
            .collect();
        out.sort_by_key(|o| (o.0, o.1));
        out
    }

    /// The result in the data-set contract's calib.toml form.
    pub fn to_contract(
        &self,
        configuration: jointfree_scene::Configuration,
    ) -> jointfree_scene::dataset::Calibration {
        use jointfree_scene::dataset::{CalibLeg, Calibration as Contract, CALIB_FORMAT};
        let arr = |v: &Vector3<f64>| [v.x, v.y, v.z];
        Contract {
            format: CALIB_FORMAT.into(),
            method: self.method.as_str().into(),
            configuration,
            residual_unit: Some("m (leg length)".into()),
            legs: self
                .legs
                .iter()
                .map(|l| CalibLeg {
                    a: arr(&l.a),
                    b: arr(&l.b),
                    q_min: l.q_min,
                    q_max: l.q_max,
                    q0: l.q0,
                    sigma_a: Some(arr(&l.sigma_a)),
                    sigma_b: Some(arr(&l.sigma_b)),
                    rms_residual: Some(l.rms_residual),
                })
                .collect(),
        }
    }
}
