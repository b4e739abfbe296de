//! The dot's edge: how wide it is spread (blur), the area a straight edge
//! covers of a pixel, the maximum-likelihood fit of a sharp edge
//! ([`edge_fit`]) and of a blurred one ([`blur_fit`], with its
//! point-spread function, [`FittedPsf`], fitted or held).

use jointfree_scene::GrayImage;
use nalgebra::{Matrix2, Matrix4, Matrix6, Point2, Vector4, Vector6};

use super::ring::{edge_gradient, iceil, ifloor, segment_scratch, span, Levels, RingWindow};
use super::Ellipse;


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
pub(super) fn edge_fit(image: &GrayImage, ell: &Ellipse, levels: &Levels, sigma2: f64) -> Option<(Point2<f64>, Matrix2<f64>)> {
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
            let bgv = levels.plate(x as f64, y as f64);
            let k = levels.dot(x as f64, y as f64) - bgv;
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
        let step = jtj.try_inverse()? * jtr;
        c += step;
        info = jtj;
        if step.norm() < 1e-3 || (c - c0).norm() > MARGIN {
            break;
        }
    }
    Some((c, info.try_inverse()? * sigma2))
}


/// [`edge_fit`] for a dot on a plate clipped at full scale (or 0) all round:
/// there the plate's true level P lies beyond the clip and a clipped pixel
/// carries only an inequality. Taking the clip for the plate (as
/// [`edge_fit`] would) models the edge with the wrong contrast and the
/// clipped pixels as measurements of it: the centres came out 3-15 σ off
/// their covariance. Here P is fitted with the centre and the edge's
/// offset (the coverage moments' size is the clipped one), and a pixel
/// enters the likelihood only where the model puts it 3 σ short of the
/// clip: chosen by the model, not by its noise, so the choice does not
/// bias. Its noise is the dot's (the clipped ring shows none).
pub(super) fn clipped_edge_fit(image: &GrayImage, ell: &Ellipse, levels: &Levels) -> Option<(Point2<f64>, Matrix2<f64>)> {
    let inv = ell.moments.try_inverse()?;
    let (_, b_ax) = ell.semi_axes();
    let (w, h) = (image.width as i64, image.height as i64);
    let c0 = ell.center;
    const MARGIN: f64 = 0.6;
    let reach = 1.3 + 2.0 * MARGIN;
    let s_in = 1.0 - reach / b_ax;
    let s_out = 1.0 + reach / b_ax;
    let hy = 2.0 * s_out * ell.moments[(1, 1)].sqrt() + 1.0;
    let (y0, y1) = (ifloor(c0.y - hy).max(0), iceil(c0.y + hy).min(h - 1));
    let clip = levels.plate(c0.x, c0.y);
    // (`Levels::fit` floors it at the rounding's 1/12: a dot clipped too
    // shows no noise.)
    let sig2 = levels.var_dot * levels.corr_area;
    // (dx, dy, dot level, grey level)
    let mut px: Vec<[f64; 4]> = Vec::with_capacity(1024);
    for y in y0..=y1 {
        let dy = y as f64 - c0.y;
        let Some((xo0, xo1)) = span(&inv, c0.x, dy, s_out) else { continue };
        let inner = if s_in > 0.0 { span(&inv, c0.x, dy, s_in) } else { None };
        let (xa, xb) = (iceil(xo0).max(0), ifloor(xo1).min(w - 1));
        let (ia, ib) = inner.map(|(i0, i1)| (ifloor(i0) + 1, iceil(i1) - 1)).unwrap_or((1, 0));
        let segs = if ib >= ia { [(xa, ia - 1), (ib + 1, xb)] } else { [(xa, xb), (1, 0)] };
        for x in segs.into_iter().flat_map(|(a, b)| a..=b) {
            px.push([x as f64 - c0.x, dy, levels.dot(x as f64, y as f64), image.data[(y * w + x) as usize] as f64]);
        }
    }
    let dot0 = levels.dot(c0.x, c0.y);
    let side = (clip - dot0).signum();
    // θ = (cx, cy, edge offset outwards, P - clip).
    let eval = |t: &nalgebra::Vector4<f64>| -> (f64, nalgebra::Matrix4<f64>, nalgebra::Vector4<f64>, usize) {
        let (mut cost, mut a, mut g, mut n) = (0.0, nalgebra::Matrix4::zeros(), nalgebra::Vector4::zeros(), 0);
        let p = clip + t[3];
        for &[dx0, dy0, dot, v] in &px {
            let (dx, dy) = (dx0 - t[0], dy0 - t[1]);
            let gx = inv[(0, 0)] * dx + inv[(0, 1)] * dy;
            let gy = inv[(1, 0)] * dx + inv[(1, 1)] * dy;
            let gn = (gx * gx + gy * gy).sqrt();
            if gn <= 0.0 {
                continue;
            }
            let d = (dx * gx + dy * gy - 4.0) * (0.5 / gn) - t[2];
            let (nx, ny) = (gx / gn, gy / gn);
            let (f, df) = pixel_coverage(d, nx.abs(), ny.abs());
            let k = dot - p;
            let mu = p + k * f;
            if !(side * (clip - mu) > 3.0 * sig2.sqrt()) {
                continue;
            }
            let r = v - mu;
            let j = nalgebra::Vector4::new(k * df * nx, k * df * ny, k * df, 1.0 - f);
            a += j * j.transpose();
            g += j * r;
            cost += r * r;
            n += 1;
        }
        (cost, a, g, n)
    };
    // P from the start's geometry (the model is linear in it), then all four.
    let mut t = nalgebra::Vector4::new(0.0, 0.0, 0.0, side * (clip - dot0).abs() * 0.5);
    let (mut cost, mut a, mut g, mut n) = eval(&t);
    let mut lambda = 1e-3;
    for _ in 0..40 {
        let mut m = a;
        for i in 0..4 {
            m[(i, i)] *= 1.0 + lambda;
        }
        let Some(ch) = m.cholesky() else { break };
        let cand = t + ch.solve(&g);
        let (c2, a2, g2, n2) = eval(&cand);
        // Costs over different pixel sets compare per pixel.
        if n2 >= 8 && c2 / n2 as f64 <= cost / n.max(1) as f64 {
            let small = (cand - t).fixed_rows::<2>(0).norm() < 1e-5;
            (t, cost, a, g, n) = (cand, c2, a2, g2, n2);
            lambda = (lambda * 0.3).max(1e-9);
            if small {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e6 {
                break;
            }
        }
    }
    if n < 8 || t[0].hypot(t[1]) > MARGIN || !(side * t[3] > 0.0) {
        return None;
    }
    let cov = a.cholesky()?.inverse() * sig2;
    Some((Point2::new(c0.x + t[0], c0.y + t[1]), cov.fixed_view::<2, 2>(0, 0).into_owned()))
}

/// How far beyond the pixels a sharp edge would cross the dot's edge still
/// shows, px: the first 0.5 px step, inside and outside together, whose mean
/// coverage deficit is below 1 %.
pub(super) fn edge_extent(win: &RingWindow<'_>, b_ax: f64, pol: f64, levels: &Levels) -> f64 {
    // A sharp edge settles in the first steps: look there first, over a
    // quarter of the pixels, and further only when it does not; a blurred
    // one (σ 0.5-1 px) within 6 steps, over 60 % of the pixels of all 16.
    // A partial pass finds what the whole one would (its bins are whole).
    edge_extent_bins(win, b_ax, pol, levels, 2)
        .or_else(|| edge_extent_bins(win, b_ax, pol, levels, 6))
        .or_else(|| edge_extent_bins(win, b_ax, pol, levels, EXTENT_BINS))
        .unwrap_or(EXTENT_BINS as f64 * EXTENT_STEP)
}

/// Steps of the edge-width search, and their width, px.
pub(super) const EXTENT_BINS: usize = 16;
pub(super) const EXTENT_STEP: f64 = 0.5;

/// [`edge_extent`] over the first `bins` steps; `None` when none passes.
fn edge_extent_bins(win: &RingWindow<'_>, b_ax: f64, pol: f64, levels: &Levels, bins: usize) -> Option<f64> {
    const BINS: usize = EXTENT_BINS;
    const STEP: f64 = EXTENT_STEP;
    let RingWindow { data, width: w, height: h, inv, cx, cy, .. } = *win;
    let inv = &inv;
    let base = 0.7072;
    let mut sum = [0.0f64; BINS];
    let mut cnt = [0usize; BINS];
    let mut scratch: Vec<[f64; 4]> = Vec::new();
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
        let yf = y as f64;
        for (a, b) in segs {
            if b < a {
                continue;
            }
            // Each pixel's (2|∇s|, distance, bin coordinate, coverage)
            // first, in a loop the compiler vectorises (as in `coverage`),
            // then the bins, in the order they were summed.
            let seg = segment_scratch(&mut scratch, a, b);
            let row = &data[(y * w + a) as usize..=(y * w + b) as usize];
            for ((out, x), &raw) in seg.iter_mut().zip(a as i32..).zip(row) {
                let xf = x as f64;
                let dx = xf - cx;
                let (gx, gy, g) = edge_gradient(inv, dx, dy);
                let d = (dx * gx + dy * gy - 4.0) / g;
                let half = (gx.abs() + gy.abs()) / g;
                let q = (d.abs() - half) / STEP;
                *out = [g, d, q, levels.coverage(raw as f64, xf, yf, pol)];
            }
            for &[g, d, q, c] in seg.iter() {
                if g <= 0.0 || !(q >= 0.0 && q < bins as f64) {
                    continue;
                }
                let k = q as usize;
                sum[k] += if d > 0.0 { c } else { 1.0 - c };
                cnt[k] += 1;
            }
        }
    }
    (0..bins).find(|&k| cnt[k] >= 4 && sum[k] / (cnt[k] as f64) < 0.01).map(|k| k as f64 * STEP)
}

