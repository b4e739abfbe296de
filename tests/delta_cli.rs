//! The Delta robot from rendered pixels through the binary: `jointfree
//! dataset --scenario delta` renders the built-in Delta's stop images
//! (GPU: lavapipe in CI; fails loudly without an adapter), `jointfree
//! calibrate DIR --truth --json` poses them by vision and calibrates the
//! arms joint-free from cad.toml; the result against the ground truth and
//! against the true-pose floor (the same calibration on the same images'
//! true poses), over several image-noise seeds. Printed figures: run with
//! `cargo test --release -p jointfree --test delta_cli -- --nocapture`.

use std::path::Path;
use std::process::Command;

use jointfree_calib::{calibrate_delta, DeltaObservation};
use jointfree_kinematics::{ArmLimits, Delta, DELTA_LEGS};
use jointfree_scene::dataset::Dataset;
use jointfree_scene::delta::{stops_of, DeltaCalibrationFile, DeltaScenario, DeltaTruth};
use nalgebra::SVector;

type V7 = SVector<f64, 7>;

fn jointfree(args: &[&str], dir: &Path) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).args(args).current_dir(dir).output().expect("the binary runs");
    assert!(out.status.success(), "jointfree {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("jointfree {args:?}: not one JSON document ({e}):\n{}", String::from_utf8_lossy(&out.stdout)))
}

/// The gauge-free numbers of an arm (E^min − R0 B, E^max − R0 B, L).
fn gauge_free(lo: nalgebra::Vector3<f64>, hi: nalgebra::Vector3<f64>, b: nalgebra::Vector3<f64>, l: f64, r0: &nalgebra::UnitQuaternion<f64>) -> V7 {
    let (lo, hi) = (lo - r0 * b, hi - r0 * b);
    V7::from_iterator(lo.iter().chain(hi.iter()).copied().chain([l]))
}

fn v3(v: &serde_json::Value) -> nalgebra::Vector3<f64> {
    let a: Vec<f64> = v.as_array().expect("a 3-vector").iter().map(|x| x.as_f64().expect("a number")).collect();
    nalgebra::Vector3::new(a[0], a[1], a[2])
}

/// D_inv's relative error (translation columns) of `model` against `truth` at `pose`.
fn d_inv_rel(model: &Delta, truth: &Delta, pose: &nalgebra::Isometry3<f64>) -> f64 {
    let dt = truth.d_inv(pose).expect("the truth is regular there").fixed_columns::<3>(0).into_owned();
    let dm = model.d_inv(pose).expect("the calibrated model reaches the pose").fixed_columns::<3>(0).into_owned();
    (dm - dt).norm() / dt.norm()
}

/// One seed's figures.
struct Run {
    /// Per arm: χ² of the from-pixels error against its reported covariance
    /// (the CLI's `truth.legs[i].chi2`) and of the floor's.
    chi2: Vec<f64>,
    chi2_floor: Vec<f64>,
    /// Each arm's degrees of freedom (images used − 7), from pixels.
    dof: Vec<usize>,
    dof_floor: Vec<usize>,
    /// Sums of squares over the 18 centre coordinates, from pixels and at the floor; and of the 3 L_i.
    centre_sq: f64,
    floor_sq: f64,
    forearm_sq: f64,
    forearm_floor_sq: f64,
    /// D_inv relative error at the home and goal poses: calibrated, and the CAD's δl/l RMS.
    d_inv: [f64; 2],
    dl_over_l: f64,
    render_ms: f64,
    vision_ms: f64,
}

