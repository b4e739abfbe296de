//! Sub-pixel centroid of one dot from its grey levels.
//!
//! The default estimator ([`CentroidMethod::EdgeBand`]) turns grey levels
//! into coverage fractions `c = (I - B) / (F - B)` with `B` a plane fitted to
//! a ring of plate around the dot and `F` the dot's own level, and takes the
//! area centroid of the coverage. Pixels known to lie wholly inside the
//! current ellipse count exactly 1 and pixels wholly outside exactly 0, so
//! image noise enters only through the pixels the edge crosses: that is
//! what brings it within a few per cent of the Cramér-Rao bound, where the
//! plain background-subtracted grey centroid ([`CentroidMethod::GreyWeighted`])
//! sums the noise of every pixel of the window. The truncation is centrally
//! symmetric about the ellipse, so it does not bias the centroid.

// `!(x > limit)` is deliberate below: a NaN must fail every check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use jointfree_scene::{GrayImage, Polarity};
use nalgebra::{Matrix2, Matrix3, Point2, Vector3};

/// How a dot's centroid is computed from its pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CentroidMethod {
    /// [`CentroidMethod::EdgeBand`], then, where the edge is sharp, the
    /// maximum-likelihood position of the dot's edge: each edge pixel's
    /// grey level modelled as the exact area of the pixel on the inside of
    /// the local edge line (default). It reaches the Cramér-Rao bound; on
    /// blurred images it is the edge-band centroid.
    #[default]
    EdgeModel,
    /// Coverage centroid measured only in the pixels the edge crosses.
    EdgeBand,
    /// Background-subtracted grey-level centroid over the whole dot and its edge.
    GreyWeighted,
    /// Centroid of the pixels beyond the mid level (a binary centroid).
    Binary,
}

/// Parameters of [`refine_dot`].
#[derive(Debug, Clone, PartialEq)]
pub struct CentroidParams {
    pub method: CentroidMethod,
    /// Extra half-width of the measured edge band beyond the pixels the edge
    /// crosses, px: 0 suits sharp images, blurred ones need more (pixels
    /// counted as wholly in or out must be so, or the estimate drifts with
    /// its own window). `None`: measured per dot from its edge profile.
    pub edge_extra_px: Option<f64>,
    /// Gap between the edge band and the background ring, px.
    pub ring_gap_px: f64,
    /// Width of the background ring, px.
    pub ring_width_px: f64,
    /// Smallest dot-to-plate contrast accepted, as a fraction of full scale.
    pub min_contrast: f64,
    /// Largest ring residual (plane fit RMS) accepted, as a fraction of the contrast.
    pub max_ring_residual: f64,
    pub max_iterations: usize,
}

impl Default for CentroidParams {
    fn default() -> Self {
        Self {
            method: CentroidMethod::EdgeModel,
            edge_extra_px: None,
            ring_gap_px: 1.0,
            ring_width_px: 4.0,
            min_contrast: 0.04,
            max_ring_residual: 0.2,
            max_iterations: 5,
        }
    }
}

/// An ellipse by its centre and second central moments (px²): a uniform
/// ellipse with these moments has its boundary at Mahalanobis distance 2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipse {
    pub center: Point2<f64>,
    pub moments: Matrix2<f64>,
}

impl Ellipse {
    /// Semi-axes (major, minor), px.
    pub fn semi_axes(&self) -> (f64, f64) {
        let e = self.moments.symmetric_eigenvalues();
        let (a, b) = if e[0] > e[1] { (e[0], e[1]) } else { (e[1], e[0]) };
        (2.0 * a.max(0.0).sqrt(), 2.0 * b.max(0.0).sqrt())
    }
    pub fn area(&self) -> f64 {
        4.0 * std::f64::consts::PI * self.moments.determinant().max(0.0).sqrt()
    }
}

/// One dot measured to sub-pixel accuracy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefinedDot {
    /// Area centroid, distorted pixels.
    pub centroid: Point2<f64>,
    /// Covariance of `centroid` from the image noise, px².
    pub covariance: Matrix2<f64>,
    /// Second central moments of the dot, px².
    pub moments: Matrix2<f64>,
    /// Area, px².
    pub area: f64,
    /// |dot level - plate level| at the centroid, grey levels.
    pub contrast: f64,
    /// Plate level at the centroid, grey levels.
    pub background: f64,
    /// Per-pixel noise σ measured around and inside the dot, grey levels.
    pub noise_sigma: f64,
    /// RMS residual of the background plane over the ring, grey levels.
    pub ring_residual: f64,
    /// Half-width the edge band needed beyond a sharp edge, px (0: sharp).
    pub edge_extra_px: f64,
    /// Pixels over which the image noise is correlated (1: white noise),
    /// from the background ring's neighbour differences; the covariance
    /// includes it (an image smoothed after its noise, a demosaiced one).
    pub noise_correlation_area: f64,
    pub iterations: usize,
}

/// The edge-width search's reach, px: a dot whose edge is still spread
/// there is too blurred to measure ([`RefinedDot::edge_extra_px`] equals
/// it) and detection rejects it.
pub const MAX_EDGE_SPREAD_PX: f64 = EXTENT_BINS as f64 * EXTENT_STEP;


struct Sums {
    n: f64,
    sx: f64,
    sy: f64,
    sxx: f64,
    sxy: f64,
    syy: f64,
}

