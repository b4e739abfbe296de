//! Pixels to calibration on the default scenario (realistic camera) and its
//! sharp variant: the 64 joint-limit poses (10 µm and 2 µm stop
//! repeatability) rendered by the wgpu renderer with the scenario's image
//! effects, posed by the vision pipeline with its
//! covariance, calibrated joint-free and with joint readings. Every figure
//! beside its information floor (the same method on the true poses).
//! Needs a GPU adapter (lavapipe in CI) and fails loudly without one.

use jointfree_calib::synth::{limit_observations, SynthData, SynthSpec};
use jointfree_calib::{calibrate, CalibParams, CalibrationEstimate, Method, Observation};
use jointfree_render::{PatternLook, Renderer};
use jointfree_scene::Scenario;

/// Limits on the 2 µm floor ratios: the 4-draw figures (3.41x, 1.64x)
/// plus 2.4 standard errors of a 4-draw mean (the draws' own ratios
/// 2.82-4.80, sd 0.92, and 1.35-2.31, sd 0.41).
const A2UM: f64 = 4.5;
const B2UM: f64 = 2.15;

struct Bench {
    s: Scenario,
    renderer: Renderer,
    look: PatternLook,
}

impl Bench {
    fn new() -> Self {
        Self::with_scenario(Scenario::default_scenario())
    }

    fn with_scenario(s: Scenario) -> Self {
        let renderer = Renderer::new(&s.camera_model()).unwrap_or_else(|e| panic!("no GPU adapter for the rendered calibration test: {e}"));
        let look = PatternLook::from_scenario(&s);
        Self { s, renderer, look }
    }

    /// Synthetic stops, rendered images, vision poses with covariances,
    /// the mean χ² of their errors and the errors (δt, δθ).
    fn observe(&mut self, rep: f64, seed: u64) -> (SynthData, Vec<Observation>, f64, Vec<nalgebra::Vector6<f64>>) {
        let d = limit_observations(&self.s.true_model(), &self.s.true_limits(), &self.s.home_pose(), &SynthSpec { limit_repeatability: rep, seed, ..SynthSpec::default() })
            .expect("limit poses reachable");
        let (cam, pat) = (self.s.camera_model(), self.s.pattern());
        let vp = jointfree_vision::VisionParams::default();
        let mut chi2 = 0.0;
        let mut errors = Vec::new();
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
                let e = jointfree_kinematics::se3::translation_rotation_error(&cp, truth);
                chi2 += (e.transpose() * cov.try_inverse().unwrap_or_default() * e)[0];
                errors.push(e);
                Observation { fixed_from_mobile: cp, covariance: Some(cov), ..o.clone() }
            })
            .collect();
        (d, obs, chi2 / 64.0, errors)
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

/// The true poses each moved by a draw of vision's own covariance: what
/// unbiased poses, exactly as precise as vision says its are, would give.
fn honest_poses(d: &SynthData, obs: &[Observation], seed: u64) -> Vec<Observation> {
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    obs.iter()
        .zip(&d.true_poses)
        .map(|(o, t)| {
            let cov = o.covariance.expect("vision gives a covariance");
            let n = cov.cholesky().expect("positive definite").l() * nalgebra::Vector6::from_fn(|_, _| rand_distr::StandardNormal.sample(&mut rng));
            Observation { fixed_from_mobile: jointfree_kinematics::se3::perturb_translation_rotation(t, &n), ..o.clone() }
        })
        .collect()
}

/// What a set of draws of the 64 limit images gives: joint-free A_i, B_i
/// against their floor (the same method on the true poses: no pose noise
/// at all), against honest poses (the truth moved by draws of vision's own
/// covariance, 8 per data set: the floor for poses this precise), and
/// against the calibration with joint readings.
struct Floors {
    /// RMS over the draws, mm: joint-free, floor, honest poses (A, B).
    got: (f64, f64),
    floor: (f64, f64),
    honest: Option<(f64, f64)>,
    /// Each draw's own ratios to its floor (A, B).
    per_draw: Vec<(f64, f64)>,
    /// Vision's mean χ² per pose (6 expected), and the mean error over
    /// every image against its covariance (χ² of 6 dof without a bias).
    chi: f64,
    bias_chi2: f64,
    /// Joint-free against joint readings: largest difference (m), and in
    /// combined σ.
    worst_gap: f64,
    zmax: f64,
}

