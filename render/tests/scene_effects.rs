//! The full scene (legs hide dots) and the sensor effects (GPU tests).

mod common;

use common::*;
use jointfree_render::{PatternLook, RobotLook};
use jointfree_scene::scenario::ImageSpec;
use jointfree_scene::{Camera, Scenario};
use nalgebra::Point3;

/// Mutation: the occlusion truth testing the dot centres only, not their
/// rim (robot/occlusion.rs) marks dot 0 visible while a leg covers part of
/// it (pixel 9020 against 55705 without the robot): fails.
#[test]
fn legs_hide_dots_and_the_truth_says_so() {
    let cam = camera();
    let mut r = renderer(&cam);
    let l = look();
    let p = tilted(1.0, 0.2, 0.5, [0.0, 0.0]);
    let s = Scenario::default_scenario();
    let mut robot = RobotLook::from_scenario(&s);
    // Move leg 0's base joint so that the leg passes between the camera and
    // the middle column of dots (in front of the plate).
    let b0 = p * robot.platform_points_pattern[0];
    let mid = p * Point3::new(0.0, 0.0, 0.0);
    let toward_camera = mid + (Point3::origin() - mid) * 0.25;
    robot.base_points_camera[0] = toward_camera + (toward_camera - b0) * 0.3;
    robot.leg_radius = 0.006;
    let f = r.render_scene(&l, &robot, &p, &exact16(), 0).expect("scene");
    let clean = r.render_pattern(&l, &p, &exact16(), 0).expect("pattern");
    let hidden: Vec<usize> = f.truth.dots.iter().filter(|d| !d.visible).map(|d| d.id).collect();
    eprintln!("hidden dots: {hidden:?}; image {}", dump(&f.image, "scene-occlusion"));
    assert!(!hidden.is_empty() && hidden.len() < 9, "a leg should hide some dots, not all: {hidden:?}");
    assert_dots_match_their_visibility(&f, &clean, &l, &cam, &p);
}

/// Mutation: the scene cleared to the plate's grey instead of the
/// background's (renderer/mod.rs) fails the background pixel (bound 1e-3).
#[test]
fn the_default_scene_renders_with_its_plate_and_all_dots() {
    let s = Scenario::default_scenario();
    let cam = s.camera_model();
    let mut r = renderer(&cam);
    let l = PatternLook::from_scenario(&s);
    let robot = RobotLook::from_scenario(&s);
    let p = s.camera_from_pattern(&s.home_pose());
    let f = r.render_scene(&l, &robot, &p, &exact16(), 0).expect("scene");
    assert!(f.truth.dots.iter().all(|d| d.visible), "at home nothing hides the pattern");
    for d in &f.truth.dots {
        let v = f.image.get(d.center_px.x.round() as u32, d.center_px.y.round() as u32) as f64 / 65535.0;
        assert!((v - l.dot_level).abs() < 1e-3, "dot {} centre grey {v}", d.id);
    }
    // The background is the background, the platform is around the plate.
    assert!((f.image.get(2, 2) as f64 / 65535.0 - robot.background_level).abs() < 1e-3);
}

/// The pixels of the n x n square from (x0, y0).
fn flat_values(img: &jointfree_scene::GrayImage, x0: u32, y0: u32, n: u32) -> Vec<f64> {
    (y0..y0 + n).flat_map(|y| (x0..x0 + n).map(move |x| (x, y))).map(|(x, y)| img.get(x, y) as f64).collect()
}

fn flat_stats(img: &jointfree_scene::GrayImage, x0: u32, y0: u32, n: u32) -> (f64, f64) {
    let vals = flat_values(img, x0, y0, n);
    let mean = vals.iter().sum::<f64>() / vals.len() as f64;
    let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (vals.len() - 1) as f64;
    (mean, var.sqrt())
}

