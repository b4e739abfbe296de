//! Small golden images, made on lavapipe, compared with a tolerance. On
//! failure the test writes NAME-actual.png and NAME-difference.png beside
//! the reference. `JOINTFREE_BLESS=1` rewrites the references, keeping the
//! previous one as NAME-old.png beside NAME-bless-difference.png, to look
//! at before committing. A golden only says the renderer did not change:
//! each image is also checked against an independent property, its dots'
//! intensity centroids against the analytic ones of the truth, which a
//! re-bless cannot hide.

mod common;

use std::path::{Path, PathBuf};

use common::*;
use jointfree_render::{PatternLook, RenderedFrame, Renderer, RobotLook};
use jointfree_scene::scenario::ImageSpec;
use jointfree_scene::{Camera, GrayImage, Pattern, Polarity, Scenario};

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

/// Compares with the reference: at most `max_diff` grey levels anywhere and
/// a mean absolute difference below `mean_diff`.
fn check(name: &str, actual: &GrayImage, max_diff: u16, mean_diff: f64) {
    let dir = golden_dir();
    let reference = dir.join(format!("{name}.png"));
    if std::env::var_os("JOINTFREE_BLESS").is_some() {
        if let Ok(old) = GrayImage::load_png(&reference) {
            let _ = old.save_png(&dir.join(format!("{name}-old.png")));
            if (old.width, old.height) == (actual.width, actual.height) {
                let mut diff = GrayImage::new(actual.width, actual.height, 255);
                for (d, (a, b)) in diff.data.iter_mut().zip(actual.data.iter().zip(&old.data)) {
                    *d = (a.abs_diff(*b) as u32 * 32).min(255) as u16;
                }
                let _ = diff.save_png(&dir.join(format!("{name}-bless-difference.png")));
            }
        }
        actual.save_png(&reference).expect("write reference");
        eprintln!("blessed {} (the previous one: {name}-old.png, their difference x32: {name}-bless-difference.png)", reference.display());
        return;
    }
    let expected = GrayImage::load_png(&reference).unwrap_or_else(|e| panic!("missing golden image (run with JOINTFREE_BLESS=1 on lavapipe to make it): {e}"));
    let actual_path = dir.join(format!("{name}-actual.png"));
    let diff_path = dir.join(format!("{name}-difference.png"));
    let same_shape = (expected.width, expected.height, expected.max_value) == (actual.width, actual.height, actual.max_value);
    let (mut worst, mut sum) = (0u16, 0.0);
    let mut diff = GrayImage::new(actual.width, actual.height, 255);
    if same_shape {
        for (i, (a, b)) in actual.data.iter().zip(&expected.data).enumerate() {
            let d = a.abs_diff(*b);
            worst = worst.max(d);
            sum += d as f64;
            diff.data[i] = (d as u32 * 32).min(255) as u16;
        }
    }
    let mean = sum / actual.data.len() as f64;
    if !same_shape || worst > max_diff || mean > mean_diff {
        let _ = actual.save_png(&actual_path);
        let _ = diff.save_png(&diff_path);
        panic!(
            "{name}: differs from {} (max {worst} > {max_diff} or mean {mean:.3} > {mean_diff}, same shape {same_shape}); wrote {} and {}",
            reference.display(),
            actual_path.display(),
            diff_path.display()
        );
    }
    let _ = std::fs::remove_file(&actual_path);
    let _ = std::fs::remove_file(&diff_path);
}

fn small_camera(distortion: [f64; 5]) -> Camera {
    Camera { width: 96, height: 72, fx: 160.0, fy: 160.0, cx: 47.3, cy: 35.6, distortion }
}

fn small_look() -> PatternLook {
    PatternLook { pattern: Pattern::grid(3, 0.06, 0.011, 0.016, Polarity::Dark), plate_level: 0.8, dot_level: 0.15 }
}

fn render(cam: &Camera, f: impl FnOnce(&mut Renderer) -> RenderedFrame) -> RenderedFrame {
    let mut r = renderer(cam);
    f(&mut r)
}

