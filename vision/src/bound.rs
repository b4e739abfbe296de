//! The Cramér-Rao bound of a dot's centre and of the pattern's pose from
//! the image formation itself, independent of any estimator: the Fisher
//! information of the noise-free image's derivative with respect to the
//! parameters, `Σ_p g_p g_pᵀ / var_p` over the pixels p.
//!
//! Each pixel's value is the irradiance integrated over its footprint, the
//! pixel's square convolved with the point-spread function
//! ([`Psf`]), then vignetted and exposed. Moving a dot's edge outward by
//! δ at arc length s adds `δ · K(e(s) - x_p)` to pixel p (K the footprint),
//! so `g_p = contrast_p ∫ K(e(s) - x_p) n(s)·∂e/∂θ ds` along the projected
//! edge (the analytic edge integral; lens distortion and perspective come
//! in through the projection of each edge point and its Jacobian). The
//! noise is read noise, shot noise at the pixel's own level and the
//! quantisation step: [`ImageFormation`]. `tests/image_bound.rs` checks
//! this against finite differences of the GPU renderer.

use jointfree_scene::scenario::{blur_radius, blur_taps, ImageSpec};
use jointfree_scene::{camera::PosePerturbation, pattern::Dot, Camera, Pattern};
use nalgebra::{Isometry3, Matrix2, Matrix6, Point2, Point3, SMatrix, SVector, Vector2};

use crate::geometry::project_disc;

/// The point-spread function applied after the pixel's area.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Psf {
    /// None: the pixel's square alone (a sharp image).
    Sharp,
    /// A continuous Gaussian of this σ, px (a lens's defocus).
    Gaussian(f64),
    /// The discrete Gaussian the renderer applies to its anti-aliased
    /// image: taps at whole pixels out to ⌈3σ⌉, normalised.
    Sampled(f64),
}

impl Psf {
    /// The variance of the PSF alone along one axis, px².
    pub fn variance(&self) -> f64 {
        match *self {
            Psf::Sharp => 0.0,
            Psf::Gaussian(s) => s * s,
            Psf::Sampled(s) => sampled_taps(s).iter().map(|&(k, w)| w * k * k).sum(),
        }
    }

    /// The footprint's half-width along one axis, px.
    fn reach(&self) -> f64 {
        match *self {
            Psf::Sharp => 0.5,
            Psf::Gaussian(s) => 0.5 + 5.0 * s,
            Psf::Sampled(s) => 0.5 + blur_radius(s) as f64,
        }
    }
}

/// (offset, weight) of the renderer's blur taps.
fn sampled_taps(sigma: f64) -> Vec<(f64, f64)> {
    let r = blur_radius(sigma) as i64;
    (-r..=r).zip(blur_taps(sigma)).map(|(k, v)| (k as f64, v)).collect()
}

/// Φ, the standard normal distribution function.
pub(crate) fn normal_cdf(z: f64) -> f64 {
    0.5 * libm::erfc(-z * std::f64::consts::FRAC_1_SQRT_2)
}

/// The footprint along one axis at offset `u` from the pixel centre.
struct Footprint {
    psf: Psf,
    taps: Vec<(f64, f64)>,
}

impl Footprint {
    fn new(psf: Psf) -> Self {
        let taps = if let Psf::Sampled(s) = psf { sampled_taps(s) } else { Vec::new() };
        Self { psf, taps }
    }
    fn at(&self, u: f64) -> f64 {
        match self.psf {
            Psf::Sharp => (u.abs() < 0.5) as u8 as f64,
            Psf::Gaussian(s) => normal_cdf((u + 0.5) / s) - normal_cdf((u - 0.5) / s),
            Psf::Sampled(_) => self.taps.iter().filter(|(k, _)| (u - k).abs() < 0.5).map(|(_, w)| w).sum(),
        }
    }
}

