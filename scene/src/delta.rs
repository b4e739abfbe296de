//! The Delta robot's scenario (`mechanism = "delta"`): its CAD design and
//! manufacturing errors, the camera, the pattern on the nacelle, the arms'
//! drives, image noise, encoders and the servo task, read from TOML with
//! every key checked, and the contract's Delta files: dataset.toml's images
//! carry three arm states, truth.toml and calib.toml the Delta's eq. 8
//! parameters per arm.
//!
//! Frames and units as in the rest of the crate; the Delta's base frame has
//! z up with the nacelle hanging below (kinematics' `DeltaDesign`), its
//! nacelle frame has the base's axes. Joints are arm angles in radians, so
//! `[actuators]` (speeds rad/s, backlash and stop repeatability rad),
//! `[encoders]` and `servo.max_leg_speed` (rad/s) are in radians here.

use std::fmt::Write as _;
use std::path::Path;

use jointfree_kinematics::delta::{perturbed_delta, DeltaErrors};
use jointfree_kinematics::limits::LegState;
use jointfree_kinematics::robot::ActuatorModel;
use jointfree_kinematics::se3::pose_from_vectors;
use jointfree_kinematics::{ArmLimits, Delta, DeltaDesign, Isometry3, DELTA_LEGS};
use serde::{Deserialize, Serialize};

use crate::scenario::{fixed_from_base, mechanism_of, platform_from_mobile, validate_sensing, CameraSpec, EncoderSpec, ImageSpec, Mechanism, PatternSpec, ServoSpec};
use crate::{write_atomic, Camera, Pattern, SceneError};

/// The built-in Delta scenario, embedded in the binary.
pub const DELTA_SCENARIO: &str = include_str!("../scenarios/delta.toml");

/// The Delta's CAD design, its stops and its manufacturing errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeltaSpec {
    /// Radius of the circle of actuator points A_i, metres.
    pub base_radius: f64,
    /// Radius of the circle of forearm attachments B_i on the nacelle, metres.
    pub nacelle_radius: f64,
    /// Arm length l_i and forearm length L_i, metres.
    pub arm: f64,
    pub forearm: f64,
    /// CAD stops of every arm, radians (q > 0 lowers the arm).
    pub q_min: f64,
    pub q_max: f64,
    /// Every arm's angle at the home pose, radians.
    pub home_angle: f64,
    /// 1σ of the manufacturing errors: per coordinate of A_i and B_i (m), of
    /// each l_i and L_i (m), of each arm plane's orientation (rad, per
    /// axis) and of each true stop (rad).
    pub point_error_sigma: f64,
    pub length_error_sigma: f64,
    pub axis_error_sigma: f64,
    pub stop_error_sigma: f64,
    pub error_seed: u64,
    /// The calibration images: while one arm is pressed against a stop the
    /// other two visit a `stop_grid` x `stop_grid` grid of angles, this far
    /// (rad) inside their stops.
    #[serde(default = "default_grid")]
    pub stop_grid: usize,
    #[serde(default = "default_margin")]
    pub stop_margin: f64,
}

fn default_grid() -> usize {
    3
}
fn default_margin() -> f64 {
    0.1
}

/// A complete Delta scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeltaScenario {
    pub name: String,
    /// `"delta"`.
    pub mechanism: Mechanism,
    pub delta: DeltaSpec,
    /// `mount`: base_from_camera (eye-to-hand) or nacelle_from_camera.
    pub camera: CameraSpec,
    /// `mount`: nacelle_from_pattern (eye-to-hand) or base_from_pattern.
    pub pattern: PatternSpec,
    /// The arms' drives, in radians.
    #[serde(default)]
    pub actuators: ActuatorModel,
    #[serde(default)]
    pub image: ImageSpec,
    /// Arm encoders (rad), for comparisons only: the calibration never reads them.
    #[serde(default)]
    pub encoders: EncoderSpec,
    /// Goal and initial error: translations only (the nacelle cannot turn);
    /// `max_leg_speed` is the arms' speed limit, rad/s.
    pub servo: ServoSpec,
    #[serde(default)]
    pub free_images: usize,
}

