//! End to end, from rendered pixels to leg velocities: `jointfree servo`
//! renders each frame (lavapipe here), vision tracks the pattern, the PBVS
//! law drives the simulated robot. No adapter: these tests fail, loudly.

use std::process::Command;

use jointfree_kinematics::se3::{pose_distance, pose_from_vectors};
use jointfree_render::{PatternLook, Renderer};
use jointfree_scene::Scenario;
use serde_json::Value;

fn servo(args: &[&str]) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).arg("servo").args(args).arg("--json").output().expect("jointfree runs");
    assert!(out.status.success(), "jointfree servo {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("JSON on stdout ({e}):\n{}", String::from_utf8_lossy(&out.stdout)))
}

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for k in path {
        x = &x[*k];
    }
    x.as_f64().unwrap_or_else(|| panic!("{path:?} is not a number in {v}"))
}

fn pose(v: &Value) -> nalgebra::Isometry3<f64> {
    let t: Vec<f64> = serde_json::from_value(v["translation"].clone()).expect("translation");
    let r: Vec<f64> = serde_json::from_value(v["rotation"].clone()).expect("rotation");
    pose_from_vectors([t[0], t[1], t[2]].into(), [r[0], r[1], r[2]].into())
}

/// Mutation: vision's centroids half a pixel off in x (`cx + mx + 0.5`,
/// centroid.rs) measures the start at 0.09398 m for the true 0.09420 (bound
/// 1e-4 m): fails. (Dropping the perspective-bias correction passes: final
/// 0.0112 mm, the goal pose faces the camera.)
#[test]
fn servo_from_rendered_pixels_reaches_the_table_1_goal() {
    // λ = 8, ideal actuators, the CAD model: from 94.2 mm / 0.312 rad.
    let v = servo(&["--gain", "8", "--ideal"]);
    assert_eq!(v["sensor"], "vision");
    assert_eq!(v["stopped_because"], "converged", "{v:#}");
    assert_eq!(v["converged"], true);
    // Vision may reject a frame now and then (its reprojection gate), not more.
    let lost = num(&v, &["frames_without_pose"]);
    assert!(lost <= 0.05 * num(&v, &["iterations"]), "vision lost the pattern in {lost} frames: {v:#}");
    let (ti, ri) = (num(&v, &["initial_true", "translation_error"]), num(&v, &["initial_true", "rotation_error"]));
    assert!((ti - 0.0942).abs() < 1e-4 && (ri - 0.312).abs() < 1e-3, "initial {ti} m {ri} rad");
    // Vision's own measure of the start agrees with the truth to vision's accuracy.
    let (tm, rm) = (num(&v, &["initial", "translation_error"]), num(&v, &["initial", "rotation_error"]));
    assert!((tm - ti).abs() < 1e-4 && (rm - ri).abs() < 1e-3, "measured initial {tm} m {rm} rad");
    let (tf, rf) = (num(&v, &["final_true", "translation_error"]), num(&v, &["final_true", "rotation_error"]));
    println!("from pixels, λ = 8: final true {:.4} mm, {:.4} mrad after {} frames", tf * 1e3, rf * 1e3, v["iterations"]);
    assert!(tf <= 0.05e-3 && rf <= 0.2e-3, "final true error {tf} m, {rf} rad (goal 0.05 mm, 0.2 mrad)");
    // The JSON keys of formats.md are all there.
    for k in ["gain", "converged", "iterations", "simulated_s", "initial", "final_measured", "final_true", "stopped_because"] {
        assert!(!v[k].is_null(), "missing {k}");
    }
    assert_eq!(v["gain"], "8");
}

