//! Accuracy of the rendered images against the analytic truth (GPU: runs on
//! lavapipe in CI; a missing adapter fails, never skips).

mod common;

use common::*;
use jointfree_render::{dot_truth, PatternLook, Renderer};
use jointfree_scene::{Camera, Dot, Pattern, Polarity};
use nalgebra::{Point2, Point3};

/// Renders `look` at each pose, measures every visible dot's intensity
/// centroid and area, and returns the worst errors against the truth:
/// (centroid px, relative area, largest perspective bias seen).
fn worst_errors(r: &mut Renderer, cam: &Camera, look: &PatternLook, poses: &[nalgebra::Isometry3<f64>], name: &str) -> (f64, f64, f64) {
    let (mut worst_c, mut worst_a, mut bias) = (0.0f64, 0.0f64, 0.0f64);
    for (k, p) in poses.iter().enumerate() {
        let f = r.render_pattern(look, p, &exact16(), 0).expect("render");
        let mut seen = 0;
        for d in f.truth.dots.iter().filter(|d| d.visible) {
            let (c, a) = measure(&f.image, look, window(cam, &look.pattern.dots[d.id], p, 3.0));
            let ec = (c - d.centroid_px).norm();
            let ea = (a / d.area_px - 1.0).abs();
            if ec > 0.002 || ea > 1e-3 {
                eprintln!("{name} pose {k} dot {}: centroid error {ec:.5} px, area error {ea:.2e}; image {}", d.id, dump(&f.image, &format!("{name}-{k}")));
            }
            worst_c = worst_c.max(ec);
            worst_a = worst_a.max(ea);
            bias = bias.max((d.centroid_px - d.center_px).norm());
            seen += 1;
        }
        assert!(seen >= 6, "{name} pose {k}: only {seen} dots in view");
    }
    (worst_c, worst_a, bias)
}

fn tilted_poses() -> Vec<nalgebra::Isometry3<f64>> {
    let mut poses = Vec::new();
    for (i, tilt_deg) in [0.0f64, 15.0, 30.0, 45.0].into_iter().enumerate() {
        for (j, az) in [0.3f64, 1.2, 2.6].into_iter().enumerate() {
            let off = [0.02 * (i as f64 - 1.5), 0.015 * (j as f64 - 1.0)];
            poses.push(tilted(0.95 + 0.03 * j as f64, tilt_deg.to_radians(), az, off));
        }
    }
    poses
}

/// Mutation: comparing with the truth's projected centres instead of its
/// area centroids fails by the perspective bias, up to 0.166 px here (the
/// test asserts it exceeds 0.1 px, 50x the tolerance).
#[test]
fn centroids_and_areas_match_the_projected_discs_up_to_45_degrees() {
    let cam = camera();
    let mut r = renderer(&cam);
    let (c, a, bias) = worst_errors(&mut r, &cam, &look(), &tilted_poses(), "tilt");
    eprintln!("dark dots, tilts 0-45 deg: worst centroid error {c:.5} px (limit 0.002), worst area error {:.4} % (limit 0.1 %), perspective bias up to {bias:.3} px", a * 100.0);
    // Noise-free: the bounds are the renderer's own accuracy goal.
    jointfree_figures::figure!("accuracy.render.centroid", c)
        .what("rendered dot centroid vs analytic, tilts to 45°, worst")
        .unit("px")
        .digits(4)
        .at_most(0.002, "the renderer's goal (noise-free images)")
        .check();
    jointfree_figures::figure!("accuracy.render.area", a * 100.0)
        .what("rendered dot area vs analytic ellipse, worst")
        .unit("%")
        .digits(4)
        .at_most(0.1, "the renderer's goal (noise-free images)")
        .check();
    // The test can tell: the bias it would have missed is 50x the tolerance.
    assert!(bias > 0.1, "perspective bias {bias}");
}

/// Mutation: the dot's level step always darkening (`−|dot − plate|`,
/// dot_instances.rs) gives centroid 0.081 px, area 110 % off (limits 0.002
/// px, 0.1 %): fails.
#[test]
fn bright_dots_on_a_dark_plate_are_as_exact() {
    let cam = camera();
    let mut r = renderer(&cam);
    let mut l = look();
    l.pattern.polarity = Polarity::Bright;
    l.plate_level = 0.08;
    l.dot_level = 0.93;
    let poses: Vec<_> = tilted_poses().into_iter().step_by(2).collect();
    let (c, a, _) = worst_errors(&mut r, &cam, &l, &poses, "bright");
    eprintln!("bright dots: worst centroid error {c:.5} px, worst area error {:.4} %", a * 100.0);
    assert!(c <= 0.002 && a <= 1e-3, "centroid {c} px, area {a}");
}

