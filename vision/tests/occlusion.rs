//! Occlusions against ground truth: never a wrong pose, and a pose whenever
//! the measured share of the images says vision gives one.
//!
//! The GPU renderer (lavapipe here; no adapter fails the test loudly) draws
//! the default (3x3) and the dense (7x7) pattern at random poses; the test
//! then occludes each image in one of four ways, each drawn from the case's
//! seed: a bar across the pattern (a cable, a tool: 5-40 px wide, any angle,
//! dark, grey or bright), the image border cutting the pattern, the marker
//! dot hidden (by a plate-coloured, grey or bright patch, with up to two more
//! dots), and plate-coloured occluders hiding runs of neighbouring dots
//! (the plate's grey with the sensor's noise: nothing in the pixels tells
//! them from the plate). Every occluder carries the scenario's read noise.
//!
//! A wrong pose is an identified dot that lies nearer another pattern dot's
//! true image, a pose more than 10σ from the truth by its own covariance, or
//! more than 1 mm off. `JOINTFREE_SEED=K` draws other cases (the posed
//! shares asserted below come from the spread over K = 0..7).

mod common;

use common::error_vector;
use jointfree_render::{dot_truth, PatternLook, Renderer};
use jointfree_scene::{Camera, GrayImage, Pattern, Scenario};
use jointfree_vision::{locate_pattern, locate_pattern_with_prior, PoseEstimate, VisionError, VisionParams};
use nalgebra::{Isometry3, Point2, Translation3, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const KINDS: [&str; 4] = ["bar", "cut frame", "hidden marker", "plate-coloured runs"];

/// Cases of each kind on each of the two patterns: 4 x 2 x 70 = 560.
const CASES_PER_KIND: usize = 70;

// ---- occluders ---------------------------------------------------------------

/// Paints pixels where `cover(x, y)` (0..1, the covered fraction) is
/// positive with `level` plus the sensor's read noise, blended by coverage.
fn paint(img: &mut GrayImage, bbox: (f64, f64, f64, f64), level: f64, noise: f64, rng: &mut ChaCha8Rng, cover: impl Fn(f64, f64) -> f64) {
    let m = img.max_value as f64;
    let x0 = bbox.0.floor().max(0.0) as u32;
    let y0 = bbox.1.floor().max(0.0) as u32;
    let x1 = (bbox.2.ceil().max(0.0) as u32).min(img.width - 1);
    let y1 = (bbox.3.ceil().max(0.0) as u32).min(img.height - 1);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let a = cover(x as f64, y as f64).clamp(0.0, 1.0);
            if a <= 0.0 {
                continue;
            }
            let n: f64 = StandardNormal.sample(rng);
            let i = y as usize * img.width as usize + x as usize;
            let v = img.data[i] as f64 * (1.0 - a) + (level + noise * n) * a;
            img.data[i] = v.round().clamp(0.0, m) as u16;
        }
    }
}

/// A band of `width` px through `c` along `dir`, from `-half_len` to `half_len`
/// (a capsule: round ends), anti-aliased over a pixel.
#[allow(clippy::too_many_arguments)]
fn band(img: &mut GrayImage, c: Vector2<f64>, dir: Vector2<f64>, half_len: f64, width: f64, level: f64, noise: f64, rng: &mut ChaCha8Rng) {
    let d = dir.normalize();
    let reach = half_len + width;
    let bbox = (c.x - reach, c.y - reach, c.x + reach, c.y + reach);
    paint(img, bbox, level, noise, rng, |x, y| {
        let p = Vector2::new(x, y) - c;
        let along = p.dot(&d).clamp(-half_len, half_len);
        let dist = (p - d * along).norm();
        width / 2.0 + 0.5 - dist
    });
}

/// A grey level for an occluder that is not the plate: dark like the dots,
/// a mid grey, or bright.
fn occluder_level(rng: &mut ChaCha8Rng, full: f64) -> f64 {
    match rng.random_range(0..3) {
        0 => rng.random_range(0.0..0.25) * full,
        1 => rng.random_range(0.3..0.65) * full,
        _ => rng.random_range(0.95..1.0) * full,
    }
}