/// The maximum-likelihood fit of a blurred dot: what [`blur_fit`] gives.
pub(super) struct BlurFit {
    pub center: Point2<f64>,
    /// Covariance of `center` (the centre block of the inverse Fisher
    /// information of all the fitted parameters), px².
    pub covariance: Matrix2<f64>,
    /// The point-spread function fitted (or held).
    pub psf: FittedPsf,
    /// The dot's own second moments (the coverage's, less the PSF's), px².
    pub moments: Matrix2<f64>,
}

/// A blurred dot's point-spread function as the blurred-edge fit models it: a
/// Gaussian of σ on the pixel's area, then the taps (w, 1 - 2w, w) along
/// each axis of the pixel grid. A property of the camera's focus (and of
/// any digital blur after it), shared by every dot of a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FittedPsf {
    pub gaussian_sigma: f64,
    pub grid_weight: f64,
}

impl FittedPsf {
    /// Both parts' variance together, px² along an axis.
    pub fn variance(&self) -> f64 {
        self.gaussian_sigma * self.gaussian_sigma + 2.0 * self.grid_weight
    }
    /// Both parts' σ together, px (the PSF's standard deviation along an axis).
    pub fn sigma(&self) -> f64 {
        self.variance().sqrt()
    }
}

/// The PSF parameters of [`blur_fit`]'s θ = (cx, cy, offset, σ², w, gain).
const PSF_PARAMS: [usize; 2] = [3, 4];
/// The free fit's smallest Gaussian σ, px.
const SIGMA_MIN: f64 = 0.05;

/// Holds parameter `i` of a Gauss-Newton system: its row and column out,
/// its step zero.
fn hold_param(a: &mut Matrix6<f64>, g: &mut Vector6<f64>, i: usize) {
    for j in 0..6 {
        a[(i, j)] = 0.0;
        a[(j, i)] = 0.0;
    }
    a[(i, i)] = 1.0;
    g[i] = 0.0;
}

/// The profile across a straight edge blurred by a Gaussian PSF of σ and
/// integrated over a pixel whose unit normal has absolute components
/// (a, b), at signed distance `t` inside the edge: the probability that
/// a·U1 + b·U2 + σZ < t (U uniform on ±1/2, Z standard normal), with its
/// derivatives in t and σ. Closed form through the second antiderivative
/// of Φ, G2(z) = ((z²+1)Φ(z) + zφ(z))/2; ∂/∂σ follows from the heat
/// equation (∂H/∂σ = σ ∂²H/∂t²).
/// (The reference, with libm's erfc; the fit evaluates
/// [`blurred_coverage_fast`], checked against it.)
#[cfg(test)]
pub(crate) fn blurred_coverage(t: f64, a: f64, b: f64, sigma: f64) -> (f64, f64, f64) {
    let (a, b) = if a >= b { (a, b) } else { (b, a) };
    let phi = |z: f64| (-0.5 * z * z).exp() * 0.398_942_280_401_432_7;
    let cdf = |z: f64| 0.5 * libm::erfc(-z * std::f64::consts::FRAC_1_SQRT_2);
    let inv_s = 1.0 / sigma;
    if b < 1e-4 {
        // One uniform: [H1(t + a/2) - H1(t - a/2)] / a.
        let (zp, zm) = ((t + 0.5 * a) * inv_s, (t - 0.5 * a) * inv_s);
        let (cp, cm, pp, pm) = (cdf(zp), cdf(zm), phi(zp), phi(zm));
        let g1 = |z: f64, c: f64, p: f64| z * c + p;
        let f = sigma * (g1(zp, cp, pp) - g1(zm, cm, pm)) / a;
        return (f, (cp - cm) / a, (pp - pm) / a);
    }
    let (al, be) = (0.5 * (a + b), 0.5 * (a - b));
    let mut f = 0.0;
    let mut ft = 0.0;
    let mut fs = 0.0;
    for (off, sign) in [(al, 1.0), (be, -1.0), (-be, -1.0), (-al, 1.0)] {
        let z = (t + off) * inv_s;
        let (c, p) = (cdf(z), phi(z));
        f += sign * 0.5 * ((z * z + 1.0) * c + z * p);
        ft += sign * (z * c + p);
        fs += sign * c;
    }
    let k = 1.0 / (a * b);
    (f * sigma * sigma * k, ft * sigma * k, fs * sigma * k)
}