impl Sums {
    fn zero() -> Self {
        Self { n: 0.0, sx: 0.0, sy: 0.0, sxx: 0.0, sxy: 0.0, syy: 0.0 }
    }
    #[inline]
    fn add(&mut self, w: f64, dx: f64, dy: f64) {
        self.n += w;
        self.sx += w * dx;
        self.sy += w * dy;
        self.sxx += w * dx * dx;
        self.sxy += w * dx * dy;
        self.syy += w * dy * dy;
    }
    /// Adds the unit-weight pixels x = a..=b of a row (dx relative, dy fixed).
    fn add_span(&mut self, ua: f64, count: i64, dy: f64) {
        if count <= 0 {
            return;
        }
        let n = count as f64;
        let s1 = n * ua + n * (n - 1.0) / 2.0;
        let s2 = n * ua * ua + ua * n * (n - 1.0) + (n - 1.0) * n * (2.0 * n - 1.0) / 6.0;
        self.n += n;
        self.sx += s1;
        self.sy += n * dy;
        self.sxx += s2;
        self.sxy += s1 * dy;
        self.syy += n * dy * dy;
    }
}

/// `x.floor() as i64` without the libm call the baseline x86-64 target
/// makes for `floor` (these run for every row of every pass).
#[inline]
fn ifloor(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) > x {
        i.saturating_sub(1)
    } else {
        i
    }
}

/// `x.ceil() as i64`, as [`ifloor`].
#[inline]
fn iceil(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) < x {
        i.saturating_add(1)
    } else {
        i
    }
}

/// Integer x range of a row where the Mahalanobis radius (relative to the
/// boundary) is at most `s`.
#[inline]
fn span(inv: &Matrix2<f64>, cx: f64, dy: f64, s: f64) -> Option<(f64, f64)> {
    let (a, b, c) = (inv[(0, 0)], inv[(0, 1)], inv[(1, 1)]);
    let k = 4.0 * s * s;
    let disc = b * b * dy * dy - a * (c * dy * dy - k);
    if disc < 0.0 || a <= 0.0 {
        return None;
    }
    let r = disc.sqrt();
    Some((cx + (-b * dy - r) / a, cx + (-b * dy + r) / a))
}