/// Mutation: the shot-noise variance taken as v²/FW instead of v/FW
/// (sensor.wgsl) gives σ 784.8 for 854.5 (bound 3 %): fails.
#[test]
fn noise_has_the_specified_sigma_and_is_seeded_by_frame() {
    let cam = camera();
    let mut r = renderer(&cam);
    let l = look();
    let p = tilted(1.0, 0.1, 0.3, [0.0, 0.0]);
    let read = ImageSpec { read_noise: 4.0, bit_depth: 16, ..ImageSpec::default() };
    let a = r.render_pattern(&l, &p, &read, 7).expect("render");
    let b = r.render_pattern(&l, &p, &read, 7).expect("render");
    let c = r.render_pattern(&l, &p, &read, 8).expect("render");
    assert_eq!(a.image, b.image, "same seed and frame: same image");
    assert_ne!(a.image, c.image, "another frame: other noise");
    // Read noise: sigma = 4 grey levels of an 8-bit scale.
    let (mean, sd) = flat_stats(&a.image, 20, 20, 200);
    let sd8 = sd / 257.0;
    eprintln!("read noise: mean {:.4} (plate {}), sigma {sd8:.3} (8-bit levels, expected 4)", mean / 65535.0, l.plate_level);
    assert!((sd8 - 4.0).abs() < 0.1, "read-noise sigma {sd8}");
    assert!((mean / 65535.0 - l.plate_level).abs() < 2e-4);
    // Shot noise: variance = signal / full well.
    let shot = ImageSpec { full_well: 5000.0, bit_depth: 16, ..ImageSpec::default() };
    let s = r.render_pattern(&l, &p, &shot, 0).expect("render");
    let (_, sd) = flat_stats(&s.image, 20, 20, 200);
    let expected = (l.plate_level / 5000.0).sqrt() * 65535.0;
    eprintln!("shot noise sigma {sd:.1} vs sqrt(signal/full well) {expected:.1}");
    assert!((sd / expected - 1.0).abs() < 0.03, "shot-noise sigma {sd} vs {expected}");
    // Neighbouring pixels are uncorrelated.
    let mut num = 0.0;
    let mut den = 0.0;
    let (m, _) = flat_stats(&a.image, 20, 20, 200);
    for y in 20..220 {
        for x in 20..219 {
            let (u, v) = (a.image.get(x, y) as f64 - m, a.image.get(x + 1, y) as f64 - m);
            num += u * v;
            den += u * u;
        }
    }
    assert!((num / den).abs() < 0.02, "lag-1 correlation {}", num / den);
}

/// Mean, standard deviation, kurtosis and the fraction beyond 2 sigma of
/// the plate pixels in the square (20, 20)-(220, 220).
fn shape_stats(img: &jointfree_scene::GrayImage) -> (f64, f64, f64, f64) {
    let vals = flat_values(img, 20, 20, 200);
    let n = vals.len() as f64;
    let mean = vals.iter().sum::<f64>() / n;
    let m2 = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let m4 = vals.iter().map(|v| (v - mean).powi(4)).sum::<f64>() / n;
    let sd = m2.sqrt();
    let tail = vals.iter().filter(|v| (*v - mean).abs() > 2.0 * sd).count() as f64 / n;
    (mean, sd, m4 / (m2 * m2), tail)
}

