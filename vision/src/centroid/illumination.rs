//! The plate's brightness over the frame, fitted to every dot's background
//! ring at once.
//!
//! A dot's centre depends on the slope of the grey levels across it: the
//! plate's plane and the dot's are part of the blurred-edge model. One
//! ring measures its plate's slope poorly (a few hundred pixels a few
//! pixels apart), so the ring's slope is kept only where it is about 3σ
//! significant, and the dot's level is flat unless its interior shows a
//! slope. Under vignetting (a smooth multiplicative loss about the
//! principal point) that biases every dot whose slope falls below the
//! test, and biases the contrast's slope of every dot, by an amount that
//! changes with the dot's place in the image: a pose error that follows
//! the pose (measured on the `realistic` renders: the per-pose mean error
//! over 12 noise draws at χ² 14.6 against its covariance / 12, 6.6 without
//! vignetting).
//!
//! The frame's rings together measure it far better: their levels, a
//! hundred pixels apart, give the slope about 4x more precisely than a
//! ring's own pixels. [`Illumination::fit`] fits one quadratic brightness
//! (exact for the usual r² vignetting, smooth illumination otherwise) to
//! every ring's level and slopes, weighted by their covariance, dropping
//! rings it does not describe; it is used only where its non-constant part
//! is significant, so a uniformly lit frame is measured as before. A dot
//! then takes its plate's slope from it, and its own level, where its
//! interior shows no slope of its own, the plate's slope times the ink's
//! ratio to the plate: the dot's ink is lit by the same light.
//!
//! That ratio is the dot's level over the plate's only when black is 0.
//! A black level, veiling glare, or levels squeezed towards the plate's
//! add an offset the light does not scale: the dot's level is `a + ρ F`
//! and its slope `ρ ∇F`, not `(a/F + ρ) ∇F` (at a quarter of the contrast
//! about the plate's level, 6.6x too steep: the damage test's low-contrast
//! poses spread 1.25x their covariance, χ²/6 1.56; 0.97 for the same
//! squeeze towards black). Where the frame's dots show an offset (3σ),
//! the slope is `ρ ∇F` with ρ fitted to every dot's level against the
//! plate's; elsewhere each dot's own ratio, as before.

use nalgebra::{Matrix3, Point2, SMatrix, SVector, Vector2, Vector3};

/// One ring's plate plane before the significance test: the level and the
/// slopes at `origin`, their covariance, and the ring's second moments
/// about `origin` (mean dx², dx dy, dy², px²: a curved brightness raises
/// the ring's mean level by half its curvature times these).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlateFit {
    pub origin: Point2<f64>,
    pub plane: Vector3<f64>,
    pub covariance: Matrix3<f64>,
    pub moments: Vector3<f64>,
    /// The dot's level at `origin` and its variance (`None`: not measured).
    pub dot: Option<(f64, f64)>,
}

/// The plate's brightness `c0 + c1 u + c2 v + c3 u² + c4 u v + c5 v²` in
/// `(u, v) = ((x, y) - center) / scale`, grey levels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Illumination {
    center: Point2<f64>,
    scale: f64,
    c: SVector<f64, 6>,
    /// The ink's slope ratio ρ where the dots show an offset `a`
    /// (module doc); `None`: each dot's level over the plate's.
    ink: Option<f64>,
}

/// χ² of 3 degrees of freedom beyond which a ring is not described by the
/// frame's brightness (p = 0.001): something else lies on it.
const RING_CHI2: f64 = 16.27;
/// χ² of 5 degrees of freedom (p = 0.001) beyond which the brightness
/// varies over the frame.
const VARIES_CHI2: f64 = 20.52;
/// The offset's significance (3σ, squared) beyond which the dots' levels
/// are not the plate's times one ratio.
const OFFSET_CHI2: f64 = 9.0;
/// χ² of 1 degree of freedom (p = 6e-5) beyond which a dot's level is not
/// on the frame's line of ink against plate.
const DOT_CHI2: f64 = 16.0;