/// Maximum-likelihood centre of a blurred elliptical dot. Each pixel is
/// modelled as the plate's plane plus the contrast times the dot's
/// coverage through a point-spread function of two parts: a continuous
/// Gaussian of σ on the pixel's area (a lens out of focus:
/// [`blurred_coverage_fast`] at the pixel's distance from the ellipse) and a
/// 3-tap kernel (w, 1 - 2w, w) along each axis of the pixel grid (a
/// digital blur after the sampling, which a renderer or a camera's
/// processing applies; w = 0 without one). Fitted together, by damped
/// Gauss-Newton over the pixels the blurred edge reaches: the centre, the
/// edge's offset (the size), σ, w and the contrast's gain; the centre then
/// comes from a second fit that holds the PSF found. The shape is
/// the coverage moments' less the PSF's variance. Pixels are weighted by
/// their noise, which may differ between plate and dot (shot noise).
/// With `held` the PSF is not fitted but taken from it (the frame's other
/// dots, or the previous frame: it is the camera's); a fitted one starts
/// from `start` where given (another dot's), else from `sigma_guess`'s
/// variance. A held PSF's profile is tabulated with `tabulate` (held
/// over many dots and frames), else evaluated in closed form: the two
/// agree to 1e-6 of the contrast, and which one runs depends on the
/// caller only. `None` when the fit does not converge near the start.
pub(super) fn blur_fit(image: &GrayImage, ell: &Ellipse, levels: &Levels, sigma_guess: f64, held: Option<FittedPsf>, start: Option<FittedPsf>, tabulate: bool) -> Option<BlurFit> {
    let (w_img, h_img) = (image.width as i64, image.height as i64);
    let c0 = ell.center;
    let total = held.map(|p| p.sigma()).unwrap_or(sigma_guess).clamp(0.2, 4.0);
    // The dot's own moments: the coverage's include the PSF's variance.
    // The shape stays that of the guess during the fit (the fitted edge
    // offset takes up the size), so that every Jacobian column is exact.
    let own = |var: f64| ell.moments - Matrix2::identity() * var;
    let m0 = own(total * total);
    let inv = m0.try_inverse()?;
    let (_, b_ax) = Ellipse { center: c0, moments: m0 }.semi_axes();
    // How far the fit may move the centre (and the size) from the
    // edge-band centroid's: hundredths of a pixel in practice.
    const MARGIN: f64 = 0.35;
    // σ may grow to this; beyond 4σ + 0.72 from the edge the profile is
    // flat (Φ(-4): 3e-5 of the contrast).
    let sigma_max = match held {
        Some(p) => p.gaussian_sigma,
        None => 1.3 * total + 0.2,
    };
    let flat_max = 0.72 + 4.0 * sigma_max;
    // The likelihood's pixels: within reach of the edge (the taps add one).
    // With the PSF held its parts are known: the taps reach one pixel and
    // no further, so 3σ of the Gaussian beyond the pixel box and the taps
    // (past it the dot's edge leaves 0.1 % of its information); a fitted
    // PSF's parts are not known yet.
    let reach = 1.72 + 3.0 * held.map_or(total, |p| p.gaussian_sigma) + MARGIN;
    // Pixels whose coverage can change during the fit: the centre moves by
    // MARGIN at most, the size by as much, the taps reach one further.
    let band = flat_max + 2.0 * MARGIN + 1.0;
    if !(b_ax > reach + 0.5) {
        return None;
    }
    let s_out = 1.0 + (band + 1.0) / b_ax;
    let hx = 2.0 * s_out * m0[(0, 0)].max(0.0).sqrt() + 2.0;
    let hy = 2.0 * s_out * m0[(1, 1)].max(0.0).sqrt() + 2.0;
    let (x0, x1) = (ifloor(c0.x - hx).max(0), iceil(c0.x + hx).min(w_img - 1));
    let (y0, y1) = (ifloor(c0.y - hy).max(0), iceil(c0.y + hy).min(h_img - 1));
    let (nw, nh) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
    if nw < 8 || nh < 8 {
        return None;
    }
    let (var_plate, var_dot) = (levels.var_plate, levels.var_dot);
    // Window pixels: coverage (and its derivatives in cx, cy, offset, σ),
    // constant inside and outside the band, recomputed in it. With the PSF
    // held, σ's channel is not needed (`cov_held`; the other stays empty).
    let n_win = if held.is_some() { 0 } else { nw * nh };
    let mut cov_img = vec![[0.0f64; 5]; n_win];
    let mut cov_held = vec![[0.0f64; 4]; nw * nh - n_win];
    // Band pixels: window index, distance inside the start's edge, the
    // edge's unit normal there. The centre moves by hundredths of a pixel
    // from the edge-band centroid: the distance is carried to first order
    // (t + n·δ; the error, δ²/2r, is below 1e-5 px), which makes the model
    // exactly linear in the centre and spares every step its square roots.
    let mut band_px: Vec<(usize, f64, f64, f64, usize, f64)> = Vec::with_capacity(2048);
    // The likelihood's pixels: window index, plate, contrast, grey level.
    let mut obs: Vec<(usize, f64, f64, f64)> = Vec::with_capacity(2048);
    // The pixels whose horizontal taps the likelihood's read, once each.
    let mut needs_h = vec![false; nw * nh];
    let mut h_idx: Vec<usize> = Vec::with_capacity(4096);
    // Only the rows' spans near the edge need the distance: |dist| is at
    // least the minor semi-axis times |s - 1| (s the Mahalanobis radius,
    // 1 on the boundary), so pixels inside radius 1 - d/b are wholly in and
    // those beyond 1 + d/b wholly out, d the farther of the band and the
    // likelihood's reach (with a held PSF of large w the reach is the
    // farther).
    let near = band.max(reach);
    let (s_lo, s_hi) = (1.0 - near / b_ax, 1.0 + near / b_ax);
    // A pixel wholly inside the dot, in whichever window the fit evaluates.
    let mut set_inside = |idx: usize| match held {
        Some(_) => cov_held[idx][0] = 1.0,
        None => cov_img[idx][0] = 1.0,
    };
    // One row's distances inside the start's edge and unit normals.
    let (mut geo_d, mut geo_nx, mut geo_ny) = (vec![0.0f64; nw], vec![0.0f64; nw], vec![0.0f64; nw]);
    for yy in 0..nh {
        let y = y0 + yy as i64;
        let dy = y as f64 - c0.y;
        let Some((xo0, xo1)) = span(&inv, c0.x, dy, s_hi) else { continue };
        let (xa, xb) = ((iceil(xo0).max(x0) - x0) as usize, (ifloor(xo1).min(x1) - x0).max(-1));
        if xb < xa as i64 {
            continue;
        }
        let inner = if s_lo > 0.0 { span(&inv, c0.x, dy, s_lo) } else { None };
        let (ia, ib) = inner.map(|(i0, i1)| (ifloor(i0) + 1 - x0, iceil(i1) - 1 - x0)).unwrap_or((1, 0));
        // The row's distances and normals first, off the inner span, in
        // loops the compiler vectorises: their square roots and division,
        // one pixel after another, were a quarter of this set-up.
        let xb = xb as usize;
        let segs = if ia <= ib { [(xa as i64, (ia - 1).min(xb as i64)), ((ib + 1).max(xa as i64), xb as i64)] } else { [(xa as i64, xb as i64), (1, 0)] };
        for (a, b) in segs {
            if b < a {
                continue;
            }
            let (lo, hi) = ((a as usize) - xa, (b as usize) - xa + 1);
            let cols = geo_d[lo..hi].iter_mut().zip(&mut geo_nx[lo..hi]).zip(&mut geo_ny[lo..hi]);
            for (((d, nx), ny), x) in cols.zip((x0 + a) as i32..) {
                let dx = x as f64 - c0.x;
                let (gx, gy) = (inv[(0, 0)] * dx + inv[(0, 1)] * dy, inv[(1, 0)] * dx + inv[(1, 1)] * dy);
                let gn = (gx * gx + gy * gy).sqrt();
                let inv_gn = 1.0 / gn;
                let sm = (dx * gx + dy * gy).max(0.0).sqrt();
                // (gn = 0 or NaN: wholly inside, as the centre is.)
                *d = if gn > 0.0 { sm * (sm - 2.0) * inv_gn } else { -1e3 };
                (*nx, *ny) = (gx * inv_gn, gy * inv_gn);
            }
        }
        for xx in xa..=xb {
            let idx = yy * nw + xx;
            if (xx as i64) >= ia && (xx as i64) <= ib {
                set_inside(idx);
                continue;
            }
            let x = x0 + xx as i64;
            let dist = geo_d[xx - xa];
            if dist < -band {
                set_inside(idx);
            } else if dist <= band {
                band_px.push((idx, -dist, geo_nx[xx - xa], geo_ny[xx - xa], 0, 0.0));
            }
            if dist.abs() <= reach && yy > 0 && yy + 1 < nh && xx > 0 && xx + 1 < nw {
                let bgv = levels.plate(x as f64, y as f64);
                let k = levels.dot(x as f64, y as f64) - bgv;
                obs.push((idx, bgv, k, image.data[(y * w_img + x) as usize] as f64));
                // (Not in the window's first or last column: neither are these.)
                for n in [idx - nw, idx, idx + nw] {
                    if !needs_h[n] {
                        needs_h[n] = true;
                        h_idx.push(n);
                    }
                }
            }
        }
    }
    if obs.len() < 16 {
        return None;
    }
    // A held PSF's profile comes from its table (the q node of each band
    // pixel's normal is fixed during the fit).
    let table = held.filter(|p| tabulate && p.gaussian_sigma >= TABLE_MIN_SIGMA).map(|p| profile_table(p.gaussian_sigma));
    if let Some(tb) = table.as_deref() {
        for px in band_px.iter_mut() {
            (px.4, px.5) = tb.q_node(px.2, px.3);
        }
    }
    drop(needs_h);
    // Every entry the fit reads (h_idx) it writes first: the buffers are
    // this thread's, reused unzeroed from one dot to the next.
    let mut horiz_scratch = HorizScratch::<[f64; 6]>::take(n_win);
    let horiz = &mut horiz_scratch.0;
    let mut horiz_held_scratch = HorizScratch::<[f64; 4]>::take(nw * nh - n_win);
    let horiz_held = &mut horiz_held_scratch.0;
    // θ = (cx, cy, edge offset, σ², w, contrast gain): start with the
    // guess's variance shared between the two parts. The Gaussian's
    // variance, not σ: the model is near linear in it (the heat equation)
    // as it is in w, where in σ the two trade along a curved valley that
    // took the free fit 10-14 evaluations (σ → 0 flattens it: ∂/∂σ ∝ σ).
    let (v_start, w_start) = match held.or(start) {
        Some(p) => (p.gaussian_sigma * p.gaussian_sigma, p.grid_weight),
        None => {
            let w = (0.25 * total * total).min(0.15);
            ((total * total - 2.0 * w).max(0.04), w)
        }
    };
    // (Another dot's PSF within this one's bounds: its band was sized by them.)
    let (v_start, w_start) = if held.is_some() { (v_start, w_start) } else { (v_start.clamp(SIGMA_MIN * SIGMA_MIN, sigma_max * sigma_max), w_start.clamp(0.0, 0.3)) };
    let mut theta = Vector6::new(0.0, 0.0, 0.0, v_start, w_start, 0.0);
    // A held σ exactly as given (its table is keyed by its bits).
    let sigma_of = |t: &Vector6<f64>| held.map_or(t[3].max(0.0).sqrt(), |p| p.gaussian_sigma);
    let psf_of = |t: &Vector6<f64>| FittedPsf { gaussian_sigma: sigma_of(t), grid_weight: t[4] };
    // The fit at θ, the centre's covariance from `cov` (over θ).
    let result = |t: &Vector6<f64>, cov: &Matrix6<f64>| BlurFit {
        center: Point2::new(c0.x + t[0], c0.y + t[1]),
        covariance: cov.fixed_view::<2, 2>(0, 0).into_owned(),
        psf: psf_of(t),
        moments: own(psf_of(t).variance()),
    };
    // The held fit's pixel weights (see `held_eval`), set at its first evaluation.
    let mut weights = vec![0.0f64; if held.is_some() { obs.len() } else { 0 }];
    let mut weights_set = false;
    // The closed form's pixels of a step (not needed with a held σ's table).
    let mut closed = ClosedForm::with_capacity(if table.is_some() { 0 } else { band_px.len() });
    // Cost, JᵀWJ and JᵀWr at θ.
    let mut eval = |theta: &Vector6<f64>| -> (f64, Matrix6<f64>, Vector6<f64>) {
        let (ox, oy, off, sg, wt, gain) = (theta[0], theta[1], theta[2], sigma_of(theta), theta[4], theta[5]);
        if held.is_some() {
            let view = HeldView { band_px: &band_px, h_idx: &h_idx, obs: &obs, nw, tab: table.as_deref(), sigma: sg, var: (var_plate, var_dot) };
            let out = held_eval(theta, &view, &mut cov_held, horiz_held, &mut weights, weights_set, &mut closed);
            weights_set = true;
            return out;
        }
        // The free fit: σ changes every step, so the closed form (no table),
        // gathered and evaluated in one vectorised loop.
        let flat = 0.72 + 4.0 * sg;
        closed.clear();
        for (k, &(idx, t0, nx, ny, _, _)) in band_px.iter().enumerate() {
            let t = off + t0 + nx * ox + ny * oy;
            if t > flat {
                cov_img[idx] = [1.0, 0.0, 0.0, 0.0, 0.0];
            } else if t < -flat {
                cov_img[idx] = [0.0; 5];
            } else if !closed.push(k, t, nx, ny) {
                let (f, ft, fs) = blurred_coverage_fast(t, nx.abs(), ny.abs(), sg);
                cov_img[idx] = [f, ft * nx, ft * ny, ft, fs];
            }
        }
        closed.evaluate(sg);
        for (i, &k) in closed.px.iter().enumerate() {
            let (idx, _, nx, ny, _, _) = band_px[k];
            let (f, ft, fs) = (closed.f[i], closed.ft[i], closed.fs[i]);
            // Moving the centre by δ moves the edge by n·δ towards the pixel.
            cov_img[idx] = [f, ft * nx, ft * ny, ft, fs];
        }
        // Along x: the taps (w, 1 - 2w, w) on every channel, and (1, -2, 1) on the coverage.
        let tap_c = 1.0 - 2.0 * wt;
        let half_inv_sg = 0.5 / sg;
        for &idx in &h_idx {
            let (l, c, r) = (&cov_img[idx - 1], &cov_img[idx], &cov_img[idx + 1]);
            let h = &mut horiz[idx];
            for ch in 0..5 {
                h[ch] = wt * (l[ch] + r[ch]) + tap_c * c[ch];
            }
            h[5] = l[0] + r[0] - 2.0 * c[0];
        }
        let mut cost = 0.0;
        let mut jtj = Matrix6::zeros();
        let mut jtr = Vector6::zeros();
        for &(idx, bgv, k, v) in &obs {
            let (u, c, d) = (&horiz[idx - nw], &horiz[idx], &horiz[idx + nw]);
            let mut m = [0.0f64; 5];
            for ch in 0..5 {
                m[ch] = wt * (u[ch] + d[ch]) + tap_c * c[ch];
            }
            // d/dw of (t_x t_y) * C = t_y (t'_x C) + t'_y (t_x C).
            let dw = wt * (u[5] + d[5]) + tap_c * c[5] + (u[0] + d[0] - 2.0 * c[0]);
            let kk = k * (1.0 + gain);
            let r = v - (bgv + kk * m[0]);
            let wgt = pixel_weight((var_plate, var_dot), m[0]);
            cost += wgt * r * r;
            // (∂/∂σ² = ∂/∂σ / 2σ.)
            let j = Vector6::new(kk * m[1], kk * m[2], kk * m[3], kk * m[4] * half_inv_sg, kk * dw, k * m[0]);
            jtj.syger(wgt, &j, &j, 1.0);
            jtr += j * (r * wgt);
        }
        // syger wrote the lower triangle only.
        jtj.fill_upper_triangle_with_lower_triangle();
        (cost, jtj, jtr)
    };
    let clamp = |mut t: Vector6<f64>| {
        t[3] = t[3].clamp(SIGMA_MIN * SIGMA_MIN, sigma_max * sigma_max);
        t[4] = t[4].clamp(0.0, 0.3);
        t
    };
    let (mut cost, mut jtj, mut jtr) = eval(&theta);
    if !cost.is_finite() {
        return None;
    }
    if held.is_some() {
        // The PSF held, the model is linear in the centre and the offset
        // (and the gain) but for the profile's own curvature: from the
        // edge-band centroid, hundredths of a pixel away, Gauss-Newton
        // converges in two or three steps.
        let hold = |a: &mut Matrix6<f64>, g: &mut Vector6<f64>| PSF_PARAMS.iter().for_each(|&i| hold_param(a, g, i));
        let mut ok = true;
        for _ in 0..4 {
            let (mut a, mut g) = (jtj, jtr);
            hold(&mut a, &mut g);
            let Some(ch) = a.cholesky() else {
                ok = false;
                break;
            };
            let step = ch.solve(&g);
            theta += step;
            if theta[0].hypot(theta[1]) > MARGIN {
                return None;
            }
            // Converged: a step under 5e-4 px (an eighth of the centre's σ)
            // leaves an error tens of times smaller (each step takes 95-99 %
            // of what is left), and the information at the previous point
            // serves.
            if step[0].hypot(step[1]) < 5e-4 {
                break;
            }
            let (c2, j2, r2) = eval(&theta);
            // Diverging (a poor start): the damped loop below instead.
            if !(c2.is_finite() && c2 <= 1.5 * cost) {
                ok = false;
                theta = Vector6::new(0.0, 0.0, 0.0, v_start, w_start, 0.0);
                break;
            }
            (cost, jtj, jtr) = (c2, j2, r2);
        }
        if ok {
            // The PSF is known here: the information of the other four.
            let (mut a, mut g) = (jtj, jtr);
            hold(&mut a, &mut g);
            return Some(result(&theta, &a.cholesky()?.inverse()));
        }
        (cost, jtj, jtr) = eval(&theta);
    }
    // From the edge width's guess the first undamped step overshoots the
    // PSF's valley (to a bound, at twice the cost, on our renders and on
    // foreign-b's): start damped. From another dot's PSF it does not.
    let mut lambda = if held.is_none() && start.is_none() { 1e-2 } else { 1e-3 };
    // The PSF's two parts can trade slowly along a shallow valley that
    // leaves the centre where it is: a few more steps buy nothing.
    let max_evals = if held.is_some() { 10 } else { 14 };
    for _ in 0..max_evals {
        let mut a = jtj;
        let mut g = jtr;
        let ridge = 1e-12 * (a.trace() / 6.0).max(1e-300);
        for i in 0..6 {
            a[(i, i)] = a[(i, i)] * (1.0 + lambda) + ridge;
        }
        // A PSF parameter held at its bound by the gradient leaves the step.
        for (i, lo, hi) in [(PSF_PARAMS[0], SIGMA_MIN * SIGMA_MIN, sigma_max * sigma_max), (PSF_PARAMS[1], 0.0, 0.3)] {
            if held.is_some() || (theta[i] <= lo && g[i] < 0.0) || (theta[i] >= hi && g[i] > 0.0) {
                hold_param(&mut a, &mut g, i);
            }
        }
        let Some(ch) = a.cholesky() else {
            lambda *= 10.0;
            continue;
        };
        let cand = clamp(theta + ch.solve(&g));
        let moved = (cand[0] - theta[0]).hypot(cand[1] - theta[1]);
        let (c2, j2, r2) = eval(&cand);
        if c2.is_finite() && c2 <= cost {
            let gain = cost - c2;
            theta = cand;
            (cost, jtj, jtr) = (c2, j2, r2);
            lambda = (lambda * 0.3).max(1e-7);
            // Settled: the centre no longer moves (1e-4 px, a twentieth of
            // its σ) and the cost no longer falls (the PSF's two parts may
            // trade along a shallow valley, which does not move the centre).
            // The free fit gives only the PSF (its centre comes from the
            // held fit below): a step that moves the centre under 1e-3 px
            // and gains under 1 in the cost (χ², so the PSF within about its
            // own σ of the valley's floor) ends it, 2 of its ~6 steps sooner.
            let settled = match held {
                Some(_) => moved < 1e-4,
                None => moved < 1e-3 && gain < 1.0,
            };
            if settled || theta[0].hypot(theta[1]) > MARGIN {
                break;
            }
        } else {
            // At the minimum: a step that barely moves the centre and
            // changes the cost by its rounding only (it was refused for
            // that, again and again, with rising damping).
            if moved < 1e-5 && c2 - cost <= 1e-9 * cost {
                break;
            }
            lambda *= 10.0;
            if lambda > 1e8 {
                break;
            }
        }
    }
    if theta[0].hypot(theta[1]) > MARGIN {
        return None;
    }
    if held.is_none() {
        // The free fit's damping slows the centre with the PSF's valley:
        // the centre comes from the fit that holds the PSF it found. Its
        // covariance still carries the PSF's uncertainty (below, from the
        // free fit's information).
        let cov = inverse_information(&jtj)?;
        let fit = blur_fit(image, ell, levels, sigma_guess, Some(psf_of(&theta)), None, false)?;
        return Some(BlurFit { covariance: cov.fixed_view::<2, 2>(0, 0).into_owned(), ..fit });
    }
    // The centre block of the inverse information of all six parameters
    // (σ and w may be nearly confounded: that does not touch the centre,
    // which is orthogonal to them on a symmetric dot).
    Some(result(&theta, &inverse_information(&jtj)?))
}

