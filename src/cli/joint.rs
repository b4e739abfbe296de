//! `jointfree calibrate DIR --camera estimate`: the camera and the robot
//! calibrated in one problem. The camera is first estimated from the images
//! (`jointfree camera`'s two passes), the robot joint-free from those poses
//! (eq. 30); then one bundle adjustment over the intrinsics, every image's
//! pose and every leg's A_i, B_i, q_min, q_max, whose residuals are the
//! dots' centroids (as `jointfree camera`'s) and, for each image with every
//! leg at a stop, each leg's length |A_i − T B_i| minus its stop's length,
//! in units of that leg's residual RMS in the two-step fit. The joint-limit
//! constraints tie the poses together, and through them the focal length.
//!
//! Eye-to-hand only: T = camera_from_pattern = fixed_from_mobile, A_i in
//! the camera frame, B_i in the pattern frame (metres).

use anyhow::{bail, Result};
use jointfree_calib::{calibrate, CalibParams, Method, Observation};
use jointfree_kinematics::limits::LegState;
use jointfree_scene::dataset::{CalibLeg, Calibration, Dataset, CALIB_FORMAT};
use jointfree_scene::Configuration;
use jointfree_vision::{estimate_jointly, IntrinsicsParams, ViewConstraints};
use nalgebra::{DMatrix, DVector, Isometry3, Vector3};

use super::camera::{fit_camera, CameraFit, Flags};

const LEGS: usize = 6;
/// Extra parameters per leg: A (3), B (3), q_min, q_max.
const PER_LEG: usize = 8;

/// The leg-length residuals of the images with every leg at a stop.
struct LegConstraints {
    /// Per view: each leg's stop (`None` for a view with a free leg).
    states: Vec<Option<[LegState; LEGS]>>,
    /// Each leg's residual scale, m.
    sigma: [f64; LEGS],
}

impl ViewConstraints for LegConstraints {
    fn len(&self) -> usize {
        LEGS * PER_LEG
    }

    fn residuals(&self, view: usize, t: &Isometry3<f64>, x: &[f64]) -> Option<(DVector<f64>, DMatrix<f64>, DMatrix<f64>)> {
        let Some(states) = self.states.get(view)? else {
            return Some((DVector::zeros(0), DMatrix::zeros(0, 6), DMatrix::zeros(0, self.len())));
        };
        let mut e = DVector::zeros(LEGS);
        let mut jp = DMatrix::zeros(LEGS, 6);
        let mut jx = DMatrix::zeros(LEGS, self.len());
        let r = t.rotation.to_rotation_matrix();
        for leg in 0..LEGS {
            let o = leg * PER_LEG;
            let a = Vector3::new(x[o], x[o + 1], x[o + 2]);
            let b = Vector3::new(x[o + 3], x[o + 4], x[o + 5]);
            let (q, qcol) = match states[leg] {
                LegState::Min => (x[o + 6], o + 6),
                LegState::Max => (x[o + 7], o + 7),
                LegState::Free => return None,
            };
            let p = (t * nalgebra::Point3::from(b)).coords;
            let d = a - p;
            let len = d.norm();
            if len.is_nan() || len <= 0.0 {
                return None;
            }
            let u = d / len;
            let s = self.sigma[leg];
            e[leg] = (len - q) / s;
            // d|A − p|/dA = u, /dB = −uᵀR, /dq = −1; p moves by δt + δθ × p.
            let ub = -(r.matrix().transpose() * u);
            for k in 0..3 {
                jx[(leg, o + k)] = u[k] / s;
                jx[(leg, o + 3 + k)] = ub[k] / s;
                jp[(leg, k)] = -u[k] / s;
            }
            let up = u.cross(&p);
            for k in 0..3 {
                jp[(leg, 3 + k)] = up[k] / s;
            }
            jx[(leg, qcol)] = -1.0 / s;
        }
        Some((e, jp, jx))
    }
}

/// The joint calibration: its contract calib.toml and the camera.
pub struct Joint {
    pub calibration: Calibration,
    pub camera: jointfree_scene::Camera,
    pub camera_sigma: [f64; 9],
    /// The two-step result (camera first, then the robot on its poses).
    pub two_step: Calibration,
    pub images_used: usize,
    pub leg_chi2_per_constraint: f64,
}

