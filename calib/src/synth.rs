//! Synthetic calibration data: the 64 joint-limit poses of a known robot,
//! with the stops' repeatability, pose-measurement noise of a known
//! covariance and encoder readings with offsets; and the Delta's stop
//! images (`delta_observations`) of a known true Delta. For tests, benchmarks and
//! the `jointfree bench` figures; the true values come with the data.

use jointfree_kinematics::limits::{limit_poses, LegState};
use jointfree_kinematics::robot::ActuatorModel;
use jointfree_kinematics::se3::{perturb_translation_rotation, pose_from_vectors};
use jointfree_kinematics::{ArmLimits, Delta, DeltaDesign, GoughStewart, Isometry3, LegLimits, Matrix6, SimulatedDelta, Vector3, Vector6, DELTA_LEGS, LEGS};
use jointfree_scene::PosePerturbation;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::{CalibError, Observation};

/// What is added to the ideal joint-limit poses.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSpec {
    /// 1σ of the length at which a stop is met, per approach, metres.
    pub limit_repeatability: f64,
    /// 1σ of the measured translation per fixed-frame axis, metres.
    pub translation_sigma: Vector3<f64>,
    /// 1σ of the measured rotation per fixed-frame axis, radians.
    pub rotation_sigma: Vector3<f64>,
    /// Noise of a PnP pose estimate from the pattern's dots seen by this
    /// camera (eye-to-hand: fixed = camera), with this pixel σ, added to the
    /// axis noise above: the realistic, strongly correlated kind (depth and
    /// tilt poorly measured).
    pub pnp: Option<PnpNoise>,
    /// Give each observation its (true) pose covariance.
    pub attach_covariance: bool,
    /// Encoder offsets (1σ) and noise (1σ), metres; `None`: no readings.
    pub encoders: Option<(f64, f64)>,
    /// How many times the 64 configurations are visited (each visit is a
    /// new approach of every stop).
    pub repeats: usize,
    pub seed: u64,
}

impl Default for SynthSpec {
    fn default() -> Self {
        Self {
            limit_repeatability: 1e-5,
            translation_sigma: Vector3::zeros(),
            rotation_sigma: Vector3::zeros(),
            pnp: None,
            attach_covariance: true,
            encoders: Some((0.01, 2e-6)),
            repeats: 1,
            seed: 1,
        }
    }
}

/// Synthetic observations and their truth.
#[derive(Debug, Clone)]
pub struct SynthData {
    pub observations: Vec<Observation>,
    /// The true poses of the same images (the information floor's input).
    pub true_poses: Vec<Isometry3<f64>>,
    /// True leg lengths in each image.
    pub true_lengths: Vec<[f64; LEGS]>,
    /// True encoder offsets q0 of eq. 28: length = reading + q0.
    pub offsets: [f64; LEGS],
}

impl SynthData {
    /// The same images with the true poses and no pose covariance.
    pub fn with_true_poses(&self) -> Vec<Observation> {
        self.observations
            .iter()
            .zip(&self.true_poses)
            .map(|(o, p)| Observation { fixed_from_mobile: *p, covariance: None, ..o.clone() })
            .collect()
    }
}

/// A camera, a pattern and the pixel noise of the dot centres.
#[derive(Debug, Clone, PartialEq)]
pub struct PnpNoise {
    pub camera: jointfree_scene::Camera,
    pub pattern: jointfree_scene::Pattern,
    /// 1σ per image coordinate of each dot centre, pixels.
    pub pixel_sigma: f64,
}

