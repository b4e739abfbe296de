//! An analytic CPU image of the dot pattern, independent of the GPU
//! renderer: every pixel a dot edge crosses is split into cells, each
//! covered exactly by the local edge line (each cell centre back-projected
//! through the lens to the pattern plane, the edge's distance carried back
//! to the image by the local Jacobian); every other pixel is known inside
//! or outside. For unit tests, property
//! tests and benchmarks that must run without a GPU adapter.

use jointfree_scene::{Camera, GrayImage, Pattern};
use nalgebra::{Isometry3, Point2, Point3, Vector3};

use crate::geometry::project_disc;

/// How to draw the image.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticParams {
    /// Plate and dot levels, fractions of full scale.
    pub plate_level: f64,
    pub dot_level: f64,
    /// Gaussian read noise, σ in grey levels of an 8-bit scale.
    pub noise_sigma: f64,
    pub bit_depth: u32,
    /// Cells per pixel side on edge pixels (each covered exactly by the local edge line).
    pub supersampling: usize,
    /// A rectangular plate of this half size (m) around the pattern origin,
    /// on a background of `background_level`; `None`: the plate fills the image.
    pub plate_half_size: Option<(f64, f64)>,
    pub background_level: f64,
    /// Dots not drawn (hidden), by index.
    pub hidden: Vec<usize>,
    pub seed: u64,
}

impl Default for SyntheticParams {
    fn default() -> Self {
        Self {
            plate_level: 0.85,
            dot_level: 0.10,
            noise_sigma: 2.0,
            bit_depth: 8,
            supersampling: 4,
            plate_half_size: None,
            background_level: 0.3,
            hidden: Vec::new(),
            seed: 1,
        }
    }
}

/// Ground truth of one dot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyntheticDot {
    pub id: usize,
    /// Projection of the dot's centre (with distortion).
    pub center_px: Point2<f64>,
    /// Area centroid of the projected disc.
    pub centroid_px: Point2<f64>,
    pub area_px: f64,
    /// Drawn and wholly inside the image.
    pub visible: bool,
}

/// A small, seeded Gaussian generator (SplitMix64 + Box-Muller), so the
/// library needs no random-number dependency.
#[derive(Debug, Clone)]
pub struct Gaussian {
    state: u64,
    spare: Option<f64>,
}

impl Gaussian {
    pub fn new(seed: u64) -> Self {
        Self { state: seed ^ 0x9E37_79B9_7F4A_7C15, spare: None }
    }
    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    pub fn sample(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let t = 2.0 * std::f64::consts::PI * u2;
        self.spare = Some(r * t.sin());
        r * t.cos()
    }
}

/// Pattern-plane point seen by a (distorted) pixel position; `None` when the
/// ray misses the plane in front of the camera.
fn back_project(camera: &Camera, pattern_from_camera: &Isometry3<f64>, px: f64, py: f64) -> Option<(f64, f64)> {
    let n = camera.undistort(camera.pixel_to_normalized(&Point2::new(px, py)));
    let c = pattern_from_camera * Point3::origin();
    let dir = pattern_from_camera.rotation * Vector3::new(n.x, n.y, 1.0);
    if dir.z.abs() < 1e-12 {
        return None;
    }
    let t = -c.z / dir.z;
    (t > 0.0).then(|| (c.x + t * dir.x, c.y + t * dir.y))
}

/// Renders the pattern at `camera_from_pattern`, with its truth.
pub fn render(camera: &Camera, pattern: &Pattern, camera_from_pattern: &Isometry3<f64>, params: &SyntheticParams) -> (GrayImage, Vec<SyntheticDot>) {
    let (ideal, truth) = render_ideal(camera, pattern, camera_from_pattern, params);
    (to_image(&ideal, camera.width, camera.height, params, params.seed), truth)
}

