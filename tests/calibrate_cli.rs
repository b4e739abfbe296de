//! `jointfree calibrate`: the shared foreign-b folder through the binary,
//! the --json summary of formats.md, calib.toml written in the contract,
//! the --truth comparison, and clear errors on bad input.

use std::path::PathBuf;
use std::process::Command;

use jointfree_scene::dataset::{Calibration, Truth};

fn folder() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/foreign-b")
}

#[test]
fn calibrate_writes_the_contract_and_the_json_summary() {
    let dir = std::env::temp_dir().join(format!("jointfree-calibrate-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let out_file = dir.join("calib.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree"))
        .args(["calibrate"])
        .arg(folder())
        .args(["--json", "--truth", "--out"])
        .arg(&out_file)
        .output()
        .expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON document on stdout");
    assert_eq!(v["method"], "joint-free");
    assert_eq!(v["images_used"], 64);
    assert_eq!(v["images_rejected"].as_array().map(Vec::len), Some(0));
    let legs = v["legs"].as_array().expect("legs");
    assert_eq!(legs.len(), 6);
    for key in ["solve_ms", "total_ms"] {
        assert!(v[key].as_f64().is_some_and(|x| x > 0.0), "{key}");
    }
    // calib.toml follows the contract and says what the JSON says.
    let c = Calibration::load(&out_file).expect("calib.toml loads");
    assert_eq!(c.method, "joint-free");
    let truth = Truth::load(&folder()).expect("truth");
    let mut sq = 0.0;
    for (i, (l, j)) in c.legs.iter().zip(legs).enumerate() {
        let a: Vec<f64> = serde_json::from_value(j["a"].clone()).expect("a");
        // Same numbers (to the last digit or so: TOML and JSON print floats differently).
        assert!(a.iter().zip(&l.a).all(|(x, y)| (x - y).abs() <= 1e-15), "leg {i}: {a:?} vs {:?}", l.a);
        for k in ["sigma_a", "sigma_b", "rms_residual"] {
            assert!(!j[k].is_null(), "leg {i}: {k}");
        }
        sq += (nalgebra::Vector3::from(l.a) - nalgebra::Vector3::from(truth.legs[i].a)).norm_squared();
    }
    // --truth reports the same error as computed here from the file.
    let rms = (sq / 6.0).sqrt();
    let reported = v["truth"]["a_error_rms"].as_f64().expect("truth figures");
    assert!((rms - reported).abs() < 1e-12, "{rms} vs {reported}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_is_named() {
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).args(["calibrate", "/nonexistent/folder"]).output().expect("runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/folder"), "{err}");
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).args(["calibrate"]).arg(folder()).args(["--method", "magic"]).output().expect("runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("magic") && err.contains("joint-free"), "{err}");
}

/// Hides two opposite corner dots of foreign-b's 4x4 grid, the marker one
/// of them, under plate-coloured patches with the plate's noise: the dots
/// left are symmetric under a half turn, and nothing in the pixels tells
/// the patch from the plate, so vision alone cannot tell the two matches
/// apart.
fn hide_corners(img: &mut jointfree_scene::GrayImage, ds: &jointfree_scene::dataset::Dataset, camera_from_pattern: &nalgebra::Isometry3<f64>, seed: u64) {
    let mut state = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    let mut uniform = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    for id in [3usize, 12] {
        let d = ds.pattern.dots[id];
        let centre = camera_from_pattern * nalgebra::Point3::new(d.x, d.y, 0.0);
        let c = ds.camera.project(&centre).expect("the corner dot is in front of the camera");
        let px_per_m = ds.camera.fx / centre.z;
        // The marker is 10 mm, the spacing 35 mm: a 16 mm patch covers the
        // dot, a ring at 18-24 mm sees only plate.
        let (patch, ring_in, ring_out) = (0.016 * px_per_m + 2.0, 0.018 * px_per_m + 2.0, 0.024 * px_per_m);
        let (w, h) = (img.width as i64, img.height as i64);
        let mut ring = Vec::new();
        let reach = ring_out.ceil() as i64;
        let (cx, cy) = (c.x.round() as i64, c.y.round() as i64);
        for y in (cy - reach).max(0)..=(cy + reach).min(h - 1) {
            for x in (cx - reach).max(0)..=(cx + reach).min(w - 1) {
                let r = ((x as f64 - c.x).powi(2) + (y as f64 - c.y).powi(2)).sqrt();
                if r >= ring_in && r <= ring_out {
                    ring.push(img.data[(y * w + x) as usize] as f64);
                }
            }
        }
        assert!(ring.len() > 100, "the corner dot is well inside the image");
        let mean = ring.iter().sum::<f64>() / ring.len() as f64;
        let sd = (ring.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / ring.len() as f64).sqrt();
        for y in (cy - reach).max(0)..=(cy + reach).min(h - 1) {
            for x in (cx - reach).max(0)..=(cx + reach).min(w - 1) {
                let r = ((x as f64 - c.x).powi(2) + (y as f64 - c.y).powi(2)).sqrt();
                if r <= patch {
                    // A normal deviate from 12 uniforms, at the ring's spread.
                    let n: f64 = (0..12).map(|_| uniform()).sum::<f64>() - 6.0;
                    img.data[(y * w + x) as usize] = (mean + sd * n).round().clamp(0.0, img.max_value as f64) as u16;
                }
            }
        }
    }
}

fn calibrate_json(dir: &std::path::Path, extra: &[&std::ffi::OsStr]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree"))
        .arg("calibrate")
        .arg(dir)
        .args(["--json", "--truth", "--out"])
        .arg(dir.join("calib.toml"))
        .args(extra)
        .output()
        .expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("one JSON document on stdout")
}

#[test]
fn the_cad_model_poses_limit_images_that_vision_alone_refuses() {
    use jointfree_scene::dataset::{CalibLeg, Dataset, CALIB_FORMAT};
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path();
    std::fs::create_dir_all(dir.join("images")).expect("images folder");
    for f in ["dataset.toml", "truth.toml"] {
        std::fs::copy(folder().join(f), dir.join(f)).expect("copy");
    }
    for e in std::fs::read_dir(folder().join("images")).expect("images") {
        let p = e.expect("entry").path();
        std::fs::copy(&p, dir.join("images").join(p.file_name().expect("name"))).expect("copy image");
    }
    let ds = Dataset::load(dir).expect("data set");
    let truth = Truth::load(dir).expect("truth");
    let hidden = ["images/limits_05.png", "images/limits_17.png", "images/limits_33.png", "images/limits_50.png"];
    for (k, file) in hidden.iter().enumerate() {
        let path = dir.join(file);
        let mut img = jointfree_scene::GrayImage::load_png(&path).expect("image");
        let t = truth.image(file).expect("truth for the image");
        hide_corners(&mut img, &ds, &t.camera_from_pattern(), k as u64 + 1);
        img.save_png(&path).expect("write the occluded image");
    }
    // A CAD model: the true geometry off by up to 1 mm, its stops by 0.3 mm.
    let legs = truth
        .legs
        .iter()
        .enumerate()
        .map(|(i, l)| {
            let s = if i % 2 == 0 { 1.0 } else { -1.0 };
            let off = |k: usize| s * 1e-3 * [0.8, -0.5, 0.6][k] * if k == i % 3 { 1.0 } else { 0.5 };
            CalibLeg {
                a: std::array::from_fn(|k| l.a[k] + off(k)),
                b: std::array::from_fn(|k| l.b[k] - off(2 - k)),
                q_min: Some(l.q_min + s * 3e-4),
                q_max: Some(l.q_max - s * 3e-4),
                q0: None,
                sigma_a: None,
                sigma_b: None,
                rms_residual: None,
            }
        })
        .collect();
    let cad = Calibration { format: CALIB_FORMAT.into(), method: "cad".into(), configuration: ds.configuration, residual_unit: None, legs };
    let cad_path = dir.join("cad.toml");
    cad.write(&cad_path).expect("write the CAD model");

    // Vision alone: the four are refused as ambiguous, the rest posed.
    let plain = calibrate_json(dir, &[]);
    let rejected: Vec<(String, String)> = plain["images_rejected"]
        .as_array()
        .expect("images_rejected")
        .iter()
        .map(|r| (r["file"].as_str().unwrap_or("").to_string(), r["reason"].as_str().unwrap_or("").to_string()))
        .collect();
    let mut files: Vec<&str> = rejected.iter().map(|r| r.0.as_str()).collect();
    files.sort();
    assert_eq!(files, hidden, "{rejected:?}");
    // The README quotes this refusal word for word.
    let why = "no pose: identification is ambiguous: 2 matches of the pattern fit the 14 dots equally well (is the marker hidden?)";
    assert!(rejected.iter().all(|r| r.1 == why), "{rejected:?}");
    assert_eq!(plain["images_posed_with_model"], 0);

    // With the model: each posed, and right (a match off by a dot spacing
    // would put the pose 35 mm off and the RMS over 4 mm).
    let with = calibrate_json(dir, &["--nominal".as_ref(), cad_path.as_os_str()]);
    assert_eq!(with["images_posed_with_model"], hidden.len(), "{with}");
    assert_eq!(with["images_rejected"].as_array().map(Vec::len), Some(0), "{with}");
    assert_eq!(with["images_used"], plain["images_used"].as_u64().expect("images_used") + hidden.len() as u64);
    let pose_rms = with["truth"]["pose_translation_error_rms"].as_f64().expect("truth figures");
    let plain_rms = plain["truth"]["pose_translation_error_rms"].as_f64().expect("truth figures");
    eprintln!("{} images posed with the CAD model; pose error RMS {:.4} mm over {} images (vision alone: {:.4} mm over {})", hidden.len(), pose_rms * 1e3, with["images_used"], plain_rms * 1e3, plain["images_used"]);
    assert!(pose_rms < 1.5 * plain_rms, "pose error RMS {:.4} mm with the model, {:.4} mm without", pose_rms * 1e3, plain_rms * 1e3);
    let outliers = with["outliers"].as_array().map(Vec::len).unwrap_or(0);
    assert_eq!(outliers, plain["outliers"].as_array().map(Vec::len).unwrap_or(0), "{with}");
}
