//! The shared folder `foreign-b`, written by another program (another
//! hexapod, a distorted camera, bright dots, an OpenCV-style pattern frame):
//! vision on every image, then both calibrations, against its truth.toml
//! and the plain pipeline quoted in its README, row by row.

use std::path::PathBuf;

use jointfree_calib::{calibrate, CalibParams, CalibrationEstimate, Method, Observation};
mod common;
use common::foreign_b as fb;
use jointfree_kinematics::se3::pose_distance;
use jointfree_scene::dataset::{Dataset, Truth};
use jointfree_scene::GrayImage;
use nalgebra::Vector3;

fn folder() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/foreign-b")
}

/// (RMS, max) of the A_i and B_i errors, metres.
fn errors(c: &CalibrationEstimate, t: &Truth) -> ((f64, f64), (f64, f64)) {
    let ea: Vec<f64> = c.legs.iter().zip(&t.legs).map(|(l, t)| (l.a - Vector3::from(t.a)).norm()).collect();
    let eb: Vec<f64> = c.legs.iter().zip(&t.legs).map(|(l, t)| (l.b - Vector3::from(t.b)).norm()).collect();
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    let max = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(*x));
    ((rms(&ea), max(&ea)), (rms(&eb), max(&eb)))
}

/// What a test measures on foreign-b's 68 poses from one set of images:
/// vision's pose errors, both calibrations and the floor (true poses).
#[derive(Debug)]
struct Figures {
    /// Pose error RMS (m, rad) and the mean χ² against vision's covariance.
    pose_t: f64,
    pose_r: f64,
    chi2: f64,
    /// Joint-free A_i and B_i errors (RMS, largest), m.
    a: (f64, f64),
    b: (f64, f64),
    /// The same from the true poses (the floor).
    floor_a: (f64, f64),
    floor_b: (f64, f64),
    /// With the joint readings: A_i and B_i RMS, m.
    joints_a: f64,
    joints_b: f64,
    /// The two methods' largest difference of a point (m), the same with
    /// the true poses, and the largest difference in combined σ.
    disagreement: f64,
    floor_disagreement: f64,
    z_max: f64,
    used: (usize, usize),
    solve_ms: (f64, f64),
}

