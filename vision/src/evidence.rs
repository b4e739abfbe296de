//! Negative evidence for identification: a dot that a match predicts on
//! plate in plain view, where the image shows only plate, counts against
//! that match. Where an occluder or the image border is, nothing is known.

use jointfree_scene::{Camera, GrayImage};
use nalgebra::{Matrix2, Point2, Vector2};

/// The disc's own pixels, as a fraction of its radius: clear of its edge.
const INNER: f64 = 0.8;
/// How far around the disc the plate must be clear, in radii: the dot's
/// ring, where a bar's edge or another object would show.
const OUTER: f64 = 1.8;
/// Largest share of the region's pixels that may differ from the plate by
/// more than [`PIXEL_FRACTION`] of the contrast (noise alone: ~1e-4 at a
/// contrast of 4 σ).
const MAX_OFF_SHARE: f64 = 0.02;
const PIXEL_FRACTION: f64 = 0.5;
/// Largest |mean of the disc − plate| of an absent dot, as a fraction of the
/// contrast (a dot there would be a whole contrast off).
const MEAN_FRACTION: f64 = 0.1;

/// The grey level of the plate near a predicted dot and the dots' contrast
/// there, from a matched dot nearby.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PlateLevel {
    pub level: f64,
    pub contrast: f64,
}

/// Whether the image shows clear plate, and no dot, over the disc that a
/// match predicts at `centre` (distorted pixels) with outline `centre + M·v`,
/// |v| = 1 (`m`, px). `false` when the region leaves the image, or anything
/// but plate (a dot, an occluder of another grey, an edge) shows in it.
pub(crate) fn clear_plate(image: &GrayImage, centre: &Point2<f64>, m: &Matrix2<f64>, plate: &PlateLevel) -> bool {
    if plate.contrast.is_nan() || plate.contrast <= 0.0 || !centre.x.is_finite() || !centre.y.is_finite() {
        return false;
    }
    let a = m * m.transpose();
    let Some(ainv) = a.try_inverse() else { return false };
    let half = Vector2::new(a[(0, 0)].max(0.0).sqrt(), a[(1, 1)].max(0.0).sqrt()) * OUTER;
    let (x0, y0) = ((centre.x - half.x).floor(), (centre.y - half.y).floor());
    let (x1, y1) = ((centre.x + half.x).ceil(), (centre.y + half.y).ceil());
    if x0 < 0.0 || y0 < 0.0 || x1 > image.width as f64 - 1.0 || y1 > image.height as f64 - 1.0 {
        return false;
    }
    // Large discs are sampled on a coarser lattice: a few thousand pixels decide.
    let step = (((x1 - x0 + 1.0) * (y1 - y0 + 1.0) / 4096.0).sqrt().floor() as usize).max(1);
    let (mut inner_sum, mut inner_n, mut off, mut n) = (0.0, 0usize, 0usize, 0usize);
    for y in (y0 as u32..=y1 as u32).step_by(step) {
        for x in (x0 as u32..=x1 as u32).step_by(step) {
            let d = Vector2::new(x as f64 - centre.x, y as f64 - centre.y);
            let r2 = (d.transpose() * ainv * d)[0];
            if r2 > OUTER * OUTER {
                continue;
            }
            let v = image.get(x, y) as f64;
            n += 1;
            if (v - plate.level).abs() > PIXEL_FRACTION * plate.contrast {
                off += 1;
            }
            if r2 <= INNER * INNER {
                inner_sum += v;
                inner_n += 1;
            }
        }
    }
    if n == 0 || inner_n == 0 {
        return false;
    }
    (off as f64) <= MAX_OFF_SHARE * n as f64 && (inner_sum / inner_n as f64 - plate.level).abs() <= MEAN_FRACTION * plate.contrast
}

/// Distorted pixel and outline of a disc given in ideal pixels (centre,
/// outline matrix): the lens's Jacobian carries the outline.
pub(crate) fn distort_disc(camera: &Camera, ideal: &Point2<f64>, m_ideal: &Matrix2<f64>) -> (Point2<f64>, Matrix2<f64>) {
    let n = camera.pixel_to_normalized(ideal);
    let centre = camera.normalized_to_pixel(camera.distort(n));
    let f = Matrix2::new(camera.fx, 0.0, 0.0, camera.fy);
    let finv = Matrix2::new(1.0 / camera.fx, 0.0, 0.0, 1.0 / camera.fy);
    (centre, f * camera.distortion_jacobian(n) * finv * m_ideal)
}
