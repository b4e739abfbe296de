//! Pose sensors: image (or frame) → `camera_from_pattern`. vision's
//! tracker with its gates, and a simulated sensor that perturbs the truth.

use std::collections::VecDeque;

use jointfree_kinematics::{Isometry3, Matrix6, Vector6};
use jointfree_scene::{Configuration, GrayImage, Scenario};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::CameraFrame;

/// One pose measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// `camera_from_pattern`, or None when nothing reliable was found.
    pub camera_from_pattern: Option<Isometry3<f64>>,
    /// Why there is no pose, when there is none.
    pub failure: Option<String>,
    /// Reprojection RMS of the fit, pixels, where the sensor has one.
    pub reprojection_rms_px: Option<f64>,
    /// Identified dots: pattern index and measured centroid (distorted px).
    pub dots: Vec<(usize, [f64; 2])>,
    /// Covariance of `camera_from_pattern`'s camera-frame error (δt, δθ), as
    /// vision gives it; `None` from a sensor without one.
    pub covariance: Option<Matrix6<f64>>,
}

impl Measurement {
    /// No pose, for `reason`.
    pub fn failed(reason: impl Into<String>) -> Self {
        Self { camera_from_pattern: None, failure: Some(reason.into()), reprojection_rms_px: None, dots: Vec::new(), covariance: None }
    }

    /// A pose without image diagnostics.
    pub fn pose(camera_from_pattern: Isometry3<f64>) -> Self {
        Self { camera_from_pattern: Some(camera_from_pattern), failure: None, reprojection_rms_px: None, dots: Vec::new(), covariance: None }
    }
}

/// Image (or frame) → pose, for frames of a mechanism with `N` joints
/// (the sensors here measure frames of any).
pub trait PoseSensor<const N: usize = { jointfree_kinematics::LEGS }> {
    fn measure(&mut self, frame: &CameraFrame<N>) -> Measurement;
}

/// How [`VisionSensor`] finds the pattern in each frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PatternSearch {
    /// vision's tracker: prediction windows around the last pose, with
    /// detection on the first frame, after a loss, and whenever a tracked
    /// fit looks worse than the recent ones (see [`VisionSensor`]).
    Track,
    /// Detection and identification from scratch in every frame.
    Detect,
}

/// vision's pose of the pattern in each image. Two gates keep a bad fit out
/// of the control law (a wrong pose steers the robot away): a tracked fit
/// whose reprojection RMS passes `relative_gate` times the median of the
/// recent accepted ones (plus 0.001 px) is measured again by detection on
/// the same image; any fit over `max_reprojection_px` counts as no pose.
pub struct VisionSensor {
    tracker: jointfree_vision::Tracker,
    camera: jointfree_scene::Camera,
    pattern: jointfree_scene::Pattern,
    params: jointfree_vision::VisionParams,
    pub mode: PatternSearch,
    pub max_reprojection_px: f64,
    pub relative_gate: f64,
    recent_rms: VecDeque<f64>,
    /// Frames where a tracked fit was replaced by a detection.
    pub redetections: usize,
}

impl std::fmt::Debug for VisionSensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VisionSensor")
            .field("mode", &self.mode)
            .field("max_reprojection_px", &self.max_reprojection_px)
            .field("redetections", &self.redetections)
            .finish_non_exhaustive()
    }
}

impl VisionSensor {
    /// Default gate on the reprojection RMS, px: a fit of well-measured
    /// dots is at a few hundredths of a pixel.
    pub const DEFAULT_MAX_REPROJECTION_PX: f64 = 0.1;
    /// A tracked fit this many times worse than the recent median is redone.
    pub const DEFAULT_RELATIVE_GATE: f64 = 2.0;
    const RECENT: usize = 25;

    pub fn new(scenario: &Scenario) -> Self {
        Self::for_camera(scenario.camera_model(), scenario.pattern())
    }

    /// For a camera and pattern described elsewhere (a real rig's
    /// dataset.toml, say): the tracker with the default vision parameters.
    pub fn for_camera(camera: jointfree_scene::Camera, pattern: jointfree_scene::Pattern) -> Self {
        let params = jointfree_vision::VisionParams::default();
        Self {
            tracker: jointfree_vision::Tracker::new(camera, pattern.clone(), params.clone()),
            camera,
            pattern,
            params,
            mode: PatternSearch::Track,
            max_reprojection_px: Self::DEFAULT_MAX_REPROJECTION_PX,
            relative_gate: Self::DEFAULT_RELATIVE_GATE,
            recent_rms: VecDeque::new(),
            redetections: 0,
        }
    }

    /// The pose in one image, found from scratch (teach by showing).
    pub fn locate(scenario: &Scenario, image: &GrayImage) -> Result<Isometry3<f64>, jointfree_vision::VisionError> {
        let params = jointfree_vision::VisionParams::default();
        Ok(jointfree_vision::locate_pattern(image, &scenario.camera_model(), &scenario.pattern(), &params)?.camera_from_pattern)
    }

