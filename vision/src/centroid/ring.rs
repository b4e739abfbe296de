//! The ring window: the pixels between two ellipses about a dot (its
//! background ring, its interior, its edge band), and the grey-level planes
//! fitted over them (the plate's, the dot's) with the noise they show.

// `!(x > limit)` is deliberate below: a NaN must fail every check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::{Matrix2, Matrix3, Point2, Vector3};

use super::illumination::{Illumination, PlateFit};
use super::DotRefusal;

/// `x.floor() as i64` without the libm call the baseline x86-64 target
/// makes for `floor` (these run for every row of every pass).
#[inline]
pub(super) fn ifloor(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) > x {
        i.saturating_sub(1)
    } else {
        i
    }
}

/// `x.ceil() as i64`, as [`ifloor`].
#[inline]
pub(super) fn iceil(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) < x {
        i.saturating_add(1)
    } else {
        i
    }
}

/// Asks the memory system for the image's pixels within `half` px of
/// `centre` (both axes), to be read soon: a camera frame is not in the
/// cache when it arrives, and a dot's first pass (its ring) otherwise
/// waits for its rows one by one (most of that pass's time in tracking).
/// Called for the next dot while this one is measured. A hint: it reads
/// nothing and changes nothing. At most [`PREFETCH_HALF_MAX`] px: a
/// candidate with huge moments (the passes accept semi-axes to 2000 px)
/// would otherwise ask for most of the frame.
pub(crate) fn prefetch_window(data: &[u16], width: usize, centre: (f64, f64), half: f64) {
    let height = data.len() / width.max(1);
    if width == 0 || height == 0 || !(centre.0.is_finite() && centre.1.is_finite() && half.is_finite()) {
        return;
    }
    let half = half.min(PREFETCH_HALF_MAX);
    let clampi = |v: f64, hi: usize| (v.max(0.0) as usize).min(hi - 1);
    let (x0, x1) = (clampi(centre.0 - half, width), clampi(centre.0 + half, width));
    let (y0, y1) = (clampi(centre.1 - half, height), clampi(centre.1 + half, height));
    // 32 pixels of u16 to a 64-byte line.
    for y in y0..=y1 {
        let row = &data[y * width..(y + 1) * width];
        for x in (x0..=x1).step_by(32).chain(std::iter::once(x1)) {
            prefetch(&row[x]);
        }
    }
}

/// Asks for a row's cache lines ahead of its reading (the coarse pass of
/// detection reads one row in `d`, whose starts the hardware's stream
/// prefetcher does not foresee). A hint, as [`prefetch_window`].
pub(crate) fn prefetch_row(row: &[u16]) {
    for p in row.iter().step_by(32) {
        prefetch(p);
    }
}

/// [`prefetch_window`]'s largest half-width, px: a 257 px square of u16 is
/// 130 kB, of the order of a core's L2 cache; a larger request evicts
/// what it fetched (a dot's window is 20-30 px at the default scenario).
const PREFETCH_HALF_MAX: f64 = 128.0;

#[inline(always)]
// The workspace denies unsafe code; this one intrinsic has no safe form
// (std::arch takes a raw pointer) and no effect but on timing.
#[allow(unsafe_code)]
fn prefetch(p: &u16) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch never faults and reads nothing into the program;
    // the address is a live element of the image anyway.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>((p as *const u16).cast::<i8>());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// The Mahalanobis form's gradient halves (gx, gy) = M⁻¹ (dx, dy) and
/// 2 |(gx, gy)|: the first-order distance to the boundary divides by it.
#[inline]
pub(super) fn edge_gradient(inv: &Matrix2<f64>, dx: f64, dy: f64) -> (f64, f64, f64) {
    let gx = inv[(0, 0)] * dx + inv[(0, 1)] * dy;
    let gy = inv[(1, 0)] * dx + inv[(1, 1)] * dy;
    (gx, gy, 2.0 * (gx * gx + gy * gy).sqrt())
}

/// A row segment's scratch, one entry a pixel of a..=b, grown as needed
/// (the per-pixel loops that the compiler vectorises write it first).
pub(super) fn segment_scratch(buf: &mut Vec<[f64; 4]>, a: i64, b: i64) -> &mut [[f64; 4]] {
    let n = (b - a + 1).max(0) as usize;
    if buf.len() < n {
        buf.resize(n, [0.0; 4]);
    }
    &mut buf[..n]
}

