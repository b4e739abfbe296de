//! Acceptance of the pipeline on the GPU renderer's images (headless wgpu,
//! Mesa's lavapipe here) against its ground truth, with each built-in
//! scenario's image effects: `default` and `dense` through the realistic
//! camera (blur σ 0.7 px, read and shot noise, vignetting, 8 bits), `sharp`
//! through an ideal lens (read noise σ = 2 grey levels, 8 bits). The bound
//! is the Cramér-Rao bound of each scenario's image formation
//! ([`jointfree_vision::bound`]), not the estimator's own covariance.
//! Without a GPU adapter these tests FAIL (they never skip): the analytic
//! CPU images of `synthetic_acceptance.rs` check the same properties.

mod common;

use common::*;
use jointfree_render::{PatternLook, Renderer};
use jointfree_scene::{Pattern, Scenario};
use jointfree_vision::{locate_pattern, VisionError, VisionParams};
use nalgebra::{Translation3, Vector3};

fn renderer(s: &Scenario) -> Renderer {
    Renderer::new(&s.camera_model()).unwrap_or_else(|e| panic!("no GPU adapter for the vision acceptance tests (lavapipe is expected here): {e}"))
}

/// The image-noise draw: `JOINTFREE_SEED=K` renders every frame with
/// another noise stream (the bounds below come from the spread over K = 0..8).
fn seed(frame: u64) -> u64 {
    let k: u64 = jointfree_figures::noise_draw();
    k * 10_000 + frame
}

/// What the scenario's camera does to the image, for the figures' text.
fn camera_words(s: &Scenario) -> &'static str {
    if s.image.blur_sigma > 0.0 {
        "realistic camera: blur 0.7 px, read and shot noise, vignetting, 8 bits"
    } else {
        "ideal lens: read noise σ = 2 grey levels, 8 bits"
    }
}

/// The scenarios the figures are measured on: the default and dense ones
/// (realistic camera) and the sharp variant, each with its centroid bound
/// and its limit with 30 % of the dots hidden.
fn scenarios() -> [Scenario; 3] {
    [Scenario::default_scenario(), Scenario::dense_scenario(), Scenario::sharp_scenario()]
}

/// Centroid error after bias correction against the true projected
/// centre, over 8 noise draws (`JOINTFREE_SEED=0..7`): on the default
/// scenario 0.00372-0.00407 px RMS (mean 0.00391, sd 0.00012), on the
/// dense one 0.00452-0.00485 (mean 0.00470, sd 0.00009), on the sharp
/// variant 0.00223-0.00240 (mean 0.00230, sd 0.00006): the bounds are each
/// mean + 4 sd (the goal is 0.01 px). The realistic camera's shot noise
/// and blur cost the centroid 1.7x. Mutation: dropping the bias correction
/// (`d.centroid` for `d.corrected()`) gives 0.068 px on the sharp variant.
#[test]
fn rendered_centroids_after_bias_correction_hold_their_measured_accuracy() {
    let mut figures = Vec::new();
    for (s, bound) in scenarios().into_iter().zip([0.0044, 0.0051, 0.0026]) {
        let mut r = renderer(&s);
        let look = PatternLook::from_scenario(&s);
        let (cam, pat) = (s.camera_model(), s.pattern());
        let (mut se, mut sb, mut n) = (0.0, 0.0, 0usize);
        for (k, pose) in sweep(&s).iter().enumerate() {
            let f = r.render_pattern(&look, pose, &s.image, seed(k as u64)).expect("render");
            let est = locate_pattern(&f.image, &cam, &pat, &VisionParams::default()).unwrap_or_else(|e| panic!("{}: pose {k}: {e}", s.name));
            assert_eq!(est.dots_identified, pat.dots.len(), "{}: pose {k}", s.name);
            for d in &est.dots {
                let t = f.truth.dots.iter().find(|t| t.id == d.id).expect("truth of the dot");
                se += (d.corrected() - t.center_px).norm_squared();
                sb += (d.centroid - t.center_px).norm_squared();
                n += 1;
            }
        }
        let rms = (se / n as f64).sqrt();
        let raw = (sb / n as f64).sqrt();
        eprintln!("[gpu] {}: centroid error vs true projected centre over {n} dots: {rms:.5} px RMS after bias correction, {raw:.5} px before", s.name);
        figures.push(
            jointfree_figures::figure!(format!("accuracy.vision.centroid.{}", s.name), rms)
                .what(format!("vision centroid after bias correction, tilts to 40° (`{}` scenario, {} dots; {})", s.name, pat.dots.len(), camera_words(&s)))
                .unit("px RMS")
                .digits(5)
                .at_most(bound, "mean + 4 sd over 8 noise draws")
                .goal_at_most(0.01)
                .note(format!("{raw:.3} px uncorrected")),
        );
        assert!(raw > 2.0 * rms, "{}: bias {raw} px vs corrected {rms} px", s.name);
    }
    jointfree_figures::check_all(figures);
}

