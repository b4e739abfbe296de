//! Dot detection: a decimated image, a local-mean (adaptive) threshold,
//! connected components with their moments, shape filters, then the
//! sub-pixel refinement of each candidate at full resolution.

use jointfree_scene::{GrayImage, Polarity};
use nalgebra::{Matrix2, Point2};

use crate::centroid::{CentroidParams, DotRefusal, Ellipse, RefinedDot, MAX_EDGE_SPREAD_PX};
use crate::VisionError;

/// Parameters of [`detect_dots`].
#[derive(Debug, Clone, PartialEq)]
pub struct DotParams {
    /// Dark dots on a light plate, or bright dots on a dark one.
    pub polarity: Polarity,
    /// Decimation of the coarse search image (1, 2, 4, ...); dots must be a
    /// few coarse pixels wide. 0: choose from `min_radius_px`.
    pub decimation: u32,
    /// Smallest and largest dot radius searched for, px.
    pub min_radius_px: f64,
    pub max_radius_px: f64,
    /// Largest ratio of an ellipse's axes (a disc seen at 80° gives 5.8).
    pub max_aspect: f64,
    /// Side of the local-mean window, as a fraction of the image width.
    pub window_fraction: f64,
    /// Refinement of each candidate.
    pub centroid: CentroidParams,
}

impl Default for DotParams {
    fn default() -> Self {
        Self {
            polarity: Polarity::Dark,
            decimation: 0,
            min_radius_px: 6.0,
            max_radius_px: 200.0,
            max_aspect: 6.0,
            window_fraction: 0.125,
            centroid: CentroidParams::default(),
        }
    }
}

/// What [`detect_dots`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    pub dots: Vec<RefinedDot>,
    pub diagnostics: DetectionDiagnostics,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct DetectionDiagnostics {
    pub decimation: u32,
    /// Connected components in the coarse threshold image.
    pub components: usize,
    /// Components that passed the coarse shape filters.
    pub candidates: usize,
    /// Candidates the sub-pixel refinement refused, by reason (among them
    /// [`DotRefusal::Blurred`]: dots whose edge is spread beyond
    /// [`MAX_EDGE_SPREAD_PX`], an image out of focus).
    pub refused: Refusals,
    /// Median of the dots' measured pixel noise σ, grey levels.
    pub noise_sigma: f64,
}

impl DetectionDiagnostics {
    /// Candidates the sub-pixel refinement refused, for any reason.
    pub fn rejected(&self) -> usize {
        self.refused.total()
    }
}

/// How many candidates each [`DotRefusal`] turned away.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Refusals([usize; DotRefusal::ALL.len()]);

impl Refusals {
    pub fn count(&self, reason: DotRefusal) -> usize {
        self.0[reason as usize]
    }
    pub fn add(&mut self, reason: DotRefusal) {
        self.0[reason as usize] += 1;
    }
    pub fn total(&self) -> usize {
        self.0.iter().sum()
    }
    /// The reasons that refused at least one dot, with their counts.
    pub fn iter(&self) -> impl Iterator<Item = (DotRefusal, usize)> + '_ {
        DotRefusal::ALL.into_iter().map(|r| (r, self.count(r))).filter(|&(_, n)| n > 0)
    }
}

/// "3 cut by the image border, 1 too blurred" (empty when none).
impl std::fmt::Display for Refusals {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (k, (r, n)) in self.iter().enumerate() {
            write!(f, "{}{n} {r}", if k > 0 { ", " } else { "" })?;
        }
        Ok(())
    }
}

pub(crate) fn check_image(image: &GrayImage) -> Result<(), VisionError> {
    let n = image.width as usize * image.height as usize;
    if image.data.len() != n || n == 0 {
        return Err(VisionError::ImageData { expected: n, found: image.data.len() });
    }
    Ok(())
}

fn auto_decimation(min_radius_px: f64) -> u32 {
    if min_radius_px >= 5.0 {
        4
    } else if min_radius_px >= 3.0 {
        2
    } else {
        1
    }
}

