//! The Delta robot servoed from rendered pixels (#18): `jointfree servo
//! --scenario delta` renders the nacelle's pattern each frame (lavapipe
//! here), vision tracks it, the controller drives the three arms of the
//! simulated Delta through its D_inv, translation only. No adapter: these
//! tests fail, loudly. Each case runs over three draws of the image noise
//! (the scenario's `[image] seed`).

use std::path::{Path, PathBuf};
use std::process::Command;

use jointfree_scene::delta::DELTA_SCENARIO;
use serde_json::Value;

const SEEDS: [u64; 3] = [1, 2, 3];

/// The built-in Delta scenario with image-noise seed `seed`, as a file in `dir`.
fn scenario_with_seed(dir: &Path, seed: u64) -> PathBuf {
    let text = DELTA_SCENARIO.replace("\nseed = 1\n", &format!("\nseed = {seed}\n"));
    assert!(seed == 1 || text != DELTA_SCENARIO, "the image seed line must be in the built-in scenario");
    let path = dir.join(format!("delta-{seed}.toml"));
    std::fs::write(&path, text).expect("scenario written");
    path
}

/// Runs `jointfree servo` with `args` and its CSV log; the JSON summary and
/// the (time, true ‖ᵐt_m*‖) of every controlled frame.
fn servo(dir: &Path, args: &[&str]) -> (Value, Vec<(f64, f64)>) {
    let log = dir.join("log.csv");
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).arg("servo").args(args).arg("--log").arg(&log).arg("--json").output().expect("jointfree runs");
    assert!(out.status.success(), "jointfree servo {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("JSON on stdout ({e}):\n{}", String::from_utf8_lossy(&out.stdout)));
    let text = std::fs::read_to_string(&log).expect("log");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"));
    let (ct, ce, cs) = (col("time_s"), col("t_err_true_m"), col("status"));
    let errors = lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|c| c[cs] != "rest")
        .map(|c| (c[ct].parse().expect("time"), c[ce].parse().expect("true error")))
        .collect();
    (v, errors)
}

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for k in path {
        x = &x[*k];
    }
    x.as_f64().unwrap_or_else(|| panic!("{path:?} is not a number in {v}"))
}

/// Least-squares slope of ln y against t.
fn log_slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    let mt = points.iter().map(|p| p.0).sum::<f64>() / n;
    let ml = points.iter().map(|p| p.1.ln()).sum::<f64>() / n;
    let num: f64 = points.iter().map(|p| (p.0 - mt) * (p.1.ln() - ml)).sum();
    let den: f64 = points.iter().map(|p| (p.0 - mt).powi(2)).sum();
    num / den
}

