//! Which pattern dot each detected dot is.
//!
//! Hypotheses pair a triangle of neighbouring dots in the image with a
//! triangle of neighbouring dots of the pattern, of the orientation that
//! `viewed_from` allows (the mirror match is never tried). The affine map of
//! the pair predicts the nearby dots; a hypothesis that finds them grows by
//! homography to the whole pattern. Matches count only when position and
//! size agree (a marker dot of another radius breaks the symmetry of a
//! grid), and a match must predict the dots' own size (a grid's diagonal
//! sub-lattice fits the positions of a corner of it, at half the area).
//! The best hypothesis must beat every conflicting one, otherwise the
//! answer is [`VisionError::Ambiguous`], never a guess; a previous pose
//! (`prior`) settles ties and, when it predicts well, skips the search.
//! Contenders are also told apart by the dots one of them matches just
//! outside another's outline, and by dots predicted on clear plate where
//! none is. A matched dot that an occluder's edge cuts keeps its identity
//! and is left out of the pose.

use jointfree_scene::{Camera, GrayImage, Pattern};
use nalgebra::{Isometry3, Matrix2, Matrix3, Point2, Point3, Vector2};

use crate::centroid::RefinedDot;
use crate::evidence::{clear_plate, distort_disc, PlateLevel};
use crate::geometry::{apply_homography, fit_homography, homography_jacobian};
use crate::pose::IdentifiedDot;
use crate::VisionError;

mod symmetry;
use symmetry::symmetric_matches;

/// Parameters of [`identify`].
#[derive(Debug, Clone, PartialEq)]
pub struct IdentifyParams {
    /// A predicted dot matches a detected one within this fraction of the
    /// local dot spacing.
    pub position_tolerance: f64,
    /// Largest |ln(measured area / predicted area)|, relative to the median.
    pub size_tolerance: f64,
    /// Largest |ln(median measured area / predicted area)| of a match. The
    /// area is the dot's coverage, unbiased by blur, so a right match has
    /// a ratio near 1; a match that puts the dots on a sub-lattice of the
    /// pattern (a grid's diagonals, every other dot) predicts them half or
    /// twice their size or less. ln √2 lies halfway.
    pub scale_tolerance: f64,
    /// Image triangles tried before giving up.
    pub max_seeds: usize,
    /// Largest difference (Frobenius, unit-determinant moments) between a
    /// dot's measured ellipse shape and the one the match predicts.
    pub shape_tolerance: f64,
    /// A matched dot is used for the pose only when its shape agrees with
    /// the match's this closely (as `shape_tolerance`). Whole dots agree to
    /// 0.001-0.003 on the renders; one that an occluder's edge cuts by a
    /// tenth of its area is about 0.1 off, and its centroid by a good part
    /// of a pixel.
    pub whole_shape_tolerance: f64,
    /// A conflicting match whose score is within this of the best one's
    /// contends with it: the dots alone do not decide between them (one
    /// unexplained blob weighs 2, and a partly hidden dot can tip either way).
    pub contention_margin: i64,
    /// A prior pose predicts a match well when every matched dot lies
    /// within this fraction of the local dot spacing of its projection.
    pub prior_tolerance: f64,
    /// Negative evidence decides between contending matches when one has
    /// at least this many fewer pattern dots missing from clear plate than
    /// every other.
    pub missing_margin: usize,
}

impl Default for IdentifyParams {
    fn default() -> Self {
        Self { position_tolerance: 0.3, size_tolerance: 0.3, scale_tolerance: std::f64::consts::LN_2 / 2.0, max_seeds: 12, shape_tolerance: 0.3, whole_shape_tolerance: 0.05, contention_margin: 2, prior_tolerance: 0.3, missing_margin: 2 }
    }
}

/// The identified dots and how sure the match is.
#[derive(Debug, Clone, PartialEq)]
pub struct Identification {
    pub dots: Vec<IdentifiedDot>,
    /// Pattern plane (metres) → ideal pixels.
    pub homography: Matrix3<f64>,
    /// Dots matched in position and size by the best hypothesis.
    pub score: usize,
    /// Best score of a hypothesis that disagrees with the chosen one.
    pub runner_up: usize,
    /// Hypotheses grown to a full match.
    pub hypotheses: usize,
    /// Whether the previous pose gave the identities directly.
    pub from_prior: bool,
}

struct Grid {
    cell: f64,
    cols: i64,
    rows: i64,
    min: Vector2<f64>,
    buckets: Vec<Vec<usize>>,
}

