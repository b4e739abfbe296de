//! Measurements behind the default scenario's calibration figure (#14 point 6):
//! which image effect costs the ratio to the floor, whether vision's poses
//! are biased or their covariance dishonest, and what honest poses of the
//! same covariance would give. Measurements, not tests (they print;
//! nothing is asserted): `cargo run --release --example calib_diag NAME`,
//! NAME one of split_by_image_effect, centroid_bias, pose_bias,
//! detect_time. Environment: DIAG_ONLY=a,b (variants of
//! `split_by_image_effect`), DIAG_SEEDS (data sets, 8), DIAG_REPS (draws a
//! pose, 12), DIAG_VIG (vignetting of `pose_bias`'s one variant),
//! DIAG_TRACK (pose the draws by tracking).
// A measurement script on our own renders: a failure is the answer, so
// it unwraps rather than handling each error.
#![allow(clippy::unwrap_used)]

use jointfree_calib::synth::{limit_observations, SynthSpec};
use jointfree_calib::{calibrate, CalibParams, CalibrationEstimate, Observation};
use jointfree_render::{PatternLook, Renderer};
use jointfree_scene::scenario::ImageSpec;
use jointfree_scene::Scenario;
use nalgebra::{Matrix6, Vector3, Vector6};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

fn sq_errors(c: &CalibrationEstimate, s: &Scenario) -> (f64, f64) {
    let t = s.true_model();
    let a = c.legs.iter().map(|l| (l.a - t.a[l.leg]).norm_squared()).sum::<f64>() / 6.0;
    let b = c.legs.iter().map(|l| (l.b - t.b[l.leg]).norm_squared()).sum::<f64>() / 6.0;
    (a, b)
}
fn pred(c: &CalibrationEstimate) -> (f64, f64) {
    let a = c.legs.iter().map(|l| l.sigma_a.norm_squared()).sum::<f64>() / 6.0;
    let b = c.legs.iter().map(|l| l.sigma_b.norm_squared()).sum::<f64>() / 6.0;
    (a, b)
}
fn run(obs: &[Observation]) -> CalibrationEstimate {
    calibrate(obs, &CalibParams::default()).expect("calibrates")
}
/// The default rig seen through `image`, with a renderer and vision.
struct Rig {
    s: Scenario,
    renderer: Renderer,
    look: PatternLook,
    cam: jointfree_scene::Camera,
    pat: jointfree_scene::Pattern,
    vp: jointfree_vision::VisionParams,
}

impl Rig {
    fn new(image: ImageSpec) -> Self {
        let s = Scenario { image, ..Scenario::default_scenario() };
        let renderer = Renderer::new(&s.camera_model()).unwrap();
        let (look, cam, pat) = (PatternLook::from_scenario(&s), s.camera_model(), s.pattern());
        Self { s, renderer, look, cam, pat, vp: jointfree_vision::VisionParams::default() }
    }
}

/// The 64 limit poses at 10 µm stops, data set `seed`.
fn limits(s: &Scenario, seed: u64) -> jointfree_calib::synth::SynthData {
    limit_observations(&s.true_model(), &s.true_limits(), &s.home_pose(), &SynthSpec { limit_repeatability: 1e-5, seed, ..SynthSpec::default() }).unwrap()
}