/// The goal is 1.2x the Cramér-Rao bound of the image formation, and the
/// test holds it. Over 8 noise draws the ratio is 0.97-1.08 (mean 1.02)
/// on the default scenario, 0.97-1.08 (mean 1.02) on the dense one and
/// 1.04-1.18 (mean 1.08) on the sharp variant. (Before #14 the dense
/// pattern's sharp images gave 1.07-1.22, 2 draws past the goal.) Mutation: the bias subtracted from the
/// model instead of added (`project − bias` in pose.rs `gauss_newton`)
/// gives 116.0x the bound on the sharp variant (limit 1.2x): fails.
#[test]
fn rendered_pose_is_within_1_2x_of_the_bound_and_the_bias_correction_helps() {
    let mut figures = Vec::new();
    for s in scenarios() {
        let mut r = renderer(&s);
        let look = PatternLook::from_scenario(&s);
        let (cam, pat) = (s.camera_model(), s.pattern());
        let poses = [pose_at(&s, 0.0, 0.0, 10.0, Vector3::zeros()), pose_at(&s, 25.0, 30.0, -40.0, Vector3::new(0.02, 0.01, 0.0)), pose_at(&s, 40.0, 110.0, 70.0, Vector3::new(-0.02, 0.02, -0.02))];
        let (mut eff, mut unc) = (Efficiency::default(), Efficiency::default());
        for (k, pose) in poses.iter().enumerate() {
            let all: Vec<usize> = (0..pat.dots.len()).collect();
            let bound = image_bound(&s, pose, &all);
            for frame in 0..12u64 {
                let f = r.render_pattern(&look, pose, &s.image, seed(100 * k as u64 + frame)).expect("render");
                let est = locate_pattern(&f.image, &cam, &pat, &VisionParams::default()).unwrap_or_else(|e| panic!("{}: pose {k}: {e}", s.name));
                eff.add(&error_vector(&est.camera_from_pattern, pose), &bound);
                if k > 0 {
                    unc.add(&error_vector(&est.diagnostics.uncorrected, pose), &bound);
                }
            }
        }
        eprintln!("[gpu] {}: pose error / Cramér-Rao bound {:.3} over {} frames; tilted poses without bias correction {:.3}", s.name, eff.ratio(), eff.n, unc.ratio());
        figures.push(
            jointfree_figures::figure!(format!("accuracy.vision.pose_bound.{}", s.name), eff.ratio())
                .what(format!("vision pose error / Cramér-Rao bound of the image formation (`{}` scenario, {} dots, {} frames; {})", s.name, pat.dots.len(), eff.n, camera_words(&s)))
                .unit("x")
                .at_most(1.2, "the goal")
                .goal_at_most(1.2)
                .note(format!("{:.0}x without the bias correction", unc.ratio())),
        );
        assert!(unc.ratio() > 1.5 * eff.ratio(), "{}: the bias correction should clearly help", s.name);
    }
    jointfree_figures::check_all(figures);
}

fn without(pattern: &Pattern, hidden: &[usize]) -> Pattern {
    let mut p = pattern.clone();
    p.dots = pattern.dots.iter().enumerate().filter(|(i, _)| !hidden.contains(i)).map(|(_, d)| *d).collect();
    p
}