/// Ideal drives, λ = 3, the CAD model: from 47.4 mm the measured and true
/// errors decay at rate λ (with the loop's frame of latency and zero-order
/// hold at 100 Hz: −ln z / T = 3.1447, z the dominant root of
/// z² − z + λT) and the run converges within the goal's 0.05 mm.
/// Mutation: two frames of command latency in the Delta's rig
/// (`CommandDelay::new(2)`, rig/src/sim.rs) fits a rate of 3.257 against 3.145
/// (bound 1 %): fails. (Declaring the Delta's task `Task::Full` is not
/// caught here, the goal facing the nacelle's own orientation; control's
/// delta_tests turn the goal and catch it.)
#[test]
fn the_delta_servos_from_rendered_pixels_with_ideal_drives() {
    let dir = tempfile::tempdir().expect("tmp");
    let (mut worst_final, mut rates) = (0.0f64, Vec::new());
    let period: f64 = 0.01;
    let a = 3.0 * period;
    let expected = -((1.0 + (1.0 - 4.0 * a).sqrt()) / 2.0).ln() / period;
    for seed in SEEDS {
        let scenario = scenario_with_seed(dir.path(), seed);
        let (v, errors) = servo(dir.path(), &["--scenario", scenario.to_str().expect("utf-8"), "--ideal", "--gain", "3"]);
        assert_eq!(v["mechanism"], "delta");
        assert_eq!(v["stopped_because"], "converged", "seed {seed}: {v:#}");
        let ti = num(&v, &["initial_true", "translation_error"]);
        assert!((ti - 0.047434).abs() < 1e-5, "initial {ti}");
        let tf = num(&v, &["final_true", "translation_error"]);
        // The nacelle never turns: its true orientation error stays zero.
        assert!(num(&v, &["final_true", "rotation_error"]) < 1e-12);
        let fit: Vec<(f64, f64)> = errors.iter().copied().filter(|&(t, e)| t > period && (1e-3..0.04).contains(&e)).collect();
        assert!(fit.len() > 50, "{} frames to fit", fit.len());
        let rate = -log_slope(&fit);
        println!("Delta from pixels, seed {seed}: final true {:.4} mm after {} frames, decay rate {rate:.4} (expected {expected:.4})", tf * 1e3, v["iterations"]);
        worst_final = worst_final.max(tf);
        rates.push(rate);
    }
    jointfree_figures::figure!("accuracy.servo.delta.ideal.final_true", worst_final * 1e3)
        .what("Delta robot from rendered pixels, ideal drives, λ = 3, CAD model: true final ‖ᵐt_m*‖, worst of 3 image-noise draws")
        .unit("mm")
        .digits(4)
        .at_most(0.05, "the issue's goal, 0.05 mm")
        .goal_at_most(0.05)
        .check();
    let (lo, hi) = rates.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), r| (l.min(*r), h.max(*r)));
    // The CAD model's D_inv is off by its 1.5e-3 relative gain error
    // (calib/src/delta.rs), vision's noise is negligible at these errors:
    // 1 % covers both.
    for (rate, name) in [(lo, "min"), (hi, "max")] {
        jointfree_figures::figure!(format!("accuracy.servo.delta.decay_rate.{name}"), rate)
            .what(format!("Delta robot from rendered pixels, ideal drives: fitted decay rate of the true ‖ᵐt_m*‖ at λ = 3 (100 Hz, one frame of latency), {name} of 3 draws"))
            .unit("1/s")
            .digits(4)
            .at_least(expected * 0.99, format!("{expected:.4} expected, within 1 %"))
            .at_most(expected * 1.01, format!("{expected:.4} expected, within 1 %"))
            .check();
    }
}

/// The scenario's drives (lag 20 ms, dead band 8e-4 rad/s, backlash 8e-5
/// rad) under the adaptive gain: the dead band stalls the arms near the
/// goal, and the adaptive gain's high gain there brings them within the
/// goal's 0.05 mm first. (λ = 3 alone stalls at 0.12 mm: the README says so.)
/// Mutation: the dead band doubled in the scenario (friction_speed 0.0016)
/// ends 0.061-0.07 mm off: fails.
#[test]
fn the_delta_with_its_scenario_drives_reaches_the_goal_under_the_adaptive_gain() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut worst = 0.0f64;
    for seed in SEEDS {
        let scenario = scenario_with_seed(dir.path(), seed);
        let (v, _) = servo(dir.path(), &["--scenario", scenario.to_str().expect("utf-8"), "--gain", "adaptive"]);
        let why = v["stopped_because"].as_str().expect("reason");
        // The dead band may leave the arms short of the 20 µm tolerance:
        // the run then ends stalled or at the timeout, not by a safety stop.
        assert!(["converged", "stalled", "timeout"].contains(&why), "seed {seed}: {v:#}");
        assert_eq!(num(&v, &["frames_without_pose"]), 0.0, "{v:#}");
        let tf = num(&v, &["final_true", "translation_error"]);
        println!("Delta from pixels, scenario drives, adaptive gain, seed {seed}: final true {:.4} mm ({why} after {:.2} s)", tf * 1e3, num(&v, &["simulated_s"]));
        worst = worst.max(tf);
    }
    jointfree_figures::figure!("accuracy.servo.delta.adaptive.final_true", worst * 1e3)
        .what("Delta robot from rendered pixels, the scenario's drives, adaptive gain, CAD model: true final ‖ᵐt_m*‖, worst of 3 image-noise draws")
        .unit("mm")
        .digits(4)
        .at_most(0.05, "the issue's goal, 0.05 mm")
        .goal_at_most(0.05)
        .check();
}