impl Floors {
    fn ratios(&self) -> (f64, f64) {
        (self.got.0 / self.floor.0, self.got.1 / self.floor.1)
    }
    fn per_draw_text(&self) -> String {
        self.per_draw.iter().map(|(a, b)| format!("{a:.2}/{b:.2}")).collect::<Vec<_>>().join(" ")
    }
}

fn floors(b: &mut Bench, rep: f64, seeds: u64, with_honest: bool) -> Floors {
    let (mut floor, mut got, mut honest, mut chi) = ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), 0.0);
    let (mut worst_gap, mut zmax) = (0.0f64, 0.0f64);
    let mut per_draw = Vec::new();
    let (mut err_sum, mut cov_sum, mut n) = (nalgebra::Vector6::zeros(), nalgebra::Matrix6::zeros(), 0.0);
    for seed in 0..seeds {
        let (d, obs, chi2, errors) = b.observe(rep, seed);
        chi += chi2 / seeds as f64;
        for (e, o) in errors.iter().zip(&obs) {
            err_sum += e;
            cov_sum += o.covariance.expect("covariance");
            n += 1.0;
        }
        let f = sq_errors(&run(&d.with_true_poses(), Method::JointFree), &b.s);
        let jf = run(&obs, Method::JointFree);
        let g = sq_errors(&jf, &b.s);
        if with_honest {
            for k in 0..8 {
                let h = sq_errors(&run(&honest_poses(&d, &obs, 100 * seed + k), Method::JointFree), &b.s);
                honest = (honest.0 + h.0 / (8 * seeds) as f64, honest.1 + h.1 / (8 * seeds) as f64);
            }
        }
        per_draw.push(((g.0 / f.0).sqrt(), (g.1 / f.1).sqrt()));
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
    let r = |x: (f64, f64)| (x.0.sqrt() * 1e3, x.1.sqrt() * 1e3);
    let mean = err_sum / n;
    let bias_chi2 = (mean.transpose() * (cov_sum / (n * n)).try_inverse().expect("invertible") * mean)[0];
    let out = Floors { got: r(got), floor: r(floor), honest: with_honest.then(|| r(honest)), per_draw, chi, bias_chi2, worst_gap, zmax };
    let (ra, rb) = out.ratios();
    println!(
        "{} images, stops {:.0} µm, {seeds} data sets: vision χ² per pose {chi:.2} (6 expected), mean error χ² {bias_chi2:.1} (6 dof); joint-free A {:.4} mm vs floor {:.4} ({ra:.2}x{}), B {:.4} mm vs floor {:.4} ({rb:.2}x{}); joint-free vs joints: largest {:.4} mm, {zmax:.2} combined σ; per draw A/B {}",
        b.s.name,
        rep * 1e6,
        out.got.0,
        out.floor.0,
        out.honest.map(|h| format!("; honest poses {:.2}x", h.0 / out.floor.0)).unwrap_or_default(),
        out.got.1,
        out.floor.1,
        out.honest.map(|h| format!("; honest poses {:.2}x", h.1 / out.floor.1)).unwrap_or_default(),
        worst_gap * 1e3,
        out.per_draw_text()
    );
    out
}

