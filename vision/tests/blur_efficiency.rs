//! Vision on blurred renders against the Cramér-Rao bound of the image
//! formation itself ([`jointfree_vision::bound`]: pixel area, the
//! renderer's blur, read and shot noise, quantisation), not the
//! estimator's own covariance. Without a GPU adapter these tests FAIL.

mod common;
// foreign-b's figures' spread over its formation redrawn from its truth
// (tests/common at the workspace's root).
#[path = "../../tests/common/mod.rs"]
mod workspace_common;

use common::*;
use jointfree_render::{PatternLook, Renderer};
use jointfree_scene::Scenario;
use jointfree_vision::bound::pose_image_bound;
use jointfree_vision::{locate_pattern, VisionParams};
use nalgebra::Vector3;

fn renderer(s: &Scenario) -> Renderer {
    Renderer::new(&s.camera_model()).unwrap_or_else(|e| panic!("no GPU adapter for the blur tests (lavapipe is expected here): {e}"))
}

fn seed(frame: u64) -> u64 {
    let k: u64 = jointfree_figures::noise_draw();
    k * 10_000 + frame
}

/// Ratio to the bound, the pose χ²/dof and the honesty of the reported
/// covariance (mean e^T C^-1 e / 6) over the poses and frames.
fn measure(s: &Scenario, frames: u64) -> (f64, f64, f64, usize) {
    let mut r = renderer(s);
    let look = PatternLook::from_scenario(s);
    let (cam, pat) = (s.camera_model(), s.pattern());
    let poses = [pose_at(s, 0.0, 0.0, 10.0, Vector3::zeros()), pose_at(s, 25.0, 30.0, -40.0, Vector3::new(0.02, 0.01, 0.0)), pose_at(s, 40.0, 110.0, 70.0, Vector3::new(-0.02, 0.02, -0.02))];
    let (mut eff, mut own) = (Efficiency::default(), Efficiency::default());
    let (mut chi2, mut n) = (0.0, 0usize);
    let all: Vec<usize> = (0..pat.dots.len()).collect();
    for (k, pose) in poses.iter().enumerate() {
        let bound = image_bound(s, pose, &all);
        for frame in 0..frames {
            let f = r.render_pattern(&look, pose, &s.image, seed(100 * k as u64 + frame)).expect("render");
            let est = locate_pattern(&f.image, &cam, &pat, &VisionParams::default()).unwrap_or_else(|e| panic!("{}: pose {k}: {e}", s.name));
            let e = error_vector(&est.camera_from_pattern, pose);
            eff.add(&e, &bound);
            own.add(&e, &est.covariance_tvec_rvec);
            chi2 += est.diagnostics.chi2 / est.diagnostics.dof.max(1) as f64;
            n += 1;
        }
    }
    (eff.ratio(), chi2 / n as f64, own.ratio(), n)
}