pub fn calibrate_jointly(ds: &Dataset) -> Result<Joint> {
    if ds.configuration != Configuration::EyeToHand {
        bail!("--camera estimate: only eye-to-hand folders are supported (this one is {})", ds.configuration.as_str());
    }
    let fit: CameraFit = fit_camera(ds, &Flags { min_images: 8, ..Flags::default() }).map_err(|r| anyhow::anyhow!("--camera estimate: cannot calibrate the camera: {}", r.why))?;
    // The robot from the camera's poses (eye-to-hand: fixed_from_mobile = camera_from_pattern).
    let obs: Vec<Observation> = fit
        .used
        .iter()
        .zip(&fit.estimate.poses)
        .map(|(&k, p)| Observation { fixed_from_mobile: *p, covariance: None, legs: ds.images[k].legs, joints: ds.images[k].joints })
        .collect();
    let cal = calibrate(&obs, &CalibParams { method: Method::JointFree, use_covariances: false, ..CalibParams::default() }).map_err(|e| anyhow::anyhow!("--camera estimate: the two-step robot calibration failed: {e}"))?;
    let two_step = cal.to_contract(ds.configuration);
    let mut x0 = Vec::with_capacity(LEGS * PER_LEG);
    let mut sigma = [0.0; LEGS];
    for (i, l) in cal.legs.iter().enumerate() {
        let (Some(qmin), Some(qmax)) = (l.q_min, l.q_max) else { bail!("--camera estimate: leg {} has no stop lengths from the two-step fit", i + 1) };
        x0.extend([l.a.x, l.a.y, l.a.z, l.b.x, l.b.y, l.b.z, qmin, qmax]);
        // Floor: a residual RMS of 0 (noise-free data) gives no scale.
        sigma[i] = l.rms_residual.max(1e-7);
    }
    let states = fit.used.iter().map(|&k| ds.images[k].all_at_limits().then_some(ds.images[k].legs)).collect();
    let constraints = LegConstraints { states, sigma };
    let params = IntrinsicsParams { min_images: 8, ..IntrinsicsParams::default() };
    let (est, extra) = estimate_jointly(&fit.views, &ds.pattern, &fit.estimate.camera, &params, &constraints, &x0).map_err(|e| anyhow::anyhow!("--camera estimate: the joint fit failed: {e}"))?;
    let x = &extra.values;
    let sd = |k: usize| extra.covariance[(k, k)].max(0.0).sqrt();
    // Per leg, the RMS of |A − T B| − q over the images at the stops, m.
    let mut rms = [0.0; LEGS];
    let mut count = 0usize;
    for (view, pose) in est.poses.iter().enumerate() {
        if let Some((e, _, _)) = constraints.residuals(view, pose, x) {
            if e.len() == LEGS {
                count += 1;
                for leg in 0..LEGS {
                    rms[leg] += (e[leg] * sigma[leg]).powi(2);
                }
            }
        }
    }
    let legs = (0..LEGS)
        .map(|i| {
            let o = i * PER_LEG;
            CalibLeg {
                a: [x[o], x[o + 1], x[o + 2]],
                b: [x[o + 3], x[o + 4], x[o + 5]],
                q_min: Some(x[o + 6]),
                q_max: Some(x[o + 7]),
                q0: None,
                sigma_a: Some([sd(o), sd(o + 1), sd(o + 2)]),
                sigma_b: Some([sd(o + 3), sd(o + 4), sd(o + 5)]),
                rms_residual: Some((rms[i] / count.max(1) as f64).sqrt()),
            }
        })
        .collect();
    let calibration = Calibration { format: CALIB_FORMAT.into(), method: "joint-free".into(), configuration: ds.configuration, residual_unit: Some("m (leg length)".into()), legs };
    Ok(Joint {
        calibration,
        camera: est.camera,
        camera_sigma: est.sigma,
        two_step,
        images_used: fit.used.len(),
        leg_chi2_per_constraint: extra.chi2 / extra.count.max(1) as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_kinematics::se3::exp_twist;
    use nalgebra::Vector6;

    /// Mutation: the rotation columns as p × u for u × p (their sign
    /// flipped) fail pose column 3.
    #[test]
    fn leg_residual_jacobians_match_finite_differences() {
        let states = [LegState::Min, LegState::Max, LegState::Min, LegState::Min, LegState::Max, LegState::Max];
        let c = LegConstraints { states: vec![Some(states)], sigma: [1e-5, 2e-5, 1e-5, 3e-5, 1e-5, 1e-5] };
        let t = Isometry3::new(Vector3::new(0.02, -0.03, 1.05), Vector3::new(3.0, 0.1, -0.2));
        let x: Vec<f64> = (0..LEGS).flat_map(|i| {
            let a = (i as f64 * 1.05).sin() * 0.2;
            [a, (i as f64 * 1.05).cos() * 0.2, 1.32, 0.1 * a, -0.15 * a, -0.015, 0.30, 0.35]
        }).collect();
        let (e, jp, jx) = c.residuals(0, &t, &x).expect("residuals");
        assert_eq!(e.len(), LEGS);
        let h = 1e-8;
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let (ep, _, _) = c.residuals(0, &(exp_twist(&d) * t), &x).expect("p");
            let (em, _, _) = c.residuals(0, &(exp_twist(&(-d)) * t), &x).expect("m");
            let fd = (ep - em) / (2.0 * h);
            assert!((&fd - jp.column(k)).norm() < 1e-5 * jp.column(k).norm().max(1.0), "pose {k}: {fd} vs {}", jp.column(k));
        }
        for k in 0..x.len() {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[k] += h;
            xm[k] -= h;
            let fd = (c.residuals(0, &t, &xp).expect("p").0 - c.residuals(0, &t, &xm).expect("m").0) / (2.0 * h);
            assert!((&fd - jx.column(k)).norm() < 1e-5 * jx.column(k).norm().max(1.0), "extra {k}: {fd} vs {}", jx.column(k));
        }
    }
}