impl Illumination {
    fn uv(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.center.x) / self.scale, (y - self.center.y) / self.scale)
    }

    /// The brightness at (x, y), grey levels.
    pub fn level(&self, x: f64, y: f64) -> f64 {
        let (u, v) = self.uv(x, y);
        let c = &self.c;
        c[0] + c[1] * u + c[2] * v + c[3] * u * u + c[4] * u * v + c[5] * v * v
    }

    /// Its gradient at (x, y), grey levels per px.
    pub fn gradient(&self, x: f64, y: f64) -> Vector2<f64> {
        let (u, v) = self.uv(x, y);
        let c = &self.c;
        Vector2::new(c[1] + 2.0 * c[3] * u + c[4] * v, c[2] + c[4] * u + 2.0 * c[5] * v) / self.scale
    }

    /// The relative gradient ∇F / F at (x, y), per px (`None` where the
    /// brightness is not positive: not a plate's).
    pub fn relative_gradient(&self, x: f64, y: f64) -> Option<Vector2<f64>> {
        let f = self.level(x, y);
        (f > 0.0).then(|| self.gradient(x, y) / f)
    }

    /// The slope of a dot's level `fg` at (x, y), given the brightness's
    /// relative slope there (`relative`, [`Self::relative_gradient`]): the
    /// ink's ratio times the plate's slope.
    pub fn dot_gradient(&self, x: f64, y: f64, fg: f64, relative: Vector2<f64>) -> Vector2<f64> {
        match self.ink {
            Some(rho) => self.gradient(x, y) * rho,
            None => relative * fg,
        }
    }

    /// ρ of `a + ρ F` fitted to the dots' levels against the brightness at
    /// their centres, where the offset `a` is significant; `None` where
    /// fewer than 4 dots are described by one line, where `a` is not
    /// significant, or where ρ is not an ink's (between 0 and 1 for dots
    /// darker than the plate, above 1 for brighter).
    fn ink_ratio(&self, used: &[(PlateFit, Matrix3<f64>)]) -> Option<f64> {
        let mut pts: Vec<(f64, f64, f64, f64)> = used
            .iter()
            .filter_map(|(p, _)| {
                let (d, vd) = p.dot?;
                Some((self.level(p.origin.x, p.origin.y), d, vd, p.covariance[(0, 0)]))
            })
            .collect();
        let dark = pts.iter().map(|&(f, d, _, _)| d - f).sum::<f64>() < 0.0;
        loop {
            if pts.len() < 4 {
                return None;
            }
            // Weights with the brightness's own error carried through the
            // ratio (its level at a dot is known about as well as the dot's).
            let rho0 = pts.iter().map(|&(f, d, _, _)| d / f).sum::<f64>() / pts.len() as f64;
            let ws: Vec<f64> = pts.iter().map(|&(_, _, vd, vf)| 1.0 / (vd + rho0 * rho0 * vf).max(1e-12)).collect();
            let (mut sw, mut sf, mut sd, mut sff, mut sfd) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for (&(f, d, _, _), &w) in pts.iter().zip(&ws) {
                sw += w;
                sf += w * f;
                sd += w * d;
                sff += w * f * f;
                sfd += w * f * d;
            }
            let det = sw * sff - sf * sf;
            // (The dots' brightness all alike: the ratio cannot be told from an offset.)
            if !(det > 1e-12 * sw * sff) {
                return None;
            }
            let rho = (sw * sfd - sf * sd) / det;
            let a = (sd - rho * sf) / sw;
            let chis: Vec<f64> = pts.iter().zip(&ws).map(|(&(f, d, _, _), &w)| w * (d - a - rho * f).powi(2)).collect();
            let (worst, worst_chi) = chis.iter().copied().enumerate().max_by(|a, b| a.1.total_cmp(&b.1))?;
            // Something other than ink on a dot (a patch over it, a blob
            // taken for one): dropped, not followed.
            if worst_chi > DOT_CHI2 {
                pts.swap_remove(worst);
                continue;
            }
            let spread = (chis.iter().sum::<f64>() / (pts.len() - 2) as f64).max(1.0);
            let var_a = sff / det * spread;
            let ink = if dark { (0.0..1.0).contains(&rho) } else { rho > 1.0 };
            return (a * a > OFFSET_CHI2 * var_a && ink).then_some(rho);
        }
    }

    /// Rows of one ring's (level, x slope, y slope) in the coefficients.
    fn rows(center: Point2<f64>, scale: f64, p: &PlateFit) -> SMatrix<f64, 3, 6> {
        let (u, v) = ((p.origin.x - center.x) / scale, (p.origin.y - center.y) / scale);
        let s2 = scale * scale;
        let (mxx, mxy, myy) = (p.moments[0] / s2, p.moments[1] / s2, p.moments[2] / s2);
        #[rustfmt::skip]
        let j = SMatrix::<f64, 3, 6>::from_row_slice(&[
            1.0, u, v, u * u + mxx, u * v + mxy, v * v + myy,
            0.0, 1.0 / scale, 0.0, 2.0 * u / scale, v / scale, 0.0,
            0.0, 0.0, 1.0 / scale, 0.0, u / scale, 2.0 * v / scale,
        ]);
        j
    }

    /// The frame's brightness from its rings, or `None`: fewer than 4 rings
    /// it describes, or no significant variation over the frame (then each
    /// dot is measured on its own, as without it).
    pub fn fit(plates: &[PlateFit]) -> Option<Self> {
        let mut used: Vec<(PlateFit, Matrix3<f64>)> = plates.iter().filter_map(|p| Some((*p, p.covariance.try_inverse()?))).collect();
        loop {
            if used.len() < 4 {
                return None;
            }
            let n = used.len() as f64;
            let center = Point2::from(used.iter().map(|(p, _)| p.origin.coords).sum::<Vector2<f64>>() / n);
            let scale = (used.iter().map(|(p, _)| (p.origin - center).norm_squared()).sum::<f64>() / n).sqrt().max(1.0);
            let (mut a, mut b) = (SMatrix::<f64, 6, 6>::zeros(), SVector::<f64, 6>::zeros());
            // The constant model: level c0 and no slope.
            let (mut w0, mut wz0) = (0.0, 0.0);
            for (p, w) in &used {
                let j = Self::rows(center, scale, p);
                a += j.transpose() * w * j;
                b += j.transpose() * (w * p.plane);
                w0 += w[(0, 0)];
                wz0 += (w * p.plane)[0];
            }
            let c = a.cholesky()?.solve(&b);
            let chi = |p: &PlateFit, w: &Matrix3<f64>| {
                let r = p.plane - Self::rows(center, scale, p) * c;
                (r.transpose() * w * r)[0]
            };
            let (worst, worst_chi) = used.iter().enumerate().map(|(k, (p, w))| (k, chi(p, w))).max_by(|a, b| a.1.total_cmp(&b.1))?;
            if worst_chi > RING_CHI2 {
                used.swap_remove(worst);
                continue;
            }
            let chi_full: f64 = used.iter().map(|(p, w)| chi(p, w)).sum();
            let c0 = wz0 / w0;
            let chi_const: f64 = used
                .iter()
                .map(|(p, w)| {
                    let r = p.plane - Vector3::new(c0, 0.0, 0.0);
                    (r.transpose() * w * r)[0]
                })
                .sum();
            if chi_const - chi_full <= VARIES_CHI2 {
                return None;
            }
            let mut field = Self { center, scale, c, ink: None };
            field.ink = field.ink_ratio(&used);
            return Some(field);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ring(f: &Illumination, x: f64, y: f64, sigma: f64) -> PlateFit {
        let m = Vector3::new(30.0, 0.0, 30.0);
        let g = f.gradient(x, y);
        // The ring's level: the mean of the brightness over it.
        let s2 = f.scale * f.scale;
        let curv = f.c[3] * m[0] / s2 + f.c[4] * m[1] / s2 + f.c[5] * m[2] / s2;
        PlateFit { origin: Point2::new(x, y), plane: Vector3::new(f.level(x, y) + curv, g.x, g.y), covariance: Matrix3::from_diagonal(&Vector3::new(sigma * sigma, 1e-6, 1e-6)), moments: m, dot: None }
    }

    /// 217 (1 - 0.2 r² / 671000) about (641, 510), as the renderer's
    /// vignetting, as a field about (800, 600); and the truth itself.
    fn vignetting() -> (Illumination, impl Fn(f64, f64) -> f64) {
        let truth = |x: f64, y: f64| 217.0 * (1.0 - 0.2 * ((x - 641.0).powi(2) + (y - 510.0).powi(2)) / 671000.0);
        let (center, scale) = (Point2::new(800.0, 600.0), 110.0);
        // Coefficients of the truth in (u, v) about `center`.
        let (dx, dy) = (center.x - 641.0, center.y - 510.0);
        let k = 217.0 * 0.2 / 671000.0;
        let c = SVector::<f64, 6>::from_column_slice(&[truth(center.x, center.y), -2.0 * k * dx * scale, -2.0 * k * dy * scale, -k * scale * scale, 0.0, -k * scale * scale]);
        (Illumination { center, scale, c, ink: None }, truth)
    }

    #[test]
    fn a_vignetted_frame_is_recovered_and_a_flat_one_is_left_alone() {
        let (f, truth) = vignetting();
        let (center, scale) = (f.center, f.scale);
        assert!((f.level(700.0, 650.0) - truth(700.0, 650.0)).abs() < 1e-9);
        let dots: Vec<PlateFit> = (0..9).map(|i| ring(&f, 690.0 + 110.0 * (i % 3) as f64, 490.0 + 110.0 * (i / 3) as f64, 0.08)).collect();
        let fit = Illumination::fit(&dots).expect("varies");
        for d in &dots {
            let (g, t) = (fit.relative_gradient(d.origin.x, d.origin.y).expect("lit"), f.relative_gradient(d.origin.x, d.origin.y).expect("lit"));
            assert!((g - t).norm() < 1e-9 * t.norm().max(1e-6), "{g} vs {t}");
        }
        // A stray ring is dropped, not followed.
        let mut stray = dots.clone();
        stray[4].plane[0] += 5.0;
        let fit = Illumination::fit(&stray).expect("varies");
        let t = f.relative_gradient(800.0, 600.0).expect("lit");
        assert!((fit.relative_gradient(800.0, 600.0).expect("lit") - t).norm() < 1e-6 * t.norm());
        // A flat frame: no brightness model.
        let flat = Illumination { center, scale, c: SVector::<f64, 6>::from_column_slice(&[217.0, 0.0, 0.0, 0.0, 0.0, 0.0]), ink: None };
        let dots: Vec<PlateFit> = (0..9).map(|i| ring(&flat, 690.0 + 110.0 * (i % 3) as f64, 490.0 + 110.0 * (i / 3) as f64, 0.08)).collect();
        assert_eq!(Illumination::fit(&dots), None);
    }

    /// Mutations: the offset's test dropped (ρ fitted on every frame) gives
    /// the offset-free frame a fitted ρ (0.195, off by its noise) in place
    /// of each dot's own; the slope taken as the dot's level times the
    /// relative slope makes the offset frame's about 3x too steep; no dot
    /// dropped loses the ratio to the patched one; no range test takes the odd
    /// frame's ρ of 1.5.
    #[test]
    fn dots_levels_with_an_offset_take_their_slope_from_the_ink_s_ratio() {
        let (f, _) = vignetting();
        // Levels squeezed to a quarter towards a plate's level of 150: a dot
        // of ink ratio 0.2 is at 0.75 · 0.8 · 150 + 0.2 F = 90 + 0.2 F, its
        // slope 0.2 ∇F. Each dot's level is 0.1 off (alternating signs).
        let (rho, offset) = (0.2, 90.0);
        let at = |i: usize| (690.0 + 110.0 * (i % 3) as f64, 490.0 + 110.0 * (i / 3) as f64);
        let frame = |offset: f64, rho: f64| -> Vec<PlateFit> {
            (0..9)
                .map(|i| {
                    let (x, y) = at(i);
                    let mut p = ring(&f, x, y, 0.08);
                    let noise = if i % 2 == 0 { 0.1 } else { -0.1 };
                    p.dot = Some((offset + rho * f.level(x, y) + noise, 0.01));
                    p
                })
                .collect()
        };
        let squeezed = frame(offset, rho);
        let fit = Illumination::fit(&squeezed).expect("varies");
        let fitted = fit.ink.expect("the offset is significant");
        assert!((fitted - rho).abs() < 0.01, "ρ {fitted} against {rho}");
        for (i, p) in squeezed.iter().enumerate() {
            let (x, y) = at(i);
            let fg = p.dot.expect("measured").0;
            let (g, t) = (fit.dot_gradient(x, y, fg, fit.relative_gradient(x, y).expect("lit")), f.gradient(x, y) * rho);
            assert!((g - t).norm() < 0.2 * t.norm(), "dot {i}: slope {g} against {t}");
        }
        // No offset (black is 0): each dot's own ratio, as without levels.
        let plain = frame(0.0, rho);
        let fit = Illumination::fit(&plain).expect("varies");
        assert_eq!(fit.ink, None);
        for (i, p) in plain.iter().enumerate() {
            let (x, y) = at(i);
            let fg = p.dot.expect("measured").0;
            let r = fit.relative_gradient(x, y).expect("lit");
            let (g, t) = (fit.dot_gradient(x, y, fg, r), r * fg);
            assert_eq!(g, t);
        }
        // A patch over one dot (its level a mid grey): dropped, not followed.
        let mut patched = squeezed.clone();
        patched[4].dot = Some((120.0, 0.01));
        let fitted = Illumination::fit(&patched).expect("varies").ink.expect("the others' offset is significant");
        assert!((fitted - rho).abs() < 0.01, "ρ {fitted} against {rho} with a patched dot");
        // Levels no ink gives (darker dots whose level grows faster than the
        // plate's): not a ratio.
        let odd = frame(-200.0, 1.5);
        assert_eq!(Illumination::fit(&odd).expect("varies").ink, None);
        // Fewer than 4 dots with levels: no ratio.
        let few: Vec<PlateFit> = squeezed.iter().enumerate().map(|(i, p)| PlateFit { dot: if i < 3 { p.dot } else { None }, ..*p }).collect();
        assert_eq!(Illumination::fit(&few).expect("varies").ink, None);
    }
}