/// How the images are formed: levels, optics and sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageFormation {
    pub psf: Psf,
    /// Plate and dot irradiance, fractions of full scale.
    pub plate_level: f64,
    pub dot_level: f64,
    pub exposure: f64,
    /// Relative loss at the farthest corner, quadratic in the distance
    /// from the principal point (the renderer's model).
    pub vignetting: f64,
    /// Read noise, σ in grey levels of an 8-bit scale.
    pub read_noise: f64,
    /// Electrons at full scale, for shot noise (0: none).
    pub full_well: f64,
    /// 8 or 16: the quantisation step's variance, 1/12 of a step².
    pub bit_depth: u32,
}

impl ImageFormation {
    /// The renderer's image formation for a scenario's pattern levels and
    /// image effects.
    pub fn rendered(plate_level: f64, dot_level: f64, image: &ImageSpec) -> Self {
        Self {
            psf: if image.blur_sigma > 0.0 { Psf::Sampled(image.blur_sigma) } else { Psf::Sharp },
            plate_level,
            dot_level,
            exposure: image.exposure,
            vignetting: image.vignetting,
            read_noise: image.read_noise,
            full_well: image.full_well,
            bit_depth: image.bit_depth,
        }
    }

    fn full_scale(&self) -> f64 {
        if self.bit_depth == 16 {
            65535.0
        } else {
            255.0
        }
    }

    /// Noise variance of a pixel of noise-free level `v` (fraction of full scale), fraction².
    fn variance(&self, v: f64) -> f64 {
        let read = self.read_noise / 255.0;
        let shot = if self.full_well > 0.0 { v.max(0.0) / self.full_well } else { 0.0 };
        let q = 1.0 / self.full_scale();
        read * read + shot + q * q / 12.0
    }
}

/// Per-pixel derivative of the noise-free image with respect to P
/// parameters that move the dot's edge point e by `J(e)` (2xP), and the
/// pixel's noise-free level, for one dot.
fn dot_information<const P: usize>(
    camera: &Camera,
    camera_from_pattern: &Isometry3<f64>,
    dot: &Dot,
    formation: &ImageFormation,
    edge_jacobian: impl Fn(&Point3<f64>) -> Option<(Point2<f64>, SMatrix<f64, 2, P>)>,
) -> Option<SMatrix<f64, P, P>> {
    let proj = project_disc(camera, camera_from_pattern, dot)?;
    let (a_ax, _) = crate::Ellipse { center: proj.centroid, moments: proj.moments }.semi_axes();
    // Edge samples every 0.02 px or finer.
    let n = ((std::f64::consts::TAU * a_ax / 0.02).ceil() as usize).clamp(256, 1 << 15);
    let pts: Vec<(Point2<f64>, SMatrix<f64, 2, P>)> = (0..n)
        .map(|k| {
            let a = (k as f64 + 0.5) / n as f64 * std::f64::consts::TAU;
            edge_jacobian(&Point3::new(dot.x + dot.r * a.cos(), dot.y + dot.r * a.sin(), 0.0))
        })
        .collect::<Option<_>>()?;
    let mut area2 = 0.0;
    for k in 0..n {
        let (p, q) = (pts[k].0, pts[(k + 1) % n].0);
        area2 += p.x * q.y - q.x * p.y;
    }
    let orient = area2.signum();
    let foot = Footprint::new(formation.psf);
    let reach = formation.psf.reach();
    // Ordered by pixel: a hash map's order changes with each process, and
    // with it the information's last bits (1e-11 apart between runs).
    let mut grad: std::collections::BTreeMap<(i64, i64), SVector<f64, P>> = std::collections::BTreeMap::new();
    for k in 0..n {
        let ((p, jp), (q, jq)) = (&pts[k], &pts[(k + 1) % n]);
        let d = q - p;
        // Outward normal times length (counter-clockwise when orient > 0).
        let nv = Vector2::new(d.y, -d.x) * orient;
        let m = p + d * 0.5;
        let v: SVector<f64, P> = ((jp + jq) * 0.5).transpose() * nv;
        let (x0, x1) = ((m.x - reach).ceil() as i64, (m.x + reach).floor() as i64);
        let (y0, y1) = ((m.y - reach).ceil() as i64, (m.y + reach).floor() as i64);
        for y in y0..=y1 {
            let ky = foot.at(m.y - y as f64);
            if ky == 0.0 {
                continue;
            }
            for x in x0..=x1 {
                let kx = foot.at(m.x - x as f64);
                if kx != 0.0 {
                    *grad.entry((x, y)).or_insert_with(SVector::zeros) += v * (kx * ky);
                }
            }
        }
    }
    // Each pixel's level for its shot noise: the coverage of a straight
    // blurred edge at the pixel's distance from the projected ellipse.
    let inv = proj.moments.try_inverse()?;
    let sigma_eff = (formation.psf.variance() + 1.0 / 12.0).sqrt();
    let corner2 = camera.farthest_corner2();
    let mut info = SMatrix::<f64, P, P>::zeros();
    for ((x, y), g) in grad {
        let xy = Vector2::new(x as f64, y as f64);
        let rel = xy - proj.centroid.coords;
        let ir = inv * rel;
        let s = (rel.dot(&ir)).max(0.0).sqrt();
        let dist = if ir.norm() > 0.0 { s * (s - 2.0) / ir.norm() } else { -1e3 };
        let cover = normal_cdf(-dist / sigma_eff);
        let vig = 1.0 - formation.vignetting * ((xy.x - camera.cx).powi(2) + (xy.y - camera.cy).powi(2)) / corner2;
        let gain = formation.exposure * vig;
        let level = gain * (formation.plate_level + (formation.dot_level - formation.plate_level) * cover);
        let contrast = gain * (formation.dot_level - formation.plate_level);
        let gp = g * contrast;
        info += gp * gp.transpose() / formation.variance(level);
    }
    Some(info)
}