impl DeltaScenario {
    /// The built-in Delta: 0.2 m actuator circle, 0.25 m arms, 0.6 m
    /// forearms, a 3 x 3 pattern on the nacelle's top face, watched
    /// eye-to-hand from the side and above through the default scenario's
    /// realistic camera.
    // Named as the hexapod's `Scenario::default_scenario` is.
    #[allow(clippy::self_named_constructors)]
    pub fn delta_scenario() -> Self {
        // The embedded file is tested; a failure here is a build defect.
        Self::from_toml_str(DELTA_SCENARIO, Path::new("<built-in delta>")).unwrap_or_else(|e| panic!("built-in scenario is invalid: {e}"))
    }

    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io { path: path.to_path_buf(), source })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates; `path` only names the source in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, SceneError> {
        if mechanism_of(text, path)? != Mechanism::Delta {
            return Err(SceneError::invalid(path, "mechanism", "must be \"delta\" for a Delta scenario"));
        }
        let s: DeltaScenario = toml::from_str(text).map_err(|e| SceneError::Parse { path: path.to_path_buf(), message: e.to_string() })?;
        s.validate(path)?;
        Ok(s)
    }

    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    fn validate(&self, path: &Path) -> Result<(), SceneError> {
        let bad = |key: &str, reason: String| Err(SceneError::invalid(path, key, reason));
        let d = &self.delta;
        self.design().validate().map_err(|e| SceneError::invalid(path, "delta", e.to_string()))?;
        for (key, v) in [
            ("delta.point_error_sigma", d.point_error_sigma),
            ("delta.length_error_sigma", d.length_error_sigma),
            ("delta.axis_error_sigma", d.axis_error_sigma),
            ("delta.stop_error_sigma", d.stop_error_sigma),
            ("delta.stop_margin", d.stop_margin),
        ] {
            if !v.is_finite() || v < 0.0 {
                return bad(key, format!("must be finite and >= 0, got {v}"));
            }
        }
        if !(d.q_min.is_finite() && d.q_max.is_finite() && d.q_max > d.q_min) {
            return bad("delta.q_max", format!("must be finite and exceed delta.q_min ({} <= {})", d.q_max, d.q_min));
        }
        if !(d.q_min..=d.q_max).contains(&d.home_angle) {
            return bad("delta.home_angle", format!("must lie between the stops {} and {} rad, got {}", d.q_min, d.q_max, d.home_angle));
        }
        if d.stop_grid < 2 {
            return bad("delta.stop_grid", format!("must be >= 2, got {}", d.stop_grid));
        }
        if 2.0 * d.stop_margin >= d.q_max - d.q_min {
            return bad("delta.stop_margin", format!("leaves no room between the stops ({} rad each side of {} rad)", d.stop_margin, d.q_max - d.q_min));
        }
        validate_sensing(path, &self.camera, &self.pattern, &self.actuators, &self.image, &self.encoders, &self.servo)?;
        for (key, p) in [("servo.goal.rotation", &self.servo.goal), ("servo.initial_error.rotation", &self.servo.initial_error)] {
            if p.rotation.iter().any(|v| *v != 0.0) {
                return bad(key, "must be zero: a Delta's nacelle only translates".into());
            }
        }
        // Every pose the task needs must be reachable by the CAD model
        // within its stops: home, goal and start.
        self.design().home(d.home_angle).map_err(|e| SceneError::invalid(path, "delta.home_angle", e.to_string()))?;
        let model = self.nominal_model();
        let (goal, start) = self.servo_poses();
        for (key, pose) in [("servo.goal", goal), ("servo.initial_error", start)] {
            match model.joint_angles(&pose) {
                Ok(q) if q.iter().all(|q| (d.q_min..=d.q_max).contains(q)) => {}
                Ok(q) => return bad(key, format!("puts the arms at {q:?} rad, outside the stops [{}, {}]", d.q_min, d.q_max)),
                Err(e) => return bad(key, format!("out of the Delta's reach: {e}")),
            }
        }
        Ok(())
    }

    pub fn design(&self) -> DeltaDesign {
        let d = &self.delta;
        DeltaDesign { base_radius: d.base_radius, nacelle_radius: d.nacelle_radius, arm: d.arm, forearm: d.forearm }
    }

    pub fn camera_model(&self) -> Camera {
        self.camera.model()
    }

    /// The pattern, for callers after validation (which checked it).
    pub fn pattern(&self) -> Pattern {
        self.pattern.model().unwrap_or_else(|e| panic!("scenario validated but pattern: {e}"))
    }

    /// fixed_from_base and nacelle_from_mobile.
    pub fn fixed_from_base(&self) -> Isometry3<f64> {
        fixed_from_base(&self.camera, &self.pattern)
    }

    pub fn nacelle_from_mobile(&self) -> Isometry3<f64> {
        platform_from_mobile(&self.camera, &self.pattern)
    }

    /// fixed_from_mobile for a nacelle pose base_from_nacelle.
    pub fn fixed_from_mobile(&self, base_from_nacelle: &Isometry3<f64>) -> Isometry3<f64> {
        self.fixed_from_base() * base_from_nacelle * self.nacelle_from_mobile()
    }

    /// camera_from_pattern for a sensor pose.
    pub fn camera_from_pattern(&self, fixed_from_mobile: &Isometry3<f64>) -> Isometry3<f64> {
        self.camera.configuration.camera_from_pattern(fixed_from_mobile)
    }

    /// The CAD model in the sensor frames.
    pub fn nominal_model(&self) -> Delta {
        // Validated: the design is valid, so is its placement.
        Delta::from_design(&self.design(), &self.fixed_from_base(), &self.nacelle_from_mobile().inverse()).unwrap_or_else(|e| panic!("scenario validated but design: {e}"))
    }

    pub fn nominal_limits(&self) -> ArmLimits {
        ArmLimits::uniform(self.delta.q_min, self.delta.q_max)
    }

    pub fn errors(&self) -> DeltaErrors {
        let d = &self.delta;
        DeltaErrors { points: d.point_error_sigma, lengths: d.length_error_sigma, axes: d.axis_error_sigma, stops: d.stop_error_sigma }
    }

    /// The true robot and its true stops: the CAD plus the seeded errors
    /// (ground truth only). Refused when the errors make it invalid.
    pub fn truth(&self) -> Result<(Delta, ArmLimits), SceneError> {
        perturbed_delta(&self.nominal_model(), &self.nominal_limits(), &self.errors(), self.delta.error_seed)
            .map_err(|e| SceneError::value("delta", format!("the manufacturing errors give no valid robot: {e}")))
    }

    /// Home pose (every arm at `home_angle` on the CAD) in the sensor frames.
    pub fn home_pose(&self) -> Isometry3<f64> {
        let home = self.design().home(self.delta.home_angle).unwrap_or_else(|e| panic!("scenario validated but home: {e}"));
        self.fixed_from_mobile(&home)
    }

    /// The goal and initial poses in the sensor frames (the goal's
    /// orientation is the design's: the nacelle's axes are the base's).
    pub fn servo_poses(&self) -> (Isometry3<f64>, Isometry3<f64>) {
        let goal = self.fixed_from_mobile(&self.servo.goal.isometry());
        (goal, goal * self.servo.initial_error.isometry().inverse())
    }
}