/// Per image effect, over DIAG_SEEDS data sets: joint-free A/B over the
/// true-pose floor from vision's poses (`vis`), from the truth moved by
/// draws of vision's own covariance (`syn`), from vision's errors less
/// their mean (`debias`), and the calibration's own σ over the floor's
/// error (`pred`); the pose χ² and the mean error's χ² (`bias z`).
fn split_by_image_effect() {
    let base = Scenario::sharp_scenario().image;
    let real = Scenario::default_scenario().image;
    let only = std::env::var("DIAG_ONLY").ok();
    let variants: Vec<(&str, ImageSpec)> = vec![
        ("sharp", base.clone()),
        ("default", real.clone()),
        ("blur", ImageSpec { blur_sigma: real.blur_sigma, ..base.clone() }),
        ("vignet", ImageSpec { vignetting: real.vignetting, ..base.clone() }),
        ("shot", ImageSpec { full_well: real.full_well, ..base.clone() }),
        ("blur+shot", ImageSpec { blur_sigma: real.blur_sigma, full_well: real.full_well, ..base.clone() }),
        ("blur+vig", ImageSpec { blur_sigma: real.blur_sigma, vignetting: real.vignetting, ..base.clone() }),
        ("real-novig", ImageSpec { vignetting: 0.0, ..real.clone() }),
    ];
    let seeds: u64 = std::env::var("DIAG_SEEDS").ok().and_then(|s| s.parse().ok()).unwrap_or(8);
    for (name, image) in variants {
        if only.as_deref().is_some_and(|o| !o.split(',').any(|x| x == name)) {
            continue;
        }
        let Rig { s, mut renderer, look, cam, pat, vp } = Rig::new(image);
        let mut acc = [(0.0f64, 0.0f64); 5];
        let mut per = Vec::new();
        let mut all_err = Vec::new();
        let mut all_cov = Vec::new();
        let mut chis = Vec::new();
        for seed in 0..seeds {
            let d = limits(&s, seed);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1000 + seed);
            let mut obs = vec![];
            let mut syn = vec![];
            let mut debias_in = vec![];
            let mut chi = 0.0;
            let mut errs = vec![];
            for (k, (o, truth)) in d.observations.iter().zip(&d.true_poses).enumerate() {
                let frame = renderer.render_pattern(&look, truth, &s.image, seed * 1000 + k as u64).unwrap();
                let est = jointfree_vision::locate_pattern(&frame.image, &cam, &pat, &vp).unwrap();
                let sp = jointfree_rig::SensorPose::from_estimate(s.camera.configuration, &est);
                let (cp, cov) = (sp.fixed_from_mobile, sp.covariance.unwrap());
                let e = jointfree_kinematics::se3::translation_rotation_error(&cp, truth);
                let c2 = (e.transpose() * cov.try_inverse().unwrap() * e)[0];
                chi += c2 / 64.0;
                chis.push(c2);
                let l = cov.cholesky().unwrap().l();
                let n = l * Vector6::from_fn(|_, _| StandardNormal.sample(&mut rng));
                syn.push(Observation { fixed_from_mobile: jointfree_kinematics::se3::perturb_translation_rotation(truth, &n), covariance: Some(cov), ..o.clone() });
                obs.push(Observation { fixed_from_mobile: cp, covariance: Some(cov), ..o.clone() });
                debias_in.push((o.clone(), *truth, e, cov));
                errs.push(e);
                all_err.push(e);
                all_cov.push(cov);
            }
            // bias of this draw
            let m: Vector6<f64> = errs.iter().sum::<Vector6<f64>>() / 64.0;
            let cbar: Matrix6<f64> = obs.iter().map(|o| o.covariance.unwrap()).sum::<Matrix6<f64>>() / 64.0;
            let zb = (m.transpose() * (cbar / 64.0).try_inverse().unwrap() * m)[0];
            // vision errors with this draw's mean removed
            let deb: Vec<Observation> = debias_in.iter().map(|(o, t, e, c)| Observation { fixed_from_mobile: jointfree_kinematics::se3::perturb_translation_rotation(t, &(e - m)), covariance: Some(*c), ..o.clone() }).collect();
            let f = run(&d.with_true_poses());
            let v = run(&obs);
            let sy = run(&syn);
            let db = run(&deb);
            let (ef, ev, es, ed) = (sq_errors(&f, &s), sq_errors(&v, &s), sq_errors(&sy, &s), sq_errors(&db, &s));
            let (pf, pv) = (pred(&f), pred(&v));
            for (i, x) in [ef, ev, es, ed, pv].iter().enumerate() {
                acc[i].0 += x.0;
                acc[i].1 += x.1;
            }
            let _ = pf;
            per.push(format!(
                "s{seed}: chi {chi:.2} biasz {zb:.1} vis {:.2}/{:.2} syn {:.2}/{:.2} debias {:.2}/{:.2} pred {:.2}/{:.2} | mean err um/urad {:.2} {:.2} {:.2} {:.1} {:.1} {:.1}",
                (ev.0 / ef.0).sqrt(), (ev.1 / ef.1).sqrt(), (es.0 / ef.0).sqrt(), (es.1 / ef.1).sqrt(), (ed.0 / ef.0).sqrt(), (ed.1 / ef.1).sqrt(),
                (pv.0 / ef.0).sqrt(), (pv.1 / ef.1).sqrt(),
                m[0] * 1e6, m[1] * 1e6, m[2] * 1e6, m[3] * 1e6, m[4] * 1e6, m[5] * 1e6
            ));
        }
        let ratio = |i: usize| ((acc[i].0 / acc[0].0).sqrt(), (acc[i].1 / acc[0].1).sqrt());
        // overall bias
        let n = all_err.len() as f64;
        let m: Vector6<f64> = all_err.iter().sum::<Vector6<f64>>() / n;
        let cbar: Matrix6<f64> = all_cov.iter().sum::<Matrix6<f64>>() / n;
        let zb = (m.transpose() * (cbar / n).try_inverse().unwrap() * m)[0];
        // empirical covariance vs reported
        let ec: Matrix6<f64> = all_err.iter().map(|e| (e - m) * (e - m).transpose()).sum::<Matrix6<f64>>() / n;
        let sd = |c: &Matrix6<f64>| Vector6::from_fn(|i, _| c[(i, i)].sqrt());
        chis.sort_by(f64::total_cmp);
        let mean_chi = chis.iter().sum::<f64>() / n;
        let var_chi = chis.iter().map(|c| (c - mean_chi).powi(2)).sum::<f64>() / n;
        println!("== {name}: vis {:.2?} syn {:.2?} debias {:.2?} pred {:.2?}", ratio(1), ratio(2), ratio(3), ratio(4));
        println!("   chi2/pose mean {mean_chi:.2} var {var_chi:.1} (12 expected) median {:.2} p99 {:.1} max {:.1}; overall bias z {zb:.1} (6 exp.)", chis[chis.len() / 2], chis[(chis.len() * 99) / 100], chis[chis.len() - 1]);
        println!("   mean err um/urad {:.3?}", (m * 1e6).as_slice());
        println!("   sd emp  um/urad {:.3?}", (sd(&ec) * 1e6).as_slice());
        println!("   sd rep  um/urad {:.3?}", (sd(&cbar) * 1e6).as_slice());
        for p in per {
            println!("   {p}");
        }
    }
}