impl Grid {
    fn new(pts: &[Vector2<f64>], cell: f64) -> Self {
        let min = pts.iter().fold(Vector2::new(f64::INFINITY, f64::INFINITY), |m, p| m.inf(p));
        let max = pts.iter().fold(Vector2::new(f64::NEG_INFINITY, f64::NEG_INFINITY), |m, p| m.sup(p));
        // At least a pixel, and no more than 2^16 buckets whatever the spread.
        let mut cell = if cell.is_finite() { cell.max(1.0) } else { 1.0 };
        let extent = (max - min).sup(&Vector2::new(1.0, 1.0));
        if (extent.x / cell) * (extent.y / cell) > 65536.0 {
            cell = (extent.x * extent.y / 65536.0).sqrt();
        }
        let cols = ((extent.x / cell).floor() as i64 + 1).clamp(1, 4096);
        let rows = ((extent.y / cell).floor() as i64 + 1).clamp(1, 4096);
        let mut buckets = vec![Vec::new(); (cols * rows) as usize];
        for (i, p) in pts.iter().enumerate() {
            let cx = (((p.x - min.x) / cell) as i64).clamp(0, cols - 1);
            let cy = (((p.y - min.y) / cell) as i64).clamp(0, rows - 1);
            buckets[(cy * cols + cx) as usize].push(i);
        }
        Self { cell, cols, rows, min, buckets }
    }
    /// Nearest point within `tol` of `q`.
    fn nearest(&self, pts: &[Vector2<f64>], q: &Vector2<f64>, tol: f64) -> Option<usize> {
        let reach = (tol / self.cell).ceil() as i64;
        let cx = ((q.x - self.min.x) / self.cell).floor() as i64;
        let cy = ((q.y - self.min.y) / self.cell).floor() as i64;
        let mut best = None;
        let mut bd = tol * tol;
        for y in (cy - reach).max(0)..=(cy + reach).min(self.rows - 1) {
            for x in (cx - reach).max(0)..=(cx + reach).min(self.cols - 1) {
                for &i in &self.buckets[(y * self.cols + x) as usize] {
                    let d = (pts[i] - q).norm_squared();
                    if d <= bd {
                        bd = d;
                        best = Some(i);
                    }
                }
            }
        }
        best
    }
}

fn nearest_lists(pts: &[Vector2<f64>], k: usize) -> Vec<Vec<usize>> {
    pts.iter()
        .enumerate()
        .map(|(i, p)| {
            let mut v: Vec<(f64, usize)> = pts.iter().enumerate().filter(|(j, _)| *j != i).map(|(j, q)| ((q - p).norm_squared(), j)).collect();
            v.sort_by(|a, b| a.0.total_cmp(&b.0));
            v.into_iter().take(k).map(|x| x.1).collect()
        })
        .collect()
}

fn cross(a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    a.x * b.y - a.y * b.x
}

/// A full match: pattern id → blob index, with its homography.
#[derive(Clone)]
struct Hypothesis {
    pairs: Vec<(usize, usize)>, // (pattern id, blob), inliers only
    h: Matrix3<f64>,
    /// Dot-sized blobs inside the pattern's outline that no pattern dot explains.
    unexplained: usize,
}

impl Hypothesis {
    fn score(&self) -> i64 {
        self.pairs.len() as i64 - 2 * self.unexplained as i64
    }
}

struct Ctx<'a> {
    u: &'a [Vector2<f64>],
    area: &'a [f64],
    /// Each blob's shape: second moments scaled to unit determinant.
    shape: &'a [Matrix2<f64>],
    grid: &'a Grid,
    pat: &'a [Vector2<f64>],
    pat_r: &'a [f64],
    pat_nn_dist: &'a [f64],
    pat_box: (Vector2<f64>, Vector2<f64>),
    params: &'a IdentifyParams,
}