/// Over 8 noise draws the ratio to the image-formation bound of the
/// visible dots is 0.87-1.31 (mean 1.08, sd 0.16) with 3 of 9 dots hidden
/// on the default scenario and 0.95-1.20 (mean 1.07, sd 0.08) with 15 of
/// 49 on the dense one: six frames a draw make it spread; the bounds are
/// each mean plus 4 sd. The sharp variant's 1.8 is mean + 4 sd of its first
/// 8 draws (1.21 + 4 x 0.15, with the older sharp-edge bound); now 0.92-1.57
/// (mean 1.15, sd 0.20). Mutation: the bias subtracted from
/// the model instead of added (pose.rs `gauss_newton`) gives 78.5x the
/// bound with 3 of 9 hidden on the sharp variant (limit 1.8x): fails.
#[test]
fn rendered_with_30_percent_hidden_holds_its_measured_ratio_to_the_bound() {
    let mut figures = Vec::new();
    for (s, limit) in scenarios().into_iter().zip([1.72, 1.4, 1.8]) {
        let mut r = renderer(&s);
        let (cam, pat) = (s.camera_model(), s.pattern());
        let n = pat.dots.len();
        let hide = (0.3 * n as f64).round() as usize;
        let marker = pat.dots.iter().enumerate().max_by(|a, b| a.1.r.total_cmp(&b.1.r)).map(|x| x.0).expect("marker");
        let mut eff = Efficiency::default();
        for (k, pose) in sweep(&s).iter().enumerate().take(6) {
            let marker_hidden = k % 2 == 1;
            // Every third dot from an offset, the marker in or out.
            let mut hidden: Vec<usize> = (0..n).filter(|i| (i + k) % 3 == 0 && *i != marker).take(hide - marker_hidden as usize).collect();
            if marker_hidden {
                hidden.push(marker);
            }
            let look = PatternLook { pattern: without(&pat, &hidden), plate_level: s.pattern.plate_level, dot_level: s.pattern.dot_level };
            let f = r.render_pattern(&look, pose, &s.image, seed(700 + k as u64)).expect("render");
            let visible: Vec<usize> = (0..n).filter(|i| !hidden.contains(i)).collect();
            let bound = image_bound(&s, pose, &visible);
            let est = match locate_pattern(&f.image, &cam, &pat, &VisionParams::default()) {
                Ok(e) => e,
                Err(VisionError::Ambiguous { .. }) if marker_hidden => {
                    track_from_near(&f.image, &cam, &pat, pose).unwrap_or_else(|e| panic!("{}: pose {k}: tracking with the marker hidden: {e}", s.name))
                }
                Err(e) => panic!("{}: pose {k}, hidden {hidden:?}: {e}", s.name),
            };
            let mut ids = ids_of(&est);
            ids.sort();
            assert_eq!(ids, visible, "{}: pose {k}", s.name);
            eff.add(&error_vector(&est.camera_from_pattern, pose), &bound);
        }
        eprintln!("[gpu] {}: {hide} of {n} hidden: pose error / bound {:.3}", s.name, eff.ratio());
        figures.push(
            jointfree_figures::figure!(format!("accuracy.vision.hidden30.{}", s.name), eff.ratio())
                .what(format!("30 % of the dots hidden ({hide} of {n}, `{}` scenario): pose error / image-formation bound of the visible dots", s.name))
                .unit("x")
                .at_most(limit, if s.name == "sharp" { "mean + 4 sd over its first 8 noise draws" } else { "mean + 4 sd over 8 noise draws" })
                .goal_at_most(1.2),
        );
    }
    jointfree_figures::check_all(figures);
}

#[test]
fn rendered_too_few_dots_or_out_of_view_is_an_error() {
    let s = Scenario::default_scenario();
    let mut r = renderer(&s);
    let (cam, pat) = (s.camera_model(), s.pattern());
    let home = s.camera_from_pattern(&s.home_pose());
    // Three dots in view (the renderer wants four: the fourth lies far outside the image).
    let mut three = without(&pat, &[0, 1, 2, 4, 6, 8]);
    three.dots.push(jointfree_scene::pattern::Dot { x: 5.0, y: 5.0, r: 0.008 });
    let look = PatternLook { pattern: three, plate_level: s.pattern.plate_level, dot_level: s.pattern.dot_level };
    let f = r.render_pattern(&look, &home, &s.image, 1).expect("render");
    assert!(locate_pattern(&f.image, &cam, &pat, &VisionParams::default()).is_err(), "3 dots gave a pose");
    let full = PatternLook::from_scenario(&s);
    for dx in [0.6, 0.325] {
        let f = r.render_pattern(&full, &(Translation3::new(dx, 0.0, 0.0) * home), &s.image, 2).expect("render");
        assert!(locate_pattern(&f.image, &cam, &pat, &VisionParams::default()).is_err(), "pattern out of view (shift {dx} m) gave a pose");
    }
}