/// Integer x range of a row where the Mahalanobis radius (relative to the
/// boundary) is at most `s`.
#[inline]
pub(super) fn span(inv: &Matrix2<f64>, cx: f64, dy: f64, s: f64) -> Option<(f64, f64)> {
    let (a, b, c) = (inv[(0, 0)], inv[(0, 1)], inv[(1, 1)]);
    let k = 4.0 * s * s;
    let disc = b * b * dy * dy - a * (c * dy * dy - k);
    if disc < 0.0 || a <= 0.0 {
        return None;
    }
    let r = disc.sqrt();
    Some((cx + (-b * dy - r) / a, cx + (-b * dy + r) / a))
}

/// Where one dot's passes read the image: the image's pixels, the dot's
/// current ellipse (centre and inverse second moments; a Mahalanobis
/// radius `s` below is relative to its boundary, 1 on it) and the rows
/// the window covers. Every pass over a ring, a band or the interior of
/// the dot takes its pixels from here.
#[derive(Debug, Clone, Copy)]
pub(super) struct RingWindow<'a> {
    pub data: &'a [u16],
    pub width: i64,
    pub height: i64,
    pub inv: Matrix2<f64>,
    pub cx: f64,
    pub cy: f64,
    /// Rows y0..=y1, inside the image.
    pub y0: i64,
    pub y1: i64,
}