/// One `[[leg]]` of a Delta truth.toml or calib.toml: the eq. 8 parameters
/// of one arm (A_i, x_i, y_i fixed frame; B_i mobile frame; l_i, L_i) and
/// its stops.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeltaLeg {
    pub a: [f64; 3],
    pub x: [f64; 3],
    pub y: [f64; 3],
    pub b: [f64; 3],
    pub arm: f64,
    pub forearm: f64,
    pub q_min: f64,
    pub q_max: f64,
    /// What the images identify (calib.toml): the elbow at each stop (fixed
    /// frame, in the gauge B_i = the model's) and 1σ per coordinate, the
    /// forearm's 1σ, the arm's condition number and RMS residual (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub elbow_min: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub elbow_max: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_elbow_min: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_elbow_max: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_forearm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub condition_number: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_residual: Option<f64>,
}

impl DeltaLeg {
    /// The arm of `model` with stops `limits`, without the identified extras.
    pub fn of(model: &Delta, limits: &ArmLimits, i: usize) -> Self {
        Self {
            a: model.a[i].into(),
            x: model.x[i].into(),
            y: model.y[i].into(),
            b: model.b[i].into(),
            arm: model.arm[i],
            forearm: model.forearm[i],
            q_min: limits.min[i],
            q_max: limits.max[i],
            elbow_min: None,
            elbow_max: None,
            sigma_elbow_min: None,
            sigma_elbow_max: None,
            sigma_forearm: None,
            condition_number: None,
            rms_residual: None,
        }
    }

