//! The whole pipeline on one image ([`locate_pattern`]) and frame to frame
//! ([`Tracker`]): predict every dot from the previous pose, measure it in a
//! window around the prediction, and fall back to detection when that fails.

use jointfree_scene::{Camera, GrayImage, Pattern};
use nalgebra::{Isometry3, Point3};

use crate::centroid::{prefetch_ahead, refine_dot, DotRefusal, Ellipse};
use crate::detect::{check_image, detect_dots, DotParams};
use crate::geometry::project_disc;
use crate::identify::{identify_in_image, IdentifyParams};
use crate::pose::{estimate_pose, IdentifiedDot, PoseEstimate, PoseParams};
use crate::{RefinedDot, VisionError};

/// How a pose was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseSource {
    /// Dots detected in the whole image and identified.
    Detection,
    /// Dots measured in windows predicted from the previous pose.
    Tracking,
}

/// All parameters of the pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct VisionParams {
    /// Detection; its polarity is taken from the pattern.
    pub dots: DotParams,
    pub identify: IdentifyParams,
    pub pose: PoseParams,
    /// Largest |ln(measured area / modelled area)| of an accepted dot (a
    /// partly hidden dot is smaller, and its centroid is off).
    pub area_tolerance: f64,
    /// How far a tracked dot may be from its prediction, px.
    pub track_window_px: f64,
    /// Tracking succeeds when at least this fraction of the dots predicted
    /// inside the image are measured (and at least 4).
    pub track_min_fraction: f64,
}

impl Default for VisionParams {
    fn default() -> Self {
        Self {
            dots: DotParams::default(),
            identify: IdentifyParams::default(),
            pose: PoseParams::default(),
            area_tolerance: 0.12,
            track_window_px: 6.0,
            track_min_fraction: 0.5,
        }
    }
}

fn check_size(image: &GrayImage, camera: &Camera) -> Result<(), VisionError> {
    check_image(image)?;
    if image.width != camera.width || image.height != camera.height {
        return Err(VisionError::ImageSize { width: camera.width, height: camera.height, found_width: image.width, found_height: image.height });
    }
    Ok(())
}

/// Whether a detected dot has its projected disc's shape as closely as a
/// whole dot does ([`IdentifyParams::whole_shape_tolerance`]): an
/// occluder's edge across it moves its centroid.
fn whole_shape(d: &RefinedDot, p: &crate::DiscProjection, params: &VisionParams) -> bool {
    let (dm, pm) = (d.moments.determinant(), p.moments.determinant());
    dm > 0.0 && pm > 0.0 && (d.moments / dm.sqrt() - p.moments / pm.sqrt()).norm() <= params.identify.whole_shape_tolerance
}

/// Keeps the dots whose measured area agrees with the modelled one, then
/// adds detected dots that sit where unidentified pattern dots project.
fn complete(est: &PoseEstimate, detected: &[RefinedDot], camera: &Camera, pattern: &Pattern, params: &VisionParams) -> Vec<IdentifiedDot> {
    let pose = est.camera_from_pattern;
    let area_ok = |id: usize, area: f64| {
        project_disc(camera, &pose, &pattern.dots[id]).map(|p| (area / p.area).ln().abs() < params.area_tolerance).unwrap_or(false)
    };
    let mut out: Vec<IdentifiedDot> = est.dots.iter().filter(|d| area_ok(d.id, d.area)).map(|d| IdentifiedDot { edge_extra_px: d.edge_extra_px, psf: d.psf, plate: d.plate, ..IdentifiedDot::new(d.id, d.centroid, d.covariance, d.area) }).collect();
    for (id, dot) in pattern.dots.iter().enumerate() {
        if out.iter().any(|d| d.id == id) {
            continue;
        }
        let Some(p) = project_disc(camera, &pose, dot) else { continue };
        let tol = 0.25 * (p.area / std::f64::consts::PI).sqrt();
        let near = detected.iter().filter(|d| (d.centroid - p.centroid).norm() < tol).min_by(|a, b| (a.centroid - p.centroid).norm().total_cmp(&(b.centroid - p.centroid).norm()));
        if let Some(d) = near {
            if (d.area / p.area).ln().abs() < params.area_tolerance && whole_shape(d, &p, params) && out.iter().all(|o| (o.centroid - d.centroid).norm() > 0.5) {
                out.push(IdentifiedDot { edge_extra_px: Some(d.edge_extra_px), psf: d.psf, plate: d.plate, ..IdentifiedDot::new(id, d.centroid, d.covariance, d.area) });
            }
        }
    }
    out.sort_by_key(|d| d.id);
    out
}