/// Finds the dots of `params.polarity` in an image: their sub-pixel
/// centroids, sizes and noise covariances. Blobs that are not dots (plate
/// edges, shapes that are not ellipses, dots cut by the border) are left out.
pub fn detect_dots(image: &GrayImage, params: &DotParams) -> Result<Detection, VisionError> {
    check_image(image)?;
    let d = if params.decimation == 0 { auto_decimation(params.min_radius_px) } else { params.decimation } as usize;
    let (w, h) = (image.width as usize, image.height as usize);
    let (cw, ch) = (w / d, h / d);
    if cw < 4 || ch < 4 {
        return Err(VisionError::TooFewDots { found: 0, needed: crate::MIN_DOTS });
    }
    // Coarse image: the sum of d pixels along the middle row of each d x d
    // block. (Buffers are filled, never zeroed first: zeroing them cost a
    // sixth of the detection.)
    let mut coarse: Vec<u32> = Vec::with_capacity(cw * ch);
    let row_off = d / 2;
    let coarse_src = |cy: usize| &image.data[(cy * d + row_off) * w..(cy * d + row_off) * w + cw * d];
    for cy in 0..ch {
        if cy + AHEAD < ch {
            crate::centroid::prefetch_row(coarse_src(cy + AHEAD));
        }
        coarse_row(coarse_src(cy), &mut coarse, d);
    }
    let half = ((params.window_fraction * w as f64 / d as f64) / 2.0).max(3.0) as usize;
    let pol: i64 = match params.polarity {
        Polarity::Bright => 1,
        Polarity::Dark => -1,
    };
    // pol (v - mean) > half the least contrast, in coarse sums (d pixels).
    let thr = Threshold { fraction: 0.5 * params.centroid.min_contrast * d as f64, full_scale: image.max_value as i64 };
    // Whether every product, box sum and threshold of the unclipped windows
    // fits 31 bits (a coarse value is at most d full-scale pixels).
    let full_area = ((2 * half + 1) as i64).pow(2);
    let full_box = (image.max_value as i64) * d as i64 * full_area;
    let narrow = full_box < i32::MAX as i64 && thr.at(full_area).abs() < i32::MAX as i64;
    let mask = threshold_mask(&coarse, cw, ch, half, pol, thr, narrow);
    let comps = components(&mask, cw, ch);
    let mut diag = DetectionDiagnostics { decimation: d as u32, components: comps.len(), ..Default::default() };
    let df = d as f64;
    let min_area = (std::f64::consts::PI * (params.min_radius_px / df).powi(2) * 0.5).max(2.0);
    let max_area = std::f64::consts::PI * (params.max_radius_px / df).powi(2);
    let mut dots: Vec<RefinedDot> = Vec::new();
    // Blurred images: the first dot to fit the point-spread function gives
    // the frame's, which the rest hold (it is the camera's, and holding it
    // makes each fit several times cheaper). A second dot's fit, their
    // median, cost a tenth of detection and changed nothing measurable
    // (foreign-b's redrawn folders: under 0.3 %, far inside 4 sd of their
    // mean; every figure of the default scenario was measured again).
    let mut local = params.clone();
    // Once the PSF is known, a frame whose brightness field is still to be
    // fitted measures its dots again with it (below): their first pass is
    // one pass of the edge band, for a start and the ring's plate, and the
    // edge fit runs once a dot. The edge band's width is the first dot's
    // (it is the PSF's, as the PSF is the camera's): measuring it on every
    // dot, and passing again until the centroid settled, was half the
    // first pass's cost and is what the second pass does anyway.
    let second_pass_possible = params.centroid.method == crate::CentroidMethod::EdgeModel && params.centroid.illumination.is_none();
    // The dots whose first pass stopped there.
    let mut unfinished = Vec::new();
    let mut inits = Vec::new();
    for c in &comps {
        let n = c.n as f64;
        if n < min_area || n > max_area {
            continue;
        }
        if c.x0 == 0 || c.y0 == 0 || c.x1 + 1 >= cw || c.y1 + 1 >= ch {
            continue;
        }
        let mx = c.sx / n;
        let my = c.sy / n;
        let mom = Matrix2::new(c.sxx / n - mx * mx + 1.0 / 12.0, c.sxy / n - mx * my, c.sxy / n - mx * my, c.syy / n - my * my + 1.0 / 12.0);
        let e = mom.symmetric_eigenvalues();
        let (lmax, lmin) = (e[0].max(e[1]), e[0].min(e[1]));
        if lmin <= 0.0 || (lmax / lmin).sqrt() > params.max_aspect {
            continue;
        }
        // Filled ellipse: area = 4 pi sqrt(det); coarse pixels are crude, so be lenient.
        let fill = n / (4.0 * std::f64::consts::PI * (lmax * lmin).sqrt());
        if !(0.55..=1.5).contains(&fill) {
            continue;
        }
        diag.candidates += 1;
        inits.push(Ellipse {
            center: Point2::new(mx * df + (df - 1.0) / 2.0, my * df + row_off as f64),
            moments: mom * (df * df),
        });
    }
    for (k, &init) in inits.iter().enumerate() {
        // (The first pass allows for the coarse position's pixel.)
        crate::centroid::prefetch_ahead(image, k, |j| inits.get(j).copied(), df);
        let defer = second_pass_possible && local.centroid.psf.is_some();
        match refine_candidate_with(image, &init, df + 1.0, &local, !defer) {
            Ok(r) => {
                if local.centroid.psf.is_none() && r.psf.is_some() {
                    local.centroid.psf = r.psf;
                    local.centroid.tabulate_psf = false;
                    local.centroid.edge_extra_px = local.centroid.edge_extra_px.or(Some(r.edge_extra_px));
                }
                if defer {
                    unfinished.push(r.centroid);
                }
                dots.push(r)
            }
            Err(why) => diag.refused.add(why),
        }
    }
    // The same dot reached from two components: keep one.
    dots.sort_by(|a, b| b.area.total_cmp(&a.area));
    let mut kept: Vec<RefinedDot> = Vec::with_capacity(dots.len());
    for dot in dots {
        if kept.iter().all(|k| (k.centroid - dot.centroid).norm() > 1.0) {
            kept.push(dot);
        }
    }
    // The frame's brightness from every dot's ring; where it varies (a
    // vignetted or unevenly lit plate), the dots are measured again with
    // their slopes from it (`centroid/illumination.rs`); where it does not,
    // only the dots whose first pass stopped short are.
    if second_pass_possible {
        let plates: Vec<_> = kept.iter().filter_map(|k| k.plate).collect();
        let field = crate::Illumination::fit(&plates);
        local.centroid.illumination = field;
        let again: Vec<usize> = (0..kept.len()).filter(|&i| field.is_some() || unfinished.contains(&kept[i].centroid)).collect();
        // A dot whose first pass was only a start and whose second pass is
        // refused has no measurement: it is refused too, not kept at its start.
        let mut unmeasured = Vec::new();
        for (n, &i) in again.iter().enumerate() {
            crate::centroid::prefetch_ahead(image, n, |j| again.get(j).map(|&d| Ellipse { center: kept[d].centroid, moments: kept[d].moments }), 0.0);
            let k = &mut kept[i];
            // From where the first pass left it, with its edge width (as
            // tracking does): the passes that found them are not repeated.
            let mut one = local.clone();
            one.centroid.edge_extra_px = one.centroid.edge_extra_px.or(Some(k.edge_extra_px));
            let init = Ellipse { center: k.centroid, moments: k.moments };
            match refine_candidate(image, &init, 1.0, &one) {
                Ok(r) => *k = r,
                Err(why) if unfinished.contains(&k.centroid) => {
                    diag.refused.add(why);
                    unmeasured.push(i);
                }
                // (Measured in full by its first pass: that result stands.)
                Err(_) => {}
            }
        }
        // (In ascending order, as `again`: removed from the back.)
        for &i in unmeasured.iter().rev() {
            kept.remove(i);
        }
    }
    let mut sig: Vec<f64> = kept.iter().map(|k| k.noise_sigma).collect();
    sig.sort_by(f64::total_cmp);
    diag.noise_sigma = sig.get(sig.len() / 2).copied().unwrap_or(0.0);
    Ok(Detection { dots: kept, diagnostics: diag })
}