/// Covariance (δt, δθ) of the PnP pose `camera_from_pattern` from the dots
/// of `noise.pattern`, to first order: the inverse of the camera's Fisher
/// information of the pose ([`jointfree_scene::Camera::pose_information`],
/// lens included). `None` when the dots do not fix the pose (singular
/// information, e.g. collinear dots) or one is behind the camera: no
/// covariance then, never a zero one (that would claim perfect certainty).
pub fn pnp_covariance(camera_from_pattern: &Isometry3<f64>, noise: &PnpNoise) -> Option<Matrix6<f64>> {
    // Unit pixel covariance, σ² applied to the inverse: a zero σ (noise-free
    // dots) gives a zero covariance only when the pose is determined.
    let dots: Vec<(usize, nalgebra::Matrix2<f64>)> = (0..noise.pattern.dots.len()).map(|i| (i, nalgebra::Matrix2::identity())).collect();
    let info = noise.camera.pose_information(&noise.pattern, camera_from_pattern, &dots, PosePerturbation::TranslationRotation)?;
    Some(jointfree_scene::invert_information(&info)? * noise.pixel_sigma.powi(2))
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample::<f64, _>(StandardNormal)
}

/// The joint-limit images of `truth` with stops at `limits`, reached from
/// `home`, with the errors of `spec`. Refused when a pose is unreachable
/// ([`CalibError::Kinematics`]) or when `spec.pnp`'s dots do not fix a pose
/// ([`CalibError::UndeterminedPose`]).
pub fn limit_observations(
    truth: &GoughStewart,
    limits: &LegLimits,
    home: &Isometry3<f64>,
    spec: &SynthSpec,
) -> Result<SynthData, CalibError> {
    let nominal = limit_poses(truth, limits, home);
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let offsets: [f64; LEGS] = std::array::from_fn(|_| spec.encoders.map_or(0.0, |(o, _)| o) * normal(&mut rng));
    let mut cov = Matrix6::zeros();
    for k in 0..3 {
        cov[(k, k)] = spec.translation_sigma[k].powi(2);
        cov[(k + 3, k + 3)] = spec.rotation_sigma[k].powi(2);
    }
    let mut data = SynthData { observations: vec![], true_poses: vec![], true_lengths: vec![], offsets };
    for _ in 0..spec.repeats.max(1) {
        for lp in &nominal {
            let sol = lp.result.as_ref().map_err(Clone::clone)?;
            let q: [f64; LEGS] = std::array::from_fn(|i| lp.q[i] + spec.limit_repeatability * normal(&mut rng));
            let pose = truth.forward(&q, &sol.fixed_from_mobile)?.fixed_from_mobile;
            let mut dt = Vector3::from_fn(|k, _| spec.translation_sigma[k] * normal(&mut rng));
            let mut dr = Vector3::from_fn(|k, _| spec.rotation_sigma[k] * normal(&mut rng));
            let mut cov = cov;
            if let Some(pnp) = &spec.pnp {
                let image = data.observations.len();
                let c = pnp_covariance(&pose, pnp).ok_or(CalibError::UndeterminedPose { image })?;
                let l = c.cholesky().map(|ch| ch.l()).unwrap_or_else(Matrix6::zeros);
                let n = l * nalgebra::Vector6::from_fn(|_, _| normal(&mut rng));
                dt += n.fixed_rows::<3>(0);
                dr += n.fixed_rows::<3>(3);
                cov += c;
            }
            let measured = perturb_translation_rotation(&pose, &nalgebra::Vector6::new(dt.x, dt.y, dt.z, dr.x, dr.y, dr.z));
            let joints = spec
                .encoders
                .map(|(_, noise)| std::array::from_fn(|i| q[i] - offsets[i] + noise * normal(&mut rng)));
            let legs: [LegState; LEGS] = lp.legs;
            data.observations.push(Observation {
                fixed_from_mobile: measured,
                covariance: spec.attach_covariance.then_some(cov),
                legs,
                joints,
            });
            data.true_poses.push(pose);
            data.true_lengths.push(truth.leg_lengths(&pose));
        }
    }
    Ok(data)
}

/// The sample Delta of `jointfree_kinematics::delta`'s tests as drawn:
/// base radius 0.2 m, nacelle 0.05 m, arms 0.25 m, forearms 0.6 m.
pub fn delta_design() -> DeltaDesign {
    DeltaDesign { base_radius: 0.2, nacelle_radius: 0.05, arm: 0.25, forearm: 0.6 }
}

