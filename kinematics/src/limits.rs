//! The 2^6 configurations in which every leg sits at one of its joint limits
//! (section 5.2): the data of the joint-free calibration (eq. 30).

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::{FkSolution, GoughStewart, KinematicsError, LegLimits, LEGS};

/// Which limit a leg is held at, or none.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LegState {
    Min,
    Max,
    Free,
}

impl LegState {
    pub fn as_str(self) -> &'static str {
        match self {
            LegState::Min => "min",
            LegState::Max => "max",
            LegState::Free => "free",
        }
    }
}

/// Configuration `index` of the 64: bit `i` set means leg `i` at its maximum
/// (the naming of `limits_MM.png` in the data-set contract).
pub fn limit_states(index: usize) -> [LegState; LEGS] {
    std::array::from_fn(|i| if index >> i & 1 == 1 { LegState::Max } else { LegState::Min })
}

/// Leg lengths of configuration `index`.
pub fn limit_lengths(index: usize, limits: &LegLimits) -> [f64; LEGS] {
    std::array::from_fn(|i| if index >> i & 1 == 1 { limits.max[i] } else { limits.min[i] })
}

/// One joint-limit configuration and where forward kinematics put it.
#[derive(Debug, Clone, PartialEq)]
pub struct LimitPose {
    pub index: usize,
    pub legs: [LegState; LEGS],
    pub q: [f64; LEGS],
    /// The pose, or why it is unreachable.
    pub result: Result<FkSolution, KinematicsError>,
    /// Condition number of D_inv at the pose (infinite when unreachable).
    pub condition: f64,
}

/// Forward kinematics of a leg-length target reached by continuation from
/// `home`: the lengths move in `steps` equal increments so that Newton stays
/// on the home assembly branch.
pub fn forward_by_continuation(
    gs: &GoughStewart,
    home: &Isometry3<f64>,
    q: &[f64; LEGS],
    steps: usize,
) -> Result<FkSolution, KinematicsError> {
    let q_home = gs.leg_lengths(home);
    let mut pose = *home;
    let mut last = None;
    for s in 1..=steps.max(1) {
        let t = s as f64 / steps.max(1) as f64;
        let qs: [f64; LEGS] = std::array::from_fn(|i| q_home[i] + t * (q[i] - q_home[i]));
        let sol = gs.forward(&qs, &pose)?;
        pose = sol.fixed_from_mobile;
        last = Some(sol);
    }
    last.ok_or(KinematicsError::FkNotConverged { iterations: 0, residual: f64::INFINITY })
}

/// All 64 joint-limit configurations; unreachable ones carry their error.
pub fn limit_poses(gs: &GoughStewart, limits: &LegLimits, home: &Isometry3<f64>) -> Vec<LimitPose> {
    (0..1 << LEGS)
        .map(|index| {
            let q = limit_lengths(index, limits);
            let result = forward_by_continuation(gs, home, &q, 8);
            let condition = match &result {
                Ok(sol) => gs.condition_number(&sol.fixed_from_mobile),
                Err(_) => f64::INFINITY,
            };
            LimitPose { index, legs: limit_states(index), q, result, condition }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mutation: the bits read from the top (`index >> (LEGS − 1 − i)`) puts
    /// leg 0 at its minimum in 0b000101: fails.
    #[test]
    fn states_follow_the_bit_convention() {
        let s = limit_states(0b000101);
        assert_eq!(s[0], LegState::Max);
        assert_eq!(s[1], LegState::Min);
        assert_eq!(s[2], LegState::Max);
        assert_eq!(s[5], LegState::Min);
        // Every leg is at max in exactly half of the 64.
        for leg in 0..LEGS {
            let n = (0..64).filter(|&k| limit_states(k)[leg] == LegState::Max).count();
            assert_eq!(n, 32);
        }
    }
}
