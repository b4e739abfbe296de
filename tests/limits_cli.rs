//! `jointfree limits --json`: the 64 joint-limit poses it prints put every
//! leg of the CAD model at the limit the configuration names.

use std::process::Command;

use jointfree_kinematics::se3::pose_from_vectors;
use jointfree_scene::Scenario;

#[test]
fn limit_poses_from_the_cli_put_each_leg_at_its_limit() {
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).args(["limits", "--json"]).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let s = Scenario::default_scenario();
    let model = s.nominal_model();
    let lim = s.nominal_limits();
    let poses = v["poses"].as_array().expect("poses");
    assert_eq!(poses.len(), 64);
    assert_eq!(v["unreachable"], 0);
    for p in poses {
        let k = p["index"].as_u64().expect("index") as usize;
        let t: Vec<f64> = serde_json::from_value(p["translation"].clone()).expect("translation");
        let r: Vec<f64> = serde_json::from_value(p["rotation"].clone()).expect("rotation");
        let camera_from_pattern = pose_from_vectors([t[0], t[1], t[2]].into(), [r[0], r[1], r[2]].into());
        // Eye-to-hand: fixed_from_mobile is camera_from_pattern.
        let q = model.leg_lengths(&camera_from_pattern);
        for i in 0..6 {
            let want = if k >> i & 1 == 1 { lim.max[i] } else { lim.min[i] };
            assert!((q[i] - want).abs() < 1e-9, "configuration {k} leg {i}: {} vs {want}", q[i]);
            assert_eq!(p["legs"][i], if k >> i & 1 == 1 { "max" } else { "min" });
        }
    }
}

#[test]
fn a_bad_scenario_file_is_named_in_the_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, jointfree_scene::scenario::DEFAULT_SCENARIO.replace("fy = 2200.0", "fy = 0.0")).expect("write");
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree"))
        .args(["limits", "--scenario"])
        .arg(&path)
        .output()
        .expect("runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml") && err.contains("camera.fy"), "{err}");
}