fn detect_and_pose(image: &GrayImage, camera: &Camera, pattern: &Pattern, prior: Option<&Isometry3<f64>>, params: &VisionParams) -> Result<PoseEstimate, VisionError> {
    let mut dp = params.dots.clone();
    dp.polarity = pattern.polarity;
    let first = if dp.decimation == 0 { 0 } else { dp.decimation };
    let mut attempts = vec![first];
    if first != 1 {
        attempts.push(1);
    }
    let mut last_err = VisionError::TooFewDots { found: 0, needed: crate::MIN_DOTS };
    for d in attempts {
        dp.decimation = d;
        let det = detect_dots(image, &dp)?;
        let found = det.dots.len();
        let blurred = det.diagnostics.refused.count(DotRefusal::Blurred);
        if found < crate::MIN_DOTS && blurred > 0 {
            return Err(VisionError::TooBlurred { blurred, spread_px: crate::MAX_EDGE_SPREAD_PX, found, needed: crate::MIN_DOTS });
        }
        let attempt = (|| {
            let id = identify_in_image(image, &det.dots, camera, pattern, prior, &params.identify)?;
            let est = estimate_pose(&id.dots, camera, pattern, prior, &params.pose)?;
            let dots = complete(&est, &det.dots, camera, pattern, params);
            // The same measurements as posed (complete() rebuilds them, so
            // compare what a fit depends on): no second fit.
            let mut posed: Vec<(usize, nalgebra::Point2<f64>)> = est.dots.iter().map(|d| (d.id, d.centroid)).collect();
            posed.sort_by_key(|p| p.0);
            let unchanged = posed.len() == dots.len() && posed.iter().zip(&dots).all(|(p, d)| p.0 == d.id && p.1 == d.centroid);
            let mut est = if dots.len() >= crate::MIN_DOTS && !unchanged {
                estimate_pose(&dots, camera, pattern, Some(&est.camera_from_pattern), &params.pose)?
            } else if dots.len() < crate::MIN_DOTS {
                return Err(VisionError::TooFewIdentified { identified: dots.len(), needed: crate::MIN_DOTS, found });
            } else {
                est
            };
            est.dots_found = found;
            est.mode = crate::PoseSource::Detection;
            Ok(est)
        })();
        match attempt {
            Ok(e) => return Ok(e),
            // An ambiguity is a property of what is visible: finer detection will not settle it.
            Err(e @ VisionError::Ambiguous { .. }) => return Err(e),
            Err(e) => last_err = e,
        }
    }
    Err(last_err)
}

/// Detects, identifies and poses the pattern in one image.
pub fn locate_pattern(image: &GrayImage, camera: &Camera, pattern: &Pattern, params: &VisionParams) -> Result<PoseEstimate, VisionError> {
    check_size(image, camera)?;
    detect_and_pose(image, camera, pattern, None, params)
}

/// As [`locate_pattern`], with a predicted pose of the pattern (the CAD
/// model's forward kinematics for the commanded configuration, another
/// sensor): it starts the pose fit, and where the dots leave contending
/// matches it settles them when it predicts exactly one of them to within
/// [`IdentifyParams::prior_tolerance`] of a dot spacing. A prediction off
/// by a dot spacing or more gives a wrong match: the prior must be good to
/// well under a spacing.
pub fn locate_pattern_with_prior(image: &GrayImage, camera: &Camera, pattern: &Pattern, prior: &Isometry3<f64>, params: &VisionParams) -> Result<PoseEstimate, VisionError> {
    check_size(image, camera)?;
    detect_and_pose(image, camera, pattern, Some(prior), params)
}

/// Frame-to-frame pose of the pattern: windows around the dots predicted
/// from the previous pose, detection when tracking fails or at the start.
#[derive(Debug, Clone)]
pub struct Tracker {
    camera: Camera,
    pattern: Pattern,
    params: VisionParams,
    last: Option<Isometry3<f64>>,
    /// Each dot's measured edge width, reused while tracking.
    edge_extra: Vec<Option<f64>>,
    /// The previous frame's point-spread function (blurred images): the
    /// next frame's blurred-edge fits hold it instead of fitting it.
    psf: Option<crate::FittedPsf>,
    /// The previous frame's plate brightness, where it varied (vignetting):
    /// the next frame's dots take their slopes from it, as detection does
    /// from the frame's own (`centroid/illumination.rs`).
    illumination: Option<crate::Illumination>,
}

impl Tracker {
    pub fn new(camera: Camera, pattern: Pattern, params: VisionParams) -> Self {
        let n = pattern.dots.len();
        Self { camera, pattern, params, last: None, edge_extra: vec![None; n], psf: None, illumination: None }
    }

    /// Forgets the previous pose: the next frame runs detection.
    pub fn reset(&mut self) {
        self.last = None;
        self.psf = None;
        self.illumination = None;
    }

    pub fn last_pose(&self) -> Option<&Isometry3<f64>> {
        self.last.as_ref()
    }

    /// Seeds the tracker with a known pose (e.g. from another sensor).
    pub fn set_pose(&mut self, camera_from_pattern: Isometry3<f64>) {
        self.last = Some(camera_from_pattern);
    }