/// A likelihood pixel's weight, 1 / its noise variance, at the model's
/// coverage `m0`: the plate's variance and the dot's (shot noise) mixed by it.
#[inline]
fn pixel_weight((var_plate, var_dot): (f64, f64), m0: f64) -> f64 {
    1.0 / (var_plate + (var_dot - var_plate) * m0.clamp(0.0, 1.0))
}

/// What [`held_eval`] reads: the band's pixels (window index, distance
/// inside the start's edge, unit normal, q node and weight), the
/// pixels the horizontal taps are needed at, the likelihood's pixels
/// (window index, plate, contrast, grey level), the window's width, the
/// held σ's table and the noise variances on the plate and on the dot.
struct HeldView<'a> {
    band_px: &'a [(usize, f64, f64, f64, usize, f64)],
    h_idx: &'a [usize],
    obs: &'a [(usize, f64, f64, f64)],
    nw: usize,
    tab: Option<&'a ProfileTable>,
    sigma: f64,
    var: (f64, f64),
}

/// [`blur_fit`]'s cost, JᵀWJ and JᵀWr at θ with the PSF held: the same
/// model on four channels (coverage and its derivatives in cx, cy and the
/// offset) instead of six, and a 4x4 information (the fit's per-pixel
/// work in tracking and on all but 1 dot of a detected frame). Returned
/// as the six-parameter system with σ's and w's rows and columns zero.
/// The weights are those of the first evaluation's model (`weights_set`
/// false: computed here): with the PSF held the centre moves by
/// thousandths of a pixel, so each pixel's noise stays that model's (and
/// the steps' costs stay comparable), which spares a division a pixel.
fn held_eval(theta: &Vector6<f64>, v: &HeldView<'_>, cov: &mut [[f64; 4]], horiz: &mut [[f64; 4]], weights: &mut [f64], weights_set: bool, closed: &mut ClosedForm) -> (f64, Matrix6<f64>, Vector6<f64>) {
    let (ox, oy, off, sg, wt, gain) = (theta[0], theta[1], theta[2], v.sigma, theta[4], theta[5]);
    let flat = 0.72 + 4.0 * sg;
    closed.clear();
    for (k, &(idx, t0, nx, ny, qj, qw)) in v.band_px.iter().enumerate() {
        let t = off + t0 + nx * ox + ny * oy;
        if t > flat {
            cov[idx] = [1.0, 0.0, 0.0, 0.0];
        } else if t < -flat {
            cov[idx] = [0.0; 4];
        } else if let Some(tb) = v.tab {
            let (f, ft) = tb.eval_value_slope(t, qj, qw);
            cov[idx] = [f, ft * nx, ft * ny, ft];
        } else if !closed.push(k, t, nx, ny) {
            let (f, ft, _) = blurred_coverage_fast(t, nx.abs(), ny.abs(), sg);
            cov[idx] = [f, ft * nx, ft * ny, ft];
        }
    }
    // Without a table: the closed form's pixels in one vectorised loop.
    if !closed.px.is_empty() {
        closed.evaluate(sg);
        for (i, &k) in closed.px.iter().enumerate() {
            let (idx, _, nx, ny, _, _) = v.band_px[k];
            let ft = closed.ft[i];
            cov[idx] = [closed.f[i], ft * nx, ft * ny, ft];
        }
    }
    let tap_c = 1.0 - 2.0 * wt;
    for &idx in v.h_idx {
        let (l, c, r) = (&cov[idx - 1], &cov[idx], &cov[idx + 1]);
        horiz[idx] = std::array::from_fn(|ch| wt * (l[ch] + r[ch]) + tap_c * c[ch]);
    }
    let nw = v.nw;
    let mut cost = 0.0;
    let mut jtj = Matrix4::zeros();
    let mut jtr = Vector4::zeros();
    for (o, &(idx, bgv, k, val)) in v.obs.iter().enumerate() {
        let (u, c, d) = (&horiz[idx - nw], &horiz[idx], &horiz[idx + nw]);
        let m: [f64; 4] = std::array::from_fn(|ch| wt * (u[ch] + d[ch]) + tap_c * c[ch]);
        let kk = k * (1.0 + gain);
        let r = val - (bgv + kk * m[0]);
        if !weights_set {
            weights[o] = pixel_weight(v.var, m[0]);
        }
        let wgt = weights[o];
        cost += wgt * r * r;
        let j = Vector4::new(kk * m[1], kk * m[2], kk * m[3], k * m[0]);
        jtj.syger(wgt, &j, &j, 1.0);
        jtr += j * (r * wgt);
    }
    // θ's indices of the four: cx, cy, offset, gain.
    const FREE: [usize; 4] = [0, 1, 2, 5];
    let mut a = Matrix6::zeros();
    let mut g = Vector6::zeros();
    for (i, &fi) in FREE.iter().enumerate() {
        g[fi] = jtr[i];
        for (k, &fk) in FREE.iter().enumerate() {
            // syger wrote the lower triangle only.
            a[(fi, fk)] = if i >= k { jtj[(i, k)] } else { jtj[(k, i)] };
        }
    }
    (cost, a, g)
}

