//! The matches a pattern's partial symmetries (a shifted or turned grid)
//! make of the same blobs, to be weighed against the one the search found.

use nalgebra::Matrix2;

use super::{cross, Ctx, Grid, Hypothesis};

/// Matches of the same blobs through the pattern's partial symmetries: each
/// orientation-preserving rigid motion T of the pattern plane that maps
/// nearly all of `pairs`' pattern dots onto pattern dots gives the pairs
/// (T(j), blob), grown by homography. T is found from anchors, three
/// matched dots far apart: a rival that keeps two of them is found.
pub(super) fn symmetric_matches(ctx: &Ctx, pairs: &[(usize, usize)], pat_nn_dist: &[f64]) -> Vec<Hypothesis> {
    let pat = ctx.pat;
    let mut out = Vec::new();
    if pairs.len() < crate::MIN_DOTS {
        return out;
    }
    let nn = pat_nn_dist.iter().copied().fold(f64::INFINITY, f64::min);
    if !(nn.is_finite() && nn > 0.0) {
        return out;
    }
    let tol = 0.25 * nn;
    let pgrid = Grid::new(pat, nn);
    // Anchors: the first matched dot, the one farthest from it, and the one
    // farthest from both.
    let js: Vec<usize> = pairs.iter().map(|p| p.0).collect();
    let a0 = js[0];
    let far = |from: &[usize]| js.iter().copied().max_by(|&x, &y| {
        let dx = from.iter().map(|&f| (pat[x] - pat[f]).norm()).fold(f64::INFINITY, f64::min);
        let dy = from.iter().map(|&f| (pat[y] - pat[f]).norm()).fold(f64::INFINITY, f64::min);
        dx.total_cmp(&dy)
    });
    let Some(a1) = far(&[a0]) else { return out };
    let Some(a2) = far(&[a0, a1]) else { return out };
    // A rival must keep nearly every pair to contend (the score counts pairs).
    let needed = crate::MIN_DOTS.max(pairs.len().saturating_sub(ctx.params.contention_margin.max(0) as usize + 1));
    let mut seen: Vec<Vec<(usize, usize)>> = Vec::new();
    for (ja, jb) in [(a0, a1), (a0, a2), (a1, a2)] {
        let d1 = pat[jb] - pat[ja];
        if d1.norm() < tol {
            continue;
        }
        for k in 0..pat.len() {
            for l in 0..pat.len() {
                if k == l {
                    continue;
                }
                let d2 = pat[l] - pat[k];
                if (d2.norm() - d1.norm()).abs() > tol {
                    continue;
                }
                let theta = cross(&d1, &d2).atan2(d1.dot(&d2));
                let rot = Matrix2::new(theta.cos(), -theta.sin(), theta.sin(), theta.cos());
                let map = |j: usize| rot * (pat[j] - pat[ja]) + pat[k];
                let mut moved = Vec::with_capacity(pairs.len());
                let mut lost = 0usize;
                for &(j, b) in pairs {
                    match pgrid.nearest(pat, &map(j), tol) {
                        Some(t) => moved.push((t, b)),
                        None => lost += 1,
                    }
                    if lost + needed > pairs.len() {
                        break;
                    }
                }
                if moved.len() < needed {
                    continue;
                }
                moved.sort();
                if moved.iter().all(|p| pairs.contains(p)) || seen.contains(&moved) {
                    continue;
                }
                seen.push(moved.clone());
                if let Some(g) = ctx.grow(moved) {
                    out.push(g);
                }
            }
        }
    }
    out
}
