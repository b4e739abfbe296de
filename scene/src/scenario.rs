//! The scenario: robot, camera, pattern, actuators, image noise, encoders
//! and the servo task, read from TOML with every key checked.

use std::path::Path;

use jointfree_kinematics::robot::{perturbed_geometry, ActuatorModel};
use jointfree_kinematics::se3::pose_from_vectors;
use jointfree_kinematics::{GoughStewart, Isometry3, LegLimits, Vector3, LEGS};
use serde::{Deserialize, Serialize};

use crate::{Camera, Pattern, Polarity, SceneError};

/// The built-in default scenario, embedded in the binary: the desktop rig
/// through a realistic camera (blur σ 0.7 px, shot and read noise,
/// vignetting, 8 bits).
pub const DEFAULT_SCENARIO: &str = include_str!("../scenarios/default.toml");
/// The same rig and camera with a dense 7x7 pattern.
pub const DENSE_SCENARIO: &str = include_str!("../scenarios/dense.toml");
/// The default rig through an ideal lens: no blur, read noise only, no
/// vignetting (the renderer's own model, and the default before #14).
pub const SHARP_SCENARIO: &str = include_str!("../scenarios/sharp.toml");

/// Where the sensor sits (section 2, Figs. 2-4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Configuration {
    /// Camera fixed to the base, pattern on the platform: fixed = camera.
    #[serde(rename = "eye-to-hand")]
    EyeToHand,
    /// Camera on the platform, pattern on the base: fixed = pattern.
    #[serde(rename = "eye-in-hand")]
    EyeInHand,
}

impl Configuration {
    pub fn as_str(self) -> &'static str {
        match self {
            Configuration::EyeToHand => "eye-to-hand",
            Configuration::EyeInHand => "eye-in-hand",
        }
    }

    /// fixed_from_mobile of a measured camera_from_pattern (eq. 16-17): the
    /// measurement itself eye-to-hand, its inverse eye-in-hand. The map is
    /// its own inverse, so it also gives camera_from_pattern of a
    /// fixed_from_mobile; [`Configuration::camera_from_pattern`] names that use.
    pub fn fixed_from_mobile(self, camera_from_pattern: &Isometry3<f64>) -> Isometry3<f64> {
        match self {
            Configuration::EyeToHand => *camera_from_pattern,
            Configuration::EyeInHand => camera_from_pattern.inverse(),
        }
    }

    /// camera_from_pattern (what vision measures) of a sensor pose fixed_from_mobile.
    pub fn camera_from_pattern(self, fixed_from_mobile: &Isometry3<f64>) -> Isometry3<f64> {
        self.fixed_from_mobile(fixed_from_mobile)
    }
}

/// A rigid pose as written in TOML: translation (m) and rotation vector (rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSpec {
    pub translation: [f64; 3],
    #[serde(default)]
    pub rotation: [f64; 3],
}

impl PoseSpec {
    pub fn isometry(&self) -> Isometry3<f64> {
        pose_from_vectors(self.translation.into(), self.rotation.into())
    }
}

/// Nominal (CAD) geometry of the hexapod, in the base and platform frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// Radius of the circle of base joints A_i, metres.
    pub base_radius: f64,
    /// Radius of the circle of platform joints B_i, metres.
    pub platform_radius: f64,
    /// Half the angle between the two base joints of a pair, radians.
    pub base_half_angle: f64,
    /// Half the angle between the two platform joints of a pair, radians.
    pub platform_half_angle: f64,
    /// Explicit base joints (base frame), overriding the circle when given.
    #[serde(default)]
    pub base_points: Option<[[f64; 3]; LEGS]>,
    /// Explicit platform joints (platform frame), overriding the circle.
    #[serde(default)]
    pub platform_points: Option<[[f64; 3]; LEGS]>,
    /// Nominal leg-length limits, metres.
    pub leg_min: f64,
    pub leg_max: f64,
    /// 1σ per axis of the manufacturing error on every A_i and B_i, metres.
    pub error_sigma: f64,
    pub error_seed: u64,
    /// 1σ of the error on each true joint limit, metres.
    #[serde(default)]
    pub limit_error_sigma: f64,
    /// Home pose of the platform in the base frame (base_from_platform).
    pub home: PoseSpec,
}

/// The camera: intrinsics, configuration and where it is mounted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub configuration: Configuration,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default)]
    pub distortion: [f64; 5],
    /// base_from_camera (eye-to-hand) or platform_from_camera (eye-in-hand).
    pub mount: PoseSpec,
}

