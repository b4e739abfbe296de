//! The differential method (eq. 18-19) offline: A_i, B_i from recorded
//! servo runs, the commanded leg velocities against the poses vision
//! measured, no joint readings.
//!
//! Eq. 18 says `q̇_i = D_inv_i(pose) τ`. In integrated form (`drive.rs`),
//! over each segment of trusted motion the displacement the commands
//! predict equals `‖R B_i + t − A_i‖` at the segment's frames minus an
//! unknown offset (the leg's length at its start, which no sensor reads).
//! Per leg, Gauss-Newton on the six coordinates of A_i and B_i, the offsets
//! eliminated, each frame weighted by vision's covariance projected on the
//! leg. It is the classical joint-offset calibration (Zhuang et al 1998)
//! with the joint displacement taken from the commands: eq. 19's "the
//! application of a given joint velocity is sufficiently repeatable" here
//! means that the drive model (lag, dead band, backlash) predicts the
//! displacement.
//!
//! What it identifies depends on how the runs move: a single servo run
//! follows one path, along which A_i and B_i are nearly confounded (a
//! translation moves ᶠu and ᵐu alike); the condition number and the
//! weakest direction's 1σ say how well.

use jointfree_kinematics::{GoughStewart, Isometry3, Matrix6, Vector3, Vector6, LEGS};
use nalgebra::SymmetricEigen;

use crate::drive::{CommandQueue, LegDrive, Segmenter};
use crate::monitor::MonitorConfig;
use crate::CalibError;

/// One frame of a recorded run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunFrame {
    /// Capture time, seconds.
    pub time: f64,
    /// The measured `fixed_from_mobile` and its fixed-frame covariance.
    pub measured: Option<(Isometry3<f64>, Matrix6<f64>)>,
    /// The leg velocities sent in answer to this frame, m/s.
    pub sent: [f64; LEGS],
}

/// One leg's result.
#[derive(Debug, Clone, PartialEq)]
pub struct DifferentialLeg {
    pub a: Vector3<f64>,
    pub b: Vector3<f64>,
    /// 1σ from the pose covariances.
    pub sigma_a: Vector3<f64>,
    pub sigma_b: Vector3<f64>,
    /// 2-norm condition number of the (A_i, B_i) information matrix (both in metres).
    pub condition: f64,
    /// 1σ along the least determined direction of (A_i, B_i), metres, and that direction.
    pub weakest_sigma: f64,
    pub weakest_direction: Vector6<f64>,
    pub observations: usize,
    pub segments: usize,
    /// Residual χ² (pose covariances as weights) over its degrees of freedom.
    pub chi2_per_dof: f64,
    /// RMS of the leg-length residuals, metres.
    pub rms_residual: f64,
    pub iterations: usize,
}

/// The whole calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct DifferentialEstimate {
    pub model: GoughStewart,
    pub legs: Vec<DifferentialLeg>,
}

#[derive(Debug, Clone, Copy)]
struct Point {
    pose: Isometry3<f64>,
    cov: Matrix6<f64>,
    segment: u64,
    displacement: f64,
}

/// Calibrates A_i, B_i from `runs` (each a run's frames in time order),
/// starting from `start`, with the drives' model and latency of `config`.
pub fn calibrate_differential(runs: &[Vec<RunFrame>], start: &GoughStewart, config: &MonitorConfig) -> Result<DifferentialEstimate, CalibError> {
    let mut points: Vec<Vec<Point>> = vec![Vec::new(); LEGS];
    let mut next_segment = 0u64;
    for run in runs {
        let mut drives: Vec<LegDrive> = (0..LEGS).map(|_| LegDrive::new(config.actuators, config.dead_band_margin)).collect();
        let mut segmenters: Vec<Segmenter> = vec![Segmenter::default(); LEGS];
        let mut queue = CommandQueue::<LEGS>::new(config.latency_frames);
        let base = next_segment;
        let mut max_segment = 0u64;
        for (k, f) in run.iter().enumerate() {
            if f.sent.iter().any(|v| !v.is_finite()) {
                return Err(CalibError::NonFinite { image: k, what: "leg-velocity command" });
            }
            let acting = queue.acting();
            queue.push(f.sent);
            let Some(prev) = k.checked_sub(1).map(|j| &run[j]) else { continue };
            let h = f.time - prev.time;
            if !(h.is_finite() && h > 0.0) {
                return Err(CalibError::InvalidParameter { name: "frame times", reason: format!("frame {k} is not after frame {}", k - 1) });
            }
            let posed = prev.measured.is_some() && f.measured.is_some();
            for i in 0..LEGS {
                let iv = drives[i].step(acting[i], h);
                let (first, point) = segmenters[i].advance(&iv, posed);
                for (p, frame) in [(first, prev), (point, f)] {
                    if let (Some(p), Some((pose, cov))) = (p, frame.measured) {
                        max_segment = max_segment.max(p.segment + 1);
                        points[i].push(Point { pose, cov, segment: base + p.segment, displacement: p.displacement });
                    }
                }
            }
        }
        next_segment = base + max_segment;
    }
    let legs = (0..LEGS).map(|i| solve_leg(i, &points[i], start.a[i], start.b[i], config.noise_floor)).collect::<Result<Vec<_>, _>>()?;
    let model = GoughStewart::new(std::array::from_fn(|i| legs[i].a), std::array::from_fn(|i| legs[i].b));
    Ok(DifferentialEstimate { model, legs })
}

