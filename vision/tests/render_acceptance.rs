//! Acceptance of the pipeline on the GPU renderer's images (headless wgpu,
//! Mesa's lavapipe here) against its ground truth, with the default
//! scenario's image effects (σ = 2 grey levels of read noise, 8 bits).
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
    let k: u64 = std::env::var("JOINTFREE_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0);
    k * 10_000 + frame
}

fn contrast(s: &Scenario) -> f64 {
    (s.pattern.plate_level - s.pattern.dot_level).abs() * 255.0
}

/// Over 8 noise draws (`JOINTFREE_SEED=0..7`) the corrected centroid error
/// is 0.00223-0.00240 px RMS on the default pattern (mean 0.00230, sd
/// 0.00006) and 0.00269-0.00290 px on the dense one (mean 0.00282, sd
/// 0.00007): the bounds are each mean plus 4 sd (the goal was 0.01 px).
/// Mutation: dropping the bias correction (`d.centroid` for
/// `d.corrected()`) gives 0.068 / 0.034 px.
#[test]
fn rendered_centroids_after_bias_correction_hold_their_measured_accuracy() {
    for (s, bound) in [(Scenario::default_scenario(), 0.0026), (Scenario::dense_scenario(), 0.0031)] {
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
        jointfree_figures::figure!(format!("accuracy.vision.centroid.{}", s.name), rms)
            .what(format!("vision centroid after bias correction, σ = 2 grey levels, tilts to 40° ({} pattern, {} dots)", s.name, pat.dots.len()))
            .unit("px RMS")
            .digits(5)
            .at_most(bound, "mean + 4 sd over 8 noise draws")
            .goal_at_most(0.01)
            .note(format!("{raw:.3} px uncorrected"))
            .check();
        assert!(raw > 2.0 * rms, "{}: bias {raw} px vs corrected {rms} px", s.name);
    }
}

/// The goal is 1.2x the Cramér-Rao bound, and the test holds it. Over 8
/// noise draws the ratio is 1.02-1.16 (mean 1.07) on the default pattern
/// and 1.07-1.22 (mean 1.15) on the dense one, where 2 of the 8 draws
/// (seeds 3 and 4) miss the goal: the README says so. Mutation: the bias
/// subtracted from the model instead of added (`project − bias` in pose.rs
/// `gauss_newton`) gives 116.0x the bound (limit 1.2x): fails.
#[test]
fn rendered_pose_is_within_1_2x_of_the_bound_and_the_bias_correction_helps() {
    for s in [Scenario::default_scenario(), Scenario::dense_scenario()] {
        let mut r = renderer(&s);
        let look = PatternLook::from_scenario(&s);
        let (cam, pat) = (s.camera_model(), s.pattern());
        let sigma = pixel_sigma(s.image.read_noise);
        let poses = [pose_at(&s, 0.0, 0.0, 10.0, Vector3::zeros()), pose_at(&s, 25.0, 30.0, -40.0, Vector3::new(0.02, 0.01, 0.0)), pose_at(&s, 40.0, 110.0, 70.0, Vector3::new(-0.02, 0.02, -0.02))];
        let (mut eff, mut unc) = (Efficiency::default(), Efficiency::default());
        for (k, pose) in poses.iter().enumerate() {
            let all: Vec<usize> = (0..pat.dots.len()).collect();
            let bound = pose_crb(&cam, &pat, pose, &all, contrast(&s), sigma);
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
        jointfree_figures::figure!(format!("accuracy.vision.pose_bound.{}", s.name), eff.ratio())
            .what(format!("vision pose error / Cramér-Rao bound ({} pattern, {} dots, {} frames)", s.name, pat.dots.len(), eff.n))
            .unit("x")
            .at_most(1.2, "the goal")
            .goal_at_most(1.2)
            .note(format!("{:.0}x without the bias correction", unc.ratio()))
            .check();
        assert!(unc.ratio() > 1.5 * eff.ratio(), "{}: the bias correction should clearly help", s.name);
    }
}

fn without(pattern: &Pattern, hidden: &[usize]) -> Pattern {
    let mut p = pattern.clone();
    p.dots = pattern.dots.iter().enumerate().filter(|(i, _)| !hidden.contains(i)).map(|(_, d)| *d).collect();
    p
}

/// Over 8 noise draws the ratio to the bound of the visible dots is
/// 1.09-1.57 (mean 1.21, sd 0.15) with 3 of 9 dots hidden and 0.98-1.27
/// (mean 1.11, sd 0.10) with 15 of 49: six frames a draw make it spread;
/// the bounds are each mean plus 4 sd. Mutation: the bias subtracted from
/// the model instead of added (pose.rs `gauss_newton`) gives 78.5x the
/// bound with 3 of 9 hidden (limit 1.8x): fails.
#[test]
fn rendered_with_30_percent_hidden_holds_its_measured_ratio_to_the_bound() {
    for (s, limit) in [(Scenario::default_scenario(), 1.8), (Scenario::dense_scenario(), 1.5)] {
        let mut r = renderer(&s);
        let (cam, pat) = (s.camera_model(), s.pattern());
        let n = pat.dots.len();
        let hide = (0.3 * n as f64).round() as usize;
        let marker = pat.dots.iter().enumerate().max_by(|a, b| a.1.r.total_cmp(&b.1.r)).map(|x| x.0).expect("marker");
        let sigma = pixel_sigma(s.image.read_noise);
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
            let bound = pose_crb(&cam, &pat, pose, &visible, contrast(&s), sigma);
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
        jointfree_figures::figure!(format!("accuracy.vision.hidden30.{}", s.name), eff.ratio())
            .what(format!("30 % of the dots hidden ({hide} of {n}): pose error / bound of the visible dots"))
            .unit("x")
            .at_most(limit, "mean + 4 sd over 8 noise draws")
            .goal_at_most(1.2)
            .check();
    }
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
