//! Acceptance of the pipeline on analytic CPU images (`synthetic`: exact
//! supersampled discs through the lens, σ = 2 grey levels of read noise),
//! so that it is checked even where no GPU adapter exists. The same
//! properties are checked on the GPU renderer's images in `render_acceptance.rs`.

mod common;

use std::sync::OnceLock;

use common::*;
use jointfree_kinematics::se3::pose_distance;
use jointfree_scene::{GrayImage, Scenario};
use jointfree_vision::synthetic::{render_ideal, to_image, SyntheticParams};
use jointfree_vision::geometry::centroid_crb;
use jointfree_vision::{locate_pattern, CentroidMethod, PoseSource, Tracker, VisionError, VisionParams};
use nalgebra::{Translation3, Vector3};

fn look(s: &Scenario) -> SyntheticParams {
    SyntheticParams { plate_level: s.pattern.plate_level, dot_level: s.pattern.dot_level, noise_sigma: s.image.read_noise, ..Default::default() }
}

/// The image-noise draw: `JOINTFREE_SEED=K` adds K x 10 000 to every
/// image's noise seed (the bounds below come from the spread over K).
fn draw() -> u64 {
    jointfree_figures::noise_draw() * 10_000
}

fn contrast(s: &Scenario) -> f64 {
    (s.pattern.plate_level - s.pattern.dot_level).abs() * 255.0
}

/// The goal was 0.01 px. Over 8 noise draws (`JOINTFREE_SEED=0..7`) the
/// corrected centroids are 0.00216-0.00243 px RMS on the default pattern
/// (mean 0.00225, sd 0.00008) and 0.00275-0.00288 px on the dense one (mean
/// 0.00281, sd 0.00005): the bounds are each mean + 4 sd. Mutation: the
/// uncorrected centroid (the bias left in) is 0.068 / 0.034 px.
#[test]
fn centroids_after_bias_correction_hold_their_measured_accuracy() {
    for (s, bound) in [(Scenario::default_scenario(), 0.0026), (Scenario::dense_scenario(), 0.0030)] {
        let (cam, pat) = (s.camera_model(), s.pattern());
        let p = look(&s);
        let (mut se, mut sb, mut n) = (0.0, 0.0, 0usize);
        for (k, pose) in sweep(&s).iter().enumerate() {
            let (ideal, truth) = render_ideal(&cam, &pat, pose, &p);
            let img = to_image(&ideal, cam.width, cam.height, &p, draw() + 100 + k as u64);
            let est = locate_pattern(&img, &cam, &pat, &VisionParams::default()).unwrap_or_else(|e| panic!("{}: pose {k}: {e}", s.name));
            assert_eq!(est.dots_identified, pat.dots.len(), "{}: pose {k}", s.name);
            for d in &est.dots {
                let t = &truth[d.id];
                se += (d.corrected() - t.center_px).norm_squared();
                sb += (d.centroid - t.center_px).norm_squared();
                n += 1;
            }
        }
        let rms = (se / n as f64).sqrt();
        let raw = (sb / n as f64).sqrt();
        eprintln!("{}: centroid error vs true projected centre over {n} dots: {rms:.5} px RMS after bias correction, {raw:.5} px before", s.name);
        assert!(rms <= bound, "{}: {rms} px RMS > {bound} px", s.name);
        assert!(raw > 2.0 * rms, "{}: the perspective bias ({raw} px) should dwarf the corrected error ({rms} px)", s.name);
    }
}

/// Efficiency of the corrected and the uncorrected pose over poses x seeds.
struct PoseStats {
    corrected: Efficiency,
    /// The error measured by the covariance the estimate reports.
    reported: Efficiency,
    uncorrected: Efficiency,
    /// Tilted poses only.
    corrected_tilted: Efficiency,
    uncorrected_tilted: Efficiency,
    trials: usize,
}