/// Mutation: the goal image read but the scenario's goal servoed to
/// (src/cli/servo.rs) ends 22.9 mm, 58.3 mrad from the shown pose (bound
/// 0.1 mm, 0.5 mrad): fails. (Vision biases cancel here by design: the goal
/// image posed without the bias correction still passes, 0.0132 mm; so does
/// a half-pixel centroid shift.)
#[test]
fn teach_by_showing_servos_to_the_pose_seen_in_a_goal_image() {
    // The goal image: the pattern rendered at a pose 2 cm and 0.05 rad
    // from the scenario's goal; the loop servos to what vision sees in it.
    let s = Scenario::default_scenario();
    let (goal, _) = s.servo_poses();
    let shown = goal * pose_from_vectors([0.02, -0.01, 0.005].into(), [0.0, 0.03, 0.05].into());
    let mut r = Renderer::new(&s.camera_model()).expect("a wgpu adapter (lavapipe) for rendering");
    let frame = r.render_pattern(&PatternLook::from_scenario(&s), &s.camera_from_pattern(&shown), &s.image, 999_999).expect("rendered");
    let dir = tempfile::tempdir().expect("temp dir");
    let png = dir.path().join("goal.png");
    frame.image.save_png(&png).expect("goal image written");
    let png = png.to_str().expect("utf-8 path");
    let v = servo(&["--gain", "8", "--ideal", "--goal-image", png]);
    assert_eq!(v["stopped_because"], "converged", "{v:#}");
    assert!(v["goal"].as_str().is_some_and(|g| g.starts_with("image")));
    // The true goal is unknown to the command, so its final_true is null;
    // the true final pose is printed: it is where the goal image was taken,
    // to vision's accuracy in the goal image and in the last frames.
    assert!(v["final_true"].is_null());
    let end = pose(&v["final_pose_true"]);
    let (dt, dr) = pose_distance(&end, &s.camera_from_pattern(&shown));
    println!("teach by showing: {:.4} mm, {:.4} mrad from the shown pose", dt * 1e3, dr * 1e3);
    assert!(dt < 0.1e-3 && dr < 0.5e-3, "{dt} m, {dr} rad from the shown pose");
}

/// Mutation: vision's centroids half a pixel off in x (centroid.rs) ends
/// 0.0560 mm from the goal (bound 0.05 mm): fails.
#[test]
fn eye_in_hand_servo_from_rendered_pixels() {
    // The same law with the camera on the platform looking down at a pattern
    // on the base (eq. 17): fixed = pattern, mobile = camera.
    let mut s = Scenario::default_scenario();
    s.name = "eye-in-hand".into();
    s.camera.configuration = jointfree_scene::Configuration::EyeInHand;
    s.camera.mount = jointfree_scene::scenario::PoseSpec { translation: [0.0, 0.0, -0.02], rotation: [std::f64::consts::PI, 0.0, 0.0] };
    s.pattern.mount = jointfree_scene::scenario::PoseSpec { translation: [0.0; 3], rotation: [0.0; 3] };
    // Table 1's error seen from the camera would pass the leg stops: a smaller one.
    s.servo.initial_error = jointfree_scene::scenario::PoseSpec { translation: [0.03, 0.01, -0.01], rotation: [0.02, 0.0, 0.1] };
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("eye_in_hand.toml");
    std::fs::write(&file, s.to_toml_string()).expect("scenario written");
    let v = servo(&["--scenario", file.to_str().expect("utf-8 path"), "--gain", "8", "--ideal"]);
    assert_eq!(v["stopped_because"], "converged", "{v:#}");
    let (tf, rf) = (num(&v, &["final_true", "translation_error"]), num(&v, &["final_true", "rotation_error"]));
    println!("eye-in-hand from pixels: final true {:.4} mm, {:.4} mrad", tf * 1e3, rf * 1e3);
    assert!(tf <= 0.05e-3 && rf <= 0.2e-3, "final true error {tf} m, {rf} rad");
    // The printed poses are camera_from_pattern: the camera 0.3 m above the pattern.
    let end = pose(&v["final_pose_true"]);
    assert!((end.translation.vector.z - 0.30).abs() < 0.03, "{end}");
}