/// Refines one dot from an initial ellipse known to `init_uncertainty_px`.
/// `None` when the pixels do not show a dot there (too little contrast, a
/// broken background ring, a dot cut by the image border, no convergence).
pub fn refine_dot(image: &GrayImage, init: &Ellipse, polarity: Polarity, init_uncertainty_px: f64, params: &CentroidParams) -> Option<RefinedDot> {
    let pol = match polarity {
        Polarity::Bright => 1.0,
        Polarity::Dark => -1.0,
    };
    let (w, h) = (image.width as i64, image.height as i64);
    let data = &image.data;
    let band_like = matches!(params.method, CentroidMethod::EdgeBand | CentroidMethod::EdgeModel);
    let mut ell = *init;
    let full_scale = image.max_value as f64;
    let mut bg = Vector3::<f64>::zeros(); // plane: b0 + b1 dx + b2 dy about the centre used to fit it
    let mut bg_origin = ell.center;
    let mut fg = 0.0;
    // The dot's level may vary across it too (a highlight, vignetting): a plane.
    let mut fg_grad = (0.0f64, 0.0f64);
    let mut sigma2 = 0.0;
    let mut corr_area = 1.0;
    let mut ring_res = 0.0;
    let mut result = None;
    // Until the edge profile is measured, a wide band keeps the first passes stable.
    let mut extra = params.edge_extra_px.unwrap_or(2.0);
    let mut refit_ring = false;
    let mut ring_clipped = 0.0;
    for it in 0..params.max_iterations.max(2) {
        let (a_ax, b_ax) = Ellipse { center: ell.center, moments: ell.moments }.semi_axes();
        if !(b_ax >= 0.7) || !a_ax.is_finite() || a_ax > 2000.0 {
            return None;
        }
        let inv = ell.moments.try_inverse()? * 1.0;
        let (cx, cy) = (ell.center.x, ell.center.y);
        let band = 0.7072 + extra;
        // The first pass leaves room for the initial uncertainty.
        let gap = params.ring_gap_px + if it == 0 { init_uncertainty_px } else { 0.0 };
        let s_band_in = 1.0 - band / b_ax;
        let s_band_out = 1.0 + band / b_ax;
        let s_ring_in = 1.0 + (band + gap) / b_ax;
        let s_ring_out = 1.0 + (band + gap + params.ring_width_px) / b_ax;
        let s_fg = 1.0 - (band + gap) / b_ax;
        // Bounding box of the outer ring; a dot whose ring leaves the image
        // is not measured (its pixels are cut).
        let ext = s_ring_out * 2.0;
        let hx = ext * ell.moments[(0, 0)].sqrt() + 1.0;
        let hy = ext * ell.moments[(1, 1)].sqrt() + 1.0;
        let (y0, y1) = (ifloor(cy - hy), iceil(cy + hy));
        if (cx - hx) < 0.0 || (cy - hy) < 0.0 || cx + hx > (w - 1) as f64 || cy + hy > (h - 1) as f64 {
            return None;
        }
        let y0 = y0.max(0);
        let y1 = y1.min(h - 1);
        if it == 0 || (it == 1 && init_uncertainty_px > 2.5) || refit_ring {
            refit_ring = false;
            // Background plane from the ring (a second pass, clipped, when
            // the ring is noisier than the dot: something else intrudes).
            let ring = plane_sums(data, w, &inv, cx, cy, y0, y1, s_ring_in, s_ring_out, None, image.max_value, true);
            let (plane0, res0) = solve_plane(&ring)?;
            ring_clipped = ring.clipped as f64 / ring.n.max(1.0);
            corr_area = ring.correlation_area(res0);
            let (mut plane, mut res2) = (plane0, res0);
            // One pass over the interior gives its level and spread and its plane.
            let interior = plane_sums(data, w, &inv, cx, cy, y0, y1, 0.0, if s_fg > 0.3 { s_fg } else { 0.3 }, None, image.max_value, false);
            let (vf, mf) = interior.level();
            if res0 > 2.5 * vf.max(0.25) {
                let clip = 3.5 * vf.max(0.25).sqrt();
                if let Some((p1, r1)) = ring_fit(data, w, &inv, cx, cy, y0, y1, s_ring_in, s_ring_out, Some((plane0, clip))) {
                    plane = p1;
                    res2 = r1;
                }
            }
            bg = plane;
            bg_origin = ell.center;
            ring_res = res2.sqrt();
            fg = if mf != 0.0 || vf != 0.0 { mf } else { data[(cy.round() as i64 * w + cx.round() as i64) as usize] as f64 };
            fg_grad = (0.0, 0.0);
            let mut var_f = vf;
            if s_fg > 0.3 {
                if let Some((fp, fr)) = solve_plane(&interior) {
                    fg = fp[0];
                    fg_grad = (fp[1], fp[2]);
                    var_f = fr;
                }
            }
            // Edge pixels sit between the two levels: average their noise.
            sigma2 = 0.5 * (res2 + if s_fg > 0.3 { var_f } else { res2 });
        }
        let b_at = |x: f64, y: f64| bg[0] + bg[1] * (x - bg_origin.x) + bg[2] * (y - bg_origin.y);
        let f_at = |x: f64, y: f64| fg + fg_grad.0 * (x - bg_origin.x) + fg_grad.1 * (y - bg_origin.y);
        let contrast = pol * (f_at(cx, cy) - b_at(cx, cy));
        if !(contrast > params.min_contrast * full_scale) || ring_res > params.max_ring_residual * contrast {
            return None;
        }
        if it == 1 && params.edge_extra_px.is_none() && band_like {
            extra = edge_extent(data, w, h, &inv, cx, cy, b_ax, pol, &f_at, &b_at);
            // A wide edge (blur) reaches into the ring placed for a sharp one: place it again.
            refit_ring = extra > 1.5;
            continue;
        }
        // Coverage moments, relative to the current centre.
        let mut m = Sums::zero();
        let mut band_sums = Sums::zero();
        let mut band_clipped = 0usize;
        let s_reg_out = if band_like { s_band_out } else { 1.0 + (band + params.ring_gap_px) / b_ax };
        for y in y0..=y1 {
            let dy = y as f64 - cy;
            let Some((xo0, xo1)) = span(&inv, cx, dy, s_reg_out) else { continue };
            let xa = iceil(xo0).max(0);
            let xb = ifloor(xo1).min(w - 1);
            let row = &data[(y * w) as usize..((y + 1) * w) as usize];
            let (mut ia, mut ib) = (1i64, 0i64);
            if band_like && s_band_in > 0.0 {
                if let Some((xi0, xi1)) = span(&inv, cx, dy, s_band_in) {
                    ia = iceil(xi0).max(xa);
                    ib = ifloor(xi1).min(xb);
                    if ib >= ia {
                        m.add_span(ia as f64 - cx, ib - ia + 1, dy);
                    }
                }
            }
            let segs = if ib >= ia { [(xa, ia - 1), (ib + 1, xb)] } else { [(xa, xb), (1, 0)] };
            for x in segs.into_iter().flat_map(|(a, b)| a..=b) {
                let dx = x as f64 - cx;
                let v = row[x as usize] as f64;
                let bgv = b_at(x as f64, y as f64);
                let cov = pol * (v - bgv) / (pol * (f_at(x as f64, y as f64) - bgv)).max(1e-9);
                let c = match params.method {
                    CentroidMethod::EdgeBand | CentroidMethod::EdgeModel => {
                        // First-order signed distance to the boundary.
                        let gx = inv[(0, 0)] * dx + inv[(0, 1)] * dy;
                        let gy = inv[(1, 0)] * dx + inv[(1, 1)] * dy;
                        let g = 2.0 * (gx * gx + gy * gy).sqrt();
                        if g <= 0.0 {
                            1.0
                        } else {
                            let q = dx * gx + dy * gy;
                            let d = (q - 4.0) / g;
                            let half = 0.5 * (gx.abs() + gy.abs()) * 2.0 / g + extra;
                            if d < -half {
                                1.0
                            } else if d > half {
                                0.0
                            } else {
                                band_sums.add(1.0, dx, dy);
                                if row[x as usize] == 0 || row[x as usize] >= image.max_value {
                                    band_clipped += 1;
                                }
                                cov.clamp(-0.5, 1.5)
                            }
                        }
                    }
                    CentroidMethod::GreyWeighted => {
                        band_sums.add(1.0, dx, dy);
                        cov
                    }
                    CentroidMethod::Binary => {
                        if cov > 0.5 {
                            1.0
                        } else {
                            0.0
                        }
                    }
                };
                if c != 0.0 {
                    m.add(c, dx, dy);
                }
            }
        }
        if !(m.n > 1.0) {
            return None;
        }
        // Clipped edge pixels are censored: harmless where the clipping is
        // the same all round (a uniformly saturated plate), a bias where it
        // varies across the dot (a highlight). Then there is no honest centroid.
        if band_clipped > 0 && (ring_clipped < 0.95 || fg_grad != (0.0, 0.0) || bg[1] != 0.0 || bg[2] != 0.0) {
            return None;
        }
        let mx = m.sx / m.n;
        let my = m.sy / m.n;
        let sxx = m.sxx / m.n - mx * mx + 1.0 / 12.0;
        let syy = m.syy / m.n - my * my + 1.0 / 12.0;
        let sxy = m.sxy / m.n - mx * my;
        let moments = Matrix2::new(sxx, sxy, sxy, syy);
        if !(moments.determinant() > 0.0) || !mx.is_finite() || !my.is_finite() {
            return None;
        }
        let new_center = Point2::new(cx + mx, cy + my);
        if (new_center - init.center).norm() > init_uncertainty_px + 0.5 * a_ax + 1.0 {
            return None;
        }
        // Noise covariance of the centroid: only the measured pixels carry noise.
        let sc2 = sigma2 * corr_area / (contrast * contrast);
        let bn = band_sums.n.max(1.0);
        let bx = band_sums.sx;
        let by = band_sums.sy;
        let cxx = band_sums.sxx - 2.0 * mx * bx + mx * mx * bn;
        let cyy = band_sums.syy - 2.0 * my * by + my * my * bn;
        let cxy = band_sums.sxy - mx * by - my * bx + mx * my * bn;
        let covariance = match params.method {
            CentroidMethod::Binary => Matrix2::identity() * (1.0 / 12.0) * (2.0 * std::f64::consts::PI * b_ax).sqrt() / m.n,
            _ => Matrix2::new(cxx, cxy, cxy, cyy) * (sc2 / (m.n * m.n)),
        };
        let shift = (new_center - ell.center).norm();
        ell = Ellipse { center: new_center, moments };
        result = Some(RefinedDot {
            centroid: new_center,
            covariance,
            moments,
            area: m.n,
            contrast,
            background: b_at(new_center.x, new_center.y),
            noise_sigma: sigma2.sqrt(),
            ring_residual: ring_res,
            edge_extra_px: extra,
            noise_correlation_area: corr_area,
            iterations: it + 1,
        });
        // The edge fit finishes an EdgeModel centre; the centroid needs full convergence.
        let sharp_model = params.method == CentroidMethod::EdgeModel && extra < 0.25;
        let tol = if sharp_model { 2e-2 } else { 1e-5 };
        // With the edge width given (tracking), a sharp dot whose first pass
        // barely moved needs no second: the edge fit takes it from there.
        let settled = if params.edge_extra_px.is_none() { it >= 2 } else { it >= 1 || sharp_model };
        if settled && shift < tol {
            break;
        }
    }
    let mut r = result?;
    if params.method == CentroidMethod::EdgeModel && extra < 0.25 {
        let b_at = |x: f64, y: f64| bg[0] + bg[1] * (x - bg_origin.x) + bg[2] * (y - bg_origin.y);
        let f_at = |x: f64, y: f64| fg + fg_grad.0 * (x - bg_origin.x) + fg_grad.1 * (y - bg_origin.y);
        if let Some((c, cov)) = edge_fit(image, &Ellipse { center: r.centroid, moments: r.moments }, pol, &f_at, &b_at, sigma2 * corr_area) {
            if (c - r.centroid).norm() < 0.5 {
                r.centroid = c;
                r.covariance = cov;
            }
        }
    }
    (r.centroid.x.is_finite() && r.centroid.y.is_finite()).then_some(r)
}