/// Mutation: the projected centres instead of the area centroids fail by
/// up to 0.187 px through this lens (printed, and asserted large).
#[test]
fn distorted_centroids_match_the_truth_and_show_the_bias_against_projected_centres() {
    let cam = Camera { distortion: [-0.22, 0.09, 6e-4, -4e-4, -0.01], ..camera() };
    let mut r = renderer(&cam);
    let l = look();
    // Off-centre poses, where the lens bends the most.
    let poses = [
        tilted(0.9, 0.5, 0.4, [0.12, 0.09]),
        tilted(1.0, 0.3, 2.0, [-0.14, 0.08]),
        tilted(0.95, 0.7, 4.0, [-0.1, -0.1]),
        tilted(1.0, 0.0, 0.0, [0.16, -0.11]),
    ];
    let (mut worst, mut bias_max, mut opencv_max) = (0.0f64, 0.0f64, 0.0f64);
    for (k, p) in poses.iter().enumerate() {
        let f = r.render_pattern(&l, p, &exact16(), 0).expect("render");
        for d in f.truth.dots.iter().filter(|d| d.visible) {
            let (c, _) = measure(&f.image, &l, window(&cam, &l.pattern.dots[d.id], p, 3.0));
            // The truth's projected centre against OpenCV's projectPoints,
            // an independent implementation of the same lens model.
            let dot = &l.pattern.dots[d.id];
            let centre = opencv_project(&cam, p, [dot.x, dot.y]);
            opencv_max = opencv_max.max((centre - d.center_px).norm());
            let bias = d.centroid_px - centre;
            let err = (c - d.centroid_px).norm();
            worst = worst.max(err);
            bias_max = bias_max.max(bias.norm());
            if err > 0.002 {
                eprintln!("pose {k} dot {}: error {err:.5} px; image {}", d.id, dump(&f.image, &format!("distorted-{k}")));
            }
        }
    }
    eprintln!("distorted lens: worst centroid error {worst:.5} px (limit 0.002); bias centroid - projected centre up to {bias_max:.3} px; truth's centre vs OpenCV's projectPoints {opencv_max:.2e} px");
    // projectPoints computes in doubles too: only rounding separates them.
    assert!(opencv_max < 1e-9, "the truth's projected centre is {opencv_max} px from OpenCV's");
    assert!(worst <= 0.002, "distorted centroid error {worst}");
    assert!(bias_max > 0.05, "the bias should be visible, got {bias_max}");
}

/// Exact area of the conic region {q(x, y) < 0} inside a pixel square, by
/// adaptive Simpson over x of the exact covered chord length.
fn conic_area_in_pixel(c: &[f64; 6], px: f64, py: f64) -> f64 {
    // q = a x^2 + 2 b x y + cc y^2 + 2 d x + 2 e y + f, with cc > 0.
    let [a, b, cc, d, e, f] = *c;
    let (y0, y1) = (py - 0.5, py + 0.5);
    let chord = |x: f64| {
        let bb = b * x + e;
        let disc = bb * bb - cc * (a * x * x + 2.0 * d * x + f);
        if disc <= 0.0 {
            return 0.0;
        }
        let s = disc.sqrt();
        let (lo, hi) = ((-bb - s) / cc, (-bb + s) / cc);
        (hi.min(y1) - lo.max(y0)).max(0.0)
    };
    #[allow(clippy::too_many_arguments)]
    fn simpson(f: &dyn Fn(f64) -> f64, a: f64, b: f64, fa: f64, fm: f64, fb: f64, whole: f64, depth: u32) -> f64 {
        let m = 0.5 * (a + b);
        let (lm, rm) = (0.5 * (a + m), 0.5 * (m + b));
        let (flm, frm) = (f(lm), f(rm));
        let left = (m - a) / 6.0 * (fa + 4.0 * flm + fm);
        let right = (b - m) / 6.0 * (fm + 4.0 * frm + fb);
        if depth == 0 || (left + right - whole).abs() < 1e-12 {
            return left + right + (left + right - whole) / 15.0;
        }
        simpson(f, a, m, fa, flm, fm, left, depth - 1) + simpson(f, m, b, fm, frm, fb, right, depth - 1)
    }
    let (x0, x1) = (px - 0.5, px + 0.5);
    let n = 16;
    let mut total = 0.0;
    for k in 0..n {
        let (a0, b0) = (x0 + (x1 - x0) * k as f64 / n as f64, x0 + (x1 - x0) * (k + 1) as f64 / n as f64);
        let (fa, fm, fb) = (chord(a0), chord(0.5 * (a0 + b0)), chord(b0));
        let whole = (b0 - a0) / 6.0 * (fa + 4.0 * fm + fb);
        total += simpson(&chord, a0, b0, fa, fm, fb, whole, 30);
    }
    total
}