/// Noise-free (16-bit) renders of one set of limit poses: centroid and pose
/// errors against the truth, per effect.
fn centroid_bias() {
    let base = ImageSpec { read_noise: 0.0, full_well: 0.0, bit_depth: 16, ..Scenario::sharp_scenario().image };
    let variants: Vec<(&str, ImageSpec)> = vec![
        ("sharp", base.clone()),
        ("sharp+vig", ImageSpec { vignetting: 0.2, ..base.clone() }),
        ("blur", ImageSpec { blur_sigma: 0.7, ..base.clone() }),
        ("blur+vig", ImageSpec { blur_sigma: 0.7, vignetting: 0.2, ..base.clone() }),
    ];
    for (name, image) in variants {
        let Rig { s, mut renderer, look, cam, pat, vp } = Rig::new(image);
        let d = limits(&s, 0);
        let (mut rad, mut tan, mut sq, mut n) = (0.0, 0.0, 0.0, 0.0);
        let mut perr = Vec::new();
        let mut by_dot = vec![(0.0f64, 0.0f64); pat.dots.len()];
        for (k, truth) in d.true_poses.iter().enumerate() {
            let frame = renderer.render_pattern(&look, truth, &s.image, k as u64).unwrap();
            let est = jointfree_vision::locate_pattern(&frame.image, &cam, &pat, &vp).unwrap();
            for dd in &est.dots {
                let p = jointfree_vision::project_disc(&cam, truth, &pat.dots[dd.id]).unwrap();
                let e = dd.centroid - p.centroid;
                let rv = nalgebra::Vector2::new(p.centroid.x - cam.cx, p.centroid.y - cam.cy);
                let u = rv / rv.norm().max(1e-9);
                rad += e.dot(&u);
                tan += e.x * (-u.y) + e.y * u.x;
                sq += e.norm_squared();
                n += 1.0;
                by_dot[dd.id].0 += e.dot(&u) / 64.0;
                by_dot[dd.id].1 += rv.norm() / 64.0;
            }
            let cp = est.camera_from_pattern;
            perr.push(jointfree_kinematics::se3::translation_rotation_error(&cp, truth) * 1e6);
        }
        let m: Vector6<f64> = perr.iter().sum::<Vector6<f64>>() / 64.0;
        let sdv = Vector6::from_fn(|i, _| (perr.iter().map(|e| (e[i] - m[i]).powi(2)).sum::<f64>() / 63.0).sqrt());
        println!("== {name}: centroid err mean radial {:.5} px, tangential {:.5}, rms {:.5}", rad / n, tan / n, (sq / n).sqrt());
        println!("   per dot (radial err px @ r px): {:?}", by_dot.iter().map(|(a, b)| format!("{a:.4}@{b:.0}")).collect::<Vec<_>>());
        println!("   pose err mean um/urad {:.2?}  sd over poses {:.2?}", m.as_slice(), sdv.as_slice());
    }
}