/// Area of the unit pixel on the inside of a straight edge whose signed
/// distance from the pixel centre is `d` (positive outside) along the unit
/// normal with absolute components `a`, `b`; and its derivative in `-d`
/// (the edge length inside the pixel).
#[inline]
pub(crate) fn pixel_coverage(d: f64, a: f64, b: f64) -> (f64, f64) {
    let (a, b) = if a >= b { (a, b) } else { (b, a) };
    let t = -d;
    let outer = 0.5 * (a + b);
    let inner = 0.5 * (a - b);
    let at = t.abs();
    let (f, df) = if at >= outer {
        (if t > 0.0 { 1.0 } else { 0.0 }, 0.0)
    } else if at <= inner {
        (0.5 + t / a, 1.0 / a)
    } else {
        let u = outer - at;
        let tail = u * u / (2.0 * a * b);
        (if t > 0.0 { 1.0 - tail } else { tail }, u / (a * b))
    };
    (f, df)
}

/// Maximum-likelihood centre of a sharp-edged elliptical dot (shape fixed
/// from its moments): Gauss-Newton on the grey levels of its edge pixels.
/// Returns the centre and its covariance (the inverse Fisher information).
fn edge_fit(image: &GrayImage, ell: &Ellipse, pol: f64, f_at: &dyn Fn(f64, f64) -> f64, b_at: &dyn Fn(f64, f64) -> f64, sigma2: f64) -> Option<(Point2<f64>, Matrix2<f64>)> {
    let inv = ell.moments.try_inverse()?;
    let (_, b_ax) = ell.semi_axes();
    let (w, h) = (image.width as i64, image.height as i64);
    let c0 = ell.center;
    let mut c = c0;
    // The pixels the edge can cross while the centre moves by up to
    // MARGIN, with their background and contrast, gathered once in the
    // order the sums need: only pixels the edge crosses (coverage
    // derivative non-zero, within 0.71 px of it) add to the sums, and the
    // fit is rejected beyond a 0.5 px move anyway.
    const MARGIN: f64 = 0.6;
    let reach = 1.3 + MARGIN;
    let s_in = 1.0 - reach / b_ax;
    let s_out = 1.0 + reach / b_ax;
    let hy = 2.0 * s_out * ell.moments[(1, 1)].sqrt() + 1.0;
    let y0 = ifloor(c.y - hy).max(0);
    let y1 = iceil(c.y + hy).min(h - 1);
    // (dx, dy) from c0, background, contrast, grey level.
    let mut px: Vec<[f64; 5]> = Vec::with_capacity(1024);
    for y in y0..=y1 {
        let dy = y as f64 - c0.y;
        let Some((xo0, xo1)) = span(&inv, c0.x, dy, s_out) else { continue };
        let inner = if s_in > 0.0 { span(&inv, c0.x, dy, s_in) } else { None };
        let xa = iceil(xo0).max(0);
        let xb = ifloor(xo1).min(w - 1);
        let (ia, ib) = inner.map(|(i0, i1)| (ifloor(i0) + 1, iceil(i1) - 1)).unwrap_or((1, 0));
        let segs = if ib >= ia { [(xa, ia - 1), (ib + 1, xb)] } else { [(xa, xb), (1, 0)] };
        for x in segs.into_iter().flat_map(|(a, b)| a..=b) {
            let dx = x as f64 - c0.x;
            // First-order distance to the edge (it changes by at most about
            // the centre's move): farther pixels never reach the edge.
            let gx = inv[(0, 0)] * dx + inv[(0, 1)] * dy;
            let gy = inv[(1, 0)] * dx + inv[(1, 1)] * dy;
            // |q - 4| / g > reach, squared: no root or division per pixel.
            let (q4, g2) = (dx * gx + dy * gy - 4.0, 4.0 * (gx * gx + gy * gy));
            const REACH: f64 = 0.7072 + MARGIN + 0.2;
            if g2 > 0.0 && q4 * q4 > REACH * REACH * g2 {
                continue;
            }
            let bgv = b_at(x as f64, y as f64);
            let k = f_at(x as f64, y as f64) - bgv;
            px.push([dx, dy, bgv, k, image.data[(y * w + x) as usize] as f64]);
        }
    }
    let mut info = Matrix2::zeros();
    for _ in 0..4 {
        let (ox, oy) = (c.x - c0.x, c.y - c0.y);
        let mut jtj = Matrix2::zeros();
        let mut jtr = nalgebra::Vector2::zeros();
        for &[dx0, dy0, bgv, k, v] in &px {
            let (dx, dy) = (dx0 - ox, dy0 - oy);
            let gx = inv[(0, 0)] * dx + inv[(0, 1)] * dy;
            let gy = inv[(1, 0)] * dx + inv[(1, 1)] * dy;
            let gn = (gx * gx + gy * gy).sqrt();
            if gn <= 0.0 {
                continue;
            }
            let inv_gn = 1.0 / gn;
            let d = (dx * gx + dy * gy - 4.0) * (0.5 * inv_gn);
            let (nx, ny) = (gx * inv_gn, gy * inv_gn);
            let (f, df) = pixel_coverage(d, nx.abs(), ny.abs());
            if df == 0.0 {
                continue;
            }
            let r = v - (bgv + k * f);
            // d(model)/d(centre): moving the centre by δ moves the edge
            // by n·δ towards the pixel, i.e. t grows by n·δ.
            let j = nalgebra::Vector2::new(nx, ny) * (k * df);
            jtj += j * j.transpose();
            jtr += j * r;
        }
        let _ = pol;
        let step = jtj.try_inverse()? * jtr;
        c += step;
        info = jtj;
        if step.norm() < 1e-3 || (c - c0).norm() > MARGIN {
            break;
        }
    }
    Some((c, info.try_inverse()? * sigma2))
}

