//! Pixels to calibration on the default scenario: the 64 joint-limit poses
//! (10 µm and 2 µm stop repeatability) rendered by the wgpu renderer with
//! the scenario's image noise, posed by the vision pipeline with its
//! covariance, calibrated joint-free and with joint readings. Every figure
//! beside its information floor (the same method on the true poses).
//! Needs a GPU adapter (lavapipe in CI) and fails loudly without one.

use jointfree_calib::synth::{limit_observations, SynthData, SynthSpec};
use jointfree_calib::{calibrate, CalibParams, CalibrationEstimate, Method, Observation};
use jointfree_render::{PatternLook, Renderer};
use jointfree_scene::Scenario;

struct Bench {
    s: Scenario,
    renderer: Renderer,
    look: PatternLook,
}

impl Bench {
    fn new() -> Self {
        Self::with_image(Scenario::default_scenario().image)
    }

    /// The default scenario with other image effects.
    fn with_image(image: jointfree_scene::scenario::ImageSpec) -> Self {
        let s = Scenario { image, ..Scenario::default_scenario() };
        let renderer = Renderer::new(&s.camera_model()).unwrap_or_else(|e| panic!("no GPU adapter for the rendered calibration test: {e}"));
        let look = PatternLook::from_scenario(&s);
        Self { s, renderer, look }
    }

    /// Synthetic stops, rendered images, vision poses with covariances.
    fn observe(&mut self, rep: f64, seed: u64) -> (SynthData, Vec<Observation>, f64) {
        let d = limit_observations(&self.s.true_model(), &self.s.true_limits(), &self.s.home_pose(), &SynthSpec { limit_repeatability: rep, seed, ..SynthSpec::default() })
            .expect("limit poses reachable");
        let (cam, pat) = (self.s.camera_model(), self.s.pattern());
        let vp = jointfree_vision::VisionParams::default();
        let mut chi2 = 0.0;
        let obs = d
            .observations
            .iter()
            .zip(&d.true_poses)
            .enumerate()
            .map(|(k, (o, truth))| {
                let frame = self.renderer.render_pattern(&self.look, truth, &self.s.image, seed * 1000 + k as u64).expect("renders");
                let est = jointfree_vision::locate_pattern(&frame.image, &cam, &pat, &vp).unwrap_or_else(|e| panic!("image {k}: {e}"));
                // Eye-to-hand: fixed_from_mobile = camera_from_pattern.
                let sp = jointfree_rig::SensorPose::from_estimate(self.s.camera.configuration, &est);
                let (cp, cov) = (sp.fixed_from_mobile, sp.covariance.expect("vision gives a covariance"));
                let dt = cp.translation.vector - truth.translation.vector;
                let dr = (cp.rotation * truth.rotation.inverse()).scaled_axis();
                let e = nalgebra::Vector6::new(dt.x, dt.y, dt.z, dr.x, dr.y, dr.z);
                chi2 += (e.transpose() * cov.try_inverse().unwrap_or_default() * e)[0];
                Observation { fixed_from_mobile: cp, covariance: Some(cov), ..o.clone() }
            })
            .collect();
        (d, obs, chi2 / 64.0)
    }
}

fn sq_errors(c: &CalibrationEstimate, s: &Scenario) -> (f64, f64) {
    let t = s.true_model();
    let a = c.legs.iter().map(|l| (l.a - t.a[l.leg]).norm_squared()).sum::<f64>() / 6.0;
    let b = c.legs.iter().map(|l| (l.b - t.b[l.leg]).norm_squared()).sum::<f64>() / 6.0;
    (a, b)
}

fn run(obs: &[Observation], method: Method) -> CalibrationEstimate {
    calibrate(obs, &CalibParams { method, ..CalibParams::default() }).expect("calibrates")
}

