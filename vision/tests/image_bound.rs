//! The image-formation bound ([`jointfree_vision::bound`]) against an
//! independent computation: finite differences of the GPU renderer's
//! noise-free images (16 bits) in each direction of the pose, summed
//! pixel by pixel with the sensor's noise at each pixel's rendered level.
//! Without a GPU adapter this test FAILS (it never skips).

use jointfree_kinematics::se3::exp_twist;
use jointfree_render::{PatternLook, Renderer};
use jointfree_scene::{PosePerturbation, Scenario};
use jointfree_vision::bound::{pose_image_information, ImageFormation};
use jointfree_vision::project_disc;
use nalgebra::{Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

/// Blur (the renderer's sampled Gaussian), vignetting, shot noise, a
/// tilted pose: the two informations agree within 3 % in every direction
/// (the largest relative difference of vᵀFv over the eigenvectors of
/// either). Measured: 1.9-2.4 % at blur 0, 0.8 and 1.4, with and without
/// vignetting and shot noise, the same in every direction: the GPU
/// renderer's images respond 1.1 % less to a pose change than the exact
/// image formation, where the analytic CPU image (next test) agrees to
/// 0.5 %. Not explained yet: sharp, the gap is 2.1-2.5 % for steps of
/// 2.5e-6 to 1e-5 (and grows with larger ones, 3.1 % at 2e-5 and 4.9 % at
/// 4e-5: the difference smooths the edge); blurred, steps under 5e-6 drown
/// in the 16-bit step. The bound is the exact formation's, so ratios to
/// it measured on GPU renders are pessimistic by about 1 %. Mutation: the
/// bound without the vignetting the images have gives 3.8 % (fails).
#[test]
fn image_bound_is_the_fisher_information_of_the_rendered_images() {
    let s = Scenario::default_scenario();
    let cam = s.camera_model();
    let pat = s.pattern();
    let mut r = Renderer::new(&cam).unwrap_or_else(|e| panic!("no GPU adapter for the bound test (lavapipe is expected here): {e}"));
    let look = PatternLook::from_scenario(&s);
    let home = s.camera_from_pattern(&s.home_pose());
    let pose = Translation3::new(0.01, -0.008, 0.01) * home * UnitQuaternion::from_scaled_axis(Vector3::new(0.35, -0.2, 0.4));
    let ids: Vec<usize> = (0..pat.dots.len()).collect();
    for blur in [0.0, 0.8, 1.4] {
        // Noise-free 16-bit renders for the derivatives; the sensor's noise
        // for the weights.
        let (vig, fw) = (0.25, 20000.0);
        let clean = jointfree_scene::scenario::ImageSpec { blur_sigma: blur, vignetting: vig, read_noise: 0.0, full_well: 0.0, bit_depth: 16, ..Default::default() };
        let noisy = jointfree_scene::scenario::ImageSpec { read_noise: 2.0, full_well: fw, ..clean.clone() };
        let formation = ImageFormation::rendered(s.pattern.plate_level, s.pattern.dot_level, &noisy);
        let analytic = pose_image_information(&cam, &pat, &pose, &ids, &formation, PosePerturbation::Left).expect("information");
        let centre = r.render_pattern(&look, &pose, &clean, 0).expect("render").image;
        let h = 1e-5;
        let mut grads: Vec<Vec<f64>> = Vec::new();
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let plus = r.render_pattern(&look, &(exp_twist(&d) * pose), &clean, 0).expect("render").image;
            let minus = r.render_pattern(&look, &(exp_twist(&(-d)) * pose), &clean, 0).expect("render").image;
            grads.push(plus.data.iter().zip(&minus.data).map(|(&p, &m)| (p as f64 - m as f64) / 65535.0 / (2.0 * h)).collect());
        }
        // Only the dots' surroundings: the plate's own edge is no dot.
        let discs: Vec<_> = pat.dots.iter().map(|d| project_disc(&cam, &pose, d).expect("in view")).collect();
        let mut fd = Matrix6::zeros();
        let w = cam.width as usize;
        for (i, &v) in centre.data.iter().enumerate() {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            if !discs.iter().any(|p| (x - p.center.x).hypot(y - p.center.y) < (p.area / std::f64::consts::PI).sqrt() + 4.0 * blur + 4.0) {
                continue;
            }
            let g = Vector6::from_fn(|k, _| grads[k][i]);
            if g.iter().all(|&c| c == 0.0) {
                continue;
            }
            let level = v as f64 / 65535.0;
            let var = (2.0f64 / 255.0).powi(2) + if fw > 0.0 { level / fw } else { 0.0 } + (1.0f64 / 255.0).powi(2) / 12.0;
            fd += g * g.transpose() / var;
        }
        let mut worst = 0.0f64;
        for m in [&analytic, &fd] {
            let eig = m.symmetric_eigen();
            for j in 0..6 {
                let v = eig.eigenvectors.column(j);
                let (a, b) = ((v.transpose() * analytic * v)[0], (v.transpose() * fd * v)[0]);
                worst = worst.max((a / b - 1.0).abs());
            }
        }
        eprintln!("[gpu] blur {blur}: image bound vs renderer finite differences: largest relative difference {worst:.4}");
        jointfree_figures::figure!(format!("accuracy.vision.image_bound.gpu_blur{blur}"), worst * 100.0)
            .what(format!("the image-formation bound vs finite differences of the GPU renderer's images (blur {blur} px), largest relative difference"))
            .unit("%")
            .digits(2)
            .at_most(3.0, "1.9-2.4 % measured, the same in every direction (the renderer's images respond 1.1 % less to a pose change; not yet explained)")
            .check();
        if worst >= 0.03 {
            eprintln!("analytic {analytic}\nfinite differences {fd}");
        }
    }
}