/// Correlation of the squared deviations of pixels (x, y) and (x + 1, y)
/// for even (first) and odd (second) x: neighbours that shared a hash or a
/// Box-Muller radius would show here, where a plain correlation is blind.
fn square_correlations(img: &jointfree_scene::GrayImage, mean: f64) -> (f64, f64) {
    let corr = |parity: u32| {
        let (mut a, mut b, mut ab, mut aa, mut bb, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for y in 20..220 {
            for x in (20..218).filter(|x| x % 2 == parity) {
                let u = (img.get(x, y) as f64 - mean).powi(2);
                let v = (img.get(x + 1, y) as f64 - mean).powi(2);
                a += u;
                b += v;
                ab += u * v;
                aa += u * u;
                bb += v * v;
                n += 1.0;
            }
        }
        let cov = ab / n - a / n * b / n;
        cov / ((aa / n - (a / n).powi(2)) * (bb / n - (b / n).powi(2))).sqrt()
    };
    (corr(0), corr(1))
}

/// Mutations: the read noise added as σ instead of σ² to the paired
/// variance (sensor.wgsl) gives mean 0.84257 (bound 1e-4 of 0.85): fails;
/// the well clipped after the read noise instead of before gives 11.53 %
/// saturated against the model's 9.36 % (bound 1 %): fails.
#[test]
fn shot_and_read_noise_add_in_variance_are_gaussian_and_clip_at_the_well() {
    let cam = camera();
    let mut r = renderer(&cam);
    let l = look();
    let p = tilted(1.0, 0.1, 0.3, [0.0, 0.0]);
    // Below saturation shot and read noise add in variance: v / FW + read^2.
    let spec = ImageSpec { read_noise: 4.0, full_well: 5000.0, bit_depth: 16, ..ImageSpec::default() };
    let img = r.render_pattern(&l, &p, &spec, 3).expect("render").image;
    let (mean, sd, kurtosis, tail) = shape_stats(&img);
    let expected = (l.plate_level / 5000.0 + (4.0f64 / 255.0).powi(2)).sqrt() * 65535.0;
    let (even, odd) = square_correlations(&img, mean);
    eprintln!("shot + read: mean {:.5}, sd {sd:.1} (expected {expected:.1}), kurtosis {kurtosis:.3}, beyond 2 sd {tail:.4}, squares' correlation {even:.4} / {odd:.4}", mean / 65535.0);
    assert!((mean / 65535.0 - l.plate_level).abs() < 1e-4, "mean {}", mean / 65535.0);
    assert!((sd / expected - 1.0).abs() < 0.02, "sd {sd} vs {expected}");
    // 40 000 normal samples: kurtosis 3 +- 0.025, tail 0.0455 +- 0.001.
    assert!((kurtosis - 3.0).abs() < 0.12, "kurtosis {kurtosis}");
    assert!((tail - 0.0455).abs() < 0.005, "fraction beyond 2 sd {tail}");
    assert!(even.abs() < 0.03 && odd.abs() < 0.03, "squared deviations of neighbours correlate: {even} {odd}");

    // Near saturation the well clips the shot noise, then the read noise
    // adds: against a Monte Carlo of that model on the CPU.
    let exposure = 0.97 / l.plate_level;
    let (full_well, read_noise) = (2000.0, 3.0);
    let spec = ImageSpec { read_noise, full_well, exposure, bit_depth: 16, ..ImageSpec::default() };
    let img = r.render_pattern(&l, &p, &spec, 4).expect("render").image;
    let (mean, sd, _, _) = shape_stats(&img);
    let saturated = flat_values(&img, 20, 20, 200).iter().filter(|&&v| v == 65535.0).count() as f64 / 40000.0;
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let normal = rand_distr::StandardNormal;
    let v = l.plate_level * exposure;
    let samples: Vec<f64> = (0..400_000)
        .map(|_| {
            let n1: f64 = normal.sample(&mut rng);
            let n2: f64 = normal.sample(&mut rng);
            let e = (v + (v / full_well).sqrt() * n1).min(1.0) + read_noise / 255.0 * n2;
            (e * 65535.0).round().clamp(0.0, 65535.0)
        })
        .collect();
    let mc_mean = samples.iter().sum::<f64>() / samples.len() as f64;
    let mc_sd = (samples.iter().map(|s| (s - mc_mean).powi(2)).sum::<f64>() / samples.len() as f64).sqrt();
    let mc_saturated = samples.iter().filter(|&&s| s == 65535.0).count() as f64 / samples.len() as f64;
    eprintln!("near the well: mean {mean:.1} sd {sd:.1} saturated {saturated:.4}; model {mc_mean:.1} {mc_sd:.1} {mc_saturated:.4}");
    assert!((mean - mc_mean).abs() < 4.0 * mc_sd / 200.0, "mean {mean} vs model {mc_mean}");
    assert!((sd / mc_sd - 1.0).abs() < 0.03, "sd {sd} vs model {mc_sd}");
    assert!((saturated - mc_saturated).abs() < 0.01, "saturated fraction {saturated} vs model {mc_saturated}");
}

/// Separable Gaussian of `img` with the renderer's kernel (3 sigma,
/// renormalised, edges clamped), on the CPU in f64.
fn cpu_blur(img: &jointfree_scene::GrayImage, sigma: f64) -> Vec<f64> {
    let r = (3.0 * sigma).ceil() as i64;
    let raw: Vec<f64> = (-r..=r).map(|k| (-0.5 * (k as f64 / sigma).powi(2)).exp()).collect();
    let sum: f64 = raw.iter().sum();
    let wk: Vec<f64> = raw.iter().map(|v| v / sum).collect();
    let (w, h) = (img.width as i64, img.height as i64);
    let at = |x: i64, y: i64| img.data[(y.clamp(0, h - 1) * w + x.clamp(0, w - 1)) as usize] as f64;
    let rows: Vec<f64> = (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).map(|(x, y)| (-r..=r).map(|k| wk[(k + r) as usize] * at(x + k, y)).sum()).collect();
    (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| (-r..=r).map(|k| wk[(k + r) as usize] * rows[((y + k).clamp(0, h - 1) * w + x) as usize]).sum())
        .collect()
}

/// Mutations: the vertical pass reading one row low (`y + r + 1` in
/// effects.wgsl `strip_row`) is 7810 levels off at (86, 91) (bound 1): fails;
/// the left edge not clamped (`min` for `clamp`) is 18592 levels off at (0, 0): fails.
#[test]
fn blur_matches_a_cpu_convolution_on_every_row_of_an_odd_sized_image() {
    // 203 x 101: neither a whole number of packed words per row nor of the
    // effects' 8- or 4-row strips; the dots reach the last rows.
    let cam = Camera { width: 203, height: 101, fx: 300.0, fy: 300.0, cx: 101.2, cy: 50.3, distortion: [0.0; 5] };
    let mut r = renderer(&cam);
    let l = look();
    let p = tilted(1.0, 0.2, 0.5, [0.0, 0.15]);
    for bit_depth in [16, 8] {
        let exact = ImageSpec { bit_depth, ..exact16() };
        let sharp = r.render_pattern(&l, &p, &exact, 0).expect("render").image;
        let blurred = r.render_pattern(&l, &p, &ImageSpec { blur_sigma: 1.2, ..exact }, 0).expect("render").image;
        let expected = cpu_blur(&sharp, 1.2);
        let (mut worst, mut at, mut changed) = (0.0f64, (0, 0), 0);
        for y in 0..cam.height {
            for x in 0..cam.width {
                let i = (y * cam.width + x) as usize;
                let d = (blurred.data[i] as f64 - expected[i]).abs();
                if d > worst {
                    (worst, at) = (d, (x, y));
                }
                changed += (blurred.data[i] != sharp.data[i]) as usize;
            }
        }
        eprintln!("{bit_depth}-bit: blur vs CPU convolution of the sharp image: worst {worst:.2} levels at {at:?}; {changed} pixels changed");
        // The sharp image's rounding (half a level) passes through the blur.
        assert!(worst <= 1.0, "{bit_depth}-bit: blurred pixel {at:?} is {worst} levels off the CPU convolution");
        assert!(changed > 500, "the blur changed only {changed} pixels");
    }
}

/// Mutations: the falloff linear in r instead of r² (sensor.wgsl) gives
/// 0.98004 near the centre for 0.99867: fails; the vignette centred half a
/// pixel off (no `− 0.5`) is 3.16e-5 off there, which passed the former 1e-4
/// bound and fails the half-level one (9.98e-6; measured 4.3e-6).
#[test]
fn vignetting_exposure_and_saturation() {
    let cam = camera();
    let mut r = renderer(&cam);
    let l = look();
    let p = tilted(1.0, 0.0, 0.0, [0.0, 0.0]);
    let v = ImageSpec { vignetting: 0.3, bit_depth: 16, ..ImageSpec::default() };
    let f = r.render_pattern(&l, &p, &v, 0).expect("render");
    // Farthest corner from (641.3, 509.8) is (0, 1023): loses 30 % (to within the half pixel).
    let corner = f.image.get(0, 1023) as f64 / 65535.0 / l.plate_level;
    // A plate pixel between the dots near the centre: 1 - 0.3 r^2 / r_corner^2.
    let centre = f.image.get(696, 510) as f64 / 65535.0 / l.plate_level;
    let r_corner2 = 641.8f64.powi(2) + 513.7f64.powi(2);
    let expected = 1.0 - 0.3 * ((696.0f64 - 641.3).powi(2) + 0.2f64.powi(2)) / r_corner2;
    eprintln!("vignetting: corner {corner:.4} (expected 0.7), near the centre {centre:.7} (expected {expected:.7}, off by {:.2e})", (centre - expected).abs());
    // The centre pixel to within its 16-bit rounding (half a level of the
    // plate's grey): 1e-4 here let the vignette's centre slip by half a
    // pixel (3.2e-5 off; measured 4.3e-6).
    let half_level = 0.5 / 65535.0 / l.plate_level + 1e-6;
    assert!((corner - 0.7).abs() < 2e-3 && (centre - expected).abs() < half_level, "{corner} {centre}");
    let e = ImageSpec { exposure: 1.5, bit_depth: 8, ..ImageSpec::default() };
    let f = r.render_pattern(&l, &p, &e, 0).expect("render");
    assert_eq!(f.image.get(5, 5), 255, "0.85 x 1.5 saturates");
    assert_eq!(f.image.max_value, 255);
    let d = f.truth.dots[4].center_px;
    assert_eq!(f.image.get(d.x.round() as u32, d.y.round() as u32), (0.10f64 * 1.5 * 255.0).round() as u16);
}

/// Mutation: the vertical pass reading one row low (effects.wgsl
/// `strip_row`) moves dot 0's centroid by 0.041 px (bound 0.005): fails.
#[test]
fn blur_keeps_centroid_and_dot_mass() {
    let cam = camera();
    let mut r = renderer(&cam);
    let l = look();
    let p = tilted(1.0, 0.4, 0.7, [0.01, 0.0]);
    let sharp = r.render_pattern(&l, &p, &exact16(), 0).expect("render");
    let blurred = r.render_pattern(&l, &p, &ImageSpec { blur_sigma: 1.5, ..exact16() }, 0).expect("render");
    let mut changed = 0;
    for d in sharp.truth.dots.iter() {
        let win = window(&cam, &l.pattern.dots[d.id], &p, 8.0);
        let (c0, a0) = measure(&sharp.image, &l, win);
        let (c1, a1) = measure(&blurred.image, &l, win);
        assert!((c1 - c0).norm() < 0.005, "dot {}: blur moved the centroid by {}", d.id, (c1 - c0).norm());
        assert!((a1 / a0 - 1.0).abs() < 1e-3, "dot {}: blur changed the mass {a0} -> {a1}", d.id);
        let (x, y) = (win.0 + 2, (win.1 + win.3) / 2);
        changed += (sharp.image.get(x, y) != blurred.image.get(x, y)) as usize;
    }
    let diff = sharp.image.data.iter().zip(&blurred.image.data).filter(|(a, b)| a != b).count();
    assert!(diff > 1000, "blur changed only {diff} pixels");
    let _ = changed;
}

#[test]
fn bad_input_is_an_error_naming_the_key() {
    let cam = camera();
    let mut r = renderer(&cam);
    let l = look();
    let p = tilted(1.0, 0.0, 0.0, [0.0, 0.0]);
    let e = r.render_pattern(&l, &p, &ImageSpec { bit_depth: 12, ..ImageSpec::default() }, 0).expect_err("bad input must fail").to_string();
    assert!(e.contains("bit_depth"), "{e}");
    let mut bad = l.clone();
    bad.plate_level = 1.5;
    let e = r.render_pattern(&bad, &p, &exact16(), 0).expect_err("bad input must fail").to_string();
    assert!(e.contains("plate_level"), "{e}");
    let nan = nalgebra::Isometry3::translation(f64::NAN, 0.0, 1.0);
    assert!(r.render_pattern(&l, &nan, &exact16(), 0).is_err());
    let e = jointfree_render::Renderer::new(&jointfree_scene::Camera { fx: -1.0, ..cam }).expect_err("bad input must fail").to_string();
    assert!(e.contains("camera.fx"), "{e}");
}
