//! Vision's latency on the frames `jointfree bench` times (the servo path
//! of the default scenario, 40 frames, one core), for profiling:
//! `cargo run --release --example vision_time [track|detect] [PASSES]`,
//! e.g. under `perf record`. Prints the median per frame; asserts nothing.
//! `VT_SHARP=1`: through an ideal lens; `VT_WIDE=1`: the bench's 30-dot
//! pattern through a 1600x1200 camera (`Scenario::with_30_dots`).
//! `VT_DIGEST=1`: also prints a hash of the bits of every pose, covariance
//! and dot centroid, to check that a change meant to be only faster leaves
//! every result as it was. `stages`: detection's stages apart (dot
//! detection, identification, pose), each timed alone on the same frames.
// A measurement script on our own renders: a failure is the answer.
#![allow(clippy::unwrap_used)]

use jointfree_kinematics::se3::{exp_twist, log_pose, pose_distance};
use jointfree_render::{PatternLook, Renderer};
use jointfree_scene::Scenario;
use jointfree_vision::{locate_pattern, PoseSource, Tracker, VisionParams};

fn main() {
    let mode = std::env::args().nth(1).unwrap_or_else(|| "track".into());
    let passes: usize = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(20);
    let sharp = std::env::var("VT_SHARP").is_ok();
    let wide = std::env::var("VT_WIDE").is_ok();
    let _ = opencv::core::set_num_threads(1);
    let mut s = Scenario::default_scenario();
    if sharp {
        s.image = jointfree_scene::scenario::ImageSpec { blur_sigma: 0.0, vignetting: 0.0, full_well: 0.0, ..s.image.clone() };
    }
    if wide {
        s = s.with_30_dots().unwrap();
    }
    let camera = s.camera_model();
    let pattern = s.pattern();
    let look = PatternLook::from_scenario(&s);
    let mut renderer = Renderer::new(&camera).unwrap();
    let (goal, start) = s.servo_poses();
    let step = log_pose(&(start.inverse() * goal)) / 200.0;
    let (mut images, mut truth) = (Vec::new(), Vec::new());
    for k in 0..40u64 {
        let cp = s.camera_from_pattern(&(start * exp_twist(&(step * k as f64))));
        images.push(renderer.render_pattern(&look, &cp, &s.image, k).unwrap().image);
        truth.push(cp);
    }
    let params = VisionParams::default();
    if mode == "stages" {
        stages(&images, &camera, &pattern, &params, passes);
        return;
    }
    let mut times = Vec::new();
    let mut err = 0.0f64;
    let mut digest = std::collections::hash_map::DefaultHasher::new();
    for _ in 0..passes {
        let mut tracker = Tracker::new(camera, pattern.clone(), params.clone());
        for (img, t) in images.iter().zip(&truth) {
            let t0 = std::time::Instant::now();
            let e = if mode == "detect" { locate_pattern(img, &camera, &pattern, &params).unwrap() } else { tracker.update(img).unwrap() };
            let dt = t0.elapsed().as_secs_f64() * 1e3;
            if mode == "detect" || e.mode == PoseSource::Tracking {
                times.push(dt);
                err = err.max(pose_distance(&e.camera_from_pattern, t).0);
                let v = log_pose(&e.camera_from_pattern);
                std::hash::Hash::hash(&v.iter().chain(e.covariance.iter()).copied().chain(e.dots.iter().flat_map(|d| [d.centroid.x, d.centroid.y])).map(f64::to_bits).collect::<Vec<u64>>(), &mut digest);
            }
        }
    }
    if std::env::var("VT_PASSES").is_ok() {
        let per = times.len() / passes;
        for k in 0..passes {
            let mut t: Vec<f64> = times[k * per..(k + 1) * per].to_vec();
            t.sort_by(f64::total_cmp);
            eprintln!("pass {k}: median {:.3} ms", t[t.len() / 2]);
        }
    }
    times.sort_by(f64::total_cmp);
    if wide {
        print!("30 dots at 1600x1200: ");
    }
    println!("{mode}{}: median {:.3} ms a frame over {} frames; worst translation error {:.2} µm", if sharp { " (ideal lens)" } else { "" }, times[times.len() / 2], times.len(), err * 1e6);
    if std::env::var("VT_DIGEST").is_ok() {
        println!("digest of every pose, covariance and centroid: {:016x}", std::hash::Hasher::finish(&digest));
    }
}

/// The median per frame of each of detection's stages, each run alone
/// `passes` times on the frames' own dots: where detection's time goes.
fn stages(images: &[jointfree_scene::GrayImage], camera: &jointfree_scene::Camera, pattern: &jointfree_scene::Pattern, params: &VisionParams, passes: usize) {
    let mut dp = params.dots.clone();
    dp.polarity = pattern.polarity;
    let median = |mut t: Vec<f64>| {
        t.sort_by(f64::total_cmp);
        t[t.len() / 2]
    };
    let time = |f: &mut dyn FnMut()| {
        let t0 = std::time::Instant::now();
        f();
        t0.elapsed().as_secs_f64() * 1e3
    };
    let (mut td, mut ti, mut tp) = (Vec::new(), Vec::new(), Vec::new());
    for img in images {
        let det = jointfree_vision::detect_dots(img, &dp).unwrap();
        let id = jointfree_vision::identify_in_image(img, &det.dots, camera, pattern, None, &params.identify).unwrap();
        for _ in 0..passes {
            td.push(time(&mut || drop(std::hint::black_box(jointfree_vision::detect_dots(img, &dp)))));
            ti.push(time(&mut || drop(std::hint::black_box(jointfree_vision::identify_in_image(img, &det.dots, camera, pattern, None, &params.identify)))));
            tp.push(time(&mut || drop(std::hint::black_box(jointfree_vision::estimate_pose(&id.dots, camera, pattern, None, &params.pose)))));
        }
    }
    println!("stages: dots {:.4} ms, identification {:.4} ms, pose {:.4} ms (median a frame over {} frames)", median(td), median(ti), median(tp), images.len() * passes);
}
