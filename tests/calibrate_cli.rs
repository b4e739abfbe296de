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