/// Calls `f(dx, dy, value)` for every pixel between the Mahalanobis radii
/// `s_in` (0 or less: none) and `s_out` about (cx, cy), rows y0..=y1,
/// clamped to the image.
#[allow(clippy::too_many_arguments)]
fn ring_pixels(data: &[u16], w: i64, inv: &Matrix2<f64>, cx: f64, cy: f64, y0: i64, y1: i64, s_in: f64, s_out: f64, mut f: impl FnMut(f64, f64, u16)) {
    ring_segments(data, w, inv, cx, cy, y0, y1, s_in, s_out, |dy, a, row| {
        for (i, &v) in row.iter().enumerate() {
            f((a + i as i64) as f64 - cx, dy, v);
        }
    });
}

/// The same pixels as [`ring_pixels`], a row segment at a time:
/// `f(dy, first x, pixels)`, segments non-empty, in the same order.
#[allow(clippy::too_many_arguments)]
fn ring_segments(data: &[u16], w: i64, inv: &Matrix2<f64>, cx: f64, cy: f64, y0: i64, y1: i64, s_in: f64, s_out: f64, mut f: impl FnMut(f64, i64, &[u16])) {
    for y in y0..=y1 {
        let dy = y as f64 - cy;
        let Some((xo0, xo1)) = span(inv, cx, dy, s_out) else { continue };
        let xa = iceil(xo0).max(0);
        let xb = ifloor(xo1).min(w - 1);
        let (ia, ib) = match if s_in > 0.0 { span(inv, cx, dy, s_in) } else { None } {
            Some((i0, i1)) if ifloor(i1) >= iceil(i0) => (iceil(i0), ifloor(i1)),
            _ => (xb + 1, xb),
        };
        let row = &data[(y * w) as usize..((y + 1) * w) as usize];
        // Left of the inner span, then right of it (or the whole row when
        // the inner ellipse does not reach this row).
        for (a, b) in [(xa, (ia - 1).min(xb)), ((ib + 1).max(xa), xb)] {
            if a <= b {
                f(dy, a, &row[a as usize..=b as usize]);
            }
            if ia > ib {
                break;
            }
        }
    }
}

