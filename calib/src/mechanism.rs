//! One entry point for the joint-free calibration of any parallel
//! mechanism: images taken with joints pressed against their stops, each
//! with its measured pose, give the model control needs. The constraint is
//! the same for every mechanism (a pressed joint's far end is a fixed point
//! of the fixed frame: eq. 30); what it identifies differs. The six legs of
//! a Gough-Stewart platform are identified whole (A_i, B_i and the stop
//! lengths, from a closed-form start); a Delta's stops leave each arm's
//! radius and plane tilt to its CAD model ([`crate::delta`]), so it needs one.

use jointfree_kinematics::limits::LegState;
use jointfree_kinematics::{ArmLimits, Delta, GoughStewart, Isometry3, LegLimits, Matrix6, DELTA_LEGS, LEGS};

use crate::{calibrate, calibrate_delta, CalibError, CalibParams, CalibrationEstimate, DeltaCalibration, DeltaObservation, Observation, Start};

/// One image: the measured pose and which joints sit at a stop.
#[derive(Debug, Clone, PartialEq)]
pub struct StopImage<const N: usize> {
    /// `fixed_from_mobile` as measured.
    pub fixed_from_mobile: Isometry3<f64>,
    /// Covariance of its fixed-frame error (δt, δθ), translation first.
    pub covariance: Option<Matrix6<f64>>,
    /// Per joint: `Some(true)` at its upper stop, `Some(false)` at its lower
    /// one, `None` anywhere between.
    pub stops: [Option<bool>; N],
}

/// A calibrated model, its stops and the method's report.
#[derive(Debug, Clone)]
pub struct JointFreeResult<M, L, R> {
    pub model: M,
    pub limits: L,
    pub report: R,
}

/// What a mechanism's joint-free calibration takes and gives.
pub trait JointFreeCalibration<const N: usize>: Sized {
    /// Its joint limits (m for legs, rad for arms).
    type Limits;
    /// The method's own diagnostics (per joint: σ, condition number, residuals).
    type Report;
    /// Whether the stops leave parameters that only a CAD model supplies.
    const NEEDS_CAD: bool;

    /// Calibrates from `images`; `cad` is the CAD model and its stops,
    /// required where [`Self::NEEDS_CAD`] (refused, naming it, when missing)
    /// and a start otherwise.
    fn calibrate_joint_free(images: &[StopImage<N>], cad: Option<(&Self, &Self::Limits)>) -> Result<JointFreeResult<Self, Self::Limits, Self::Report>, CalibError>;
}

impl JointFreeCalibration<LEGS> for GoughStewart {
    type Limits = LegLimits;
    type Report = CalibrationEstimate;
    const NEEDS_CAD: bool = false;

    fn calibrate_joint_free(images: &[StopImage<LEGS>], cad: Option<(&Self, &LegLimits)>) -> Result<JointFreeResult<Self, LegLimits, CalibrationEstimate>, CalibError> {
        let obs: Vec<Observation> = images
            .iter()
            .map(|im| Observation {
                fixed_from_mobile: im.fixed_from_mobile,
                covariance: im.covariance,
                legs: im.stops.map(|s| match s {
                    Some(true) => LegState::Max,
                    Some(false) => LegState::Min,
                    None => LegState::Free,
                }),
                joints: None,
            })
            .collect();
        let start = cad.map_or(Start::ClosedForm, |(m, _)| Start::Nominal(Box::new(m.clone())));
        let est = calibrate(&obs, &CalibParams { start, ..CalibParams::default() })?;
        let mut limits = cad.map_or(LegLimits { min: [0.0; LEGS], max: [0.0; LEGS] }, |(_, l)| *l);
        for (i, leg) in est.legs.iter().enumerate().take(LEGS) {
            match (leg.q_min, leg.q_max) {
                (Some(lo), Some(hi)) => {
                    limits.min[i] = lo;
                    limits.max[i] = hi;
                }
                // The joint-free method identifies both stop lengths of every leg.
                _ => return Err(CalibError::InvalidParameter { name: "limits", reason: format!("leg {i}: the joint-free solve gave no stop lengths") }),
            }
        }
        Ok(JointFreeResult { model: est.model(), limits, report: est })
    }
}

impl JointFreeCalibration<DELTA_LEGS> for Delta {
    type Limits = ArmLimits;
    type Report = DeltaCalibration;
    const NEEDS_CAD: bool = true;

    fn calibrate_joint_free(images: &[StopImage<DELTA_LEGS>], cad: Option<(&Self, &ArmLimits)>) -> Result<JointFreeResult<Self, ArmLimits, DeltaCalibration>, CalibError> {
        let Some((start, cad_limits)) = cad else {
            return Err(CalibError::InvalidParameter {
                name: "CAD model",
                reason: "a Delta's stops do not identify its arms' radii l_i nor the tilt of their planes about the stop chords: its calibration needs the CAD model".into(),
            });
        };
        let obs: Vec<DeltaObservation> = images.iter().map(|im| DeltaObservation { fixed_from_mobile: im.fixed_from_mobile, covariance: im.covariance, stops: im.stops }).collect();
        let c = calibrate_delta(&obs, start, cad_limits)?;
        Ok(JointFreeResult { model: c.model.clone(), limits: c.limits, report: c })
    }
}