/// The inverse of a fit's information JᵀWJ (symmetric, positive
/// semi-definite): by Cholesky, or where σ and w are confounded (singular)
/// the pseudo-inverse from its symmetric eigen-decomposition, below 1e-12
/// of the largest eigenvalue left out. Not nalgebra's SVD pseudo-inverse:
/// it fails on some of these well-conditioned matrices (nalgebra #1172:
/// U Σ Vᵀ off the matrix by 3e-3 at condition 9e3), and gave a centre
/// covariance 4 % off and not symmetric, which stalled the pose's
/// Gauss-Newton (its weight no longer the cost's).
fn inverse_information(jtj: &Matrix6<f64>) -> Option<Matrix6<f64>> {
    if let Some(ch) = jtj.cholesky() {
        return Some(ch.inverse());
    }
    let e = jtj.symmetric_eigen();
    let top = e.eigenvalues.amax();
    if !(top > 0.0 && top.is_finite()) {
        return None;
    }
    let inv = e.eigenvalues.map(|l| if l > 1e-12 * top { 1.0 / l } else { 0.0 });
    Some(e.eigenvectors * Matrix6::from_diagonal(&inv) * e.eigenvectors.transpose())
}

/// e^x for x ≤ 0 (the fit's x = -z²/2 lies in [-21.2, 0]; within 2 ulp
/// of libm's down to -708, below which e^x leaves the normal numbers),
/// without libm's call, so that the loops over a dot's pixels that
/// evaluate [`blurred_coverage_fast`] vectorise: x = n ln 2 + r with
/// |r| ≤ ln 2 / 2 (Cody-Waite's two-part ln 2), e^r by its Taylor
/// polynomial to r¹³ (truncation below 5e-18), 2^n from n's bits.
#[inline(always)]
fn exp_nonpositive(x: f64) -> f64 {
    // 1.5 2^52: adding it rounds to an integer, left in the low bits.
    const ROUND: f64 = 6_755_399_441_055_744.0;
    const LN2_HI: f64 = 0.693_147_180_369_123_8;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    let x = x.max(-745.0);
    let k = x * std::f64::consts::LOG2_E + ROUND;
    let n = k - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    // Horner from r¹³/13! down.
    const C: [f64; 14] = [
        1.0,
        1.0,
        0.5,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5040.0,
        1.0 / 40320.0,
        1.0 / 362_880.0,
        1.0 / 3_628_800.0,
        1.0 / 39_916_800.0,
        1.0 / 479_001_600.0,
        1.0 / 6_227_020_800.0,
    ];
    let mut p = C[13];
    for &c in C[..13].iter().rev() {
        p = p * r + c;
    }
    // 2^n for n in [-1075, 0]: through two factors, each a normal number.
    let ni = k.to_bits() as i64 - ROUND.to_bits() as i64;
    let half = ni >> 1;
    let (s1, s2) = (f64::from_bits(((half + 1023) << 52) as u64), f64::from_bits(((ni - half + 1023) << 52) as u64));
    p * s1 * s2
}