    fn numbers(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self.a.iter().chain(&self.x).chain(&self.y).chain(&self.b).copied().collect();
        v.extend([self.arm, self.forearm, self.q_min, self.q_max]);
        for o in [&self.elbow_min, &self.elbow_max, &self.sigma_elbow_min, &self.sigma_elbow_max] {
            v.extend(o.iter().flatten());
        }
        v.extend(self.sigma_forearm.iter().chain(&self.condition_number).chain(&self.rms_residual));
        v
    }
}

/// The model and stops of three `[[leg]]` tables; the error names `path`
/// and the leg whose parameters do not make a Delta.
fn model_of(legs: &[DeltaLeg], path: &Path) -> Result<(Delta, ArmLimits), SceneError> {
    if legs.len() != DELTA_LEGS {
        return Err(SceneError::invalid(path, "leg", format!("a Delta has {DELTA_LEGS} arms, found {} [[leg]] tables", legs.len())));
    }
    if let Some(i) = legs.iter().position(|l| l.numbers().iter().any(|v| !v.is_finite())) {
        return Err(SceneError::invalid(path, format!("leg[{i}]"), "every number must be finite"));
    }
    let v = |f: &dyn Fn(&DeltaLeg) -> [f64; 3]| std::array::from_fn(|i| f(&legs[i]).into());
    let model = Delta::new(v(&|l| l.a), v(&|l| l.x), v(&|l| l.y), v(&|l| l.b), std::array::from_fn(|i| legs[i].arm), std::array::from_fn(|i| legs[i].forearm))
        .map_err(|e| SceneError::invalid(path, "leg", e.to_string()))?;
    let limits = ArmLimits { min: std::array::from_fn(|i| legs[i].q_min), max: std::array::from_fn(|i| legs[i].q_max) };
    if let Some(i) = (0..DELTA_LEGS).find(|&i| limits.max[i] <= limits.min[i]) {
        return Err(SceneError::invalid(path, format!("leg[{i}].q_max"), format!("must exceed q_min ({} <= {})", limits.max[i], limits.min[i])));
    }
    Ok((model, limits))
}

fn check_mechanism(text: &str, path: &Path) -> Result<(), SceneError> {
    match mechanism_of(text, path)? {
        Mechanism::Delta => Ok(()),
        other => Err(SceneError::invalid(path, "mechanism", format!("is {:?} (a {} file), expected \"delta\"", other.as_str(), other.as_str()))),
    }
}

/// One image of a Delta truth.toml: camera_from_pattern and the true arm angles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeltaTruthImage {
    pub file: String,
    pub translation: [f64; 3],
    pub rotation: [f64; 3],
    pub arm_angles: [f64; DELTA_LEGS],
}

impl DeltaTruthImage {
    pub fn camera_from_pattern(&self) -> Isometry3<f64> {
        pose_from_vectors(self.translation.into(), self.rotation.into())
    }
}

/// truth.toml of a synthetic Delta data set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeltaTruth {
    pub format: String,
    pub mechanism: Mechanism,
    #[serde(rename = "leg")]
    pub legs: Vec<DeltaLeg>,
    #[serde(default, rename = "image")]
    pub images: Vec<DeltaTruthImage>,
}