/// The dot pattern and where it is mounted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatternSpec {
    /// `grid` (n x n with one marker) or `explicit` (the `dots` list).
    #[serde(default = "default_layout")]
    pub layout: String,
    #[serde(default)]
    pub grid_size: Option<usize>,
    #[serde(default)]
    pub spacing: Option<f64>,
    #[serde(default)]
    pub radius: Option<f64>,
    #[serde(default)]
    pub marker_radius: Option<f64>,
    #[serde(default)]
    pub dots: Option<Vec<crate::Dot>>,
    pub polarity: Polarity,
    #[serde(default = "default_face")]
    pub viewed_from: crate::Face,
    /// Grey level of the plate and of the dots, as fractions of full scale.
    pub plate_level: f64,
    pub dot_level: f64,
    /// platform_from_pattern (eye-to-hand) or base_from_pattern (eye-in-hand).
    pub mount: PoseSpec,
}

fn default_layout() -> String {
    "grid".into()
}
fn default_face() -> crate::Face {
    crate::Face::PlusZ
}

/// Image formation beyond the ideal pinhole: all optional, all seeded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImageSpec {
    /// Gaussian defocus blur, σ in pixels (0: none).
    pub blur_sigma: f64,
    /// Vignetting: relative intensity loss at the image corners (0..1).
    pub vignetting: f64,
    /// Read noise, σ in grey levels of an 8-bit scale.
    pub read_noise: f64,
    /// Full-well capacity in electrons at full scale, for shot noise (0: none).
    pub full_well: f64,
    /// Exposure multiplier; values above full scale saturate.
    pub exposure: f64,
    /// 8 or 16.
    pub bit_depth: u32,
    pub seed: u64,
}

impl Default for ImageSpec {
    fn default() -> Self {
        Self { blur_sigma: 0.0, vignetting: 0.0, read_noise: 0.0, full_well: 0.0, exposure: 1.0, bit_depth: 8, seed: 1 }
    }
}

/// Half-width of the image blur's kernel, px: 3σ rounded up, at least 1
/// (0 without blur).
pub fn blur_radius(sigma: f64) -> u32 {
    if sigma > 0.0 {
        (3.0 * sigma).ceil().max(1.0) as u32
    } else {
        0
    }
}

/// The image blur's normalised Gaussian weights on the pixel grid, taps
/// −[`blur_radius`]..=[`blur_radius`] (`[1]` without blur): what the
/// renderer applies after the pixel's area, and what the image-formation
/// bound models for its images.
pub fn blur_taps(sigma: f64) -> Vec<f64> {
    let r = blur_radius(sigma) as i64;
    if r == 0 {
        return vec![1.0];
    }
    let raw: Vec<f64> = (-r..=r).map(|k| (-0.5 * (k as f64 / sigma).powi(2)).exp()).collect();
    let sum: f64 = raw.iter().sum();
    raw.iter().map(|v| v / sum).collect()
}

impl ImageSpec {
    /// The most blur the renderer's kernel holds, σ in pixels.
    pub const MAX_BLUR_SIGMA: f64 = 20.0;

    /// Checks the effects: the scenario's and the renderer's one check. The
    /// error names the key ([`SceneError::InvalidValue`], `bit_depth`...).
    pub fn validate(&self) -> Result<(), SceneError> {
        if !self.exposure.is_finite() || self.exposure <= 0.0 {
            return Err(SceneError::value("exposure", format!("must be finite and > 0, got {}", self.exposure)));
        }
        for (key, v) in [("blur_sigma", self.blur_sigma), ("read_noise", self.read_noise), ("full_well", self.full_well)] {
            if !v.is_finite() || v < 0.0 {
                return Err(SceneError::value(key, format!("must be finite and >= 0, got {v}")));
            }
        }
        if self.blur_sigma > Self::MAX_BLUR_SIGMA {
            return Err(SceneError::value("blur_sigma", format!("at most {} pixels, got {}", Self::MAX_BLUR_SIGMA, self.blur_sigma)));
        }
        if !(0.0..1.0).contains(&self.vignetting) {
            return Err(SceneError::value("vignetting", format!("must be in [0, 1), got {}", self.vignetting)));
        }
        if self.bit_depth != 8 && self.bit_depth != 16 {
            return Err(SceneError::value("bit_depth", format!("must be 8 or 16, got {}", self.bit_depth)));
        }
        Ok(())
    }
}

/// Encoder readings for the joint-reading calibration methods: each leg
/// reads its length plus an unknown constant offset plus noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EncoderSpec {
    pub offset_sigma: f64,
    pub noise_sigma: f64,
    pub seed: u64,
}

impl Default for EncoderSpec {
    fn default() -> Self {
        Self { offset_sigma: 0.01, noise_sigma: 2e-6, seed: 5 }
    }
}