fn run_seed(seed: u64, root: &Path) -> Run {
    let mut s = DeltaScenario::delta_scenario();
    s.image.seed = seed;
    let dir = root.join(format!("seed{seed}"));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let scenario = dir.join("delta.toml");
    std::fs::write(&scenario, s.to_toml_string()).expect("scenario file");
    let ds_dir = dir.join("set");
    let d = jointfree(&["dataset", "--scenario", scenario.to_str().expect("utf-8"), "--out", ds_dir.to_str().expect("utf-8"), "--free", "2", "--json"], &dir);
    assert_eq!(d["mechanism"], "delta");
    let stop_images = 6 * s.delta.stop_grid.pow(2) + 8;
    assert_eq!(d["images"], stop_images + 2);
    let out = dir.join("calib.toml");
    let c = jointfree(&["calibrate", ds_dir.to_str().expect("utf-8"), "--truth", "--json", "--out", out.to_str().expect("utf-8")], &dir);
    assert_eq!(c["mechanism"], "delta");
    assert_eq!(c["images_unused"].as_array().map(Vec::len), Some(2), "the free images");
    // The truth and the floor, from the folder's files.
    let t = DeltaTruth::load(&ds_dir).expect("truth.toml");
    // Vision refuses only images whose pattern is partly out of view
    // (the built-in camera loses some dots at the far all-stop corners).
    let rejected = c["images_rejected"].as_array().expect("images_rejected");
    for r in rejected {
        let f = r["file"].as_str().expect("file");
        let ti = t.image(f).expect("in truth.toml");
        let dots = jointfree_render::dot_truth(&s.camera_model(), &s.pattern(), &ti.camera_from_pattern());
        assert!(dots.iter().any(|d| !d.visible), "{f} refused with every dot in view: {}", r["reason"]);
    }
    // On clean data no stop image is an outlier.
    assert_eq!(c["images_used"], stop_images - rejected.len());
    let (truth, limits) = t.model().expect("true model");
    let ds = Dataset::<DELTA_LEGS>::read(&ds_dir).expect("dataset.toml");
    let (cad, cad_limits): (Delta, ArmLimits) = DeltaCalibrationFile::load(&ds_dir.join("cad.toml")).expect("cad.toml").model().expect("cad model");
    let true_poses: Vec<_> = t.images.iter().map(|i| ds.configuration.fixed_from_mobile(&i.camera_from_pattern())).collect();
    let r0 = true_poses[0].rotation;
    let obs: Vec<DeltaObservation> = ds
        .images
        .iter()
        .zip(&true_poses)
        .filter(|(im, _)| im.legs.iter().any(|l| *l != jointfree_kinematics::limits::LegState::Free))
        .filter(|(im, _)| !rejected.iter().any(|r| r["file"] == im.file.as_str()))
        .map(|(im, p)| DeltaObservation { fixed_from_mobile: *p, covariance: None, stops: stops_of(&im.legs) })
        .collect();
    let floor = calibrate_delta(&obs, &cad, &cad_limits).expect("the floor calibrates");
    let file = DeltaCalibrationFile::load(&out).expect("calib.toml follows the contract");
    assert_eq!(file.method, "joint-free");
    let (model, _) = file.model().expect("calibrated model");

    let mut r = Run { chi2: vec![], chi2_floor: vec![], dof: vec![], dof_floor: vec![], centre_sq: 0.0, floor_sq: 0.0, forearm_sq: 0.0, forearm_floor_sq: 0.0, d_inv: [0.0; 2], dl_over_l: 0.0, render_ms: d["render_ms"].as_f64().expect("ms"), vision_ms: c["vision_ms"].as_f64().expect("ms") };
    for i in 0..DELTA_LEGS {
        let tv = gauge_free(truth.elbow(i, limits.min[i]), truth.elbow(i, limits.max[i]), truth.b[i], truth.forearm[i], &r0);
        let leg = &c["legs"][i];
        let got = gauge_free(v3(&leg["elbow_min"]), v3(&leg["elbow_max"]), cad.b[i], leg["forearm"].as_f64().expect("L"), &r0);
        let e = got - tv;
        // The CLI's own comparison says the same.
        let cli = &c["truth"]["legs"][i];
        assert!((v3(&cli["centre_min_error"]) - e.fixed_rows::<3>(0)).norm() < 1e-12 && (cli["forearm_error"].as_f64().expect("ΔL") - e[6]).abs() < 1e-12);
        r.chi2.push(cli["chi2"].as_f64().expect("χ²"));
        r.dof.push(leg["dof"].as_u64().expect("dof") as usize);
        let f = &floor.arms[i];
        let ef = gauge_free(f.lower.elbow, f.upper.elbow, cad.b[i], f.forearm, &r0) - tv;
        r.dof_floor.push(f.dof);
        r.chi2_floor.push((ef.transpose() * f.covariance.try_inverse().expect("regular") * ef)[0]);
        r.centre_sq += e.fixed_rows::<6>(0).norm_squared();
        r.floor_sq += ef.fixed_rows::<6>(0).norm_squared();
        r.forearm_sq += e[6] * e[6];
        r.forearm_floor_sq += ef[6] * ef[6];
        // calib.toml's identified elbows are the JSON's.
        // (serde_json's float parsing may differ in the last bit.)
        let toml_elbow = nalgebra::Vector3::from(file.legs[i].elbow_min.expect("elbow_min in calib.toml"));
        assert!((toml_elbow - v3(&leg["elbow_min"])).norm() < 1e-15, "arm {i}: calib.toml {toml_elbow} against the JSON's");
    }
    let (goal, _) = s.servo_poses();
    r.d_inv = [d_inv_rel(&model, &truth, &s.home_pose()), d_inv_rel(&model, &truth, &goal)];
    r.dl_over_l = ((0..DELTA_LEGS).map(|i| ((truth.arm[i] - cad.arm[i]) / cad.arm[i]).powi(2)).sum::<f64>() / 3.0).sqrt();
    r
}