/// Φ(z) and φ(z) from one exponential (Abramowitz & Stegun 7.1.26: |error
/// of Φ| < 8e-8, far below a grey level of any contrast). Without a
/// branch, so that it vectorises in a loop over pixels.
#[inline(always)]
fn normal_cdf_pdf(z: f64) -> (f64, f64) {
    // Beyond 6.5σ: Φ within 4e-11 of 0 or 1, φ below 2e-10.
    let x = z.abs().min(6.5) * std::f64::consts::FRAC_1_SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * x);
    let poly = t * (0.254_829_592 + t * (-0.284_496_736 + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let e = exp_nonpositive(-x * x);
    let tail = 0.5 * poly * e;
    let far = z.abs() > 6.5;
    let c = if z >= 0.0 { 1.0 - tail } else { tail };
    (if far { if z > 0.0 { 1.0 } else { 0.0 } } else { c }, if far { 0.0 } else { e * 0.398_942_280_401_432_7 })
}

/// Below this smaller normal component the pixel box's projection is one
/// uniform (the general form divides by it).
const ONE_UNIFORM: f64 = 1e-4;

/// [`blurred_coverage`] with [`normal_cdf_pdf`]: what the fit evaluates.
#[inline]
pub(crate) fn blurred_coverage_fast(t: f64, a: f64, b: f64, sigma: f64) -> (f64, f64, f64) {
    let (a, b) = if a >= b { (a, b) } else { (b, a) };
    let inv_s = 1.0 / sigma;
    if b < ONE_UNIFORM {
        let (zp, zm) = ((t + 0.5 * a) * inv_s, (t - 0.5 * a) * inv_s);
        let ((cp, pp), (cm, pm)) = (normal_cdf_pdf(zp), normal_cdf_pdf(zm));
        let f = sigma * ((zp * cp + pp) - (zm * cm + pm)) / a;
        return (f, (cp - cm) / a, (pp - pm) / a);
    }
    blurred_coverage_general(t, a, b, sigma, inv_s)
}

/// [`blurred_coverage_fast`]'s four-term form, a ≥ b ≥ [`ONE_UNIFORM`].
#[inline(always)]
fn blurred_coverage_general(t: f64, a: f64, b: f64, sigma: f64, inv_s: f64) -> (f64, f64, f64) {
    let (al, be) = (0.5 * (a + b), 0.5 * (a - b));
    // The four corners of the box's projection, summed in this order
    // (written out: a loop over them kept the pixels' loop from vectorising).
    let term = |off: f64, sign: f64| {
        let z = (t + off) * inv_s;
        let (c, p) = normal_cdf_pdf(z);
        (sign * 0.5 * ((z * z + 1.0) * c + z * p), sign * (z * c + p), sign * c)
    };
    let (t1, t2, t3, t4) = (term(al, 1.0), term(be, -1.0), term(-be, -1.0), term(-al, 1.0));
    let f = 0.0 + t1.0 + t2.0 + t3.0 + t4.0;
    let ft = 0.0 + t1.1 + t2.1 + t3.1 + t4.1;
    let fs = 0.0 + t1.2 + t2.2 + t3.2 + t4.2;
    let k = 1.0 / (a * b);
    (f * sigma * sigma * k, ft * sigma * k, fs * sigma * k)
}

/// The band pixels whose profile a step evaluates in closed form, gathered
/// so that the closed form runs in one loop the compiler vectorises (four
/// pixels at a time with AVX2): which band pixel, its t, its normal's
/// larger and smaller absolute component, and the results (f, ∂f/∂t,
/// ∂f/∂σ). Each pixel's figures are [`blurred_coverage_fast`]'s to the bit.
#[derive(Default)]
struct ClosedForm {
    px: Vec<usize>,
    t: Vec<f64>,
    a: Vec<f64>,
    b: Vec<f64>,
    f: Vec<f64>,
    ft: Vec<f64>,
    fs: Vec<f64>,
}

impl ClosedForm {
    fn with_capacity(n: usize) -> Self {
        let v = || Vec::with_capacity(n);
        Self { px: Vec::with_capacity(n), t: v(), a: v(), b: v(), f: v(), ft: v(), fs: v() }
    }
    fn clear(&mut self) {
        for v in [&mut self.t, &mut self.a, &mut self.b] {
            v.clear();
        }
        self.px.clear();
    }
    /// Band pixel `k` at `t`, normal (nx, ny) (its one-uniform case, rare,
    /// left to the caller: `false`).
    #[inline]
    fn push(&mut self, k: usize, t: f64, nx: f64, ny: f64) -> bool {
        let (ax, ay) = (nx.abs(), ny.abs());
        let (a, b) = if ax >= ay { (ax, ay) } else { (ay, ax) };
        if b < ONE_UNIFORM {
            return false;
        }
        self.px.push(k);
        self.t.push(t);
        self.a.push(a);
        self.b.push(b);
        true
    }
    /// Evaluates every pixel pushed at σ.
    fn evaluate(&mut self, sigma: f64) {
        let n = self.t.len();
        let inv_s = 1.0 / sigma;
        for v in [&mut self.f, &mut self.ft, &mut self.fs] {
            v.resize(n, 0.0);
        }
        let (f, ft, fs) = (&mut self.f[..n], &mut self.ft[..n], &mut self.fs[..n]);
        let (t, a, b) = (&self.t[..n], &self.a[..n], &self.b[..n]);
        for i in 0..n {
            (f[i], ft[i], fs[i]) = blurred_coverage_general(t[i], a[i], b[i], sigma, inv_s);
        }
    }
}

/// [`blurred_coverage_fast`] tabulated for one held σ: what the fit
/// evaluates when the PSF is held over frames (tracking, or a PSF the
/// caller gives), in place of the four Φ a pixel otherwise costs. The profile
/// depends on the edge's direction only through the pixel box's
/// projection, whose variance is the same in every direction (1/12) and
/// whose 4th and 6th cumulants are linear in q = a²b²: at large σ it is
/// almost linear in q, at small σ (the box's corners barely blurred) less
/// so, hence linear interpolation between q nodes, 33 from σ 0.2 and
/// more below it ([`table_q_nodes`]). Along t, cubic
/// Hermite interpolation from the value and its derivative at each node
/// (∂²/∂t² from the heat equation, fs/σ), on [-flat, flat] with flat =
/// 0.72 + 4σ, where the fit's profile is not constant. Checked against
/// the closed form in the tests.
#[derive(Debug, Clone)]
pub(crate) struct ProfileTable {
    sigma: f64,
    t0: f64,
    inv_h: f64,
    h: f64,
    nt: usize,
    nq: usize,
    /// (f, ∂f/∂t, ∂f/∂σ) at q node j, t node i: `nodes[j * nt + i]`.
    nodes: Vec<[f64; 3]>,
}

/// q nodes over [0, 1/4] (b = 0 to the diagonal): at small σ the
/// profile's dependence on q is no longer linear, and linear
/// interpolation's error (in 1/nodes²) grows about as σ^-3.5 below 0.2
/// (measured: 4.6e-7 of the contrast at 0.2, 3.0e-6 at 0.13, 4.3e-5 at
/// 0.05 with 33 nodes), hence nodes in σ^-1.75 there.
fn table_q_nodes(sigma: f64) -> usize {
    1 + (32.0 * (0.2 / sigma).powf(1.75).max(1.0)).ceil() as usize
}
/// The t step: the profile's corners (the pixel box's) sharpen as σ falls.
fn table_step(sigma: f64) -> f64 {
    (1.0 / 16.0f64).min(sigma / 8.0)
}
/// Below this σ (the free fit's smallest) the closed form is evaluated.
pub(crate) const TABLE_MIN_SIGMA: f64 = SIGMA_MIN;

impl ProfileTable {
    pub(crate) fn new(sigma: f64) -> Self {
        let flat = 0.72 + 4.0 * sigma;
        let h = table_step(sigma);
        let nt = Self::t_nodes(sigma);
        let nq = table_q_nodes(sigma);
        let mut nodes = Vec::with_capacity(nq * nt);
        for j in 0..nq {
            let q = 0.25 * j as f64 / (nq - 1) as f64;
            // a² + b² = 1, a²b² = q, a ≥ b.
            let root = (1.0 - 4.0 * q).max(0.0).sqrt();
            let (a, b) = ((0.5 * (1.0 + root)).sqrt(), (0.5 * (1.0 - root)).sqrt());
            for i in 0..nt {
                let (f, ft, fs) = blurred_coverage_fast(-flat + i as f64 * h, a, b, sigma);
                nodes.push([f, ft, fs]);
            }
        }
        Self { sigma, t0: -flat, inv_h: 1.0 / h, h, nt, nq, nodes }
    }

    /// t nodes over [-flat, flat].
    fn t_nodes(sigma: f64) -> usize {
        (2.0 * (0.72 + 4.0 * sigma) / table_step(sigma)).ceil() as usize + 2
    }

    /// The t node below t (within [-flat, flat]) and the fraction past it.
    #[inline]
    fn t_node(&self, t: f64) -> (usize, f64) {
        let x = ((t - self.t0) * self.inv_h).max(0.0);
        let i = (x as usize).min(self.nt - 2);
        (i, x - i as f64)
    }

    /// (f, ∂f/∂t) at t (within [-flat, flat]) between q nodes j and j + 1:
    /// what the held fit reads (σ held, its derivative not needed).
    #[inline]
    pub(crate) fn eval_value_slope(&self, t: f64, j: usize, wq: f64) -> (f64, f64) {
        let (i, u) = self.t_node(t);
        let (u2, u3) = (u * u, u * u * u);
        let (h00, h10, h01, h11) = (2.0 * u3 - 3.0 * u2 + 1.0, u3 - 2.0 * u2 + u, 3.0 * u2 - 2.0 * u3, u3 - u2);
        let (hh10, hh11) = (h10 * self.h, h11 * self.h);
        let inv_sigma = 1.0 / self.sigma;
        let at = |j: usize| {
            let (p, n) = (&self.nodes[j * self.nt + i], &self.nodes[j * self.nt + i + 1]);
            let f = h00 * p[0] + hh10 * p[1] + h01 * n[0] + hh11 * n[1];
            // ∂f/∂t from its own Hermite (its derivative known, ∂²f/∂t² =
            // (∂f/∂σ)/σ by the heat equation), more exact than f's slope.
            let ft = h00 * p[1] + hh10 * (p[2] * inv_sigma) + h01 * n[1] + hh11 * (n[2] * inv_sigma);
            (f, ft)
        };
        let (lo, hi) = (at(j), at(j + 1));
        (lo.0 + wq * (hi.0 - lo.0), lo.1 + wq * (hi.1 - lo.1))
    }

    /// The q node below a unit normal (nx, ny) and the weight of the one above.
    #[inline]
    pub(crate) fn q_node(&self, nx: f64, ny: f64) -> (usize, f64) {
        let q = (nx * nx * ny * ny).clamp(0.0, 0.25) * (4.0 * (self.nq - 1) as f64);
        // (q ≥ 0: truncation is the floor, without libm's call.)
        let j = (q as usize).min(self.nq - 2);
        (j, q - j as f64)
    }

    /// [`ProfileTable::eval_value_slope`] and ∂f/∂σ (linear between the
    /// nodes): all the table holds, for its test.
    #[cfg(test)]
    pub(crate) fn eval(&self, t: f64, j: usize, wq: f64) -> (f64, f64, f64) {
        let (f, ft) = self.eval_value_slope(t, j, wq);
        let (i, u) = self.t_node(t);
        let fs = |j: usize| {
            let (p, n) = (&self.nodes[j * self.nt + i], &self.nodes[j * self.nt + i + 1]);
            p[2] + u * (n[2] - p[2])
        };
        let (lo, hi) = (fs(j), fs(j + 1));
        (f, ft, lo + wq * (hi - lo))
    }
}

/// [`blur_fit`]'s horizontal-tap buffers (over 100 kB for a dot's
/// window), taken from this thread's and given back when the fit ends (a
/// fit inside a fit gets a fresh one): allocating one afresh for each dot
/// cost a page fault or a memset. Six channels for the free fit, four
/// with the PSF held.
struct HorizScratch<T: ScratchSlot>(Vec<T>);

trait ScratchSlot: Copy + Default + 'static {
    fn slot() -> &'static std::thread::LocalKey<std::cell::RefCell<Vec<Self>>>;
}