/// The servo task of the paper's Table 1 and the loop's timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoSpec {
    /// Goal pose of the platform, base_from_platform.
    pub goal: PoseSpec,
    /// Initial servo error s = (ᵐt_m*, u·θ) of eq. 10: the goal's pose in
    /// the initial mobile frame (m_from_m*), as translation and rotation.
    pub initial_error: PoseSpec,
    /// Camera frame rate, Hz; the control period is its inverse.
    pub frame_rate: f64,
    /// Simulation step of the actuators, seconds.
    pub sim_step: f64,
    /// Leg-velocity saturation, m/s.
    pub max_leg_speed: f64,
    /// Give up after this much simulated time, seconds.
    pub timeout: f64,
}

/// A complete scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    /// Always the Gough-Stewart platform here (the key's default); a
    /// `"delta"` file is a [`crate::delta::DeltaScenario`] ([`AnyScenario`] reads either).
    #[serde(default, skip_serializing_if = "Mechanism::is_gough_stewart")]
    pub mechanism: Mechanism,
    pub robot: RobotSpec,
    pub camera: CameraSpec,
    pub pattern: PatternSpec,
    #[serde(default)]
    pub actuators: ActuatorModel,
    #[serde(default)]
    pub image: ImageSpec,
    #[serde(default)]
    pub encoders: EncoderSpec,
    pub servo: ServoSpec,
    /// Number of images at free poses that `jointfree dataset` adds.
    #[serde(default)]
    pub free_images: usize,
}

impl Scenario {
    /// The built-in desktop hexapod with the paper's 9-dot pattern, seen
    /// through a realistic camera (blur σ 0.7 px, shot and read noise,
    /// vignetting, 8 bits).
    pub fn default_scenario() -> Self {
        // The embedded file is tested; a failure here is a build defect.
        Self::from_toml_str(DEFAULT_SCENARIO, Path::new("<built-in default>"))
            .unwrap_or_else(|e| panic!("built-in scenario is invalid: {e}"))
    }

    /// The built-in scenario with a dense 7x7 pattern, same camera.
    pub fn dense_scenario() -> Self {
        Self::from_toml_str(DENSE_SCENARIO, Path::new("<built-in dense>"))
            .unwrap_or_else(|e| panic!("built-in scenario is invalid: {e}"))
    }

    /// The built-in default rig through an ideal lens (no blur, read noise
    /// only, no vignetting, 8 bits).
    pub fn sharp_scenario() -> Self {
        Self::from_toml_str(SHARP_SCENARIO, Path::new("<built-in sharp>"))
            .unwrap_or_else(|e| panic!("built-in scenario is invalid: {e}"))
    }

