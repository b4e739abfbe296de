//! The data-set contract of `shared/formats.md`: `dataset.toml` (what a rig
//! knows), `truth.toml` (synthetic ground truth), `calib.toml` (a
//! calibration result) and `camera.toml` (a camera calibration). Readers ignore unknown keys; writers are atomic and
//! refuse non-finite numbers.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use jointfree_kinematics::limits::LegState;
use jointfree_kinematics::se3::pose_from_vectors;
use jointfree_kinematics::{Isometry3, LEGS};
use serde::{Deserialize, Serialize};

use crate::{write_atomic, Camera, Configuration, Mechanism, Pattern, SceneError};

pub const DATASET_FORMAT: &str = "jointfree-dataset/1";
pub const TRUTH_FORMAT: &str = "jointfree-truth/1";
pub const CALIB_FORMAT: &str = "jointfree-calib/1";
pub const CAMERA_FORMAT: &str = "jointfree-camera/1";

/// One `[[image]]` of dataset.toml, for a mechanism of `N` joints (six
/// legs; a Delta's three arms).
#[derive(Debug, Clone, PartialEq)]
pub struct ImageEntry<const N: usize = LEGS> {
    /// Path relative to the data-set folder.
    pub file: String,
    /// Each joint: held at its lower or upper stop, or free.
    pub legs: [LegState; N],
    /// Encoder readings, each with an unknown offset.
    pub joints: Option<[f64; N]>,
}

// What the file holds, before the joint count is checked.
#[derive(Debug, Deserialize)]
struct ImageEntryIn {
    file: String,
    legs: Vec<LegState>,
    #[serde(default)]
    joints: Option<Vec<f64>>,
}

impl<const N: usize> ImageEntry<N> {
    /// Whether every leg is at a limit (a joint-free calibration image).
    pub fn all_at_limits(&self) -> bool {
        self.legs.iter().all(|l| *l != LegState::Free)
    }
}

// Lenient mirror of `Camera` for reading: unknown keys are ignored there.
#[derive(Debug, Deserialize)]
struct CameraIn {
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    #[serde(default)]
    distortion: Vec<f64>,
}

#[derive(Debug, Deserialize)]
struct DatasetIn {
    format: String,
    #[serde(default)]
    mechanism: Mechanism,
    configuration: Configuration,
    camera: CameraIn,
    pattern: toml::Value,
    #[serde(default, rename = "image")]
    images: Vec<ImageEntryIn>,
}

/// A data-set folder: its description and where it lives. `N` is the
/// mechanism's joint count: `Dataset` (six, a Gough-Stewart platform's) or
/// `Dataset<3>` (a Delta's, `mechanism = "delta"`); [`dataset_mechanism`]
/// says which a folder holds.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset<const N: usize = LEGS> {
    /// The folder holding dataset.toml; image paths are relative to it.
    pub root: PathBuf,
    pub mechanism: Mechanism,
    pub configuration: Configuration,
    pub camera: Camera,
    pub pattern: Pattern,
    pub images: Vec<ImageEntry<N>>,
}

/// Which mechanism the data set at `path` (a folder or its dataset.toml) is of.
pub fn dataset_mechanism(path: &Path) -> Result<Mechanism, SceneError> {
    let file = if path.is_dir() { path.join("dataset.toml") } else { path.to_path_buf() };
    crate::scenario::mechanism_of(&read_text(&file)?, &file)
}

/// Refuses a file of another mechanism than the reader's (`N` joints), naming both.
fn check_mechanism(path: &Path, found: Mechanism, joints: usize) -> Result<(), SceneError> {
    if found.joints() == joints {
        return Ok(());
    }
    let wanted = [Mechanism::GoughStewart, Mechanism::Delta].into_iter().find(|m| m.joints() == joints).map_or("another", Mechanism::as_str);
    Err(SceneError::invalid(path, "mechanism", format!("is a {} file ({} joints), but a {wanted} one is read here", found.as_str(), found.joints())))
}

fn parse_err(path: &Path, e: impl std::fmt::Display) -> SceneError {
    SceneError::Parse { path: path.to_path_buf(), message: e.to_string() }
}

fn read_text(path: &Path) -> Result<String, SceneError> {
    std::fs::read_to_string(path).map_err(|source| SceneError::Io { path: path.to_path_buf(), source })
}

