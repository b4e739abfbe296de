//! The closed loop of section 3 as a library: camera frames → a pose sensor
//! (vision) → the PBVS controller → six leg-velocity commands, one frame at
//! a time, against any rig that implements two traits.
//!
//! # What it takes and gives
//! - A [`CameraSource`] gives [`CameraFrame`]s (an image, a capture
//!   timestamp, a frame counter; ground truth only from a simulator).
//!   Provided: the [`SimulatedRig`], an image-sequence folder
//!   ([`FolderSource`]), OpenCV's `VideoCapture` ([`VideoSource`]: a device,
//!   a video file or a GStreamer pipeline) and a remote rig over the
//!   [`protocol`] ([`RemoteRig`]).
//! - A [`PoseSensor`] turns a frame into `camera_from_pattern`
//!   ([`VisionSensor`]: vision's tracker with its gates; [`NoisyTruthSensor`]:
//!   the simulator's truth plus noise).
//! - [`LegActuators`] take six leg velocities (the simulated rig, or a rig
//!   behind the protocol). [`Rig`] joins a camera and actuators that are
//!   separate objects.
//! - [`run_servo`] runs the loop and gives a [`ServoRun`]: every frame's
//!   [`FrameRecord`] and a typed [`Outcome`].
//! - [`protocol`] is the versioned wire format between a controller and a
//!   rig in another process; [`serve_rig`] puts any rig behind it with a
//!   watchdog, [`RemoteRig`] is the controller's end.
//!
//! # Conventions
//! - Frames as in the paper: f fixed, m mobile. A sensor measures
//!   `camera_from_pattern`; [`SensorPose`] (the observation adapter) turns
//!   it into `fixed_from_mobile` — the measurement itself eye-to-hand
//!   (eq. 16), its inverse eye-in-hand (eq. 17) — and carries vision's
//!   covariance along: one convention in every crate, 6x6 over the
//!   fixed-frame error (δt, δθ), translation first, the true pose being
//!   `(exp([δθ]×)·R, t + δt)`; eye-in-hand it is that of the inverse.
//! - SI units: seconds, metres, radians; leg velocities in m/s, legs in
//!   order 1..6 (index 0..5).
//!
//! # Timing model
//! One frame of the loop, at the camera's period T (the scenario's
//! `frame_rate`): the source delivers the frame captured at time t_k; the
//! sensor measures it; the controller computes q̇_k from that pose; the
//! command is sent. The simulated rig applies a command one frame after it
//! arrives (the frame of latency of a real camera-to-drive chain): q̇_k acts
//! over [t_{k+1}, t_{k+2}). Time is the frames' capture timestamps, not the
//! wall clock: a slow computer runs the simulation slower, not differently.
//! A real rig runs on its own clock; its frames' timestamps say when they
//! were taken, and a command that comes late acts late. Across the
//! [`protocol`], each command names the frame it answers; the rig's
//! watchdog stops the legs when no valid command has come for its timeout
//! (3 frame periods by default), so a controller that dies or stalls leaves
//! the legs at rest, not running on the last command. A stale image (one
//! that repeats a frame index, or arrives after its successors) is refused
//! by [`RemoteRig`] as out of order; a gap in frame indices means frames
//! were lost and is logged, the loop going on from the newest frame.

mod error;
mod frame;
mod observation;
pub mod protocol;
mod remote;
mod sensor;
mod server;
mod servo;
mod sim;
mod source;

pub use error::RigError;
pub use frame::{CameraFrame, CameraSource, LegActuators, Rig, RigIo, SimTruth};
pub use observation::SensorPose;
pub use remote::RemoteRig;
pub use sensor::{Measurement, NoisyTruthSensor, PatternSearch, PoseSensor, VisionSensor};
pub use server::{serve_rig, RigServer, ServeOptions, ServeSummary, ServedRig, SessionEnd};
pub use servo::{run_servo, status_name, ErrorNorms, FrameRecord, Goal, LoopConfig, Outcome, ServoRun};
pub use sim::{SimulatedDeltaRig, SimulatedRig};
pub use source::{FolderSource, VideoSource};

#[cfg(test)]
mod servo_tests;