/// The noise-free image as fractions of full scale (row-major), with its truth.
pub fn render_ideal(camera: &Camera, pattern: &Pattern, camera_from_pattern: &Isometry3<f64>, params: &SyntheticParams) -> (Vec<f32>, Vec<SyntheticDot>) {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let inv = camera_from_pattern.inverse();
    // Coverage of the dots: 0 plate, 1 dot.
    let mut cover = vec![0f32; w * h];
    let mut truth = Vec::new();
    let ss = params.supersampling.max(1);
    for (id, dot) in pattern.dots.iter().enumerate() {
        let Some(proj) = project_disc(camera, camera_from_pattern, dot) else { continue };
        let e = proj.moments.symmetric_eigenvalues();
        let (a, b) = (2.0 * e.max().max(0.0).sqrt(), 2.0 * e.min().max(1e-12).sqrt());
        let hidden = params.hidden.contains(&id);
        let inside = camera.contains(&Point2::new(proj.centroid.x - a - 1.0, proj.centroid.y - a - 1.0))
            && camera.contains(&Point2::new(proj.centroid.x + a + 1.0, proj.centroid.y + a + 1.0));
        truth.push(SyntheticDot { id, center_px: proj.center, centroid_px: proj.centroid, area_px: proj.area, visible: inside && !hidden });
        if hidden {
            continue;
        }
        // Pattern metres per pixel along the most stretched direction.
        let m_per_px = dot.r / b;
        let rho = 0.8 * m_per_px;
        let x0 = ((proj.centroid.x - a - 2.0).floor().max(0.0)) as usize;
        let x1 = ((proj.centroid.x + a + 2.0).ceil().min(w as f64 - 1.0)).max(0.0) as usize;
        let y0 = ((proj.centroid.y - a - 2.0).floor().max(0.0)) as usize;
        let y1 = ((proj.centroid.y + a + 2.0).ceil().min(h as f64 - 1.0)).max(0.0) as usize;
        for y in y0..=y1 {
            for x in x0..=x1 {
                let Some((u, v)) = back_project(camera, &inv, x as f64, y as f64) else { continue };
                let dc = ((u - dot.x).powi(2) + (v - dot.y).powi(2)).sqrt();
                let c = if dc < dot.r - rho {
                    1.0
                } else if dc > dot.r + rho {
                    0.0
                } else {
                    // d(pattern)/d(image) at this pixel.
                    let hh = 0.5;
                    let (Some(px), Some(mx), Some(py), Some(my)) = (
                        back_project(camera, &inv, x as f64 + hh, y as f64),
                        back_project(camera, &inv, x as f64 - hh, y as f64),
                        back_project(camera, &inv, x as f64, y as f64 + hh),
                        back_project(camera, &inv, x as f64, y as f64 - hh),
                    ) else {
                        continue;
                    };
                    let jinv = nalgebra::Matrix2::new((px.0 - mx.0) / (2.0 * hh), (py.0 - my.0) / (2.0 * hh), (px.1 - mx.1) / (2.0 * hh), (py.1 - my.1) / (2.0 * hh));
                    let mut acc = 0.0;
                    for j in 0..ss {
                        for i in 0..ss {
                            let sx = x as f64 - 0.5 + (i as f64 + 0.5) / ss as f64;
                            let sy = y as f64 - 0.5 + (j as f64 + 0.5) / ss as f64;
                            let Some((u, v)) = back_project(camera, &inv, sx, sy) else { continue };
                            let (eu, ev) = (u - dot.x, v - dot.y);
                            let rr = (eu * eu + ev * ev).sqrt();
                            if rr < 1e-15 {
                                acc += 1.0;
                                continue;
                            }
                            let e = nalgebra::Vector2::new(eu / rr, ev / rr);
                            let grad = jinv.transpose() * e;
                            let gn = grad.norm();
                            let d_img = (rr - dot.r) / gn;
                            acc += crate::centroid::pixel_coverage(d_img * ss as f64, (grad.x / gn).abs(), (grad.y / gn).abs()).0;
                        }
                    }
                    acc / (ss * ss) as f64
                };
                if c > 0.0 {
                    cover[y * w + x] = (cover[y * w + x] + c as f32).min(1.0);
                }
            }
        }
    }
    let mut ideal = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let plate = match params.plate_half_size {
                None => params.plate_level,
                Some((hx, hy)) => match back_project(camera, &inv, x as f64, y as f64) {
                    Some((u, v)) if u.abs() <= hx && v.abs() <= hy => params.plate_level,
                    _ => params.background_level,
                },
            };
            let c = cover[y * w + x] as f64;
            ideal[y * w + x] = (plate + (params.dot_level - plate) * c) as f32;
        }
    }
    (ideal, truth)
}

/// Adds seeded Gaussian noise (`params.noise_sigma`, 8-bit grey levels)
/// to a noise-free image and quantises it to `params.bit_depth`.
pub fn to_image(ideal: &[f32], width: u32, height: u32, params: &SyntheticParams, seed: u64) -> GrayImage {
    let max_value: u16 = if params.bit_depth > 8 { 65535 } else { 255 };
    let full = max_value as f64;
    let noise = params.noise_sigma / 255.0 * full;
    let mut g = Gaussian::new(seed);
    let mut img = GrayImage::new(width, height, max_value);
    for (o, &v) in img.data.iter_mut().zip(ideal) {
        let n = if noise > 0.0 { noise * g.sample() } else { 0.0 };
        *o = (v as f64 * full + n).round().clamp(0.0, full) as u16;
    }
    img
}