fn check_format(path: &Path, found: &str, expected: &'static str) -> Result<(), SceneError> {
    if found == expected {
        Ok(())
    } else {
        Err(SceneError::Format { path: path.to_path_buf(), found: found.to_string(), expected })
    }
}

impl CameraIn {
    /// The camera, checked; errors name `file` and the key under `prefix`.
    fn camera(&self, file: &Path, prefix: &str) -> Result<Camera, SceneError> {
        if self.distortion.len() > 5 {
            return Err(SceneError::invalid(file, format!("{prefix}distortion"), format!("at most 5 coefficients (k1 k2 p1 p2 k3), got {}", self.distortion.len())));
        }
        let mut distortion = [0.0; 5];
        distortion[..self.distortion.len()].copy_from_slice(&self.distortion);
        let camera = Camera { width: self.width, height: self.height, fx: self.fx, fy: self.fy, cx: self.cx, cy: self.cy, distortion };
        camera.validate().map_err(|e| e.in_file(file, prefix))?;
        Ok(camera)
    }
}

impl Dataset {
    /// Reads a Gough-Stewart data set: `path` is a dataset.toml or the
    /// folder that holds one (a Delta's: [`Dataset::read`] with `N` = 3).
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        Self::read(path)
    }

    /// Parses a Gough-Stewart dataset.toml's text; `file` names it in errors.
    pub fn from_toml_str(text: &str, file: &Path, root: PathBuf) -> Result<Self, SceneError> {
        Self::parse(text, file, root)
    }
}

impl<const N: usize> Dataset<N> {
    /// Reads `path`, which is a dataset.toml or the folder that holds one,
    /// of a mechanism with `N` joints (refused, naming it, otherwise).
    pub fn read(path: &Path) -> Result<Self, SceneError> {
        let file = if path.is_dir() { path.join("dataset.toml") } else { path.to_path_buf() };
        let text = read_text(&file)?;
        let root = file.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
        Self::parse(&text, &file, root)
    }

    /// Parses dataset.toml text; `file` names it in errors.
    pub fn parse(text: &str, file: &Path, root: PathBuf) -> Result<Self, SceneError> {
        let raw: DatasetIn = toml::from_str(text).map_err(|e| parse_err(file, e))?;
        check_format(file, &raw.format, DATASET_FORMAT)?;
        check_mechanism(file, raw.mechanism, N)?;
        let camera = raw.camera.camera(file, "camera.")?;
        let pattern = parse_pattern(&raw.pattern, file)?;
        pattern.validate().map_err(|e| e.in_file(file, "pattern."))?;
        let mut images = Vec::with_capacity(raw.images.len());
        for (i, im) in raw.images.into_iter().enumerate() {
            if im.file.trim().is_empty() {
                return Err(SceneError::invalid(file, format!("image[{i}].file"), "is empty"));
            }
            let count = |key: &str, n: usize| SceneError::invalid(file, format!("image[{i}].{key}"), format!("a {} has {N} joints, found {n} entries", raw.mechanism.as_str()));
            let legs: [LegState; N] = im.legs.as_slice().try_into().map_err(|_| count("legs", im.legs.len()))?;
            let joints = match im.joints {
                None => None,
                Some(j) => {
                    if let Some(k) = j.iter().position(|v| !v.is_finite()) {
                        return Err(SceneError::invalid(file, format!("image[{i}].joints[{k}]"), "must be finite"));
                    }
                    Some(<[f64; N]>::try_from(j.as_slice()).map_err(|_| count("joints", j.len()))?)
                }
            };
            images.push(ImageEntry { file: im.file, legs, joints });
        }
        Ok(Self { root, mechanism: raw.mechanism, configuration: raw.configuration, camera, pattern, images })
    }

    /// Absolute path of an image entry.
    pub fn image_path(&self, entry: &ImageEntry<N>) -> PathBuf {
        self.root.join(&entry.file)
    }