impl RingWindow<'_> {
    /// The x range of the row `dy` below the centre where the radius is at most `s`.
    #[inline]
    pub fn span(&self, dy: f64, s: f64) -> Option<(f64, f64)> {
        span(&self.inv, self.cx, dy, s)
    }

    /// Row `y` of the image.
    #[inline]
    pub fn row(&self, y: i64) -> &[u16] {
        &self.data[(y * self.width) as usize..((y + 1) * self.width) as usize]
    }

    /// Calls `f(dx, dy, value)` for every pixel between the radii `s_in`
    /// (0 or less: none) and `s_out`, clamped to the image.
    pub fn pixels(&self, s_in: f64, s_out: f64, mut f: impl FnMut(f64, f64, u16)) {
        let cx = self.cx;
        self.segments(s_in, s_out, |dy, a, row| {
            for (i, &v) in row.iter().enumerate() {
                f((a + i as i64) as f64 - cx, dy, v);
            }
        });
    }

    /// The same pixels as [`RingWindow::pixels`], a row segment at a time:
    /// `f(dy, first x, pixels)`, segments non-empty, in the same order.
    pub fn segments(&self, s_in: f64, s_out: f64, mut f: impl FnMut(f64, i64, &[u16])) {
        let w = self.width;
        for y in self.y0..=self.y1 {
            let dy = y as f64 - self.cy;
            let Some((xo0, xo1)) = self.span(dy, s_out) else { continue };
            let xa = iceil(xo0).max(0);
            let xb = ifloor(xo1).min(w - 1);
            let (ia, ib) = match if s_in > 0.0 { self.span(dy, s_in) } else { None } {
                Some((i0, i1)) if ifloor(i1) >= iceil(i0) => (iceil(i0), ifloor(i1)),
                _ => (xb + 1, xb),
            };
            let row = self.row(y);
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

    /// The plane sums of the pixels between the radii `s_in` (0: none) and
    /// `s_out`. With `clip`, pixels further than it from the given plane are
    /// left out of the plane sums (the clipped count, of pixels at 0 or
    /// `max`, covers every pixel); with `pairs` (unclipped only) the
    /// neighbour differences are summed too.
    pub fn plane_sums(&self, s_in: f64, s_out: f64, clip: Option<(Vector3<f64>, f64)>, max: u16, pairs: bool) -> PlaneSums {
        let mut s = PlaneSums::default();
        if clip.is_none() {
            // Unclipped, each segment's geometry sums are closed forms and its
            // grey-level sums exact integers: the per-pixel work is three
            // integer sums and a compare (this runs on every dot every frame).
            self.segments(s_in, s_out, |dy, a, row| {
                let (s0, s1, s2, lag, clipped) = if pairs { segment_sums::<true>(row, max) } else { segment_sums::<false>(row, max) };
                if pairs {
                    let (first, last) = (row[0] as u64, row[row.len() - 1] as u64);
                    s.pairs += (row.len() - 1) as f64;
                    s.sd += last as f64 - first as f64;
                    s.sdd += (2 * s2 - first * first - last * last - 2 * lag) as f64;
                }
                let ua = a as f64 - self.cx;
                s.geo.add_span(ua, row.len() as i64, dy);
                let (s0, s1) = (s0 as f64, s1 as f64);
                s.sv += s0;
                s.svx += s1 + ua * s0;
                s.svy += dy * s0;
                s.svv += s2 as f64;
                s.clipped += clipped;
            });
            return s;
        }
        self.pixels(s_in, s_out, |dx, dy, raw| {
            if raw == 0 || raw >= max {
                s.clipped += 1;
            }
            let v = raw as f64;
            if let Some((p, c)) = clip {
                if (v - (p[0] + p[1] * dx + p[2] * dy)).abs() > c {
                    return;
                }
            }
            s.geo.add(1.0, dx, dy);
            s.sv += v;
            s.svx += v * dx;
            s.svy += v * dy;
            s.svv += v * v;
        });
        s
    }

    /// The step between the grey levels of the pixels within the radius
    /// `s_out`: the greatest common divisor of their differences (1 for
    /// almost any camera image, where it is found within a few pixels; 257
    /// for an 8-bit image widened to 16 bits, 16 for 12-bit levels in a
    /// 16-bit word's high bits). 1 when they are all one level.
    pub fn level_step(&self, s_out: f64) -> u32 {
        let (w, mut first, mut g) = (self.width, None, 0u32);
        for y in self.y0..=self.y1 {
            let Some((xo0, xo1)) = self.span(y as f64 - self.cy, s_out) else { continue };
            let (xa, xb) = (iceil(xo0).max(0), ifloor(xo1).min(w - 1));
            if xb < xa {
                continue;
            }
            for &v in &self.row(y)[xa as usize..=xb as usize] {
                let base = *first.get_or_insert(v);
                g = gcd(g, (v as i32 - base as i32).unsigned_abs());
                if g == 1 {
                    return 1;
                }
            }
        }
        g.max(1)
    }

    /// The plane fit over the pixels between the radii, optionally clipped.
    pub fn plane_fit(&self, s_in: f64, s_out: f64, clip: Option<(Vector3<f64>, f64)>) -> Option<(Vector3<f64>, f64)> {
        solve_plane(&self.plane_sums(s_in, s_out, clip, u16::MAX, false))
    }
}

/// Weighted moment sums of pixel offsets (dx, dy): the geometry of a set
/// of pixels, or of a coverage.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Sums {
    pub n: f64,
    pub sx: f64,
    pub sy: f64,
    pub sxx: f64,
    pub sxy: f64,
    pub syy: f64,
}