// ---- cases -----------------------------------------------------------------

struct Case {
    image: GrayImage,
    truth: Isometry3<f64>,
    /// Each pattern dot's true image centre, px (NaN behind the camera).
    centres: Vec<Point2<f64>>,
}

/// A random pose around the home pose: tilted up to 35°, any roll, shifted.
fn random_pose(s: &Scenario, rng: &mut ChaCha8Rng) -> Isometry3<f64> {
    let off = Vector3::new(rng.random_range(-0.04..0.04), rng.random_range(-0.04..0.04), rng.random_range(-0.03..0.03));
    common::pose_at(s, rng.random_range(0.0..35.0), rng.random_range(0.0..360.0), rng.random_range(0.0..360.0), off)
}

/// The grid's (row, column) of each dot; dots are listed row by row.
fn grid_n(pat: &Pattern) -> usize {
    (pat.dots.len() as f64).sqrt().round() as usize
}

fn make_case(kind: &str, s: &Scenario, r: &mut Renderer, rng: &mut ChaCha8Rng, noise_seed: u64) -> Case {
    let (cam, pat) = (s.camera_model(), s.pattern());
    let look = PatternLook::from_scenario(s);
    let full = 255.0;
    let plate = s.pattern.plate_level * full;
    let noise = s.image.read_noise;
    // A pose that shows every dot (the occluder, not the pose, hides them).
    let mut pose = random_pose(s, rng);
    for _ in 0..20 {
        if dot_truth(&cam, &pat, &pose).iter().all(|d| d.visible) {
            break;
        }
        pose = random_pose(s, rng);
    }
    if kind == "cut frame" {
        // Slide the pattern until the border cuts it at a random fraction of
        // its extent, on one side or (a third of the time) on two.
        let t = dot_truth(&cam, &pat, &pose);
        let xs: Vec<f64> = t.iter().map(|d| d.centroid_px.x).collect();
        let ys: Vec<f64> = t.iter().map(|d| d.centroid_px.y).collect();
        let lo = Vector2::new(xs.iter().copied().fold(f64::INFINITY, f64::min), ys.iter().copied().fold(f64::INFINITY, f64::min));
        let hi = Vector2::new(xs.iter().copied().fold(f64::NEG_INFINITY, f64::max), ys.iter().copied().fold(f64::NEG_INFINITY, f64::max));
        let mut shift_px = Vector2::zeros();
        let two = rng.random_bool(1.0 / 3.0);
        let first_axis = rng.random_range(0..2usize);
        for axis in 0..2usize {
            if axis != first_axis && !two {
                continue;
            }
            let frac = rng.random_range(0.1..0.7);
            let size = if axis == 0 { cam.width as f64 - 1.0 } else { cam.height as f64 - 1.0 };
            shift_px[axis] = if rng.random_bool(0.5) { size - (lo[axis] + frac * (hi[axis] - lo[axis])) } else { -(hi[axis] - frac * (hi[axis] - lo[axis])) };
        }
        let z = pose.translation.z;
        pose = Translation3::new(shift_px.x * z / cam.fx, shift_px.y * z / cam.fy, 0.0) * pose;
    }
    let f = r.render_pattern(&look, &pose, &s.image, noise_seed).expect("renders");
    let mut image = f.image.clone();
    let centres: Vec<Point2<f64>> = f.truth.dots.iter().map(|d| d.center_px).collect();
    let rpx: Vec<f64> = f.truth.dots.iter().map(|d| (d.area_px / std::f64::consts::PI).sqrt()).collect();
    let centroid = |i: usize| f.truth.dots[i].centroid_px.coords;
    let n = pat.dots.len();
    match kind {
        "bar" => {
            let c0 = (0..n).map(centroid).sum::<Vector2<f64>>() / n as f64;
            let half = 0.6 * (0..n).map(|i| (centroid(i) - c0).norm()).fold(0.0, f64::max);
            let c = c0 + Vector2::new(rng.random_range(-half..half), rng.random_range(-half..half));
            let a: f64 = rng.random_range(0.0..std::f64::consts::PI);
            let level = occluder_level(rng, full);
            band(&mut image, c, Vector2::new(a.cos(), a.sin()), 4000.0, rng.random_range(5.0..40.0), level, noise, rng);
        }
        "hidden marker" => {
            let mut ids = vec![0usize];
            let mut others: Vec<usize> = (1..n).collect();
            for _ in 0..rng.random_range(0..=2) {
                ids.push(others.swap_remove(rng.random_range(0..others.len())));
            }
            // Patches at least 1.6x the marker's radius (2.6x its area): a
            // dark disc of the marker's size over a dot would be a second
            // marker, a view of another pose and no occlusion.
            for id in ids {
                let level = if rng.random_bool(0.5) { plate } else { occluder_level(rng, full).max(0.3 * full) };
                let off = Vector2::new(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3)) * rpx[id];
                let rad = rng.random_range(1.6..2.4) * rpx[0] + 3.0;
                band(&mut image, centroid(id) + off, Vector2::x(), 0.0, 2.0 * rad, level, noise, rng);
            }
        }
        "plate-coloured runs" => {
            let g = grid_n(&pat);
            let runs = if rng.random_bool(0.3) { 2 } else { 1 };
            for _ in 0..runs {
                // A run along a row, a column or a diagonal of the grid.
                let steps = [(0i64, 1i64), (1, 0), (1, 1), (1, -1)];
                let (dr, dc) = steps[rng.random_range(0..steps.len())];
                let len = rng.random_range(2..=g.max(2)) as i64;
                let (r0, c0) = (rng.random_range(0..g) as i64, rng.random_range(0..g) as i64);
                let run: Vec<usize> = (0..len)
                    .map(|k| (r0 + k * dr, c0 + k * dc))
                    .filter(|&(r, c)| r >= 0 && c >= 0 && (r as usize) < g && (c as usize) < g)
                    .map(|(r, c)| r as usize * g + c as usize)
                    .collect();
                let (Some(&a), Some(&b)) = (run.first(), run.last()) else { continue };
                let width = 2.0 * 1.6 * rpx.iter().copied().fold(0.0, f64::max) + 6.0;
                let (pa, pb) = (centroid(a), centroid(b));
                let dir = if a == b { Vector2::x() } else { pb - pa };
                band(&mut image, (pa + pb) / 2.0, dir, (pb - pa).norm() / 2.0, width, plate, noise, rng);
            }
        }
        _ => {}
    }
    Case { image, truth: f.truth.camera_from_pattern, centres }
}