    /// dataset.toml text in the contract's layout.
    pub fn to_toml_string(&self) -> Result<String, SceneError> {
        let file = self.root.join("dataset.toml");
        let mut s = String::new();
        let c = &self.camera;
        let nums: Vec<f64> = [c.fx, c.fy, c.cx, c.cy].into_iter().chain(c.distortion).collect();
        finite(&file, "camera", &nums)?;
        let _ = writeln!(s, "format = \"{DATASET_FORMAT}\"");
        if !self.mechanism.is_gough_stewart() {
            let _ = writeln!(s, "mechanism = \"{}\"", self.mechanism.as_str());
        }
        let _ = writeln!(s, "configuration = \"{}\"\n", self.configuration.as_str());
        let _ = writeln!(s, "[camera]\nwidth = {}\nheight = {}\nfx = {:?}\nfy = {:?}\ncx = {:?}\ncy = {:?}", c.width, c.height, c.fx, c.fy, c.cx, c.cy);
        let _ = writeln!(s, "distortion = {}\n", list(&c.distortion));
        let p = &self.pattern;
        let polarity = match p.polarity {
            crate::Polarity::Dark => "dark",
            crate::Polarity::Bright => "bright",
        };
        let face = match p.viewed_from {
            crate::Face::PlusZ => "+z",
            crate::Face::MinusZ => "-z",
        };
        let _ = writeln!(s, "[pattern]\npolarity = \"{polarity}\"\nviewed_from = \"{face}\"\ndots = [");
        for d in &p.dots {
            finite(&file, "pattern.dots", &[d.x, d.y, d.r])?;
            let _ = writeln!(s, "  {{ x = {:?}, y = {:?}, r = {:?} }},", d.x, d.y, d.r);
        }
        let _ = writeln!(s, "]");
        for im in &self.images {
            let legs: Vec<String> = im.legs.iter().map(|l| format!("\"{}\"", l.as_str())).collect();
            let _ = writeln!(s, "\n[[image]]\nfile = {}\nlegs = [{}]", quoted(&im.file), legs.join(", "));
            if let Some(j) = im.joints {
                finite(&file, "image.joints", &j)?;
                let _ = writeln!(s, "joints = {}", list(&j));
            }
        }
        Ok(s)
    }

    /// Writes `root/dataset.toml` atomically.
    pub fn write(&self) -> Result<(), SceneError> {
        let text = self.to_toml_string()?;
        write_atomic(&self.root.join("dataset.toml"), text.as_bytes())
    }
}

fn parse_pattern(v: &toml::Value, file: &Path) -> Result<Pattern, SceneError> {
    // Pattern is deny_unknown_fields for scenarios; here unknown keys are
    // ignored, so drop them before the typed parse.
    let mut table = v.as_table().cloned().ok_or_else(|| SceneError::invalid(file, "pattern", "must be a table"))?;
    table.retain(|k, _| matches!(k, "polarity" | "viewed_from" | "dots"));
    if let Some(toml::Value::Array(dots)) = table.get_mut("dots") {
        for d in dots.iter_mut() {
            if let toml::Value::Table(t) = d {
                t.retain(|k, _| matches!(k, "x" | "y" | "r"));
            }
        }
    }
    toml::Value::Table(table)
        .try_into::<Pattern>()
        .map_err(|e| SceneError::invalid(file, "pattern", e.to_string()))
}

fn finite(file: &Path, key: &str, values: &[f64]) -> Result<(), SceneError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(k) => Err(SceneError::invalid(file, format!("{key}[{k}]"), "refusing to write a non-finite number")),
    }
}

/// A TOML basic string with every character that needs it escaped.
fn quoted(text: &str) -> String {
    toml::Value::String(text.to_string()).to_string()
}

fn list(values: &[f64]) -> String {
    let items: Vec<String> = values.iter().map(|v| format!("{v:?}")).collect();
    format!("[{}]", items.join(", "))
}

/// One leg of truth.toml.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthLeg {
    pub a: [f64; 3],
    pub b: [f64; 3],
    pub q_min: f64,
    pub q_max: f64,
}

/// One image of truth.toml: camera_from_pattern and the true leg lengths.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthImage {
    pub file: String,
    pub translation: [f64; 3],
    pub rotation: [f64; 3],
    pub leg_lengths: [f64; LEGS],
}

impl TruthImage {
    pub fn camera_from_pattern(&self) -> Isometry3<f64> {
        pose_from_vectors(self.translation.into(), self.rotation.into())
    }
}

/// truth.toml: ground truth of a synthetic data set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    pub format: String,
    #[serde(rename = "leg")]
    pub legs: Vec<TruthLeg>,
    #[serde(default, rename = "image")]
    pub images: Vec<TruthImage>,
}

