//! Fuzzes the dot extractor, the identifier and the whole pipeline with a
//! seeded mutation loop: random and mutated images into `detect_dots` and
//! `locate_pattern`, random blob lists into `identify`. Every input gives a
//! result whose numbers are sane (finite, inside the image, ids unique and
//! in range) or a `VisionError`; never a panic. Case `k` is drawn from seed
//! `k`, so a failure names the one case to replay.
//!
//! Cases per target: `JOINTFREE_FUZZ_CASES` (default 2 000: a few seconds).
//! The 1 000 000-case run: `JOINTFREE_FUZZ_CASES=1000000 cargo test
//! --release -p jointfree-vision --test fuzz_vision -- --nocapture`.
//! A tiny corpus of pathological PNGs lives in tests/corpus/.
//! `JOINTFREE_FUZZ_SHOW=K` prints the blob list of identify's case K.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use jointfree_kinematics::se3::pose_from_vectors;
use jointfree_scene::pattern::Polarity;
use jointfree_scene::{Camera, GrayImage, Pattern};
use jointfree_vision::synthetic::{render, SyntheticParams};
use jointfree_vision::{detect_dots, identify, locate_pattern, DotParams, IdentifyParams, RefinedDot, VisionError, VisionParams};
use nalgebra::{Isometry3, Matrix2, Point2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Most random blobs added to a list.
const SPURIOUS: usize = 25;

fn cases() -> u64 {
    std::env::var("JOINTFREE_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(2_000)
}

/// A small camera (160x120) so that a case costs microseconds.
fn camera() -> Camera {
    Camera { width: 160, height: 120, fx: 400.0, fy: 401.0, cx: 79.3, cy: 60.1, distortion: [0.02, -0.01, 0.0, 0.0, 0.0] }
}

fn pattern(polarity: Polarity) -> Pattern {
    Pattern::grid(3, 0.05, 0.008, 0.012, polarity)
}

/// Runs `f` on cases 0..n, each seeded by its index, on every core; a
/// panic names the case. Returns how many cases `f` called interesting.
fn fuzz(name: &str, n: u64, f: impl Fn(&mut ChaCha8Rng, u64) -> bool + Sync) -> u64 {
    let t0 = Instant::now();
    let threads = std::thread::available_parallelism().map(|t| t.get()).unwrap_or(1) as u64;
    let hits = AtomicU64::new(0);
    let slowest = std::sync::Mutex::new((0.0f64, 0u64));
    std::thread::scope(|sc| {
        for t in 0..threads {
            let (f, hits, slowest) = (&f, &hits, &slowest);
            sc.spawn(move || {
                let mut k = t;
                while k < n {
                    let mut rng = ChaCha8Rng::seed_from_u64(k ^ 0xF022_0000);
                    let tc = Instant::now();
                    let outcome = catch_unwind(AssertUnwindSafe(|| f(&mut rng, k)));
                    let dt = tc.elapsed().as_secs_f64();
                    if let Ok(mut s) = slowest.lock() {
                        if dt > s.0 {
                            *s = (dt, k);
                        }
                    }
                    match outcome {
                        Ok(true) => {
                            hits.fetch_add(1, Ordering::Relaxed);
                        }
                        Ok(false) => {}
                        Err(p) => {
                            let msg = p.downcast_ref::<String>().cloned().or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
                            panic!("{name}: case {k} panicked: {msg}");
                        }
                    }
                    k += threads;
                }
            });
        }
    });
    let hits = hits.into_inner();
    let (worst, worst_k) = slowest.into_inner().unwrap_or((0.0, 0));
    println!(
        "{name}: {n} cases without a panic in {:.1} s on {threads} threads ({hits} reached a result; slowest: case {worst_k}, {:.1} ms)",
        t0.elapsed().as_secs_f64(),
        worst * 1e3
    );
    hits
}

/// The synthetic pattern at a random pose in front of the small camera.
fn pattern_image(rng: &mut ChaCha8Rng, cam: &Camera, pat: &Pattern) -> (GrayImage, Isometry3<f64>) {
    let z = rng.random_range(0.3..0.7);
    let t = [rng.random_range(-0.05..0.05), rng.random_range(-0.04..0.04), z];
    let r = [rng.random_range(-0.4..0.4), rng.random_range(-0.4..0.4), rng.random_range(-3.2..3.2)];
    // The dots face the camera from +z: turn the pattern over.
    let pose = pose_from_vectors(t.into(), [0.0, 0.0, 0.0].into()) * pose_from_vectors([0.0; 3].into(), [std::f64::consts::PI, 0.0, 0.0].into()) * pose_from_vectors([0.0; 3].into(), r.into());
    let sp = SyntheticParams {
        noise_sigma: rng.random_range(0.0..6.0),
        bit_depth: if rng.random_bool(0.2) { 16 } else { 8 },
        supersampling: 2,
        plate_level: rng.random_range(0.5..0.95),
        dot_level: rng.random_range(0.0..0.4),
        seed: rng.random(),
        ..SyntheticParams::default()
    };
    let sp = if pat.polarity == Polarity::Bright { SyntheticParams { plate_level: sp.dot_level, dot_level: sp.plate_level, ..sp } } else { sp };
    (render(cam, pat, &pose, &sp).0, pose)
}

/// Rendered pattern images, 48 per polarity, drawn once and shared by
/// the cases (which mutate copies): rendering would cost more than vision.
fn base_image(rng: &mut ChaCha8Rng, polarity: Polarity) -> GrayImage {
    static POOL: std::sync::OnceLock<Vec<Vec<GrayImage>>> = std::sync::OnceLock::new();
    let pool = POOL.get_or_init(|| {
        let cam = camera();
        [Polarity::Dark, Polarity::Bright]
            .into_iter()
            .map(|pol| {
                let mut r = ChaCha8Rng::seed_from_u64(pol as u64 + 77);
                (0..48).map(|_| pattern_image(&mut r, &cam, &pattern(pol)).0).collect()
            })
            .collect()
    });
    let set = &pool[usize::from(polarity == Polarity::Bright)];
    set[rng.random_range(0..set.len())].clone()
}

/// A random image: noise, flat, stripes, random discs, a checkerboard.
fn random_image(rng: &mut ChaCha8Rng) -> GrayImage {
    let (w, h) = (rng.random_range(1..120u32), rng.random_range(1..100u32));
    let max_value = match rng.random_range(0..4) {
        0 => 65535,
        1 => rng.random_range(0..=300u16),
        _ => 255,
    };
    let mut img = GrayImage::new(w, h, max_value);
    let m = max_value as u32 + 1;
    match rng.random_range(0..5) {
        0 => img.data.iter_mut().for_each(|v| *v = (rng.random::<u32>() % m) as u16),
        1 => {
            let c = (rng.random::<u32>() % m) as u16;
            img.data.iter_mut().for_each(|v| *v = c);
        }
        2 => {
            let p = rng.random_range(1..20usize);
            img.data.iter_mut().enumerate().for_each(|(i, v)| *v = if (i % w as usize) / p % 2 == 0 { max_value } else { 0 });
        }
        3 => {
            img.data.iter_mut().for_each(|v| *v = (max_value as f64 * 0.8) as u16);
            for _ in 0..rng.random_range(0..30) {
                let (cx, cy, r) = (rng.random_range(-10.0..w as f64 + 10.0), rng.random_range(-10.0..h as f64 + 10.0), rng.random_range(0.3..40.0));
                let level = (rng.random::<u32>() % m) as u16;
                draw_disc(&mut img, cx, cy, r, level);
            }
        }
        _ => {
            let p = rng.random_range(1..16u32);
            for y in 0..h {
                for x in 0..w {
                    img.data[(y * w + x) as usize] = if (x / p + y / p) % 2 == 0 { max_value } else { 0 };
                }
            }
        }
    }
    img
}

fn draw_disc(img: &mut GrayImage, cx: f64, cy: f64, r: f64, level: u16) {
    let (w, h) = (img.width as i64, img.height as i64);
    for y in ((cy - r).floor() as i64).max(0)..=((cy + r).ceil() as i64).min(h - 1) {
        for x in ((cx - r).floor() as i64).max(0)..=((cx + r).ceil() as i64).min(w - 1) {
            if (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2) <= r * r {
                img.data[(y * w + x) as usize] = level;
            }
        }
    }
}

/// Mutations of a valid image: pixel noise, filled rectangles, lines,
/// bit flips, value extremes, row shifts, a truncated or inconsistent buffer.
fn mutate(rng: &mut ChaCha8Rng, img: &mut GrayImage) {
    let (w, h) = (img.width as usize, img.height as usize);
    let m = img.max_value;
    for _ in 0..rng.random_range(1..6) {
        if img.data.is_empty() {
            return;
        }
        match rng.random_range(0..9) {
            0 => {
                for _ in 0..rng.random_range(1..200) {
                    let i = rng.random_range(0..img.data.len());
                    img.data[i] = (rng.random::<u32>() % (m as u32 + 1)) as u16;
                }
            }
            1 => {
                let (x0, y0) = (rng.random_range(0..w), rng.random_range(0..h));
                let (x1, y1) = ((x0 + rng.random_range(1..60)).min(w), (y0 + rng.random_range(1..60)).min(h));
                let v = if rng.random_bool(0.5) { m } else { 0 };
                for y in y0..y1 {
                    img.data[y * w + x0..y * w + x1].iter_mut().for_each(|p| *p = v);
                }
            }
            2 => {
                let y = rng.random_range(0..h);
                let v = (rng.random::<u32>() % (m as u32 + 1)) as u16;
                img.data[y * w..(y + 1) * w].iter_mut().for_each(|p| *p = v);
            }
            3 => {
                let i = rng.random_range(0..img.data.len());
                img.data[i] ^= 1 << rng.random_range(0..16);
            }
            4 => {
                let (cx, cy) = (rng.random_range(0.0..w as f64), rng.random_range(0.0..h as f64));
                let v = (rng.random::<u32>() % (m as u32 + 1)) as u16;
                draw_disc(img, cx, cy, rng.random_range(0.5..25.0), v);
            }
            5 => {
                let k = rng.random_range(0..img.data.len());
                img.data.rotate_left(k);
            }
            6 => img.max_value = [0, 1, 255, 65535, rng.random()][rng.random_range(0..5)],
            7 => {
                // Buffer and size that disagree.
                if rng.random_bool(0.5) {
                    img.data.truncate(rng.random_range(0..img.data.len()));
                } else {
                    img.width = rng.random_range(0..300);
                }
                return;
            }
            _ => {
                let s = rng.random_range(0.0..3.0);
                img.data.iter_mut().for_each(|p| *p = ((*p as f64 * s) as u32).min(m as u32) as u16);
            }
        }
    }
}

/// What a detection must satisfy whatever the image.
fn check_detection(img: &GrayImage, dots: &[RefinedDot]) {
    for d in dots {
        let c = d.centroid;
        assert!(c.x.is_finite() && c.y.is_finite() && c.x > -1.0 && c.y > -1.0 && c.x < img.width as f64 && c.y < img.height as f64, "centroid {c:?} outside {}x{}", img.width, img.height);
        assert!(d.covariance.iter().all(|v| v.is_finite()) && d.covariance[(0, 0)] >= 0.0 && d.covariance[(1, 1)] >= 0.0, "covariance {:?}", d.covariance);
        assert!(d.area.is_finite() && d.area > 0.0, "area {}", d.area);
    }
}

fn check_pose(est: &jointfree_vision::PoseEstimate, pat: &Pattern) {
    let p = &est.camera_from_pattern;
    assert!(p.translation.vector.iter().chain(p.rotation.coords.iter()).all(|v| v.is_finite()), "non-finite pose {p:?}");
    assert!(p.translation.z > 0.0, "pattern behind the camera: {p:?}");
    assert!(est.covariance.iter().all(|v| v.is_finite()), "non-finite covariance");
    assert!(est.reprojection_rms_px.is_finite() && est.reprojection_rms_px >= 0.0);
    assert!(est.dots_identified >= jointfree_vision::MIN_DOTS && est.dots.len() == est.dots_identified);
    let mut ids: Vec<usize> = est.dots.iter().map(|d| d.id).collect();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), est.dots.len(), "a pattern dot identified twice");
    assert!(ids.iter().all(|&i| i < pat.dots.len()));
}

