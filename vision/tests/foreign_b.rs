//! Every image of `shared/data/foreign-b` (another program's folder: bright
//! dots, a larger marker, distortion, viewed from -z, 1024x768) is posed,
//! closer to its truth than the plain pipeline its README quotes
//! (0.028 mm and 0.31 mrad RMS, 61 of 68 images posed).

use std::path::PathBuf;

use jointfree_kinematics::se3::pose_distance;
use jointfree_scene::dataset::{Dataset, Truth};
use jointfree_scene::GrayImage;
use jointfree_vision::{locate_pattern, VisionParams};
// The folder's figures' spread over its formation redrawn from its truth,
// which tests/foreign_b.rs at the workspace's root measures and holds.
#[path = "../../tests/common/mod.rs"]
mod workspace_common;
use workspace_common::foreign_b as fb;

fn folder() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/foreign-b")
}

#[test]
fn every_foreign_b_image_is_posed_closer_than_the_plain_pipeline() {
    let dir = folder();
    let ds = Dataset::load(&dir).unwrap_or_else(|e| panic!("foreign-b must be readable at {}: {e}", dir.display()));
    let truth = Truth::load(&dir).expect("truth.toml");
    assert_eq!(ds.images.len(), 68);
    let params = VisionParams::default();
    let (mut st, mut sr, mut n) = (0.0, 0.0, 0usize);
    let (mut max_t, mut max_r) = (0.0f64, 0.0f64);
    let mut failures = Vec::new();
    for entry in &ds.images {
        let img = GrayImage::load_png(&ds.image_path(entry)).expect("image");
        let t = truth.image(&entry.file).expect("truth entry").camera_from_pattern();
        match locate_pattern(&img, &ds.camera, &ds.pattern, &params) {
            Ok(est) => {
                let (dt, dr) = pose_distance(&est.camera_from_pattern, &t);
                st += dt * dt;
                sr += dr * dr;
                max_t = max_t.max(dt);
                max_r = max_r.max(dr);
                n += 1;
                assert_eq!(est.dots_identified, 16, "{}: {} of 16 dots identified", entry.file, est.dots_identified);
            }
            Err(e) => failures.push(format!("{}: {e}", entry.file)),
        }
    }
    let (rt, rr) = ((st / n.max(1) as f64).sqrt(), (sr / n.max(1) as f64).sqrt());
    eprintln!("foreign-b: {n} of 68 posed; pose error RMS {:.4} mm, {:.4} mrad (max {:.4} mm, {:.4} mrad); plain pipeline 0.028 mm, 0.31 mrad", rt * 1e3, rr * 1e3, max_t * 1e3, max_r * 1e3);
    assert!(failures.is_empty(), "not posed: {failures:#?}");
    // The folder is one draw of its image formation: its figures within
    // that formation's spread over draws (tests/common at the workspace's
    // root: the mean + 4 sd of one draw); the plain pipeline gives 0.028 mm,
    // 0.31 mrad. (Before the blurred-edge fit: 0.01066 mm, 0.1978 mrad.)
    jointfree_figures::figure!("accuracy.vision.foreign_b.translation", rt * 1e3)
        .what(format!("foreign-b (another program's folder): pose error, {n} of 68 images posed"))
        .unit("mm RMS")
        .digits(5)
        .at_most(fb::POSE_T.bound() * 1e3, "one draw: the redrawn folders' mean + 4 sd")
        .note("plain pipeline (SimpleBlobDetector + solvePnP) 0.028 mm")
        .check();
    jointfree_figures::figure!("accuracy.vision.foreign_b.rotation", rr * 1e3)
        .what("foreign-b: pose error, rotation")
        .unit("mrad RMS")
        .digits(4)
        .at_most(fb::POSE_R.bound() * 1e3, "one draw: the redrawn folders' mean + 4 sd")
        .note("plain pipeline 0.31 mrad")
        .check();
}