/// The image conic of a dot (undistorted camera), normalised so that the
/// inside is negative.
fn image_conic(cam: &Camera, dot: &Dot, pose: &nalgebra::Isometry3<f64>) -> [f64; 6] {
    let m = pose.rotation.to_rotation_matrix();
    let m = m.matrix();
    let g = cam.k() * nalgebra::Matrix3::from_columns(&[m.column(0).into_owned(), m.column(1).into_owned(), pose.translation.vector]);
    let q = nalgebra::Matrix3::new(1.0, 0.0, -dot.x, 0.0, 1.0, -dot.y, -dot.x, -dot.y, dot.x * dot.x + dot.y * dot.y - dot.r * dot.r);
    let gi = g.try_inverse().expect("invertible");
    let mut c = gi.transpose() * q * gi;
    let centre = cam.project(&(pose * Point3::new(dot.x, dot.y, 0.0))).expect("front");
    let v = nalgebra::Vector3::new(centre.x, centre.y, 1.0);
    if (v.transpose() * c * v)[0] > 0.0 {
        c = -c;
    }
    let s = c[(1, 1)];
    [c[(0, 0)] / s, c[(0, 1)] / s, 1.0, c[(0, 2)] / s, c[(1, 2)] / s, c[(2, 2)] / s]
}

/// Mutation: the edge pixels' sub-cells sampled at their corners instead
/// of their centres (pattern.wgsl `coverage`) is 23.4 % of a pixel off
/// (limit 0.2 %): fails.
#[test]
fn edge_pixel_coverage_matches_the_exact_area() {
    let cam = camera();
    let mut r = renderer(&cam);
    let l = look();
    let mut worst = 0.0f64;
    let mut edge_pixels = 0;
    for (name, p) in [("fronto-parallel", tilted(1.0, 0.0, 0.0, [0.0123, -0.0071])), ("tilted 40 deg", tilted(0.9, 0.7, 0.9, [-0.01, 0.02]))] {
        let f = r.render_pattern(&l, &p, &exact16(), 0).expect("render");
        for (id, dot) in l.pattern.dots.iter().enumerate().step_by(4) {
            let conic = image_conic(&cam, dot, &p);
            let (x0, y0, x1, y1) = window(&cam, dot, &p, 2.0);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let exact = conic_area_in_pixel(&conic, x as f64, y as f64);
                    let got = coverage(&f.image, &l, x, y);
                    if exact > 1e-9 && exact < 1.0 - 1e-9 {
                        edge_pixels += 1;
                    }
                    let err = (got - exact).abs();
                    if err > 0.002 {
                        eprintln!("{name} dot {id} pixel ({x}, {y}): coverage {got:.6} vs exact {exact:.6}");
                    }
                    worst = worst.max(err);
                }
            }
        }
    }
    eprintln!("coverage of {edge_pixels} edge pixels: worst error {:.5} % of a pixel (limit 0.2 %)", worst * 100.0);
    assert!(edge_pixels > 200);
    jointfree_figures::figure!("accuracy.render.coverage", worst * 100.0)
        .what(format!("edge-pixel coverage vs exact area, worst of {edge_pixels} pixels"))
        .unit("% of a pixel")
        .digits(3)
        .at_most(0.2, "the renderer's goal (noise-free images)")
        .check();
}

/// Mutation: the edge frame without the fragment's `− 0.5` (pattern.wgsl
/// `edge_frame`) renders the dot at (599.5, 499.5) for (600, 500) (bound
/// 1e-4 px): fails.
#[test]
fn no_half_pixel_shift() {
    // A fronto-parallel dot on the optical axis of a camera whose principal
    // point is a pixel centre must be centred on that pixel, symmetric about
    // it; moved by half a pixel it must be symmetric about a pixel edge.
    let cam = Camera { cx: 600.0, cy: 500.0, ..camera() };
    let mut r = renderer(&cam);
    let l = PatternLook { pattern: Pattern { polarity: Polarity::Dark, viewed_from: jointfree_scene::Face::PlusZ, dots: (0..4).map(|k| Dot { x: 0.06 * k as f64, y: 0.0, r: 0.005 }).collect() }, ..look() };
    for (shift_px, centre) in [(0.0, Point2::new(600.0, 500.0)), (0.5, Point2::new(600.5, 500.0))] {
        let p = tilted(1.0, 0.0, 0.0, [shift_px / 2200.0, 0.0]);
        let f = r.render_pattern(&l, &p, &exact16(), 0).expect("render");
        let t = dot_truth(&cam, &l.pattern, &p);
        assert!((t[0].center_px - centre).norm() < 1e-9, "truth centre {}", t[0].center_px);
        let (c, _) = measure(&f.image, &l, window(&cam, &l.pattern.dots[0], &p, 3.0));
        eprintln!("dot at {centre}: rendered centroid {c} (offset {:.2e} px)", (c - centre).norm());
        assert!((c - centre).norm() < 1e-4, "centroid {c} vs {centre}: a half-pixel shift would show as 0.5");
        // Mirror symmetry of the pixels themselves.
        let (cx2, cy) = ((2.0 * centre.x) as i64, centre.y as i64);
        for dy in -14i64..=14 {
            for x in 585i64..=615 {
                let xm = cx2 - x;
                let (a, b) = (f.image.get(x as u32, (cy + dy) as u32) as i64, f.image.get(xm as u32, (cy - dy) as u32) as i64);
                assert!((a - b).abs() <= 1, "pixel ({x}, {}) = {a} but its mirror ({xm}, {}) = {b}", cy + dy, cy - dy);
            }
        }
    }
}

