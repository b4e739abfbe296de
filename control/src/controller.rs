//! The PBVS controller of eq. 15 with its safety layer.

use std::collections::VecDeque;
use std::fmt;

use jointfree_kinematics::{GoughStewart, LEGS};
use nalgebra::{DMatrix, Isometry3, SMatrix, Vector6};

use crate::interaction::{pbvs_twist, rotation_part, servo_error, translation_part};
use crate::mechanism::{JointLimits, ServoModel, Task};
use crate::{ControlError, Gain};

/// Settings of [`Controller`]. `Default` is the paper's λ = 3 with the
/// default scenario's safety limits.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerConfig<const N: usize = LEGS> {
    pub gain: Gain,
    /// Joint-velocity saturation (m/s for legs, rad/s for arms): a larger
    /// command is scaled down as a whole, so the Cartesian direction (and
    /// the decoupling) is kept.
    pub max_leg_speed: f64,
    /// Joint limits of the model; `None` turns the limit stop off.
    pub limits: Option<JointLimits<N>>,
    /// Distance to a limit that counts as reaching it, in the joints' unit.
    pub limit_margin: f64,
    /// How far ahead a command is extrapolated for the limit check, in
    /// control periods (one to run it, one for the camera's latency).
    pub limit_lookahead_frames: f64,
    /// Largest acceptable condition number of D_inv at the measured pose.
    pub max_condition: f64,
    /// A missing pose repeats the last command for up to this many frames
    /// minus one; from the N-th missing frame on the legs are stopped.
    pub max_missing_frames: usize,
    /// Converged when, over the last `settle_frames` frames (all with a
    /// pose), the mean of ᵐt_m* and of u·θ are below these (metres,
    /// radians) and no single frame is beyond `settle_spread` times them.
    /// A translation-only task ([`Task::Translation`]) tests ᵐt_m* alone.
    /// The mean averages the measurement noise out: near the goal the loop
    /// moves far less per frame than vision's noise.
    pub tolerance_translation: f64,
    pub tolerance_rotation: f64,
    pub settle_frames: usize,
    pub settle_spread: f64,
}

impl<const N: usize> Default for ControllerConfig<N> {
    fn default() -> Self {
        Self {
            gain: Gain::Constant(3.0),
            max_leg_speed: 0.05,
            limits: None,
            limit_margin: 5e-4,
            limit_lookahead_frames: 2.0,
            max_condition: 200.0,
            max_missing_frames: 3,
            tolerance_translation: 2e-5,
            tolerance_rotation: 1e-4,
            settle_frames: 10,
            settle_spread: 4.0,
        }
    }
}

impl<const N: usize> ControllerConfig<N> {
    pub fn validate(&self) -> Result<(), ControlError> {
        self.gain.validate()?;
        let bad = |key: &'static str, v: f64| ControlError::InvalidConfig { key, reason: format!("must be finite and > 0, got {v}") };
        for (key, v) in [
            ("max_leg_speed", self.max_leg_speed),
            ("max_condition", self.max_condition),
            ("tolerance_translation", self.tolerance_translation),
            ("tolerance_rotation", self.tolerance_rotation),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(key, v));
            }
        }
        for (key, v) in [("limit_margin", self.limit_margin), ("limit_lookahead_frames", self.limit_lookahead_frames)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ControlError::InvalidConfig { key, reason: format!("must be finite and >= 0, got {v}") });
            }
        }
        if !(self.settle_spread.is_finite() && self.settle_spread >= 1.0) {
            return Err(ControlError::InvalidConfig { key: "settle_spread", reason: format!("must be >= 1, got {}", self.settle_spread) });
        }
        if self.settle_frames == 0 {
            return Err(ControlError::InvalidConfig { key: "settle_frames", reason: "must be >= 1".into() });
        }
        if self.max_missing_frames == 0 {
            return Err(ControlError::InvalidConfig { key: "max_missing_frames", reason: "must be >= 1".into() });
        }
        if let Some(l) = &self.limits {
            if (0..N).any(|i| !(l.min[i].is_finite() && l.max[i].is_finite() && l.min[i] < l.max[i])) {
                return Err(ControlError::InvalidConfig { key: "limits", reason: format!("each min must be below its max: {l:?}") });
            }
        }
        Ok(())
    }
}

