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

#[test]
fn foreign_b_calibrates_from_every_image_and_beats_the_plain_pipeline() {
    let dir = folder();
    let ds = Dataset::load(&dir).expect("foreign-b follows the contract");
    let truth = Truth::load(&dir).expect("truth.toml");
    let params = jointfree_vision::VisionParams::default();
    let mut obs = Vec::new();
    let mut true_obs = Vec::new();
    let (mut et, mut er, mut chi2) = (0.0, 0.0, 0.0);
    for entry in &ds.images {
        let img = GrayImage::load_png(&ds.image_path(entry)).expect("image loads");
        let est = jointfree_vision::locate_pattern(&img, &ds.camera, &ds.pattern, &params)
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
    let (pose_t, pose_r) = ((et / n).sqrt(), (er / n).sqrt());
    println!("images posed: {} of {}", obs.len(), ds.images.len());
    println!("pose error RMS: {:.5} mm, {:.4} mrad; mean χ² against the reported covariance {:.2} (6 expected)", pose_t * 1e3, pose_r * 1e3, chi2 / n);

    let run = |o: &[Observation], method| calibrate(o, &CalibParams { method, ..CalibParams::default() }).expect("calibrates");
    let jf = run(&obs, Method::JointFree);
    let jr = run(&obs, Method::Joints);
    let floor = run(&true_obs, Method::JointFree);
    let ((a_rms, a_max), (b_rms, b_max)) = errors(&jf, &truth);
    let ((fa_rms, fa_max), (fb_rms, fb_max)) = errors(&floor, &truth);
    let ((ja, _), (jb, _)) = errors(&jr, &truth);
    let disagreement = jf.legs.iter().zip(&jr.legs).map(|(l, m)| (l.a - m.a).norm().max((l.b - m.b).norm())).fold(0.0f64, f64::max);
    println!("joint-free A_i RMS (max): {:.4} mm ({:.4}); floor {:.4} ({:.4})", a_rms * 1e3, a_max * 1e3, fa_rms * 1e3, fa_max * 1e3);
    println!("joint-free B_i RMS (max): {:.4} mm ({:.4}); floor {:.4} ({:.4})", b_rms * 1e3, b_max * 1e3, fb_rms * 1e3, fb_max * 1e3);
    println!("joint-reading A_i / B_i RMS: {:.4} / {:.4} mm", ja * 1e3, jb * 1e3);
    println!("largest disagreement: {:.3} mm", disagreement * 1e3);
    println!("solve: joint-free {:.2} ms, joints {:.2} ms", jf.solve_seconds * 1e3, jr.solve_seconds * 1e3);

    // The disagreement the data themselves allow: the two methods fed the
    // true poses (the joint-free floor's own error, from the 10 µm stops,
    // is most of it).
    let jt = run(&true_obs, Method::Joints);
    let floor_disagreement = floor.legs.iter().zip(&jt.legs).map(|(l, m)| (l.a - m.a).norm().max((l.b - m.b).norm())).fold(0.0f64, f64::max);
    let mut zmax = 0.0f64;
    for (l, m) in jf.legs.iter().zip(&jr.legs) {
        for k in 0..3 {
            zmax = zmax.max(((l.a[k] - m.a[k]) / l.sigma_a[k].hypot(m.sigma_a[k])).abs());
            zmax = zmax.max(((l.b[k] - m.b[k]) / l.sigma_b[k].hypot(m.sigma_b[k])).abs());
        }
    }
    println!("largest disagreement with the true poses: {:.3} mm; largest normalised difference {zmax:.2}σ", floor_disagreement * 1e3);
    // Every image used: the 64 limit images by the joint-free method, all
    // 68 (with readings) by the joint method.
    assert_eq!(jf.images_used().len(), 64);
    assert_eq!(jr.images_used().len(), 68);
    // Our floor is the README's (same data, same information).
    assert!((fa_rms - 0.15e-3).abs() < 0.01e-3 && (fb_rms - 0.038e-3).abs() < 0.005e-3, "floor {fa_rms:e} / {fb_rms:e}");
    // foreign-b is fixed data and vision and calibration are deterministic:
    // the figures do not spread over runs. The bounds are the figures in
    // tests/common (0.00937 mm, 0.1777 mrad; A 0.2144 (0.3228), B 0.0380
    // (0.0615), joints 0.1154 / 0.0208 mm) plus 2 % for floating-point
    // differences between machines; the plain pipeline's figures
    // (0.028 mm, 0.31 mrad, A 0.27, B 0.17) are far above them. (Before
    // the blurred-edge centroid: 0.01066 mm, 0.1978 mrad; A 0.2359
    // (0.3711), B 0.0378 (0.0559), joints 0.1401 / 0.0234: B's largest
    // error grew to the floor's own, 0.0622.) Mutation: without the
    // blurred-edge fit, those older figures: the pose and A asserts fail.
    assert!(pose_t < fb::MARGIN * fb::POSE_T && pose_r < fb::MARGIN * fb::POSE_R, "pose error {pose_t:e} m, {pose_r:e} rad");
    let why = "fixed data, deterministic pipeline: the figure plus 2 %";
    jointfree_figures::figure!("accuracy.calib.foreign_b.a", a_rms * 1e3)
        .what("foreign-b calibration, joint-free, A_i RMS")
        .unit("mm")
        .digits(4)
        .at_most(fb::MARGIN * fb::A_RMS * 1e3, why)
        .note(format!("largest {:.4} mm; floor (true poses) {:.4} mm; plain pipeline 0.27 mm", a_max * 1e3, fa_rms * 1e3))
        .check();
    assert!(a_max < fb::MARGIN * fb::A_MAX, "joint-free A largest {a_max:e}");
    jointfree_figures::figure!("accuracy.calib.foreign_b.b", b_rms * 1e3)
        .what("foreign-b calibration, joint-free, B_i RMS")
        .unit("mm")
        .digits(4)
        .at_most(fb::MARGIN * fb::B_RMS * 1e3, why)
        .note(format!("largest {:.4} mm; floor {:.4} mm; plain pipeline 0.17 mm", b_max * 1e3, fb_rms * 1e3))
        .check();
    assert!(b_max < fb::MARGIN * fb::B_MAX, "joint-free B largest {b_max:e}");
    jointfree_figures::figure!("accuracy.calib.foreign_b.joints_a", ja * 1e3)
        .what("foreign-b calibration with joint readings, A_i RMS")
        .unit("mm")
        .digits(4)
        .at_most(fb::MARGIN * fb::JOINTS_A * 1e3, why)
        .note(format!("B_i {:.4} mm", jb * 1e3))
        .check();
    assert!(jb < fb::MARGIN * fb::JOINTS_B, "joint-reading B {jb:e}");
    // The README's 0.23 mm disagreement is below what the true poses give
    // (0.26 mm): no pipeline can reliably beat it. The methods must agree
    // within their combined 2σ and within 1.15x the true-pose disagreement.
    assert!(zmax < 2.0, "methods differ by {zmax:.2} combined σ");
    jointfree_figures::figure!("accuracy.calib.foreign_b.disagreement", disagreement * 1e3)
        .what("foreign-b: joint-free vs joint readings, largest difference")
        .unit("mm")
        .digits(3)
        .at_most(1.15 * floor_disagreement * 1e3, "1.15x what the true poses give, below which no pipeline can reliably go")
        .note(format!("{:.3} mm with the true poses; {zmax:.2} combined σ", floor_disagreement * 1e3))
        .check();
}