/// Writes a judged image beside the test's temporary files and says where.
fn dump(img: &GrayImage, what: &str) -> String {
    let name: String = what.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
    let p = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("occlusion_{name}.png"));
    match img.save_png(&p) {
        Ok(()) => p.display().to_string(),
        Err(e) => format!("could not write {}: {e}", p.display()),
    }
}

// ---- judging -----------------------------------------------------------------

/// Why a pose is wrong, or `None` when it is right.
fn wrong(est: &PoseEstimate, case: &Case) -> Option<String> {
    for d in &est.dots {
        let nearest = case
            .centres
            .iter()
            .enumerate()
            .filter(|(_, c)| c.x.is_finite())
            .min_by(|a, b| (a.1 - d.centroid).norm().total_cmp(&(b.1 - d.centroid).norm()))
            .map(|(i, _)| i);
        if nearest != Some(d.id) {
            return Some(format!("dot identified as {} lies nearest pattern dot {nearest:?}", d.id));
        }
    }
    let e = error_vector(&est.camera_from_pattern, &case.truth);
    let sigma = match est.covariance_tvec_rvec.try_inverse() {
        Some(inv) => (e.transpose() * inv * e)[0].max(0.0).sqrt(),
        None => f64::INFINITY,
    };
    let dt = e.fixed_rows::<3>(0).norm();
    (!(sigma <= 10.0 && dt <= 1e-3)).then(|| format!("pose {sigma:.1}σ and {:.3} mm from the truth", dt * 1e3))
}

