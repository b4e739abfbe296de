//! Shared helpers of the GPU tests. A missing adapter fails the test.
#![allow(dead_code)]

use jointfree_render::{GrayImage, PatternLook, RenderedFrame, Renderer};
use jointfree_scene::scenario::ImageSpec;
use jointfree_scene::{Camera, Dot, Pattern, Polarity};
use nalgebra::{Isometry3, Point2, Point3, Vector3};

pub fn renderer(camera: &Camera) -> Renderer {
    let r = Renderer::new(camera).unwrap_or_else(|e| panic!("GPU tests need a wgpu adapter (lavapipe in CI), none usable: {e}"));
    eprintln!("adapter: {}", r.adapter_name());
    r
}

pub fn camera() -> Camera {
    Camera { width: 1280, height: 1024, fx: 2200.0, fy: 2200.0, cx: 641.3, cy: 509.8, distortion: [0.0; 5] }
}

pub fn look() -> PatternLook {
    PatternLook { pattern: Pattern::grid(3, 0.05, 0.008, 0.012, Polarity::Dark), plate_level: 0.85, dot_level: 0.10 }
}

/// Noise-free, blur-free, 16-bit.
pub fn exact16() -> ImageSpec {
    ImageSpec { blur_sigma: 0.0, vignetting: 0.0, read_noise: 0.0, full_well: 0.0, exposure: 1.0, bit_depth: 16, seed: 1 }
}

pub fn pose(t: [f64; 3], r: [f64; 3]) -> Isometry3<f64> {
    jointfree_kinematics::se3::pose_from_vectors(Vector3::from(t), Vector3::from(r))
}

/// A pose looking at the pattern centre from `distance` with the plate
/// tilted by `tilt` radians about the in-plane direction at `azimuth`.
/// The camera looks at the printed (+z) face, as in the default scenario
/// (camera_from_pattern rotated by pi about x, then tilted).
pub fn tilted(distance: f64, tilt: f64, azimuth: f64, offset: [f64; 2]) -> Isometry3<f64> {
    let axis = Vector3::new(azimuth.cos(), azimuth.sin(), 0.0);
    let flip = nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(std::f64::consts::PI, 0.0, 0.0));
    let tilt = nalgebra::UnitQuaternion::from_scaled_axis(axis * tilt);
    Isometry3::from_parts(nalgebra::Translation3::new(offset[0], offset[1], distance), tilt * flip)
}

/// Rim of a dot in pixels, for a measuring window.
pub fn window(camera: &Camera, dot: &Dot, pose: &Isometry3<f64>, pad: f64) -> (u32, u32, u32, u32) {
    let (mut x0, mut y0, mut x1, mut y1) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
    for k in 0..256 {
        let t = 2.0 * std::f64::consts::PI * k as f64 / 256.0;
        let p = camera.project(&(pose * Point3::new(dot.x + dot.r * t.cos(), dot.y + dot.r * t.sin(), 0.0))).expect("in front");
        x0 = x0.min(p.x);
        y0 = y0.min(p.y);
        x1 = x1.max(p.x);
        y1 = y1.max(p.y);
    }
    let clamp = |v: f64, hi: u32| v.round().clamp(0.0, hi as f64 - 1.0) as u32;
    (clamp(x0 - pad, camera.width), clamp(y0 - pad, camera.height), clamp(x1 + pad, camera.width), clamp(y1 + pad, camera.height))
}

/// Coverage of one pixel by the dot, from its grey level, against the
/// quantised plate and dot levels.
pub fn coverage(img: &GrayImage, look: &PatternLook, x: u32, y: u32) -> f64 {
    let m = img.max_value as f64;
    let plate = (look.plate_level * m).round();
    let dot = (look.dot_level * m).round();
    (plate - img.get(x, y) as f64) / (plate - dot)
}

/// Intensity centroid and area (sum of coverages) of a dot in a window.
pub fn measure(img: &GrayImage, look: &PatternLook, win: (u32, u32, u32, u32)) -> (Point2<f64>, f64) {
    let (mut s, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for y in win.1..=win.3 {
        for x in win.0..=win.2 {
            let w = coverage(img, look, x, y);
            s += w;
            sx += w * x as f64;
            sy += w * y as f64;
        }
    }
    (Point2::new(sx / s, sy / s), s)
}

/// Writes an image a failing test judged, and says where.
pub fn dump(img: &GrayImage, name: &str) -> String {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"));
    let p = dir.join(format!("{name}.png"));
    match img.save_png(&p) {
        Ok(()) => p.display().to_string(),
        Err(e) => format!("(could not write {}: {e})", p.display()),
    }
}

/// The scene's pixels against its truth's visibility: each dot the exact
/// occlusion test calls visible is drawn as in the pattern-only render
/// `clean` (within 1 level over its window plus 2 px), and each one it
/// calls hidden has pixels that are neither dot nor plate (the occluder).
pub fn assert_dots_match_their_visibility(f: &RenderedFrame, clean: &RenderedFrame, l: &PatternLook, cam: &Camera, p: &Isometry3<f64>) {
    let m = 65535.0;
    for d in &f.truth.dots {
        let dot = &l.pattern.dots[d.id];
        if d.visible {
            let (x0, y0, x1, y1) = window(cam, dot, p, 2.0);
            for yy in y0..=y1 {
                for xx in x0..=x1 {
                    let (a, b) = (f.image.get(xx, yy) as i64, clean.image.get(xx, yy) as i64);
                    assert!((a - b).abs() <= 1, "dot {} pixel ({xx}, {yy}): scene {a} vs pattern {b}", d.id);
                }
            }
        } else {
            let (x0, y0, x1, y1) = window(cam, dot, p, 0.0);
            let covered = (y0..=y1)
                .flat_map(|yy| (x0..=x1).map(move |xx| (xx, yy)))
                .filter(|&(xx, yy)| {
                    let v = f.image.get(xx, yy) as f64 / m;
                    (v - l.plate_level).abs() > 0.02 && (v - l.dot_level).abs() > 0.02
                })
                .count();
            let centre = f.image.get(d.center_px.x.round() as u32, d.center_px.y.round() as u32) as f64 / m;
            assert!(covered > 0, "dot {} is marked hidden but nothing covers it (centre grey {centre:.3})", d.id);
        }
    }
}