impl Ctx<'_> {
    /// Matches every pattern dot predicted by `h` (restricted to `within`
    /// of `center` in the pattern plane when given), resolving clashes, and
    /// keeps the pairs whose sizes agree.
    fn match_all(&self, h: &Matrix3<f64>, region: Option<(Vector2<f64>, f64)>) -> Vec<(usize, usize)> {
        self.match_with(h, region, false)
    }

    /// As [`Ctx::match_all`]; with `shapes`, a pair also needs the blob's
    /// ellipse to have the shape the homography gives the disc (a sheared
    /// grid can fit the positions of a partial grid, never its round dots).
    fn match_with(&self, h: &Matrix3<f64>, region: Option<(Vector2<f64>, f64)>, shapes: bool) -> Vec<(usize, usize)> {
        // (pattern dot, blob, distance, the homography's Jacobian there:
        // taken once, for the tolerance, the size and the shape).
        let mut cand: Vec<(usize, usize, f64, Matrix2<f64>)> = Vec::with_capacity(self.pat.len());
        for (j, p) in self.pat.iter().enumerate() {
            if let Some((c, r)) = region {
                if (p - c).norm() > r {
                    continue;
                }
            }
            let Some(q) = apply_homography(h, p) else { continue };
            let jac = homography_jacobian(h, p);
            let scale = jac.determinant().abs().sqrt();
            let tol = self.params.position_tolerance * scale * self.pat_nn_dist[j];
            if let Some(b) = self.grid.nearest(self.u, &q, tol) {
                cand.push((j, b, (self.u[b] - q).norm(), jac));
            }
        }
        // One blob per pattern dot: the nearest claim wins.
        cand.sort_by(|a, b| a.2.total_cmp(&b.2));
        let mut used = vec![false; self.u.len()];
        cand.retain(|&(_, b, _, _)| !std::mem::replace(&mut used[b], true));
        // Sizes: measured area over predicted, relative to the median ratio.
        let ratios: Vec<f64> = cand.iter().map(|&(j, b, _, jac)| (self.area[b] / (std::f64::consts::PI * self.pat_r[j] * self.pat_r[j] * jac.determinant().abs())).max(1e-12).ln()).collect();
        let med = if ratios.is_empty() {
            0.0
        } else {
            let mut sorted = ratios.clone();
            *sorted.select_nth_unstable_by(ratios.len() / 2, f64::total_cmp).1
        };
        if med.abs() > self.params.scale_tolerance {
            return Vec::new();
        }
        cand.into_iter()
            .zip(ratios)
            .filter(|(_, r)| (r - med).abs() < self.params.size_tolerance)
            .filter(|((_, b, _, jac), _)| {
                if !shapes {
                    return true;
                }
                let pred = jac * jac.transpose();
                let det = pred.determinant();
                det > 0.0 && (pred / det.sqrt() - self.shape[*b]).norm() < self.params.shape_tolerance
            })
            .map(|((j, b, _, _), _)| (j, b))
            .collect()
    }

    /// How many pattern dots an affine map puts on a detected dot (position only).
    fn quick_count(&self, h: &Matrix3<f64>) -> usize {
        let a = Matrix2::new(h[(0, 0)], h[(0, 1)], h[(1, 0)], h[(1, 1)]);
        let t = Vector2::new(h[(0, 2)], h[(1, 2)]);
        let scale = a.determinant().abs().sqrt();
        self.pat
            .iter()
            .enumerate()
            .filter(|(j, p)| self.grid.nearest(self.u, &(a * *p + t), self.params.position_tolerance * scale * self.pat_nn_dist[*j]).is_some())
            .count()
    }

    fn fit(&self, pairs: &[(usize, usize)]) -> Option<Matrix3<f64>> {
        let src: Vec<Vector2<f64>> = pairs.iter().map(|&(j, _)| self.pat[j]).collect();
        let dst: Vec<Vector2<f64>> = pairs.iter().map(|&(_, b)| self.u[b]).collect();
        fit_homography(&src, &dst)
    }

    /// Grows a hypothesis to the whole pattern by homography.
    fn grow(&self, mut pairs: Vec<(usize, usize)>) -> Option<Hypothesis> {
        let mut h = self.fit(&pairs)?;
        for _ in 0..4 {
            let next = self.match_with(&h, None, true);
            if next.len() < 4 {
                return None;
            }
            let same = next.len() == pairs.len() && next.iter().all(|p| pairs.contains(p));
            pairs = next;
            h = self.fit(&pairs)?;
            if same {
                break;
            }
        }
        let unexplained = self.unexplained(&pairs, &h);
        Some(Hypothesis { pairs, h, unexplained })
    }

    /// Blobs of a dot's size that fall inside the pattern's outline (its
    /// bounding box grown by half a spacing) but match no pattern dot: a
    /// right match leaves none there. A blob where the match puts an
    /// unmatched dot, smaller than it and not of its shape, is that dot
    /// partly hidden (a bar's edge, the image border) and is explained; a
    /// whole dot of another size there (a plain dot where the match puts
    /// the marker) is round and counts.
    fn unexplained(&self, pairs: &[(usize, usize)], h: &Matrix3<f64>) -> usize {
        self.unexplained_within(pairs, h, (f64::NEG_INFINITY, 0.5)).len()
    }

    /// As [`Ctx::unexplained`], the blobs whose pattern-plane position lies
    /// beyond the bounding box grown by `band.0` spacings and within the
    /// box grown by `band.1`.
    fn unexplained_within(&self, pairs: &[(usize, usize)], h: &Matrix3<f64>, band: (f64, f64)) -> Vec<usize> {
        let Some(hinv) = h.try_inverse() else { return Vec::new() };
        let ratio_med = {
            let mut r: Vec<f64> = pairs.iter().map(|&(j, b)| self.area[b] / self.predicted_area(h, j)).collect();
            r.sort_by(f64::total_cmp);
            r.get(r.len() / 2).copied().unwrap_or(1.0)
        };
        let partly_hidden = |b: usize| {
            self.pat.iter().enumerate().filter(|(j, _)| !pairs.iter().any(|p| p.0 == *j)).any(|(j, p)| {
                let Some(q) = apply_homography(h, p) else { return false };
                let jac = homography_jacobian(h, p);
                let tol = self.params.position_tolerance * jac.determinant().abs().sqrt() * self.pat_nn_dist[j];
                let pred = jac * jac.transpose();
                let det = pred.determinant();
                let shape_off = !(det > 0.0 && (pred / det.sqrt() - self.shape[b]).norm() < self.params.shape_tolerance);
                (self.u[b] - q).norm() < tol && self.area[b] < ratio_med * self.predicted_area(h, j) * (-self.params.size_tolerance).exp() && shape_off
            })
        };
        let mut areas: Vec<f64> = pairs.iter().map(|&(_, b)| self.area[b]).collect();
        areas.sort_by(f64::total_cmp);
        let med = areas.get(areas.len() / 2).copied().unwrap_or(0.0);
        let mut nn: Vec<f64> = self.pat_nn_dist.to_vec();
        nn.sort_by(f64::total_cmp);
        let spacing = nn.first().copied().unwrap_or(0.0);
        let (lo, hi) = self.pat_box;
        let inside = |q: &Vector2<f64>, m: f64| {
            let m = m * spacing;
            q.x > lo.x - m && q.y > lo.y - m && q.x < hi.x + m && q.y < hi.y + m
        };
        (0..self.u.len())
            .filter(|b| !pairs.iter().any(|p| p.1 == *b))
            .filter(|&b| self.area[b] > med / 3.0 && self.area[b] < med * 3.0)
            .filter(|&b| apply_homography(&hinv, &self.u[b]).map(|q| inside(&q, band.1) && !(band.0.is_finite() && inside(&q, band.0))).unwrap_or(false))
            .filter(|&b| !partly_hidden(b))
            .collect()
    }

    /// Whether blob `b` has the shape that `h` gives pattern dot `j` as
    /// closely as a whole dot does: one that an occluder's edge cuts keeps
    /// its identity but not its centroid, and is left out of the pose.
    fn whole(&self, h: &Matrix3<f64>, j: usize, b: usize) -> bool {
        let jac = homography_jacobian(h, &self.pat[j]);
        let pred = jac * jac.transpose();
        let det = pred.determinant();
        det > 0.0 && (pred / det.sqrt() - self.shape[b]).norm() <= self.params.whole_shape_tolerance
    }

    /// Area (px²) the homography gives pattern dot `j`'s disc.
    fn predicted_area(&self, h: &Matrix3<f64>, j: usize) -> f64 {
        let det = homography_jacobian(h, &self.pat[j]).determinant().abs();
        (std::f64::consts::PI * self.pat_r[j] * self.pat_r[j] * det).max(1e-300)
    }
}