    /// The pose in this frame; on failure the tracker resets, so the next
    /// frame starts from detection.
    pub fn update(&mut self, image: &GrayImage) -> Result<PoseEstimate, VisionError> {
        check_size(image, &self.camera)?;
        let result = match self.last {
            Some(last) => {
                // The windows sit where the last pose puts the dots. No
                // constant-velocity extrapolation: each tracked measurement
                // leans slightly towards its prediction, and extrapolating
                // from two such measurements made the tracker unstable (on a
                // still pattern the error grew x2.4 a frame after ~30 frames
                // and locked 5 mm off). From the last pose it stays as
                // accurate as detection (3.8 vs 3.9 µm RMS over 80 frames).
                match self.track(image, &last) {
                    Ok(e) => Ok(e),
                    Err(_) => detect_and_pose(image, &self.camera, &self.pattern, Some(&last), &self.params),
                }
            }
            None => detect_and_pose(image, &self.camera, &self.pattern, None, &self.params),
        };
        if let Ok(e) = &result {
            for d in &e.dots {
                if let Some(slot) = self.edge_extra.get_mut(d.id) {
                    *slot = d.edge_extra_px;
                }
            }
            self.psf = crate::centroid::median_psf(e.dots.iter().filter_map(|d| d.psf));
            let plates: Vec<_> = e.dots.iter().filter_map(|d| d.plate).collect();
            self.illumination = crate::Illumination::fit(&plates);
        }
        match &result {
            Ok(e) => self.last = Some(e.camera_from_pattern),
            Err(_) => self.reset(),
        }
        result
    }

    fn track(&self, image: &GrayImage, prev: &Isometry3<f64>) -> Result<PoseEstimate, VisionError> {
        let p = &self.params;
        let mut dots = Vec::new();
        // The dots predicted wholly in the image, with their start.
        let predicted: Vec<_> = (self.pattern.dots.iter().enumerate())
            .filter_map(|(id, dot)| {
                let pred = project_disc(&self.camera, prev, dot)?;
                let r = (pred.area / std::f64::consts::PI).sqrt();
                let c = pred.centroid;
                let m = r + p.track_window_px;
                let inside = c.x - m >= 0.0 && c.y - m >= 0.0 && c.x + m <= image.width as f64 - 1.0 && c.y + m <= image.height as f64 - 1.0;
                inside.then_some((id, pred, Ellipse { center: c, moments: pred.moments }))
            })
            .collect();
        let expected = predicted.len();
        for (k, &(id, ref pred, init)) in predicted.iter().enumerate() {
            let c = pred.centroid;
            prefetch_ahead(image, k, |j| predicted.get(j).map(|d| d.2), 0.0);
            let mut cp = p.dots.centroid.clone();
            if cp.edge_extra_px.is_none() {
                cp.edge_extra_px = self.edge_extra.get(id).copied().flatten();
            }
            if cp.psf.is_none() {
                cp.psf = self.psf;
            }
            if cp.illumination.is_none() && cp.method == crate::CentroidMethod::EdgeModel {
                cp.illumination = self.illumination;
            }
            let Ok(d) = refine_dot(image, &init, self.pattern.polarity, 2.0, &cp) else { continue };
            if (d.centroid - c).norm() > p.track_window_px || (d.area / pred.area).ln().abs() > 0.5 {
                continue;
            }
            let mut dot = IdentifiedDot::new(id, d.centroid, d.covariance, d.area);
            dot.edge_extra_px = Some(d.edge_extra_px);
            dot.psf = d.psf;
            dot.plate = d.plate;
            dots.push(dot);
        }
        let needed = crate::MIN_DOTS.max((p.track_min_fraction * expected as f64).ceil() as usize);
        if dots.len() < needed {
            return Err(VisionError::TooFewIdentified { identified: dots.len(), needed, found: dots.len() });
        }
        let est = estimate_pose(&dots, &self.camera, &self.pattern, Some(prev), &p.pose)?;
        // Dots whose measured size disagrees with the model (partly hidden) go.
        let pose = est.camera_from_pattern;
        let kept: Vec<IdentifiedDot> = est
            .dots
            .iter()
            .filter(|d| project_disc(&self.camera, &pose, &self.pattern.dots[d.id]).map(|q| (d.area / q.area).ln().abs() < p.area_tolerance).unwrap_or(false))
            .map(|d| IdentifiedDot { edge_extra_px: d.edge_extra_px, psf: d.psf, plate: d.plate, ..IdentifiedDot::new(d.id, d.centroid, d.covariance, d.area) })
            .collect();
        let mut est = if kept.len() == est.dots.len() {
            est
        } else if kept.len() >= crate::MIN_DOTS {
            estimate_pose(&kept, &self.camera, &self.pattern, Some(&pose), &p.pose)?
        } else {
            return Err(VisionError::TooFewIdentified { identified: kept.len(), needed: crate::MIN_DOTS, found: dots.len() });
        };
        // The model must predict the frame as measured: moved too far is not tracking.
        let moved = self.pattern.dots.iter().filter_map(|d| {
            let a = self.camera.project(&(prev * Point3::new(d.x, d.y, 0.0)))?;
            let b = self.camera.project(&(pose * Point3::new(d.x, d.y, 0.0)))?;
            Some((a - b).norm())
        });
        if moved.fold(0.0f64, f64::max) > 3.0 * p.track_window_px {
            return Err(VisionError::NoConvergence { reason: "tracked pose moved beyond the search windows".into() });
        }
        est.dots_found = dots.len();
        est.mode = PoseSource::Tracking;
        Ok(est)
    }
}
