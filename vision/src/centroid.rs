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
//!
//! This file holds the types and [`refine_dot`]'s passes; `ring.rs` the
//! pixels between two ellipses and the level planes fitted over them;
//! `edge.rs` the edge's width and the maximum-likelihood edge fits (sharp
//! and blurred). A dot refused says why ([`DotRefusal`]).

// `!(x > limit)` is deliberate below: a NaN must fail every check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod edge;
mod illumination;
mod ring;

use jointfree_scene::{GrayImage, Polarity};
use nalgebra::{Matrix2, Point2};

use edge::{blur_fit, clipped_edge_fit, edge_extent, edge_fit, EXTENT_BINS, EXTENT_STEP};
pub use edge::FittedPsf;
pub use illumination::{Illumination, PlateFit};
#[cfg(any(test, feature = "test-fixtures"))]
pub(crate) use edge::pixel_coverage;
pub(crate) use ring::prefetch_row;
use ring::{iceil, ifloor, Levels, RingWindow, Sums};

/// How a dot's centroid is computed from its pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CentroidMethod {
    /// [`CentroidMethod::EdgeBand`], then, where the edge is sharp, the
    /// maximum-likelihood position of the dot's edge: each edge pixel's
    /// grey level modelled as the exact area of the pixel on the inside of
    /// the local edge line (default). It reaches the Cramér-Rao bound. On
    /// blurred images, the maximum-likelihood fit of the blurred disc
    /// (`edge.rs`'s `blur_fit`), within 10 % of the bound from 0.5 to
    /// 1.5 px of blur; the edge-band centroid where that fit fails.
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
    /// The point-spread function of a blurred image, when known (the
    /// frame's other dots, the previous frame): the blurred-edge fit then
    /// holds it instead of fitting it. `None`: fitted per dot.
    pub psf: Option<FittedPsf>,
    /// Where a fitted PSF starts (the frame's dot fitted before this one:
    /// the same camera, so the free fit starts near its end). `None`: from
    /// the dot's edge width.
    pub psf_start: Option<FittedPsf>,
    /// Whether a held `psf` is held over many dots and frames (the
    /// tracker's, or one given): its blurred profile is then tabulated
    /// once. Detection clears it for the PSF it fits on a frame itself
    /// (new every frame). A dot's result then depends on this switch and
    /// its image only, never on what was measured before it.
    pub tabulate_psf: bool,
    /// The plate's brightness over the frame, when known (the frame's other
    /// dots): each dot's plate and dot slopes then follow it (see
    /// `illumination.rs`). `None`: each dot's own.
    pub illumination: Option<Illumination>,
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
            psf: None,
            psf_start: None,
            tabulate_psf: true,
            illumination: None,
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
        // The 2x2 symmetric eigenvalues in closed form (nalgebra's general
        // solver was a visible share of detection).
        let m = &self.moments;
        let (mean, half) = (0.5 * (m[(0, 0)] + m[(1, 1)]), 0.5 * (m[(0, 0)] - m[(1, 1)]));
        let r = half.hypot(0.5 * (m[(0, 1)] + m[(1, 0)]));
        let (a, b) = (mean + r, mean - r);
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
    /// The point-spread function the blurred-edge fit found or held
    /// (`None`: the edge was sharp, or the method fits no edge).
    pub psf: Option<FittedPsf>,
    /// The background ring's plane before its slope test (`None`: the ring
    /// was fitted again without the pixels that did not fit it), for the
    /// frame's brightness ([`Illumination::fit`]).
    pub plate: Option<PlateFit>,
    pub iterations: usize,
}

/// The edge-width search's reach, px: a dot whose edge is still spread
/// there is too blurred to measure ([`RefinedDot::edge_extra_px`] equals
/// it) and detection rejects it.
pub const MAX_EDGE_SPREAD_PX: f64 = EXTENT_BINS as f64 * EXTENT_STEP;