/// The Cramér-Rao bound (2x2 covariance, px²) of the position of one dot's
/// projected disc (a rigid shift of it in the image), from the image
/// formation. `None` when the dot is behind the camera or the information singular.
pub fn centroid_image_bound(camera: &Camera, camera_from_pattern: &Isometry3<f64>, dot: &Dot, formation: &ImageFormation) -> Option<Matrix2<f64>> {
    let info = dot_information::<2>(camera, camera_from_pattern, dot, formation, |p| Some((camera.project(&(camera_from_pattern * p))?, Matrix2::identity())))?;
    info.try_inverse()
}

/// The pose's Fisher information from the image formation of the dots
/// `ids`, over the error δ of `perturbation` (see [`Camera::pose_information`]).
pub fn pose_image_information(camera: &Camera, pattern: &Pattern, camera_from_pattern: &Isometry3<f64>, ids: &[usize], formation: &ImageFormation, perturbation: PosePerturbation) -> Option<Matrix6<f64>> {
    let mut h = Matrix6::zeros();
    for &id in ids {
        let dot = pattern.dots.get(id)?;
        h += dot_information::<6>(camera, camera_from_pattern, dot, formation, |p| camera.project_with_pose_jacobian(camera_from_pattern, p, perturbation))?;
    }
    Some(h)
}

