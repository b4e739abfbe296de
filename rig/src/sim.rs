//! The simulated rigs: the scenario's true robot (a hexapod, a Delta), seen by the renderer.

use std::collections::VecDeque;
use std::time::Instant;

use jointfree_kinematics::robot::{ActuatorModel, Drift, SimulatedRobot};
use jointfree_kinematics::{Isometry3, SimulatedDelta, DELTA_LEGS, LEGS};
use jointfree_render::{PatternLook, Renderer, RobotLook};
use jointfree_scene::scenario::ImageSpec;
use jointfree_scene::delta::DeltaScenario;
use jointfree_scene::{Configuration, Scenario};

use crate::{CameraFrame, CameraSource, LegActuators, RigError, SimTruth};

/// Commands sent but not yet acting: the frame(s) of latency between a
/// command's arrival and the drives, shared by the simulated rigs.
#[derive(Debug, Clone)]
struct CommandDelay<const N: usize> {
    pending: VecDeque<[f64; N]>,
    frames: usize,
}

impl<const N: usize> CommandDelay<N> {
    fn new(frames: usize) -> Self {
        Self { pending: VecDeque::new(), frames }
    }

    /// Queues `q_dot` and gives the command acting now (zero until the
    /// latency has passed).
    fn push(&mut self, q_dot: &[f64; N]) -> [f64; N] {
        self.pending.push_back(*q_dot);
        if self.pending.len() > self.frames { self.pending.pop_front().unwrap_or([0.0; N]) } else { [0.0; N] }
    }
}

/// The pattern (and the robot, when `robot` is given) rendered at
/// `camera_from_pattern`, its time added to `render_seconds`.
fn render_frame(renderer: &mut Renderer, look: &PatternLook, robot: Option<&RobotLook>, camera_from_pattern: &Isometry3<f64>, image: &ImageSpec, index: u64, render_seconds: &mut f64) -> Result<jointfree_scene::GrayImage, RigError> {
    let t0 = Instant::now();
    let frame = match robot {
        Some(robot) => renderer.render_scene(look, robot, camera_from_pattern, image, index),
        None => renderer.render_pattern(look, camera_from_pattern, image, index),
    }
    .map_err(|source| RigError::Render { index, source })?;
    *render_seconds += t0.elapsed().as_secs_f64();
    Ok(frame.image)
}

/// The simulated rig: a [`SimulatedRobot`] with the scenario's true
/// geometry and limits, seen by the renderer (or by no renderer: frames
/// then carry only the truth, for a [`NoisyTruthSensor`]).
pub struct SimulatedRig {
    scenario: Scenario,
    robot: SimulatedRobot,
    renderer: Option<Renderer>,
    look: PatternLook,
    /// Render base, legs and platform too (legs then hide dots).
    robot_look: Option<RobotLook>,
    image: ImageSpec,
    period: f64,
    /// Commands sent but not yet acting (the frame of latency).
    delay: CommandDelay<LEGS>,
    frame_index: u64,
    /// Time spent rendering, seconds, for the benchmark.
    pub render_seconds: f64,
}

impl std::fmt::Debug for SimulatedRig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimulatedRig")
            .field("pose", &self.robot.pose())
            .field("period", &self.period)
            .field("frame_index", &self.frame_index)
            .finish_non_exhaustive()
    }
}

impl SimulatedRig {
    /// A rig of the scenario's true robot at `fixed_from_mobile`, with
    /// actuators `actuators`, one frame of command latency.
    pub fn new(scenario: &Scenario, actuators: ActuatorModel, fixed_from_mobile: Isometry3<f64>, renderer: Option<Renderer>) -> Result<Self, RigError> {
        let s = &scenario.servo;
        let robot = SimulatedRobot::new(scenario.true_model(), scenario.true_limits(), actuators, fixed_from_mobile, s.sim_step, scenario.robot.error_seed ^ 0x5E44)
            .map_err(|source| RigError::Robot { time: 0.0, source })?;
        Ok(Self {
            scenario: scenario.clone(),
            robot,
            renderer,
            look: PatternLook::from_scenario(scenario),
            robot_look: None,
            image: scenario.image.clone(),
            period: 1.0 / s.frame_rate,
            delay: CommandDelay::new(1),
            frame_index: 0,
            render_seconds: 0.0,
        })
    }

    /// The simulated robot: its true pose, leg lengths and clock.
    pub fn robot(&self) -> &SimulatedRobot {
        &self.robot
    }

    /// Schedules a shift of a true platform joint (fault injection for the
    /// model monitor): see [`SimulatedRobot::schedule_drift`].
    pub fn schedule_drift(&mut self, drift: Drift) -> Result<(), RigError> {
        let time = self.robot.time();
        self.robot.schedule_drift(drift).map_err(|source| RigError::Robot { time, source })
    }

    pub fn period(&self) -> f64 {
        self.period
    }

    /// The camera's image size.
    pub fn image_size(&self) -> (u32, u32) {
        (self.scenario.camera.width, self.scenario.camera.height)
    }

    pub fn configuration(&self) -> Configuration {
        self.scenario.camera.configuration
    }

    /// Renders the whole robot (base, legs, platform) with the pattern, so
    /// that legs hide dots as on a real rig. Eye-to-hand only: the robot is
    /// drawn from a camera fixed to the base.
    pub fn with_full_scene(mut self) -> Result<Self, RigError> {
        if self.scenario.camera.configuration != Configuration::EyeToHand {
            return Err(RigError::Unsupported("the full-scene render draws the robot from a fixed camera: eye-to-hand scenarios only".into()));
        }
        self.robot_look = Some(RobotLook::from_scenario(&self.scenario));
        Ok(self)
    }
}