/// The goal is 1.2x the bound on blurred images (σ 0.5 to 1.5 px), with
/// the covariance honest. With read noise only, over 4 noise draws
/// (`JOINTFREE_SEED=0..3`, 36 frames each) the ratio was 0.94-1.10 (mean
/// 1.02; the largest, 1.02-1.10, at σ = 1 and 1.5) and the error over the
/// estimator's own covariance 0.87-1.12 (mean 0.98, sd 0.056): the bounds
/// are the goal and that mean ± 4 sd. With the default camera's shot noise,
/// vignetting and 8 bits as well, over 8 draws the worst of the 8 cases is
/// 1.07-1.18 (mean 1.11) and the case farthest from 1 in the covariance
/// 0.87-1.11. Before the blurred-edge fit (the edge-band centroid) the
/// same frames gave 1.22-1.46. Mutation: the continuous Gaussian
/// alone, without the grid kernel, gives 1.37 and 1.63 at σ 0.7 and 0.5,
/// with the covariance 1.4x too small.
#[test]
fn blurred_renders_are_posed_within_1_2x_of_the_image_bound_with_an_honest_covariance() {
    let (mut ratios, mut owns) = (Vec::new(), Vec::new());
    for dense in [false, true] {
        for b in [0.5, 0.7, 1.0, 1.5] {
            let mut s = if dense { Scenario::dense_scenario() } else { Scenario::default_scenario() };
            s.image.blur_sigma = b;
            let (ratio, chi2, own, n) = measure(&s, 12);
            eprintln!("[gpu] {} blur {b}: pose error / image bound {ratio:.3}, chi2/dof {chi2:.2}, error / own covariance {own:.3} ({n} frames)", s.name);
            ratios.push((format!("{} blur {b}", s.name), ratio));
            owns.push(own);
        }
    }
    // Recorded before the asserts: a failing draw still shows in the report.
    // The worst of the 8 cases is what each case's assert holds.
    let values: Vec<f64> = ratios.iter().map(|(_, r)| *r).collect();
    let (lo, hi, mean) = spread(&values);
    jointfree_figures::figure!("accuracy.vision.blurred.bound", hi)
        .what("blurred renders (σ 0.5, 0.7, 1, 1.5 px, with the default camera's read and shot noise, vignetting and 8 bits; 9 dots and 7x7): pose error / image-formation bound, worst of 8 cases")
        .unit("x")
        .spread(lo, hi)
        .at_most(1.2, "the goal, in every case")
        .goal_at_most(1.2)
        .note(format!("mean {mean:.3}"))
        .record();
    let (lo, hi, mean) = spread(&owns);
    // The case farthest from 1 is what each case's assert holds.
    let worst = if 1.0 - lo > hi - 1.0 { lo } else { hi };
    jointfree_figures::figure!("accuracy.vision.blurred.own_covariance", worst)
        .what("the same: pose error / the estimator's own covariance, the case farthest from 1")
        .note(format!("mean {mean:.3}"))
        .unit("x")
        .spread(lo, hi)
        .at_least(0.76, "each case within mean ± 4 sd over 4 draws (0.76-1.21)")
        .at_most(1.21, "each case within mean ± 4 sd over 4 draws (0.76-1.21)")
        .record();
    for ((case, ratio), own) in ratios.iter().zip(&owns) {
        assert!(*ratio <= 1.2, "{case}: {ratio:.3} x the image bound");
        assert!((0.76..=1.21).contains(own), "{case}: error / own covariance {own:.3}");
    }
}

/// (smallest, largest, mean)
fn spread(v: &[f64]) -> (f64, f64, f64) {
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (lo, hi, v.iter().sum::<f64>() / v.len() as f64)
}

/// Vignetting is a brightness slope across each dot that changes with the
/// dot's place in the image; measured dot by dot it biased the pose along
/// the pose. Each of 16 poses across the field (the pattern up to 120 mm
/// off the axis, as at the joint limits) is rendered with the default
/// scenario's realistic camera 8 times: the mean error of each pose against its covariance / 8
/// is χ² of 6 degrees of freedom where vision has no bias at that pose,
/// and their mean over the 16 poses has sd 0.87 (√(12 / 16)). Over
/// `JOINTFREE_SEED=0..3`: 4.86-7.36 (mean 6.26, sd 1.05); with the
/// vignetting off 5.06-7.30; before the frame's brightness model
/// (`centroid/illumination.rs`) 9.87-13.88. Held at 9.5: 6 + 4 x 0.87,
/// the measured mean + 3 sd.
#[test]
fn vignetted_renders_are_posed_without_a_bias_that_follows_the_pose() {
    let s = Scenario::default_scenario();
    let mut r = renderer(&s);
    let look = PatternLook::from_scenario(&s);
    let (cam, pat) = (s.camera_model(), s.pattern());
    let mut chi2 = 0.0;
    let mut k = 0u64;
    for ox in [-0.12, -0.04, 0.04, 0.12] {
        for oy in [-0.12, -0.04, 0.04, 0.12] {
            let pose = pose_at(&s, 5.0, 40.0 * k as f64, 11.0 * k as f64, Vector3::new(ox, oy, 0.0));
            let (mut sum, mut cov) = (nalgebra::Vector6::zeros(), nalgebra::Matrix6::zeros());
            let draws = 8;
            for d in 0..draws {
                let f = r.render_pattern(&look, &pose, &s.image, seed(1000 + 100 * k + d)).expect("render");
                let est = locate_pattern(&f.image, &cam, &pat, &VisionParams::default()).unwrap_or_else(|e| panic!("pose {k}: {e}"));
                sum += error_vector(&est.camera_from_pattern, &pose);
                cov += est.covariance_tvec_rvec;
            }
            let (m, c) = (sum / draws as f64, cov / (draws * draws) as f64);
            chi2 += (m.transpose() * c.try_inverse().expect("invertible") * m)[0] / 16.0;
            k += 1;
        }
    }
    eprintln!("[gpu] default: per-pose mean error χ² {chi2:.2} over 16 poses x 8 draws (6 without a bias)");
    jointfree_figures::figure!("accuracy.vision.vignetted.bias_chi2", chi2)
        .what("vignetted renders (default scenario), 16 poses across the field x 8 draws: each pose's mean error against its covariance / 8, mean χ² (6 without a bias)")
        .digits(2)
        .at_most(9.5, "6 + 4 x its sd 0.87, the measured mean + 3 sd")
        .note("9.87-13.88 before the frame's brightness model")
        .check();
}