/// The independent check: each visible dot's intensity centroid, from the
/// coverage (plate - v) / (plate - dot) over a disc around it (the plate's
/// level measured on the disc's rim, the dot's scaled with it: vignetting
/// darkens both), against the truth's analytic area centroid, within
/// `tol` px; the disc reaches `pad` px beyond the dot's radius. Blur moves no centroid; noise and the 8-bit step move it by
/// a little. Returns the worst error.
fn centroids_match_the_truth(name: &str, frame: &RenderedFrame, plate: f64, dot: f64, pad: f64, tol: f64) -> f64 {
    let img = &frame.image;
    let (w, h) = (img.width as i64, img.height as i64);
    let (mut checked, mut worst) = (0, 0.0f64);
    for t in frame.truth.dots.iter().filter(|t| t.visible) {
        let r = (t.area_px / std::f64::consts::PI).sqrt() + pad;
        let (x0, x1) = ((t.centroid_px.x - r).floor() as i64, (t.centroid_px.x + r).ceil() as i64);
        let (y0, y1) = ((t.centroid_px.y - r).floor() as i64, (t.centroid_px.y + r).ceil() as i64);
        if x0 < 0 || y0 < 0 || x1 >= w || y1 >= h {
            continue;
        }
        let dist = |x: i64, y: i64| (x as f64 - t.centroid_px.x).hypot(y as f64 - t.centroid_px.y);
        let rim: Vec<f64> = (y0..=y1).flat_map(|y| (x0..=x1).map(move |x| (x, y))).filter(|&(x, y)| dist(x, y) <= r && dist(x, y) > r - 1.5).map(|(x, y)| img.data[(y * w + x) as usize] as f64).collect();
        let plate_here = rim.iter().sum::<f64>() / rim.len() as f64;
        let dot_here = dot / plate * plate_here;
        let (mut m, mut mx, mut my) = (0.0, 0.0, 0.0);
        for y in y0..=y1 {
            for x in x0..=x1 {
                if dist(x, y) > r {
                    continue;
                }
                let c = (plate_here - img.data[(y * w + x) as usize] as f64) / (plate_here - dot_here);
                m += c;
                mx += c * x as f64;
                my += c * y as f64;
            }
        }
        let e = ((mx / m - t.centroid_px.x).powi(2) + (my / m - t.centroid_px.y).powi(2)).sqrt();
        assert!(e < tol, "{name}: dot {} intensity centroid {:.4} px from the analytic one (limit {tol})", t.id, e);
        worst = worst.max(e);
        checked += 1;
    }
    assert!(checked >= 4, "{name}: only {checked} dots checked");
    eprintln!("{name}: {checked} dots, intensity centroids within {worst:.4} px of the analytic ones");
    worst
}

/// Mutation: the edge pixels' sub-cells sampled at their corners
/// (pattern.wgsl `coverage`) differs from the golden image by up to 36
/// levels, 0.392 on average (limits 1, 0.01): fails.
#[test]
fn golden_pattern_tilted() {
    let cam = small_camera([0.0; 5]);
    let f = render(&cam, |r| r.render_pattern(&small_look(), &tilted(0.6, 0.6, 0.8, [0.01, -0.005]), &ImageSpec::default_exact(), 0).expect("render"));
    check("pattern_tilted", &f.image, 1, 0.01);
    centroids_match_the_truth("pattern_tilted", &f, 0.8, 0.15, 4.0, CENTROID_TOL);
}

/// Mutation: the tangential coefficients p1 and p2 swapped in the
/// shader's `distort` (pattern.wgsl) differs by up to 17 levels, 0.105 on
/// average (limits 1, 0.01): fails.
#[test]
fn golden_pattern_distorted() {
    let cam = small_camera([-0.3, 0.1, 0.002, -0.001, 0.0]);
    let f = render(&cam, |r| r.render_pattern(&small_look(), &tilted(0.5, 0.3, 2.0, [0.03, 0.02]), &ImageSpec::default_exact(), 0).expect("render"));
    check("pattern_distorted", &f.image, 1, 0.01);
    centroids_match_the_truth("pattern_distorted", &f, 0.8, 0.15, 4.0, CENTROID_TOL);
}

/// Mutation: the vignetting linear in r instead of r² (sensor.wgsl)
/// differs by up to 11 levels, 2.82 on average (limits 2, 0.05): fails.
#[test]
fn golden_scene_blur_noise() {
    let s = Scenario::default_scenario();
    let cam = Camera { width: 128, height: 96, fx: 220.0, fy: 220.0, cx: 63.5, cy: 47.5, distortion: [0.0; 5] };
    let mut robot = RobotLook::from_scenario(&s);
    robot.platform_margin = 0.0;
    let p = s.camera_from_pattern(&s.home_pose());
    let spec = ImageSpec { blur_sigma: 0.8, read_noise: 3.0, full_well: 10000.0, vignetting: 0.25, ..ImageSpec::default() };
    let f = render(&cam, |r| r.render_scene(&PatternLook::from_scenario(&s), &robot, &p, &spec, 3).expect("render"));
    // Noise is a hash of the pixel: identical on one driver, so the
    // tolerance only absorbs other drivers' rounding.
    check("scene_blur_noise", &f.image, 2, 0.05);
    // Dots 1.8 px in radius, 7.7 px apart: the disc stops short of the next.
    centroids_match_the_truth("scene_blur_noise", &f, s.pattern.plate_level, s.pattern.dot_level, 2.5, SCENE_CENTROID_TOL);
}

/// The dots' intensity centroids against the truth's, in the 8-bit exact
/// goldens: within 0.0079 and 0.0073 px (the 8-bit step alone; the images
/// are deterministic, so the figure is fixed and the limit, twice it,
/// catches a renderer that moves a dot by a hundredth of a pixel).
/// Mutation: the truth taken at wgpu's fragment centres (+0.5 px) fails
/// every dot.
const CENTROID_TOL: f64 = 0.015;
/// The same in the scene golden (blur 0.8 px, read noise 3, shot noise,
/// vignetting; dots 1.8 px in radius): within 0.0685 px, what its fixed
/// noise gives such small dots (about 2.5 times their σ of 0.03 px); the
/// limit is 5 σ.
const SCENE_CENTROID_TOL: f64 = 0.15;

trait Exact {
    fn default_exact() -> Self;
}

impl Exact for ImageSpec {
    fn default_exact() -> Self {
        ImageSpec { read_noise: 0.0, ..ImageSpec::default() }
    }
}