impl ScratchSlot for [f64; 6] {
    fn slot() -> &'static std::thread::LocalKey<std::cell::RefCell<Vec<Self>>> {
        &HORIZ_SCRATCH
    }
}

impl ScratchSlot for [f64; 4] {
    fn slot() -> &'static std::thread::LocalKey<std::cell::RefCell<Vec<Self>>> {
        &HORIZ_SCRATCH_HELD
    }
}

impl<T: ScratchSlot> HorizScratch<T> {
    fn take(len: usize) -> Self {
        let mut v = T::slot().with(|s| std::mem::take(&mut *s.borrow_mut()));
        if v.len() < len {
            v.resize(len, T::default());
        }
        Self(v)
    }
}

impl<T: ScratchSlot> Drop for HorizScratch<T> {
    fn drop(&mut self) {
        let v = std::mem::take(&mut self.0);
        T::slot().with(|s| *s.borrow_mut() = v);
    }
}

thread_local! {
    static HORIZ_SCRATCH: std::cell::RefCell<Vec<[f64; 6]>> = const { std::cell::RefCell::new(Vec::new()) };
    static HORIZ_SCRATCH_HELD: std::cell::RefCell<Vec<[f64; 4]>> = const { std::cell::RefCell::new(Vec::new()) };
    /// The last held σ's table: a camera's PSF is the same frame after frame.
    static PROFILE_TABLE: std::cell::RefCell<Option<std::rc::Rc<ProfileTable>>> = const { std::cell::RefCell::new(None) };
}