#[test]
fn fuzz_detect_dots_on_random_and_mutated_images() {
    let cam = camera();
    let found = fuzz("detect_dots", cases(), |rng, _| {
        let polarity = if rng.random_bool(0.5) { Polarity::Dark } else { Polarity::Bright };
        let mut img = match rng.random_range(0..8) {
            0..=3 => random_image(rng),
            4 => pattern_image(rng, &cam, &pattern(polarity)).0,
            _ => base_image(rng, polarity),
        };
        if rng.random_bool(0.7) {
            mutate(rng, &mut img);
        }
        let params = DotParams {
            polarity,
            decimation: [0, 1, 2, 4, 7][rng.random_range(0..5)],
            min_radius_px: [6.0, 1.0, 0.0, 3.0][rng.random_range(0..4)],
            ..DotParams::default()
        };
        match detect_dots(&img, &params) {
            Ok(det) => {
                check_detection(&img, &det.dots);
                !det.dots.is_empty()
            }
            Err(VisionError::ImageData { .. }) => {
                let n = img.width as usize * img.height as usize;
                assert!(img.data.len() != n || n == 0, "ImageData error on a consistent {}x{} image", img.width, img.height);
                false
            }
            Err(_) => false,
        }
    });
    assert!(found > 0, "the fuzzer never reached the centroid refinement");
}