/// Poses each image (`images[k]` is `ds.images[k]`'s) and calibrates.
fn measure(ds: &Dataset, truth: &Truth, images: &[GrayImage]) -> Figures {
    let params = jointfree_vision::VisionParams::default();
    let mut obs = Vec::new();
    let mut true_obs = Vec::new();
    let (mut et, mut er, mut chi2) = (0.0, 0.0, 0.0);
    for (entry, img) in ds.images.iter().zip(images) {
        let est = jointfree_vision::locate_pattern(img, &ds.camera, &ds.pattern, &params)
            .unwrap_or_else(|e| panic!("{}: no pose: {e}", entry.file));
        // foreign-b is eye-to-hand: fixed_from_mobile = camera_from_pattern.
        let o = jointfree_rig::SensorPose::from_estimate(ds.configuration, &est);
        let (cp, cov) = (o.fixed_from_mobile, o.covariance.expect("vision gives a covariance"));
        let t = truth.image(&entry.file).expect("truth of every image").camera_from_pattern();
        let (dt, dr) = pose_distance(&cp, &t);
        et += dt * dt;
        er += dr * dr;
        // Pose error in the (δt, δθ) convention, against its covariance.
        let d = nalgebra::Vector6::new(
            cp.translation.x - t.translation.x,
            cp.translation.y - t.translation.y,
            cp.translation.z - t.translation.z,
            0.0,
            0.0,
            0.0,
        );
        let dth = (cp.rotation * t.rotation.inverse()).scaled_axis();
        let d = nalgebra::Vector6::new(d[0], d[1], d[2], dth.x, dth.y, dth.z);
        chi2 += (d.transpose() * cov.try_inverse().unwrap_or_default() * d)[0];
        // Eye-to-hand: fixed_from_mobile = camera_from_pattern.
        obs.push(Observation { fixed_from_mobile: cp, covariance: Some(cov), legs: entry.legs, joints: entry.joints });
        true_obs.push(Observation { fixed_from_mobile: t, covariance: None, legs: entry.legs, joints: entry.joints });
    }
    let n = ds.images.len() as f64;
    let run = |o: &[Observation], method| calibrate(o, &CalibParams { method, ..CalibParams::default() }).expect("calibrates");
    let jf = run(&obs, Method::JointFree);
    let jr = run(&obs, Method::Joints);
    let floor = run(&true_obs, Method::JointFree);
    // The disagreement the data themselves allow: the two methods fed the
    // true poses (the joint-free floor's own error, from the 10 µm stops,
    // is most of it).
    let jt = run(&true_obs, Method::Joints);
    let (a, b) = errors(&jf, truth);
    let (floor_a, floor_b) = errors(&floor, truth);
    let ((joints_a, _), (joints_b, _)) = errors(&jr, truth);
    let largest = |p: &CalibrationEstimate, q: &CalibrationEstimate| p.legs.iter().zip(&q.legs).map(|(l, m)| (l.a - m.a).norm().max((l.b - m.b).norm())).fold(0.0f64, f64::max);
    let mut z_max = 0.0f64;
    for (l, m) in jf.legs.iter().zip(&jr.legs) {
        for k in 0..3 {
            z_max = z_max.max(((l.a[k] - m.a[k]) / l.sigma_a[k].hypot(m.sigma_a[k])).abs());
            z_max = z_max.max(((l.b[k] - m.b[k]) / l.sigma_b[k].hypot(m.sigma_b[k])).abs());
        }
    }
    let f = Figures {
        pose_t: (et / n).sqrt(),
        pose_r: (er / n).sqrt(),
        chi2: chi2 / n,
        a,
        b,
        floor_a,
        floor_b,
        joints_a,
        joints_b,
        disagreement: largest(&jf, &jr),
        floor_disagreement: largest(&floor, &jt),
        z_max,
        used: (jf.images_used().len(), jr.images_used().len()),
        solve_ms: (jf.solve_seconds * 1e3, jr.solve_seconds * 1e3),
    };
    println!("pose error RMS: {:.5} mm, {:.4} mrad; mean χ² against the reported covariance {:.2} (6 expected)", f.pose_t * 1e3, f.pose_r * 1e3, f.chi2);
    println!("joint-free A_i RMS (max): {:.4} mm ({:.4}); floor {:.4} ({:.4})", f.a.0 * 1e3, f.a.1 * 1e3, f.floor_a.0 * 1e3, f.floor_a.1 * 1e3);
    println!("joint-free B_i RMS (max): {:.4} mm ({:.4}); floor {:.4} ({:.4})", f.b.0 * 1e3, f.b.1 * 1e3, f.floor_b.0 * 1e3, f.floor_b.1 * 1e3);
    println!("joint-reading A_i / B_i RMS: {:.4} / {:.4} mm", f.joints_a * 1e3, f.joints_b * 1e3);
    println!("largest disagreement: {:.3} mm ({:.3} with the true poses); largest normalised difference {:.2}σ", f.disagreement * 1e3, f.floor_disagreement * 1e3, f.z_max);
    println!("solve: joint-free {:.2} ms, joints {:.2} ms", f.solve_ms.0, f.solve_ms.1);
    f
}

/// The figures the redrawn folders' spread bounds (tests/common), in the
/// order of [`Figures::values`].
const BOUNDED: [(&str, fb::Spread); 10] = [
    ("pose error RMS, m", fb::POSE_T),
    ("pose error RMS, rad", fb::POSE_R),
    ("joint-free A_i RMS, m", fb::A_RMS),
    ("joint-free A_i largest, m", fb::A_MAX),
    ("joint-free B_i RMS, m", fb::B_RMS),
    ("joint-free B_i largest, m", fb::B_MAX),
    ("joint-reading A_i RMS, m", fb::JOINTS_A),
    ("joint-reading B_i RMS, m", fb::JOINTS_B),
    ("largest joint-free vs joint-reading difference, m", fb::DISAGREEMENT),
    ("largest joint-free vs joint-reading difference, combined σ", fb::Z_MAX),
];