#[test]
#[ignore = "measurement: prints the ratio to the bound by blur"]
fn print_blur_sweep() {
    let blurs: Vec<f64> = std::env::var("BLURS").ok().map(|v| v.split(',').map(|x| x.parse().expect("blur")).collect()).unwrap_or(vec![0.0, 0.5, 0.7, 1.0, 1.5]);
    for dense in [false, true] {
        for &b in &blurs {
            let mut s = if dense { Scenario::dense_scenario() } else { Scenario::default_scenario() };
            s.image.blur_sigma = b;
            let (ratio, chi2, own, n) = measure(&s, 12);
            eprintln!("{} blur {b}: pose error / image bound {ratio:.3}, chi2/dof {chi2:.2}, error / own covariance {own:.3} ({n} frames)", s.name);
        }
    }
}

fn foreign_b() -> (jointfree_scene::dataset::Dataset, jointfree_scene::dataset::Truth) {
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/foreign-b");
    let ds = jointfree_scene::dataset::Dataset::load(&dir).unwrap_or_else(|e| panic!("foreign-b must be readable at {}: {e}", dir.display()));
    let truth = jointfree_scene::dataset::Truth::load(&dir).expect("truth.toml");
    (ds, truth)
}

/// foreign-b's dots at `pose` as its renderer drew them, before the
/// noise: each pixel the mean of n x n point samples at cell centres, then
/// the 5-tap Gaussian (σ 0.6) on the pixel grid; coverage 0 to 1.
fn foreign_b_model(ds: &jointfree_scene::dataset::Dataset, pose: &nalgebra::Isometry3<f64>, n: usize) -> Vec<f64> {
    jointfree_vision::synthetic::point_sampled(&ds.camera, &ds.pattern, pose, n, 0.6)
}

/// foreign-b's image formation, found from its pixels: each pixel the mean
/// of 6 x 6 point samples (at cell centres) of the true pose's dots, then a
/// Gaussian blur of σ 0.6 px on the pixel grid (5 taps), then white noise.
/// Drawn so from its truth, the pixels the edges cross differ from the
/// image by the noise alone (1.54 grey levels RMS against 1.56 on the flat
/// plate and dot); drawn with the exact pixel area instead (16 x 16
/// samples) they differ by 1.92: the 6 x 6 sampling's own error, about
/// 1.1 grey levels RMS on every edge pixel, which no estimator can tell
/// from the dot's position. Mutation: 8 x 8 samples instead of 6 x 6
/// leave 2.04 on the edge pixels (fails), 5 x 5 leave 2.40.
#[test]
fn foreign_b_was_drawn_with_6x6_samples_a_pixel_and_a_blur_on_the_pixel_grid() {
    let (ds, truth) = foreign_b();
    let cam = ds.camera;
    let entry = &ds.images[5];
    let img = jointfree_scene::GrayImage::load_png(&ds.image_path(entry)).expect("image");
    let pose = truth.image(&entry.file).expect("truth").camera_from_pattern();
    let (w, h) = (cam.width as usize, cam.height as usize);
    let discs: Vec<_> = ds.pattern.dots.iter().map(|d| jointfree_vision::project_disc(&cam, &pose, d).expect("in view")).collect();
    let near = |x: usize, y: usize, pad: f64| discs.iter().position(|p| (x as f64 - p.center.x).hypot(y as f64 - p.center.y) < (p.area / std::f64::consts::PI).sqrt() + pad);
    let mut rms = Vec::new();
    for n in [6usize, 16] {
        let model = foreign_b_model(&ds, &pose, n);
        // Per dot: plate and dot levels by least squares, then the residual.
        let (mut e_edge, mut n_edge, mut e_flat, mut n_flat) = (0.0, 0.0, 0.0, 0.0);
        for k in 0..discs.len() {
            let px: Vec<(f64, f64)> = (0..w * h).filter(|&i| near(i % w, i / w, 6.0) == Some(k)).map(|i| (model[i], img.data[i] as f64)).collect();
            let (s1, sc, scc) = (px.len() as f64, px.iter().map(|p| p.0).sum::<f64>(), px.iter().map(|p| p.0 * p.0).sum::<f64>());
            let (sv, scv) = (px.iter().map(|p| p.1).sum::<f64>(), px.iter().map(|p| p.0 * p.1).sum::<f64>());
            let det = s1 * scc - sc * sc;
            let (a, b) = ((scc * sv - sc * scv) / det, (s1 * scv - sc * sv) / det);
            for &(c, v) in &px {
                let r = v - (a + b * c);
                if c > 0.05 && c < 0.95 {
                    e_edge += r * r;
                    n_edge += 1.0;
                } else if c == 0.0 || c == 1.0 {
                    e_flat += r * r;
                    n_flat += 1.0;
                }
            }
        }
        let (edge, flat) = ((e_edge / n_edge).sqrt(), (e_flat / n_flat).sqrt());
        eprintln!("foreign-b drawn with {n} x {n} samples a pixel: residual {edge:.3} grey levels RMS on the edge pixels, {flat:.3} on the flat ones");
        rms.push((edge, flat));
    }
    assert!((rms[0].0 / rms[0].1 - 1.0).abs() < 0.04, "6 x 6: {:?}", rms[0]);
    assert!(rms[1].0 > 1.15 * rms[1].1, "16 x 16: {:?}", rms[1]);
}