/// What the Delta's path does not do is refused by name, not ignored.
#[test]
fn options_the_delta_does_not_have_are_refused_by_name() {
    for (args, flag) in [(&["--monitor"][..], "--monitor"), (&["--rig", "127.0.0.1:1"][..], "--rig"), (&["--bench", "10"][..], "--bench")] {
        let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).args(["servo", "--scenario", "delta", "--sensor", "truth"]).args(args).output().expect("runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(flag) && err.contains("Delta"), "{args:?}: {err}");
    }
    // A hexapod's calibration is not a Delta's.
    let dir = tempfile::tempdir().expect("tmp");
    let calib = dir.path().join("calib.toml");
    std::fs::write(&calib, "format = \"jointfree-calib/1\"\nmethod = \"joint-free\"\nconfiguration = \"eye-to-hand\"\n").expect("write");
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).args(["servo", "--scenario", "delta", "--sensor", "truth", "--calib"]).arg(&calib).output().expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("calib.toml") && err.contains("mechanism"), "{err}");
}

/// The whole story on the command line: `dataset --scenario delta`, then
/// `calibrate` on that folder from its pixels (with its `cad.toml`), then
/// `servo --calib` from rendered pixels, ideal drives at λ = 3 and the
/// scenario's drives under the adaptive gain.
/// Mutation: `servo` reading the calibration's arms in the wrong order
/// (`legs.reverse()` after `DeltaCalibrationFile::load`) puts arm 1's
/// model on arm 3: the ideal run does not converge: fails.
#[test]
fn a_delta_calibrated_from_its_own_pixels_servos_to_its_goal() {
    let dir = tempfile::tempdir().expect("tmp");
    let set = dir.path().join("set");
    let calib = dir.path().join("calib.toml");
    let run = |args: &[&std::ffi::OsStr]| {
        let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).args(args).output().expect("jointfree runs");
        assert!(out.status.success(), "jointfree {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
        out
    };
    run(&["dataset".as_ref(), "--scenario".as_ref(), "delta".as_ref(), "--out".as_ref(), set.as_os_str()]);
    let out = run(&["calibrate".as_ref(), set.as_os_str(), "--out".as_ref(), calib.as_os_str(), "--json".as_ref()]);
    assert!(!out.stdout.is_empty());
    let c = jointfree_scene::delta::DeltaCalibrationFile::load(&calib).expect("a Delta calibration");
    assert_eq!(c.method, "joint-free");
    let calib_arg = calib.to_str().expect("utf-8");
    let mut worst = 0.0f64;
    for (args, name) in [(&["--ideal", "--gain", "3"][..], "ideal drives, λ = 3"), (&["--gain", "adaptive"][..], "scenario drives, adaptive gain")] {
        let mut all = vec!["--scenario", "delta", "--calib", calib_arg];
        all.extend_from_slice(args);
        let (v, _) = servo(dir.path(), &all);
        assert!(v["model"].as_str().expect("model").starts_with("calibrated"), "{v:#}");
        let why = v["stopped_because"].as_str().expect("reason");
        assert!(["converged", "stalled", "timeout"].contains(&why), "{name}: {v:#}");
        if args.contains(&"--ideal") {
            assert_eq!(why, "converged", "{v:#}");
        }
        let tf = num(&v, &["final_true", "translation_error"]);
        println!("Delta with its pixel-calibrated model, {name}: final true {:.4} mm ({why} after {:.2} s)", tf * 1e3, num(&v, &["simulated_s"]));
        worst = worst.max(tf);
    }
    jointfree_figures::figure!("accuracy.servo.delta.calibrated.final_true", worst * 1e3)
        .what("Delta robot: dataset → calibrate from its pixels → servo --calib from rendered pixels, true final ‖ᵐt_m*‖, worst of ideal drives at λ = 3 and the scenario's drives under the adaptive gain")
        .unit("mm")
        .digits(4)
        .at_most(0.05, "the issue's goal, 0.05 mm")
        .goal_at_most(0.05)
        .check();
}