/// Why the controller stopped the legs for good (until [`Controller::reset`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StopReason {
    /// The command would have taken joint `leg` to `predicted` (m or rad),
    /// past `limit`.
    LegLimit { leg: usize, predicted: f64, limit: f64, unit: &'static str },
    /// D_inv at the measured pose is too close to a singularity.
    IllConditioned { condition: f64, max: f64 },
    /// The measured pose (or what came of it) was not finite.
    NonFinite,
}

impl StopReason {
    /// Short machine name, for logs and `stopped_because`.
    pub fn as_str(&self) -> &'static str {
        match self {
            StopReason::LegLimit { .. } => "leg_limit",
            StopReason::IllConditioned { .. } => "ill_conditioned",
            StopReason::NonFinite => "non_finite",
        }
    }
}

impl fmt::Display for StopReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StopReason::LegLimit { leg, predicted, limit, unit } => {
                // Legs are numbered from 1 for people, as in every report.
                write!(f, "leg {} would reach {predicted:.6} {unit}, past its limit {limit:.6} {unit}", leg + 1)
            }
            StopReason::IllConditioned { condition, max } => {
                write!(f, "D_inv condition number {condition:.1} exceeds {max:.1}")
            }
            StopReason::NonFinite => write!(f, "non-finite pose or command"),
        }
    }
}

/// What the controller did this frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Status {
    /// Servoing towards the goal.
    Servoing,
    /// Within the tolerances for `settle_frames` frames: legs at rest.
    Converged,
    /// No pose this frame: the last command is repeated (`missing` frames so far).
    Holding { missing: usize },
    /// No pose for `max_missing_frames` frames or more: legs at rest until a pose comes back.
    PoseLost { missing: usize },
    /// A safety stop: legs at rest until reset.
    Stopped(StopReason),
}

impl Status {
    pub fn as_str(&self) -> &'static str {
        match self {
            Status::Servoing => "servoing",
            Status::Converged => "converged",
            Status::Holding { .. } => "holding",
            Status::PoseLost { .. } => "pose_lost",
            Status::Stopped(r) => r.as_str(),
        }
    }

    /// Whether the legs are commanded to rest.
    pub fn is_at_rest(&self) -> bool {
        matches!(self, Status::Converged | Status::PoseLost { .. } | Status::Stopped(_))
    }
}

/// One control output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command<const N: usize = LEGS> {
    /// Joint velocities to send (m/s for legs, rad/s for arms).
    pub q_dot: [f64; N],
    /// The mobile-frame twist they realise in the model, (m/s, rad/s).
    pub twist: Vector6<f64>,
    /// The servo error of this frame's measurement (None without one).
    pub s: Option<Vector6<f64>>,
    /// The gain used.
    pub lambda: f64,
    /// Factor (≤ 1) the command was scaled by to respect the leg speed.
    pub saturation: f64,
    /// Condition number of D_inv at the measured pose, on the task's
    /// columns (NaN without one).
    pub condition: f64,
    /// Joint values (leg lengths, arm angles) the model gives at the
    /// measured pose (None without one).
    pub model_leg_lengths: Option<[f64; N]>,
    pub status: Status,
}

impl<const N: usize> Command<N> {
    /// Zero leg velocities with this status.
    pub fn rest(status: Status) -> Self {
        Command {
            q_dot: [0.0; N],
            twist: Vector6::zeros(),
            s: None,
            lambda: 0.0,
            saturation: 1.0,
            condition: f64::NAN,
            model_leg_lengths: None,
            status,
        }
    }
}

/// Pose-based visual servoing through the differential inverse kinematic
/// model (eq. 15): `q̇ = −λ D_inv(ᶠT_m, ξ) L⁻¹(s) s`. It takes the measured
/// `fixed_from_mobile` (eq. 16 eye-to-hand, 17 eye-in-hand: the caller
/// converts), so the same law serves both configurations. It drives any
/// [`ServoModel`]: the Gough-Stewart platform (the default) on the full
/// error, the Delta on its translation ([`Task`]).
#[derive(Debug, Clone)]
pub struct Controller<M = GoughStewart, const N: usize = LEGS> {
    model: M,
    goal: Isometry3<f64>,
    config: ControllerConfig<N>,
    missing: usize,
    /// The servo errors of the last frames, for the convergence test.
    window: VecDeque<Vector6<f64>>,
    last: [f64; N],
    last_twist: Vector6<f64>,
    stopped: Option<StopReason>,
}