/// foreign-b against the bound of its image formation with the exact
/// pixel area (σ 0.6 px on the grid, the noise and levels measured on its
/// plate and dots): what the 6 x 6 sampling error above costs.
/// Mutation: the edge Jacobian's mean without its ½ (`(jp + jq)` in
/// bound.rs's `dot_information`) puts the ratio at 3.959 against 2.166
/// (the redrawn folders' 1.964 + 4 x 0.050): fails. (Pixel centres half a pixel off in centroid.rs's `coverage`, the
/// edge-band moments', passed it.)
#[test]
fn foreign_b_against_the_bound_of_its_image_formation() {
    use jointfree_vision::bound::{ImageFormation, Psf};
    let (ds, truth) = foreign_b();
    let formation = ImageFormation { psf: Psf::Sampled(0.6), plate_level: 30.6 / 255.0, dot_level: 229.5 / 255.0, exposure: 1.0, vignetting: 0.0, read_noise: 1.53, full_well: 0.0, bit_depth: 8 };
    let ids: Vec<usize> = (0..ds.pattern.dots.len()).collect();
    let (mut se, mut sw, mut n) = (0.0, 0.0, 0usize);
    let (mut bound, mut own) = (Efficiency::default(), Efficiency::default());
    let (mut bt, mut br) = (0.0, 0.0);
    for entry in &ds.images {
        let img = jointfree_scene::GrayImage::load_png(&ds.image_path(entry)).expect("image");
        let t = truth.image(&entry.file).expect("truth").camera_from_pattern();
        let est = locate_pattern(&img, &ds.camera, &ds.pattern, &VisionParams::default()).unwrap_or_else(|e| panic!("{}: {e}", entry.file));
        let b = pose_image_bound(&ds.camera, &ds.pattern, &t, &ids, &formation).expect("bound");
        let e = error_vector(&est.camera_from_pattern, &t);
        bound.add(&e, &b);
        own.add(&e, &est.covariance_tvec_rvec);
        bt += b[(0, 0)] + b[(1, 1)] + b[(2, 2)];
        br += b[(3, 3)] + b[(4, 4)] + b[(5, 5)];
        for d in &est.dots {
            let p = jointfree_vision::project_disc(&ds.camera, &t, &ds.pattern.dots[d.id]).expect("proj");
            let e = d.centroid - p.centroid;
            se += e.norm_squared();
            sw += (e.transpose() * d.covariance.try_inverse().expect("inv") * e)[0] / 2.0;
            n += 1;
        }
    }
    let m = ds.images.len() as f64;
    let centroid_over_own = (sw / n as f64).sqrt();
    eprintln!(
        "foreign-b: pose error / bound of the exact-area formation {:.3} (bound {:.4} mm, {:.4} mrad RMS); error / own covariance {:.3}; centroid error {:.5} px RMS, {centroid_over_own:.3}x its covariance",
        bound.ratio(),
        (bt / m).sqrt() * 1e3,
        (br / m).sqrt() * 1e3,
        own.ratio(),
        (se / n as f64).sqrt()
    );
    // The folder is one noise draw of its formation: its ratio within that
    // formation's spread (the mean + 4 sd of one draw, tests/common).
    let spread = workspace_common::foreign_b::BOUND_RATIO;
    jointfree_figures::figure!("accuracy.vision.foreign_b.bound", bound.ratio())
        .what("foreign-b (another program's folder) against the bound of its image formation (exact pixel area)")
        .unit("x")
        .at_most(spread.bound(), "one draw: the redrawn folders' mean + 4 sd")
        .goal_at_most(1.2)
        .note(format!("bound {:.4} mm / {:.3} mrad RMS; its renderer averaged 6 x 6 point samples a pixel", (bt / m).sqrt() * 1e3, (br / m).sqrt() * 1e3))
        .check();
    assert!(own.ratio() < 1.25 && own.ratio() > 0.8, "{}", own.ratio());
}

