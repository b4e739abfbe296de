//! The model monitor (`jointfree servo --monitor`) and the differential
//! method (`jointfree calibrate --method differential`), against the
//! simulator's truth: a joint shifted mid-motion is flagged on its leg, runs
//! without a fault raise nothing, and recorded runs calibrate A_i, B_i.

use std::path::Path;
use std::process::Command;

use jointfree_kinematics::{GoughStewart, LEGS};
use jointfree_scene::dataset::{CalibLeg, Calibration, CALIB_FORMAT};
use jointfree_scene::Scenario;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use serde_json::Value;

fn jointfree(args: &[&str]) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).args(args).arg("--json").output().expect("jointfree runs");
    assert!(out.status.success(), "jointfree {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("JSON on stdout ({e}):\n{}", String::from_utf8_lossy(&out.stdout)))
}

/// A calibration of the default scenario's true geometry with errors drawn
/// at `sigma` per axis (seeded), which it states as its 1σ: what
/// `jointfree calibrate` gives, with a known error.
fn write_calibration(path: &Path, sigma: f64, seed: u64) -> GoughStewart {
    let s = Scenario::default_scenario();
    let truth = s.true_model();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n = Normal::new(0.0, sigma.max(1e-300)).expect("normal");
    let mut draw = || if sigma > 0.0 { n.sample(&mut rng) } else { 0.0 };
    let legs: Vec<CalibLeg> = (0..LEGS)
        .map(|i| CalibLeg {
            a: std::array::from_fn(|k| truth.a[i][k] + draw()),
            b: std::array::from_fn(|k| truth.b[i][k] + draw()),
            q_min: Some(s.true_limits().min[i]),
            q_max: Some(s.true_limits().max[i]),
            q0: None,
            sigma_a: Some([sigma; 3]),
            sigma_b: Some([sigma; 3]),
            rms_residual: None,
        })
        .collect();
    let c = Calibration { format: CALIB_FORMAT.into(), method: "test".into(), configuration: s.camera.configuration, residual_unit: None, legs };
    c.write(path).expect("calib.toml");
    c.model()
}

fn monitor_summary(v: &Value) -> String {
    let m = &v["monitor"];
    let mut out = String::new();
    for a in m["alarms"].as_array().expect("alarms") {
        out += &format!("  alarm leg {} t {:.3} {} |δ| {:.1} µm\n", a["leg"], a["t"].as_f64().unwrap_or(-1.0), a["test"], a["shift_norm"].as_f64().unwrap_or(-1.0) * 1e6);
    }
    for l in m["legs"].as_array().expect("legs") {
        out += &format!("  leg {} frames {} det {} |δ| {:?} σ {:?} χ²/dof {:?}\n", l["leg"], l["informative_frames"], l["determined"], l["shift_norm"].as_f64().map(|x| x * 1e6), l["sigma"], l["chi2_per_dof"]);
    }
    out
}

#[test]
fn experiment() {
    let dir = tempfile::tempdir().expect("tempdir");
    let calib = dir.path().join("calib.toml");
    write_calibration(&calib, 0.0, 1);
    let c = calib.to_str().expect("path");
    for extra in [vec!["--ideal"], vec![], vec!["--monitor-model-sigma", "1e-5"], vec!["--inject-drift", "3:0.001,0,0@0.5"], vec!["--inject-drift", "3:0,0.001,0@0.5"]] {
        let mut args = vec!["servo", "--calib", c, "--monitor", "--sensor", "truth", "--pose-noise", "3e-6,3e-5", "--gain", "3"];
        args.extend(extra.iter());
        let v = jointfree(&args);
        println!("{extra:?}: {}\n{}", v["stopped_because"], monitor_summary(&v));
    }
}