/// Sums over the pixels between the Mahalanobis radii `s_in` (0: none)
/// and `s_out` for a least-squares plane, and the count of clipped pixels
/// (0 or full scale) among all of them.
#[derive(Debug, Clone, Copy, Default)]
struct PlaneSums {
    n: f64,
    sx: f64,
    sy: f64,
    sxx: f64,
    sxy: f64,
    syy: f64,
    sv: f64,
    svx: f64,
    svy: f64,
    svv: f64,
    clipped: usize,
    /// Horizontal neighbour pairs, the sum of their differences and of
    /// their squares (the unclipped pass only).
    pairs: f64,
    sd: f64,
    sdd: f64,
}

impl PlaneSums {
    /// The noise's correlation area, pixels (1: white), given the
    /// residual variance `var` of the plane fitted to these pixels.
    /// Neighbour differences cancel the plane (its x slope is their mean,
    /// its y slope cancels within a row): Var(d) = 2 σ² (1 - ρ). For noise
    /// smoothed by a Gaussian, ρ = exp(-1 / 4s²) and the correlation area
    /// is 4π s² = -π / ln ρ; it multiplies the variance of any smooth
    /// weighted sum of the pixels, as a centroid is.
    fn correlation_area(&self, var: f64) -> f64 {
        if !(self.pairs >= 16.0 && var > 0.0) {
            return 1.0;
        }
        let md = self.sd / self.pairs;
        let var_d = (self.sdd / self.pairs - md * md).max(0.0);
        let rho = (1.0 - var_d / (2.0 * var)).min(0.995);
        if rho <= (-std::f64::consts::PI).exp() {
            return 1.0;
        }
        (-std::f64::consts::PI / rho.ln()).max(1.0)
    }

    /// Mean and variance of the grey levels (variance 0 and the sum as the
    /// mean when fewer than 2 pixels).
    fn level(&self) -> (f64, f64) {
        if self.n < 2.0 {
            return (0.0, self.sv);
        }
        let m = self.sv / self.n;
        (((self.svv - self.sv * m) / (self.n - 1.0)).max(0.0), m)
    }
}

/// Σv, Σv·i, Σv², (with LAG) the neighbour products Σ v_i v_(i+1), and the
/// count of clipped pixels of one row segment: exact integers.
#[inline]
fn segment_sums<const LAG: bool>(row: &[u16], max: u16) -> (u64, u64, u64, u64, usize) {
    let (mut s0, mut s1, mut s2, mut lag, mut clipped) = (0u64, 0u64, 0u64, 0u64, 0usize);
    let mut prev = 0u64;
    for (i, &raw) in row.iter().enumerate() {
        let v = raw as u64;
        s0 += v;
        s1 += v * i as u64;
        s2 += v * v;
        if LAG {
            lag += prev * v;
            prev = v;
        }
        clipped += (raw == 0 || raw >= max) as usize;
    }
    (s0, s1, s2, lag, clipped)
}