/// The default scenario (realistic camera: blur 0.7 px, read and shot
/// noise, vignetting, 8 bits); the 64 limit images at 10 µm stops over 8
/// image-noise draws and at 2 µm over 4.
///
/// 10 µm, measured (seeds 0..7): A 1.41x the floor, B 1.22x; the draws'
/// own ratios 0.88-2.32 (A, sd 0.44) and 0.97-1.80 (B, sd 0.29); honest
/// poses 1.34x and 1.24x; mean error χ² 6.5. Before the frame's brightness
/// model (`vision/src/centroid/illumination.rs`) the same draws gave A
/// 1.54x, B 1.24x, mean error χ² 44.8: vignetting biased every pose along
/// the pose. #14's goal (A <= 1.1x, B <= 1.25x the true-pose floor) is out
/// of reach on these images: poses exactly as precise as vision's, and
/// unbiased, give A 1.34x. The limits on A and B are the figures plus
/// twice the standard error of an 8-draw mean (0.155, 0.103); the bias
/// limit is χ²(6) at p = 0.001, which the old vision's 44.8 fails.
/// 288 coordinates are compared with the joint readings' calibration: the
/// largest of 288 normal deviates exceeds 3σ half the time and 4σ 2 % of
/// the time.
///
/// 2 µm, measured (seeds 0..3): A 0.0162 mm RMS, 3.41x its floor of
/// 0.0048 mm; B 0.0066 mm, 1.64x: vision's pose noise, not the stops, now
/// sets A_i (the sharp variant gave 2.47x and 1.32x). Within the 0.05 mm
/// goal; the floor limits are [`A2UM`], [`B2UM`].
///
/// Mutations: vision's pose covariance left in (tvec, rvec) form, not
/// carried through the left Jacobian (vision pose.rs), gives a mean χ² of
/// 61.6 on the sharp variant (bounds 4-9): fails; the joint refinement
/// without its cross-leg covariance (calib coupled.rs) gave A 4.09x the
/// floor at 2 µm on the sharp variant (limit 3.2x then): fails.
#[test]
fn rendered_limit_images_calibrate_near_the_information_floor() {
    let mut b = Bench::new();
    let f = floors(&mut b, 1e-5, 8, true);
    let (ra, rb) = f.ratios();
    let honest = f.honest.expect("measured");
    let mut figures = Vec::new();
    let why = "the 8-draw figure plus twice the standard error of an 8-draw mean";
    figures.push(
        jointfree_figures::figure!("accuracy.calib.rendered.a_floor", ra)
            .what("joint-free calibration from rendered images (default scenario: blur 0.7 px, read and shot noise, vignetting 0.2, 8 bits; 10 µm stops), A_i / its information floor, 8 draws")
            .unit("x")
            .at_most(1.72, why)
            .goal_at_most(1.1)
            .note(format!("A_i {:.4} mm RMS, floor {:.4}; unbiased poses as precise as vision's give {:.2}x; per draw A/B {}", f.got.0, f.floor.0, honest.0 / f.floor.0, f.per_draw_text())),
    );
    figures.push(
        jointfree_figures::figure!("accuracy.calib.rendered.b_floor", rb)
            .what("the same, B_i / its information floor, 8 draws")
            .unit("x")
            .at_most(1.43, why)
            .goal_at_most(1.25)
            .note(format!("B_i {:.4} mm RMS, floor {:.4}; unbiased poses as precise as vision's give {:.2}x", f.got.1, f.floor.1, honest.1 / f.floor.1)),
    );
    figures.push(
        jointfree_figures::figure!("accuracy.calib.rendered.bias_chi2", f.bias_chi2)
            .what("the same: mean pose error over the 512 images against its covariance (χ², 6 dof without a bias)")
            .digits(1)
            .at_most(22.5, "χ²(6) at p = 0.001")
            .note("44.8 before the frame's brightness model"),
    );
    let chi10 = f.chi;
    let z10 = f.zmax;

    let f = floors(&mut b, 2e-6, 4, false);
    let (ra, rb) = f.ratios();
    let why = "the stops' goal (0.05 mm)";
    figures.push(
        jointfree_figures::figure!("accuracy.calib.rendered.2um.a", f.got.0)
            .what("the same with 2 µm stops, A_i RMS, 4 draws")
            .unit("mm RMS")
            .digits(4)
            .at_most(0.05, why),
    );
    figures.push(
        jointfree_figures::figure!("accuracy.calib.rendered.2um.b", f.got.1)
            .what("the same with 2 µm stops, B_i RMS, 4 draws")
            .unit("mm RMS")
            .digits(4)
            .at_most(0.05, why),
    );
    let why = "the 4-draw figure plus 2.4 standard errors of a 4-draw mean";
    figures.push(jointfree_figures::figure!("accuracy.calib.rendered.2um.a_floor", ra).what("the same with 2 µm stops, A_i / its floor, 4 draws").unit("x").at_most(A2UM, why).note(format!("per draw A/B {}", f.per_draw_text())));
    figures.push(jointfree_figures::figure!("accuracy.calib.rendered.2um.b_floor", rb).what("the same with 2 µm stops, B_i / its floor, 4 draws").unit("x").at_most(B2UM, why));
    figures.push(
        jointfree_figures::figure!("accuracy.calib.rendered.2um.gap", f.worst_gap * 1e3)
            .what("the same with 2 µm stops: joint-free vs joint readings, largest difference")
            .unit("mm")
            .digits(4)
            .at_most(0.1, "the project's 0.1 mm"),
    );
    let (chi2, z2) = (f.chi, f.zmax);
    jointfree_figures::check_all(figures);
    for (what, chi, z) in [("10 µm", chi10, z10), ("2 µm", chi2, z2)] {
        assert!((4.0..9.0).contains(&chi), "{what}: vision covariance off: mean χ² {chi}");
        assert!(z < 4.0, "{what}: methods differ by {z:.2} combined σ");
    }
}