impl Truth {
    pub fn new(legs: Vec<TruthLeg>, images: Vec<TruthImage>) -> Self {
        Self { format: TRUTH_FORMAT.into(), legs, images }
    }

    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let file = if path.is_dir() { path.join("truth.toml") } else { path.to_path_buf() };
        let text = read_text(&file)?;
        check_mechanism(&file, crate::scenario::mechanism_of(&text, &file)?, LEGS)?;
        let t: Truth = toml::from_str(&text).map_err(|e| parse_err(&file, e))?;
        check_format(&file, &t.format, TRUTH_FORMAT)?;
        if t.legs.len() != LEGS {
            return Err(SceneError::invalid(&file, "leg", format!("expected {LEGS} legs, found {}", t.legs.len())));
        }
        Ok(t)
    }

    /// The truth entry for an image file, if any.
    pub fn image(&self, file: &str) -> Option<&TruthImage> {
        self.images.iter().find(|i| i.file == file)
    }

    pub fn to_toml_string(&self) -> Result<String, SceneError> {
        let file = Path::new("truth.toml");
        let mut s = format!("format = \"{TRUTH_FORMAT}\"\n");
        for l in &self.legs {
            finite(file, "leg", &[l.a[0], l.a[1], l.a[2], l.b[0], l.b[1], l.b[2], l.q_min, l.q_max])?;
            let _ = writeln!(s, "\n[[leg]]\na = {}\nb = {}\nq_min = {:?}\nq_max = {:?}", list(&l.a), list(&l.b), l.q_min, l.q_max);
        }
        for im in &self.images {
            finite(file, "image", &im.translation)?;
            finite(file, "image", &im.rotation)?;
            finite(file, "image", &im.leg_lengths)?;
            let _ = writeln!(
                s,
                "\n[[image]]\nfile = {}\ntranslation = {}\nrotation = {}\nleg_lengths = {}",
                quoted(&im.file),
                list(&im.translation),
                list(&im.rotation),
                list(&im.leg_lengths)
            );
        }
        Ok(s)
    }

    pub fn write(&self, path: &Path) -> Result<(), SceneError> {
        write_atomic(path, self.to_toml_string()?.as_bytes())
    }
}

/// `[camera_sigma]` of camera.toml: the 1σ of each key of `[camera]` that
/// is estimated (0 for one held fixed), same names and units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraSigma {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: [f64; 5],
}

#[derive(Debug, Deserialize)]
struct CameraFileIn {
    format: String,
    camera: CameraIn,
    camera_sigma: Option<CameraSigma>,
}

/// camera.toml: a camera calibration (`jointfree camera`), read in place of
/// dataset.toml's `[camera]`. `extra` holds the further keys a writer adds
/// (top-level values and tables; ignored when read).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraCalibration {
    pub camera: Camera,
    pub sigma: Option<CameraSigma>,
    pub extra: toml::Table,
}