/// The same against the analytic CPU image (`synthetic`, exact edge cells,
/// f32 coverage), sharp: no GPU involved. Mutation: a 0.3 px Gaussian PSF
/// in the bound, which the image does not have, gives 30 % (fails).
#[test]
fn image_bound_is_the_fisher_information_of_the_analytic_cpu_images() {
    use jointfree_vision::bound::Psf;
    use jointfree_vision::synthetic::{render_ideal, SyntheticParams};
    let s = Scenario::default_scenario();
    let cam = s.camera_model();
    let pat = s.pattern();
    let home = s.camera_from_pattern(&s.home_pose());
    let pose = Translation3::new(0.01, -0.008, 0.01) * home * UnitQuaternion::from_scaled_axis(Vector3::new(0.35, -0.2, 0.4));
    let ids: Vec<usize> = (0..pat.dots.len()).collect();
    let params = SyntheticParams { plate_level: s.pattern.plate_level, dot_level: s.pattern.dot_level, supersampling: 8, ..Default::default() };
    let formation = ImageFormation { psf: Psf::Sharp, plate_level: s.pattern.plate_level, dot_level: s.pattern.dot_level, exposure: 1.0, vignetting: 0.0, read_noise: 2.0, full_well: 0.0, bit_depth: 8 };
    let analytic = pose_image_information(&cam, &pat, &pose, &ids, &formation, PosePerturbation::Left).expect("information");
    let h = 1e-5;
    let mut grads: Vec<Vec<f64>> = Vec::new();
    for k in 0..6 {
        let mut d = Vector6::zeros();
        d[k] = h;
        let (plus, _) = render_ideal(&cam, &pat, &(exp_twist(&d) * pose), &params);
        let (minus, _) = render_ideal(&cam, &pat, &(exp_twist(&(-d)) * pose), &params);
        grads.push(plus.iter().zip(&minus).map(|(&p, &m)| (p as f64 - m as f64) / (2.0 * h)).collect());
    }
    let var = (2.0f64 / 255.0).powi(2) + (1.0f64 / 255.0).powi(2) / 12.0;
    let mut fd = Matrix6::zeros();
    for (i, _) in grads[0].iter().enumerate() {
        let g = Vector6::from_fn(|k, _| grads[k][i]);
        fd += g * g.transpose() / var;
    }
    let eig = fd.symmetric_eigen();
    let worst = (0..6).map(|j| {
        let v = eig.eigenvectors.column(j);
        ((v.transpose() * analytic * v)[0] / (v.transpose() * fd * v)[0] - 1.0).abs()
    }).fold(0.0, f64::max);
    eprintln!("image bound vs analytic CPU image finite differences: largest relative difference {worst:.4}; diag {:?}", (0..6).map(|k| format!("{:.4}", analytic[(k, k)] / fd[(k, k)])).collect::<Vec<_>>());
    jointfree_figures::figure!("accuracy.vision.image_bound.cpu", worst * 100.0)
        .what("the image-formation bound vs finite differences of the analytic CPU images, largest relative difference")
        .unit("%")
        .digits(2)
        .at_most(1.0, "the finite differences' own error")
        .check();
    if worst >= 0.01 {
        eprintln!("analytic {analytic}\nfinite differences {fd}");
    }
}