/// Eye-to-hand frames of the sample Delta: the camera 1.4 m from the base
/// and turned, the pattern offset and tilted on the nacelle
/// (`fixed_from_base`, `mobile_from_nacelle`).
pub fn delta_frames() -> (Isometry3<f64>, Isometry3<f64>) {
    let fixed_from_base = pose_from_vectors(Vector3::new(0.05, -0.1, 1.4), Vector3::new(2.8, 0.3, -0.2));
    let mobile_from_nacelle = pose_from_vectors(Vector3::new(0.01, 0.02, -0.03), Vector3::new(0.1, -0.2, 0.4));
    (fixed_from_base, mobile_from_nacelle)
}

/// The CAD model of the sample Delta in the sensor frames, its CAD stops
/// (0.1 to 0.9 rad on every arm) and its home pose (every arm at 0.5 rad).
pub fn delta_cad() -> Result<(Delta, ArmLimits, Isometry3<f64>), CalibError> {
    let (fixed_from_base, mobile_from_nacelle) = delta_frames();
    let cad = Delta::from_design(&delta_design(), &fixed_from_base, &mobile_from_nacelle)?;
    let home = fixed_from_base * delta_design().home(0.5)? * mobile_from_nacelle.inverse();
    Ok((cad, ArmLimits::uniform(0.1, 0.9), home))
}

/// Manufacturing errors of a Delta: kinematics' (the scenario's truth uses
/// the same draws).
pub use jointfree_kinematics::delta::DeltaErrors;

/// A true Delta: `cad` with the errors of `errors`, and its true stops
/// ([`jointfree_kinematics::delta::perturbed_delta`]).
pub fn delta_truth(cad: &Delta, cad_limits: &ArmLimits, errors: &DeltaErrors, seed: u64) -> Result<(Delta, ArmLimits), CalibError> {
    Ok(jointfree_kinematics::delta::perturbed_delta(cad, cad_limits, errors, seed)?)
}

/// How the Delta's stop images are taken and measured.
#[derive(Debug, Clone, PartialEq)]
pub struct DeltaSynthSpec {
    /// 1σ of the angle at which a stop is met, per approach, radians.
    pub limit_repeatability: f64,
    /// Covariance of the pose error (δt, δθ), fixed frame; noise is drawn
    /// from it (zero: exact poses).
    pub pose_covariance: Matrix6<f64>,
    /// Give each observation `pose_covariance`.
    pub attach_covariance: bool,
    /// The other two arms visit an n x n grid of angles while one arm is
    /// pressed against a stop (n ≥ 3 gives ≥ 6 spread positions).
    pub grid: usize,
    /// Margin of that grid from the stops, radians.
    pub margin: f64,
    pub seed: u64,
}

impl DeltaSynthSpec {
    /// Vision-like noise: 3 µm per axis and 30 µrad per axis, independent.
    pub fn vision_like(seed: u64) -> Self {
        let mut c = Matrix6::zeros();
        for k in 0..3 {
            c[(k, k)] = 3e-6f64.powi(2);
            c[(k + 3, k + 3)] = 30e-6f64.powi(2);
        }
        Self { limit_repeatability: 4e-5, pose_covariance: c, attach_covariance: true, grid: 3, margin: 0.1, seed }
    }
}

/// The Delta's stop images and their truth.
#[derive(Debug, Clone)]
pub struct DeltaSynthData {
    pub observations: Vec<crate::DeltaObservation>,
    /// The true poses of the same images (the true-pose floor's input).
    pub true_poses: Vec<Isometry3<f64>>,
    /// The true arm angles in each image.
    pub true_angles: Vec<[f64; DELTA_LEGS]>,
}