fn pose_stats(s: &Scenario) -> PoseStats {
    let (cam, pat) = (s.camera_model(), s.pattern());
    let p = look(s);
    let sigma = pixel_sigma(s.image.read_noise);
    let poses = [pose_at(s, 0.0, 0.0, 10.0, Vector3::zeros()), pose_at(s, 25.0, 30.0, -40.0, Vector3::new(0.02, 0.01, 0.0)), pose_at(s, 40.0, 110.0, 70.0, Vector3::new(-0.02, 0.02, -0.02))];
    let mut st = PoseStats { corrected: Efficiency::default(), reported: Efficiency::default(), uncorrected: Efficiency::default(), corrected_tilted: Efficiency::default(), uncorrected_tilted: Efficiency::default(), trials: 0 };
    for (k, pose) in poses.iter().enumerate() {
        let (ideal, _) = render_ideal(&cam, &pat, pose, &p);
        let all: Vec<usize> = (0..pat.dots.len()).collect();
        let bound = pose_crb(&cam, &pat, pose, &all, contrast(s), sigma);
        for seed in 0..12u64 {
            let img = to_image(&ideal, cam.width, cam.height, &p, 1000 * k as u64 + seed);
            let est = locate_pattern(&img, &cam, &pat, &VisionParams::default()).unwrap_or_else(|e| panic!("{}: pose {k} seed {seed}: {e}", s.name));
            let e = error_vector(&est.camera_from_pattern, pose);
            let u = error_vector(&est.diagnostics.uncorrected, pose);
            st.corrected.add(&e, &bound);
            st.reported.add(&e, &est.covariance_tvec_rvec);
            st.uncorrected.add(&u, &bound);
            if k > 0 {
                st.corrected_tilted.add(&e, &bound);
                st.uncorrected_tilted.add(&u, &bound);
            }
            st.trials += 1;
        }
    }
    st
}

fn stats(dense: bool) -> &'static PoseStats {
    static NINE: OnceLock<PoseStats> = OnceLock::new();
    static DENSE: OnceLock<PoseStats> = OnceLock::new();
    if dense {
        DENSE.get_or_init(|| pose_stats(&Scenario::dense_scenario()))
    } else {
        NINE.get_or_init(|| pose_stats(&Scenario::default_scenario()))
    }
}

/// Mutation: the fit's covariance left in the perturbation's coordinates,
/// not mapped to (tvec, rvec) (no `g Σ gᵀ` in pose.rs), gives error /
/// reported covariance 155.8 (bounds 0.7-1.4): fails. (Leaving out the
/// left-Jacobian step to (δt, δθ) does not: this compares in (tvec, rvec).)
#[test]
fn pose_error_is_within_1_2x_of_the_cramer_rao_bound() {
    for dense in [false, true] {
        let st = stats(dense);
        let r = st.corrected.ratio();
        eprintln!("{} pattern: pose error / Cramér-Rao bound = {r:.3} over {} trials (uncorrected: {:.3})", if dense { "dense" } else { "9-dot" }, st.trials, st.uncorrected.ratio());
        assert!(r <= 1.2, "pose error is {r:.3} x the bound (limit 1.2)");
        // The covariance the estimate reports describes its actual error.
        let c = st.reported.ratio();
        eprintln!("  error / reported covariance = {c:.3}");
        assert!((0.7..1.4).contains(&c), "reported covariance off by {c:.3}");
    }
}

/// Mutation: the bias correction off by default (pose.rs `PoseParams`)
/// gives 70.99x the bound with and without it (the test wants 1.5x apart): fails.
#[test]
fn bias_correction_measurably_improves_the_pose() {
    for dense in [false, true] {
        let st = stats(dense);
        let (c, u) = (st.corrected_tilted.ratio(), st.uncorrected_tilted.ratio());
        eprintln!("{} pattern, tilted poses: pose error / bound {c:.3} with bias correction, {u:.3} without", if dense { "dense" } else { "9-dot" });
        assert!(u > 1.5 * c, "the correction should clearly help: {u:.3} without vs {c:.3} with");
    }
}

fn hidden_set(n: usize, count: usize, include: Option<usize>, exclude: Option<usize>, seed: u64) -> Vec<usize> {
    let mut g = jointfree_vision::synthetic::Gaussian::new(seed);
    let mut ids: Vec<usize> = include.into_iter().collect();
    while ids.len() < count {
        let k = ((g.sample().abs() * 1e6) as usize) % n;
        if !ids.contains(&k) && Some(k) != exclude {
            ids.push(k);
        }
    }
    ids
}