/// The same 10 µm draws through the `sharp` variant's ideal lens (the
/// default scenario before #14). 16 draws at 10 µm (8 noise seeds, this
/// renderer and the previous one's noise stream) gave A 1.04-1.27x the
/// floor (mean 1.17), B 1.06-1.18x. The 8 draws, each on its own: A
/// 0.81-1.45x (sd 0.22), B 0.82-1.59x (sd 0.26), so an 8-draw mean spreads
/// by 0.08 (A) and 0.09 (B): the limits are the figures (1.17x, 1.15x)
/// plus 2.4 and 1.7 of those. The draws are seeded: the figure is fixed,
/// and the limits catch a calibration 15 % (A) or 13 % (B) worse.
/// Mutation: vision's pose covariance left in (tvec, rvec) form gives a
/// mean χ² of 61.6 (bounds 4-9): fails.
#[test]
fn sharp_limit_images_calibrate_at_the_information_floor() {
    let mut b = Bench::with_scenario(Scenario::sharp_scenario());
    let f = floors(&mut b, 1e-5, 8, false);
    let (ra, rb) = f.ratios();
    let why = "the 8-draw figure plus 2.4 (A) and 1.7 (B) standard errors of an 8-draw mean";
    jointfree_figures::check_all([
        jointfree_figures::figure!("accuracy.calib.sharp.a_floor", ra)
            .what("the same through the `sharp` variant's ideal lens (read noise only), A_i / its information floor, 8 draws")
            .unit("x")
            .at_most(1.35, why)
            .goal_at_most(1.1)
            .note(format!("A_i {:.4} mm RMS, floor {:.4}; per draw A/B {}", f.got.0, f.floor.0, f.per_draw_text())),
        jointfree_figures::figure!("accuracy.calib.sharp.b_floor", rb)
            .what("the same, B_i / its information floor, 8 draws")
            .unit("x")
            .at_most(1.3, why)
            .goal_at_most(1.25)
            .note(format!("B_i {:.4} mm RMS, floor {:.4}", f.got.1, f.floor.1)),
    ]);
    assert!((4.0..9.0).contains(&f.chi), "vision covariance off: mean χ² {}", f.chi);
    assert!(f.zmax < 4.0, "methods differ by {:.2} combined σ", f.zmax);
}