impl DeltaSynthData {
    /// The same images with their true poses and no covariance.
    pub fn with_true_poses(&self) -> Vec<crate::DeltaObservation> {
        self.observations
            .iter()
            .zip(&self.true_poses)
            .map(|(o, p)| crate::DeltaObservation { fixed_from_mobile: *p, covariance: None, ..o.clone() })
            .collect()
    }
}

/// The calibration sequence on `truth` (stops `limits`), by
/// [`SimulatedDelta::drive_to_stops`] from `home` through
/// [`jointfree_kinematics::delta::stop_sequence`] over the true stops (commands from the truth's
/// angles, open loop). Labels are the rig's `at_stop`; measured poses are the
/// truth plus noise of `spec.pose_covariance`.
pub fn delta_observations(truth: &Delta, limits: &ArmLimits, home: &Isometry3<f64>, spec: &DeltaSynthSpec) -> Result<DeltaSynthData, CalibError> {
    let model = ActuatorModel { limit_repeatability: spec.limit_repeatability, ..ActuatorModel::ideal() };
    let mut rig = SimulatedDelta::new(truth.clone(), *limits, model, *home, 2e-3, spec.seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0x5EED_DE17A);
    let chol = spec.pose_covariance.cholesky().map(|c| c.l()).unwrap_or_else(Matrix6::zeros);
    let sequence = jointfree_kinematics::delta::stop_sequence(limits, spec.grid.max(2), spec.margin);
    let mut data = DeltaSynthData { observations: vec![], true_poses: vec![], true_angles: vec![] };
    for (stops, target) in sequence {
        let q = rig.joint_angles();
        let moves: [f64; DELTA_LEGS] = std::array::from_fn(|i| if stops[i].is_some() { 0.0 } else { target[i] - q[i] });
        let pose = rig.drive_to_stops(stops, moves, 1.0)?;
        let noise = chol * Vector6::from_fn(|_, _| normal(&mut rng));
        data.observations.push(crate::DeltaObservation {
            fixed_from_mobile: perturb_translation_rotation(&pose, &noise),
            covariance: spec.attach_covariance.then_some(spec.pose_covariance),
            stops: rig.at_stop(),
        });
        data.true_poses.push(pose);
        data.true_angles.push(rig.joint_angles());
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_scene::{Dot, Scenario};

    /// Mutation: a plain `try_inverse` for `invert_information` in
    /// `pnp_covariance` gives the collinear limit images covariances with
    /// negative rotation variances (−6.1e13) instead of refusing them: fails.
    #[test]
    fn a_pattern_that_does_not_fix_the_pose_is_refused() {
        let s = Scenario::default_scenario();
        let (camera, pattern) = (s.camera_model(), s.pattern());
        let pose = s.camera_from_pattern(&s.home_pose());
        let good = PnpNoise { camera, pattern: pattern.clone(), pixel_sigma: 0.01 };
        let c = pnp_covariance(&pose, &good).expect("the 9-dot grid fixes the pose");
        assert!(c.cholesky().is_some(), "{c}");
        // Noise-free dots that fix the pose: a true zero.
        assert_eq!(pnp_covariance(&pose, &PnpNoise { pixel_sigma: 0.0, ..good.clone() }), Some(Matrix6::zeros()));
        // Collinear dots through the pattern's origin: the rotation about
        // their line is not seen. No covariance, not a zero one.
        let line = jointfree_scene::Pattern { dots: (0..5).map(|i| Dot { x: 0.02 * i as f64 - 0.04, y: 0.0, r: 0.004 }).collect(), ..pattern };
        let singular = PnpNoise { pattern: line, ..good };
        assert_eq!(pnp_covariance(&pose, &singular), None);
        let spec = SynthSpec { pnp: Some(singular), ..SynthSpec::default() };
        let err = limit_observations(&s.true_model(), &s.true_limits(), &s.home_pose(), &spec).expect_err("must be refused");
        assert_eq!(err, CalibError::UndeterminedPose { image: 0 });
    }
}
