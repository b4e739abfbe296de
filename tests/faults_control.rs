//! Faults of the closed loop, end to end through `jointfree servo`: vision
//! lost mid-run, a goal outside the workspace (a leg driven to its limit),
//! a pose past the conditioning threshold, all from rendered pixels through
//! vision (the sensor of every row). Each run must stop the legs, say
//! why (`stopped_because` and its `detail`), keep every true leg length
//! inside the robot's limits and write no NaN. The per-frame CSV log is the
//! witness: after the stop every commanded leg velocity is zero.
//! (The controller's own unit tests, control/src/closed_loop_tests.rs, and
//! the loop's, rig/src/servo_tests.rs, cover the same stops on the API.)
//! Bad input to `servo` (calibration, goal, rig address) is refused before
//! any motion, with a message that names it.

use std::path::Path;
use std::process::Command;

use jointfree_scene::Scenario;
use serde_json::Value;

fn servo(args: &[&str], log: &Path) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree"))
        .arg("servo")
        .args(args)
        .args(["--ideal", "--json", "--log"])
        .arg(log)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("jointfree runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert!(out.status.success(), "jointfree servo {args:?} failed:\n{err}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(!text.contains("NaN") && !text.contains("inf"), "non-finite number in the summary:\n{text}");
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("JSON on stdout ({e}):\n{text}"))
}