/// Per-pose systematic error: each limit pose rendered with DIAG_REPS
/// noise draws; the χ² of each pose's mean error against its covariance /
/// reps (6 where vision has no bias at that pose).
fn pose_bias() {
    let real = Scenario::default_scenario().image;
    let reps: u64 = std::env::var("DIAG_REPS").ok().and_then(|s| s.parse().ok()).unwrap_or(12);
    let mut variants: Vec<(&str, ImageSpec)> = vec![("default", real.clone()), ("real-novig", ImageSpec { vignetting: 0.0, ..real.clone() })];
    if let Ok(v) = std::env::var("DIAG_VIG") {
        variants = vec![("default", ImageSpec { vignetting: v.parse().unwrap(), ..real.clone() })];
    }
    for (name, image) in variants {
        let Rig { s, mut renderer, look, cam, pat, vp } = Rig::new(image);
        let d = limits(&s, 0);
        let mut means = Vec::new();
        let mut noise_var = Vector6::zeros();
        let mut cov_sum = Matrix6::zeros();
        let mut chi_bias = 0.0;
        for (k, truth) in d.true_poses.iter().enumerate() {
            let mut es = Vec::new();
            let mut cbar = Matrix6::zeros();
            let track = std::env::var("DIAG_TRACK").is_ok();
            let mut tracker = jointfree_vision::Tracker::new(cam, pat.clone(), vp.clone());
            if track {
                let frame = renderer.render_pattern(&look, truth, &s.image, 9_000_000 + k as u64).unwrap();
                tracker.update(&frame.image).unwrap();
            }
            for r in 0..reps {
                let frame = renderer.render_pattern(&look, truth, &s.image, 7_000_000 + r * 1000 + k as u64).unwrap();
                let est = if track {
                    tracker.set_pose(*truth);
                    let e = tracker.update(&frame.image).unwrap();
                    assert_eq!(e.mode, jointfree_vision::PoseSource::Tracking);
                    e
                } else {
                    jointfree_vision::locate_pattern(&frame.image, &cam, &pat, &vp).unwrap()
                };
                let sp = jointfree_rig::SensorPose::from_estimate(s.camera.configuration, &est);
                let cp = sp.fixed_from_mobile;
                cbar += sp.covariance.unwrap() / reps as f64;
                es.push(jointfree_kinematics::se3::translation_rotation_error(&cp, truth));
            }
            let m: Vector6<f64> = es.iter().sum::<Vector6<f64>>() / reps as f64;
            for e in &es {
                noise_var += (e - m).component_mul(&(e - m)) / ((reps - 1) as f64 * 64.0);
            }
            // bias χ² of this pose: m against cbar/reps
            chi_bias += (m.transpose() * (cbar / reps as f64).try_inverse().unwrap() * m)[0] / 64.0;
            cov_sum += cbar / 64.0;
            means.push(m);
        }
        let mm: Vector6<f64> = means.iter().sum::<Vector6<f64>>() / 64.0;
        let bias_var = means.iter().map(|m| (m - mm).component_mul(&(m - mm))).sum::<Vector6<f64>>() / 63.0;
        let sys_var = bias_var - noise_var / reps as f64;
        println!("== {name} ({reps} draws a pose): χ² of the per-pose mean error vs cov/reps: {chi_bias:.2} (6 if no per-pose bias)");
        println!("   overall mean um/urad {:.2?}", (mm * 1e6).as_slice());
        println!("   noise sd        {:.2?}", noise_var.map(|v| v.sqrt() * 1e6).as_slice());
        println!("   reported sd     {:.2?}", Vector6::from_fn(|i, _| cov_sum[(i, i)].sqrt() * 1e6).as_slice());
        println!("   systematic sd over poses {:.2?}", sys_var.map(|v| v.max(0.0).sqrt() * 1e6).as_slice());
        // correlate the per-pose bias with the pose's translation (image position)
        let ts: Vec<Vector3<f64>> = d.true_poses.iter().map(|p| p.translation.vector).collect();
        let tm: Vector3<f64> = ts.iter().sum::<Vector3<f64>>() / 64.0;
        let tsd = Vector3::from_fn(|i, _| (ts.iter().map(|t| (t[i] - tm[i]).powi(2)).sum::<f64>() / 63.0).sqrt());
        println!("   pose translation sd over the 64 poses mm {:.2?}", (tsd * 1e3).as_slice());
        for k in 0..8 {
            println!("   pose {k}: t {:.2?} mm bias um/urad {:.2?}", (ts[k] * 1e3).as_slice(), (means[k] * 1e6).as_slice());
        }
    }
}

