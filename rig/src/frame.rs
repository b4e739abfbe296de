//! What the loop exchanges with the world: camera frames in, joint
//! velocities out. `N` is the mechanism's joint count: six legs by default,
//! a Delta's three arms.

use jointfree_kinematics::{Isometry3, LEGS};
use jointfree_scene::GrayImage;

use crate::RigError;

/// What a simulator knows about the moment a frame was taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimTruth<const N: usize = LEGS> {
    pub fixed_from_mobile: Isometry3<f64>,
    /// The true joint values: leg lengths (m), or a Delta's arm angles (rad).
    pub leg_lengths: [f64; N],
}

/// One camera frame.
#[derive(Debug, Clone)]
pub struct CameraFrame<const N: usize = LEGS> {
    /// The source's frame counter; a gap means frames were lost on the way.
    pub index: u64,
    /// Capture time, seconds, on the source's clock (only differences count).
    pub timestamp: f64,
    /// The image; `None` from a source that measures poses without one
    /// (a simulated pose sensor, a laser tracker).
    pub image: Option<GrayImage>,
    /// Ground truth, only from a simulator.
    pub truth: Option<SimTruth<N>>,
}

/// Where images come from: a simulated rig, a folder, a video device, a
/// remote rig. `capture` blocks until the next frame is there.
pub trait CameraSource<const N: usize = LEGS> {
    fn capture(&mut self) -> Result<CameraFrame<N>, RigError>;
}

/// Where joint velocities go.
pub trait LegActuators<const N: usize = LEGS> {
    /// Sends the joint velocities (m/s for legs, rad/s for arms), in order.
    /// On a simulator this also lets one control period pass.
    fn send(&mut self, q_dot: &[f64; N]) -> Result<(), RigError>;
}

impl<T: CameraSource<N> + ?Sized, const N: usize> CameraSource<N> for Box<T> {
    fn capture(&mut self) -> Result<CameraFrame<N>, RigError> {
        (**self).capture()
    }
}

impl<T: LegActuators<N> + ?Sized, const N: usize> LegActuators<N> for Box<T> {
    fn send(&mut self, q_dot: &[f64; N]) -> Result<(), RigError> {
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

impl<C: CameraSource<N>, A, const N: usize> CameraSource<N> for Rig<C, A> {
    fn capture(&mut self) -> Result<CameraFrame<N>, RigError> {
        self.camera.capture()
    }
}

impl<C, A: LegActuators<N>, const N: usize> LegActuators<N> for Rig<C, A> {
    fn send(&mut self, q_dot: &[f64; N]) -> Result<(), RigError> {
        self.actuators.send(q_dot)
    }
}

/// A camera and actuators in one, as a trait object (`&mut dyn RigIo`) for
/// code that picks the rig at run time.
pub trait RigIo<const N: usize = LEGS>: CameraSource<N> + LegActuators<N> {}

impl<T: CameraSource<N> + LegActuators<N> + ?Sized, const N: usize> RigIo<N> for T {}