/// foreign-b's ratio to the bound is one noise draw of its formation: its
/// spread over the folder redrawn from its truth with its 6 x 6 samples
/// and fresh noise, all 68 poses a draw (the images of tests/foreign_b.rs's
/// redrawn folders, draw for draw), for tests/common's `BOUND_RATIO`.
#[test]
#[ignore = "measurement: the spread of foreign-b's ratio to the bound over its formation redrawn (tests/common's BOUND_RATIO)"]
fn print_foreign_b_ratio_spread() {
    use jointfree_vision::bound::{ImageFormation, Psf};
    let (ds, truth) = foreign_b();
    let formation = ImageFormation { psf: Psf::Sampled(0.6), plate_level: 30.6 / 255.0, dot_level: 229.5 / 255.0, exposure: 1.0, vignetting: 0.0, read_noise: 1.53, full_well: 0.0, bit_depth: 8 };
    let ids: Vec<usize> = (0..ds.pattern.dots.len()).collect();
    let draws: u64 = std::env::var("JOINTFREE_DRAWS").ok().and_then(|v| v.parse().ok()).unwrap_or(80);
    let mut eff: Vec<Efficiency> = (0..draws).map(|_| Efficiency::default()).collect();
    for (k, entry) in ds.images.iter().enumerate() {
        let pose = truth.image(&entry.file).expect("truth").camera_from_pattern();
        let bound = pose_image_bound(&ds.camera, &ds.pattern, &pose, &ids, &formation).expect("bound");
        for (draw, e) in eff.iter_mut().enumerate() {
            let img = workspace_common::foreign_b::redrawn_image(&ds, &pose, k, draw as u64, 6);
            let est = locate_pattern(&img, &ds.camera, &ds.pattern, &VisionParams::default()).unwrap_or_else(|e| panic!("{}: {e}", entry.file));
            e.add(&error_vector(&est.camera_from_pattern, &pose), &bound);
        }
    }
    let r: Vec<f64> = eff.iter().map(Efficiency::ratio).collect();
    let mean = r.iter().sum::<f64>() / r.len() as f64;
    let sd = (r.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (r.len() as f64 - 1.0)).sqrt();
    let (lo, hi) = r.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    eprintln!("foreign-b redrawn {draws} times (68 poses each): pose error / bound mean {mean:.4}, sd {sd:.4}, {lo:.4}-{hi:.4}");
}

