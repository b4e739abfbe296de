//! The dot's edge: how wide it is spread (blur), the area a straight edge
//! covers of a pixel, and the maximum-likelihood fit of a sharp edge.

use jointfree_scene::GrayImage;
use nalgebra::{Matrix2, Point2};

use super::ring::{iceil, ifloor, span, Levels, RingWindow};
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


/// How far beyond the pixels a sharp edge would cross the dot's edge still
/// shows, px: the first 0.5 px step, inside and outside together, whose mean
/// coverage deficit is below 1 %.
pub(super) fn edge_extent(win: &RingWindow<'_>, b_ax: f64, pol: f64, levels: &Levels) -> f64 {
    // A sharp edge settles in the first steps: look there first, over a
    // quarter of the pixels, and further only when it does not.
    edge_extent_bins(win, b_ax, pol, levels, 2)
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
            let bgv = levels.plate(x as f64, y as f64);
            let c = pol * (data[(y * w + x) as usize] as f64 - bgv) / (pol * (levels.dot(x as f64, y as f64) - bgv)).max(1e-9);
            sum[k] += if d > 0.0 { c } else { 1.0 - c };
            cnt[k] += 1;
        }
    }
    (0..bins).find(|&k| cnt[k] >= 4 && sum[k] / (cnt[k] as f64) < 0.01).map(|k| k as f64 * STEP)
}