/// The threshold of the coarse mask: `fraction` of the full scale (an
/// image's largest level), in coarse levels.
#[derive(Debug, Clone, Copy)]
struct Threshold {
    fraction: f64,
    full_scale: i64,
}

impl Threshold {
    /// The threshold times a window's area, rounded down, exactly: for an
    /// integer sum, `sum > at(area)` if and only if sum > fraction ·
    /// full_scale · area. Exact, so that an image's levels scaled with its
    /// full scale (an 8-bit image as 16 bits: times 257) give the same mask
    /// (rounded to a whole level it was 2 % off on 8-bit images, and the
    /// two copies' dots started from different places).
    fn at(&self, area: i64) -> i64 {
        let bits = self.fraction.to_bits();
        let exp = ((bits >> 52) & 0x7ff) as i32;
        if exp == 0x7ff {
            // (Not finite: nothing stands out.)
            return i64::MAX;
        }
        // fraction = ±m 2^e exactly.
        let frac = (bits & ((1u64 << 52) - 1)) as i128;
        let (m, e) = if exp == 0 { (frac, -1074) } else { (frac | (1 << 52), exp - 1075) };
        let p = if bits >> 63 == 1 { -m } else { m } * (self.full_scale as i128 * area as i128);
        if e >= 0 {
            // (A fraction of 2^52 or more: nothing stands out, or all does.)
            return if p > 0 {
                i64::MAX
            } else if p < 0 {
                i64::MIN
            } else {
                0
            };
        }
        // An arithmetic shift rounds towards -∞.
        let v = if e > -127 { p >> (-e) } else if p < 0 { -1 } else { 0 };
        v.clamp(i64::MIN as i128, i64::MAX as i128) as i64
    }
}