/// Mutations: vision's pose covariance left in (tvec, rvec) form, not
/// carried through the left Jacobian (vision pose.rs), gives a mean χ² of
/// 61.6 (bounds 4-9): fails; the joint refinement without its cross-leg
/// covariance (calib coupled.rs) gives A 4.09x the floor at 2 µm (limit
/// 3.2x): fails since the 2 µm ratios were bounded; it passed the 10 µm
/// limits (1.25x, 1.26x) and the 0.05 mm goal alone.
#[test]
fn rendered_limit_images_calibrate_at_the_information_floor() {
    let mut b = Bench::new();
    for (rep, seeds) in [(1e-5, 8u64), (2e-6, 4)] {
        let (mut floor, mut got, mut chi) = ((0.0, 0.0), (0.0, 0.0), 0.0);
        let (mut worst_gap, mut zmax) = (0.0f64, 0.0f64);
        let mut per_draw = Vec::new();
        for seed in 0..seeds {
            let (d, obs, chi2) = b.observe(rep, seed);
            chi += chi2 / seeds as f64;
            let f = sq_errors(&run(&d.with_true_poses(), Method::JointFree), &b.s);
            let jf = run(&obs, Method::JointFree);
            let g = sq_errors(&jf, &b.s);
            per_draw.push(format!("{:.2}/{:.2}", (g.0 / f.0).sqrt(), (g.1 / f.1).sqrt()));
            floor = (floor.0 + f.0 / seeds as f64, floor.1 + f.1 / seeds as f64);
            got = (got.0 + g.0 / seeds as f64, got.1 + g.1 / seeds as f64);
            let jr = run(&obs, Method::Joints);
            for (l, m) in jf.legs.iter().zip(&jr.legs) {
                worst_gap = worst_gap.max((l.a - m.a).norm()).max((l.b - m.b).norm());
                for k in 0..3 {
                    zmax = zmax.max(((l.a[k] - m.a[k]) / l.sigma_a[k].hypot(m.sigma_a[k])).abs());
                    zmax = zmax.max(((l.b[k] - m.b[k]) / l.sigma_b[k].hypot(m.sigma_b[k])).abs());
                }
            }
        }
        let r = |x: f64| x.sqrt() * 1e3;
        let (ra, rb) = (r(got.0) / r(floor.0), r(got.1) / r(floor.1));
        println!(
            "stops {:.0} µm, {seeds} data sets: vision χ² per pose {chi:.2} (6 expected); joint-free A {:.4} mm vs floor {:.4} ({ra:.2}x), B {:.4} mm vs floor {:.4} ({rb:.2}x); joint-free vs joints: largest {:.4} mm, {zmax:.2} combined σ; per draw A/B {per_draw:?}",
            rep * 1e6,
            r(got.0),
            r(floor.0),
            r(got.1),
            r(floor.1),
            worst_gap * 1e3
        );
        // The limits sit above the spread of these figures over the image
        // noise itself: 16 draws at 10 µm (8 noise seeds, this renderer and
        // the previous one's noise stream) gave A 1.04-1.27x the floor
        // (mean 1.17), B 1.06-1.18x and a largest difference of 2.5-3.4
        // combined σ. 288 coordinates are compared: the largest of 288
        // normal deviates exceeds 3σ half the time and 4σ 2 % of the time.
        // Today's 8 draws, each on its own (printed): A 0.81-1.45x (sd
        // 0.22), B 0.82-1.59x (sd 0.26), so an 8-draw mean spreads by 0.08
        // (A) and 0.09 (B): the limits are the figures (1.17x, 1.15x) plus
        // 2.4 and 1.7 of those. The draws are seeded: the figure is fixed,
        // and the limits catch a calibration 15 % (A) or 13 % (B) worse.
        assert!((4.0..9.0).contains(&chi), "vision covariance off: mean χ² {chi}");
        assert!(zmax < 4.0, "methods differ by {zmax:.2} combined σ");
        if rep >= 1e-5 {
            assert!(ra <= 1.35, "A: {ra:.3}x the floor (limit 1.35x)");
            assert!(rb <= 1.3, "B: {rb:.3}x the floor (limit 1.3x)");
        } else {
            assert!(r(got.0) < 0.05 && r(got.1) < 0.05, "A {:.4} mm, B {:.4} mm RMS (limit 0.05 mm)", r(got.0), r(got.1));
            // The 0.05 mm goal alone passed with the joint refinement's
            // cross-leg covariance dropped (A 4.09x, B 2.83x the floor). The
            // 4 draws (printed): A 1.75-3.25x (sd 0.63), B 1.03-2.01x (sd
            // 0.45), so a 4-draw mean spreads by 0.31 and 0.23: the limits
            // are the figures (2.47x, 1.32x) plus 2.4 of those.
            assert!(ra <= 3.2, "A: {ra:.3}x the floor at 2 µm (limit 3.2x)");
            assert!(rb <= 1.85, "B: {rb:.3}x the floor at 2 µm (limit 1.85x)");
            assert!(worst_gap < 1e-4, "joint-free and joints differ by {worst_gap:e} m (limit 0.1 mm)");
        }
    }
}