/// How far beyond the pattern's bounding box grown by half a spacing, in
/// dot spacings, a contending match must explain the blobs that another
/// contender matches as pattern dots. A match shifted or turned by a
/// spacing leaves a row of real dots, or the marker, one spacing outside
/// its box, where it counted for nothing and let such a match tie the
/// right one (a 3x3 grid with two dots hidden and the marker in view).
/// Blobs there that no contender matches (anything near the pattern) say
/// nothing: counting them too refused 4 of 16 images with spurious blobs.
const OUTLINE_REACH: f64 = 1.5;

fn conflicts(a: &Hypothesis, b: &Hypothesis) -> bool {
    a.pairs.iter().any(|&(j, blob)| b.pairs.iter().any(|&(j2, blob2)| (blob == blob2) != (j == j2)))
}

/// Identifies detected dots as pattern dots. `prior` is a recent pose of the
/// pattern (tracking), used for prediction and to settle ties.
pub fn identify(dots: &[RefinedDot], camera: &Camera, pattern: &Pattern, prior: Option<&Isometry3<f64>>, params: &IdentifyParams) -> Result<Identification, VisionError> {
    identify_with(dots, None, camera, pattern, prior, params)
}

/// As [`identify`], with the image the dots came from: where contending
/// matches remain, a pattern dot that one of them predicts on clear plate
/// (inside the image, plate all around, no dot there) counts against it.
pub fn identify_in_image(image: &GrayImage, dots: &[RefinedDot], camera: &Camera, pattern: &Pattern, prior: Option<&Isometry3<f64>>, params: &IdentifyParams) -> Result<Identification, VisionError> {
    identify_with(dots, Some(image), camera, pattern, prior, params)
}