/// The coarse pixels that stand out from the mean of their (2 half + 1)²
/// window (clipped at the borders) by more than `thr`, on the side `pol`
/// (1: brighter, -1: darker): 1, else 0, row after row. `narrow`: every
/// product c · area, box sum and threshold of an unclipped window is below
/// 2^31, and the hot loop runs in 32 bits (the same integers).
fn threshold_mask(coarse: &[u32], cw: usize, ch: usize, half: usize, pol: i64, thr: Threshold, narrow: bool) -> Vec<u8> {
    // The local box sums (exact integers) from running column sums over the
    // window's rows and, per row, their prefix sums: the memory of one row.
    let mut col = vec![0u64; cw];
    for r in 0..(half + 1).min(ch) {
        for (c, &v) in col.iter_mut().zip(&coarse[r * cw..(r + 1) * cw]) {
            *c += v as u64;
        }
    }
    let mut pre = vec![0u64; cw + 1];
    let (mut border_rows, mut border_thr) = (-1i64, Vec::with_capacity(2 * half + 2));
    let mut mask: Vec<u8> = Vec::with_capacity(cw * ch);
    for y in 0..ch {
        if y > 0 {
            if y + half < ch {
                for (c, &v) in col.iter_mut().zip(&coarse[(y + half) * cw..(y + half + 1) * cw]) {
                    *c += v as u64;
                }
            }
            if y > half {
                for (c, &v) in col.iter_mut().zip(&coarse[(y - half - 1) * cw..(y - half) * cw]) {
                    *c -= v as u64;
                }
            }
        }
        let mut acc = 0u64;
        for (p, &c) in pre[1..].iter_mut().zip(&col) {
            acc += c;
            *p = acc;
        }
        let rows = ((y + half + 1).min(ch) - y.saturating_sub(half)) as i64;
        let crow = &coarse[y * cw..(y + 1) * cw];
        // The clipped windows' thresholds by width (`rows` changes only in
        // the first and last rows).
        if rows != border_rows {
            border_rows = rows;
            border_thr.clear();
            border_thr.extend((0..=2 * half + 1).map(|width| thr.at(rows * width as i64)));
        }
        let test = |x: usize, x0: usize, x1: usize| {
            let area = rows * (x1 - x0) as i64;
            (pol * (crow[x] as i64 * area - (pre[x1] - pre[x0]) as i64) > border_thr[x1 - x0]) as u8
        };
        // The window is clipped only near the borders; in between its area
        // is constant and the loop runs without clamping (the hot loop).
        let (lo, hi) = (half.min(cw), cw.saturating_sub(half + 1).max(half.min(cw)));
        let span = 2 * half + 1;
        let area = rows * span as i64;
        let ta = border_thr[span];
        mask.extend((0..lo).map(|x| test(x, 0, (x + half + 1).min(cw))));
        // pol (c area - box) > ta, with the sign taken out of the loop.
        // (Empty when the window is wider than the image.)
        if hi > lo {
            let unclipped = crow[lo..hi].iter().zip(&pre[lo - half + span..hi - half + span]).zip(&pre[lo - half..hi - half]);
            if narrow {
                // The same integers in 32 bits (the box sum from the low
                // halves of its prefix sums, exact below 2^31): the vector
                // units multiply eight at a time, where 64-bit products go
                // one by one.
                let (area, ta) = (area as i32, ta as i32);
                if pol > 0 {
                    mask.extend(unclipped.map(|((&c, &a), &b)| (c as i32 * area - (a as u32).wrapping_sub(b as u32) as i32 > ta) as u8));
                } else {
                    mask.extend(unclipped.map(|((&c, &a), &b)| ((a as u32).wrapping_sub(b as u32) as i32 - c as i32 * area > ta) as u8));
                }
            } else if pol > 0 {
                mask.extend(unclipped.map(|((&c, &a), &b)| (c as i64 * area - (a - b) as i64 > ta) as u8));
            } else {
                mask.extend(unclipped.map(|((&c, &a), &b)| ((a - b) as i64 - c as i64 * area > ta) as u8));
            }
        }
        mask.extend((hi..cw).map(|x| test(x, x.saturating_sub(half), cw.min(x + half + 1))));
    }
    mask
}