/// The 0.999 bound of an arm's χ² = eᵀ C⁻¹ e over its 7 unknowns, C
/// carrying a variance component estimated from the arm's `dof` = n − 7
/// degrees of freedom: the 0.999 quantile of 7·F(7, dof) (calib/tests/
/// delta.rs's `CHI2_7_999` at 19; the others from the same Beta quantile,
/// computed numerically). 26 images per arm give 19; vision refusing some
/// of the all-stop images leaves fewer.
fn chi2_7_999(dof: usize) -> f64 {
    match dof {
        13 => 52.4,
        14 => 49.5,
        15 => 47.2,
        16 => 45.2,
        17 => 43.6,
        18 => 42.1,
        19 => 40.9,
        _ => panic!("no 0.999 bound tabulated for {dof} degrees of freedom"),
    }
}

/// Mean and variance of 7·F(7, dof): 7 dof / (dof − 2) and
/// 49 · 2 dof² (dof + 5) / (7 (dof − 2)² (dof − 4)).
fn f7_moments(dof: usize) -> (f64, f64) {
    let d = dof as f64;
    (7.0 * d / (d - 2.0), 49.0 * 2.0 * d * d * (d + 5.0) / (7.0 * (d - 2.0).powi(2) * (d - 4.0)))
}

/// Limit on the from-pixels stop-centre RMS error over the floor's, pooled
/// over the 8 image-noise seeds. Measured (seeds 1-8): 1.79x; per seed
/// 2.25, 1.80, 1.89, 2.03, 0.98, 1.56, 1.88, 1.68 (sd 0.38), so an 8-seed
/// figure spreads by 0.13: the limit is the figure plus 4 of those. The
/// floor is one draw of the stops' scatter (the rig's seed is the
/// scenario's, the same for every image seed): this spread is vision's
/// alone. The floor itself is 61 µm RMS for 10 µm of stop scatter (each
/// stop's images span a small cap of the forearm's sphere: condition
/// numbers ~4e4), and vision's pose noise (~0.1 mm along the camera's axis
/// for a 5 cm pattern at 0.75 m) adds about as much again, within its
/// reported covariance (the χ² checks).
const FLOOR_RATIO_MAX: f64 = 2.35;