impl<M: ServoModel<N>, const N: usize> Controller<M, N> {
    /// A controller of the (calibrated) `model` towards `fixed_from_goal`.
    pub fn new(model: M, fixed_from_goal: Isometry3<f64>, config: ControllerConfig<N>) -> Result<Self, ControlError> {
        config.validate()?;
        if !model.is_finite() {
            return Err(ControlError::NonFinite { what: "kinematic model" });
        }
        check_pose(&fixed_from_goal, "goal pose")?;
        Ok(Self {
            model,
            goal: fixed_from_goal,
            config,
            missing: 0,
            window: VecDeque::new(),
            last: [0.0; N],
            last_twist: Vector6::zeros(),
            stopped: None,
        })
    }

    pub fn goal(&self) -> &Isometry3<f64> {
        &self.goal
    }

    /// A new goal (teach by showing: the pose measured in a goal image).
    pub fn set_goal(&mut self, fixed_from_goal: Isometry3<f64>) -> Result<(), ControlError> {
        check_pose(&fixed_from_goal, "goal pose")?;
        self.goal = fixed_from_goal;
        self.window.clear();
        Ok(())
    }

    pub fn config(&self) -> &ControllerConfig<N> {
        &self.config
    }

    pub fn model(&self) -> &M {
        &self.model
    }

    /// Clears a safety stop and the frame counters.
    pub fn reset(&mut self) {
        self.stopped = None;
        self.missing = 0;
        self.window.clear();
        self.last = [0.0; N];
        self.last_twist = Vector6::zeros();
    }

    /// One control period: the pose measured this frame (or None when
    /// vision found none) and the period `dt` until the next command.
    pub fn step(&mut self, measured_fixed_from_mobile: Option<&Isometry3<f64>>, dt: f64) -> Command<N> {
        if let Some(reason) = self.stopped {
            return Command::rest(Status::Stopped(reason));
        }
        let Some(pose) = measured_fixed_from_mobile else {
            self.missing += 1;
            self.window.clear();
            if self.missing >= self.config.max_missing_frames {
                self.last = [0.0; N];
                self.last_twist = Vector6::zeros();
                return Command::rest(Status::PoseLost { missing: self.missing });
            }
            let mut c = Command::rest(Status::Holding { missing: self.missing });
            c.q_dot = self.last;
            c.twist = self.last_twist;
            return c;
        };
        self.missing = 0;
        if check_pose(pose, "pose").is_err() || !dt.is_finite() || dt < 0.0 {
            return self.stop(Command::rest(Status::Servoing), StopReason::NonFinite);
        }

        let s = servo_error(pose, &self.goal);
        let task = self.model.task();
        let mut cmd = Command::rest(Status::Servoing);
        cmd.s = Some(s);
        // Out of the model's reach: as singular as it gets.
        let (Some(d_inv), Some(q_model)) = (self.model.d_inv_at(pose), self.model.joints_at(pose)) else {
            cmd.condition = f64::INFINITY;
            return self.stop(cmd, StopReason::IllConditioned { condition: f64::INFINITY, max: self.config.max_condition });
        };
        let condition = condition_number(&d_inv, task);
        cmd.condition = condition;
        cmd.model_leg_lengths = Some(q_model);
        // NaN or infinite (singular) counts as over the threshold.
        if condition.is_nan() || condition > self.config.max_condition {
            return self.stop(cmd, StopReason::IllConditioned { condition, max: self.config.max_condition });
        }

        if self.is_settled(&s, task) {
            self.last = [0.0; N];
            self.last_twist = Vector6::zeros();
            cmd.status = Status::Converged;
            return cmd;
        }

        let (lambda, twist) = match task {
            Task::Full => {
                let lambda = self.config.gain.lambda(s.norm());
                (lambda, pbvs_twist(&s, lambda))
            }
            Task::Translation => {
                // The gain sees the error the loop can reduce.
                let t = translation_part(&s);
                let lambda = self.config.gain.lambda(t.norm());
                let mut twist = Vector6::zeros();
                twist.fixed_rows_mut::<3>(0).copy_from(&(t * lambda));
                (lambda, twist)
            }
        };
        let q_dot = d_inv * twist;
        let peak = q_dot.amax();
        let scale = if peak > self.config.max_leg_speed { self.config.max_leg_speed / peak } else { 1.0 };
        let q_dot: [f64; N] = std::array::from_fn(|i| q_dot[i] * scale);
        cmd.lambda = lambda;
        cmd.saturation = scale;
        if q_dot.iter().any(|v| !v.is_finite()) {
            return self.stop(cmd, StopReason::NonFinite);
        }

        if let Some(limits) = &self.config.limits {
            let horizon = self.config.limit_lookahead_frames * dt;
            for i in 0..N {
                let predicted = q_model[i] + q_dot[i] * horizon;
                let lo = limits.min[i] + self.config.limit_margin;
                let hi = limits.max[i] - self.config.limit_margin;
                // Only a leg moving towards its limit is stopped: one already
                // inside the margin may still back away from it.
                if q_dot[i] < 0.0 && predicted < lo {
                    return self.stop(cmd, StopReason::LegLimit { leg: i, predicted, limit: limits.min[i], unit: self.model.joint_unit() });
                }
                if q_dot[i] > 0.0 && predicted > hi {
                    return self.stop(cmd, StopReason::LegLimit { leg: i, predicted, limit: limits.max[i], unit: self.model.joint_unit() });
                }
            }
        }

        cmd.q_dot = q_dot;
        cmd.twist = twist * scale;
        self.last = q_dot;
        self.last_twist = cmd.twist;
        cmd
    }