/// Rows of the coarse image asked for before their turn.
const AHEAD: usize = 4;

/// One row of the coarse image: sums of `d` adjacent pixels (the common
/// decimations unrolled: the generic loop was most of the detection's
/// fixed cost).
fn coarse_row(row: &[u16], out: &mut Vec<u32>, d: usize) {
    match d {
        4 => out.extend(row.chunks_exact(4).map(|c| c[0] as u32 + c[1] as u32 + c[2] as u32 + c[3] as u32)),
        2 => out.extend(row.chunks_exact(2).map(|c| c[0] as u32 + c[1] as u32)),
        1 => out.extend(row.iter().map(|&v| v as u32)),
        _ => out.extend(row.chunks_exact(d).map(|c| c.iter().map(|&v| v as u32).sum::<u32>())),
    }
}

/// One candidate refined at full resolution and judged: its dot, or why not.
fn refine_candidate(image: &GrayImage, init: &Ellipse, init_uncertainty_px: f64, params: &DotParams) -> Result<RefinedDot, DotRefusal> {
    refine_candidate_with(image, init, init_uncertainty_px, params, true)
}

/// [`refine_candidate`]; `edge_model_fit` as in `refine_dot_with`.
fn refine_candidate_with(image: &GrayImage, init: &Ellipse, init_uncertainty_px: f64, params: &DotParams, edge_model_fit: bool) -> Result<RefinedDot, DotRefusal> {
    let r = crate::centroid::refine_dot_with(image, init, params.polarity, init_uncertainty_px, &params.centroid, edge_model_fit)?;
    // Its edge profile never settled: no centroid model holds, so no
    // centroid (a pose from it was off by many σ).
    if r.edge_extra_px >= MAX_EDGE_SPREAD_PX {
        return Err(DotRefusal::Blurred);
    }
    if !plausible(&r, params) {
        return Err(DotRefusal::Implausible);
    }
    Ok(r)
}