/// Mutation: the dots' blending by `Max` instead of `Add`
/// (renderer/setup.rs) loses the pair: area 100 % off, centroid NaN: fails.
#[test]
fn dots_closer_than_their_footprints_are_still_exact() {
    // Footprints that share pixels take the blended path: the coverages of
    // two dots 1.2 px apart add up in the pixels between them.
    let cam = camera();
    let mut r = renderer(&cam);
    let gap_px = 1.2;
    let radius = 0.006;
    let gap = gap_px / 2200.0;
    let dots = vec![
        Dot { x: -radius - gap / 2.0, y: 0.0, r: radius },
        Dot { x: radius + gap / 2.0, y: 0.0, r: radius },
        Dot { x: 0.0, y: 0.04, r: 0.009 },
        Dot { x: 0.05, y: -0.03, r: 0.007 },
    ];
    let l = PatternLook { pattern: Pattern { polarity: Polarity::Dark, viewed_from: jointfree_scene::Face::PlusZ, dots }, ..look() };
    let p = tilted(1.0, 0.3, 0.2, [0.003, 0.001]);
    let f = r.render_pattern(&l, &p, &exact16(), 0).expect("render");
    // Both close dots measured together: the window holds both.
    let (x0, y0, _, y1) = window(&cam, &l.pattern.dots[0], &p, 3.0);
    let (_, _, x1, _) = window(&cam, &l.pattern.dots[1], &p, 3.0);
    let (c, a) = measure(&f.image, &l, (x0, y0, x1, y1));
    let (t0, t1) = (&f.truth.dots[0], &f.truth.dots[1]);
    let area = t0.area_px + t1.area_px;
    let centroid = (t0.centroid_px.coords * t0.area_px + t1.centroid_px.coords * t1.area_px) / area;
    let (ec, ea) = ((c.coords - centroid).norm(), (a / area - 1.0).abs());
    eprintln!("two dots {gap_px} px apart: joint centroid error {ec:.5} px, area error {:.4} %", ea * 100.0);
    assert!(ec <= 0.002 && ea <= 1e-3, "centroid {ec}, area {ea}; image {}", dump(&f.image, "close-dots"));
}

/// OpenCV's `projectPoints` of a pattern point (z = 0) at `camera_from_pattern`.
fn opencv_project(cam: &Camera, camera_from_pattern: &nalgebra::Isometry3<f64>, xy: [f64; 2]) -> nalgebra::Point2<f64> {
    use opencv::core::{Mat, Point2d, Point3d, Vector};
    use opencv::prelude::*;
    let r = camera_from_pattern.rotation.scaled_axis();
    let t = camera_from_pattern.translation.vector;
    let rvec = Mat::from_slice(&[r.x, r.y, r.z]).expect("rvec").try_clone().expect("rvec");
    let tvec = Mat::from_slice(&[t.x, t.y, t.z]).expect("tvec").try_clone().expect("tvec");
    let k = Mat::from_slice_2d(&[[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]]).expect("K");
    let dist = Mat::from_slice(&cam.distortion).expect("distortion").try_clone().expect("distortion");
    let obj: Vector<Point3d> = Vector::from_iter([Point3d::new(xy[0], xy[1], 0.0)]);
    let mut img: Vector<Point2d> = Vector::new();
    opencv::calib3d::project_points(&obj, &rvec, &tvec, &k, &dist, &mut img, &mut opencv::core::no_array(), 0.0).expect("projectPoints");
    let q = img.get(0).expect("one point");
    nalgebra::Point2::new(q.x, q.y)
}