/// A blob list: the pattern's projections (some), jittered, plus random
/// blobs, duplicates and the odd non-finite or degenerate value.
fn random_blobs(rng: &mut ChaCha8Rng, cam: &Camera, pat: &Pattern) -> Vec<RefinedDot> {
    let (_, pose) = pattern_image_pose_only(rng);
    let mut dots = Vec::new();
    for d in &pat.dots {
        if rng.random_bool(0.2) {
            continue;
        }
        let Some(p) = jointfree_vision::project_disc(cam, &pose, d) else { continue };
        let j = rng.random_range(0.0..2.0);
        dots.push(blob(Point2::new(p.centroid.x + rng.random_range(-j..=j), p.centroid.y + rng.random_range(-j..=j)), p.moments, p.area));
    }
    for _ in 0..rng.random_range(0..SPURIOUS) {
        let r: f64 = rng.random_range(0.1..30.0);
        let c = Point2::new(rng.random_range(-50.0..250.0), rng.random_range(-50.0..200.0));
        dots.push(blob(c, Matrix2::identity() * (r * r / 4.0), std::f64::consts::PI * r * r));
    }
    for _ in 0..rng.random_range(0..3) {
        if let Some(&d) = dots.get(rng.random_range(0..dots.len().max(1))) {
            dots.push(d);
        }
    }
    if rng.random_bool(0.1) && !dots.is_empty() {
        let i = rng.random_range(0..dots.len());
        let bad = [f64::NAN, f64::INFINITY, -f64::INFINITY, 0.0, -1.0, 1e300][rng.random_range(0..6)];
        match rng.random_range(0..4) {
            0 => dots[i].centroid.x = bad,
            1 => dots[i].area = bad,
            2 => dots[i].moments = Matrix2::new(bad, 0.0, 0.0, bad),
            _ => dots[i].covariance = Matrix2::new(bad, 0.0, 0.0, bad),
        }
    }
    // Order carries no information.
    for i in (1..dots.len()).rev() {
        dots.swap(i, rng.random_range(0..=i));
    }
    dots
}