/// The demo's Table 1 with the joint-free calibration, from rendered pixels
/// all the way: `jointfree dataset`, `jointfree calibrate` (eq. 30, no joint
/// readings), then `jointfree servo --calib` with ideal actuators at each
/// gain. The final error is one noise draw of vision at the goal: PBVS
/// stops where the measured pose is the goal, whatever the model (the
/// model shapes the path there), so it is as noisy as one pose. Over 8
/// draws (`JOINTFREE_SEED=0..7`: the data set's and the loop's image noise)
/// at λ = 3: 0.0039-0.0156 mm (mean 0.0086, sd 0.0041) and 0.024-0.090
/// mrad (mean 0.050, sd 0.022); λ = 8: 0.0007-0.0123 mm (0.0053, 0.0042),
/// 0.034-0.099 mrad (0.053, 0.020); adaptive: 0.0037-0.0112 mm (0.0076,
/// 0.0027), 0.015-0.113 mrad (0.060, 0.032): the bounds are each mean + 4
/// sd ([`TABLE1`]), under the goal of 0.05 mm / 0.2 mrad; the paper's is
/// 1.7 mm / 8 mrad at λ = 3. It fails where the loop does not converge on
/// the calibration or vision's noise at the goal grows about threefold.
/// (Until stop 29 the bound was one draw's
/// figure plus 2 %, as if the run were deterministic: any change to vision
/// at the 1e-4 px level moved the figures by up to 2.7x, and the servo with
/// the CAD model instead of the calibration passed or failed it by chance.)
#[test]
fn table_1_with_the_joint_free_calibration_from_rendered_images() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).args(args).output().expect("jointfree runs");
        assert!(out.status.success(), "jointfree {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
        out.stdout
    };
    let ds = dir.path().join("ds");
    let calib = dir.path().join("calib.toml");
    // The noise draw: the default scenario's at K = 0, another image-noise
    // stream (data set and loop) otherwise; the robot is the same.
    let draw: u64 = jointfree_figures::noise_draw();
    let draw_file = dir.path().join("draw.toml");
    let draw_path = (draw > 0).then(|| {
        let mut s = Scenario::default_scenario();
        s.image.seed += 10_000 * draw;
        std::fs::write(&draw_file, s.to_toml_string()).expect("scenario written");
        draw_file.to_str().expect("utf-8 path")
    });
    let scenario: Vec<&str> = draw_path.map(|p| vec!["--scenario", p]).unwrap_or_default();
    let (ds_s, calib_s) = (ds.to_str().expect("path"), calib.to_str().expect("path"));
    run(&[&["dataset", "--out", ds_s][..], &scenario].concat());
    run(&["calibrate", ds_s, "--out", calib_s]);
    let mut figures = Vec::new();
    for (gain, t, r) in TABLE1 {
        let v: Value = serde_json::from_slice(&run(&[&["servo", "--calib", calib_s, "--gain", gain, "--ideal", "--json"][..], &scenario].concat())).expect("JSON");
        assert_eq!(v["stopped_because"], "converged", "λ = {gain}: {v:#}");
        assert!(v["model"].as_str().is_some_and(|m| m.starts_with("calibrated (joint-free")), "{}", v["model"]);
        let (tf, rf) = (num(&v, &["final_true", "translation_error"]), num(&v, &["final_true", "rotation_error"]));
        println!("joint-free calibration, λ = {gain}: final true {:.5} mm, {:.5} mrad", tf * 1e3, rf * 1e3);
        let why = "mean + 4 sd over 8 noise draws";
        figures.push(
            jointfree_figures::figure!(format!("accuracy.servo.table1.{gain}.translation"), tf * 1e3)
                .what(format!("Table 1 from rendered pixels (default scenario) with the joint-free calibration, ideal actuators, λ = {gain}: true final error"))
                .unit("mm")
                .digits(4)
                .at_most(t * 1e3, why)
                .goal_at_most(0.05)
                .note(format!("paper: {} mm", match gain { "3" => "1.7", "8" => "0.6", _ => "0.7" })),
        );
        figures.push(
            jointfree_figures::figure!(format!("accuracy.servo.table1.{gain}.rotation"), rf * 1e3)
                .what(format!("the same, λ = {gain}: true final rotation error"))
                .unit("mrad")
                .digits(4)
                .at_most(r * 1e3, why)
                .goal_at_most(0.2)
                .note(format!("paper: {} mrad", match gain { "3" => "8", "8" => "3", _ => "4" })),
        );
    }
    jointfree_figures::check_all(figures);
}

/// Table 1's bounds (gain, final translation m, rotation rad): each mean +
/// 4 sd over 8 noise draws (see the test).
const TABLE1: [(&str, f64, f64); 3] = [("3", 0.0252e-3, 0.138e-3), ("8", 0.0221e-3, 0.134e-3), ("adaptive", 0.0183e-3, 0.188e-3)];