/// The Cramér-Rao bound of the pose (covariance of (t, r), as
/// [`crate::pose_information_bound`]) from the image formation of the
/// dots `ids`: what no estimator can beat on these images.
pub fn pose_image_bound(camera: &Camera, pattern: &Pattern, camera_from_pattern: &Isometry3<f64>, ids: &[usize], formation: &ImageFormation) -> Option<Matrix6<f64>> {
    let h = pose_image_information(camera, pattern, camera_from_pattern, ids, formation, PosePerturbation::Left)?;
    let g = crate::pose::perturbation_to_vectors(camera_from_pattern);
    Some(g * jointfree_scene::invert_information(&h)? * g.transpose())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::centroid_crb;
    use jointfree_kinematics::se3::pose_from_vectors;
    use nalgebra::Vector3;

    fn cam() -> Camera {
        Camera { width: 1280, height: 1024, fx: 2200.0, fy: 2190.0, cx: 641.3, cy: 509.8, distortion: [-0.1, 0.05, 0.001, -0.0005, 0.0] }
    }

    fn formation(psf: Psf) -> ImageFormation {
        ImageFormation { psf, plate_level: 0.85, dot_level: 0.1, exposure: 1.0, vignetting: 0.0, read_noise: 2.0, full_well: 0.0, bit_depth: 8 }
    }

    /// Sharp, white noise: the edge integral is the older bound (edge
    /// normals binned by pixel), which the sharp tests already use.
    /// Mutation: the edge Jacobian's mean without its ½ (`(jp + jq)` in
    /// `dot_information`) quarters the bound, 0.75 from the old: fails 0.01.
    #[test]
    fn sharp_bound_is_the_binned_edge_bound() {
        let pose = pose_from_vectors(Vector3::new(0.03, -0.02, 0.8), Vector3::new(0.4, -0.2, 0.3));
        let dot = Dot { x: 0.02, y: 0.01, r: 0.006 };
        let f = formation(Psf::Sharp);
        let sigma = (f.variance(0.5) * 255.0 * 255.0).sqrt();
        let old = centroid_crb(&cam(), &pose, &dot, 0.75 * 255.0, sigma).expect("old");
        let new = centroid_image_bound(&cam(), &pose, &dot, &f).expect("new");
        let rel = (new - old).norm() / old.norm();
        assert!(rel < 0.01, "{new} vs {old}: {rel}");
    }

    /// A wide Gaussian PSF: the information of a straight-edge profile of
    /// σ_eff² = σ² + 1/12 is, per unit edge length, contrast² / (σ² 2√π σ_eff)
    /// along the normal; summed round a circle of radius r, each axis gets
    /// half: I = π r c² / (2√π σ_eff σ²). Blur costs information.
    /// Mutation: σ² for σ in the Gaussian footprint (`(u ± 0.5) / (s s)`) gives
    /// 5.25e-6 px² at σ 0.7 against the integral's 6.94e-6: fails 3 %.
    #[test]
    fn blurred_bound_matches_the_straight_edge_integral_and_grows_with_blur() {
        let cam0 = Camera { distortion: [0.0; 5], ..cam() };
        let pose = pose_from_vectors(Vector3::new(0.0, 0.0, 0.8), Vector3::zeros());
        let dot = Dot { x: 0.0, y: 0.0, r: 0.005 };
        let r_px = 0.005 / 0.8 * 2200.0;
        let mut prev = 0.0;
        for s in [0.7, 1.0, 1.5] {
            let f = formation(Psf::Gaussian(s));
            let b = centroid_image_bound(&cam0, &pose, &dot, &f).expect("bound");
            let var = f.variance(0.5);
            let c = 0.75;
            let se = (s * s + 1.0 / 12.0).sqrt();
            let info = std::f64::consts::PI * r_px * c * c / (2.0 * std::f64::consts::PI.sqrt() * se * var);
            let expect = 1.0 / info;
            let got = 0.5 * (b[(0, 0)] + b[(1, 1)]);
            assert!((got / expect - 1.0).abs() < 0.03, "σ {s}: {got} vs {expect}");
            assert!(got > prev);
            prev = got;
        }
        let sharp = centroid_image_bound(&cam0, &pose, &dot, &formation(Psf::Sharp)).expect("sharp");
        let blurred = centroid_image_bound(&cam0, &pose, &dot, &formation(Psf::Sampled(0.7))).expect("sampled");
        assert!(blurred[(0, 0)] > 1.5 * sharp[(0, 0)], "{blurred} vs {sharp}");
    }
}