/// The `realistic` scenario's camera (#14): blur 0.7 px, read and shot
/// noise, vignetting, 8 bits; the 64 limit images at 10 µm stops over 8 image-noise draws,
/// joint-free against its floor, each draw's ratio printed. Mutation: the
/// joint refinement without its cross-leg covariance (calib coupled.rs)
/// gives A 2.02x the floor (limit 2.0x): fails.
#[test]
fn realistic_limit_images_calibrate_near_the_information_floor() {
    let mut b = Bench::with_image(Scenario::realistic_scenario().image);
    let seeds = 8u64;
    let (mut floor, mut got, mut chi) = ((0.0, 0.0), (0.0, 0.0), 0.0);
    let mut per_draw = Vec::new();
    for seed in 0..seeds {
        let (d, obs, chi2) = b.observe(1e-5, seed);
        chi += chi2 / seeds as f64;
        let f = sq_errors(&run(&d.with_true_poses(), Method::JointFree), &b.s);
        let g = sq_errors(&run(&obs, Method::JointFree), &b.s);
        per_draw.push(((g.0 / f.0).sqrt(), (g.1 / f.1).sqrt()));
        floor = (floor.0 + f.0 / seeds as f64, floor.1 + f.1 / seeds as f64);
        got = (got.0 + g.0 / seeds as f64, got.1 + g.1 / seeds as f64);
    }
    let r = |x: f64| x.sqrt() * 1e3;
    let (ra, rb) = (r(got.0) / r(floor.0), r(got.1) / r(floor.1));
    println!(
        "realistic images, stops 10 µm, {seeds} data sets: vision χ² per pose {chi:.2}; joint-free A {:.4} mm vs floor {:.4} ({ra:.2}x), B {:.4} mm vs floor {:.4} ({rb:.2}x); per draw A/B: {:?}",
        r(got.0),
        r(floor.0),
        r(got.1),
        r(floor.1),
        per_draw.iter().map(|(a, b)| format!("{a:.2}/{b:.2}")).collect::<Vec<_>>()
    );
    // Measured (JOINTFREE seeds 0..7 of this test): A 1.54x the floor, B
    // 1.24x, the draws' own ratios 0.97-2.95 (A, sd 0.63) and 0.98-1.80
    // (B, sd 0.27). #14's goal is A <= 1.1x and B <= 1.25x: A misses it
    // (the blurred images carry less information; vision is at 0.94-1.10x
    // its bound on them), and the README says so. The bounds are the
    // figures plus twice the standard error of an 8-draw mean.
    assert!((4.0..9.0).contains(&chi), "vision covariance off: mean χ² {chi}");
    assert!(ra <= 2.0, "A: {ra:.3}x the floor (measured 1.54x)");
    assert!(rb <= 1.45, "B: {rb:.3}x the floor (measured 1.24x)");
}