/// Why [`refine_dot`] (or detection, for the last two) refused a dot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum DotRefusal {
    /// The ellipse is degenerate: a semi-axis under 0.7 px, one over
    /// 2000 px or not finite, or singular moments.
    BadShape,
    /// Its background ring leaves the image: the dot's pixels are cut.
    CutByBorder,
    /// Too few ring pixels for the plate's plane.
    NoBackground,
    /// Dot-to-plate contrast below [`CentroidParams::min_contrast`].
    LowContrast,
    /// The ring's plane fit is too rough ([`CentroidParams::max_ring_residual`]):
    /// something else lies on the plate there.
    BrokenRing,
    /// No pixel covered by the dot.
    Empty,
    /// Clipped edge pixels where the clipping varies across the dot (a
    /// highlight): their censoring biases any centroid.
    Clipped,
    /// The measured moments are not those of an ellipse.
    BadMoments,
    /// The centroid moved further from the start than its uncertainty allows.
    Wandered,
    /// The centroid came out not finite.
    NonFinite,
    /// Detection: the edge is still spread at [`MAX_EDGE_SPREAD_PX`] (out of
    /// focus), where no centroid model holds.
    Blurred,
    /// Detection: the refined dot's size, aspect or fill is not a dot's.
    Implausible,
}

impl DotRefusal {
    /// Every reason, in declaration order.
    pub const ALL: [DotRefusal; 12] = [
        DotRefusal::BadShape,
        DotRefusal::CutByBorder,
        DotRefusal::NoBackground,
        DotRefusal::LowContrast,
        DotRefusal::BrokenRing,
        DotRefusal::Empty,
        DotRefusal::Clipped,
        DotRefusal::BadMoments,
        DotRefusal::Wandered,
        DotRefusal::NonFinite,
        DotRefusal::Blurred,
        DotRefusal::Implausible,
    ];

    /// A few words for a report.
    pub fn describe(self) -> &'static str {
        match self {
            DotRefusal::BadShape => "degenerate ellipse",
            DotRefusal::CutByBorder => "cut by the image border",
            DotRefusal::NoBackground => "no background ring",
            DotRefusal::LowContrast => "too little contrast",
            DotRefusal::BrokenRing => "background ring broken",
            DotRefusal::Empty => "no pixels covered",
            DotRefusal::Clipped => "clipped edge",
            DotRefusal::BadMoments => "moments not an ellipse's",
            DotRefusal::Wandered => "centroid wandered off",
            DotRefusal::NonFinite => "centroid not finite",
            DotRefusal::Blurred => "too blurred",
            DotRefusal::Implausible => "not dot-shaped",
        }
    }
}

impl std::fmt::Display for DotRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.describe())
    }
}

/// The median of some dots' point-spread functions by their variance
/// (`None` when there are none): the frame's PSF, robust to a stray dot.
/// A whole PSF, not each part's median: the two parts trade along a
/// valley, and the larger σ of one dot with the larger w of another is
/// wider than either. Of an even count, the mean of the middle two in σ²
/// and w (the model is near linear in both).
pub(crate) fn median_psf(psfs: impl Iterator<Item = FittedPsf>) -> Option<FittedPsf> {
    let mut v: Vec<FittedPsf> = psfs.collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.variance().total_cmp(&b.variance()));
    let n = v.len();
    if n % 2 == 1 {
        return Some(v[n / 2]);
    }
    let (a, b) = (v[n / 2 - 1], v[n / 2]);
    if a == b {
        // (A held PSF as it was: its table is keyed by its bits.)
        return Some(a);
    }
    let var = 0.5 * (a.gaussian_sigma * a.gaussian_sigma + b.gaussian_sigma * b.gaussian_sigma);
    Some(FittedPsf { gaussian_sigma: var.sqrt(), grid_weight: 0.5 * (a.grid_weight + b.grid_weight) })
}

/// While dot `k` of a sequence is measured, asks for the next one's pixels
/// (`at(j)`: dot j's start, `None` past the end); at the first, for its
/// own too (nothing was measured before it). The pixels [`refine_dot`]
/// reads: out to the ring's outer edge (the edge band, the gap and the
/// ring, about 11 px past the major semi-axis) and `extra_px` more (the
/// start's uncertainty beyond the default's).
pub(crate) fn prefetch_ahead(image: &GrayImage, k: usize, at: impl Fn(usize) -> Option<Ellipse>, extra_px: f64) {
    let first = if k == 0 { 0 } else { k + 1 };
    for e in (first..=k + 1).filter_map(&at) {
        ring::prefetch_window(&image.data, image.width as usize, (e.center.x, e.center.y), e.semi_axes().0 + 11.0 + extra_px);
    }
}