fn pattern_image_pose_only(rng: &mut ChaCha8Rng) -> ((), Isometry3<f64>) {
    let z = rng.random_range(0.3..0.7);
    let t = [rng.random_range(-0.05..0.05), rng.random_range(-0.04..0.04), z];
    let r = [rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5), rng.random_range(-3.2..3.2)];
    ((), pose_from_vectors(t.into(), [0.0; 3].into()) * pose_from_vectors([0.0; 3].into(), [std::f64::consts::PI, 0.0, 0.0].into()) * pose_from_vectors([0.0; 3].into(), r.into()))
}

fn blob(c: Point2<f64>, moments: Matrix2<f64>, area: f64) -> RefinedDot {
    RefinedDot {
        centroid: c,
        covariance: Matrix2::identity() * 1e-3,
        moments,
        area,
        contrast: 150.0,
        background: 200.0,
        noise_sigma: 2.0,
        ring_residual: 1.0,
        edge_extra_px: 0.5,
        noise_correlation_area: 1.0,
        psf: None,
        plate: None,
        iterations: 3,
    }
}

#[test]
fn fuzz_identify_on_random_blob_lists() {
    let cam = camera();
    let pat = pattern(Polarity::Dark);
    let identified = fuzz("identify", cases(), |rng, _k| {
        let dots = random_blobs(rng, &cam, &pat);
        let prior = rng.random_bool(0.2).then(|| pattern_image_pose_only(rng).1);
        if std::env::var("JOINTFREE_FUZZ_SHOW").is_ok_and(|v| v == _k.to_string()) {
            println!("case {_k}: prior {prior:?}\n{dots:#?}");
        }
        if let Ok(id) = identify(&dots, &cam, &pat, prior.as_ref(), &IdentifyParams::default()) {
            let mut ids: Vec<usize> = id.dots.iter().map(|d| d.id).collect();
            ids.sort_unstable();
            ids.dedup();
            assert_eq!(ids.len(), id.dots.len(), "a pattern dot identified twice");
            assert!(ids.iter().all(|&i| i < pat.dots.len()));
            // Every identified dot is one of the input blobs.
            for d in &id.dots {
                assert!(dots.iter().any(|b| b.centroid == d.centroid), "identified dot {:?} is not an input blob", d.centroid);
            }
            return true;
        }
        false
    });
    assert!(identified > 0, "the fuzzer never produced an identification");
}