impl Sums {
    pub fn zero() -> Self {
        Self { n: 0.0, sx: 0.0, sy: 0.0, sxx: 0.0, sxy: 0.0, syy: 0.0 }
    }
    #[inline]
    pub fn add(&mut self, w: f64, dx: f64, dy: f64) {
        self.n += w;
        self.sx += w * dx;
        self.sy += w * dy;
        self.sxx += w * dx * dx;
        self.sxy += w * dx * dy;
        self.syy += w * dy * dy;
    }
    /// Adds the unit-weight pixels x = a..=b of a row (dx relative, dy fixed).
    pub fn add_span(&mut self, ua: f64, count: i64, dy: f64) {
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

/// Sums over the pixels between the Mahalanobis radii `s_in` (0: none)
/// and `s_out` for a least-squares plane, and the count of clipped pixels
/// (0 or full scale) among all of them.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct PlaneSums {
    geo: Sums,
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
    pub(super) fn correlation_area(&self, var: f64) -> f64 {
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
    pub(super) fn level(&self) -> (f64, f64) {
        let n = self.geo.n;
        if n < 2.0 {
            return (0.0, self.sv);
        }
        let m = self.sv / n;
        (((self.svv - self.sv * m) / (n - 1.0)).max(0.0), m)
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

/// The greatest common divisor (gcd(a, 0) = a).
fn gcd(mut a: u32, mut b: u32) -> u32 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

/// Least-squares plane `v = p0 + p1 dx + p2 dy` from its sums, with no
/// test of its slope: the plane, the inverse of its normal matrix and the
/// residual variance.
pub(super) fn fit_plane(s: &PlaneSums) -> Option<(Vector3<f64>, Matrix3<f64>, f64)> {
    let PlaneSums { geo: Sums { n, sx, sy, sxx, sxy, syy }, sv, svx, svy, svv, .. } = *s;
    if n < 8.0 {
        return None;
    }
    let ata = Matrix3::new(n, sx, sy, sx, sxx, sxy, sy, sxy, syy);
    let atb = Vector3::new(sv, svx, svy);
    let inv = ata.try_inverse()?;
    let p = inv * atb;
    let sse = (svv - 2.0 * p.dot(&atb) + (p.transpose() * inv.try_inverse().unwrap_or(ata) * p)[0]).max(0.0);
    Some((p, inv, sse / (n - 3.0).max(1.0)))
}

/// Least-squares plane `v = p0 + p1 dx + p2 dy` from its sums, and the
/// residual variance.
pub(super) fn solve_plane(s: &PlaneSums) -> Option<(Vector3<f64>, f64)> {
    let PlaneSums { geo: Sums { n, .. }, sv, svv, .. } = *s;
    let (p, inv, var) = fit_plane(s)?;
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

/// The variance of rounding to whole grey levels, levels², for an image
/// whose levels step by one (times the step's square otherwise: see
/// [`RingWindow::level_step`]).
pub(super) const QUANTISATION_VAR: f64 = 1.0 / 12.0;

/// The grey levels about one dot: the plate's and the dot's, each a plane
/// about `origin` (the dot may vary across it: a highlight, vignetting),
/// and the noise measured with them.
#[derive(Debug, Clone, Copy)]
pub(super) struct Levels {
    /// The plate: `bg0 + bg1 dx + bg2 dy` about `origin`.
    pub bg: Vector3<f64>,
    pub origin: Point2<f64>,
    /// The dot: `fg + fg_grad · (dx, dy)` about `origin`.
    pub fg: f64,
    pub fg_grad: (f64, f64),
    /// Per-pixel noise variance of the edge pixels, grey levels².
    pub sigma2: f64,
    /// Per-pixel noise variance on the plate and on the dot, grey levels²
    /// (they differ with shot noise).
    pub var_plate: f64,
    pub var_dot: f64,
    /// The noise's correlation area, pixels (1: white).
    pub corr_area: f64,
    /// RMS residual of the plate plane over the ring, grey levels.
    pub ring_res: f64,
    /// Fraction of the ring's pixels clipped (0 or full scale).
    pub ring_clipped: f64,
    /// The ring's plane before the slope test, for the frame's brightness
    /// (`None` where the ring was fitted again clipped: something lies on it).
    pub plate: Option<PlateFit>,
}

impl Levels {
    /// Before any fit (every pass fits them before reading them).
    pub fn unfitted(origin: Point2<f64>) -> Self {
        Self { bg: Vector3::zeros(), origin, fg: 0.0, fg_grad: (0.0, 0.0), sigma2: 0.0, var_plate: 0.0, var_dot: 0.0, corr_area: 1.0, ring_res: 0.0, ring_clipped: 0.0, plate: None }
    }

    /// The plate's level at (x, y).
    #[inline]
    pub fn plate(&self, x: f64, y: f64) -> f64 {
        self.bg[0] + self.bg[1] * (x - self.origin.x) + self.bg[2] * (y - self.origin.y)
    }

    /// The dot's level at (x, y).
    #[inline]
    pub fn dot(&self, x: f64, y: f64) -> f64 {
        self.fg + self.fg_grad.0 * (x - self.origin.x) + self.fg_grad.1 * (y - self.origin.y)
    }

    /// Grey level `v` at (x, y) as a coverage: 0 on the plate, 1 on the dot
    /// (`pol` the dot's sign against the plate).
    #[inline]
    pub fn coverage(&self, v: f64, x: f64, y: f64, pol: f64) -> f64 {
        let bgv = self.plate(x, y);
        pol * (v - bgv) / (pol * (self.dot(x, y) - bgv)).max(1e-9)
    }

    /// Fits the plate plane to the ring between the radii `s_ring_in` and
    /// `s_ring_out` (a second pass, clipped, when the ring is noisier than
    /// the dot: something else intrudes) and the dot's plane to its
    /// interior within `s_fg`, about the window's centre. `NoBackground`
    /// when the ring holds too few pixels for a plane. With the frame's
    /// brightness (`illum`), the plate's slope is its relative slope times
    /// the ring's level, and the dot's, unless its interior shows one of
    /// its own, the same relative slope times the dot's level (see
    /// `illumination.rs`).
    pub fn fit(win: &RingWindow<'_>, s_ring_in: f64, s_ring_out: f64, s_fg: f64, max_value: u16, illum: Option<&Illumination>) -> Result<Self, DotRefusal> {
        let ring = win.plane_sums(s_ring_in, s_ring_out, None, max_value, true);
        let (plane0, res0) = solve_plane(&ring).ok_or(DotRefusal::NoBackground)?;
        let ring_clipped = ring.clipped as f64 / ring.geo.n.max(1.0);
        let corr_area = ring.correlation_area(res0);
        let mut plate = fit_plane(&ring).map(|(p, inv, var)| {
            let g = &ring.geo;
            PlateFit { origin: Point2::new(win.cx, win.cy), plane: p, covariance: inv * (var * corr_area), moments: Vector3::new(g.sxx / g.n, g.sxy / g.n, g.syy / g.n), dot: None }
        });
        let (mut plane, mut res2) = (plane0, res0);
        // One pass over the interior gives its level and spread and its plane.
        let interior = win.plane_sums(0.0, if s_fg > 0.3 { s_fg } else { 0.3 }, None, max_value, false);
        let (vf, mf) = interior.level();
        // The levels' step (1 but for widened images: see the floor below),
        // which scales every level the fit compares.
        let step = win.level_step(s_ring_out) as f64;
        let vf_min = 0.25 * step * step;
        if res0 > 2.5 * vf.max(vf_min) {
            let clip = 3.5 * vf.max(vf_min).sqrt();
            if let Some((p1, r1)) = win.plane_fit(s_ring_in, s_ring_out, Some((plane0, clip))) {
                plane = p1;
                res2 = r1;
                plate = None;
            }
        }
        let (cx, cy) = (win.cx, win.cy);
        let mut fg = if mf != 0.0 || vf != 0.0 { mf } else { win.data[(cy.round() as i64 * win.width + cx.round() as i64) as usize] as f64 };
        let mut fg_grad = (0.0, 0.0);
        let mut var_f = vf;
        if s_fg > 0.3 {
            if let Some((fp, fr)) = solve_plane(&interior) {
                fg = fp[0];
                fg_grad = (fp[1], fp[2]);
                var_f = fr;
            }
        }
        if let Some(p) = plate.as_mut() {
            let n = interior.geo.n.max(1.0);
            p.dot = Some((fg, var_f * corr_area / n));
        }
        if let Some((f, g)) = illum.and_then(|f| Some((f, f.relative_gradient(win.cx, win.cy)?))) {
            plane[1] = plane[0] * g.x;
            plane[2] = plane[0] * g.y;
            if fg_grad == (0.0, 0.0) {
                let gd = f.dot_gradient(win.cx, win.cy, fg, g);
                fg_grad = (gd.x, gd.y);
            }
        }
        // A noise model no finer than the rounding to whole grey levels
        // (1/12 level²): on a flat plate or dot, noise under half a level
        // rounds to one value and shows less, but an edge pixel's level is
        // anywhere between two, so its rounding error is uniform. The
        // levels' own step: an 8-bit image widened to 16 bits rounds at 257
        // of its levels, and a floor of 1/12 would not hold its dim dots.
        let floor = QUANTISATION_VAR * step * step;
        let var_dot = if s_fg > 0.3 { var_f } else { res2 };
        let (var_plate, var_dot) = (res2.max(floor), var_dot.max(floor));
        Ok(Self {
            bg: plane,
            origin: Point2::new(cx, cy),
            fg,
            fg_grad,
            // Edge pixels sit between the two levels: average their noise.
            sigma2: 0.5 * (var_plate + var_dot),
            var_plate,
            var_dot,
            corr_area,
            ring_res: res2.sqrt(),
            ring_clipped,
            plate,
        })
    }
}