    /// A built-in scenario by name (`default`, `dense`, `sharp`).
    pub fn builtin(name: &str) -> Option<Self> {
        match name {
            "default" => Some(Self::default_scenario()),
            "dense" => Some(Self::dense_scenario()),
            "sharp" => Some(Self::sharp_scenario()),
            _ => None,
        }
    }

    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io { path: path.to_path_buf(), source })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates; `path` only names the source in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, SceneError> {
        if mechanism_of(text, path)? != Mechanism::GoughStewart {
            return Err(SceneError::invalid(path, "mechanism", "is a Delta scenario: read it as one (`AnyScenario`), not as a Gough-Stewart scenario"));
        }
        let s: Scenario = toml::from_str(text)
            .map_err(|e| SceneError::Parse { path: path.to_path_buf(), message: e.to_string() })?;
        s.validate(path)?;
        Ok(s)
    }

    pub fn to_toml_string(&self) -> String {
        // Serialising plain data to TOML cannot fail for these types.
        toml::to_string_pretty(self).unwrap_or_default()
    }

    fn validate(&self, path: &Path) -> Result<(), SceneError> {
        let bad = |key: &str, reason: String| Err(SceneError::invalid(path, key, reason));
        let r = &self.robot;
        let positive = [("robot.base_radius", r.base_radius), ("robot.platform_radius", r.platform_radius), ("robot.leg_min", r.leg_min), ("robot.leg_max", r.leg_max)];
        for (key, v) in positive {
            if !v.is_finite() || v <= 0.0 {
                return bad(key, format!("must be finite and > 0, got {v}"));
            }
        }
        for (key, v) in [("robot.error_sigma", r.error_sigma), ("robot.limit_error_sigma", r.limit_error_sigma)] {
            if !v.is_finite() || v < 0.0 {
                return bad(key, format!("must be finite and >= 0, got {v}"));
            }
        }
        if r.leg_max <= r.leg_min {
            return bad("robot.leg_max", format!("must exceed robot.leg_min ({} <= {})", r.leg_max, r.leg_min));
        }
        validate_sensing(path, &self.camera, &self.pattern, &self.actuators, &self.image, &self.encoders, &self.servo)
    }

    /// This rig with a 30-dot pattern (6 x 5 at 30 mm or wider, the corner
    /// dot the marker, this pattern's dot and marker radii) seen by a
    /// 1600x1200 camera of the same focal length and mount, its principal
    /// point as far off centre: vision's larger speed case (`jointfree
    /// bench`). The error names the pattern key when the radii do not give
    /// a valid pattern.
    pub fn with_30_dots(&self) -> Result<Self, SceneError> {
        let mut w = self.clone();
        let p = &self.pattern;
        let r = p.radius.or_else(|| p.dots.as_ref().and_then(|d| d.iter().map(|d| d.r).reduce(f64::min))).unwrap_or(0.008);
        let marker = p.marker_radius.unwrap_or(1.5 * r);
        let spacing = 0.03f64.max(r + marker + 0.006);
        w.pattern.layout = "explicit".into();
        w.pattern.dots = Some(Pattern::rect_grid(6, 5, spacing, r, marker, p.polarity).dots);
        w.camera.cx += (1600.0 - self.camera.width as f64) / 2.0;
        w.camera.cy += (1200.0 - self.camera.height as f64) / 2.0;
        (w.camera.width, w.camera.height) = (1600, 1200);
        w.pattern.model()?.validate()?;
        Ok(w)
    }

    /// The camera model.
    pub fn camera_model(&self) -> Camera {
        self.camera.model()
    }

    /// The dot pattern; the error names the key of `[pattern]` when the
    /// layout is incomplete ([`SceneError::InvalidValue`]).
    pub fn pattern_model(&self) -> Result<Pattern, SceneError> {
        self.pattern.model()
    }

    /// The pattern, for callers after validation (which checked it).
    pub fn pattern(&self) -> Pattern {
        self.pattern_model().unwrap_or_else(|e| panic!("scenario validated but pattern: {e}"))
    }

    /// Nominal joint centres in the base and platform frames.
    pub fn cad_points(&self) -> ([Vector3<f64>; LEGS], [Vector3<f64>; LEGS]) {
        let r = &self.robot;
        let side = |i: usize| if i % 2 == 0 { -1.0 } else { 1.0 };
        let third = 2.0 * std::f64::consts::PI / 3.0;
        let a = match r.base_points {
            Some(p) => p.map(Vector3::from),
            None => std::array::from_fn(|i| {
                let ang = (i / 2) as f64 * third + side(i) * r.base_half_angle;
                Vector3::new(r.base_radius * ang.cos(), r.base_radius * ang.sin(), 0.0)
            }),
        };
        let b = match r.platform_points {
            Some(p) => p.map(Vector3::from),
            None => std::array::from_fn(|i| {
                // Leg i joins the base pair at 120°·k to the platform joints
                // on either side of it: the classic 6-6 layout.
                let ang = (i / 2) as f64 * third + side(i) * (third / 2.0 - r.platform_half_angle);
                Vector3::new(r.platform_radius * ang.cos(), r.platform_radius * ang.sin(), 0.0)
            }),
        };
        (a, b)
    }

    /// fixed_from_base: where the sensor's fixed frame sits on the base.
    pub fn fixed_from_base(&self) -> Isometry3<f64> {
        fixed_from_base(&self.camera, &self.pattern)
    }

    /// platform_from_mobile: where the sensor's mobile frame sits on the platform.
    pub fn platform_from_mobile(&self) -> Isometry3<f64> {
        platform_from_mobile(&self.camera, &self.pattern)
    }

    /// fixed_from_mobile for a platform pose base_from_platform.
    pub fn fixed_from_mobile(&self, base_from_platform: &Isometry3<f64>) -> Isometry3<f64> {
        self.fixed_from_base() * base_from_platform * self.platform_from_mobile()
    }

    /// base_from_platform for a sensor pose fixed_from_mobile.
    pub fn base_from_platform(&self, fixed_from_mobile: &Isometry3<f64>) -> Isometry3<f64> {
        self.fixed_from_base().inverse() * fixed_from_mobile * self.platform_from_mobile().inverse()
    }

    /// camera_from_pattern for a sensor pose (the pose vision measures).
    pub fn camera_from_pattern(&self, fixed_from_mobile: &Isometry3<f64>) -> Isometry3<f64> {
        self.camera.configuration.camera_from_pattern(fixed_from_mobile)
    }

    /// The CAD model in the sensor frames: what a user would start from.
    pub fn nominal_model(&self) -> GoughStewart {
        let (a, b) = self.cad_points();
        GoughStewart::new(a, b).in_frames(&self.fixed_from_base(), &self.platform_from_mobile().inverse())
    }

    /// The true model: CAD plus the seeded manufacturing errors. Ground
    /// truth only: the calibration must find it from images.
    pub fn true_model(&self) -> GoughStewart {
        let (a, b) = self.cad_points();
        let cad = GoughStewart::new(a, b);
        perturbed_geometry(&cad, self.robot.error_sigma, self.robot.error_seed)
            .in_frames(&self.fixed_from_base(), &self.platform_from_mobile().inverse())
    }

    /// Nominal joint limits.
    pub fn nominal_limits(&self) -> LegLimits {
        LegLimits::uniform(self.robot.leg_min, self.robot.leg_max)
    }

    /// True joint limits: nominal plus seeded errors.
    pub fn true_limits(&self) -> LegLimits {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.robot.error_seed ^ 0x1117_u64);
        let s = self.robot.limit_error_sigma;
        let mut draw = || s * rng.sample::<f64, _>(rand_distr::StandardNormal);
        let mut lim = self.nominal_limits();
        for i in 0..LEGS {
            lim.min[i] += draw();
            lim.max[i] += draw();
        }
        lim
    }

    /// Home pose in the sensor frames.
    pub fn home_pose(&self) -> Isometry3<f64> {
        self.fixed_from_mobile(&self.robot.home.isometry())
    }

    /// The servo task's goal and initial poses in the sensor frames.
    pub fn servo_poses(&self) -> (Isometry3<f64>, Isometry3<f64>) {
        let goal = self.fixed_from_mobile(&self.servo.goal.isometry());
        // fixed_from_m = fixed_from_m* · (m_from_m*)⁻¹
        (goal, goal * self.servo.initial_error.isometry().inverse())
    }
}