/// Over 8 noise draws (`JOINTFREE_SEED=0..7`) the ratio to the bound of
/// the visible dots is 0.88-1.12 (mean 1.02, sd 0.09) with 3 of 9 hidden
/// and 0.90-1.19 (mean 1.05, sd 0.13) with 15 of 49: eight frames a draw
/// make it spread; the bounds are each mean + 4 sd (1.4 / 1.6; the goal
/// was 2). Mutation: the bias subtracted from the model instead of added
/// (pose.rs `gauss_newton`) gives 86.7x the bound (limit 1.4): fails.
#[test]
fn thirty_percent_hidden_holds_its_measured_ratio_to_the_bound() {
    for (s, limit) in [(Scenario::default_scenario(), 1.4), (Scenario::dense_scenario(), 1.6)] {
        let (cam, pat) = (s.camera_model(), s.pattern());
        let n = pat.dots.len();
        let hide = (0.3 * n as f64).round() as usize;
        let marker = pat.dots.iter().enumerate().max_by(|a, b| a.1.r.total_cmp(&b.1.r)).map(|x| x.0).expect("marker");
        let sigma = pixel_sigma(s.image.read_noise);
        let mut eff = Efficiency::default();
        let mut ambiguous = 0;
        for (k, pose) in sweep(&s).iter().enumerate().take(8) {
            let marker_hidden = k % 2 == 1;
            let hidden = hidden_set(n, hide, marker_hidden.then_some(marker), (!marker_hidden).then_some(marker), 77 + k as u64);
            let p = SyntheticParams { hidden: hidden.clone(), ..look(&s) };
            let (ideal, _) = render_ideal(&cam, &pat, pose, &p);
            let img = to_image(&ideal, cam.width, cam.height, &p, draw() + 500 + k as u64);
            let visible: Vec<usize> = (0..n).filter(|i| !hidden.contains(i)).collect();
            let bound = pose_crb(&cam, &pat, pose, &visible, contrast(&s), sigma);
            let est = match locate_pattern(&img, &cam, &pat, &VisionParams::default()) {
                Ok(e) => {
                    assert!(!marker_hidden || s.name == "dense", "{}: marker hidden, a symmetric grid: detection cannot know the rotation, yet returned a pose", s.name);
                    e
                }
                Err(VisionError::Ambiguous { .. }) if marker_hidden => {
                    ambiguous += 1;
                    // Tracking knows the rotation from the previous frame.
                    track_from_near(&img, &cam, &pat, pose).unwrap_or_else(|e| panic!("{}: pose {k}: tracking with the marker hidden: {e}", s.name))
                }
                Err(e) => panic!("{}: pose {k}, hidden {hidden:?}: {e}", s.name),
            };
            let mut ids = ids_of(&est);
            ids.sort();
            assert_eq!(ids, visible, "{}: pose {k}: identified set", s.name);
            eff.add(&error_vector(&est.camera_from_pattern, pose), &bound);
        }
        eprintln!("{}: {hide} of {n} dots hidden: pose error / bound = {:.3} over 8 frames ({ambiguous} ambiguous in detection, posed by tracking)", s.name, eff.ratio());
        assert!(eff.ratio() <= limit, "{}: {:.3} x the bound with 30 % hidden (limit {limit})", s.name, eff.ratio());
    }
}

#[test]
fn too_few_dots_or_out_of_view_is_an_error_never_a_pose() {
    let s = Scenario::default_scenario();
    let (cam, pat) = (s.camera_model(), s.pattern());
    let home = s.camera_from_pattern(&s.home_pose());
    let params = VisionParams::default();
    // Only 3 dots drawn.
    let p = SyntheticParams { hidden: vec![0, 1, 2, 4, 6, 8], ..look(&s) };
    let (img, _) = jointfree_vision::synthetic::render(&cam, &pat, &home, &p);
    let e = locate_pattern(&img, &cam, &pat, &params).expect_err("3 dots cannot give a pose");
    assert!(matches!(e, VisionError::TooFewDots { .. } | VisionError::TooFewIdentified { .. }), "{e}");
    // The pattern beside the image, and mostly out of it (3 dots in view).
    for (dx, max_ok) in [(0.6, 0usize), (0.325, 3)] {
        let pose = Translation3::new(dx, 0.0, 0.0) * home;
        let (img, truth) = jointfree_vision::synthetic::render(&cam, &pat, &pose, &look(&s));
        assert!(truth.iter().filter(|t| t.visible).count() <= max_ok);
        let r = locate_pattern(&img, &cam, &pat, &params);
        assert!(r.is_err(), "pattern out of view (shift {dx} m) gave a pose");
    }
    // A blank image, and one of the wrong size.
    let blank = GrayImage { data: vec![200; (cam.width * cam.height) as usize], ..GrayImage::new(cam.width, cam.height, 255) };
    assert!(locate_pattern(&blank, &cam, &pat, &params).is_err());
    let small = GrayImage::new(64, 48, 255);
    assert!(matches!(locate_pattern(&small, &cam, &pat, &params), Err(VisionError::ImageSize { .. })));
}