/// With `clip`, pixels further than it from the given plane are left out
/// of the plane sums (the clipped count covers every pixel); with `pairs`
/// (unclipped only) the neighbour differences are summed too.
#[allow(clippy::too_many_arguments)]
fn plane_sums(data: &[u16], w: i64, inv: &Matrix2<f64>, cx: f64, cy: f64, y0: i64, y1: i64, s_in: f64, s_out: f64, clip: Option<(Vector3<f64>, f64)>, max: u16, pairs: bool) -> PlaneSums {
    let mut s = PlaneSums::default();
    if clip.is_none() {
        // Unclipped, each segment's geometry sums are closed forms and its
        // grey-level sums exact integers: the per-pixel work is three
        // integer sums and a compare (this runs on every dot every frame).
        ring_segments(data, w, inv, cx, cy, y0, y1, s_in, s_out, |dy, a, row| {
            let (s0, s1, s2, lag, clipped) = if pairs { segment_sums::<true>(row, max) } else { segment_sums::<false>(row, max) };
            if pairs {
                let (first, last) = (row[0] as u64, row[row.len() - 1] as u64);
                s.pairs += (row.len() - 1) as f64;
                s.sd += last as f64 - first as f64;
                s.sdd += (2 * s2 - first * first - last * last - 2 * lag) as f64;
            }
            let n = row.len() as f64;
            let ua = a as f64 - cx;
            let sum_dx = n * ua + n * (n - 1.0) / 2.0;
            s.n += n;
            s.sx += sum_dx;
            s.sy += n * dy;
            s.sxx += n * ua * ua + ua * n * (n - 1.0) + (n - 1.0) * n * (2.0 * n - 1.0) / 6.0;
            s.sxy += sum_dx * dy;
            s.syy += n * dy * dy;
            let (s0, s1) = (s0 as f64, s1 as f64);
            s.sv += s0;
            s.svx += s1 + ua * s0;
            s.svy += dy * s0;
            s.svv += s2 as f64;
            s.clipped += clipped;
        });
        return s;
    }
    ring_pixels(data, w, inv, cx, cy, y0, y1, s_in, s_out, |dx, dy, raw| {
        if raw == 0 || raw >= max {
            s.clipped += 1;
        }
        let v = raw as f64;
        if let Some((p, c)) = clip {
            if (v - (p[0] + p[1] * dx + p[2] * dy)).abs() > c {
                return;
            }
        }
        s.n += 1.0;
        s.sx += dx;
        s.sy += dy;
        s.sxx += dx * dx;
        s.sxy += dx * dy;
        s.syy += dy * dy;
        s.sv += v;
        s.svx += v * dx;
        s.svy += v * dy;
        s.svv += v * v;
    });
    s
}

/// Least-squares plane `v = p0 + p1 dx + p2 dy` from its sums, and the
/// residual variance.
fn solve_plane(s: &PlaneSums) -> Option<(Vector3<f64>, f64)> {
    let PlaneSums { n, sx, sy, sxx, sxy, syy, sv, svx, svy, svv, .. } = *s;
    if n < 8.0 {
        return None;
    }
    let ata = Matrix3::new(n, sx, sy, sx, sxx, sxy, sy, sxy, syy);
    let atb = Vector3::new(sv, svx, svy);
    let inv = ata.try_inverse()?;
    let p = inv * atb;
    let sse = (svv - 2.0 * p.dot(&atb) + (p.transpose() * inv.try_inverse().unwrap_or(ata) * p)[0]).max(0.0);
    let var = sse / (n - 3.0).max(1.0);
    // Keep the slope only where it is significant (about 3σ): a fitted
    // slope of pure noise would add its own noise to the centroid.
    let slope = nalgebra::Vector2::new(p[1], p[2]);
    let cov = nalgebra::Matrix2::new(inv[(1, 1)], inv[(1, 2)], inv[(2, 1)], inv[(2, 2)]) * var;
    let significant = cov.try_inverse().map(|ci| (slope.transpose() * ci * slope)[0] > 11.8).unwrap_or(false);
    if !significant {
        return Some((Vector3::new(sv / n, 0.0, 0.0), (svv - sv * sv / n).max(0.0) / (n - 1.0)));
    }
    Some((p, var))
}

/// The plane fit over a ring of pixels, optionally clipped.
#[allow(clippy::too_many_arguments)]
fn ring_fit(data: &[u16], w: i64, inv: &Matrix2<f64>, cx: f64, cy: f64, y0: i64, y1: i64, s_in: f64, s_out: f64, clip: Option<(Vector3<f64>, f64)>) -> Option<(Vector3<f64>, f64)> {
    solve_plane(&plane_sums(data, w, inv, cx, cy, y0, y1, s_in, s_out, clip, u16::MAX, false))
}

/// How far beyond the pixels a sharp edge would cross the dot's edge still
/// shows, px: the first 0.5 px step, inside and outside together, whose mean
/// coverage deficit is below 1 %.
#[allow(clippy::too_many_arguments)]
fn edge_extent(data: &[u16], w: i64, h: i64, inv: &Matrix2<f64>, cx: f64, cy: f64, b_ax: f64, pol: f64, f_at: &impl Fn(f64, f64) -> f64, b_at: &impl Fn(f64, f64) -> f64) -> f64 {
    // A sharp edge settles in the first steps: look there first, over a
    // quarter of the pixels, and further only when it does not.
    edge_extent_bins(data, w, h, inv, cx, cy, b_ax, pol, f_at, b_at, 2)
        .or_else(|| edge_extent_bins(data, w, h, inv, cx, cy, b_ax, pol, f_at, b_at, EXTENT_BINS))
        .unwrap_or(EXTENT_BINS as f64 * EXTENT_STEP)
}

const EXTENT_BINS: usize = 16;
const EXTENT_STEP: f64 = 0.5;

