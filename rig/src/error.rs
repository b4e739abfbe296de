use thiserror::Error;

/// Everything that can go wrong between the loop and the world: a camera
/// source, the actuators, the simulated rig or the rig protocol. Messages
/// name the source (a folder, a device, an address) and what is wrong.
#[derive(Debug, Error)]
pub enum RigError {
    /// A camera source could not be opened.
    #[error("{source_name}: cannot open the camera source: {reason}")]
    NoDevice { source_name: String, reason: String },
    /// A frame of the wrong size for the camera model.
    #[error("{source_name}: frame {index} is {width}x{height} but the camera is {expected_width}x{expected_height}")]
    WrongSize { source_name: String, index: u64, width: u32, height: u32, expected_width: u32, expected_height: u32 },
    /// A frame failed to arrive or to decode.
    #[error("{source_name}: frame {index} was dropped: {reason}")]
    DroppedFrame { source_name: String, index: u64, reason: String },
    /// No more frames.
    #[error("{source_name}: end of stream after {frames} frames")]
    EndOfStream { source_name: String, frames: u64 },
    /// No frame within the time a frame should take.
    #[error("{source_name}: no frame for {waited_ms:.0} ms (the camera stalled)")]
    Stalled { source_name: String, waited_ms: f64 },
    /// The simulated robot refused a motion.
    #[error("simulated robot at t = {time:.3} s: {source}")]
    Robot { time: f64, source: jointfree_kinematics::KinematicsError },
    /// The renderer failed on a frame.
    #[error("rendering frame {index}: {source}")]
    Render { index: u64, source: jointfree_render::RenderError },
    /// A scenario the rig cannot run.
    #[error("{0}")]
    Unsupported(String),
    /// The rig stopped the legs by itself (watchdog, a hard stop) and says why.
    #[error("the rig stopped the legs: {0}")]
    RigStopped(String),
    /// A message of the rig protocol was malformed, truncated, out of order
    /// or of another version.
    #[error("rig protocol: {0}")]
    Protocol(#[from] crate::protocol::ProtocolError),
    /// Reading or writing a socket or a file.
    #[error("{context}: {source}")]
    Io { context: String, source: std::io::Error },
}

impl RigError {
    pub(crate) fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        RigError::Io { context: context.into(), source }
    }
}