/// Which parallel mechanism a file describes: the top-level `mechanism` key
/// of scenarios, data sets, truth and calibration files; a file without it
/// is a Gough-Stewart platform's (so every older file still reads).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Mechanism {
    /// Six prismatic legs (joints in metres).
    #[default]
    #[serde(rename = "gough-stewart")]
    GoughStewart,
    /// Clavel's Delta: three revolute arms, parallelogram forearms (joints in radians).
    #[serde(rename = "delta")]
    Delta,
}

impl Mechanism {
    pub fn as_str(self) -> &'static str {
        match self {
            Mechanism::GoughStewart => "gough-stewart",
            Mechanism::Delta => "delta",
        }
    }

    /// How many actuated joints it has.
    pub fn joints(self) -> usize {
        match self {
            Mechanism::GoughStewart => LEGS,
            Mechanism::Delta => jointfree_kinematics::DELTA_LEGS,
        }
    }

    /// The joints' unit: "m" (prismatic) or "rad" (revolute).
    pub fn joint_unit(self) -> &'static str {
        match self {
            Mechanism::GoughStewart => "m",
            Mechanism::Delta => "rad",
        }
    }

    pub fn is_gough_stewart(&self) -> bool {
        *self == Mechanism::GoughStewart
    }
}

/// The `mechanism` key of a TOML document (Gough-Stewart when absent); the
/// error names `path` and the key when it is not a known mechanism.
pub fn mechanism_of(text: &str, path: &Path) -> Result<Mechanism, SceneError> {
    #[derive(Deserialize)]
    struct Peek {
        #[serde(default)]
        mechanism: Option<toml::Value>,
    }
    let peek: Peek = toml::from_str(text).map_err(|e| SceneError::Parse { path: path.to_path_buf(), message: e.to_string() })?;
    match peek.mechanism {
        None => Ok(Mechanism::GoughStewart),
        Some(v) => v.clone().try_into::<Mechanism>().map_err(|_| SceneError::invalid(path, "mechanism", format!("unknown mechanism {v}: expected \"gough-stewart\" or \"delta\""))),
    }
}

impl CameraSpec {
    /// The camera model.
    pub fn model(&self) -> Camera {
        Camera { width: self.width, height: self.height, fx: self.fx, fy: self.fy, cx: self.cx, cy: self.cy, distortion: self.distortion }
    }
}