/// Mutation: a rival identification counted only when it beats the best
/// by the contention margin (identify.rs) poses hidden [8, 0, 1, 5, 6]
/// 120 000σ off: fails.
#[test]
fn random_occlusions_give_the_right_pose_or_an_error() {
    let s = Scenario::default_scenario();
    let (cam, pat) = (s.camera_model(), s.pattern());
    let sigma = pixel_sigma(s.image.read_noise);
    let (mut ok, mut err) = (0, 0);
    for k in 0..16u64 {
        let count = (k % 7) as usize + 1;
        let hidden = hidden_set(pat.dots.len(), count, None, None, 900 + k);
        let pose = sweep(&s)[(k as usize) % 10];
        let p = SyntheticParams { hidden: hidden.clone(), seed: k, ..look(&s) };
        let (img, _) = jointfree_vision::synthetic::render(&cam, &pat, &pose, &p);
        match locate_pattern(&img, &cam, &pat, &VisionParams::default()) {
            Ok(est) => {
                let visible: Vec<usize> = (0..pat.dots.len()).filter(|i| !hidden.contains(i)).collect();
                let bound = pose_crb(&cam, &pat, &pose, &visible, contrast(&s), sigma);
                let mut e = Efficiency::default();
                e.add(&error_vector(&est.camera_from_pattern, &pose), &bound);
                assert!(e.ratio() < 5.0, "hidden {hidden:?}: a pose {:.1} σ off", e.ratio());
                ok += 1;
            }
            Err(_) => err += 1,
        }
    }
    eprintln!("random occlusions: {ok} right poses, {err} errors, 0 wrong poses");
    assert!(ok >= 6);
}

/// Mutation: the tracked dots taken at their predicted positions
/// (tracker.rs `track`) loses tracking at frame 2 (Detection for Tracking): fails.
#[test]
fn tracker_follows_a_path_and_recovers_from_a_jump() {
    let s = Scenario::dense_scenario();
    let (cam, pat) = (s.camera_model(), s.pattern());
    let mut t = Tracker::new(cam, pat.clone(), VisionParams::default());
    let mut max_err: (f64, f64) = (0.0, 0.0);
    for k in 0..20 {
        let a = k as f64 / 19.0;
        let pose = pose_at(&s, 30.0 * a, 45.0, 20.0 * a, Vector3::new(0.02 * a, -0.01 * a, 0.01 * a));
        let (img, _) = jointfree_vision::synthetic::render(&cam, &pat, &pose, &SyntheticParams { seed: k, ..look(&s) });
        let est = t.update(&img).unwrap_or_else(|e| panic!("frame {k}: {e}"));
        assert_eq!(est.mode, if k == 0 { PoseSource::Detection } else { PoseSource::Tracking }, "frame {k}");
        let (dt, dr) = pose_distance(&est.camera_from_pattern, &pose);
        max_err = (max_err.0.max(dt), max_err.1.max(dr));
    }
    eprintln!("tracking 20 frames: max error {:.4} mm, {:.4} mrad", max_err.0 * 1e3, max_err.1 * 1e3);
    assert!(max_err.0 < 5e-5 && max_err.1 < 5e-4);
    // A jump far beyond the search windows: detection takes over.
    let pose = pose_at(&s, 10.0, 200.0, 120.0, Vector3::new(-0.05, 0.04, 0.0));
    let (img, _) = jointfree_vision::synthetic::render(&cam, &pat, &pose, &look(&s));
    let est = t.update(&img).expect("after the jump");
    assert_eq!(est.mode, PoseSource::Detection);
    let (dt, dr) = pose_distance(&est.camera_from_pattern, &pose);
    assert!(dt < 5e-5 && dr < 5e-4, "after the jump: {dt} m, {dr} rad");
}