impl DeltaTruth {
    pub fn new(model: &Delta, limits: &ArmLimits, images: Vec<DeltaTruthImage>) -> Self {
        Self { format: crate::dataset::TRUTH_FORMAT.into(), mechanism: Mechanism::Delta, legs: (0..DELTA_LEGS).map(|i| DeltaLeg::of(model, limits, i)).collect(), images }
    }

    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let file = if path.is_dir() { path.join("truth.toml") } else { path.to_path_buf() };
        let text = std::fs::read_to_string(&file).map_err(|source| SceneError::Io { path: file.clone(), source })?;
        check_mechanism(&text, &file)?;
        let t: DeltaTruth = toml::from_str(&text).map_err(|e| SceneError::Parse { path: file.clone(), message: e.to_string() })?;
        if t.format != crate::dataset::TRUTH_FORMAT {
            return Err(SceneError::Format { path: file, found: t.format, expected: crate::dataset::TRUTH_FORMAT });
        }
        model_of(&t.legs, &file)?;
        Ok(t)
    }

    /// The true robot and stops.
    pub fn model(&self) -> Result<(Delta, ArmLimits), SceneError> {
        model_of(&self.legs, Path::new("truth.toml"))
    }

    pub fn image(&self, file: &str) -> Option<&DeltaTruthImage> {
        self.images.iter().find(|i| i.file == file)
    }

    pub fn write(&self, path: &Path) -> Result<(), SceneError> {
        let mut nums: Vec<f64> = self.legs.iter().flat_map(DeltaLeg::numbers).collect();
        nums.extend(self.images.iter().flat_map(|i| i.translation.iter().chain(&i.rotation).chain(&i.arm_angles).copied()));
        if nums.iter().any(|v| !v.is_finite()) {
            return Err(SceneError::invalid(path, "leg", "refusing to write a non-finite number"));
        }
        let text = ordered_toml(self, path)?;
        write_atomic(path, text.as_bytes())
    }
}

/// calib.toml of a Delta: the calibrated model per arm and what the images identified.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeltaCalibrationFile {
    pub format: String,
    pub mechanism: Mechanism,
    pub method: String,
    pub configuration: crate::Configuration,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_unit: Option<String>,
    #[serde(rename = "leg")]
    pub legs: Vec<DeltaLeg>,
}

impl DeltaCalibrationFile {
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io { path: path.to_path_buf(), source })?;
        check_mechanism(&text, path)?;
        let c: DeltaCalibrationFile = toml::from_str(&text).map_err(|e| SceneError::Parse { path: path.to_path_buf(), message: e.to_string() })?;
        if c.format != crate::dataset::CALIB_FORMAT {
            return Err(SceneError::Format { path: path.to_path_buf(), found: c.format, expected: crate::dataset::CALIB_FORMAT });
        }
        model_of(&c.legs, path)?;
        Ok(c)
    }

    /// The calibrated model and its stops.
    pub fn model(&self) -> Result<(Delta, ArmLimits), SceneError> {
        model_of(&self.legs, Path::new("calib.toml"))
    }

    pub fn write(&self, path: &Path) -> Result<(), SceneError> {
        if self.legs.iter().flat_map(DeltaLeg::numbers).any(|v| !v.is_finite()) {
            return Err(SceneError::invalid(path, "leg", "refusing to write a non-finite number"));
        }
        let text = ordered_toml(self, path)?;
        write_atomic(path, text.as_bytes())
    }
}

/// TOML with `format` and `mechanism` first, as the contract shows them.
fn ordered_toml<T: Serialize>(value: &T, path: &Path) -> Result<String, SceneError> {
    let text = toml::to_string(value).map_err(|e| SceneError::Parse { path: path.to_path_buf(), message: e.to_string() })?;
    let (mut head, mut rest) = (String::new(), String::new());
    for line in text.lines() {
        if line.starts_with("format = ") || line.starts_with("mechanism = ") {
            let _ = writeln!(head, "{line}");
        } else {
            let _ = writeln!(rest, "{line}");
        }
    }
    Ok(head + &rest)
}