impl PatternSpec {
    /// The dot pattern; the error names the key of `[pattern]` when the
    /// layout is incomplete ([`SceneError::InvalidValue`]).
    pub fn model(&self) -> Result<Pattern, SceneError> {
        let p = self;
        let required = |key: &str, layout: &str| SceneError::value(key, format!("required by layout = \"{layout}\""));
        let mut pattern = match p.layout.as_str() {
            "grid" => {
                let need = |name: &str, v: Option<f64>| v.ok_or_else(|| required(name, "grid"));
                let n = p.grid_size.ok_or_else(|| required("grid_size", "grid"))?;
                if n < 2 {
                    return Err(SceneError::value("grid_size", format!("must be >= 2, got {n}")));
                }
                Pattern::grid(n, need("spacing", p.spacing)?, need("radius", p.radius)?, need("marker_radius", p.marker_radius)?, p.polarity)
            }
            "explicit" => {
                let dots = p.dots.clone().ok_or_else(|| required("dots", "explicit"))?;
                Pattern { polarity: p.polarity, viewed_from: p.viewed_from, dots }
            }
            other => return Err(SceneError::value("layout", format!("unknown layout {other:?}: expected \"grid\" or \"explicit\""))),
        };
        pattern.viewed_from = p.viewed_from;
        Ok(pattern)
    }
}

/// fixed_from_base of a camera and pattern mount: eye-to-hand the camera is
/// the fixed frame, eye-in-hand the pattern (on the base).
pub fn fixed_from_base(camera: &CameraSpec, pattern: &PatternSpec) -> Isometry3<f64> {
    match camera.configuration {
        Configuration::EyeToHand => camera.mount.isometry().inverse(),
        Configuration::EyeInHand => pattern.mount.isometry().inverse(),
    }
}

/// platform_from_mobile of a camera and pattern mount (the platform being a
/// hexapod's platform or a Delta's nacelle).
pub fn platform_from_mobile(camera: &CameraSpec, pattern: &PatternSpec) -> Isometry3<f64> {
    match camera.configuration {
        Configuration::EyeToHand => pattern.mount.isometry(),
        Configuration::EyeInHand => camera.mount.isometry(),
    }
}

/// The checks every mechanism's scenario shares: camera, pattern,
/// actuators, image, encoders and the servo timing.
pub(crate) fn validate_sensing(
    path: &Path,
    camera: &CameraSpec,
    pattern: &PatternSpec,
    actuators: &ActuatorModel,
    image: &ImageSpec,
    encoders: &EncoderSpec,
    servo: &ServoSpec,
) -> Result<(), SceneError> {
    let bad = |key: &str, reason: String| Err(SceneError::invalid(path, key, reason));
    let positive = [
        ("servo.frame_rate", servo.frame_rate),
        ("servo.sim_step", servo.sim_step),
        ("servo.max_leg_speed", servo.max_leg_speed),
        ("servo.timeout", servo.timeout),
        ("pattern.plate_level", pattern.plate_level + 1e-300),
    ];
    for (key, v) in positive {
        if !v.is_finite() || v <= 0.0 {
            return bad(key, format!("must be finite and > 0, got {v}"));
        }
    }
    for (key, v) in [("encoders.offset_sigma", encoders.offset_sigma), ("encoders.noise_sigma", encoders.noise_sigma)] {
        if !v.is_finite() || v < 0.0 {
            return bad(key, format!("must be finite and >= 0, got {v}"));
        }
    }
    image.validate().map_err(|e| e.in_file(path, "image."))?;
    for (key, v) in [("pattern.plate_level", pattern.plate_level), ("pattern.dot_level", pattern.dot_level)] {
        if !(0.0..=1.0).contains(&v) {
            return bad(key, format!("must be in [0, 1], got {v}"));
        }
    }
    camera.model().validate().map_err(|e| e.in_file(path, "camera."))?;
    if let Err(e) = actuators.validate() {
        return bad("actuators", e.to_string());
    }
    let p = pattern.model().map_err(|e| e.in_file(path, "pattern."))?;
    p.validate().map_err(|e| e.in_file(path, "pattern."))
}

/// A scenario of either mechanism, as the command line reads it (once per
/// command: the variants' sizes do not matter).
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)]
pub enum AnyScenario {
    GoughStewart(Scenario),
    Delta(crate::delta::DeltaScenario),
}

