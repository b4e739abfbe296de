//! Latency per 1280x1024 frame of the default scenario (9 dots) and the
//! dense one (49 dots): detection mode, tracking mode, and in the same run
//! the plain OpenCV baseline (SimpleBlobDetector + solvePnP ITERATIVE) on
//! the same images, all on one thread; then the default scenario's frames
//! blurred by σ 0.7 px (the blurred-edge fit's cost, against the sharp
//! frames of the same run). The accuracy of each against the
//! truth and the ratios are printed first (`bench_figures`).
//!
//! Run: `cargo bench -p jointfree-vision --bench vision`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use jointfree_scene::{GrayImage, Scenario};
use jointfree_vision::baseline::baseline_pose;
use jointfree_vision::bench::bench_figures;
use jointfree_vision::synthetic::{blur_on_grid, render, render_ideal, to_image, SyntheticParams};
use jointfree_vision::{locate_pattern, Tracker, VisionParams};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn frames(s: &Scenario, blur_sigma: f64) -> (Vec<GrayImage>, Vec<Isometry3<f64>>) {
    let (cam, pat) = (s.camera_model(), s.pattern());
    let home = s.camera_from_pattern(&s.home_pose());
    let look = SyntheticParams { plate_level: s.pattern.plate_level, dot_level: s.pattern.dot_level, noise_sigma: s.image.read_noise, ..Default::default() };
    // A moving pattern, in frame order, at about the loop's pace (half a
    // millimetre and a few milliradians a frame), so that tracking runs
    // from the previous frame's pose.
    let mut imgs = Vec::new();
    let mut poses = Vec::new();
    for k in 0..30 {
        let a = k as f64 / 100.0;
        let tilt = UnitQuaternion::from_scaled_axis(Vector3::new(0.6, 0.8, 0.0) * (0.6 * a - 0.3) + Vector3::z() * (1.2 * a));
        let pose = Translation3::new(0.03 * a - 0.015, -0.02 * a + 0.01, 0.02 * a) * home * Isometry3::from_parts(Translation3::identity(), tilt);
        let p = SyntheticParams { seed: k, ..look.clone() };
        let img = if blur_sigma > 0.0 {
            let (ideal, _) = render_ideal(&cam, &pat, &pose, &p);
            let blurred = blur_on_grid(ideal.iter().map(|&v| v as f64).collect(), cam.width as usize, cam.height as usize, blur_sigma);
            to_image(&blurred.iter().map(|&v| v as f32).collect::<Vec<f32>>(), cam.width, cam.height, &p, p.seed)
        } else {
            render(&cam, &pat, &pose, &p).0
        };
        imgs.push(img);
        poses.push(pose);
    }
    (imgs, poses)
}

fn benches(c: &mut Criterion) {
    // One core, as the goals are stated.
    let _ = opencv::core::set_num_threads(1);
    for (s, blur_sigma) in [(Scenario::default_scenario(), 0.0), (Scenario::dense_scenario(), 0.0), (Scenario::default_scenario(), 0.7)] {
        let (cam, pat) = (s.camera_model(), s.pattern());
        let (imgs, truth) = frames(&s, blur_sigma);
        let name = if blur_sigma > 0.0 { format!("{}_blur{blur_sigma}", s.name) } else { s.name.clone() };
        let f = bench_figures(&imgs, &truth, &cam, &pat, 5);
        let (gt, gr) = f.accuracy_gain();
        eprintln!(
            "[{}] detection {:.3} ms, tracking {:.3} ms, baseline {:.3} ms per frame: {:.1}x and {:.1}x faster than the baseline; \
             pose error RMS: ours {:.4} mm / {:.4} mrad (tracking {:.4} mm / {:.4} mrad), baseline {:.4} mm / {:.4} mrad: {:.1}x / {:.1}x more accurate; \
             posed {}/{}/{} of {}",
            name, f.detect_ms, f.track_ms, f.baseline_ms, f.detect_speedup(), f.track_speedup(),
            f.detect_translation_rms_m * 1e3, f.detect_rotation_rms_rad * 1e3, f.track_translation_rms_m * 1e3, f.track_rotation_rms_rad * 1e3,
            f.baseline_translation_rms_m * 1e3, f.baseline_rotation_rms_rad * 1e3, gt, gr,
            f.detect_posed, f.track_posed, f.baseline_posed, f.frames
        );
        let params = VisionParams::default();
        let mut g = c.benchmark_group(format!("vision_{name}"));
        g.sample_size(20);
        g.bench_function("detection", |b| {
            let mut k = 0;
            b.iter(|| {
                k = (k + 1) % imgs.len();
                black_box(locate_pattern(&imgs[k], &cam, &pat, &params).ok())
            })
        });
        // Frame k from the tracker's own pose of frame k − 1, forth and back
        // along the path (never a jump).
        let mut tracker = Tracker::new(cam, pat.clone(), params.clone());
        let n = imgs.len();
        g.bench_function("tracking", |b| {
            let mut k = 0;
            b.iter(|| {
                k = (k + 1) % (2 * n - 2);
                black_box(tracker.update(&imgs[if k < n { k } else { 2 * n - 2 - k }]).ok())
            })
        });
        g.bench_function("opencv_baseline", |b| {
            let mut k = 0;
            b.iter(|| {
                k = (k + 1) % imgs.len();
                black_box(baseline_pose(&imgs[k], &cam, &pat).ok())
            })
        });
        g.finish();
    }
}

criterion_group!(vision, benches);
criterion_main!(vision);