fn solve_leg(leg: usize, points: &[Point], a0: Vector3<f64>, b0: Vector3<f64>, floor: f64) -> Result<DifferentialLeg, CalibError> {
    let mut segments: Vec<u64> = points.iter().map(|p| p.segment).collect();
    segments.dedup();
    segments.sort_unstable();
    segments.dedup();
    let nseg = segments.len();
    if points.len() < nseg + 7 {
        return Err(CalibError::TooFewObservations { leg, method: "differential", found: points.len().saturating_sub(nseg), needed: 7 });
    }
    let (mut a, mut b) = (a0, b0);
    let mut iterations = 0;
    loop {
        let lin = linearise(points, &a, &b, floor, &segments);
        let eig = SymmetricEigen::new(lin.info);
        let max = eig.eigenvalues.max();
        let min = eig.eigenvalues.min();
        // NaN counts as degenerate too.
        if min.partial_cmp(&(max * 1e-14)) != Some(std::cmp::Ordering::Greater) {
            return Err(CalibError::Degenerate { leg, condition: if min > 0.0 { (max / min).sqrt() } else { f64::INFINITY } });
        }
        let step = -eig.eigenvectors * Matrix6::from_diagonal(&eig.eigenvalues.map(|l| 1.0 / l)) * eig.eigenvectors.transpose() * lin.gradient;
        a += step.fixed_rows::<3>(0);
        b += step.fixed_rows::<3>(3);
        iterations += 1;
        if step.norm() < 1e-12 || iterations >= 30 {
            let lin = linearise(points, &a, &b, floor, &segments);
            let eig = SymmetricEigen::new(lin.info);
            let cov = eig.eigenvectors * Matrix6::from_diagonal(&eig.eigenvalues.map(|l| 1.0 / l)) * eig.eigenvectors.transpose();
            let (kmin, lmin) = eig.eigenvalues.iter().enumerate().fold((0, f64::INFINITY), |m, (k, &l)| if l < m.1 { (k, l) } else { m });
            let sig = Vector6::from_fn(|k, _| cov[(k, k)].max(0.0).sqrt());
            let dof = points.len() - nseg - 6;
            return Ok(DifferentialLeg {
                a,
                b,
                sigma_a: sig.fixed_rows::<3>(0).into_owned(),
                sigma_b: sig.fixed_rows::<3>(3).into_owned(),
                condition: (eig.eigenvalues.max() / lmin).sqrt(),
                weakest_sigma: 1.0 / lmin.sqrt(),
                weakest_direction: eig.eigenvectors.column(kmin).into_owned(),
                observations: points.len(),
                segments: nseg,
                chi2_per_dof: lin.chi2 / dof.max(1) as f64,
                rms_residual: (lin.sum_sq / points.len() as f64).sqrt(),
                iterations,
            });
        }
    }
}

struct Linearised {
    info: Matrix6<f64>,
    gradient: Vector6<f64>,
    chi2: f64,
    sum_sq: f64,
}

/// Normal equations of the offsets-eliminated problem at (a, b).
fn linearise(points: &[Point], a: &Vector3<f64>, b: &Vector3<f64>, floor: f64, segments: &[u64]) -> Linearised {
    // Residual, Jacobian over (A, B) and weight of every point.
    let rows: Vec<(usize, f64, Vector6<f64>, f64)> = points
        .iter()
        .map(|p| {
            let rb = p.pose.rotation * b;
            let l = rb + p.pose.translation.vector - a;
            let q = l.norm();
            let uf = l / q;
            let um = p.pose.rotation.inverse() * uf;
            let mut jp = Vector6::zeros();
            jp.fixed_rows_mut::<3>(0).copy_from(&uf);
            jp.fixed_rows_mut::<3>(3).copy_from(&rb.cross(&uf));
            let var = (jp.transpose() * p.cov * jp)[(0, 0)].max(0.0) + floor * floor;
            let mut j = Vector6::zeros();
            j.fixed_rows_mut::<3>(0).copy_from(&(-uf));
            j.fixed_rows_mut::<3>(3).copy_from(&um);
            let s = segments.binary_search(&p.segment).unwrap_or(0);
            (s, q - p.displacement, j, 1.0 / var)
        })
        .collect();
    let mut sums = vec![(0.0, 0.0, Vector6::zeros()); segments.len()];
    for (s, r, j, w) in &rows {
        sums[*s].0 += w;
        sums[*s].1 += w * r;
        sums[*s].2 += *w * j;
    }
    let mut out = Linearised { info: Matrix6::zeros(), gradient: Vector6::zeros(), chi2: 0.0, sum_sq: 0.0 };
    for (s, r, j, w) in &rows {
        let (sw, sr, sj) = &sums[*s];
        let r = r - sr / sw;
        let j = j - sj / *sw;
        out.info += *w * j * j.transpose();
        out.gradient += *w * r * j;
        out.chi2 += w * r * r;
        out.sum_sq += r * r;
    }
    out
}