impl AnyScenario {
    /// Reads a scenario file of either mechanism (its `mechanism` key).
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io { path: path.to_path_buf(), source })?;
        Self::from_toml_str(&text, path)
    }

    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, SceneError> {
        Ok(match mechanism_of(text, path)? {
            Mechanism::GoughStewart => AnyScenario::GoughStewart(Scenario::from_toml_str(text, path)?),
            Mechanism::Delta => AnyScenario::Delta(crate::delta::DeltaScenario::from_toml_str(text, path)?),
        })
    }

    /// A built-in scenario by name: `default`, `dense`, `sharp` (hexapods) or `delta`.
    pub fn builtin(name: &str) -> Option<Self> {
        match name {
            "delta" => Some(AnyScenario::Delta(crate::delta::DeltaScenario::delta_scenario())),
            other => Scenario::builtin(other).map(AnyScenario::GoughStewart),
        }
    }

    /// The built-in names, for messages.
    pub const BUILTIN_NAMES: [&'static str; 4] = ["default", "dense", "sharp", "delta"];

    pub fn mechanism(&self) -> Mechanism {
        match self {
            AnyScenario::GoughStewart(_) => Mechanism::GoughStewart,
            AnyScenario::Delta(_) => Mechanism::Delta,
        }
    }

    pub fn name(&self) -> &str {
        match self {
            AnyScenario::GoughStewart(s) => &s.name,
            AnyScenario::Delta(s) => &s.name,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_kinematics::limits::limit_poses;
    use jointfree_kinematics::se3::pose_distance;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    fn err_of(text: &str) -> String {
        Scenario::from_toml_str(text, Path::new("s.toml")).expect_err("must be refused").to_string()
    }

    /// The 30-dot variant keeps the rig and the camera's offset from the
    /// image centre, and its pattern has one marker and stays valid; a
    /// radius too large for any spacing is refused by name.
    #[test]
    fn the_30_dot_variant_is_the_same_rig_through_a_1600x1200_camera() {
        let s = Scenario::default_scenario();
        let w = s.with_30_dots().expect("valid");
        let p = w.pattern();
        assert_eq!(p.dots.len(), 30);
        assert_eq!(p.dots.iter().filter(|d| Some(d.r) == s.pattern.marker_radius).count(), 1);
        assert_eq!((w.camera.width, w.camera.height), (1600, 1200));
        assert!((w.camera.cx - 799.5 - (s.camera.cx - 639.5)).abs() < 1e-12 && (w.camera.cy - 599.5 - (s.camera.cy - 511.5)).abs() < 1e-12);
        assert_eq!((w.robot.base_radius, w.camera.fx, w.camera.mount.translation), (s.robot.base_radius, s.camera.fx, s.camera.mount.translation));
        let cx: f64 = p.dots.iter().map(|d| d.x).sum();
        assert!(cx.abs() < 1e-12);
        let mut bad = s.clone();
        bad.pattern.radius = Some(-0.01);
        assert!(bad.with_30_dots().expect_err("refused").to_string().contains("dots["));
    }

    #[test]
    fn built_in_scenarios_load() {
        let d = Scenario::default_scenario();
        assert_eq!(d.pattern().dots.len(), 9);
        assert_eq!((d.camera.width, d.camera.height), (1280, 1024));
        assert_eq!(Scenario::dense_scenario().pattern().dots.len(), 49);
        // The default is seen through a realistic camera; the sharp one is
        // the same rig through an ideal lens, the dense one the same camera.
        assert!(d.image.blur_sigma == 0.7 && d.image.full_well > 0.0 && d.image.vignetting > 0.0 && d.image.bit_depth == 8, "{:?}", d.image);
        let r = Scenario::sharp_scenario();
        assert_eq!((r.robot.clone(), r.pattern(), r.camera_model()), (d.robot.clone(), d.pattern(), d.camera_model()));
        assert!(r.image.blur_sigma == 0.0 && r.image.full_well == 0.0 && r.image.vignetting == 0.0, "{:?}", r.image);
        assert_eq!(Scenario::dense_scenario().image, d.image);
        // Serialising and parsing again gives the same scenario.
        let again = Scenario::from_toml_str(&d.to_toml_string(), Path::new("x")).expect("round trip");
        assert_eq!(again, d);
    }

    #[test]
    fn bad_keys_types_and_ranges_are_named() {
        let e = err_of(&DEFAULT_SCENARIO.replace("base_radius", "base_radus"));
        assert!(e.contains("base_radus") && e.contains("s.toml"), "{e}");
        let e = err_of(&DEFAULT_SCENARIO.replace("width = 1280", "width = \"wide\""));
        assert!(e.contains("width"), "{e}");
        let e = err_of(&DEFAULT_SCENARIO.replace("fx = 2200.0", "fx = -2200.0"));
        assert!(e.contains("camera.fx"), "{e}");
        let e = err_of(&DEFAULT_SCENARIO.replace("leg_max = 0.40", "leg_max = 0.20"));
        assert!(e.contains("robot.leg_max"), "{e}");
        let e = err_of(&DEFAULT_SCENARIO.replace("bit_depth = 8", "bit_depth = 12"));
        assert!(e.contains("image.bit_depth"), "{e}");
        let e = err_of(&DEFAULT_SCENARIO.replace("marker_radius = 0.012", "marker_radius = 0.045"));
        assert!(e.contains("pattern.dots"), "{e}");
        let e = err_of(&DEFAULT_SCENARIO.replace("backlash = 0.00002", "backlash = -1.0"));
        assert!(e.contains("backlash"), "{e}");
    }

    /// Mutation: the nominal model's B carried by platform_from_mobile
    /// instead of its inverse (`nominal_model`) changes the sensor-frame leg
    /// lengths (bound 1e-13): fails.
    #[test]
    fn sensor_frames_compose() {
        let s = Scenario::default_scenario();
        let bp = s.robot.home.isometry();
        let fm = s.fixed_from_mobile(&bp);
        let back = s.base_from_platform(&fm);
        let (dt, dr) = pose_distance(&bp, &back);
        assert!(dt < 1e-14 && dr < 1e-14);
        // Leg lengths do not depend on the frames they are computed in.
        let (a, b) = s.cad_points();
        let cad = GoughStewart::new(a, b);
        let q_cad = cad.leg_lengths(&bp);
        let q_sensor = s.nominal_model().leg_lengths(&fm);
        for i in 0..LEGS {
            assert!((q_cad[i] - q_sensor[i]).abs() < 1e-13);
        }
    }

    /// Mutation: the initial error composed in the fixed frame
    /// (`m_from_m*⁻¹ · goal` for `goal · m_from_m*⁻¹`, `servo_poses`) misses
    /// Table 1's 94.2 mm: fails.
    #[test]
    fn default_servo_task_is_table_1_and_reachable_with_margin() {
        let s = Scenario::default_scenario();
        let (goal, initial) = s.servo_poses();
        let (dt, dr) = pose_distance(&goal, &initial);
        assert!((dt - 0.0942).abs() < 5e-5, "initial translation error {dt}");
        assert!((dr - 0.312).abs() < 5e-4, "initial rotation error {dr}");
        // The decoupled PBVS path: the error s decays along its own direction.
        let m_from_goal = s.servo.initial_error.isometry();
        let t0 = m_from_goal.translation.vector;
        let r0 = m_from_goal.rotation.scaled_axis();
        for model in [s.nominal_model(), s.true_model()] {
            for k in 0..=50 {
                let a = k as f64 / 50.0;
                let m_from_goal = Isometry3::from_parts(Translation3::from(t0 * a), UnitQuaternion::from_scaled_axis(r0 * a));
                let pose = goal * m_from_goal.inverse();
                let q = model.leg_lengths(&pose);
                let margin = s.true_limits().margin(&q).min(s.nominal_limits().margin(&q));
                assert!(margin > 0.008, "leg margin {margin} m at path fraction {a}");
                assert!(model.condition_number(&pose) < 40.0);
            }
        }
        // The pattern stays in view along the way.
        let cam = s.camera_model();
        for pose in [goal, initial] {
            for d in s.pattern().dots {
                let p = cam.project(&(pose * nalgebra::Point3::new(d.x, d.y, 0.0))).expect("in front");
                assert!(cam.contains(&p), "dot at {p} out of the image");
            }
        }
    }

    /// Mutation: `home_pose` left in the CAD frames (no `fixed_from_mobile`)
    /// starts the continuation off the model: configuration 0 does not
    /// converge (residual 6.2e-2 m), fails.
    #[test]
    fn default_limit_poses_are_reachable_and_well_conditioned() {
        let s = Scenario::default_scenario();
        for (model, limits) in [(s.nominal_model(), s.nominal_limits()), (s.true_model(), s.true_limits())] {
            let poses = limit_poses(&model, &limits, &s.home_pose());
            assert_eq!(poses.len(), 64);
            for p in &poses {
                let sol = p.result.as_ref().unwrap_or_else(|e| panic!("configuration {} unreachable: {e}", p.index));
                assert!(p.condition < 30.0, "configuration {} condition {}", p.index, p.condition);
                let q = model.leg_lengths(&sol.fixed_from_mobile);
                for (got, want) in q.iter().zip(p.q.iter()) {
                    assert!((got - want).abs() < 1e-10);
                }
            }
        }
    }

    /// Mutation: the true model left in the CAD frames (no `in_frames` in
    /// `true_model`) puts its points metres from the nominal ones: fails.
    #[test]
    fn manufacturing_errors_are_about_a_millimetre() {
        let s = Scenario::default_scenario();
        let (n, t) = (s.nominal_model(), s.true_model());
        let rms = ((0..LEGS).map(|i| (n.a[i] - t.a[i]).norm_squared() + (n.b[i] - t.b[i]).norm_squared()).sum::<f64>() / 12.0).sqrt();
        assert!((0.8e-3..3.5e-3).contains(&rms), "point error RMS {rms}");
    }
}