/// The built-in Delta rendered (62 stop images, 2 free) and calibrated
/// from its pixels by the binary over image-noise seeds 1-8: each arm's
/// gauge-free error (E^s − R0 B_i at both stops, L_i) against the truth
/// within the 0.999 bound of eᵀC⁻¹e for its reported covariance
/// ([`chi2_7_999`]), the 24 arms' sum within its two-sided 0.999 band (a covariance too small or too
/// large fails), the same per arm for the true-pose floor; the pooled RMS
/// error of the stop centres against the floor's within
/// [`FLOOR_RATIO_MAX`]; D_inv at the home and goal poses off by the CAD's
/// δl/l within 2e-4 (calib/tests/delta.rs: within 8.1e-5 over 80 seeds;
/// the stops leave l_i to the CAD).
/// Mutation: vision's covariance with its translation and rotation blocks
/// swapped (read as (δθ, δt)) in the Delta's observations
/// (calibrate_delta.rs) flags a clean stop image of seed 1 as an outlier
/// (57 of 58 used) and, past that check, gives a pooled χ² of 97.4 (band
/// 100-288): fails. (The covariance scaled by 0.25 passes: the arm's
/// stop-scatter variance component, estimated from the residuals, absorbs
/// it; pooled χ² 226.8, 1.98x the floor.)
#[test]
fn delta_calibrates_from_rendered_pixels_near_its_floor() {
    let root = tempfile::tempdir().expect("tempdir");
    let seeds = [1u64, 2, 3, 4, 5, 6, 7, 8];
    let runs: Vec<Run> = seeds.iter().map(|&k| run_seed(k, root.path())).collect();
    let mut ratios = Vec::new();
    for (k, r) in seeds.iter().zip(&runs) {
        let ratio = (r.centre_sq / r.floor_sq).sqrt();
        ratios.push(ratio);
        println!(
            "image seed {k}: stop centres RMS {:.2} µm vs floor {:.2} µm ({ratio:.2}x); L_i RMS {:.2} µm vs floor {:.2} µm; χ² per arm {:.1?} (floor {:.1?}); D_inv at home {:.3e}, goal {:.3e} (CAD δl/l {:.3e}); render {:.0} ms, vision {:.0} ms",
            (r.centre_sq / 18.0).sqrt() * 1e6,
            (r.floor_sq / 18.0).sqrt() * 1e6,
            (r.forearm_sq / 3.0).sqrt() * 1e6,
            (r.forearm_floor_sq / 3.0).sqrt() * 1e6,
            r.chi2,
            r.chi2_floor,
            r.d_inv[0],
            r.d_inv[1],
            r.dl_over_l,
            r.render_ms,
            r.vision_ms
        );
    }
    let pooled = (runs.iter().map(|r| r.centre_sq).sum::<f64>() / runs.iter().map(|r| r.floor_sq).sum::<f64>()).sqrt();
    println!("pooled over {} seeds: {pooled:.3}x the floor; per seed {ratios:.2?}", seeds.len());
    let (mut pooled_chi2, mut mean, mut var) = (0.0, 0.0, 0.0);
    for r in &runs {
        for (((x, f), dof), dof_floor) in r.chi2.iter().zip(&r.chi2_floor).zip(&r.dof).zip(&r.dof_floor) {
            assert!(*x <= chi2_7_999(*dof), "χ² {x:.1} (bound {}, {dof} dof)", chi2_7_999(*dof));
            assert!(*f <= chi2_7_999(*dof_floor), "floor χ² {f:.1} (bound {}, {dof_floor} dof)", chi2_7_999(*dof_floor));
            pooled_chi2 += x;
            let (m, v) = f7_moments(*dof);
            mean += m;
            var += v;
        }
        for d in r.d_inv {
            assert!((d - r.dl_over_l).abs() < 2e-4, "D_inv relative error {d:.3e} against the CAD's δl/l {:.3e}", r.dl_over_l);
        }
    }
    // Two-sided 0.999 band, normal approximation (±3.29 sd), as calib/tests/delta.rs's `pooled_band`.
    let (lo, hi) = (mean - 3.29 * var.sqrt(), mean + 3.29 * var.sqrt());
    println!("pooled χ² over {} arms {pooled_chi2:.1} (0.999 band {lo:.0}-{hi:.0})", 3 * runs.len());
    assert!((lo..hi).contains(&pooled_chi2), "pooled χ² {pooled_chi2:.1}: band {lo:.0}-{hi:.0}");
    let rms = |f: &dyn Fn(&Run) -> f64, n: f64| (runs.iter().map(f).sum::<f64>() / (n * runs.len() as f64)).sqrt() * 1e6;
    let (lo_r, hi_r) = ratios.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), r| (l.min(*r), h.max(*r)));
    jointfree_figures::figure!("accuracy.calib.delta.pixels.floor_ratio", pooled)
        .what("Delta from rendered pixels (`jointfree dataset --scenario delta`, then `calibrate`): stop centres E^s − R0 B_i error RMS against the true-pose floor, pooled over 8 image-noise draws")
        .unit("x")
        .digits(3)
        .spread(lo_r, hi_r)
        .note(format!(
            "{:.1} µm against a floor of {:.1} µm; L_i {:.1} µm (floor {:.1} µm); pooled χ² {pooled_chi2:.1} in its 0.999 band {lo:.0}-{hi:.0}",
            rms(&|r| r.centre_sq, 18.0),
            rms(&|r| r.floor_sq, 18.0),
            rms(&|r| r.forearm_sq, 3.0),
            rms(&|r| r.forearm_floor_sq, 3.0)
        ))
        .at_most(FLOOR_RATIO_MAX, "the 8-draw figure measured + 4 of its standard errors")
        .check();
}

