//! `jointfree detect` on a folder another program wrote (shared/data/
//! foreign-b: its own camera with distortion, bright dots, a pattern frame
//! seen from -z): every image is posed, in the contract's JSON, closer to
//! its truth.toml than the plain pipeline its README quotes, and exactly
//! where the library poses it.

use std::path::Path;
use std::process::Command;

use jointfree_kinematics::se3::{pose_distance, pose_from_vectors};
use jointfree_scene::dataset::Truth;
mod common;
use common::foreign_b as fb;

#[test]
fn detect_poses_every_foreign_image_better_than_the_plain_pipeline() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/foreign-b");
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree"))
        .arg("detect")
        .arg(&dir)
        .arg("--dataset")
        .arg(dir.join("dataset.toml"))
        .arg("--json")
        .output()
        .expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON array on stdout");
    let rows = v.as_array().expect("an array, one object per image");
    let truth = Truth::load(&dir).expect("truth.toml");
    let ds = jointfree_scene::dataset::Dataset::load(&dir).expect("dataset.toml");
    assert_eq!(rows.len(), 68);
    let (mut st, mut sr) = (0.0, 0.0);
    for row in rows {
        let file = row["file"].as_str().expect("file");
        assert_eq!(row["ok"], true, "{file}: {}", row["error"]);
        let t: Vec<f64> = serde_json::from_value(row["translation"].clone()).expect("translation");
        let r: Vec<f64> = serde_json::from_value(row["rotation"].clone()).expect("rotation");
        let pose = pose_from_vectors([t[0], t[1], t[2]].into(), [r[0], r[1], r[2]].into());
        let want = truth.image(file).expect("truth of every image").camera_from_pattern();
        // The library's pose of the same file, to rounding: the CLI adds nothing and loses nothing.
        let img = jointfree_scene::GrayImage::load_png(&dir.join(file)).expect("image loads");
        let lib = jointfree_vision::locate_pattern(&img, &ds.camera, &ds.pattern, &jointfree_vision::VisionParams::default()).expect("the library poses it");
        let (lt, lr) = pose_distance(&pose, &lib.camera_from_pattern);
        assert!(lt < 1e-12 && lr < 1e-12, "{file}: the CLI's pose is {lt:e} m, {lr:e} rad from the library's");
        let (dt, dr) = pose_distance(&pose, &want);
        assert!(dt < 1e-4 && dr < 2e-3, "{file}: {dt} m, {dr} rad from the truth");
        st += dt * dt;
        sr += dr * dr;
        let cov = row["covariance"].as_array().expect("6x6 covariance");
        assert_eq!(cov.len(), 6);
        // The folder's renderer blurred by σ 0.6 px on the pixel grid
        // (vision/tests/blur_efficiency.rs finds it from the pixels): the
        // focus the fit reports.
        let psf = row["psf_sigma_px"].as_f64().unwrap_or_else(|| panic!("{file}: no psf_sigma_px: {}", row["psf_sigma_px"]));
        assert!((psf - 0.6).abs() < 0.05, "{file}: PSF σ {psf} px, the folder's is 0.6");
    }
    let (rt, rr) = ((st / 68.0).sqrt(), (sr / 68.0).sqrt());
    eprintln!("foreign-b via the CLI: {:.4} mm, {:.3} mrad RMS", rt * 1e3, rr * 1e3);
    // The README's plain pipeline: 61 of 68 posed, 0.028 mm and 0.31 mrad
    // RMS; ours within one draw's spread of the folder's formation
    // (tests/common), below it.
    assert!(rt < fb::POSE_T.bound() && rr < fb::POSE_R.bound(), "{rt} m, {rr} rad RMS (tests/common: {} m, {} rad)", fb::POSE_T.bound(), fb::POSE_R.bound());
    assert!(fb::POSE_T.bound() < 0.028e-3 && fb::POSE_R.bound() < 0.31e-3);
}