fn plausible(r: &RefinedDot, params: &DotParams) -> bool {
    let e = Ellipse { center: r.centroid, moments: r.moments };
    let (a, b) = e.semi_axes();
    let fill = r.area / e.area();
    b >= 0.5 * params.min_radius_px.min(3.0) && a <= params.max_radius_px && a / b <= params.max_aspect && (0.8..=1.25).contains(&fill)
}

pub(crate) struct Component {
    pub n: u32,
    pub sx: f64,
    pub sy: f64,
    pub sxx: f64,
    pub sxy: f64,
    pub syy: f64,
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

/// 8-connected components of a mask (1: set, 0: not) by runs and
/// union-find, with moments.
pub(crate) fn components(mask: &[u8], w: usize, h: usize) -> Vec<Component> {
    struct Run {
        y: usize,
        x0: usize,
        x1: usize,
        label: usize,
    }
    let mut runs: Vec<Run> = Vec::new();
    let mut parent: Vec<usize> = Vec::new();
    fn find(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    let mut prev_start = 0usize;
    for y in 0..h {
        let row = &mask[y * w..(y + 1) * w];
        let cur_start = runs.len();
        let mut x = 0;
        while x < w {
            // Most of the mask is empty: skip it eight pixels at a time.
            while let Some(word) = row.get(x..x + 8) {
                if word.iter().any(|&b| b != 0) {
                    break;
                }
                x += 8;
            }
            if x >= w {
                break;
            }
            if row[x] == 0 {
                x += 1;
                continue;
            }
            let x0 = x;
            while x < w && row[x] != 0 {
                x += 1;
            }
            let x1 = x - 1;
            let label = parent.len();
            parent.push(label);
            // Union with overlapping runs of the previous row (8-connected).
            for r in &runs[prev_start..cur_start] {
                if r.x1 + 1 >= x0 && r.x0 <= x1 + 1 {
                    let a = find(&mut parent, r.label);
                    let b = find(&mut parent, label);
                    if a != b {
                        parent[a.max(b)] = a.min(b);
                    }
                }
            }
            runs.push(Run { y, x0, x1, label });
        }
        prev_start = cur_start;
    }
    let mut index = vec![usize::MAX; parent.len()];
    let mut out: Vec<Component> = Vec::new();
    for r in &runs {
        let root = find(&mut parent, r.label);
        if index[root] == usize::MAX {
            index[root] = out.len();
            out.push(Component { n: 0, sx: 0.0, sy: 0.0, sxx: 0.0, sxy: 0.0, syy: 0.0, x0: r.x0, y0: r.y, x1: r.x1, y1: r.y });
        }
        let c = &mut out[index[root]];
        let n = (r.x1 - r.x0 + 1) as f64;
        let (a, b) = (r.x0 as f64, r.x1 as f64);
        let s1 = (a + b) * n / 2.0;
        let s2 = (b * (b + 1.0) * (2.0 * b + 1.0) - (a - 1.0) * a * (2.0 * a - 1.0)) / 6.0;
        let y = r.y as f64;
        c.n += n as u32;
        c.sx += s1;
        c.sy += n * y;
        c.sxx += s2;
        c.sxy += s1 * y;
        c.syy += n * y * y;
        c.x0 = c.x0.min(r.x0);
        c.x1 = c.x1.max(r.x1);
        c.y0 = c.y0.min(r.y);
        c.y1 = c.y1.max(r.y);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The threshold mask, in 32 bits and in 64, against each window's sum
    /// taken pixel by pixel (clipped at the borders), on both sides, with
    /// values up to the largest the 32-bit path admits, and the threshold
    /// exactly. Mutation: the 32-bit path's area one short, every window a
    /// row short, or the threshold rounded to the nearest level: fails.
    #[test]
    fn the_threshold_mask_is_each_window_s_sum() {
        let (cw, ch, half) = (37usize, 23usize, 4usize);
        let area_max = ((2 * half + 1) * (2 * half + 1)) as u64;
        // The largest coarse value whose window products stay below 2^31,
        // and an 8-bit image's at a decimation of 4 (where rounding the
        // threshold to a whole level moves it by a few %).
        let c_big = (i32::MAX as u64 / area_max - 1) as u32;
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for round in 0..12 {
            let c_max = if round < 6 { c_big } else { 4 * 255 };
            let pol = if round % 2 == 0 { 1 } else { -1 };
            // Uniform over [0, c_max]: many windows near the threshold.
            let coarse: Vec<u32> = (0..cw * ch).map(|_| (next() % (c_max as u64 + 1)) as u32).collect();
            // Fractions that are no whole level (nor a binary fraction).
            let fraction = [0.1251, 0.2003, 0.1637][(round / 2) % 3];
            let thr = Threshold { fraction, full_scale: c_max as i64 };
            // The fraction exactly, in 2^-60 (it is at least 2^-8).
            let want: Vec<u8> = (0..cw * ch)
                .map(|k| {
                    let (x, y) = (k % cw, k / cw);
                    let (x0, x1, y0, y1) = (x.saturating_sub(half), (x + half).min(cw - 1), y.saturating_sub(half), (y + half).min(ch - 1));
                    let area = ((x1 - x0 + 1) * (y1 - y0 + 1)) as i64;
                    let sum: i64 = (y0..=y1).flat_map(|yy| (x0..=x1).map(move |xx| (xx, yy))).map(|(xx, yy)| coarse[yy * cw + xx] as i64).sum();
                    (((pol * (coarse[k] as i64 * area - sum)) as i128) << 60 > (fraction * 2f64.powi(60)) as i128 * (c_max as i128 * area as i128)) as u8
                })
                .collect();
            let set = want.iter().filter(|&&m| m == 1).count();
            assert!(set > 10 && set < cw * ch - 10, "round {round}: {set} set: the test's values do not exercise the threshold");
            for narrow in [true, false] {
                assert_eq!(threshold_mask(&coarse, cw, ch, half, pol, thr, narrow), want, "round {round}, narrow {narrow}");
            }
        }
    }

    /// A dark disc of radius `r` at (x0, y0) on a light plate, its edge
    /// blurred by a Gaussian of σ `blur` px (0: sharp), 16-bit.
    fn disc(size: u32, x0: f64, y0: f64, r: f64, blur: f64) -> GrayImage {
        let n = size as usize;
        let ss = 8;
        let mut cov = vec![0.0f64; n * n];
        for (k, c) in cov.iter_mut().enumerate() {
            let (x, y) = ((k % n) as f64, (k / n) as f64);
            let mut inside = 0;
            for j in 0..ss {
                for i in 0..ss {
                    let px = x - 0.5 + (i as f64 + 0.5) / ss as f64;
                    let py = y - 0.5 + (j as f64 + 0.5) / ss as f64;
                    inside += usize::from((px - x0).powi(2) + (py - y0).powi(2) <= r * r);
                }
            }
            *c = inside as f64 / (ss * ss) as f64;
        }
        if blur > 0.0 {
            let half = (4.0 * blur).ceil() as i64;
            let kernel: Vec<f64> = (-half..=half).map(|d| (-(d * d) as f64 / (2.0 * blur * blur)).exp()).collect();
            let norm: f64 = kernel.iter().sum();
            let pass = |src: &[f64], step: usize| -> Vec<f64> {
                (0..n * n)
                    .map(|k| {
                        let pos = (k / step) % n;
                        kernel
                            .iter()
                            .enumerate()
                            .map(|(t, w)| {
                                let q = (pos as i64 + t as i64 - half).clamp(0, n as i64 - 1) as usize;
                                w * src[k - pos * step + q * step]
                            })
                            .sum::<f64>()
                            / norm
                    })
                    .collect()
            };
            cov = pass(&pass(&cov, 1), n);
        }
        let mut img = GrayImage::new(size, size, 65535);
        for (v, c) in img.data.iter_mut().zip(&cov) {
            *v = ((0.85 + (0.10 - 0.85) * c) * 65535.0).round() as u16;
        }
        img
    }

    fn candidate(x0: f64, y0: f64, r: f64) -> Ellipse {
        Ellipse { center: Point2::new(x0.round() + 0.4, y0.round() - 0.3), moments: Matrix2::identity() * (r * r / 4.0) }
    }

    /// Mutation: the spread edge not refused (no `MAX_EDGE_SPREAD_PX` check in
    /// `refine_candidate`) measures the σ 5 px dot: fails.
    #[test]
    fn a_refused_dot_says_why() {
        let params = DotParams::default();
        // Sharp: measured.
        let img = disc(128, 64.3, 63.8, 20.0, 0.0);
        let dot = refine_candidate(&img, &candidate(64.3, 63.8, 20.0), 2.0, &params).expect("a sharp dot is measured");
        assert!((dot.centroid - Point2::new(64.3, 63.8)).norm() < 0.01, "{:?}", dot.centroid);
        // Out of focus: its edge never settles.
        let img = disc(128, 64.3, 63.8, 20.0, 5.0);
        assert_eq!(refine_candidate(&img, &candidate(64.3, 63.8, 20.0), 2.0, &params).map(|d| d.edge_extra_px), Err(DotRefusal::Blurred));
        // Its ring leaves the image.
        let img = disc(128, 12.3, 63.8, 8.0, 0.0);
        assert_eq!(refine_candidate(&img, &candidate(12.3, 63.8, 8.0), 2.0, &params).map(|d| d.centroid), Err(DotRefusal::CutByBorder));
        // A plain plate.
        let img = disc(128, -100.0, -100.0, 8.0, 0.0);
        assert_eq!(refine_candidate(&img, &candidate(64.0, 64.0, 8.0), 2.0, &params).map(|d| d.centroid), Err(DotRefusal::LowContrast));
        // And counted so.
        let mut r = Refusals::default();
        r.add(DotRefusal::Blurred);
        r.add(DotRefusal::CutByBorder);
        r.add(DotRefusal::Blurred);
        assert_eq!((r.total(), r.count(DotRefusal::Blurred)), (3, 2));
        assert_eq!(r.to_string(), "1 cut by the image border, 2 too blurred");
    }

    /// Mutation: runs joined 4-connected (`r.x1 >= x0 && r.x0 <= x1` in
    /// `components`) splits the diagonal chain into 4: 5 components, fails.
    #[test]
    fn components_count_shapes_and_moments() {
        let (w, h) = (20, 10);
        let mut m = vec![0u8; w * h];
        for y in 2..5 {
            for x in 3..7 {
                m[y * w + x] = 1;
            }
        }
        // A diagonal chain: 8-connected, one component.
        for k in 0..4 {
            m[(5 + k) * w + 12 + k] = 1;
        }
        let c = components(&m, w, h);
        assert_eq!(c.len(), 2);
        let r = c.iter().find(|c| c.n == 12).expect("rectangle");
        assert!((r.sx / 12.0 - 4.5).abs() < 1e-12 && (r.sy / 12.0 - 3.0).abs() < 1e-12);
        assert!((r.sxx / 12.0 - 4.5 * 4.5 - 1.25).abs() < 1e-12);
        assert_eq!(c.iter().find(|c| c.n == 4).map(|c| (c.x0, c.y1)), Some((12, 8)));
    }
}