/// The table of a held σ, from this thread's cache or built.
fn profile_table(sigma: f64) -> std::rc::Rc<ProfileTable> {
    PROFILE_TABLE.with(|c| {
        let mut c = c.borrow_mut();
        match &*c {
            Some(t) if t.sigma.to_bits() == sigma.to_bits() => t.clone(),
            _ => {
                let t = std::rc::Rc::new(ProfileTable::new(sigma));
                *c = Some(t.clone());
                t
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The exponential the closed form uses, against libm's over the fit's
    /// range and beyond (to -700; below -708 e^x leaves the normal numbers).
    /// Mutation: the Taylor polynomial stopped at r¹¹ is off by 40 ulp: fails.
    #[test]
    fn the_closed_form_s_exponential_is_libm_s_to_2_ulp() {
        let mut worst = 0.0f64;
        for k in 0..200_000 {
            let x = -21.2 * (k as f64 * 0.618_033_988_75).fract() - if k % 10 == 0 { 680.0 * (k as f64 * 0.414_213_562_37).fract() } else { 0.0 };
            let (got, want) = (exp_nonpositive(x), x.exp());
            worst = worst.max(((got - want) / want).abs() / f64::EPSILON);
        }
        assert!(worst <= 2.0, "e^x off by {worst:.2} ulp");
        assert_eq!(exp_nonpositive(0.0), 1.0);
    }

    /// The gathered, vectorised closed form gives each pixel exactly what
    /// the scalar one does (the fit takes the scalar for the one-uniform
    /// case). Mutation: `push` keeping (|nx|, |ny|) unordered: fails.
    #[test]
    fn the_vectorised_closed_form_is_the_scalar_one_to_the_bit() {
        for s in [0.05, 0.16, 0.7, 1.5] {
            let mut cf = ClosedForm::with_capacity(0);
            let mut want = Vec::new();
            for k in 0..1001 {
                let t = (0.72 + 4.0 * s) * (2.0 * (k as f64 * 0.618_033_988_75).fract() - 1.0);
                let ang = std::f64::consts::TAU * (k as f64 * 0.414_213_562_37).fract();
                let (nx, ny) = (ang.cos(), ang.sin());
                if cf.push(k, t, nx, ny) {
                    want.push(blurred_coverage_fast(t, nx.abs(), ny.abs(), s));
                }
            }
            assert!(want.len() > 990, "{} of 1001 in the general form", want.len());
            cf.evaluate(s);
            for (i, w) in want.iter().enumerate() {
                let got = (cf.f[i], cf.ft[i], cf.fs[i]);
                assert!(got.0.to_bits() == w.0.to_bits() && got.1.to_bits() == w.1.to_bits() && got.2.to_bits() == w.2.to_bits(), "σ {s}, pixel {i}: {got:?} vs {w:?}");
            }
        }
    }

    /// Against a direct sum: the pixel split into 400 x 400 cells, each
    /// covered by the Gaussian-blurred half-plane (Φ of its distance).
    /// Mutation: d/dσ of `blurred_coverage_fast`'s one-uniform branch with its
    /// sign swapped (`(pm − pp) / a`) gives +0.184 for −0.184: fails 2e-5.
    #[test]
    fn blurred_coverage_is_the_pixel_integral_of_the_blurred_edge_and_its_derivatives_are_exact() {
        let direct = |t: f64, nx: f64, ny: f64, s: f64| {
            let m = 400;
            let mut acc = 0.0;
            for j in 0..m {
                for i in 0..m {
                    let (u, v) = ((i as f64 + 0.5) / m as f64 - 0.5, (j as f64 + 0.5) / m as f64 - 0.5);
                    acc += crate::bound::normal_cdf((t - (nx * u + ny * v)) / s);
                }
            }
            acc / (m * m) as f64
        };
        for &(t, ang, s) in &[(0.0, 0.3, 0.6), (0.4, 0.0, 0.8), (-0.7, 0.785, 0.5), (1.3, 1.1, 1.5), (-0.2, 0.05, 0.05), (2.0, 0.6, 0.7)] {
            let (nx, ny) = (f64::cos(ang), f64::sin(ang));
            let (f, ft, fs) = blurred_coverage(t, nx.abs(), ny.abs(), s);
            let fast = blurred_coverage_fast(t, nx.abs(), ny.abs(), s);
            assert!((fast.0 - f).abs() < 2e-6 && (fast.1 - ft).abs() < 2e-5 && (fast.2 - fs).abs() < 2e-5, "fast {fast:?} vs {:?}", (f, ft, fs));
            let want = direct(t, nx, ny, s);
            assert!((f - want).abs() < 2e-5, "t {t} angle {ang} σ {s}: {f} vs {want}");
            let h = 1e-5;
            let num_t = (blurred_coverage(t + h, nx.abs(), ny.abs(), s).0 - blurred_coverage(t - h, nx.abs(), ny.abs(), s).0) / (2.0 * h);
            let num_s = (blurred_coverage(t, nx.abs(), ny.abs(), s + h).0 - blurred_coverage(t, nx.abs(), ny.abs(), s - h).0) / (2.0 * h);
            assert!((ft - num_t).abs() < 1e-6 && (fs - num_s).abs() < 1e-6, "t {t} angle {ang} σ {s}: d/dt {ft} vs {num_t}, d/dσ {fs} vs {num_s}");
        }
        // The held σ's table (used from TABLE_MIN_SIGMA): what it tabulates
        // (the fast closed form, checked above) to 1e-6 (1 + σ) of the
        // contrast, a ten-thousandth of a grey level's noise. Mutation: q
        // nodes in σ^-1 below 0.2 instead of σ^-1.75 give 3.0e-6 at σ
        // 0.05: fails.
        for s in [TABLE_MIN_SIGMA, 0.08, 0.1, 0.13, 0.16, 0.2, 0.25, 0.3, 0.4, 0.6, 1.0, 1.5, 2.2] {
            let tb = ProfileTable::new(s);
            let flat = 0.72 + 4.0 * s;
            let (mut worst_f, mut worst_t, mut worst_s) = (0.0f64, 0.0f64, 0.0f64);
            for k in 0..4000 {
                let t = -flat + 2.0 * flat * (k as f64 * 0.618_033_988_75).fract();
                let ang = std::f64::consts::FRAC_PI_2 * (k as f64 * 0.414_213_562_37).fract();
                let (nx, ny) = (ang.cos(), ang.sin());
                let (j, w) = tb.q_node(nx, ny);
                let got = tb.eval(t, j, w);
                let want = blurred_coverage_fast(t, nx.abs(), ny.abs(), s);
                worst_f = worst_f.max((got.0 - want.0).abs());
                worst_t = worst_t.max((got.1 - want.1).abs() * s);
                worst_s = worst_s.max((got.2 - want.2).abs() * s);
            }
            assert!(worst_f < 1e-6 * (1.0 + s) && worst_t < 1e-5 && worst_s < 2e-3, "σ {s}: table off by {worst_f:.2e} (f), {worst_t:.2e} (σ ∂f/∂t), {worst_s:.2e} (σ ∂f/∂σ)");
        }
        // As σ vanishes it is the sharp edge's exact pixel area.
        for &(d, a, b) in &[(0.1, 0.9, 0.43589), (-0.3, 0.8, 0.6), (0.6, 1.0, 0.0)] {
            let sharp = pixel_coverage(d, a, b).0;
            let blurred = blurred_coverage(-d, a, b, 1e-3).0;
            assert!((sharp - blurred).abs() < 1e-3, "{sharp} vs {blurred}");
        }
    }
}