#[derive(Default, Clone)]
struct Tally {
    cases: usize,
    posed: usize,
    ambiguous: usize,
    wrong: usize,
    worst_sigma: f64,
}

impl Tally {
    fn add(&mut self, result: &Result<PoseEstimate, VisionError>, case: &Case, what: &str, failures: &mut Vec<String>) {
        self.cases += 1;
        match result {
            Ok(est) => {
                self.posed += 1;
                if let Some(why) = wrong(est, case) {
                    self.wrong += 1;
                    failures.push(format!("{what}: {why} (image: {})", dump(&case.image, what)));
                }
                let e = error_vector(&est.camera_from_pattern, &case.truth);
                if let Some(inv) = est.covariance_tvec_rvec.try_inverse() {
                    self.worst_sigma = self.worst_sigma.max((e.transpose() * inv * e)[0].max(0.0).sqrt());
                }
            }
            Err(VisionError::Ambiguous { .. }) => self.ambiguous += 1,
            Err(_) => {}
        }
    }
    fn share(&self) -> f64 {
        self.posed as f64 / self.cases.max(1) as f64
    }
}

fn camera_and_pattern(s: &Scenario) -> (Camera, Pattern) {
    (s.camera_model(), s.pattern())
}

/// The fewest images of 70 that must be posed, per pattern (with or
/// without a predicted pose 2 mm / 5 mrad off) and occlusion, on the
/// default scenario's realistic camera: the mean minus 3 sd of the posed
/// count over `JOINTFREE_SEED=0..7`, rounded down (mean [range] there:
/// default bar 65.5 [63-68], +prior 69.5 [68-70]; cut frame 4.4 [1-7],
/// +prior 7.4 [5-13]; hidden marker 43.8 [39-47], +prior 69.9 [69-70];
/// plate-coloured runs 65.1 [62-67], +prior 69.6 [69-70]; dense bar 68.0
/// [66-70], +prior 69.8 [69-70]; cut frame 16.5 [13-19], +prior 45.8
/// [43-50]; hidden marker 58.0 [53-61], +prior 69.5 [69-70];
/// plate-coloured runs 66.6 [65-68], +prior 67.4 [65-69]; on the sharp
/// images before #14 the means were within 0.4 of these). On the default
/// pattern a cut frame leaves too few dots in most cases (no pose is right).
const MIN_POSED: [(&str, &str, usize); 16] = [
    ("default", "bar", 60),
    ("default+prior", "bar", 67),
    ("default", "cut frame", 0),
    ("default+prior", "cut frame", 0),
    ("default", "hidden marker", 35),
    ("default+prior", "hidden marker", 68),
    ("default", "plate-coloured runs", 60),
    ("default+prior", "plate-coloured runs", 68),
    ("dense", "bar", 64),
    ("dense+prior", "bar", 68),
    ("dense", "cut frame", 10),
    ("dense+prior", "cut frame", 39),
    ("dense", "hidden marker", 49),
    ("dense+prior", "hidden marker", 67),
    ("dense", "plate-coloured runs", 63),
    ("dense+prior", "plate-coloured runs", 63),
];

