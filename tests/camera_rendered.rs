//! `jointfree camera` on rendered folders with a known, distorted camera
//! (tests/data/realistic_lens.toml: the realistic image effects, blur 0.7
//! px, shot and read noise, vignetting, 8 bits; fx 2200 fy 2201.5 cx 645.3
//! cy 505.8 k1 -0.12 k2 0.08 p1 4e-4 p2 -3e-4 k3 0): estimated from
//! dataset.toml's camera set 5 % off in focal length with zero distortion,
//! against the truth and against OpenCV's calibrateCamera fed the same
//! centroids and SimpleBlobDetector's centres; then `calibrate --camera`
//! with it, against the true camera, and `calibrate --camera estimate`
//! (camera and robot in one problem) against both. And the refusals of bad
//! input.
//! Needs a GPU adapter (lavapipe in CI), as `jointfree dataset` does.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use jointfree_scene::dataset::{CameraCalibration, Dataset};
use jointfree_scene::{Camera, GrayImage, Scenario};
use opencv::core::{Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::prelude::*;

const NAMES: [&str; 9] = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_jointfree"));
    c.env("RUST_BACKTRACE", "0");
    c
}

fn scenario_file(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("jointfree-camera-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// The rough guess: 5 % off in focal length, the image centre, no distortion.
fn guess(truth: &Camera) -> Camera {
    Camera { fx: truth.fx * 1.05, fy: truth.fx * 1.05, cx: truth.width as f64 / 2.0, cy: truth.height as f64 / 2.0, distortion: [0.0; 5], ..*truth }
}

/// Renders `scenario` with image-noise seed `seed` into `dir`, and writes
/// `camera` into its dataset.toml. Returns the scenario's (true) camera.
fn render(scenario: &str, seed: u64, dir: &Path, camera: impl Fn(&Camera) -> Camera) -> Camera {
    let mut s = Scenario::load(&scenario_file(scenario)).expect("scenario");
    s.image.seed = seed;
    let file = dir.with_extension("scenario.toml");
    std::fs::write(&file, s.to_toml_string()).expect("scenario file");
    let out = bin().arg("dataset").arg("--scenario").arg(&file).arg("--out").arg(dir).output().expect("runs");
    assert!(out.status.success(), "dataset: {}", String::from_utf8_lossy(&out.stderr));
    let mut ds = Dataset::load(dir).expect("dataset.toml");
    let truth = ds.camera;
    ds.camera = camera(&truth);
    ds.write().expect("dataset.toml");
    truth
}

fn params(c: &Camera) -> [f64; 9] {
    let [k1, k2, p1, p2, k3] = c.distortion;
    [c.fx, c.fy, c.cx, c.cy, k1, k2, p1, p2, k3]
}

/// The reported σ of [`params`]'s parameters, in its order.
fn sigmas(s: &jointfree_scene::dataset::CameraSigma) -> [f64; 9] {
    let [k1, k2, p1, p2, k3] = s.distortion;
    [s.fx, s.fy, s.cx, s.cy, k1, k2, p1, p2, k3]
}

/// `jointfree calibrate DIR --camera FILE --truth --json`: (A_i, B_i) error RMS, m.
fn calibrate(dir: &Path, camera: &Path) -> (f64, f64) {
    let out = bin().arg("calibrate").arg(dir).arg("--camera").arg(camera).args(["--truth", "--json", "--out"]).arg(dir.join("calib.toml")).output().expect("runs");
    assert!(out.status.success(), "calibrate: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    (v["truth"]["a_error_rms"].as_f64().expect("a"), v["truth"]["b_error_rms"].as_f64().expect("b"))
}

/// OpenCV's calibrateCamera (5 coefficients, from the same guess): the 9
/// parameters and their reported 1σ.
fn opencv_calibrate(views: &[Vec<(usize, nalgebra::Point2<f64>)>], ds: &Dataset, start: &Camera) -> ([f64; 9], [f64; 9]) {
    let obj: Vector<Vector<Point3f>> = views.iter().map(|v| v.iter().map(|(id, _)| Point3f::new(ds.pattern.dots[*id].x as f32, ds.pattern.dots[*id].y as f32, 0.0)).collect()).collect();
    let img: Vector<Vector<Point2f>> = views.iter().map(|v| v.iter().map(|(_, p)| Point2f::new(p.x as f32, p.y as f32)).collect()).collect();
    let mut k = Mat::from_slice_2d(&[[start.fx, 0.0, start.cx], [0.0, start.fy, start.cy], [0.0, 0.0, 1.0]]).expect("K");
    let mut dist = Mat::from_slice(&start.distortion).expect("dist").try_clone().expect("dist");
    let (mut rv, mut tv) = (Vector::<Mat>::new(), Vector::<Mat>::new());
    let (mut sd_in, mut sd_ex, mut per_view) = (Mat::default(), Mat::default(), Mat::default());
    let crit = TermCriteria::new(opencv::core::TermCriteria_COUNT + opencv::core::TermCriteria_EPS, 100, f64::EPSILON).expect("criteria");
    opencv::calib3d::calibrate_camera_extended(
        &obj,
        &img,
        Size::new(start.width as i32, start.height as i32),
        &mut k,
        &mut dist,
        &mut rv,
        &mut tv,
        &mut sd_in,
        &mut sd_ex,
        &mut per_view,
        opencv::calib3d::CALIB_USE_INTRINSIC_GUESS,
        crit,
    )
    .expect("calibrateCamera");
    let at = |m: &Mat, i: usize| *m.at::<f64>(i as i32).expect("value");
    let kk = |r: i32, c: i32| *k.at_2d::<f64>(r, c).expect("K");
    let p = [kk(0, 0), kk(1, 1), kk(0, 2), kk(1, 2), at(&dist, 0), at(&dist, 1), at(&dist, 2), at(&dist, 3), at(&dist, 4)];
    let s: [f64; 9] = std::array::from_fn(|i| at(&sd_in, i));
    (p, s)
}

/// Per image, the dots vision identifies through `camera` (the centroids
/// `jointfree camera`'s second pass fits), and SimpleBlobDetector's
/// keypoints matched to them (nearest within 2 px).
#[allow(clippy::type_complexity)]
fn centroids(ds: &Dataset, camera: &Camera) -> (Vec<Vec<(usize, nalgebra::Point2<f64>)>>, Vec<Vec<(usize, nalgebra::Point2<f64>)>>) {
    let vp = jointfree_vision::VisionParams::default();
    let (mut ours, mut blobs) = (Vec::new(), Vec::new());
    for entry in &ds.images {
        let img = GrayImage::load_png(&ds.image_path(entry)).expect("image");
        let Ok(est) = jointfree_vision::locate_pattern(&img, camera, &ds.pattern, &vp) else { continue };
        if est.dots.len() < 6 {
            continue;
        }
        let kp = jointfree_vision::baseline::baseline_dots(&img, ds.pattern.polarity).expect("blobs");
        let matched: Vec<(usize, nalgebra::Point2<f64>)> = est
            .dots
            .iter()
            .filter_map(|d| kp.iter().map(|k| k.centroid).min_by(|a, b| (a - d.centroid).norm().total_cmp(&(b - d.centroid).norm())).filter(|k| (k - d.centroid).norm() < 2.0).map(|k| (d.id, k)))
            .collect();
        if matched.len() >= 6 {
            blobs.push(matched);
        }
        ours.push(est.dots.iter().map(|d| (d.id, d.centroid)).collect());
    }
    (ours, blobs)
}

/// Over `DRAWS` noise draws of the realistic lens folder: the errors of the
/// estimate in units of its reported σ (RMS over the draws per parameter),
/// the A_i, B_i calibrated with it against those with the true camera, and
/// OpenCV's calibrateCamera on the same centroids and on SimpleBlobDetector
/// centres, from the same guess.
///
/// Mutation: the disc-centroid model replaced by the projected centre in
/// `estimate_intrinsics` (`disc.center` for `disc.centroid`, the model
/// OpenCV's calibrateCamera has) puts fx 4.5 px off (5.1σ; OpenCV 3.5 px)
/// and A_i 49x their error with the true camera: fails the fx bound.
///
/// `JOINTFREE_SEED` picks the 16 draws (run 0 renders with seeds
/// 100-115): over runs 0-2 the A_i ratio is 4.94, 4.49, 4.85 and B_i's
/// 1.026, 1.031, 1.035; their bounds are the mean + 4 sd of a 16-draw
/// ratio, bootstrapped from the 48 draws (~5 min a run).
#[test]
fn camera_from_rendered_images_within_its_sigma_and_beside_opencv() {
    const DRAWS: u64 = 16;
    // Which 16 draws (`JOINTFREE_SEED`): run 0 renders with seeds 100-115.
    let run: u64 = jointfree_figures::noise_draw();
    let mut z2 = [0.0; 9];
    // The reported σ of fx, squared, over the draws: what an honest σ
    // bounds fx's error RMS by.
    let mut fx_sigma2 = 0.0;
    let (mut ocv_z2, mut blob_z2) = ([0.0; 9], [0.0; 9]);
    let (mut e2, mut ocv_e2, mut blob_e2) = ([0.0; 9], [0.0; 9], [0.0; 9]);
    let (mut a_est, mut a_true, mut b_est, mut b_true) = (0.0, 0.0, 0.0, 0.0);
    let (mut a_joint, mut b_joint, mut joint_fx, mut joint_z2) = (0.0, 0.0, 0.0, 0.0);
    let mut per_draw = Vec::new();
    for seed in 0..DRAWS {
        let dir = temp(&format!("lens-{seed}"));
        let truth = render("realistic_lens.toml", 100 + run * DRAWS + seed, &dir, guess);
        let out_file = dir.join("camera.toml");
        let out = bin().arg("camera").arg(&dir).arg("--json").arg("--out").arg(&out_file).output().expect("runs");
        assert!(out.status.success(), "camera: {}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON document");
        let c = CameraCalibration::load(&out_file).expect("camera.toml in the contract");
        let s = c.sigma.expect("camera_sigma");
        let sigma = sigmas(&s);
        let (got, want) = (params(&c.camera), params(&truth));
        assert_eq!(v["camera"]["fx"].as_f64(), Some(c.camera.fx), "the JSON says what camera.toml says");
        assert_eq!(v["images_used"].as_u64(), Some(64));
        let z: Vec<f64> = (0..9).map(|k| (got[k] - want[k]) / sigma[k]).collect();
        fx_sigma2 += sigma[0] * sigma[0] / DRAWS as f64;
        for k in 0..9 {
            z2[k] += z[k] * z[k] / DRAWS as f64;
            e2[k] += (got[k] - want[k]).powi(2) / DRAWS as f64;
        }
        per_draw.push(format!("{:+.2}/{:+.2}/{:+.2}", z[0], z[2], z[4]));
        // OpenCV from the same guess, on the same centroids and on blobs.
        let ds = Dataset::load(&dir).expect("dataset");
        let (ours, blobs) = centroids(&ds, &c.camera);
        for (set, zz, ee) in [(&ours, &mut ocv_z2, &mut ocv_e2), (&blobs, &mut blob_z2, &mut blob_e2)] {
            let (p, sd) = opencv_calibrate(set, &ds, &guess(&truth));
            for k in 0..9 {
                zz[k] += ((p[k] - want[k]) / sd[k]).powi(2) / DRAWS as f64;
                ee[k] += (p[k] - want[k]).powi(2) / DRAWS as f64;
            }
        }
        // Calibration with the estimated camera and with the true one.
        let true_file = dir.join("true_camera.toml");
        CameraCalibration { camera: truth, sigma: None, extra: toml::Table::new() }.write(&true_file).expect("true camera");
        let (ea, eb) = calibrate(&dir, &out_file);
        let (ta, tb) = calibrate(&dir, &true_file);
        println!("draw {}: A_i {ea:e} m with the estimated camera, {ta:e} with the true one; B_i {eb:e}, {tb:e}", run * DRAWS + seed);
        // Camera and robot in one problem, from the same guess.
        let out = bin().arg("calibrate").arg(&dir).args(["--camera", "estimate", "--truth", "--json", "--out"]).arg(dir.join("joint.toml")).output().expect("runs");
        assert!(out.status.success(), "calibrate --camera estimate: {}", String::from_utf8_lossy(&out.stderr));
        let j: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
        let (ja, jb) = (j["truth"]["a_error_rms"].as_f64().expect("a"), j["truth"]["b_error_rms"].as_f64().expect("b"));
        a_joint += ja * ja / DRAWS as f64;
        b_joint += jb * jb / DRAWS as f64;
        let jfx = j["estimated_camera"]["fx"].as_f64().expect("fx") - truth.fx;
        joint_fx += jfx * jfx / DRAWS as f64;
        joint_z2 += (jfx / j["estimated_camera_sigma"]["fx"].as_f64().expect("σ")).powi(2) / DRAWS as f64;
        a_est += ea * ea / DRAWS as f64;
        b_est += eb * eb / DRAWS as f64;
        a_true += ta * ta / DRAWS as f64;
        b_true += tb * tb / DRAWS as f64;
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_file(dir.with_extension("scenario.toml"));
    }
    let rms = |a: [f64; 9]| a.map(f64::sqrt);
    let (z, oz, bz) = (rms(z2), rms(ocv_z2), rms(blob_z2));
    let (e, oe, be) = (rms(e2), rms(ocv_e2), rms(blob_e2));
    for k in 0..9 {
        println!("{:3}: error RMS {:.3e} ({:.2}σ) | OpenCV same centroids {:.3e} ({:.2}σ) | OpenCV blobs {:.3e} ({:.2}σ)", NAMES[k], e[k], z[k], oe[k], oz[k], be[k], bz[k]);
    }
    let (ra, rb) = ((a_est / a_true).sqrt(), (b_est / b_true).sqrt());
    println!("calibrated with the estimated camera: A_i {:.4} mm vs {:.4} with the true camera ({ra:.2}x), B_i {:.4} vs {:.4} ({rb:.2}x); z fx/cx/k1 per draw {per_draw:?}", a_est.sqrt() * 1e3, a_true.sqrt() * 1e3, b_est.sqrt() * 1e3, b_true.sqrt() * 1e3);
    let (rja, rjb) = ((a_joint / a_true).sqrt(), (b_joint / b_true).sqrt());
    println!(
        "camera and robot together (--camera estimate): A_i {:.4} mm ({rja:.2}x the true camera's, {:.2}x the two steps'), B_i {:.4} mm ({rjb:.2}x, {:.2}x); fx error RMS {:.3} px ({:.2}σ)",
        a_joint.sqrt() * 1e3,
        (a_joint / a_est).sqrt(),
        b_joint.sqrt() * 1e3,
        (b_joint / b_est).sqrt(),
        joint_fx.sqrt(),
        joint_z2.sqrt()
    );
    // Measured before these bounds (6 draws): A_i 0.107 mm, 3.26x the true
    // camera's and 0.74x the two steps'; B_i 1.01x and 0.97x; fx 0.121 px
    // (1.09σ) against the two steps' 0.208 px. Over 16 draws: A_i 0.126 mm,
    // 3.66x the true camera's, 0.75x the two steps'; fx 0.104 px (0.95σ).
    jointfree_figures::figure!("accuracy.camera.joint_a_vs_two_step", (a_joint / a_est).sqrt())
        .what(format!("camera and robot calibrated together (`calibrate --camera estimate`): A_i error / that of the camera first, then the robot, RMS over {DRAWS} draws"))
        .unit("x")
        .digits(2)
        .at_most(1.0, "the joint fit beats the two steps (the issue's claim, measured)")
        .note(format!("A_i {:.4} mm, {rja:.2}x the true camera's; B_i {:.4} mm ({rjb:.2}x the true camera's, {:.2}x the two steps'); fx error {:.3} px ({:.2}σ)", a_joint.sqrt() * 1e3, b_joint.sqrt() * 1e3, (b_joint / b_est).sqrt(), joint_fx.sqrt(), joint_z2.sqrt()))
        .check();
    jointfree_figures::figure!("accuracy.camera.joint_fx_sigma_ratio", joint_z2.sqrt())
        .what(format!("the same, fx error / its reported σ, RMS over {DRAWS} draws"))
        .unit("x")
        .digits(2)
        .at_most(1.57, "the 99.9th percentile of an honest σ's RMS z over 16 draws (1.57)")
        .goal_at_most(1.5)
        .check();
    // Honest σ give an RMS z over 16 draws distributed as sqrt(χ²₁₆/16):
    // its 99.9th percentile is 1.57; the goal is 1.5. Measured over the
    // first 6 draws: fx 1.07 fy 1.05 cx 0.63 cy 1.14 k1 1.53 k2 1.54 p1
    // 0.86 p2 0.56 k3 1.62, k1-k3 past the goal; over 16 draws (before this
    // bound was set): fx 1.02 fy 1.01 cx 0.95 cy 1.28 k1 1.01 k2 1.02 p1
    // 1.23 p2 0.86 k3 1.07: the 6-draw excess was the draws' spread (k1 k2
    // k3 are strongly correlated: one excess, not three).
    let why = "the 99.9th percentile of an honest σ's RMS z over 16 draws (1.57)";
    for k in 0..9 {
        jointfree_figures::figure!(format!("accuracy.camera.{}_sigma_ratio", NAMES[k]), z[k])
            .what(format!("`jointfree camera`, realistic lens, from a guess 5 % off with no distortion: {} error / its reported σ, RMS over {DRAWS} draws", NAMES[k]))
            .unit("x")
            .digits(2)
            .at_most(1.57, why)
            .goal_at_most(1.5)
            .baseline("OpenCV calibrateCamera on the same centroids", oz[k])
            .note(format!("error RMS {:.3e}; OpenCV same centroids {:.3e}, SimpleBlobDetector centres {:.3e} ({:.2}σ)", e[k], oe[k], be[k], bz[k]))
            .check();
    }
    // Measured 0.21 px against OpenCV's 3.5 px on the same centroids; held
    // where honest σ put it: the RMS of the reported σ times the 99.9th
    // percentile of an honest σ's RMS z over 16 draws.
    let fx_bound = 1.57 * fx_sigma2.sqrt();
    assert!(e[0] < 0.1 * oe[0], "fx error RMS {:.3} px, not under a tenth of OpenCV's on the same centroids ({:.3})", e[0], oe[0]);
    jointfree_figures::figure!("accuracy.camera.fx_error_px", e[0])
        .what(format!("`jointfree camera`, realistic lens: fx error RMS over {DRAWS} draws (true fx 2200 px)"))
        .unit("px")
        .digits(3)
        .at_most(fx_bound, format!("1.57 x the reported σ's RMS ({:.3} px): an honest σ's 99.9th percentile over 16 draws", fx_sigma2.sqrt()))
        .baseline("OpenCV calibrateCamera on the same centroids", oe[0])
        .note(format!("OpenCV on SimpleBlobDetector centres {:.3} px; cx {:.3} px vs OpenCV {:.3} / {:.3}", be[0], e[2], oe[2], be[2]))
        .check();
    jointfree_figures::figure!("accuracy.camera.calib_b_ratio", rb)
        .what(format!("joint-free B_i error with the estimated camera / with the true camera, RMS over {DRAWS} draws"))
        .unit("x")
        .digits(2)
        .at_most(1.104, "the mean + 4 sd of a 16-draw ratio (1.030 ± 0.018 over 48 draws, JOINTFREE_SEED=0..2, bootstrapped)")
        .goal_at_most(1.1)
        .check();
    // A_i lie in the camera frame about 1 m away: the focal length's own
    // uncertainty (σ 0.19 px, 9e-5 of fx) moves their depth by about 0.1 mm,
    // three times the calibration's own error: the goal is missed here.
    jointfree_figures::figure!("accuracy.camera.calib_a_ratio", ra)
        .what(format!("joint-free A_i error with the estimated camera / with the true camera, RMS over {DRAWS} draws"))
        .unit("x")
        .digits(2)
        .at_most(6.53, "the mean + 4 sd of a 16-draw ratio (4.75 ± 0.45 over 48 draws, JOINTFREE_SEED=0..2, bootstrapped); the goal (1.1) is missed: the camera's focal uncertainty moves A_i's depth")
        .goal_at_most(1.1)
        .note(format!("A_i {:.4} mm with the estimated camera, {:.4} mm with the true one", a_est.sqrt() * 1e3, a_true.sqrt() * 1e3))
        .check();
}

fn run_camera(dir: &Path, out_file: &Path, extra: &[&str]) -> std::process::Output {
    bin().arg("camera").arg(dir).args(extra).arg("--out").arg(out_file).output().expect("runs")
}

/// Bad input: each refusal names its cause, and nothing is written.
/// Mutations: the degeneracy check removed from `estimate_intrinsics`, the
/// flat folder's fit is refused as not converged, not for its tilt: fails;
/// the images refused through a far-off guess counted as usable views
/// (`views` keeping poses with fewer than 6 dots) makes the refusal a
/// "view holds 4 dots" one: fails.
#[test]
fn bad_input_is_refused_naming_the_cause() {
    let missing = bin().args(["camera", "/nonexistent/folder"]).output().expect("runs");
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/folder: no such folder"), "{}", String::from_utf8_lossy(&missing.stderr));

    let dir = temp("bad");
    let truth = render("realistic_lens.toml", 1, &dir, guess);
    let out_file = dir.join("camera.toml");
    // A guess 2x off in focal length: identification refuses every image.
    let mut ds = Dataset::load(&dir).expect("dataset");
    ds.camera = Camera { fx: truth.fx * 0.5, fy: truth.fy * 0.5, ..guess(&truth) };
    ds.write().expect("write");
    let out = run_camera(&dir, &out_file, &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    // (Refused as too few images posed, or as not converging on the few.)
    assert!(!out.status.success() && err.contains("too far off") && err.contains("fx 1100.0") && err.contains("nothing written"), "{err}");
    assert!(!out_file.exists());
    // An unreadable image is left out, named, and the rest calibrate.
    ds.camera = guess(&truth);
    ds.write().expect("write");
    std::fs::write(ds.image_path(&ds.images[3]), b"not a png").expect("corrupt");
    let out = run_camera(&dir, &out_file, &["--json", "--fix-k3"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["images_used"].as_u64(), Some(63));
    assert_eq!(v["fixed"][0].as_str(), Some("k3"));
    assert_eq!(v["camera_sigma"]["distortion"][4].as_f64(), Some(0.0));
    let left = &v["images_left_out"][0];
    assert_eq!(left["file"].as_str(), Some(ds.images[3].file.as_str()));
    assert!(left["reason"].as_str().is_some_and(|r| r.contains("cannot load image")), "{left}");
    let c = CameraCalibration::load(&out_file).expect("camera.toml");
    assert!((c.camera.fx - truth.fx).abs() < 2.0, "{}", c.camera.fx);
    // calibrate --camera: a camera of another size, or a missing file, is refused.
    let other = dir.join("other.toml");
    CameraCalibration { camera: Camera { width: 640, ..c.camera }, sigma: None, extra: toml::Table::new() }.write(&other).expect("write");
    for (file, says) in [(other.clone(), "640x1024"), (dir.join("none.toml"), "none.toml")] {
        let out = bin().arg("calibrate").arg(&dir).arg("--camera").arg(&file).arg("--out").arg(dir.join("calib.toml")).output().expect("runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(says), "{err}");
        assert!(!dir.join("calib.toml").exists());
    }
    // Too few images: 5 listed.
    std::fs::remove_file(&out_file).expect("rm");
    ds.images.truncate(5);
    ds.write().expect("write");
    let out = run_camera(&dir, &out_file, &["--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json refusal");
    assert!(!out.status.success());
    assert!(v["error"].as_str().is_some_and(|e| e.contains("the data set lists 5") && e.contains("at least 8")), "{v}");
    assert!(!out_file.exists());
    let _ = std::fs::remove_dir_all(&dir);

    // Too little tilt: a 3 mm stroke tilts the pattern by under 0.7°.
    let dir = temp("flat");
    render("realistic_lens_flat.toml", 1, &dir, guess);
    let out = run_camera(&dir, &out_file, &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("condition number") && err.contains("too little tilt") && err.contains("fx"), "{err}");
    assert!(!dir.join("camera.toml").exists() && !out_file.exists());
    // The same refusal through `calibrate --camera estimate`, and no calib.toml.
    let calib = dir.join("calib.toml");
    let out = bin().arg("calibrate").arg(&dir).args(["--camera", "estimate", "--json", "--out"]).arg(&calib).output().expect("runs");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json refusal");
    assert!(!out.status.success() && v["error"].as_str().is_some_and(|e| e.contains("too little tilt")), "{v}");
    assert!(!calib.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// foreign-b, from another renderer and another camera (fx 1150 fy 1149 cx
/// 515.2 cy 380.7 k1 0.04 k2 -0.01, its dataset.toml's, taken as the
/// truth): from that camera 5 % off in focal length with no distortion.
#[test]
fn foreign_b_camera_from_its_own_images() {
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/foreign-b");
    let dir = temp("foreign-b");
    let mut ds = Dataset::load(&shared).expect("foreign-b");
    let truth = ds.camera;
    ds.root = dir.clone();
    ds.camera = Camera { fx: truth.fx * 1.05, fy: truth.fx * 1.05, distortion: [0.0; 5], ..truth };
    ds.write().expect("dataset.toml");
    std::os::unix::fs::symlink(shared.join("images"), dir.join("images")).expect("images link");
    let out_file = dir.join("camera.toml");
    let out = run_camera(&dir, &out_file, &["--json", "--fix-k3"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let c = CameraCalibration::load(&out_file).expect("camera.toml");
    let s = c.sigma.expect("sigma");
    let sigma = sigmas(&s);
    let (got, want) = (params(&c.camera), params(&truth));
    let z: Vec<f64> = (0..8).map(|k| (got[k] - want[k]) / sigma[k]).collect();
    for k in 0..9 {
        println!("foreign-b {:3}: {:.6} ± {:.6} vs {:.6}", NAMES[k], got[k], sigma[k], want[k]);
    }
    let zmax = z.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    println!("foreign-b: largest |error|/σ {zmax:.2} over fx..p2 (k3 held)");
    // One folder, one draw. Measured: fx -0.014 px (0.10σ), fy -0.018 px
    // (0.13σ), cx -0.26 px (3.2σ), cy -0.02 px, k1 0.7σ, p2 2.8σ: the focal
    // lengths hold; cx and p2 (which trades with it) do not hold their σ on
    // this folder: its 6 x 6 samples a pixel bias them (redrawn with the
    // exact area they hold it: the test below).
    for k in [0, 1] {
        assert!(z[k].abs() < 1.5, "foreign-b {}: {:.2}σ", NAMES[k], z[k]);
    }
    // The principal point: cx within its formation's spread (the folder
    // is one draw of it: its 6 x 6 samples bias cx, tests/common), cy
    // within 4σ (it holds its σ on the redrawn folders).
    let cx_bound = common::foreign_b::CX_6X6.bound();
    assert!((got[2] - want[2]).abs() <= cx_bound, "foreign-b cx: {:.3} px off, beyond the redrawn folders' {cx_bound:.3}", got[2] - want[2]);
    assert!(z[3].abs() < 4.0, "foreign-b cy: {:.2}σ", z[3]);
    jointfree_figures::figure!("accuracy.camera.foreign_b.fx_sigma_ratio", z[0].abs())
        .what("`jointfree camera` on foreign-b (another renderer and camera), from its camera 5 % off with no distortion, k3 held: |fx error| / σ")
        .unit("x")
        .digits(2)
        .at_most(1.5, "the goal itself (one folder, one draw)")
        .note(format!("fx {:+.3} px, fy {:+.3} px ({:.2}σ), cx {:+.3} px ({:.1}σ), cy {:+.3} px ({:.1}σ)", got[0] - want[0], got[1] - want[1], z[1], got[2] - want[2], z[2], got[3] - want[3], z[3]))
        .check();
    jointfree_figures::figure!("accuracy.camera.foreign_b.cx_error_px", (got[2] - want[2]).abs())
        .what("the same, |cx error| (its σ is 0.08 px: the goal of 1.5σ is missed on this folder, whose 6 x 6 samples a pixel bias cx: −0.20 px over redraws)")
        .unit("px")
        .digits(3)
        .at_most(cx_bound, "one draw: the redrawn folders' mean + 4 sd")
        .goal_at_most(1.5 * sigma[2])
        .check();
    let _ = std::fs::remove_dir_all(&dir);
}

/// `jointfree camera` on foreign-b redrawn from its truth (noise draw
/// `draw`, `samples` x `samples` point samples a pixel), from the same
/// guess as [`foreign_b_camera_from_its_own_images`]: (estimate − truth,
/// σ) of each of [`NAMES`].
fn foreign_b_camera_redrawn(draw: u64, samples: usize) -> ([f64; 9], [f64; 9]) {
    use rayon::prelude::*;
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/foreign-b");
    let dir = temp(&format!("foreign-b-redrawn-{draw}-{samples}"));
    let mut ds = Dataset::load(&shared).expect("foreign-b");
    let truth = jointfree_scene::dataset::Truth::load(&shared).expect("truth.toml");
    let camera = ds.camera;
    ds.images.par_iter().enumerate().for_each(|(k, entry)| {
        let pose = truth.image(&entry.file).expect("truth of every image").camera_from_pattern();
        let path = dir.join(&entry.file);
        std::fs::create_dir_all(path.parent().expect("in a folder")).expect("images folder");
        common::foreign_b::redrawn_image(&ds, &pose, k, draw, samples).save_png(&path).expect("png");
    });
    ds.root = dir.clone();
    ds.camera = Camera { fx: camera.fx * 1.05, fy: camera.fx * 1.05, distortion: [0.0; 5], ..camera };
    ds.write().expect("dataset.toml");
    let out_file = dir.join("camera.toml");
    let out = run_camera(&dir, &out_file, &["--json", "--fix-k3"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let c = CameraCalibration::load(&out_file).expect("camera.toml");
    let s = c.sigma.expect("sigma");
    let (got, want) = (params(&c.camera), params(&camera));
    let _ = std::fs::remove_dir_all(&dir);
    (std::array::from_fn(|k| got[k] - want[k]), sigmas(&s))
}

/// foreign-b's formation redrawn from its truth (tests/common: the same
/// images as tests/foreign_b.rs's redrawn folders), `jointfree camera` on
/// each from the same guess as [`foreign_b_camera_from_its_own_images`]:
/// [`CAMERA_REDRAWS`] folders drawn with the exact pixel area and as many
/// with foreign-b's 6 x 6 samples (`JOINTFREE_SEED` picks which). With the
/// exact area the camera holds its σ: fx, fy, cx, cy each within the
/// 99.9th percentile of an honest σ's RMS z over the draws, and so do
/// k1, k2, p1, p2 (k3 held). With the 6 x 6
/// samples cx comes out biased, as on the folder itself: the bias is the
/// sampling's, not the pipeline's (the means differ by more than 4 sd of
/// their difference). Measured over 32 draws of each (`JOINTFREE_SEED=0..3`):
/// RMS z fx 1.08, fy 1.08, cx 1.02, cy 0.96, k1 0.96, k2 0.89, p1 1.06,
/// p2 1.04 with the exact area,
/// cx −0.015 ± 0.049 px; with the 6 x 6 samples cx −0.195 ± 0.047 px (RMS
/// z 2.36, p2 1.79), tests/common's `CX_6X6`. ~100 s.
#[test]
fn foreign_b_camera_redrawn_from_its_truth_holds_its_sigma_with_the_exact_pixel_area() {
    let run: u64 = jointfree_figures::noise_draw();
    let k = CAMERA_REDRAWS as f64;
    let mut z2 = [0.0f64; 8];
    let (mut cx_exact, mut cx_6x6) = (Vec::new(), Vec::new());
    for d in 0..CAMERA_REDRAWS {
        let draw = run * CAMERA_REDRAWS + d;
        let (e, s) = foreign_b_camera_redrawn(draw, 16);
        let (e6, s6) = foreign_b_camera_redrawn(draw, common::foreign_b::SAMPLES);
        println!("redrawn folder {draw}: exact area {}; 6 x 6 {}", describe(&e, &s), describe(&e6, &s6));
        for (z, (e, s)) in z2.iter_mut().zip(e.iter().zip(&s)) {
            *z += (e / s).powi(2) / k;
        }
        cx_exact.push(e[2]);
        cx_6x6.push(e6[2]);
    }
    let z = z2.map(f64::sqrt);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let sd = |v: &[f64]| (v.iter().map(|x| (x - mean(v)).powi(2)).sum::<f64>() / (v.len() as f64 - 1.0)).sqrt();
    println!("exact area: RMS z fx {:.2} fy {:.2} cx {:.2} cy {:.2}; cx {:+.3} ± {:.3} px; 6 x 6: cx {:+.3} ± {:.3} px", z[0], z[1], z[2], z[3], mean(&cx_exact), sd(&cx_exact), mean(&cx_6x6), sd(&cx_6x6));
    let limit = CHI2_999_8_RMS;
    for (name, z) in NAMES.iter().zip(z) {
        assert!(z <= limit, "exact area: {name}'s RMS z over {CAMERA_REDRAWS} draws {z:.2}, above {limit:.2}");
    }
    // The 6 x 6 bias: the two means apart by more than 4 sd of their difference.
    let gap = mean(&cx_exact) - mean(&cx_6x6);
    let sd_gap = ((sd(&cx_exact).powi(2) + sd(&cx_6x6).powi(2)) / k).sqrt();
    assert!(gap > 4.0 * sd_gap, "cx: exact {:+.3} px, 6 x 6 {:+.3} px, 4 sd of the difference {:.3}", mean(&cx_exact), mean(&cx_6x6), 4.0 * sd_gap);
    jointfree_figures::figure!("accuracy.camera.foreign_b_redrawn.cx_sigma_ratio", z[2])
        .what(format!("`jointfree camera` on foreign-b's formation redrawn with the exact pixel area: |cx error| / σ, RMS over {CAMERA_REDRAWS} draws"))
        .unit("x")
        .digits(2)
        .at_most(limit, "the 99.9th percentile of an honest σ's RMS z over 8 draws")
        .goal_at_most(1.5)
        .note(format!("fx {:.2}, fy {:.2}, cy {:.2}; cx {:+.3} ± {:.3} px", z[0], z[1], z[3], mean(&cx_exact), sd(&cx_exact)))
        .check();
    jointfree_figures::figure!("accuracy.camera.foreign_b_redrawn.cx_bias_6x6", mean(&cx_6x6))
        .what(format!("the same redrawn with foreign-b's 6 x 6 samples a pixel: cx error, mean of {CAMERA_REDRAWS} draws"))
        .unit("px")
        .digits(3)
        .at_most(mean(&cx_exact) - 4.0 * sd_gap, "below the exact area's mean by 4 sd of the difference")
        .note(format!("sd {:.3} px over the draws; the folder's own: −0.264 px", sd(&cx_6x6)))
        .check();
}

/// Draws of each formation a run of
/// `foreign_b_camera_redrawn_from_its_truth_holds_its_sigma_with_the_exact_pixel_area`.
const CAMERA_REDRAWS: u64 = 8;
/// sqrt(χ²₈(0.999) / 8): the 99.9th percentile of an honest σ's RMS z over 8 draws.
const CHI2_999_8_RMS: f64 = 1.807;

/// (estimate − truth) / σ of fx..p2, for the log.
fn describe(e: &[f64; 9], s: &[f64; 9]) -> String {
    (0..8).map(|k| format!("{} {:+.4} ({:+.2}σ)", NAMES[k], e[k], e[k] / s[k])).collect::<Vec<_>>().join(", ")
}