/// The control: foreign-b's formation redrawn from its truth with fresh
/// noise (σ 1.53 + the 8-bit step, its levels), once with its 6 x 6
/// samples and once with the exact pixel area (16 x 16). Exact, vision
/// reaches the bound of the formation; with the 6 x 6 samples it is as far
/// from it as on foreign-b itself: the gap is in the images. (The two
/// asserts are each other's mutation: 1.12x against 2.00x.) Every 4th of
/// the 68 poses, 40 noise draws each: 680 frames, so that one run's ratio
/// spreads little around the estimator's. Over 8 runs (`JOINTFREE_SEED=0..7`)
/// the exact-area ratio is 1.093-1.148, mean 1.120, sd 0.017: the goal is
/// mean + 4.7 sd. (With the 40 frames of 4 poses it was 1.02-1.23, sd
/// 0.08, and the assert at the goal failed at 3 of 8 seeds: a figure of
/// too few frames, not of the estimator.) The 6 x 6 ratio, 170 frames,
/// is 1.97-2.06 (680 frames: 2.00-2.03).
#[test]
fn foreign_b_redrawn_with_the_exact_pixel_area_is_posed_at_the_bound() {
    use jointfree_vision::bound::{ImageFormation, Psf};
    let (ds, truth) = foreign_b();
    let formation = ImageFormation { psf: Psf::Sampled(0.6), plate_level: 30.6 / 255.0, dot_level: 229.5 / 255.0, exposure: 1.0, vignetting: 0.0, read_noise: 1.53, full_well: 0.0, bit_depth: 8 };
    let ids: Vec<usize> = (0..ds.pattern.dots.len()).collect();
    let mut ratios = Vec::new();
    // (samples a pixel, noise draws an image): the exact-area figure is
    // checked at the goal, so it takes enough frames for its spread to sit
    // well inside; the 6 x 6 one is twice the goal and needs fewer.
    for (n, draws) in [(16usize, 40u64), (6, 10)] {
        let mut eff = Efficiency::default();
        for (k, entry) in ds.images.iter().step_by(4).enumerate() {
            let pose = truth.image(&entry.file).expect("truth").camera_from_pattern();
            let model = foreign_b_model(&ds, &pose, n);
            let bound = pose_image_bound(&ds.camera, &ds.pattern, &pose, &ids, &formation).expect("bound");
            for draw in 0..draws {
                let mut g = jointfree_vision::synthetic::Gaussian::new(seed(1000 * k as u64 + draw) + 7);
                let mut img = jointfree_scene::GrayImage::new(ds.camera.width, ds.camera.height, 255);
                for (p, &c) in img.data.iter_mut().zip(&model) {
                    *p = (30.6 + 198.9 * c + 1.53 * g.sample()).round().clamp(0.0, 255.0) as u16;
                }
                let est = locate_pattern(&img, &ds.camera, &ds.pattern, &VisionParams::default()).unwrap_or_else(|e| panic!("{}: {e}", entry.file));
                eff.add(&error_vector(&est.camera_from_pattern, &pose), &bound);
            }
        }
        eprintln!("foreign-b redrawn with {n} x {n} samples a pixel: pose error / bound {:.3} over {} frames", eff.ratio(), eff.n);
        ratios.push(eff.ratio());
    }
    jointfree_figures::figure!("accuracy.vision.foreign_b.redrawn_exact", ratios[0])
        .what("foreign-b's formation redrawn from its truth with the exact pixel area: pose error / bound")
        .unit("x")
        .at_most(1.2, "the goal")
        .goal_at_most(1.2)
        .note(format!("{:.2}x redrawn with its 6 x 6 samples", ratios[1]))
        .check();
    assert!(ratios[1] > 1.5, "6 x 6 samples: {:.3} x the bound", ratios[1]);
}

#[test]
#[ignore = "measurement: time of detection by blur (speed is measured in benches; this is a quick look)"]
fn print_detection_time_by_blur() {
    for b in [0.0, 0.7, 1.5] {
        let mut s = Scenario::default_scenario();
        s.image.blur_sigma = b;
        let mut r = renderer(&s);
        let look = PatternLook::from_scenario(&s);
        let (cam, pat) = (s.camera_model(), s.pattern());
        let pose = pose_at(&s, 25.0, 30.0, -40.0, Vector3::new(0.02, 0.01, 0.0));
        let frames: Vec<_> = (0..10).map(|k| r.render_pattern(&look, &pose, &s.image, k).expect("render").image).collect();
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            let t = std::time::Instant::now();
            for f in &frames {
                locate_pattern(f, &cam, &pat, &VisionParams::default()).expect("pose");
            }
            best = best.min(t.elapsed().as_secs_f64() / frames.len() as f64);
        }
        let mut best_track = f64::INFINITY;
        for _ in 0..3 {
            let mut tr = jointfree_vision::Tracker::new(cam, pat.clone(), VisionParams::default());
            tr.update(&frames[0]).expect("first");
            let t = std::time::Instant::now();
            for f in &frames[1..] {
                tr.update(f).expect("track");
            }
            best_track = best_track.min(t.elapsed().as_secs_f64() / (frames.len() - 1) as f64);
        }
        eprintln!("blur {b}: locate_pattern {:.3} ms a frame, tracking {:.3} ms", best * 1e3, best_track * 1e3);
    }
}