fn jointfree_fails(args: &[&str], dir: &Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).args(args).current_dir(dir).output().expect("the binary runs");
    assert!(!out.status.success(), "jointfree {args:?} should refuse:\n{}", String::from_utf8_lossy(&out.stdout));
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The Delta folder's refusals, each in words that say what to do: the
/// other methods by name; no CAD model (why it is needed); too few images
/// at a stop (arm counted from 1); and nothing written on a refusal.
/// Mutation: the cad.toml fallback removed from `start_model` (only
/// `--start`) refuses the plain run: fails at the first `jointfree`.
#[test]
fn delta_refusals_say_why() {
    let root = tempfile::tempdir().expect("tempdir");
    let dir = root.path();
    let set = dir.join("set");
    let set_s = set.to_str().expect("utf-8");
    jointfree(&["dataset", "--scenario", "delta", "--out", set_s, "--free", "0", "--json"], dir);
    let c = jointfree(&["calibrate", set_s, "--json", "--out", "calib.toml"], dir);
    assert_eq!(c["start"], set.join("cad.toml").display().to_string());
    for method in ["joints", "ikm", "differential"] {
        let e = jointfree_fails(&["calibrate", set_s, "--method", method, "--out", "x.toml"], dir);
        assert!(e.contains("joint-free only") && e.contains(&format!("--method {method}")), "{e}");
    }
    let e = jointfree_fails(&["calibrate", set_s, "--huber", "1.345", "--out", "x.toml"], dir);
    assert!(e.contains("--huber"), "{e}");
    // --start with a hexapod's calibration is refused by its mechanism.
    let hexapod = dir.join("hexapod.toml");
    std::fs::write(&hexapod, "format = \"jointfree-calib/1\"\nmethod = \"cad\"\nconfiguration = \"eye-to-hand\"\n").expect("write");
    let e = jointfree_fails(&["calibrate", set_s, "--start", hexapod.to_str().expect("utf-8"), "--out", "x.toml"], dir);
    assert!(e.contains("hexapod.toml") && e.contains("mechanism"), "{e}");
    // Without cad.toml and --start: why the CAD model is needed.
    std::fs::rename(set.join("cad.toml"), dir.join("cad.toml")).expect("move cad.toml");
    let e = jointfree_fails(&["calibrate", set_s, "--out", "x.toml"], dir);
    assert!(e.contains("no cad.toml") && e.contains("--start") && e.contains("arm lengths l_i"), "{e}");
    jointfree(&["calibrate", set_s, "--start", "cad.toml", "--json", "--out", "calib2.toml"], dir);
    // Arm 1's upper-stop images dropped from dataset.toml: too few left.
    let text = std::fs::read_to_string(set.join("dataset.toml")).expect("dataset.toml");
    let ds = Dataset::<DELTA_LEGS>::parse(&text, &set.join("dataset.toml"), set.clone()).expect("parses");
    let mut kept = String::new();
    let mut dropped = 0;
    for (block, im) in text.split("[[image]]").skip(1).zip(&ds.images) {
        if im.legs[0] == jointfree_kinematics::limits::LegState::Max && dropped < 10 {
            dropped += 1;
        } else {
            kept.push_str("[[image]]");
            kept.push_str(block);
        }
    }
    let head = text.split("[[image]]").next().expect("header");
    std::fs::write(set.join("dataset.toml"), format!("{head}{kept}")).expect("write");
    let e = jointfree_fails(&["calibrate", set_s, "--start", "cad.toml", "--out", "x.toml"], dir);
    assert!(e.contains("too few images at a stop: arm 1") && e.contains("upper stop") && e.contains("nothing written"), "{e}");
    assert!(!dir.join("x.toml").exists(), "a refusal writes nothing");
}
