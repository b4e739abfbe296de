//! The controller's end of the [`protocol`](crate::protocol): a rig in
//! another process as a [`CameraSource`] and [`LegActuators`].

use std::net::{TcpStream, ToSocketAddrs};
use std::time::Duration;

use jointfree_kinematics::LEGS;

use crate::protocol::{self, CommandMsg, Message, ProtocolError, RigStatus, StateMsg, Welcome};
use crate::{CameraFrame, CameraSource, LegActuators, RigError};

/// A connected rig.
#[derive(Debug)]
pub struct RemoteRig {
    stream: TcpStream,
    address: String,
    welcome: Welcome,
    seq: u64,
    last_index: Option<u64>,
    /// The frame the last command answered.
    answered: Option<u64>,
    /// The rig's latest state message.
    pub last_state: Option<StateMsg>,
    /// A frame must come within this, or the camera counts as stalled.
    pub stall_timeout: Duration,
    /// More frames than this lost in a row end the run.
    pub max_lost_frames: u64,
    /// Frames lost on the way (index gaps), and stale ones refused.
    pub lost_frames: u64,
    pub stale_frames: u64,
    /// Watchdog stops the rig reported.
    pub watchdog_reports: u64,
    said_bye: bool,
}

impl RemoteRig {
    /// Connects to a rig at `address` (host:port) and says hello as `name`.
    pub fn connect(address: &str, name: &str) -> Result<Self, RigError> {
        let no_device = |reason: String| RigError::NoDevice { source_name: format!("rig {address}"), reason };
        let addrs: Vec<_> = address.to_socket_addrs().map_err(|e| no_device(format!("bad address: {e}")))?.collect();
        let addr = addrs.first().ok_or_else(|| no_device("the address resolves to nothing".into()))?;
        let mut stream = TcpStream::connect_timeout(addr, Duration::from_secs(5)).map_err(|e| no_device(e.to_string()))?;
        let _ = stream.set_nodelay(true);
        stream.set_read_timeout(Some(Duration::from_secs(5))).map_err(|e| RigError::io(format!("rig {address}"), e))?;
        protocol::write_message(&mut stream, &Message::Hello { name: name.into() })?;
        let welcome = match protocol::read_message(&mut stream)? {
            Message::Welcome(w) => w,
            Message::Bye { reason } => return Err(no_device(format!("the rig refused: {reason}"))),
            other => return Err(ProtocolError::Unexpected { expected: "welcome", got: other.name() }.into()),
        };
        let stall_timeout = Duration::from_secs_f64((20.0 * welcome.frame_period_s).max(2.0));
        Ok(Self {
            stream,
            address: address.into(),
            welcome,
            seq: 0,
            last_index: None,
            answered: None,
            last_state: None,
            stall_timeout,
            max_lost_frames: 3,
            lost_frames: 0,
            stale_frames: 0,
            watchdog_reports: 0,
            said_bye: false,
        })
    }

    /// What the rig said about itself.
    pub fn welcome(&self) -> &Welcome {
        &self.welcome
    }

    fn name(&self) -> String {
        format!("rig {}", self.address)
    }

    /// Says bye and closes (also done on drop).
    pub fn leave(&mut self, reason: &str) {
        if !self.said_bye {
            self.said_bye = true;
            let _ = protocol::write_message(&mut self.stream, &Message::Bye { reason: reason.into() });
        }
    }

}

impl Drop for RemoteRig {
    fn drop(&mut self) {
        self.leave("controller done");
    }
}

impl CameraSource for RemoteRig {
    fn capture(&mut self) -> Result<CameraFrame, RigError> {
        self.stream.set_read_timeout(Some(self.stall_timeout)).map_err(|e| RigError::io(self.name(), e))?;
        loop {
            let msg = match protocol::read_message(&mut self.stream) {
                Ok(m) => m,
                Err(ProtocolError::TimedOut) => return Err(RigError::Stalled { source_name: self.name(), waited_ms: self.stall_timeout.as_secs_f64() * 1e3 }),
                Err(ProtocolError::Closed) => return Err(RigError::EndOfStream { source_name: self.name(), frames: self.last_index.map_or(0, |i| i + 1) }),
                Err(e) => return Err(e.into()),
            };
            match msg {
                Message::Frame(f) => {
                    if let Some(last) = self.last_index {
                        if f.index <= last {
                            // A repeated or older frame would steer with a stale pose.
                            self.stale_frames += 1;
                            tracing::warn!("{}: frame {} after frame {last} refused as stale", self.name(), f.index);
                            continue;
                        }
                        let lost = f.index - last - 1;
                        if lost > self.max_lost_frames {
                            return Err(RigError::DroppedFrame { source_name: self.name(), index: last + 1, reason: format!("{lost} frames lost in a row (frames {} to {})", last + 1, f.index - 1) });
                        }
                        if lost > 0 {
                            self.lost_frames += lost;
                            tracing::warn!("{}: {lost} frames lost before frame {}", self.name(), f.index);
                        }
                    }
                    if let Some(img) = &f.image {
                        if (img.width, img.height) != (self.welcome.width, self.welcome.height) {
                            return Err(RigError::WrongSize { source_name: self.name(), index: f.index, width: img.width, height: img.height, expected_width: self.welcome.width, expected_height: self.welcome.height });
                        }
                    }
                    self.last_index = Some(f.index);
                    return Ok(CameraFrame { index: f.index, timestamp: f.timestamp, image: f.image, truth: f.truth });
                }
                Message::State(s) => {
                    if s.status == RigStatus::Watchdog && self.last_state.as_ref().is_none_or(|p| p.watchdog_stops < s.watchdog_stops) {
                        self.watchdog_reports += 1;
                        tracing::warn!("{}: the rig's watchdog stopped the legs: {}", self.name(), s.message);
                    }
                    let stopped = (s.status == RigStatus::Stopped).then(|| s.message.clone());
                    self.last_state = Some(s);
                    if let Some(m) = stopped {
                        return Err(RigError::RigStopped(m));
                    }
                }
                Message::Bye { reason } => {
                    self.said_bye = true;
                    return Err(RigError::RigStopped(format!("the rig left: {reason}")));
                }
                other => return Err(ProtocolError::Unexpected { expected: "frame or state", got: other.name() }.into()),
            }
        }
    }
}

impl LegActuators for RemoteRig {
    /// Each command answers one frame: a second command before the next
    /// frame was captured (the loop's rest commands, or legs driven without
    /// reading the rig's camera) first takes the rig's next frame, image
    /// unused, so that the rig applies it rather than refusing it as stale.
    fn send(&mut self, q_dot: &[f64; LEGS]) -> Result<(), RigError> {
        if q_dot.iter().any(|v| !v.is_finite()) {
            return Err(RigError::Unsupported(format!("refusing to send non-finite leg velocities {q_dot:?}")));
        }
        if self.last_index.is_none() || self.answered == self.last_index {
            self.capture()?;
        }
        let Some(frame_index) = self.last_index else {
            return Err(ProtocolError::OutOfOrder("a command before the first frame".into()).into());
        };
        self.answered = Some(frame_index);
        self.seq += 1;
        protocol::write_message(&mut self.stream, &Message::Command(CommandMsg { seq: self.seq, frame_index, q_dot: *q_dot }))?;
        Ok(())
    }
}