/// The centroid estimators measured against each other and the bound, on
/// the same images: the default (edge model) is the most accurate.
/// Mutation: the edge-model fit kept only when it moved the centroid by
/// more than 0.5 px instead of less (centroid.rs) gives 1.067 against the edge
/// band's 1.060 (the default must be best): fails, under the 1.2 bound.
#[test]
fn centroid_methods_compared_the_default_is_best() {
    let s = Scenario::default_scenario();
    let (cam, pat) = (s.camera_model(), s.pattern());
    let p = look(&s);
    let sigma = pixel_sigma(s.image.read_noise);
    let pose = pose_at(&s, 30.0, 30.0, -40.0, Vector3::new(0.02, 0.01, 0.0));
    let (ideal, truth) = render_ideal(&cam, &pat, &pose, &p);
    let imgs: Vec<GrayImage> = (0..10u64).map(|k| to_image(&ideal, cam.width, cam.height, &p, 40 + k)).collect();
    let mut ratios = Vec::new();
    for method in [CentroidMethod::EdgeModel, CentroidMethod::EdgeBand, CentroidMethod::GreyWeighted, CentroidMethod::Binary] {
        let mut vp = VisionParams::default();
        vp.dots.centroid.method = method;
        let (mut m, mut n) = (0.0, 0usize);
        for img in &imgs {
            let est = locate_pattern(img, &cam, &pat, &vp).unwrap_or_else(|e| panic!("{method:?}: {e}"));
            for d in &est.dots {
                let e = d.corrected() - truth[d.id].center_px;
                let crb = centroid_crb(&cam, &pose, &pat.dots[d.id], contrast(&s), sigma).expect("bound");
                m += (e.transpose() * crb.try_inverse().expect("invertible") * e)[0] / 2.0;
                n += 1;
            }
        }
        let r = (m / n as f64).sqrt();
        eprintln!("{method:?}: centroid error / Cramér-Rao bound {r:.3}");
        ratios.push(r);
    }
    assert!(ratios[0] <= 1.2, "edge model at {:.3} x the bound", ratios[0]);
    assert!(ratios[0] < ratios[1] && ratios[1] < ratios[2] && ratios[2] < ratios[3], "{ratios:?}");
}

/// Mutation: the clipped-pixel test at 255 instead of the image's
/// `max_value` (centroid.rs `coverage`) finds no dot in the 16-bit image: fails.
#[test]
fn sixteen_bit_images_and_bright_dots_on_a_plate_are_posed() {
    let s = Scenario::dense_scenario();
    let (cam, mut pat) = (s.camera_model(), s.pattern());
    let pose = pose_at(&s, 30.0, 200.0, 33.0, Vector3::new(0.01, 0.0, 0.0));
    for (bright, bits) in [(false, 16), (true, 8), (true, 16)] {
        let mut p = SyntheticParams { bit_depth: bits, ..look(&s) };
        if bright {
            // Bright dots on a dark plate that does not fill the image.
            pat.polarity = jointfree_scene::Polarity::Bright;
            p = SyntheticParams { plate_level: 0.12, dot_level: 0.9, plate_half_size: Some((0.09, 0.09)), background_level: 0.55, ..p };
        }
        let (img, _) = jointfree_vision::synthetic::render(&cam, &pat, &pose, &p);
        assert_eq!(img.max_value, if bits == 16 { 65535 } else { 255 });
        let est = locate_pattern(&img, &cam, &pat, &VisionParams::default()).unwrap_or_else(|e| panic!("bright {bright}, {bits} bits: {e}"));
        let (dt, dr) = pose_distance(&est.camera_from_pattern, &pose);
        assert_eq!(est.dots_identified, 49);
        assert!(dt < 3e-5 && dr < 3e-4, "bright {bright}, {bits} bits: {dt} m, {dr} rad");
    }
}