impl CameraCalibration {
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let raw: CameraFileIn = toml::from_str(&read_text(path)?).map_err(|e| parse_err(path, e))?;
        check_format(path, &raw.format, CAMERA_FORMAT)?;
        let camera = raw.camera.camera(path, "camera.")?;
        if let Some(s) = &raw.camera_sigma {
            let all = [s.fx, s.fy, s.cx, s.cy].into_iter().chain(s.distortion);
            if all.into_iter().any(|v| !v.is_finite() || v < 0.0) {
                return Err(SceneError::invalid(path, "camera_sigma", "every 1-sigma must be finite and >= 0"));
            }
        }
        Ok(Self { camera, sigma: raw.camera_sigma, extra: toml::Table::new() })
    }

    /// The file's text: `format`, the extra top-level values, `[camera]`,
    /// `[camera_sigma]`, then the extra tables. Refuses non-finite numbers.
    pub fn to_toml_string(&self) -> Result<String, SceneError> {
        let file = Path::new("camera.toml");
        let c = &self.camera;
        finite(file, "camera", &[c.fx, c.fy, c.cx, c.cy])?;
        finite(file, "camera.distortion", &c.distortion)?;
        let mut camera = toml::Table::new();
        camera.insert("width".into(), toml::Value::Integer(c.width.into()));
        camera.insert("height".into(), toml::Value::Integer(c.height.into()));
        for (k, v) in [("fx", c.fx), ("fy", c.fy), ("cx", c.cx), ("cy", c.cy)] {
            camera.insert(k.into(), toml::Value::Float(v));
        }
        camera.insert("distortion".into(), toml::Value::Array(c.distortion.iter().map(|&d| toml::Value::Float(d)).collect()));
        // `format` first (toml sorts a table's keys): written ahead of the rest.
        let mut doc = toml::Table::new();
        let is_table = |v: &toml::Value| v.is_table() || v.as_array().is_some_and(|a| !a.is_empty() && a.iter().all(toml::Value::is_table));
        for (k, v) in self.extra.iter().filter(|(_, v)| !is_table(v)) {
            doc.insert(k.clone(), v.clone());
        }
        doc.insert("camera".into(), toml::Value::Table(camera));
        if let Some(s) = &self.sigma {
            finite(file, "camera_sigma", &[s.fx, s.fy, s.cx, s.cy])?;
            finite(file, "camera_sigma.distortion", &s.distortion)?;
            doc.insert("camera_sigma".into(), toml::Value::try_from(s).map_err(|e| parse_err(file, e))?);
        }
        for (k, v) in self.extra.iter().filter(|(_, v)| is_table(v)) {
            doc.insert(k.clone(), v.clone());
        }
        let text = format!("format = {}\n{}", quoted(CAMERA_FORMAT), toml::to_string(&doc).map_err(|e| parse_err(file, e))?);
        if text.contains("nan") || text.contains("inf") {
            // An extra value that is not finite: refused like the others.
            let again: toml::Table = toml::from_str(&text).map_err(|e| parse_err(file, e))?;
            if contains_non_finite(&toml::Value::Table(again)) {
                return Err(SceneError::invalid(file, "extra", "refusing to write a non-finite number"));
            }
        }
        Ok(text)
    }

    pub fn write(&self, path: &Path) -> Result<(), SceneError> {
        write_atomic(path, self.to_toml_string()?.as_bytes())
    }
}

fn contains_non_finite(v: &toml::Value) -> bool {
    match v {
        toml::Value::Float(f) => !f.is_finite(),
        toml::Value::Array(a) => a.iter().any(contains_non_finite),
        toml::Value::Table(t) => t.values().any(contains_non_finite),
        _ => false,
    }
}

/// One leg of calib.toml.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibLeg {
    pub a: [f64; 3],
    pub b: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_min: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_max: Option<f64>,
    /// Joint offset q0 where the method yields one (eq. 28-29).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q0: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_a: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_b: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_residual: Option<f64>,
}

/// calib.toml: a calibration result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub format: String,
    pub method: String,
    pub configuration: Configuration,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_unit: Option<String>,
    #[serde(rename = "leg")]
    pub legs: Vec<CalibLeg>,
}