/// The dots' coverage (0 plate, 1 dot; row-major) as a point-sampling
/// renderer draws it: each pixel the mean of `samples` x `samples` point
/// samples at its cells' centres (each back-projected through the lens to
/// the pattern plane, inside a disc or not), then a Gaussian of
/// `blur_sigma` px on the pixel grid, separable, with the renderer's taps
/// (`jointfree_scene::scenario::blur_taps`: 2⌈3σ⌉ + 1; the border that
/// wide left unblurred). Another program's image formation
/// (shared/data/foreign-b's renderer: 6 x 6 samples, σ 0.6), not this
/// crate's exact-area one: with few samples each edge pixel carries a
/// sampling error that no estimator can tell from the dot's position; with
/// many it tends to the exact area.
pub fn point_sampled(camera: &Camera, pattern: &Pattern, camera_from_pattern: &Isometry3<f64>, samples: usize, blur_sigma: f64) -> Vec<f64> {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let n = samples.max(1);
    let inv = camera_from_pattern.inverse();
    let inside = |u: f64, v: f64| -> bool {
        back_project(camera, &inv, u, v).is_some_and(|(x, y)| pattern.dots.iter().any(|d| (x - d.x).powi(2) + (y - d.y).powi(2) <= d.r * d.r))
    };
    // (centre, radius of the projected area) of each dot in front of the camera.
    let discs: Vec<(Point2<f64>, f64)> = pattern.dots.iter().filter_map(|d| project_disc(camera, camera_from_pattern, d)).map(|p| (p.center, (p.area / std::f64::consts::PI).sqrt())).collect();
    let mut cov = vec![0.0f64; w * h];
    // Only pixels within 3 px of a projected edge need samples (farther
    // inside a disc they are whole); each disc's box bounds them.
    let mut visited = vec![false; w * h];
    for &(c, r) in &discs {
        let reach = r + 3.0;
        let (x0, x1) = ((c.x - reach).floor().max(0.0) as usize, ((c.x + reach).ceil().max(0.0) as usize).min(w.saturating_sub(1)));
        let (y0, y1) = ((c.y - reach).floor().max(0.0) as usize, ((c.y + reach).ceil().max(0.0) as usize).min(h.saturating_sub(1)));
        for y in y0..=y1 {
            for x in x0..=x1 {
                let idx = y * w + x;
                if visited[idx] {
                    continue;
                }
                visited[idx] = true;
                let (px, py) = (x as f64, y as f64);
                if discs.iter().any(|&(q, rq)| (px - q.x).hypot(py - q.y) < rq - 3.0) {
                    cov[idx] = 1.0;
                    continue;
                }
                if !discs.iter().any(|&(q, rq)| (px - q.x).hypot(py - q.y) < rq + 3.0) {
                    continue;
                }
                let mut k = 0usize;
                for j in 0..n {
                    for i in 0..n {
                        k += inside(px + (i as f64 + 0.5) / n as f64 - 0.5, py + (j as f64 + 0.5) / n as f64 - 0.5) as usize;
                    }
                }
                cov[idx] = k as f64 / (n * n) as f64;
            }
        }
    }
    blur_on_grid(cov, w, h, blur_sigma)
}

/// A Gaussian blur of `sigma` px on the pixel grid of a w x h image
/// (row-major), separable, with the renderer's taps
/// (`jointfree_scene::scenario::blur_taps`: 3σ rounded up each side; the
/// border that wide left as it was): the blur of [`point_sampled`], and of
/// the vision benchmark's blurred frames.
pub fn blur_on_grid(image: Vec<f64>, w: usize, h: usize, sigma: f64) -> Vec<f64> {
    let taps = jointfree_scene::scenario::blur_taps(sigma);
    let r = taps.len() / 2;
    if r == 0 || image.len() != w * h {
        return image;
    }
    let blur = |src: &[f64], dx: usize, dy: usize| -> Vec<f64> {
        let mut out = src.to_vec();
        for y in r..h.saturating_sub(r) {
            for x in r..w.saturating_sub(r) {
                out[y * w + x] = (0..taps.len()).map(|k| taps[k] * src[(y + k * dy - r * dy) * w + x + k * dx - r * dx]).sum();
            }
        }
        out
    };
    blur(&blur(&image, 1, 0), 0, 1)
}