/// The CSV log as rows of named fields.
struct Log {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Log {
    fn read(path: &Path) -> Self {
        let text = std::fs::read_to_string(path).expect("CSV log written");
        let mut lines = text.lines();
        let header = lines.next().expect("header").split(',').map(str::to_string).collect();
        let rows = lines.map(|l| l.split(',').map(str::to_string).collect()).collect();
        Self { header, rows }
    }
    fn col(&self, name: &str) -> usize {
        self.header.iter().position(|h| h == name).unwrap_or_else(|| panic!("no column {name} in {:?}", self.header))
    }
    fn num(&self, row: usize, name: &str) -> Option<f64> {
        self.rows[row].get(self.col(name)).and_then(|v| v.parse().ok())
    }
    fn text(&self, row: usize, name: &str) -> &str {
        &self.rows[row][self.col(name)]
    }
    fn q_dot_zero(&self, row: usize) -> bool {
        (0..6).all(|i| self.num(row, &format!("qdot{i}")) == Some(0.0))
    }
}

/// Every true leg length of every frame inside the true limits.
fn assert_legs_within_limits(log: &Log) {
    let lim = Scenario::default_scenario().true_limits();
    for r in 0..log.rows.len() {
        for i in 0..6 {
            let q = log.num(r, &format!("q_true{i}")).expect("true leg length");
            assert!(q.is_finite() && q >= lim.min[i] - 1e-9 && q <= lim.max[i] + 1e-9, "frame {r}: leg {i} at {q} m, limits [{}, {}]", lim.min[i], lim.max[i]);
        }
    }
}

#[test]
fn vision_lost_mid_run_stops_the_legs_and_says_why() {
    // A narrow camera (f = 4000 px) looking off-centre (principal point
    // near the right edge): the goal takes all but a column of dots out of
    // the frame, so vision loses the pattern on the way.
    let s = jointfree_scene::scenario::DEFAULT_SCENARIO.replace("fx = 2200.0", "fx = 4000.0").replace("fy = 2200.0", "fy = 4000.0").replace("cx = 641.3", "cx = 1200.0");
    assert_eq!(s.matches("= 4000.0").count() + s.matches("cx = 1200.0").count(), 3, "the camera edit did not apply");
    let dir = tempfile::tempdir().expect("tempdir");
    let scenario = dir.path().join("narrow.toml");
    std::fs::write(&scenario, s).expect("write scenario");
    let log = dir.path().join("run.csv");
    let v = servo(&["--scenario", scenario.to_str().expect("utf-8"), "--timeout", "3", "--goal-pose=0.05,0.033,1.0,-3.14159,0,0"], &log);
    assert_eq!(v["stopped_because"], "pose_lost", "{v:#}");
    let detail = v["detail"].as_str().expect("detail");
    assert!(detail.contains("no pose in the last") && detail.contains("legs stopped"), "{detail}");
    let lost = v["frames_without_pose"].as_u64().expect("frames_without_pose");
    let frames = v["iterations"].as_u64().expect("iterations");
    assert!(lost >= 3 && lost < frames, "lost {lost} of {frames}: the pattern must be seen first, then lost");
    let log = Log::read(&log);
    let first_lost = (0..log.rows.len()).find(|&r| log.text(r, "status") == "pose_lost").expect("a pose_lost frame");
    assert!(first_lost > 10, "lost at frame {first_lost}: not mid-run");
    // Before the loss every pose vision gave was right (no wrong pose steers the robot).
    for r in 0..first_lost {
        if let (Some(m), Some(t)) = (log.num(r, "meas_tx"), log.num(r, "true_tx")) {
            assert!((m - t).abs() < 1e-4, "frame {r}: measured x {m} vs true {t}");
        }
    }
    // A few frames holding the last command, then the legs stop and stay stopped.
    let holding = (0..first_lost).rev().take_while(|&r| log.text(r, "status") == "holding").count();
    assert!(holding <= 3, "{holding} frames holding");
    for r in first_lost..log.rows.len() {
        assert!(log.q_dot_zero(r), "frame {r}: legs commanded after the loss");
    }
    // Ideal actuators, one frame of latency: the true pose is still two frames after the stop.
    let last = log.rows.len() - 1;
    for name in ["true_tx", "true_ty", "true_tz"] {
        let (a, b) = (log.num(first_lost + 2, name).expect("x"), log.num(last, name).expect("x"));
        assert!((a - b).abs() < 1e-9, "{name} moved from {a} to {b} after the stop");
    }
    assert_legs_within_limits(&log);
}

#[test]
fn a_goal_outside_the_workspace_stops_at_a_leg_limit_and_says_which() {
    let dir = tempfile::tempdir().expect("tempdir");
    // 3 m from the camera: 2 m beyond any leg's reach; and 0.2 m sideways, just past it.
    for goal in ["--goal-pose=0,0,3.0,-3.14159,0,0", "--goal-pose=0.2,0,1.0,-3.14159,0,0"] {
        let log = dir.path().join("run.csv");
        let v = servo(&["--timeout", "4", goal], &log);
        assert_eq!(v["stopped_because"], "leg_limit", "{goal}: {v:#}");
        assert_eq!(v["converged"], false);
        let detail = v["detail"].as_str().expect("detail");
        assert!(detail.starts_with("leg ") && detail.contains("past its limit"), "{detail}");
        let log = Log::read(&log);
        let last = log.rows.len() - 1;
        assert!(log.q_dot_zero(last), "{goal}: legs still commanded at the end");
        assert_eq!(log.text(last, "status"), "rest");
        assert_legs_within_limits(&log);
        // The leg it names sits near the limit it names, on the model.
        let leg: usize = detail[4..].split(' ').next().and_then(|n| n.parse::<usize>().ok()).and_then(|n| n.checked_sub(1)).expect("leg number, from 1");
        let limit: f64 = detail.rsplit("limit ").next().and_then(|t| t.trim_end_matches(" m").parse().ok()).expect("limit");
        let stop = (0..log.rows.len()).find(|&r| log.text(r, "status") == "leg_limit").expect("a leg_limit frame");
        let q = log.num(stop, &format!("q_model{leg}")).expect("model length");
        assert!((q - limit).abs() < 0.01, "{goal}: leg {leg} at {q} m, limit {limit} m");
    }
}

#[test]
fn a_pose_past_the_conditioning_threshold_stops_the_legs() {
    // The default robot has no singularity inside its leg limits (D_inv's
    // condition number stays 11 to 15 there), so the threshold is set on
    // the path: the stop must fire at the first frame that passes it.
    let dir = tempfile::tempdir().expect("tempdir");
    // The same task twice: once to see D_inv's conditioning along the way,
    // once with the threshold halfway between the start's and the worst.
    let goal = "--goal-pose=0.1,0.1,0.95,-3.14159,0,0";
    let log = dir.path().join("free.csv");
    servo(&["--timeout", "3", "--no-limit-stop", goal], &log);
    let free = Log::read(&log);
    let cond: Vec<f64> = (0..free.rows.len()).filter_map(|r| free.num(r, "condition")).collect();
    let (start, worst) = (cond[0], cond.iter().copied().fold(f64::NEG_INFINITY, f64::max));
    assert!(worst > start + 0.5, "conditioning varies too little on this path: {start} to {worst}");
    let threshold = 0.5 * (start + worst);
    let log = dir.path().join("stopped.csv");
    let t = format!("{threshold}");
    let v = servo(&["--timeout", "3", "--no-limit-stop", "--max-condition", &t, goal], &log);
    assert_eq!(v["stopped_because"], "ill_conditioned", "{v:#}");
    assert!(v["detail"].as_str().is_some_and(|d| d.contains("condition number") && d.contains("exceeds")), "{v:#}");
    let log = Log::read(&log);
    let stop = (0..log.rows.len()).find(|&r| log.text(r, "status") == "ill_conditioned").expect("an ill_conditioned frame");
    assert!(stop > 0, "stopped at the start");
    // It stops at the first frame past the threshold, not before.
    assert!(log.num(stop, "condition").expect("condition") > threshold);
    for r in 0..stop {
        assert!(log.num(r, "condition").expect("condition") <= threshold, "frame {r} past the threshold but not stopped");
    }
    for r in stop..log.rows.len() {
        assert!(log.q_dot_zero(r), "frame {r}: legs commanded after the stop");
    }
    assert_legs_within_limits(&log);
}

/// Runs `jointfree servo ARGS`, which must fail; its stderr.
fn servo_refusal(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).arg("servo").args(args).env("RUST_BACKTRACE", "0").output().expect("jointfree runs");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "jointfree servo {args:?} should refuse:\n{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(out.stdout.is_empty(), "nothing on stdout when refused");
    err
}