fn identify_with(dots: &[RefinedDot], image: Option<&GrayImage>, camera: &Camera, pattern: &Pattern, prior: Option<&Isometry3<f64>>, params: &IdentifyParams) -> Result<Identification, VisionError> {
    // Blobs with broken numbers, and the same blob listed twice, are left out.
    let mut clean: Vec<RefinedDot> = Vec::with_capacity(dots.len());
    for d in dots {
        let ok = d.centroid.x.is_finite() && d.centroid.y.is_finite() && d.area.is_finite() && d.area > 0.0 && d.moments.iter().all(|v| v.is_finite()) && d.moments.determinant() > 0.0 && d.covariance.iter().all(|v| v.is_finite());
        if ok && clean.iter().all(|c| (c.centroid - d.centroid).norm() > 0.5) {
            clean.push(*d);
        }
    }
    let dots = &clean[..];
    let found = dots.len();
    if found < crate::MIN_DOTS {
        return Err(VisionError::TooFewDots { found, needed: crate::MIN_DOTS });
    }
    let u: Vec<Vector2<f64>> = dots.iter().map(|d| camera.undistort_pixel(&d.centroid).coords).collect();
    // Areas and shapes in ideal pixels, as the homography predicts them:
    // the lens's Jacobian D (pixels) maps an ideal outline to the image, so
    // moments M there are D⁻¹ M D⁻ᵀ here, and areas there |det D| times these.
    let lens: Vec<Matrix2<f64>> = u
        .iter()
        .map(|q| {
            let d = camera.distortion_jacobian(camera.pixel_to_normalized(&Point2::from(*q)));
            Matrix2::new(camera.fx, 0.0, 0.0, camera.fy) * d * Matrix2::new(1.0 / camera.fx, 0.0, 0.0, 1.0 / camera.fy)
        })
        .collect();
    let area: Vec<f64> = dots.iter().zip(&lens).map(|(d, l)| d.area / l.determinant().abs().max(1e-12)).collect();
    let shape: Vec<Matrix2<f64>> = dots
        .iter()
        .zip(&lens)
        .map(|(d, l)| {
            let m = l.try_inverse().map(|li| li * d.moments * li.transpose()).unwrap_or(d.moments);
            m / m.determinant().max(1e-300).sqrt()
        })
        .collect();
    let pat: Vec<Vector2<f64>> = pattern.dots.iter().map(|d| Vector2::new(d.x, d.y)).collect();
    let pat_r: Vec<f64> = pattern.dots.iter().map(|d| d.r).collect();
    let pat_nn = nearest_lists(&pat, 8);
    let pat_box = (pat.iter().fold(Vector2::new(f64::INFINITY, f64::INFINITY), |m, p| m.inf(p)), pat.iter().fold(Vector2::new(f64::NEG_INFINITY, f64::NEG_INFINITY), |m, p| m.sup(p)));
    let pat_nn_dist: Vec<f64> = pat.iter().enumerate().map(|(i, p)| pat_nn[i].first().map(|&j| (pat[j] - p).norm()).unwrap_or(1.0)).collect();
    let img_nn = nearest_lists(&u, 4);
    let mut nn_d: Vec<f64> = u.iter().enumerate().filter_map(|(i, p)| img_nn[i].first().map(|&j| (u[j] - p).norm())).collect();
    // Coincident blobs (duplicates) say nothing of the spacing; a zero
    // spacing makes every tolerance zero and the search exhaustive.
    nn_d.retain(|d| *d > 1e-6 && d.is_finite());
    if nn_d.is_empty() {
        return Err(VisionError::PatternNotFound { found });
    }
    nn_d.sort_by(f64::total_cmp);
    let spacing = nn_d[nn_d.len() / 2];
    let grid = Grid::new(&u, spacing);
    let ctx = Ctx { u: &u, area: &area, shape: &shape, grid: &grid, pat: &pat, pat_r: &pat_r, pat_nn_dist: &pat_nn_dist, pat_box, params };
    let face = pattern.viewed_from.sign();
    // Image orientation of the pattern's (x, y): reversed when seen from +z.
    let orient = -face;

    let finish = |hyp: &Hypothesis, score: usize, runner_up: usize, hypotheses: usize, from_prior: bool| {
        let mut ids: Vec<IdentifiedDot> = hyp.pairs.iter().filter(|&&(j, b)| ctx.whole(&hyp.h, j, b)).map(|&(j, b)| IdentifiedDot { edge_extra_px: Some(dots[b].edge_extra_px), psf: dots[b].psf, plate: dots[b].plate, ..IdentifiedDot::new(j, dots[b].centroid, dots[b].covariance, dots[b].area) }).collect();
        ids.sort_by_key(|d| d.id);
        Identification { dots: ids, homography: hyp.h, score, runner_up, hypotheses, from_prior }
    };

    // Prediction from the previous pose.
    let prior_pairs = prior.map(|p| {
        let pred: Vec<Option<Vector2<f64>>> = pattern.dots.iter().map(|d| camera.project_ideal(&(p * Point3::new(d.x, d.y, 0.0))).map(|q| q.coords)).collect();
        let mut pairs = Vec::new();
        let mut used = vec![false; u.len()];
        for (j, q) in pred.iter().enumerate() {
            let Some(q) = q else { continue };
            // Local spacing predicted from the neighbours' projections.
            let sp = pat_nn[j].first().and_then(|&k| pred[k].map(|qk| (qk - q).norm())).unwrap_or(spacing);
            if let Some(b) = grid.nearest(&u, q, params.position_tolerance * sp * 1.5) {
                if !used[b] {
                    used[b] = true;
                    pairs.push((j, b));
                }
            }
        }
        pairs
    });
    if let Some(pairs) = &prior_pairs {
        if pairs.len() >= crate::MIN_DOTS {
            if let Some(h) = ctx.grow(pairs.clone()) {
                let n = h.pairs.len();
                if n + 1 >= pairs.len() && n >= crate::MIN_DOTS && h.unexplained == 0 {
                    return Ok(finish(&h, n, 0, 1, true));
                }
            }
        }
    }

    // Seeds: image triangles, central dots first.
    let centre = u.iter().sum::<Vector2<f64>>() / u.len() as f64;
    let mut order: Vec<usize> = (0..u.len()).collect();
    order.sort_by(|&a, &b| (u[a] - centre).norm_squared().total_cmp(&(u[b] - centre).norm_squared()));
    let mut seeds = Vec::new();
    for &b0 in &order {
        let nn = &img_nn[b0];
        for x in 0..nn.len() {
            for y in 0..nn.len() {
                if x == y {
                    continue;
                }
                let (b1, b2) = (nn[x], nn[y]);
                let e1 = u[b1] - u[b0];
                let e2 = u[b2] - u[b0];
                let c = cross(&e1, &e2);
                // Well-shaped triangles only; one orientation per unordered pair.
                if c.abs() < 0.3 * e1.norm() * e2.norm() || c * orient < 0.0 {
                    continue;
                }
                seeds.push((b0, b1, b2));
            }
        }
    }
    let mut hyps: Vec<(i64, Hypothesis)> = Vec::new();
    for &(b0, b1, b2) in seeds.iter().take(params.max_seeds) {
        let bm = Matrix2::from_columns(&[u[b1] - u[b0], u[b2] - u[b0]]);
        let mut cands: Vec<(usize, Matrix3<f64>, usize, f64)> = Vec::new();
        // Other close image neighbours of b0: a right hypothesis predicts one of them.
        let others: Vec<usize> = img_nn[b0].iter().copied().filter(|&b| b != b1 && b != b2).collect();
        for p0 in 0..pat.len() {
            let nn = &pat_nn[p0];
            for x in 0..nn.len() {
                for y in 0..nn.len() {
                    if x == y {
                        continue;
                    }
                    let (p1, p2) = (nn[x], nn[y]);
                    let f1 = pat[p1] - pat[p0];
                    let f2 = pat[p2] - pat[p0];
                    let c = cross(&f1, &f2);
                    if c.abs() < 0.3 * f1.norm() * f2.norm() || c < 0.0 {
                        continue;
                    }
                    let pm = Matrix2::from_columns(&[f1, f2]);
                    let Some(pinv) = pm.try_inverse() else { continue };
                    let a = bm * pinv;
                    let sv = a.singular_values();
                    if sv.min() <= 0.0 || sv.max() / sv.min() > 8.0 {
                        continue;
                    }
                    let t = u[b0] - a * pat[p0];
                    let h = Matrix3::new(a[(0, 0)], a[(0, 1)], t.x, a[(1, 0)], a[(1, 1)], t.y, 0.0, 0.0, 1.0);
                    let reach = 2.5 * f1.norm().max(f2.norm());
                    if pat.len() > 4 && !others.is_empty() {
                        let tol = params.position_tolerance * sv.min() * pat_nn_dist[p0];
                        let hit = others.iter().any(|&b| nn.iter().any(|&q| (a * pat[q] + t - u[b]).norm() < tol));
                        if !hit {
                            continue;
                        }
                    }
                    // Rank by how much of the whole pattern the affine map explains.
                    let quick = ctx.quick_count(&h);
                    if quick >= 4.min(pat.len()) {
                        cands.push((quick, h, p0, reach));
                    }
                }
            }
        }
        // Grow only the most promising (a regular grid offers many shifted
        // placements of one triangle; the right one and its rivals explain the most).
        cands.sort_by_key(|c| std::cmp::Reverse(c.0));
        let top = cands.first().map(|c| c.0).unwrap_or(0);
        let mut grown: Vec<Vec<(usize, usize)>> = Vec::new();
        for (quick, h, p0, reach) in cands.drain(..) {
            if grown.len() >= 24 || (grown.len() >= 8 && quick + 1 < top) {
                break;
            }
            let mut local = ctx.match_all(&h, Some((pat[p0], reach)));
            if local.len() < 4.min(pat.len()) || !local.iter().any(|&(j, b)| j == p0 && b == b0) {
                continue;
            }
            local.sort();
            if grown.contains(&local) {
                continue;
            }
            grown.push(local.clone());
            if let Some(g) = ctx.grow(local) {
                let score = g.score();
                if !hyps.iter().any(|(s, e)| *s == score && !conflicts(e, &g) && e.pairs.len() == g.pairs.len()) {
                    hyps.push((score, g));
                }
            }
        }
        let best = hyps.iter().map(|h| h.0).max().unwrap_or(0);
        if best >= crate::MIN_DOTS as i64 && best * 10 >= 7 * u.len().min(pat.len()) as i64 {
            break;
        }
    }
    if hyps.is_empty() {
        return Err(VisionError::PatternNotFound { found });
    }
    hyps.sort_by_key(|h| std::cmp::Reverse(h.0));
    // The search stops at the first match good enough; the matches that a
    // partial symmetry of the pattern makes of the same dots (a shifted or
    // turned grid) must still be weighed against it, or a hidden marker
    // gives a wrong match instead of an ambiguous one.
    let best_pairs = hyps[0].1.pairs.clone();
    for g in symmetric_matches(&ctx, &best_pairs, &pat_nn_dist) {
        let score = g.score();
        if !hyps.iter().any(|(s, e)| *s == score && !conflicts(e, &g) && e.pairs.len() == g.pairs.len()) {
            hyps.push((score, g));
        }
    }
    hyps.sort_by_key(|h| std::cmp::Reverse(h.0));
    let (best_score, best) = (hyps[0].0, hyps[0].1.clone());
    let rivals: Vec<(i64, &Hypothesis)> = hyps.iter().skip(1).filter(|(s, h)| *s + params.contention_margin >= best_score && conflicts(h, &best)).map(|(s, h)| (*s, h)).collect();
    let runner_up = hyps.iter().skip(1).filter(|(_, h)| conflicts(h, &best)).map(|(s, _)| *s).max().unwrap_or(0).max(0) as usize;
    // Foreign blobs among the dots (dirt, a cable's end, a reflection)
    // weigh against a match in the ranking, where a rival must beat it; but
    // a match of every pattern dot, in position, size and shape, is not
    // refused for them: no match can explain more of the pattern, and the
    // pose uses only its own dots. (Three marker-sized blobs between the
    // rows of the 3x3 grid scored its complete match 9 - 2 x 3 = 3, and
    // vision answered "only 3 dots identified".)
    let complete = best.pairs.len() == pat.len() && pat.len() >= crate::MIN_DOTS;
    if best_score < crate::MIN_DOTS as i64 && !complete {
        return Err(VisionError::TooFewIdentified { identified: best_score.max(0) as usize, needed: crate::MIN_DOTS, found });
    }
    if !rivals.is_empty() {
        let mut contenders: Vec<(i64, &Hypothesis)> = vec![(best_score, &best)];
        contenders.extend(rivals);
        // 1. A prior pose settles it when it predicts exactly one contender
        // well: every matched dot within `prior_tolerance` of a spacing of
        // its projection. Contenders conflict, so a conflicting pair puts
        // one dot near another dot's projection, a spacing away: a prior
        // good to under half a spacing predicts at most one of them.
        if let Some(p) = prior {
            let pred: Vec<Option<Vector2<f64>>> = pattern.dots.iter().map(|d| camera.project_ideal(&(p * Point3::new(d.x, d.y, 0.0))).map(|q| q.coords)).collect();
            let predicts = |h: &Hypothesis| {
                h.pairs.len() >= crate::MIN_DOTS
                    && h.pairs.iter().all(|&(j, b)| {
                        let Some(q) = pred[j] else { return false };
                        let sp = pat_nn[j].first().and_then(|&k| pred[k].map(|qk| (qk - q).norm())).unwrap_or(spacing);
                        (u[b] - q).norm() <= params.prior_tolerance * sp
                    })
            };
            let well: Vec<&(i64, &Hypothesis)> = contenders.iter().filter(|(_, h)| predicts(h)).collect();
            if let [(s, h)] = well[..] {
                return Ok(finish(h, (*s).max(0) as usize, runner_up, hyps.len(), true));
            }
        }
        // 2. Dots that a contender leaves just outside its outline and
        // another contender matches count against it, as unexplained blobs
        // inside do. A right match has no pattern dot outside its outline:
        // there, only a foreign blob that a wrong match takes for a dot
        // counts against it.
        let matched_elsewhere = |i: usize, b: usize| contenders.iter().enumerate().any(|(k, (_, h))| k != i && h.pairs.iter().any(|p| p.1 == b));
        let adjusted: Vec<i64> = contenders
            .iter()
            .enumerate()
            .map(|(i, (s, h))| s - 2 * ctx.unexplained_within(&h.pairs, &h.h, (0.5, OUTLINE_REACH)).into_iter().filter(|&b| matched_elsewhere(i, b)).count() as i64)
            .collect();
        let top = adjusted.iter().copied().max().unwrap_or(best_score);
        if let [w] = adjusted.iter().enumerate().filter(|(_, &a)| a + params.contention_margin >= top).map(|(i, _)| i).collect::<Vec<_>>()[..] {
            let (s, h) = contenders[w];
            return Ok(finish(h, s.max(0) as usize, runner_up, hyps.len(), false));
        }
        // 3. Negative evidence: among the contenders of the best score, the
        // one that leaves clearly fewer predicted dots missing from clear
        // plate than every other contender. Dots under an occluder or
        // outside the image say nothing; a plate-coloured occluder looks
        // like plate, hence the margin, and hence it never lifts a match of
        // a lower score over a better one (over 8 x 560 occlusions that
        // gave one wrong pose).
        if let Some(img) = image {
            let missing: Vec<usize> = contenders.iter().map(|(_, h)| missing_on_plate(img, camera, pattern, dots, &u, h)).collect();
            let top = contenders.iter().map(|c| c.0).max().unwrap_or(best_score);
            if let Some((w, &m)) = missing.iter().enumerate().filter(|(i, _)| contenders[*i].0 == top).min_by_key(|x| *x.1) {
                if missing.iter().enumerate().all(|(i, &o)| i == w || o >= m + params.missing_margin) {
                    let (s, h) = contenders[w];
                    return Ok(finish(h, s.max(0) as usize, runner_up, hyps.len(), false));
                }
            }
        }
        return Err(VisionError::Ambiguous { candidates: contenders.len(), found });
    }
    Ok(finish(&best, best_score.max(0) as usize, runner_up, hyps.len(), false))
}

/// Pattern dots that `h` predicts on clear plate in the image, where no
/// detected dot is: each counts against `h`. The plate's level and the
/// contrast come from the matched dot nearest to the prediction.
fn missing_on_plate(image: &GrayImage, camera: &Camera, pattern: &Pattern, dots: &[RefinedDot], u: &[Vector2<f64>], h: &Hypothesis) -> usize {
    pattern
        .dots
        .iter()
        .enumerate()
        .filter(|(j, _)| !h.pairs.iter().any(|p| p.0 == *j))
        .filter(|(_, d)| {
            let p = Vector2::new(d.x, d.y);
            let Some(q) = apply_homography(&h.h, &p) else { return false };
            let Some(&(_, near)) = h.pairs.iter().min_by(|a, b| (u[a.1] - q).norm().total_cmp(&(u[b.1] - q).norm())) else { return false };
            let plate = PlateLevel { level: dots[near].background, contrast: dots[near].contrast };
            let (c, m) = distort_disc(camera, &Point2::from(q), &(homography_jacobian(&h.h, &p) * d.r));
            clear_plate(image, &c, &m, &plate)
        })
        .count()
}