#[test]
fn fuzz_locate_pattern_on_mutated_pattern_images() {
    let cam = camera();
    let params = VisionParams::default();
    let n = cases();
    let posed = fuzz("locate_pattern", n, |rng, _| {
        let pat = pattern(if rng.random_bool(0.5) { Polarity::Dark } else { Polarity::Bright });
        let mut img = if rng.random_bool(0.1) { pattern_image(rng, &cam, &pat).0 } else { base_image(rng, pat.polarity) };
        if rng.random_bool(0.75) {
            mutate(rng, &mut img);
        }
        match locate_pattern(&img, &cam, &pat, &params) {
            Ok(est) => {
                check_pose(&est, &pat);
                true
            }
            Err(_) => false,
        }
    });
    // The unmutated quarter mostly poses: the fuzzer reaches the pose solver.
    assert!(posed * 10 > n, "only {posed} of {n} cases posed");
}

#[test]
fn the_corpus_of_pathological_pngs_loads_or_fails_by_name() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus");
    let cam = camera();
    let pat = pattern(Polarity::Dark);
    let mut n = 0;
    for e in std::fs::read_dir(&dir).expect("tests/corpus") {
        let p = e.expect("entry").path();
        n += 1;
        let name = p.file_name().and_then(|s| s.to_str()).unwrap_or_default().to_string();
        // These must be refused (and named): a header claiming 65000 x
        // 65000 pixels is stopped by the decoder's memory limit before any
        // allocation; a truncated header and a zero width are not PNGs.
        let must_fail = matches!(name.as_str(), "huge_header.png" | "truncated_header.png" | "zero_width.png");
        let loaded = GrayImage::load_png(&p);
        assert_eq!(loaded.is_err(), must_fail, "{name}: {:?}", loaded.as_ref().err());
        if name == "huge_header.png" {
            let e = loaded.as_ref().err().map(ToString::to_string).unwrap_or_default();
            assert!(e.ends_with("huge_header.png: cannot decode image: Memory limit exceeded"), "{name}: refused for another reason: {e}");
        }
        match loaded {
            Ok(img) => {
                assert_eq!(img.data.len(), img.width as usize * img.height as usize, "{}", p.display());
                let det = detect_dots(&img, &DotParams::default());
                if let Ok(d) = det {
                    check_detection(&img, &d.dots);
                }
                // Any size: a pose or a named error, never a panic.
                if let Ok(est) = locate_pattern(&img, &cam, &pat, &VisionParams::default()) {
                    check_pose(&est, &pat);
                }
            }
            Err(e) => assert!(e.to_string().contains(&name), "{e}"),
        }
    }
    assert!(n >= 6, "corpus has {n} files");
}
