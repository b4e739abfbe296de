//! The model monitor (`jointfree servo --monitor`) and the differential
//! method (`jointfree calibrate --method differential`), end to end against
//! the simulator's truth: a platform joint shifted mid-motion is flagged on
//! its leg from rendered pixels, 100 runs without a fault raise nothing, and
//! recorded servo runs calibrate A_i, B_i.

use std::path::Path;
use std::process::Command;

use jointfree_calib::synth::{limit_observations, SynthSpec};
use jointfree_calib::{calibrate, CalibParams};
use jointfree_kinematics::{GoughStewart, Vector3, LEGS};
use jointfree_scene::dataset::{CalibLeg, Calibration, CALIB_FORMAT};
use jointfree_scene::Scenario;
use nalgebra::{Matrix3, SymmetricEigen};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use serde_json::Value;

/// The stated 1σ of the calibrations the runs use (what `jointfree
/// calibrate` reports on the default scenario is 10-20 µm).
const CALIB_SIGMA: f64 = 1e-5;
/// The truth sensor's noise, per axis: about vision's on the default scenario.
const POSE_NOISE: &str = "3e-6,3e-5";

fn jointfree(args: &[&str]) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).args(args).arg("--json").output().expect("jointfree runs");
    assert!(out.status.success(), "jointfree {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("JSON on stdout ({e}):\n{}", String::from_utf8_lossy(&out.stdout)))
}

