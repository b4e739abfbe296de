//! What the loop exchanges with the world: camera frames in, leg velocities out.

use jointfree_kinematics::{Isometry3, LEGS};
use jointfree_scene::GrayImage;

use crate::RigError;

/// What a simulator knows about the moment a frame was taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimTruth {
    pub fixed_from_mobile: Isometry3<f64>,
    pub leg_lengths: [f64; LEGS],
}

/// One camera frame.
#[derive(Debug, Clone)]
pub struct CameraFrame {
    /// The source's frame counter; a gap means frames were lost on the way.
    pub index: u64,
    /// Capture time, seconds, on the source's clock (only differences count).
    pub timestamp: f64,
    /// The image; `None` from a source that measures poses without one
    /// (a simulated pose sensor, a laser tracker).
    pub image: Option<GrayImage>,
    /// Ground truth, only from a simulator.
    pub truth: Option<SimTruth>,
}

/// Where images come from: a simulated rig, a folder, a video device, a
/// remote rig. `capture` blocks until the next frame is there.
pub trait CameraSource {
    fn capture(&mut self) -> Result<CameraFrame, RigError>;
}

/// Where leg velocities go.
pub trait LegActuators {
    /// Sends six leg velocities, m/s, legs in order. On a simulator this
    /// also lets one control period pass.
    fn send(&mut self, q_dot: &[f64; LEGS]) -> Result<(), RigError>;
}

impl<T: CameraSource + ?Sized> CameraSource for Box<T> {
    fn capture(&mut self) -> Result<CameraFrame, RigError> {
        (**self).capture()
    }
}

impl<T: LegActuators + ?Sized> LegActuators for Box<T> {
    fn send(&mut self, q_dot: &[f64; LEGS]) -> Result<(), RigError> {
        (**self).send(q_dot)
    }
}

/// A camera and a set of actuators that are not one object (a video device
/// and legs driven over the protocol, say), joined for [`crate::run_servo`].
#[derive(Debug)]
pub struct Rig<C, A> {
    pub camera: C,
    pub actuators: A,
}

impl<C: CameraSource, A> CameraSource for Rig<C, A> {
    fn capture(&mut self) -> Result<CameraFrame, RigError> {
        self.camera.capture()
    }
}

impl<C, A: LegActuators> LegActuators for Rig<C, A> {
    fn send(&mut self, q_dot: &[f64; LEGS]) -> Result<(), RigError> {
        self.actuators.send(q_dot)
    }
}

/// A camera and actuators in one, as a trait object (`&mut dyn RigIo`) for
/// code that picks the rig at run time.
pub trait RigIo: CameraSource + LegActuators {}

impl<T: CameraSource + LegActuators + ?Sized> RigIo for T {}