    fn median_recent(&self) -> Option<f64> {
        if self.recent_rms.len() < 5 {
            return None;
        }
        let mut v: Vec<f64> = self.recent_rms.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        Some(v[v.len() / 2])
    }
}

impl<const N: usize> PoseSensor<N> for VisionSensor {
    fn measure(&mut self, frame: &CameraFrame<N>) -> Measurement {
        let Some(image) = &frame.image else {
            return Measurement::failed("frame has no image");
        };
        let mut result = match self.mode {
            PatternSearch::Track => self.tracker.update(image),
            PatternSearch::Detect => jointfree_vision::locate_pattern(image, &self.camera, &self.pattern, &self.params),
        };
        if self.mode == PatternSearch::Track {
            if let (Ok(est), Some(median)) = (&result, self.median_recent()) {
                let gate = self.relative_gate * median + 1e-3;
                if est.reprojection_rms_px.is_nan() || est.reprojection_rms_px > gate {
                    // The tracker drifted off (its windows follow its own
                    // last pose): measure this image again from scratch.
                    self.tracker.reset();
                    result = self.tracker.update(image);
                    self.redetections += 1;
                }
            }
        }
        match result {
            Ok(est) if est.reprojection_rms_px.is_nan() || est.reprojection_rms_px > self.max_reprojection_px => {
                // Start the next frame from detection, not from this pose.
                self.tracker.reset();
                Measurement {
                    failure: Some(format!("reprojection RMS {:.3} px over {:.3} px: pose rejected", est.reprojection_rms_px, self.max_reprojection_px)),
                    reprojection_rms_px: Some(est.reprojection_rms_px),
                    dots: est.dots.iter().map(|d| (d.id, [d.centroid.x, d.centroid.y])).collect(),
                    camera_from_pattern: None,
                    covariance: None,
                }
            }
            Ok(est) => {
                self.recent_rms.push_back(est.reprojection_rms_px);
                while self.recent_rms.len() > Self::RECENT {
                    self.recent_rms.pop_front();
                }
                Measurement {
                    camera_from_pattern: Some(est.camera_from_pattern),
                    failure: None,
                    reprojection_rms_px: Some(est.reprojection_rms_px),
                    dots: est.dots.iter().map(|d| (d.id, [d.centroid.x, d.centroid.y])).collect(),
                    covariance: Some(est.covariance),
                }
            }
            Err(e) => {
                self.tracker.reset();
                Measurement::failed(e.to_string())
            }
        }
    }
}

/// A simulated pose sensor: the true pose of each frame perturbed by a
/// seeded Gaussian twist of σ `sigma_translation` (m) and `sigma_rotation`
/// (rad) per axis. For runs without the renderer, and for tests of the loop
/// that must not depend on vision.
#[derive(Debug, Clone)]
pub struct NoisyTruthSensor {
    pub sigma_translation: f64,
    pub sigma_rotation: f64,
    pub configuration: Configuration,
    rng: ChaCha8Rng,
}

impl NoisyTruthSensor {
    pub fn new(sigma_translation: f64, sigma_rotation: f64, configuration: Configuration, seed: u64) -> Self {
        Self { sigma_translation, sigma_rotation, configuration, rng: ChaCha8Rng::seed_from_u64(seed) }
    }
}

impl<const N: usize> PoseSensor<N> for NoisyTruthSensor {
    fn measure(&mut self, frame: &CameraFrame<N>) -> Measurement {
        let Some(truth) = frame.truth else {
            return Measurement::failed("frame has no ground truth");
        };
        let n: [f64; 6] = std::array::from_fn(|i| {
            let g: f64 = self.rng.sample(StandardNormal);
            g * if i < 3 { self.sigma_translation } else { self.sigma_rotation }
        });
        let noisy = truth.fixed_from_mobile * jointfree_kinematics::se3::exp_twist(&Vector6::from(n));
        let camera_from_pattern = self.configuration.camera_from_pattern(&noisy);
        // The noise is drawn in the mobile frame; isotropic, it is the same
        // in the fixed frame to first order (δθ = Rω, δt = Rv).
        let (vt, vr) = (self.sigma_translation.powi(2), self.sigma_rotation.powi(2));
        let fixed = Matrix6::from_diagonal(&Vector6::new(vt, vt, vt, vr, vr, vr));
        let covariance = match self.configuration {
            Configuration::EyeToHand => fixed,
            Configuration::EyeInHand => jointfree_kinematics::se3::covariance_of_inverse(&noisy, &fixed),
        };
        Measurement { covariance: Some(covariance), ..Measurement::pose(camera_from_pattern) }
    }
}