/// The arm states of a Delta image, as dataset.toml writes them.
pub fn arm_states(stops: &[Option<bool>; DELTA_LEGS]) -> [LegState; DELTA_LEGS] {
    stops.map(|s| match s {
        Some(true) => LegState::Max,
        Some(false) => LegState::Min,
        None => LegState::Free,
    })
}

/// The stops of a Delta image's arm states (`Some(true)`: upper stop).
pub fn stops_of(states: &[LegState; DELTA_LEGS]) -> [Option<bool>; DELTA_LEGS] {
    states.map(|s| match s {
        LegState::Max => Some(true),
        LegState::Min => Some(false),
        LegState::Free => None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::AnyScenario;

    fn err_of(text: &str) -> String {
        DeltaScenario::from_toml_str(text, Path::new("d.toml")).expect_err("must be refused").to_string()
    }

    /// Mutation: `fixed_from_mobile` without the nacelle's mount (pattern
    /// frame taken for the nacelle's) moves the home pattern 1 cm: the
    /// eq. 8 residual check fails.
    #[test]
    fn the_built_in_delta_loads_and_its_task_is_reachable() {
        let s = DeltaScenario::delta_scenario();
        assert_eq!(s.pattern().dots.len(), 9);
        let again = DeltaScenario::from_toml_str(&s.to_toml_string(), Path::new("x")).expect("round trip");
        assert_eq!(again, s);
        assert!(matches!(AnyScenario::builtin("delta"), Some(AnyScenario::Delta(_))));
        // At home every CAD arm is at the home angle.
        let q = s.nominal_model().joint_angles(&s.home_pose()).expect("home reachable");
        for qi in q {
            assert!((qi - s.delta.home_angle).abs() < 1e-9, "{q:?}");
        }
        // The true robot differs from the CAD by about the stated errors and
        // reaches the servo task within its true stops.
        let (truth, limits) = s.truth().expect("valid truth");
        let n = s.nominal_model();
        let da = (0..3).map(|i| (truth.a[i] - n.a[i]).norm()).fold(0.0, f64::max);
        assert!(da > 0.0 && da < 6.0 * s.delta.point_error_sigma * 3f64.sqrt(), "{da}");
        let (goal, start) = s.servo_poses();
        for p in [goal, start, s.home_pose()] {
            let q = truth.joint_angles(&p).expect("reachable");
            limits.check(&q).expect("within the true stops");
        }
        // The pattern is in view at the start, goal and every stop corner.
        let cam = s.camera_model();
        for pose in [goal, start] {
            for d in s.pattern().dots {
                let p = cam.project(&(s.camera_from_pattern(&pose) * nalgebra::Point3::new(d.x, d.y, 0.0))).expect("in front");
                assert!(cam.contains(&p), "dot at {p} out of the image");
            }
        }
        // The initial error is a pure translation of 40-60 mm.
        let (dt, dr) = jointfree_kinematics::se3::pose_distance(&goal, &start);
        assert!((0.03..0.08).contains(&dt) && dr < 1e-12, "{dt} {dr}");
    }

    #[test]
    fn bad_delta_keys_are_named() {
        let e = err_of(&DELTA_SCENARIO.replace("forearm = 0.6", "forearm = -0.6"));
        assert!(e.contains("delta") && e.contains("forearm") && e.contains("d.toml"), "{e}");
        let e = err_of(&DELTA_SCENARIO.replace("q_max = 0.9", "q_max = 0.05"));
        assert!(e.contains("delta.q_max"), "{e}");
        let e = err_of(&DELTA_SCENARIO.replace("base_radius", "base_radus"));
        assert!(e.contains("base_radus"), "{e}");
        let e = err_of(&DELTA_SCENARIO.replace("initial_error = { translation = [", "initial_error = { rotation = [0.0, 0.0, 0.1], translation = ["));
        assert!(e.contains("servo.initial_error.rotation") && e.contains("only translates"), "{e}");
        let far = DELTA_SCENARIO.replace("goal = { translation = [0.0, 0.0, -0.6146]", "goal = { translation = [0.0, 0.0, -0.95]");
        assert_ne!(far, DELTA_SCENARIO, "the test's goal line must match the file");
        let e = err_of(&far);
        assert!(e.contains("servo.goal"), "{e}");
        // A hexapod reader refuses a Delta file by its mechanism, and the other way round.
        let e = crate::Scenario::from_toml_str(DELTA_SCENARIO, Path::new("d.toml")).expect_err("a Delta").to_string();
        assert!(e.contains("mechanism"), "{e}");
        let e = DeltaScenario::from_toml_str(crate::scenario::DEFAULT_SCENARIO, Path::new("h.toml")).expect_err("a hexapod").to_string();
        assert!(e.contains("mechanism"), "{e}");
        let e = AnyScenario::from_toml_str(&DELTA_SCENARIO.replace("mechanism = \"delta\"", "mechanism = \"scara\""), Path::new("d.toml")).expect_err("unknown").to_string();
        assert!(e.contains("scara") && e.contains("mechanism"), "{e}");
    }

    /// Mutation: `model_of` taking x for y (`v(&|l| l.x)` twice) refuses the
    /// file (x·y = 1): fails.
    #[test]
    fn delta_truth_and_calibration_files_round_trip() {
        let s = DeltaScenario::delta_scenario();
        let (truth, limits) = s.truth().expect("truth");
        let dir = tempfile::tempdir().expect("tmp");
        let t = DeltaTruth::new(&truth, &limits, vec![DeltaTruthImage { file: "images/a.png".into(), translation: [0.1, 0.2, 0.7], rotation: [2.0, 0.1, 0.0], arm_angles: [0.1, 0.5, 0.9] }]);
        let path = dir.path().join("truth.toml");
        t.write(&path).expect("writes");
        let text = std::fs::read_to_string(&path).expect("read");
        assert!(text.starts_with("format = \"jointfree-truth/1\"\nmechanism = \"delta\"\n"), "{text}");
        let back = DeltaTruth::load(dir.path()).expect("reads");
        assert_eq!(back, t);
        assert_eq!(back.model().expect("model"), (truth.clone(), limits));
        // The hexapod's reader refuses it by the leg count, with the file named.
        let e = crate::dataset::Truth::load(dir.path()).expect_err("a Delta's truth").to_string();
        assert!(e.contains("truth.toml"), "{e}");
        let mut c = DeltaCalibrationFile {
            format: crate::dataset::CALIB_FORMAT.into(),
            mechanism: Mechanism::Delta,
            method: "joint-free".into(),
            configuration: s.camera.configuration,
            residual_unit: Some("m".into()),
            legs: (0..3).map(|i| DeltaLeg { sigma_forearm: Some(1e-4), ..DeltaLeg::of(&truth, &limits, i) }).collect(),
        };
        let cpath = dir.path().join("calib.toml");
        c.write(&cpath).expect("writes");
        assert_eq!(DeltaCalibrationFile::load(&cpath).expect("reads"), c);
        let e = crate::dataset::Calibration::load(&cpath).expect_err("a Delta's calibration").to_string();
        assert!(e.contains("delta") && e.contains("calib.toml"), "{e}");
        c.legs[1].forearm = f64::NAN;
        assert!(c.write(&cpath).is_err());
        std::fs::write(&cpath, std::fs::read_to_string(&path).expect("r").replace("format = \"jointfree-truth/1\"", "format = \"jointfree-calib/1\"\nmethod = \"x\"\nconfiguration = \"eye-to-hand\"")).expect("w");
        DeltaCalibrationFile::load(&cpath).expect("a truth's legs are a calibration's");
        let bad = std::fs::read_to_string(&cpath).expect("r").replacen("arm = ", "arm = -", 1);
        std::fs::write(&cpath, bad).expect("w");
        let e = DeltaCalibrationFile::load(&cpath).expect_err("negative arm").to_string();
        assert!(e.contains("arm") && e.contains("calib.toml"), "{e}");
    }
}