/// Refines one dot from an initial ellipse known to `init_uncertainty_px`.
/// An error says why the pixels do not give a centroid there (too little
/// contrast, a broken background ring, a dot cut by the image border, ...).
pub fn refine_dot(image: &GrayImage, init: &Ellipse, polarity: Polarity, init_uncertainty_px: f64, params: &CentroidParams) -> Result<RefinedDot, DotRefusal> {
    refine_dot_with(image, init, polarity, init_uncertainty_px, params, true)
}

/// [`refine_dot`]; without `edge_model_fit` an `EdgeModel` dot stops at its
/// edge-band centroid (the caller measures it again, e.g. once the frame's
/// brightness is known, and only that measurement needs the edge fit),
/// after one pass where its edge width is given (the next measurement
/// converges from there).
pub(crate) fn refine_dot_with(image: &GrayImage, init: &Ellipse, polarity: Polarity, init_uncertainty_px: f64, params: &CentroidParams, edge_model_fit: bool) -> Result<RefinedDot, DotRefusal> {
    let pol = match polarity {
        Polarity::Bright => 1.0,
        Polarity::Dark => -1.0,
    };
    let (w, h) = (image.width as i64, image.height as i64);
    let data = &image.data;
    let band_like = matches!(params.method, CentroidMethod::EdgeBand | CentroidMethod::EdgeModel);
    let mut ell = *init;
    let full_scale = image.max_value as f64;
    let mut levels = Levels::unfitted(ell.center);
    let mut result = None;
    // Until the edge profile is measured, a wide band keeps the first passes stable.
    let mut extra = params.edge_extra_px.unwrap_or(2.0);
    let mut refit_ring = false;
    // The last pass's edge band held clipped pixels (its plate clipped all round).
    let mut band_clipped_any = false;
    for it in 0..params.max_iterations.max(2) {
        let (a_ax, b_ax) = Ellipse { center: ell.center, moments: ell.moments }.semi_axes();
        if !(b_ax >= 0.7) || !a_ax.is_finite() || a_ax > 2000.0 {
            return Err(DotRefusal::BadShape);
        }
        let inv = ell.moments.try_inverse().ok_or(DotRefusal::BadShape)? * 1.0;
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
            return Err(DotRefusal::CutByBorder);
        }
        let win = RingWindow { data, width: w, height: h, inv, cx, cy, y0: y0.max(0), y1: y1.min(h - 1) };
        if it == 0 || (it == 1 && init_uncertainty_px > 2.5) || refit_ring {
            refit_ring = false;
            levels = Levels::fit(&win, s_ring_in, s_ring_out, s_fg, image.max_value, params.illumination.as_ref())?;
        }
        let contrast = pol * (levels.dot(cx, cy) - levels.plate(cx, cy));
        if !(contrast > params.min_contrast * full_scale) {
            return Err(DotRefusal::LowContrast);
        }
        if levels.ring_res > params.max_ring_residual * contrast {
            return Err(DotRefusal::BrokenRing);
        }
        if it == 1 && params.edge_extra_px.is_none() && band_like {
            extra = edge_extent(&win, b_ax, pol, &levels);
            // A wide edge (blur) reaches into the ring placed for a sharp one: place it again.
            refit_ring = extra > 1.5;
            continue;
        }
        // Coverage moments, relative to the current centre.
        let s_reg_out = if band_like { s_band_out } else { 1.0 + (band + params.ring_gap_px) / b_ax };
        let region = Region { s_in: s_band_in, s_out: s_reg_out, extra };
        let Coverage { m, band: band_sums, clipped: band_clipped } = coverage(&win, &levels, &region, params.method, pol, image.max_value);
        if !(m.n > 1.0) {
            return Err(DotRefusal::Empty);
        }
        // Clipped edge pixels are censored: where the clipping is the same
        // all round (a uniformly saturated plate) the censored edge fit
        // below models them; where it varies across the dot (a highlight)
        // no centroid is honest.
        if band_clipped > 0 && (levels.ring_clipped < 0.95 || levels.fg_grad != (0.0, 0.0) || levels.bg[1] != 0.0 || levels.bg[2] != 0.0) {
            return Err(DotRefusal::Clipped);
        }
        band_clipped_any = band_clipped > 0;
        let mx = m.sx / m.n;
        let my = m.sy / m.n;
        let sxx = m.sxx / m.n - mx * mx + 1.0 / 12.0;
        let syy = m.syy / m.n - my * my + 1.0 / 12.0;
        let sxy = m.sxy / m.n - mx * my;
        let moments = Matrix2::new(sxx, sxy, sxy, syy);
        if !(moments.determinant() > 0.0) || !mx.is_finite() || !my.is_finite() {
            return Err(DotRefusal::BadMoments);
        }
        let new_center = Point2::new(cx + mx, cy + my);
        if (new_center - init.center).norm() > init_uncertainty_px + 0.5 * a_ax + 1.0 {
            return Err(DotRefusal::Wandered);
        }
        // Noise covariance of the centroid: only the measured pixels carry noise.
        let sc2 = levels.sigma2 * levels.corr_area / (contrast * contrast);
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
            background: levels.plate(new_center.x, new_center.y),
            noise_sigma: levels.sigma2.sqrt(),
            ring_residual: levels.ring_res,
            edge_extra_px: extra,
            noise_correlation_area: levels.corr_area,
            psf: None,
            plate: levels.plate,
            iterations: it + 1,
        });
        // The edge fits finish an EdgeModel centre (sharp or blurred, within
        // a third of a pixel of the start); the centroid alone needs full
        // convergence. A pass leaves about a twentieth of the shift it
        // made (tracking: passes moving 0.01-0.11 px were followed by
        // 0.0003-0.004), which a fit holding the PSF takes in its steps
        // to the same end. A fitted PSF's end depends on its start (the
        // shallow valley between its two parts): that start stays as it was.
        let sharp_model = params.method == CentroidMethod::EdgeModel && extra < 0.25;
        let tol = match params.method {
            CentroidMethod::EdgeModel if params.psf.is_some() && params.edge_extra_px.is_some() && edge_model_fit => 0.15,
            CentroidMethod::EdgeModel => 2e-2,
            _ => 1e-5,
        };
        // With the edge width given (tracking), a sharp dot whose first pass
        // barely moved needs no second: the edge fit takes it from there.
        let settled = if params.edge_extra_px.is_none() { it >= 2 } else { it >= 1 || sharp_model };
        if settled && shift < tol {
            break;
        }
        // A dot to be measured again (`edge_model_fit` false) needs a
        // start and its ring's plate only: its next measurement converges.
        if !edge_model_fit && params.edge_extra_px.is_some() {
            break;
        }
    }
    // (The first pass always measures the dot or refuses it.)
    let mut r = result.ok_or(DotRefusal::NonFinite)?;
    if !edge_model_fit {
        // (The edge-band centroid, as measured.)
    } else if params.method == CentroidMethod::EdgeModel && extra < 0.25 && band_clipped_any {
        // Clipped all round (checked above): the censored fit.
        if let Some((c, cov)) = clipped_edge_fit(image, &Ellipse { center: r.centroid, moments: r.moments }, &levels) {
            if (c - r.centroid).norm() < 0.5 {
                r.centroid = c;
                r.covariance = cov;
            }
        }
    } else if params.method == CentroidMethod::EdgeModel && extra < 0.25 {
        if let Some((c, cov)) = edge_fit(image, &Ellipse { center: r.centroid, moments: r.moments }, &levels, levels.sigma2 * levels.corr_area) {
            if (c - r.centroid).norm() < 0.5 {
                r.centroid = c;
                r.covariance = cov;
            }
        }
    } else if params.method == CentroidMethod::EdgeModel {
        // The edge band reaches 1 % of the step at about 2.33 σ_eff beyond a
        // sharp edge's half-pixel: the PSF's σ to start from.
        let sigma_eff = (extra + 0.85) / 2.33;
        let guess = (sigma_eff * sigma_eff - 1.0 / 12.0).max(0.04).sqrt();
        if let Some(fit) = blur_fit(image, &Ellipse { center: r.centroid, moments: r.moments }, &levels, guess, params.psf, params.psf_start, params.tabulate_psf) {
            let c = fit.covariance;
            let positive = c.iter().all(|v| v.is_finite()) && c[(0, 0)] > 0.0 && c.determinant() > 0.0;
            if (fit.center - r.centroid).norm() < 0.5 && positive && fit.moments.determinant() > 0.0 {
                r.centroid = fit.center;
                r.covariance = fit.covariance * levels.corr_area;
                r.psf = Some(fit.psf);
                r.moments = fit.moments;
            }
        }
    }
    if !(r.centroid.x.is_finite() && r.centroid.y.is_finite()) {
        return Err(DotRefusal::NonFinite);
    }
    Ok(r)
}