impl CameraSource for SimulatedRig {
    fn capture(&mut self) -> Result<CameraFrame, RigError> {
        let fixed_from_mobile = self.robot.pose();
        let truth = SimTruth { fixed_from_mobile, leg_lengths: self.robot.leg_lengths() };
        let index = self.frame_index;
        self.frame_index += 1;
        let image = match &mut self.renderer {
            Some(r) => {
                let camera_from_pattern = self.scenario.camera_from_pattern(&fixed_from_mobile);
                Some(render_frame(r, &self.look, self.robot_look.as_ref(), &camera_from_pattern, &self.image, index, &mut self.render_seconds)?)
            }
            None => None,
        };
        Ok(CameraFrame { index, timestamp: self.robot.time(), image, truth: Some(truth) })
    }
}

impl LegActuators for SimulatedRig {
    fn send(&mut self, q_dot: &[f64; LEGS]) -> Result<(), RigError> {
        let acting = self.delay.push(q_dot);
        let time = self.robot.time();
        self.robot.apply(&acting, self.period).map_err(|source| RigError::Robot { time, source })
    }
}

/// The simulated Delta rig: a [`SimulatedDelta`] with the scenario's true
/// robot and stops, seen by the renderer (or by none), one frame of command
/// latency, as [`SimulatedRig`] is for the hexapod. Joint velocities are
/// the arms' angular velocities, rad/s.
pub struct SimulatedDeltaRig {
    scenario: DeltaScenario,
    robot: SimulatedDelta,
    renderer: Option<Renderer>,
    look: PatternLook,
    /// Render the arms, forearms and nacelle too (forearms then hide dots).
    robot_look: Option<RobotLook>,
    period: f64,
    delay: CommandDelay<DELTA_LEGS>,
    frame_index: u64,
    /// Time spent rendering, seconds.
    pub render_seconds: f64,
}

impl std::fmt::Debug for SimulatedDeltaRig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimulatedDeltaRig").field("pose", &self.robot.pose()).field("period", &self.period).field("frame_index", &self.frame_index).finish_non_exhaustive()
    }
}

impl SimulatedDeltaRig {
    /// The scenario's true Delta at `fixed_from_mobile`, drives `actuators`.
    pub fn new(scenario: &DeltaScenario, actuators: ActuatorModel, fixed_from_mobile: Isometry3<f64>, renderer: Option<Renderer>) -> Result<Self, RigError> {
        let (truth, limits) = scenario.truth().map_err(|e| RigError::Unsupported(format!("scenario {:?}: {e}", scenario.name)))?;
        let s = &scenario.servo;
        let robot = SimulatedDelta::new(truth, limits, actuators, fixed_from_mobile, s.sim_step, scenario.delta.error_seed ^ 0x5E44)
            .map_err(|source| RigError::Robot { time: 0.0, source })?;
        let p = &scenario.pattern;
        Ok(Self {
            scenario: scenario.clone(),
            robot,
            renderer,
            look: PatternLook { pattern: scenario.pattern(), plate_level: p.plate_level, dot_level: p.dot_level },
            robot_look: None,
            period: 1.0 / s.frame_rate,
            delay: CommandDelay::new(1),
            frame_index: 0,
            render_seconds: 0.0,
        })
    }

    /// The simulated Delta: its true pose, arm angles and clock.
    pub fn robot(&self) -> &SimulatedDelta {
        &self.robot
    }

    pub fn period(&self) -> f64 {
        self.period
    }

    /// Renders the arms, forearm parallelograms and nacelle with the
    /// pattern. Eye-to-hand only, as for the hexapod.
    pub fn with_full_scene(mut self) -> Result<Self, RigError> {
        if self.scenario.camera.configuration != Configuration::EyeToHand {
            return Err(RigError::Unsupported("the full-scene render draws the robot from a fixed camera: eye-to-hand scenarios only".into()));
        }
        self.robot_look = Some(RobotLook::delta(self.robot.truth(), &self.look.pattern));
        Ok(self)
    }
}

impl CameraSource<DELTA_LEGS> for SimulatedDeltaRig {
    fn capture(&mut self) -> Result<CameraFrame<DELTA_LEGS>, RigError> {
        let fixed_from_mobile = self.robot.pose();
        let truth = SimTruth { fixed_from_mobile, leg_lengths: self.robot.joint_angles() };
        let index = self.frame_index;
        self.frame_index += 1;
        let image = match &mut self.renderer {
            Some(r) => {
                let camera_from_pattern = self.scenario.camera_from_pattern(&fixed_from_mobile);
                Some(render_frame(r, &self.look, self.robot_look.as_ref(), &camera_from_pattern, &self.scenario.image, index, &mut self.render_seconds)?)
            }
            None => None,
        };
        Ok(CameraFrame { index, timestamp: self.robot.time(), image, truth: Some(truth) })
    }
}

impl LegActuators<DELTA_LEGS> for SimulatedDeltaRig {
    fn send(&mut self, q_dot: &[f64; DELTA_LEGS]) -> Result<(), RigError> {
        let acting = self.delay.push(q_dot);
        let time = self.robot.time();
        self.robot.apply(&acting, self.period).map_err(|source| RigError::Robot { time, source })
    }
}