/// `JF_NO_EVIDENCE=1` turns the negative evidence off. In the first
/// version of these rules that dropped seed 0's 3x3 hidden-marker row from
/// 35 posed to 0; since the area and outline rules, seeds 0 and 3 give the
/// same table with it off: negative evidence settles none of these cases
/// on its own any more (it is kept for what these occluders do not make).
/// Mutation: a rival identification counted only when it beats the best by
/// the contention margin (`s − margin >= best`, identify.rs) gives 78 wrong
/// poses (23 of default's 70 hidden-marker cases): fails. (The whole-shape
/// test in identify.rs or the area test in tracker.rs `complete`, dropped
/// alone, leave the table as it is: each covers the other.)
#[test]
fn occluded_images_give_the_true_pose_or_none() {
    let base = jointfree_figures::noise_draw();
    let mut params = VisionParams::default();
    if std::env::var("JF_NO_EVIDENCE").is_ok() {
        params.identify.missing_margin = usize::MAX / 2;
    }
    let mut failures = Vec::new();
    let mut rows: Vec<(String, &str, Tally)> = Vec::new();
    for s in [Scenario::default_scenario(), Scenario::dense_scenario()] {
        let (cam, pat) = camera_and_pattern(&s);
        let mut r = Renderer::new(&cam).unwrap_or_else(|e| panic!("no GPU adapter (lavapipe in CI) for the occlusion test: {e}"));
        for (k, kind) in KINDS.iter().enumerate() {
            let mut plain = Tally::default();
            let mut with_prior = Tally::default();
            for i in 0..CASES_PER_KIND {
                let case_seed = base * 1_000_000 + (k * 1000 + i) as u64;
                let mut rng = ChaCha8Rng::seed_from_u64(case_seed ^ if s.name == "dense" { 0xd0d0 } else { 0 });
                let case = make_case(kind, &s, &mut r, &mut rng, case_seed);
                let what = format!("{} {kind} case {i} (seed {case_seed})", s.name);
                plain.add(&locate_pattern(&case.image, &cam, &pat, &params), &case, &what, &mut failures);
                // A predicted pose as the CAD model's forward kinematics
                // gives one: 2 mm and 5 mrad off in random directions.
                let dir = |rng: &mut ChaCha8Rng| Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)).normalize();
                let prior = Translation3::from(dir(&mut rng) * 0.002) * case.truth * Isometry3::from_parts(Translation3::identity(), nalgebra::UnitQuaternion::from_scaled_axis(dir(&mut rng) * 0.005));
                with_prior.add(&locate_pattern_with_prior(&case.image, &cam, &pat, &prior, &params), &case, &format!("{what} with a prior"), &mut failures);
            }
            rows.push((s.name.clone(), kind, plain));
            rows.push((s.name.clone() + "+prior", kind, with_prior));
        }
    }
    println!("{:<14} {:<20} {:>5} {:>6} {:>10} {:>6} {:>9}", "pattern", "occlusion", "cases", "posed", "ambiguous", "wrong", "worst σ");
    for (name, kind, t) in &rows {
        println!("{name:<14} {kind:<20} {:>5} {:>6} {:>10} {:>6} {:>9.2}", t.cases, t.posed, t.ambiguous, t.wrong, t.worst_sigma);
    }
    // Every row recorded before any is asserted (`check_all`): a failing
    // draw still shows whole in the report.
    let mut figures = vec![jointfree_figures::figure!("occlusion.wrong", failures.len() as f64)
        .what(format!("wrong poses (a dot identified as another, or a pose 10σ or 1 mm off), of {} cases", rows.iter().map(|(_, _, t)| t.cases).sum::<usize>()))
        .digits(0)
        .at_most(0.0, "never a wrong pose")];
    // Not a test that passes by refusing.
    for (name, kind, t) in &rows {
        let (_, _, min) = MIN_POSED.iter().find(|(n, k, _)| n == name && k == kind).expect("a bound for every row");
        let (pattern, column) = match name.strip_suffix("+prior") {
            Some(p) => (p, "with a predicted pose 2 mm / 5 mrad off"),
            None => (name.as_str(), "no prediction"),
        };
        figures.push(
            jointfree_figures::figure!(format!("occlusion.{pattern}.{kind}.{}", if name.ends_with("+prior") { "prior" } else { "plain" }), t.posed as f64)
                .what(format!("{pattern}|{kind}|{column}"))
                .digits(1)
                .at_least(*min as f64, "mean - 3 sd over 8 draws")
                .note(format!("of {} ({:.0} %)", t.cases, 100.0 * t.share())),
        );
    }
    // Each wrong pose by name; the `occlusion.wrong` figure above then fails.
    if !failures.is_empty() {
        eprintln!("{} wrong poses:\n{}", failures.len(), failures.join("\n"));
    }
    jointfree_figures::check_all(figures);
}