    /// Pushes `s` into the window and applies the convergence test.
    fn is_settled(&mut self, s: &Vector6<f64>, task: Task) -> bool {
        let c = &self.config;
        self.window.push_back(*s);
        while self.window.len() > c.settle_frames {
            self.window.pop_front();
        }
        if self.window.len() < c.settle_frames {
            return false;
        }
        let (tt, tr) = (c.tolerance_translation, c.tolerance_rotation);
        let spread = c.settle_spread;
        // A translation-only task cannot reduce the rotation: not judged.
        let tr = if task == Task::Translation { f64::INFINITY } else { tr };
        let each = self.window.iter().all(|s| translation_part(s).norm() < spread * tt && rotation_part(s).norm() < spread * tr);
        let mean = self.window.iter().sum::<Vector6<f64>>() / self.window.len() as f64;
        each && translation_part(&mean).norm() < tt && rotation_part(&mean).norm() < tr
    }

    fn stop(&mut self, mut cmd: Command<N>, reason: StopReason) -> Command<N> {
        self.stopped = Some(reason);
        self.last = [0.0; N];
        self.last_twist = Vector6::zeros();
        cmd.q_dot = [0.0; N];
        cmd.twist = Vector6::zeros();
        cmd.status = Status::Stopped(reason);
        cmd
    }
}

fn check_pose(p: &Isometry3<f64>, what: &'static str) -> Result<(), ControlError> {
    let ok = p.translation.vector.iter().all(|v| v.is_finite()) && p.rotation.coords.iter().all(|v| v.is_finite());
    if ok {
        Ok(())
    } else {
        Err(ControlError::NonFinite { what })
    }
}

/// 2-norm condition number of D_inv on the task's columns (all six, or
/// the translation's three), infinite when singular.
fn condition_number<const N: usize>(m: &SMatrix<f64, N, 6>, task: Task) -> f64 {
    let columns = if task == Task::Translation { 3 } else { 6 };
    // The hexapod's square D_inv keeps the fixed-size SVD (no allocation
    // in the loop's hot path); other shapes go through a dynamic one.
    let (max, min) = if N == 6 && columns == 6 {
        let s = nalgebra::Matrix6::from_fn(|r, c| m[(r, c)]).singular_values();
        (s.max(), s.min())
    } else {
        let s = DMatrix::from_fn(N, columns, |r, c| m[(r, c)]).singular_values();
        (s.max(), s.min())
    };
    if min > 0.0 && max.is_finite() {
        max / min
    } else {
        f64::INFINITY
    }
}