impl Figures {
    fn values(&self) -> [f64; 10] {
        [self.pose_t, self.pose_r, self.a.0, self.a.1, self.b.0, self.b.1, self.joints_a, self.joints_b, self.disagreement, self.z_max]
    }
}

/// What every set of foreign-b's images must give, whoever drew it: every
/// image used (the 64 limit images by the joint-free method, all 68 by the
/// joint method) and the floor of the README (same poses, same stops).
fn check_structure(f: &Figures) {
    assert_eq!(f.used, (64, 68));
    assert!((f.floor_a.0 - 0.15e-3).abs() < 0.01e-3 && (f.floor_b.0 - 0.038e-3).abs() < 0.005e-3, "floor {:e} / {:e}", f.floor_a.0, f.floor_b.0);
}

#[test]
fn foreign_b_calibrates_from_every_image_and_beats_the_plain_pipeline() {
    let dir = folder();
    let ds = Dataset::load(&dir).expect("foreign-b follows the contract");
    let truth = Truth::load(&dir).expect("truth.toml");
    let images: Vec<GrayImage> = ds.images.iter().map(|e| GrayImage::load_png(&ds.image_path(e)).expect("image loads")).collect();
    let f = measure(&ds, &truth, &images);
    check_structure(&f);
    // The folder is one draw of its image formation: each figure must lie
    // within that formation's spread over draws (tests/common: the mean +
    // 4 sd of one draw, from `foreign_b_redrawn_from_its_truth_is_calibrated_as_its_formation_allows`).
    // The plain pipeline's figures (0.028 mm, 0.31 mrad, A 0.27, B 0.17,
    // joint readings 0.23 / 0.17 mm) are above the pose and B bounds.
    for ((what, spread), v) in BOUNDED.iter().zip(f.values()) {
        assert!(v <= spread.bound(), "{what}: {v:e}, above the redrawn folders' mean + 4 sd {:e}", spread.bound());
    }
    let why = "one draw: the redrawn folders' mean + 4 sd";
    jointfree_figures::figure!("accuracy.calib.foreign_b.a", f.a.0 * 1e3)
        .what("foreign-b calibration, joint-free, A_i RMS")
        .unit("mm")
        .digits(4)
        .at_most(fb::A_RMS.bound() * 1e3, why)
        .note(format!("largest {:.4} mm; floor (true poses) {:.4} mm; plain pipeline 0.27 mm", f.a.1 * 1e3, f.floor_a.0 * 1e3))
        .check();
    jointfree_figures::figure!("accuracy.calib.foreign_b.b", f.b.0 * 1e3)
        .what("foreign-b calibration, joint-free, B_i RMS")
        .unit("mm")
        .digits(4)
        .at_most(fb::B_RMS.bound() * 1e3, why)
        .note(format!("largest {:.4} mm; floor {:.4} mm; plain pipeline 0.17 mm", f.b.1 * 1e3, f.floor_b.0 * 1e3))
        .check();
    jointfree_figures::figure!("accuracy.calib.foreign_b.joints_a", f.joints_a * 1e3)
        .what("foreign-b calibration with joint readings, A_i RMS")
        .unit("mm")
        .digits(4)
        .at_most(fb::JOINTS_A.bound() * 1e3, why)
        .note(format!("B_i {:.4} mm; plain pipeline 0.23 mm", f.joints_b * 1e3))
        .check();
    jointfree_figures::figure!("accuracy.calib.foreign_b.disagreement", f.disagreement * 1e3)
        .what("foreign-b: joint-free vs joint readings, largest difference")
        .unit("mm")
        .digits(3)
        .at_most(fb::DISAGREEMENT.bound() * 1e3, why)
        .note(format!("{:.3} mm with the true poses; {:.2} combined σ; plain pipeline 0.23 mm", f.floor_disagreement * 1e3, f.z_max))
        .check();
}