/// A calibration of `s`'s true geometry with errors drawn at `sigma` per
/// axis (seeded), which it states as its 1σ: what `jointfree calibrate`
/// gives, with a known error.
fn write_calibration(s: &Scenario, path: &Path, sigma: f64, seed: u64) -> GoughStewart {
    let truth = s.true_model();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n = Normal::new(0.0, sigma).expect("normal");
    let legs: Vec<CalibLeg> = (0..LEGS)
        .map(|i| CalibLeg {
            a: std::array::from_fn(|k| truth.a[i][k] + n.sample(&mut rng)),
            b: std::array::from_fn(|k| truth.b[i][k] + n.sample(&mut rng)),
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

fn vec3(v: &Value) -> Vector3<f64> {
    let x: Vec<f64> = serde_json::from_value(v.clone()).unwrap_or_else(|e| panic!("{v}: {e}"));
    Vector3::new(x[0], x[1], x[2])
}

fn alarms(v: &Value) -> Vec<(usize, f64)> {
    v["monitor"]["alarms"].as_array().expect("alarms").iter().map(|a| (a["leg"].as_u64().expect("leg") as usize, a["t"].as_f64().expect("t"))).collect()
}

/// The estimate's error in the directions it determines, and its
/// Mahalanobis distance there: (‖P e‖, eᵀ Σ⁺ e, directions).
fn determined_error(estimate: &Value, truth: &Vector3<f64>) -> (f64, f64, usize) {
    let e = vec3(&estimate["shift"]) - truth;
    let rows: Vec<Vec<f64>> = serde_json::from_value(estimate["covariance"].clone()).expect("covariance");
    let cov = Matrix3::from_fn(|r, c| rows[r][c]);
    let eig = SymmetricEigen::new(cov);
    let determined = estimate["determined"].as_u64().expect("determined") as usize;
    // The covariance is singular along the undetermined directions: its
    // `determined` largest eigenvalues are the determined ones.
    let mut order: Vec<usize> = (0..3).collect();
    order.sort_by(|&x, &y| eig.eigenvalues[y].total_cmp(&eig.eigenvalues[x]));
    let (mut proj, mut maha, mut k) = (Vector3::zeros(), 0.0, 0);
    for &j in order.iter().take(determined) {
        let l = eig.eigenvalues[j];
        {
            let v = eig.eigenvectors.column(j).into_owned();
            proj += v * v.dot(&e);
            maha += v.dot(&e).powi(2) / l;
            k += 1;
        }
    }
    (proj.norm(), maha, k)
}

/// From rendered pixels (vision tracking each frame, the scenario's drives,
/// a calibration good to 10 µm): a 1 mm shift of one platform joint at
/// t = 0.5 s, while the platform moves, is flagged on that leg and on no
/// other, 0.01-0.04 s after it happens (measured over 3 legs and
/// directions; held at 0.1 s); the change is placed within 2 frames; the
/// shift's size is within χ² 16.3 (99.9 % for 3 directions) of the truth
/// in the directions the remaining motion determines, and within 0.1 mm.
/// Mutation: the monitor's command latency 0 (`latency_frames: 0` in
/// MonitorConfig::new): alarms on all six legs at 0.03 s, fails; the
/// change point pinned at the alarm frame minus 0.1 s: placed at 0.44 s
/// (size error 0.24 mm), fails.
#[test]
fn a_joint_shifted_mid_motion_is_flagged_on_its_leg_from_rendered_pixels() {
    let s = Scenario::default_scenario();
    let dir = tempfile::tempdir().expect("tempdir");
    let calib = dir.path().join("calib.toml");
    write_calibration(&s, &calib, CALIB_SIGMA, 1);
    let plots = dir.path().join("plots");
    let mut figures = Vec::new();
    let (mut worst_delay, mut worst_error, mut worst_maha) = (0.0f64, 0.0f64, 0.0f64);
    for (k, (leg, shift)) in [(3usize, Vector3::new(1e-3, 0.0, 0.0)), (1, Vector3::new(0.0, 1e-3, 0.0)), (5, Vector3::new(0.0, 0.0, -1e-3))].into_iter().enumerate() {
        let drift = format!("{leg}:{},{},{}@0.5", shift.x, shift.y, shift.z);
        let mut args = vec!["servo", "--calib", calib.to_str().expect("path"), "--monitor", "--inject-drift", &drift, "--timeout", "3"];
        let p = plots.to_str().expect("path");
        if k == 0 {
            args.extend(["--plots", p]);
        }
        let v = jointfree(&args);
        assert_eq!(v["sensor"], "vision");
        let a = alarms(&v);
        assert_eq!(a.iter().map(|a| a.0).collect::<Vec<_>>(), vec![leg], "case {k}: alarms {a:?}\n{:#}", v["monitor"]);
        let delay = a[0].1 - 0.5;
        let changed = v["monitor"]["alarms"][0]["changed_at"].as_f64().expect("changed_at");
        let est = &v["monitor"]["legs"][leg - 1];
        let (err, maha, dirs) = determined_error(est, &shift);
        println!("case {k}: leg {leg} flagged {delay:.3} s after, change at {changed:.3} s, shift {:?} µm, {dirs} directions, error {:.1} µm ({maha:.2} χ²)", (vec3(&est["shift"]) * 1e6).as_slice(), err * 1e6);
        assert!(dirs >= 2, "case {k}: only {dirs} directions determined");
        assert!((0.5..=0.521).contains(&changed), "case {k}: change placed at {changed} s");
        worst_delay = worst_delay.max(delay);
        worst_error = worst_error.max(err);
        worst_maha = worst_maha.max(maha);
    }
    assert!(plots.join("monitor.png").exists(), "monitor.png");
    figures.push(
        jointfree_figures::figure!("accuracy.servo.monitor.detection_delay", worst_delay)
            .what("model monitor, 1 mm platform-joint shift at t = 0.5 s mid-motion, rendered pixels: worst delay of the alarm over 3 legs")
            .unit("s")
            .digits(3)
            .at_most(0.1, "the stated detection time"),
    );
    figures.push(
        jointfree_figures::figure!("accuracy.servo.monitor.shift_error", worst_error * 1e6)
            .what("the same: worst error of the estimated shift in the directions the motion determines")
            .unit("µm")
            .digits(1)
            .at_most(100.0, "the stated accuracy: a tenth of the shift"),
    );
    figures.push(
        jointfree_figures::figure!("accuracy.servo.monitor.shift_chi2", worst_maha)
            .what("the same: worst χ² of that error against the reported covariance")
            .digits(2)
            .at_most(16.3, "χ² 99.9 % for 3 directions"),
    );
    jointfree_figures::check_all(figures);
}

/// 100 runs without a fault, each on a different robot (the scenario's
/// manufacturing errors redrawn), from a different random start, with its
/// own calibration (10 µm errors, stated), the scenario's drives (lag,
/// dead band, backlash) and pose noise like vision's: no alarm. Each run
/// tests each leg at a median of 195 frames; α = 1e-6 per test.
/// Mutation: the backlash left out of the drive model (`half = 0` in
/// `LegDrive::step`): alarms in 9 of 100 runs; the dead band left out: in
/// 100 of 100. (Trusting commands within the dead band, margin 0, still
/// passes here: the simulator's dead band is exactly the model's; the
/// margin is for real drives.)
#[test]
fn a_hundred_runs_without_a_fault_raise_no_alarm() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(19);
    let mut false_alarms = Vec::new();
    let mut informative = Vec::new();
    for run in 0..100u64 {
        let mut s = Scenario::default_scenario();
        s.robot.error_seed = 1000 + run;
        s.image.seed = 2000 + run;
        // A random start, 20-90 mm and 0.05-0.3 rad from the goal, with
        // every leg 5 mm inside its stroke.
        loop {
            let t = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize() * rng.random_range(0.02..0.09);
            let r = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize() * rng.random_range(0.05..0.3);
            s.servo.initial_error.translation = t.into();
            s.servo.initial_error.rotation = r.into();
            if s.true_limits().margin(&s.true_model().leg_lengths(&s.servo_poses().1)) > 0.005 {
                break;
            }
        }
        let scenario = dir.path().join(format!("s{run}.toml"));
        std::fs::write(&scenario, s.to_toml_string()).expect("scenario");
        let calib = dir.path().join(format!("c{run}.toml"));
        write_calibration(&s, &calib, CALIB_SIGMA, 3000 + run);
        let v = jointfree(&["servo", "--scenario", scenario.to_str().expect("path"), "--calib", calib.to_str().expect("path"), "--sensor", "truth", "--pose-noise", POSE_NOISE, "--monitor", "--timeout", "4"]);
        let a = alarms(&v);
        if !a.is_empty() {
            false_alarms.push((run, a));
        }
        for l in v["monitor"]["legs"].as_array().expect("legs") {
            informative.push(l["informative_frames"].as_u64().expect("frames"));
        }
    }
    informative.sort_unstable();
    let median = informative[informative.len() / 2];
    println!("100 runs: false alarms {false_alarms:?}; informative frames per leg {}-{}, median {median}", informative[0], informative[informative.len() - 1]);
    assert!(median > 150, "a leg's median of informative frames is {median}: the test would test little");
    jointfree_figures::figure!("accuracy.servo.monitor.false_alarm_runs", false_alarms.len() as f64)
        .what("model monitor: runs with an alarm among 100 without a fault (the scenario's drives, 10 µm calibrations, vision-like pose noise)")
        .digits(0)
        .at_most(0.0, "no false alarm")
        .note("0 of 100: the rate is below 3 % at 95 % confidence")
        .check();
}

/// √(χ²₁₈(0.999) / 18): an RMS over 18 honest axes stays below this
/// multiple of the RMS of their σ at the 99.9 % level.
const RMS_OF_SIGMA: f64 = 1.533;

/// The differential method (eq. 18-19) from 6 recorded servo runs (the
/// scenario's drives, vision-like pose noise, 6 goals), started from the
/// CAD model the runs used (1.7 mm off per joint): A_i and B_i within
/// 3.5σ of the truth per axis, χ²/dof near 1, RMS errors within what the
/// reported σ predict (χ² 99.9 %), measured against eq. 30 on the same
/// rig, truth and pose noise (64 joint-limit poses). The MCAP logs carry
/// the monitor's six topics.
/// Mutation: the dead band left out of the drive model (`LegDrive::step`):
/// χ²/dof 45 on leg 1, fails.
#[test]
fn the_differential_method_calibrates_from_recorded_servo_runs() {
    let s = Scenario::default_scenario();
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = dir.path().join("logs");
    std::fs::create_dir_all(&logs).expect("dir");
    let goals = ["0,0,1.002,3.1416,0,0", "0.02,0,0.99,3.1416,0.1,0", "-0.02,0.015,1.01,3.05,0,0.2", "0,-0.02,0.995,3.1416,-0.1,-0.2", "0.015,0.02,1.0,3.2,0.05,0.1", "-0.01,-0.01,0.985,3.1,-0.05,-0.15"];
    for (k, g) in goals.iter().enumerate() {
        let log = logs.join(format!("run{k}.mcap"));
        jointfree(&["servo", "--sensor", "truth", "--pose-noise", POSE_NOISE, "--goal-pose", g, "--monitor", "--mcap", log.to_str().expect("path")]);
    }
    let out = dir.path().join("calib.toml");
    let v = jointfree(&["calibrate", logs.to_str().expect("path"), "--method", "differential", "--truth", "--out", out.to_str().expect("path")]);
    let c = Calibration::load(&out).expect("calib.toml reads");
    assert_eq!(c.method, "differential");
    let truth = s.true_model();
    let mut worst: f64 = 0.0;
    // What the reported 1σ predict for the RMS errors (sum of the variances).
    let (mut var_a, mut var_b) = (0.0, 0.0);
    for (i, l) in v["legs"].as_array().expect("legs").iter().enumerate() {
        let (da, db) = (vec3(&l["a"]) - truth.a[i], vec3(&l["b"]) - truth.b[i]);
        let (sa, sb) = (vec3(&l["sigma_a"]), vec3(&l["sigma_b"]));
        var_a += sa.norm_squared() / LEGS as f64;
        var_b += sb.norm_squared() / LEGS as f64;
        for ax in 0..3 {
            worst = worst.max((da[ax] / sa[ax]).abs()).max((db[ax] / sb[ax]).abs());
        }
        let chi = l["chi2_per_dof"].as_f64().expect("chi2");
        assert!((0.8..1.25).contains(&chi), "leg {}: χ²/dof {chi}", i + 1);
        assert!(l["condition"].as_f64().is_some_and(|c| c.is_finite() && c > 1.0), "leg {}: condition {}", i + 1, l["condition"]);
    }
    let (ra, rb) = (v["truth"]["a_error_rms"].as_f64().expect("a rms"), v["truth"]["b_error_rms"].as_f64().expect("b rms"));
    // Eq. 30 on the same rig: 64 joint-limit poses with the same pose noise.
    let spec = SynthSpec { translation_sigma: Vector3::repeat(3e-6), rotation_sigma: Vector3::repeat(3e-5), encoders: None, seed: 7, ..SynthSpec::default() };
    let data = limit_observations(&truth, &s.true_limits(), &s.home_pose(), &spec).expect("joint-limit poses");
    let eq30 = calibrate(&data.observations, &CalibParams::default()).expect("eq. 30");
    let rms = |f: &dyn Fn(usize) -> f64| ((0..LEGS).map(|i| f(i).powi(2)).sum::<f64>() / LEGS as f64).sqrt();
    let (fa, fb) = (rms(&|i| (eq30.legs[i].a - truth.a[i]).norm()), rms(&|i| (eq30.legs[i].b - truth.b[i]).norm()));
    println!("differential from 6 servo runs: A RMS {:.1} µm, B RMS {:.1} µm (worst {worst:.2}σ); eq. 30 from 64 joint-limit poses: A {:.1} µm, B {:.1} µm", ra * 1e6, rb * 1e6, fa * 1e6, fb * 1e6);
    let log = log_topics(&logs.join("run0.mcap"));
    for i in 1..=6 {
        assert!(log.iter().filter(|t| **t == format!("/monitor/leg{i}")).count() > 100, "/monitor/leg{i}");
    }
    jointfree_figures::check_all([
        jointfree_figures::figure!("accuracy.calib.differential.worst_sigma", worst).what("differential method, 6 servo runs: worst |error| / reported 1σ over every axis of A_i, B_i").digits(2).at_most(3.5, "36 axes at a 0.999 two-sided level"),
        jointfree_figures::figure!("accuracy.calib.differential.a_rms", ra * 1e3).what("differential method (eq. 18-19), 6 recorded servo runs, pose noise 3 µm / 30 µrad: A_i RMS error").unit("mm").digits(4).baseline("eq. 30, 64 joint-limit poses, same noise", fa * 1e3).at_most(RMS_OF_SIGMA * var_a.sqrt() * 1e3, format!("1.53 x the RMS the reported 1σ predict ({:.4} mm): χ² 99.9 % for 18 axes", var_a.sqrt() * 1e3)),
        jointfree_figures::figure!("accuracy.calib.differential.b_rms", rb * 1e3).what("the same: B_i RMS error").unit("mm").digits(4).baseline("eq. 30, 64 joint-limit poses, same noise", fb * 1e3).at_most(RMS_OF_SIGMA * var_b.sqrt() * 1e3, format!("1.53 x the RMS the reported 1σ predict ({:.4} mm): χ² 99.9 % for 18 axes", var_b.sqrt() * 1e3)),
    ]);
}

/// Topic of every message in an (unchunked) MCAP log.
fn log_topics(path: &Path) -> Vec<String> {
    use mcap::records::Record;
    let bytes = std::fs::read(path).expect("log");
    let mut channels = std::collections::BTreeMap::new();
    let mut topics = Vec::new();
    for rec in mcap::read::LinearReader::new(&bytes).expect("MCAP") {
        match rec.expect("record") {
            Record::Channel(c) => {
                channels.insert(c.id, c.topic.clone());
            }
            Record::Message { header, .. } => topics.extend(channels.get(&header.channel_id).cloned()),
            _ => {}
        }
    }
    topics
}

/// Bad input gets a clear refusal that names what is wrong, and nothing
/// is written: a malformed `--inject-drift`, a file that is not an MCAP
/// log, a folder without logs, a log without the `rig` metadata.
#[test]
fn bad_monitor_and_differential_input_is_refused_by_name() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).args(args).output().expect("jointfree runs");
        assert!(!out.status.success(), "jointfree {args:?} should refuse");
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    for (arg, says) in [("7:0,0,0@1", "legs are numbered 1 to 6"), ("3:0.001,0@1", "three finite numbers"), ("3:0.001,0,0", "no `@T`"), ("3:0,0,0@-1", "T must be")] {
        let e = run(&["servo", "--sensor", "truth", "--inject-drift", arg]);
        assert!(e.contains(says) && e.contains(arg), "{arg}: {e}");
    }
    let out = dir.path().join("calib.toml");
    let o = out.to_str().expect("path");
    let not_mcap = dir.path().join("notes.mcap");
    std::fs::write(&not_mcap, "not an MCAP file").expect("write");
    let e = run(&["calibrate", not_mcap.to_str().expect("path"), "--method", "differential", "--out", o]);
    assert!(e.contains("notes.mcap") && e.contains("not an MCAP file"), "{e}");
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).expect("dir");
    let e = run(&["calibrate", empty.to_str().expect("path"), "--method", "differential", "--out", o]);
    assert!(e.contains("no .mcap servo logs"), "{e}");
    // A log of another program: MCAP, but without the drives' model.
    let bare = dir.path().join("bare.mcap");
    {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&bare).expect("create"))).expect("writer");
        w.finish().expect("finish");
    }
    let e = run(&["calibrate", bare.to_str().expect("path"), "--method", "differential", "--out", o]);
    assert!(e.contains("bare.mcap") && e.contains("no `rig` metadata"), "{e}");
    assert!(!out.exists(), "nothing written");
}
