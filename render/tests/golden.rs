//! Small golden images, made on lavapipe, compared with a tolerance. On
//! failure the test writes NAME-actual.png and NAME-difference.png beside
//! the reference. `JOINTFREE_BLESS=1` rewrites the references.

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
        actual.save_png(&reference).expect("write reference");
        eprintln!("blessed {}", reference.display());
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

fn render(cam: &Camera, f: impl FnOnce(&mut Renderer) -> RenderedFrame) -> GrayImage {
    let mut r = renderer(cam);
    f(&mut r).image
}

#[test]
fn golden_pattern_tilted() {
    let cam = small_camera([0.0; 5]);
    let img = render(&cam, |r| r.render_pattern(&small_look(), &tilted(0.6, 0.6, 0.8, [0.01, -0.005]), &ImageSpec::default_exact(), 0).expect("render"));
    check("pattern_tilted", &img, 1, 0.01);
}

#[test]
fn golden_pattern_distorted() {
    let cam = small_camera([-0.3, 0.1, 0.002, -0.001, 0.0]);
    let img = render(&cam, |r| r.render_pattern(&small_look(), &tilted(0.5, 0.3, 2.0, [0.03, 0.02]), &ImageSpec::default_exact(), 0).expect("render"));
    check("pattern_distorted", &img, 1, 0.01);
}

#[test]
fn golden_scene_blur_noise() {
    let s = Scenario::default_scenario();
    let cam = Camera { width: 128, height: 96, fx: 220.0, fy: 220.0, cx: 63.5, cy: 47.5, distortion: [0.0; 5] };
    let mut robot = RobotLook::from_scenario(&s);
    robot.platform_margin = 0.0;
    let p = s.camera_from_pattern(&s.home_pose());
    let spec = ImageSpec { blur_sigma: 0.8, read_noise: 3.0, full_well: 10000.0, vignetting: 0.25, ..ImageSpec::default() };
    let img = render(&cam, |r| r.render_scene(&PatternLook::from_scenario(&s), &robot, &p, &spec, 3).expect("render"));
    // Noise is a hash of the pixel: identical on one driver, so the
    // tolerance only absorbs other drivers' rounding.
    check("scene_blur_noise", &img, 2, 0.05);
}

trait Exact {
    fn default_exact() -> Self;
}

impl Exact for ImageSpec {
    fn default_exact() -> Self {
        ImageSpec { read_noise: 0.0, ..ImageSpec::default() }
    }
}