#[test]
fn bad_calibration_goal_or_rig_is_refused_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("nope.toml");
    let err = servo_refusal(&["--calib", missing.to_str().expect("path")]);
    assert!(err.contains(&format!("Error: reading the calibration {}", missing.display())), "{err}");
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "format = [[[").expect("write");
    let err = servo_refusal(&["--calib", bad.to_str().expect("path")]);
    assert!(err.contains("bad.toml: TOML parse error at line 1, column"), "{err}");
    // A goal image of another size than the camera's.
    let small = dir.path().join("wrongsize.png");
    jointfree_scene::GrayImage::new(1024, 768, 255).save_png(&small).expect("png");
    let err = servo_refusal(&["--goal-image", small.to_str().expect("path")]);
    assert!(err.contains(&format!("Error: no pattern pose in the goal image {}", small.display())), "{err}");
    assert!(err.contains("image is 1024x768 but the camera is 1280x1024"), "{err}");
    let err = servo_refusal(&["--goal-pose", "1,2,nan"]);
    assert!(err.contains("Error: --goal-pose \"1,2,nan\": expected 6 finite comma-separated numbers"), "{err}");
    // No rig listening there (port 1 on the loopback is closed).
    let err = servo_refusal(&["--rig", "127.0.0.1:1"]);
    assert!(err.contains("Error: connecting to the rig at 127.0.0.1:1"), "{err}");
    assert!(err.contains("rig 127.0.0.1:1: cannot open the camera source: Connection refused"), "{err}");
}