/// Where one pass measures a dot: pixels within the Mahalanobis radius
/// `s_in` count wholly inside (edge-band methods; 0 or less: none), those
/// out to `s_out` are measured; `extra` widens the edge band beyond the
/// pixels a sharp edge crosses, px.
#[derive(Debug, Clone, Copy)]
struct Region {
    s_in: f64,
    s_out: f64,
    extra: f64,
}

/// One pass's coverage moments about the window's centre (`m`), the
/// moments of the pixels measured (`band`: they carry the noise) and how
/// many of those are clipped.
struct Coverage {
    m: Sums,
    band: Sums,
    clipped: usize,
}

/// The coverage of each pixel of `region` from its grey level between
/// the plate's and the dot's (`method` says how), summed.
fn coverage(win: &RingWindow<'_>, levels: &Levels, region: &Region, method: CentroidMethod, pol: f64, max_value: u16) -> Coverage {
    let band_like = matches!(method, CentroidMethod::EdgeBand | CentroidMethod::EdgeModel);
    let Region { s_in: s_band_in, s_out: s_reg_out, extra } = *region;
    let (w, cx, cy, inv) = (win.width, win.cx, win.cy, win.inv);
    let mut m = Sums::zero();
    let mut band_sums = Sums::zero();
    let mut band_clipped = 0usize;
    // One segment's (coverage estimate, 2|∇s|, distance, band half-width) a pixel.
    let mut scratch: Vec<[f64; 4]> = Vec::new();
    for y in win.y0..=win.y1 {
        let dy = y as f64 - cy;
        let Some((xo0, xo1)) = win.span(dy, s_reg_out) else { continue };
        let xa = iceil(xo0).max(0);
        let xb = ifloor(xo1).min(w - 1);
        let row = win.row(y);
        let (mut ia, mut ib) = (1i64, 0i64);
        if band_like && s_band_in > 0.0 {
            if let Some((xi0, xi1)) = win.span(dy, s_band_in) {
                ia = iceil(xi0).max(xa);
                ib = ifloor(xi1).min(xb);
                if ib >= ia {
                    m.add_span(ia as f64 - cx, ib - ia + 1, dy);
                }
            }
        }
        let segs = if ib >= ia { [(xa, ia - 1), (ib + 1, xb)] } else { [(xa, xb), (1, 0)] };
        if band_like {
            // Each segment's coverage estimates and edge distances first, in
            // a loop the compiler vectorises (a square root and three
            // divisions a pixel, most of a pass one pixel after another),
            // then the classification and the sums, in the order they were.
            let yf = y as f64;
            for (a, b) in segs {
                if b < a {
                    continue;
                }
                let seg = ring::segment_scratch(&mut scratch, a, b);
                let (xs, vals) = (a as i32.., &row[a as usize..=b as usize]);
                for ((out, x), &raw) in seg.iter_mut().zip(xs).zip(vals) {
                    let xf = x as f64;
                    let dx = xf - cx;
                    // First-order signed distance to the boundary.
                    let (gx, gy, g) = ring::edge_gradient(&inv, dx, dy);
                    let q = dx * gx + dy * gy;
                    *out = [levels.coverage(raw as f64, xf, yf, pol), g, (q - 4.0) / g, 0.5 * (gx.abs() + gy.abs()) * 2.0 / g + extra];
                }
                for (x, &[cov, g, d, half]) in (a..=b).zip(seg.iter()) {
                    let dx = x as f64 - cx;
                    // (g = 0: the centre pixel, wholly inside.)
                    let c = if g <= 0.0 || d < -half {
                        1.0
                    } else if d > half {
                        0.0
                    } else {
                        band_sums.add(1.0, dx, dy);
                        if row[x as usize] == 0 || row[x as usize] >= max_value {
                            band_clipped += 1;
                        }
                        cov.clamp(-0.5, 1.5)
                    };
                    if c != 0.0 {
                        m.add(c, dx, dy);
                    }
                }
            }
            continue;
        }
        // The other methods (the edge-band ones are measured above).
        for x in segs.into_iter().flat_map(|(a, b)| a..=b) {
            let dx = x as f64 - cx;
            let cov = levels.coverage(row[x as usize] as f64, x as f64, y as f64, pol);
            let c = if method == CentroidMethod::Binary {
                if cov > 0.5 {
                    1.0
                } else {
                    0.0
                }
            } else {
                band_sums.add(1.0, dx, dy);
                cov
            };
            if c != 0.0 {
                m.add(c, dx, dy);
            }
        }
    }
    Coverage { m, band: band_sums, clipped: band_clipped }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_frame_psf_is_one_dot_s_whole_psf_not_a_mix_of_parts() {
        let p = |s: f64, w: f64| FittedPsf { gaussian_sigma: s, grid_weight: w };
        // Variances 0.25 + 0.1, 0.36 + 0.3, 0.49 + 0.2: the middle one is
        // the second; the parts' medians (σ 0.6, w 0.1) are no dot's PSF.
        assert_eq!(median_psf([p(0.5, 0.05), p(0.6, 0.15), p(0.7, 0.1)].into_iter()), Some(p(0.6, 0.15)));
        // Of two, the mean in σ² and w.
        let Some(m) = median_psf([p(0.6, 0.1), p(0.8, 0.0)].into_iter()) else { panic!("two PSFs give one") };
        assert!((m.gaussian_sigma * m.gaussian_sigma - 0.5).abs() < 1e-15 && (m.grid_weight - 0.05).abs() < 1e-15, "{m:?}");
        // A PSF held by every dot stays its bits, of an even count too.
        let held = p(0.713, 0.0421);
        assert_eq!(median_psf(std::iter::repeat_n(held, 8)), Some(held));
        assert_eq!(median_psf(std::iter::empty()), None);
    }

    /// The coverage (row-major, w x h) of a disc of radius r at (x0, y0),
    /// each pixel sampled ss x ss.
    fn disc_coverage(w: usize, h: usize, ss: usize, x0: f64, y0: f64, r: f64) -> Vec<f64> {
        let mut out = vec![0.0; w * h];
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
                out[y * w + x] = cov / (ss * ss) as f64;
            }
        }
        out
    }

    /// A dot of radius r at (x0, y0), supersampled 16x16, on a plate.
    fn disc_image(x0: f64, y0: f64, r: f64, plate: f64, dot: f64) -> GrayImage {
        let mut img = GrayImage::new(64, 64, 65535);
        for (o, cov) in img.data.iter_mut().zip(disc_coverage(64, 64, 16, x0, y0, r)) {
            *o = ((plate + (dot - plate) * cov) * 65535.0).round() as u16;
        }
        img
    }

    /// Mutation: pixel centres half a pixel off (`x + 0.5 − cx` in `coverage`)
    /// puts the edge-band centroid 0.041 px off at (31.3, 30.7): fails 2e-3.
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

    /// Noise under half a grey level rounds a flat plate to one value, so
    /// the plate shows almost none, while an edge pixel's level lies
    /// anywhere between two and its rounding error is uniform (1/12
    /// level²): the covariance must carry it. A dot 13 levels darker than
    /// a plate of 20 (8-bit), blurred 0.7 px, with 0.1 level of noise, at
    /// 48 sub-pixel positions: the mean of e' C⁻¹ e is 2 for an honest
    /// covariance, ± 0.29 for 48 draws (measured 1.56-2.55 over 6 noise
    /// seeds, 2.28 at this one); asserted within 4 of those σ. Mutation:
    /// no floor (`QUANTISATION_VAR` 1e-6 in `Levels::fit`): 1.3e5-1.9e5
    /// (the plate rounds to one level and shows no noise): fails. Each
    /// image widened to 16 bits (levels times 257, full scale 65535) and
    /// shifted 4 bits up (times 16, full scale 4080) must give the same
    /// centroid and covariance: their levels step by 257 and 16 (`level_step`).
    /// Mutation: the floor at 1/12 of a level whatever the step (`step`
    /// 1 in `Levels::fit`): the widened copy's centroid moves 3e-4 px (its
    /// plate, rounded to one level, weighs as if it had no noise): fails.
    #[test]
    fn noise_under_half_a_level_is_floored_at_the_rounding_s() {
        let (w, h) = (48usize, 48usize);
        let (ss, r) = (8usize, 8.3);
        let mut g = crate::synthetic::Gaussian::new(12);
        let mut chi2 = Vec::new();
        // The widened copies' e' C⁻¹ e (times 257, times 16).
        let mut chi2_wide = [Vec::new(), Vec::new()];
        for k in 0..48 {
            let (x0, y0) = (23.0 + (k % 7) as f64 * 0.137, 24.0 + (k / 7) as f64 * 0.141);
            let cov = crate::synthetic::blur_on_grid(disc_coverage(w, h, ss, x0, y0, r), w, h, 0.7);
            let mut img = GrayImage::new(w as u32, h as u32, 255);
            for (o, c) in img.data.iter_mut().zip(&cov) {
                *o = (20.0 - 13.0 * c + 0.1 * g.sample()).round() as u16;
            }
            let init = Ellipse { center: Point2::new(x0.round() + 0.6, y0.round() - 0.4), moments: Matrix2::identity() * (r * r / 4.0) };
            let d = refine_dot(&img, &init, Polarity::Dark, 2.0, &CentroidParams::default()).expect("refined");
            let e = d.centroid - Point2::new(x0, y0);
            chi2.push((e.transpose() * d.covariance.try_inverse().expect("a covariance") * e)[0]);
            for (j, (factor, max)) in [(257u16, 65535u16), (16, 255 * 16)].into_iter().enumerate() {
                let mut wide = img.clone();
                wide.max_value = max;
                wide.data.iter_mut().for_each(|v| *v *= factor);
                let dw = refine_dot(&wide, &init, Polarity::Dark, 2.0, &CentroidParams::default()).expect("refined");
                let ew = dw.centroid - Point2::new(x0, y0);
                chi2_wide[j].push((ew.transpose() * dw.covariance.try_inverse().expect("a covariance") * ew)[0]);
                assert!((dw.centroid - d.centroid).norm() < 1e-6, "times {factor}: centroid {} against the 8-bit image's {}", dw.centroid, d.centroid);
            }
        }
        let mean = chi2.iter().sum::<f64>() / chi2.len() as f64;
        assert!((0.85..3.15).contains(&mean), "mean e' C⁻¹ e {mean:.2}, 2 ± 0.29 for an honest covariance");
        for (wide, factor) in chi2_wide.iter().zip([257, 16]) {
            let m = wide.iter().sum::<f64>() / wide.len() as f64;
            assert!((m - mean).abs() < 1e-3 * mean, "times {factor}: mean e' C⁻¹ e {m:.4} against the 8-bit images' {mean:.4}");
        }
    }

    /// Mutation: the least contrast not scaled to full scale (`min_contrast`
    /// alone in `refine_dot`) measures the 0.02 dot: fails. (The flat plate
    /// alone, `is_err`, passed it.)
    #[test]
    fn flat_plate_is_not_a_dot() {
        let img = disc_image(-100.0, -100.0, 5.0, 0.5, 0.5);
        let init = Ellipse { center: Point2::new(32.0, 32.0), moments: Matrix2::identity() * 16.0 };
        assert_eq!(refine_dot(&img, &init, Polarity::Dark, 1.0, &CentroidParams::default()).map(|d| d.centroid), Err(DotRefusal::LowContrast));
        // A dot of half the least contrast (0.02 of full scale) is refused
        // too; one of twice it is measured.
        let init = Ellipse { center: Point2::new(32.4, 31.7), moments: Matrix2::identity() * (9.0f64 * 9.0 / 4.0) };
        let faint = disc_image(32.3, 31.8, 9.3, 0.5, 0.48);
        assert_eq!(refine_dot(&faint, &init, Polarity::Dark, 2.0, &CentroidParams::default()).map(|d| d.centroid), Err(DotRefusal::LowContrast));
        let seen = disc_image(32.3, 31.8, 9.3, 0.5, 0.42);
        assert!(refine_dot(&seen, &init, Polarity::Dark, 2.0, &CentroidParams::default()).is_ok());
    }
}