/// Draws of one redrawn folder a run of
/// `foreign_b_redrawn_from_its_truth_is_calibrated_as_its_formation_allows`.
const REDRAWS: u64 = 20;

/// foreign-b's image formation redrawn from its truth with fresh noise:
/// each pixel the mean of 6 x 6 point samples, a Gaussian of σ 0.6 px on
/// the pixel grid, plate 30.6 and dots 229.5 grey levels, white noise of
/// σ 1.53, 8 bits (vision/tests/blur_efficiency.rs finds each from the
/// folder's pixels: drawn so, its edge pixels differ from the folder's by
/// the noise alone). The same poses, leg states and joint readings: only
/// the images' noise is new. Each run takes the mean of [`REDRAWS`]
/// folders (`JOINTFREE_SEED` picks which), held to the mean + 4 sd of such
/// a mean (tests/common, from 8 runs: 160 folders); the folder's own
/// figures are held to one draw's spread. Mutations: the edge-band
/// centroid instead of the blurred-edge fit (`CentroidMethod::EdgeBand`)
/// moves the mean pose error by +7 % in translation (seed 0: 0.00999 mm
/// against the bound 0.00983) and +6 % in rotation (10 folders), past the
/// bounds' 4 sd of a 20-folder mean (5.2 % and 4.3 %); calibrating without vision's covariance moves B_i's RMS to
/// 0.062 mm, past 0.043.
#[test]
fn foreign_b_redrawn_from_its_truth_is_calibrated_as_its_formation_allows() {
    use rayon::prelude::*;
    let dir = folder();
    let ds = Dataset::load(&dir).expect("foreign-b follows the contract");
    let truth = Truth::load(&dir).expect("truth.toml");
    let run: u64 = jointfree_figures::noise_draw();
    let mut sums = [0.0f64; 10];
    for d in 0..REDRAWS {
        let draw = run * REDRAWS + d;
        let images: Vec<GrayImage> = (ds.images.par_iter().enumerate())
            .map(|(k, entry)| fb::redrawn_image(&ds, &truth.image(&entry.file).expect("truth of every image").camera_from_pattern(), k, draw, fb::SAMPLES))
            .collect();
        println!("redrawn folder {draw}:");
        let f = measure(&ds, &truth, &images);
        check_structure(&f);
        for (s, v) in sums.iter_mut().zip(f.values()) {
            *s += v;
        }
    }
    let sd_of_mean = 1.0 / (REDRAWS as f64).sqrt();
    for ((what, spread), s) in BOUNDED.iter().zip(sums) {
        let mean = s / REDRAWS as f64;
        let bound = spread.mean + 4.0 * spread.sd * sd_of_mean;
        println!("mean of {REDRAWS} redrawn folders: {what} {mean:.6e} (bound {bound:.6e})");
        assert!(mean <= bound, "{what}: the mean of {REDRAWS} redrawn folders {mean:e}, above {bound:e} (the spread's mean {:e} + 4 sd {:e} / sqrt {REDRAWS})", spread.mean, spread.sd);
    }
    let mean = |i: usize| sums[i] / REDRAWS as f64;
    let record = |key: &str, what: &str, i: usize, digits: usize| {
        let sp = BOUNDED[i].1;
        jointfree_figures::figure!(format!("accuracy.calib.foreign_b_redrawn.{key}"), mean(i) * 1e3)
            .what(format!("foreign-b's formation redrawn from its truth, the mean of {REDRAWS} folders: {what}"))
            .unit(if i == 1 { "mrad" } else { "mm" })
            .digits(digits)
            .at_most((sp.mean + 4.0 * sp.sd * sd_of_mean) * 1e3, "the mean + 4 sd of such a mean")
            .check();
    };
    record("pose_t", "pose error RMS", 0, 5);
    record("pose_r", "pose error RMS, rotation", 1, 4);
    record("a", "joint-free A_i RMS", 2, 4);
    record("b", "joint-free B_i RMS", 4, 4);
    record("joints_a", "joint-reading A_i RMS", 6, 4);
}