impl Calibration {
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let text = read_text(path)?;
        check_mechanism(path, crate::scenario::mechanism_of(&text, path)?, LEGS)?;
        let c: Calibration = toml::from_str(&text).map_err(|e| parse_err(path, e))?;
        check_format(path, &c.format, CALIB_FORMAT)?;
        if c.legs.len() != LEGS {
            return Err(SceneError::invalid(path, "leg", format!("expected {LEGS} legs, found {}", c.legs.len())));
        }
        for (i, l) in c.legs.iter().enumerate() {
            if l.a.iter().chain(l.b.iter()).any(|v| !v.is_finite()) {
                return Err(SceneError::invalid(path, format!("leg[{i}]"), "a and b must be finite"));
            }
        }
        Ok(c)
    }

    /// The kinematic model this calibration describes.
    pub fn model(&self) -> jointfree_kinematics::GoughStewart {
        jointfree_kinematics::GoughStewart::new(
            std::array::from_fn(|i| self.legs[i].a.into()),
            std::array::from_fn(|i| self.legs[i].b.into()),
        )
    }

    pub fn to_toml_string(&self) -> Result<String, SceneError> {
        let file = Path::new("calib.toml");
        for l in &self.legs {
            let mut all: Vec<f64> = l.a.iter().chain(l.b.iter()).copied().collect();
            all.extend(l.q_min.iter().chain(l.q_max.iter()).chain(l.q0.iter()).chain(l.rms_residual.iter()));
            all.extend(l.sigma_a.iter().flatten().chain(l.sigma_b.iter().flatten()));
            finite(file, "leg", &all)?;
        }
        toml::to_string(self).map_err(|e| parse_err(file, e))
    }

    pub fn write(&self, path: &Path) -> Result<(), SceneError> {
        write_atomic(path, self.to_toml_string()?.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    /// Mutation: the check of the extra values removed writes `rms_px = nan`
    /// (toml writes NaN as `nan`): fails.
    #[test]
    fn camera_toml_round_trips_and_refuses_non_finite() {
        use super::*;
        let camera = Camera { width: 1600, height: 1200, fx: 2000.1, fy: 2001.4, cx: 799.4, cy: 601.0, distortion: [-0.08, 0.03, 0.0004, -0.0003, 0.001] };
        let sigma = CameraSigma { fx: 0.07, fy: 0.07, cx: 0.05, cy: 0.05, distortion: [1e-3, 1e-2, 1e-5, 1e-5, 0.0] };
        let mut extra = toml::Table::new();
        extra.insert("rms_px".into(), toml::Value::Float(0.05));
        extra.insert("condition_number".into(), toml::Value::Float(2e3));
        let mut img = toml::Table::new();
        img.insert("file".into(), toml::Value::String("images/a.png".into()));
        extra.insert("image".into(), toml::Value::Array(vec![toml::Value::Table(img)]));
        let c = CameraCalibration { camera, sigma: Some(sigma), extra };
        let text = c.to_toml_string().expect("finite");
        assert!(text.starts_with("format = \"jointfree-camera/1\""), "{text}");
        let dir = std::env::temp_dir().join(format!("jf-camera-toml-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        let path = dir.join("camera.toml");
        c.write(&path).expect("writes");
        let back = CameraCalibration::load(&path).expect("reads");
        assert_eq!(back.camera, camera);
        assert_eq!(back.sigma, Some(sigma));
        let mut bad = c.clone();
        bad.extra.insert("rms_px".into(), toml::Value::Float(f64::NAN));
        assert!(bad.to_toml_string().is_err());
        let mut bad = c.clone();
        bad.camera.fx = f64::INFINITY;
        assert!(bad.to_toml_string().is_err());
        std::fs::write(&path, text.replace("fx = 2000.1", "fx = -3.0")).expect("write");
        let e = CameraCalibration::load(&path).expect_err("negative fx").to_string();
        assert!(e.contains("camera.fx"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    use super::*;
    use crate::{Pattern, Polarity};

    fn sample() -> Dataset {
        Dataset {
            root: PathBuf::from("/tmp/x"),
            mechanism: Mechanism::GoughStewart,
            configuration: Configuration::EyeToHand,
            camera: Camera { width: 64, height: 48, fx: 100.0, fy: 101.0, cx: 31.5, cy: 23.5, distortion: [0.01, 0.0, 0.0, 0.0, 0.0] },
            pattern: Pattern::grid(3, 0.05, 0.01, 0.015, Polarity::Dark),
            images: vec![ImageEntry {
                file: "images/limits_00.png".into(),
                legs: [LegState::Min; 6],
                joints: Some([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]),
            }],
        }
    }

    #[test]
    fn dataset_round_trips() {
        let d = sample();
        let text = d.to_toml_string().expect("finite");
        let back = Dataset::from_toml_str(&text, Path::new("dataset.toml"), d.root.clone()).expect("parses");
        assert_eq!(back, d);
    }

    #[test]
    fn the_shared_foreign_folder_parses() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/foreign-b");
        let d = Dataset::load(&dir).expect("foreign-b dataset.toml follows the contract");
        assert_eq!(d.images.len(), 68);
        assert_eq!(d.pattern.dots.len(), 16);
        assert_eq!(d.pattern.viewed_from, crate::Face::MinusZ);
        assert_eq!(d.images.iter().filter(|i| i.all_at_limits()).count(), 64);
        let t = Truth::load(&dir).expect("truth parses");
        assert_eq!(t.images.len(), 68);
    }

    #[test]
    fn errors_name_the_key() {
        let d = sample();
        let text = d.to_toml_string().expect("finite").replace("fx = 100.0", "fx = -100.0");
        let e = Dataset::from_toml_str(&text, Path::new("d/dataset.toml"), d.root.clone()).expect_err("must be refused").to_string();
        assert!(e.contains("camera.fx") && e.contains("d/dataset.toml"), "{e}");
        let text = d.to_toml_string().expect("finite").replace("jointfree-dataset/1", "other/2");
        let e = Dataset::from_toml_str(&text, Path::new("dataset.toml"), d.root.clone()).expect_err("must be refused").to_string();
        assert!(e.contains("unknown format"), "{e}");
        let text = d.to_toml_string().expect("finite").replace("\"min\", \"min\"", "\"min\", \"middle\"");
        let e = Dataset::from_toml_str(&text, Path::new("dataset.toml"), d.root.clone()).expect_err("must be refused").to_string();
        assert!(e.contains("legs") || e.contains("middle"), "{e}");
        let text = d.to_toml_string().expect("finite").replace("fy = 101.0", "fy = nan");
        let e = Dataset::from_toml_str(&text, Path::new("dataset.toml"), d.root.clone()).expect_err("must be refused").to_string();
        assert!(e.contains("camera.fy"), "{e}");
    }

    /// Mutation: `check_mechanism` accepting any mechanism lets the
    /// hexapod reader refuse the Delta folder only by its legs' count
    /// (`image[0].legs`), not by its mechanism: fails.
    #[test]
    fn a_delta_data_set_has_three_arms_and_is_not_read_as_a_hexapod_one() {
        let d = sample();
        let delta = Dataset::<3> {
            mechanism: Mechanism::Delta,
            images: vec![ImageEntry { file: "images/stops_00.png".into(), legs: [LegState::Max, LegState::Free, LegState::Free], joints: Some([0.9, 0.3, 0.4]) }],
            root: d.root.clone(),
            configuration: d.configuration,
            camera: d.camera,
            pattern: d.pattern.clone(),
        };
        let text = delta.to_toml_string().expect("finite");
        assert!(text.starts_with("format = \"jointfree-dataset/1\"\nmechanism = \"delta\"\n"), "{text}");
        assert_eq!(Dataset::<3>::parse(&text, Path::new("dataset.toml"), d.root.clone()).expect("parses"), delta);
        let e = Dataset::<6>::parse(&text, Path::new("x/dataset.toml"), d.root.clone()).expect_err("a Delta's").to_string();
        assert!(e.contains("mechanism") && e.contains("delta") && e.contains("x/dataset.toml"), "{e}");
        // A hexapod folder (no `mechanism` key) is not a Delta's either.
        let e = Dataset::<3>::parse(&d.to_toml_string().expect("finite"), Path::new("dataset.toml"), d.root.clone()).expect_err("a hexapod's").to_string();
        assert!(e.contains("gough-stewart"), "{e}");
        // Four arm states where a Delta has three: named by image and key.
        let e = Dataset::<3>::parse(&text.replace("\"max\", ", "\"max\", \"min\", "), Path::new("dataset.toml"), d.root.clone()).expect_err("4 arms").to_string();
        assert!(e.contains("image[0].legs") && e.contains("found 4"), "{e}");
        let e = Dataset::<3>::parse(&text.replace("joints = [0.9, ", "joints = ["), Path::new("dataset.toml"), d.root.clone()).expect_err("2 joints").to_string();
        assert!(e.contains("image[0].joints"), "{e}");
    }

    #[test]
    fn unknown_keys_are_ignored() {
        let d = sample();
        let text = d.to_toml_string().expect("finite").replace("[camera]\n", "[camera]\nmodel = \"xyz\"\n").replace("[pattern]\n", "[pattern]\nprinter = 3\n");
        let back = Dataset::from_toml_str(&text, Path::new("dataset.toml"), d.root.clone()).expect("parses");
        assert_eq!(back, d);
    }

    #[test]
    fn writers_refuse_nan() {
        let mut d = sample();
        d.camera.cx = f64::NAN;
        assert!(d.to_toml_string().is_err());
        let c = Calibration {
            format: CALIB_FORMAT.into(),
            method: "joint-free".into(),
            configuration: Configuration::EyeToHand,
            residual_unit: None,
            legs: vec![CalibLeg { a: [f64::NAN, 0.0, 0.0], b: [0.0; 3], q_min: None, q_max: None, q0: None, sigma_a: None, sigma_b: None, rms_residual: None }],
        };
        assert!(c.to_toml_string().is_err());
    }

    #[test]
    fn atomic_write_replaces_whole_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("a.toml");
        write_atomic(&p, b"one").expect("write");
        write_atomic(&p, b"two").expect("write");
        assert_eq!(std::fs::read(&p).expect("read"), b"two");
        // No temporary file is left behind.
        assert_eq!(std::fs::read_dir(dir.path()).expect("dir").count(), 1);
    }
}
