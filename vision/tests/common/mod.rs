//! Shared helpers of the acceptance tests: poses swept around the home pose,
//! the Cramér-Rao bound of a frame (sharp-edge model, or the scenario's
//! image formation), and error statistics.
#![allow(dead_code)]

use jointfree_scene::{pattern::Dot, Camera, Pattern, Scenario};
use jointfree_vision::bound::{pose_image_bound, ImageFormation};
use jointfree_vision::geometry::centroid_crb;
use jointfree_vision::{pose_information_bound, PoseEstimate};
use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

/// The home pose tilted by `tilt_deg` about the pattern-plane axis at
/// `axis_deg`, rolled by `roll_deg` about the pattern normal and shifted by
/// `offset` (camera frame, m).
pub fn pose_at(s: &Scenario, tilt_deg: f64, axis_deg: f64, roll_deg: f64, offset: Vector3<f64>) -> Isometry3<f64> {
    let home = s.camera_from_pattern(&s.home_pose());
    let a = axis_deg.to_radians();
    let tilt = UnitQuaternion::from_scaled_axis(Vector3::new(a.cos(), a.sin(), 0.0) * tilt_deg.to_radians());
    let roll = UnitQuaternion::from_scaled_axis(Vector3::z() * roll_deg.to_radians());
    Translation3::from(offset) * home * Isometry3::from_parts(Translation3::identity(), tilt * roll)
}

/// The sweep of poses of the acceptance tests: tilts 0 to 40° in several
/// directions, rolls and offsets.
pub fn sweep(s: &Scenario) -> Vec<Isometry3<f64>> {
    let mut v = Vec::new();
    let offs = [Vector3::zeros(), Vector3::new(0.03, -0.02, 0.02), Vector3::new(-0.04, 0.03, -0.03)];
    let mut k = 0;
    for tilt in [0.0, 20.0, 30.0, 40.0] {
        for axis in [0.0, 60.0, 135.0] {
            if tilt == 0.0 && axis > 0.0 {
                continue;
            }
            v.push(pose_at(s, tilt, axis, 17.0 * k as f64, offs[k % 3]));
            k += 1;
        }
    }
    v
}

/// Effective pixel noise of an 8-bit image with Gaussian read noise σ
/// (grey levels): the read noise plus the rounding to integers.
pub fn pixel_sigma(read_noise: f64) -> f64 {
    (read_noise * read_noise + 1.0 / 12.0).sqrt()
}

/// The Cramér-Rao bound of (t, r) for the dots `ids` of a frame.
pub fn pose_crb(camera: &Camera, pattern: &Pattern, pose: &Isometry3<f64>, ids: &[usize], contrast: f64, sigma: f64) -> Matrix6<f64> {
    let dots: Vec<(usize, nalgebra::Matrix2<f64>)> = ids
        .iter()
        .map(|&i| {
            let d: &Dot = &pattern.dots[i];
            (i, centroid_crb(camera, pose, d, contrast, sigma).expect("dot in front"))
        })
        .collect();
    pose_information_bound(camera, pattern, pose, &dots).expect("bound")
}

/// The Cramér-Rao bound of (t, r) for the dots `ids` of a frame rendered
/// with the scenario's image formation (pixel area, blur, read and shot
/// noise, vignetting, quantisation: `jointfree_vision::bound`).
pub fn image_bound(s: &Scenario, pose: &Isometry3<f64>, ids: &[usize]) -> Matrix6<f64> {
    let formation = ImageFormation::rendered(s.pattern.plate_level, s.pattern.dot_level, &s.image);
    pose_image_bound(&s.camera_model(), &s.pattern(), pose, ids, &formation).expect("the dots fix the pose")
}

/// (t, r) error of an estimate, rotation vectors unwrapped near π.
pub fn error_vector(est: &Isometry3<f64>, truth: &Isometry3<f64>) -> Vector6<f64> {
    let dt = est.translation.vector - truth.translation.vector;
    let r0 = truth.rotation.scaled_axis();
    let mut r = est.rotation.scaled_axis();
    let th = r.norm();
    if th > 1e-12 {
        let alt = r * (1.0 - std::f64::consts::TAU / th);
        if (alt - r0).norm() < (r - r0).norm() {
            r = alt;
        }
    }
    let dr = r - r0;
    Vector6::new(dt.x, dt.y, dt.z, dr.x, dr.y, dr.z)
}

/// Accumulates e^T C^-1 e / 6 over trials: 1 for an efficient estimator.
#[derive(Default, Debug)]
pub struct Efficiency {
    pub sum: f64,
    pub n: usize,
}

impl Efficiency {
    pub fn add(&mut self, e: &Vector6<f64>, bound: &Matrix6<f64>) {
        let inv = bound.try_inverse().expect("bound invertible");
        self.sum += (e.transpose() * inv * e)[0] / 6.0;
        self.n += 1;
    }
    /// sqrt of the mean: the error in units of the bound's σ.
    pub fn ratio(&self) -> f64 {
        (self.sum / self.n.max(1) as f64).sqrt()
    }
}

pub fn ids_of(est: &PoseEstimate) -> Vec<usize> {
    est.dots.iter().map(|d| d.id).collect()
}

/// Tracking from a prior pose a little off `truth` (1-2 mm, 10 mrad): what
/// resolves a symmetric pattern whose marker is hidden, as the previous
/// frame would.
pub fn track_from_near(image: &jointfree_scene::GrayImage, camera: &Camera, pattern: &Pattern, truth: &Isometry3<f64>) -> Result<PoseEstimate, jointfree_vision::VisionError> {
    let prev = Translation3::new(0.001, -0.001, 0.002) * truth * Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_scaled_axis(Vector3::new(0.004, -0.003, 0.01)));
    let mut t = jointfree_vision::Tracker::new(*camera, pattern.clone(), jointfree_vision::VisionParams::default());
    t.set_pose(prev);
    t.update(image)
}