/// Detection time on the default scenario's limit images, and without
/// each of its image effects.
fn detect_time() {
    let real = Scenario::default_scenario().image;
    let variants = [
        ("default", real.clone()),
        ("real-novig", ImageSpec { vignetting: 0.0, ..real.clone() }),
        ("real-noshot", ImageSpec { full_well: 0.0, ..real.clone() }),
        ("blur-only", ImageSpec { vignetting: 0.0, full_well: 0.0, ..real.clone() }),
        ("sharp", Scenario::sharp_scenario().image),
    ];
    for (name, image) in variants {
        let Rig { s, mut renderer, look, cam, pat, vp } = Rig::new(image);
        let d = limits(&s, 0);
        let frames: Vec<_> = d.true_poses.iter().enumerate().map(|(k, t)| renderer.render_pattern(&look, t, &s.image, k as u64).unwrap().image).collect();
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            let t0 = std::time::Instant::now();
            for f in &frames {
                jointfree_vision::locate_pattern(f, &cam, &pat, &vp).unwrap();
            }
            best = best.min(t0.elapsed().as_secs_f64() / frames.len() as f64);
        }
        println!("{name}: locate_pattern {:.2} ms a frame (best of 3 over 64 frames)", best * 1e3);
    }
}

fn main() {
    let which = std::env::args().nth(1).unwrap_or_default();
    match which.as_str() {
        "split_by_image_effect" => split_by_image_effect(),
        "centroid_bias" => centroid_bias(),
        "pose_bias" => pose_bias(),
        "detect_time" => detect_time(),
        other => {
            eprintln!("calib_diag: unknown measurement `{other}`: split_by_image_effect, centroid_bias, pose_bias or detect_time");
            std::process::exit(2);
        }
    }
}