/// [`edge_extent`] over the first `bins` steps; `None` when none passes.
#[allow(clippy::too_many_arguments)]
fn edge_extent_bins(
    data: &[u16],
    w: i64,
    h: i64,
    inv: &Matrix2<f64>,
    cx: f64,
    cy: f64,
    b_ax: f64,
    pol: f64,
    f_at: &impl Fn(f64, f64) -> f64,
    b_at: &impl Fn(f64, f64) -> f64,
    bins: usize,
) -> Option<f64> {
    const BINS: usize = EXTENT_BINS;
    const STEP: f64 = EXTENT_STEP;
    let base = 0.7072;
    let mut sum = [0.0f64; BINS];
    let mut cnt = [0usize; BINS];
    let bins = bins.min(BINS);
    // The region is in Mahalanobis radius and the bins in first-order
    // distance, which differ away from the edge: a partial pass reaches
    // 1.5 px further than its last bin so that every bin it reports is whole.
    let reach = base + STEP * bins as f64 + if bins < BINS { 1.5 } else { 0.0 };
    let s_out = 1.0 + reach / b_ax;
    let s_in = 1.0 - reach / b_ax;
    let hy = 2.0 * s_out * inv.try_inverse().map(|m| m[(1, 1)].sqrt()).unwrap_or(b_ax) + 1.0;
    let y0 = ifloor(cy - hy).max(0);
    let y1 = iceil(cy + hy).min(h - 1);
    for y in y0..=y1 {
        let dy = y as f64 - cy;
        let Some((xo0, xo1)) = span(inv, cx, dy, s_out) else { continue };
        let inner = if s_in > 0.0 { span(inv, cx, dy, s_in) } else { None };
        let xa = iceil(xo0).max(0);
        let xb = ifloor(xo1).min(w - 1);
        let (ia, ib) = inner.map(|(i0, i1)| (ifloor(i0) + 1, iceil(i1) - 1)).unwrap_or((1, 0));
        let segs = if ib >= ia { [(xa, ia - 1), (ib + 1, xb)] } else { [(xa, xb), (1, 0)] };
        for x in segs.into_iter().flat_map(|(a, b)| a..=b) {
            let dx = x as f64 - cx;
            let gx = inv[(0, 0)] * dx + inv[(0, 1)] * dy;
            let gy = inv[(1, 0)] * dx + inv[(1, 1)] * dy;
            let g = 2.0 * (gx * gx + gy * gy).sqrt();
            if g <= 0.0 {
                continue;
            }
            let d = (dx * gx + dy * gy - 4.0) / g;
            let half = (gx.abs() + gy.abs()) / g;
            let q = (d.abs() - half) / STEP;
            if !(q >= 0.0 && q < bins as f64) {
                continue;
            }
            let k = q as usize;
            let bgv = b_at(x as f64, y as f64);
            let c = pol * (data[(y * w + x) as usize] as f64 - bgv) / (pol * (f_at(x as f64, y as f64) - bgv)).max(1e-9);
            sum[k] += if d > 0.0 { c } else { 1.0 - c };
            cnt[k] += 1;
        }
    }
    (0..bins).find(|&k| cnt[k] >= 4 && sum[k] / (cnt[k] as f64) < 0.01).map(|k| k as f64 * STEP)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A dot of radius r at (x0, y0), supersampled 16x16, on a plate.
    fn disc_image(x0: f64, y0: f64, r: f64, plate: f64, dot: f64) -> GrayImage {
        let (w, h) = (64u32, 64u32);
        let mut img = GrayImage::new(w, h, 65535);
        let ss = 16;
        for y in 0..h {
            for x in 0..w {
                let mut cov = 0.0;
                for j in 0..ss {
                    for i in 0..ss {
                        let px = x as f64 - 0.5 + (i as f64 + 0.5) / ss as f64;
                        let py = y as f64 - 0.5 + (j as f64 + 0.5) / ss as f64;
                        if (px - x0).powi(2) + (py - y0).powi(2) <= r * r {
                            cov += 1.0;
                        }
                    }
                }
                cov /= (ss * ss) as f64;
                let v = plate + (dot - plate) * cov;
                img.data[(y * w + x) as usize] = (v * 65535.0).round() as u16;
            }
        }
        img
    }

    #[test]
    fn noiseless_disc_centroid_is_exact_for_every_method() {
        for (x0, y0) in [(31.3, 30.7), (32.05, 31.91), (30.5, 32.5)] {
            let img = disc_image(x0, y0, 9.3, 0.85, 0.1);
            let init = Ellipse { center: Point2::new(x0.round() + 0.8, y0.round() - 0.6), moments: Matrix2::identity() * (9.0f64 * 9.0 / 4.0) };
            for method in [CentroidMethod::EdgeBand, CentroidMethod::GreyWeighted] {
                let p = CentroidParams { method, ..Default::default() };
                let d = refine_dot(&img, &init, Polarity::Dark, 2.0, &p).expect("refined");
                let e = (d.centroid - Point2::new(x0, y0)).norm();
                assert!(e < 2e-3, "{method:?} at ({x0}, {y0}): error {e}");
                assert!((d.area - std::f64::consts::PI * 9.3 * 9.3).abs() < 0.02 * d.area, "{method:?} area {}", d.area);
            }
        }
    }

    #[test]
    fn flat_plate_is_not_a_dot() {
        let img = disc_image(-100.0, -100.0, 5.0, 0.5, 0.5);
        let init = Ellipse { center: Point2::new(32.0, 32.0), moments: Matrix2::identity() * 16.0 };
        assert!(refine_dot(&img, &init, Polarity::Dark, 1.0, &CentroidParams::default()).is_none());
    }
}
