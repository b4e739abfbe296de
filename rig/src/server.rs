//! A rig behind the [`protocol`](crate::protocol): one controller at a time,
//! frames out, commands in, a watchdog between them.

use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use jointfree_kinematics::LEGS;
use jointfree_scene::Configuration;

use crate::protocol::{self, CommandMsg, FrameMsg, Message, ProtocolError, RigStatus, StateMsg, Welcome};
use crate::{CameraSource, LegActuators, RigError, SimulatedRig};

/// What [`serve_rig`] needs of a rig beyond frames and legs.
pub trait ServedRig: CameraSource + LegActuators {
    /// The camera's frame period, s.
    fn frame_period(&self) -> f64;
    /// The camera's image size.
    fn image_size(&self) -> (u32, u32);
    fn configuration(&self) -> Configuration;
}

impl ServedRig for SimulatedRig {
    fn frame_period(&self) -> f64 {
        self.period()
    }
    fn image_size(&self) -> (u32, u32) {
        SimulatedRig::image_size(self)
    }
    fn configuration(&self) -> Configuration {
        SimulatedRig::configuration(self)
    }
}

/// How the rig serves.
#[derive(Debug, Clone, PartialEq)]
pub struct ServeOptions {
    /// Legs stop when no valid command came for this long after a frame.
    /// Default: 3 frame periods.
    pub watchdog: Option<Duration>,
    /// Serve one controller, then return.
    pub once: bool,
    /// Send frames no faster than the frame period (a real camera's pace);
    /// otherwise the next frame follows the command (lock-step simulation).
    pub paced: bool,
    /// Zero-velocity periods run after a controller leaves, so that the
    /// rig comes to rest before the summary.
    pub rest_frames: usize,
    /// How long to wait for the controller's hello.
    pub hello_timeout: Duration,
    /// The rig's name in the welcome.
    pub name: String,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self { watchdog: None, once: false, paced: false, rest_frames: 50, hello_timeout: Duration::from_secs(5), name: "jointfree rig".into() }
    }
}

/// Why a session with a controller ended.
#[derive(Debug, Clone, PartialEq)]
pub enum SessionEnd {
    /// The controller said bye.
    ControllerLeft(String),
    /// The connection closed without a bye (a killed controller).
    ConnectionLost,
    /// The controller sent a malformed message: the session was refused.
    Malformed(ProtocolError),
    /// The rig itself failed (a camera, a hard stop).
    RigFailed(String),
}

impl SessionEnd {
    pub fn as_str(&self) -> &'static str {
        match self {
            SessionEnd::ControllerLeft(_) => "controller_left",
            SessionEnd::ConnectionLost => "connection_lost",
            SessionEnd::Malformed(_) => "malformed_message",
            SessionEnd::RigFailed(_) => "rig_failed",
        }
    }
}

/// What happened while serving.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ServeSummary {
    pub sessions: usize,
    pub frames: u64,
    /// Commands applied, and refused (stale, out of order, for another frame).
    pub commands: u64,
    pub refused: u64,
    /// Times the watchdog stopped the legs.
    pub watchdog_stops: u64,
    /// How the last session ended.
    pub last_end: Option<SessionEnd>,
    /// Wall time from the last applied command to the legs' stop at the
    /// last session's end (or the last watchdog stop), ms.
    pub stop_after_ms: Option<f64>,
    /// Per applied command: wall time from the frame's capture (its image
    /// ready) to the command received, ms.
    pub latency_ms: Vec<f64>,
}

impl ServeSummary {
    /// The state message that reports these counters.
    fn state(&self, last_seq: u64, status: RigStatus, message: String) -> StateMsg {
        StateMsg { last_seq, commands: self.commands, refused: self.refused, watchdog_stops: self.watchdog_stops, status, message }
    }

    /// The `p`-quantile (0..=1, nearest rank) of the capture-to-command
    /// latency, ms; `None` before any command.
    pub fn latency_quantile_ms(&self, p: f64) -> Option<f64> {
        let mut v = self.latency_ms.clone();
        v.sort_by(f64::total_cmp);
        v.get(((v.len() as f64 - 1.0) * p.clamp(0.0, 1.0)).round() as usize).copied()
    }
}

/// A listening rig.
#[derive(Debug)]
pub struct RigServer {
    listener: TcpListener,
}

impl RigServer {
    pub fn bind(addr: impl ToSocketAddrs + std::fmt::Debug) -> Result<Self, RigError> {
        let text = format!("{addr:?}");
        let listener = TcpListener::bind(addr).map_err(|e| RigError::io(format!("listening on {text}"), e))?;
        Ok(Self { listener })
    }

    pub fn local_addr(&self) -> Result<SocketAddr, RigError> {
        self.listener.local_addr().map_err(|e| RigError::io("the listening address", e))
    }

    /// Serves controllers one after the other (only the first with `once`).
    /// `on_state` sees each state message as it is sent.
    pub fn serve<R: ServedRig + ?Sized>(&self, rig: &mut R, options: &ServeOptions, mut on_state: impl FnMut(&StateMsg)) -> Result<ServeSummary, RigError> {
        let mut summary = ServeSummary::default();
        loop {
            let (stream, peer) = self.listener.accept().map_err(|e| RigError::io("accepting a controller", e))?;
            tracing::info!("controller connected from {peer}");
            let end = session(stream, rig, options, &mut summary, &mut on_state)?;
            tracing::info!("controller {peer}: session ended ({})", end.as_str());
            summary.sessions += 1;
            summary.last_end = Some(end);
            if options.once {
                return Ok(summary);
            }
        }
    }
}

/// Binds `addr` and serves (see [`RigServer::serve`]).
pub fn serve_rig<R: ServedRig + ?Sized>(addr: &str, rig: &mut R, options: &ServeOptions) -> Result<ServeSummary, RigError> {
    RigServer::bind(addr)?.serve(rig, options, |_| {})
}

/// What the rig waits for after sending a frame.
enum Answer {
    Command(CommandMsg, Instant),
    Watchdog,
    End(SessionEnd),
}

fn session<R: ServedRig + ?Sized>(mut stream: TcpStream, rig: &mut R, options: &ServeOptions, summary: &mut ServeSummary, on_state: &mut impl FnMut(&StateMsg)) -> Result<SessionEnd, RigError> {
    let period = rig.frame_period();
    let watchdog = options.watchdog.unwrap_or_else(|| Duration::from_secs_f64(3.0 * period));
    let _ = stream.set_nodelay(true);
    let set_timeout = |s: &TcpStream, d: Duration| s.set_read_timeout(Some(d.max(Duration::from_micros(100)))).map_err(|e| RigError::io("setting the read timeout", e));
    set_timeout(&stream, options.hello_timeout)?;
    match protocol::read_message(&mut stream) {
        Ok(Message::Hello { name }) => tracing::info!("controller `{name}`"),
        Ok(other) => {
            let e = ProtocolError::Unexpected { expected: "hello", got: other.name() };
            let _ = protocol::write_message(&mut stream, &Message::Bye { reason: e.to_string() });
            return Ok(SessionEnd::Malformed(e));
        }
        Err(ProtocolError::Closed) => return Ok(SessionEnd::ConnectionLost),
        Err(e) => {
            let _ = protocol::write_message(&mut stream, &Message::Bye { reason: e.to_string() });
            return Ok(SessionEnd::Malformed(e));
        }
    }
    let (width, height) = rig.image_size();
    let welcome = Welcome { width, height, frame_period_s: period, watchdog_s: watchdog.as_secs_f64(), configuration: rig.configuration(), name: options.name.clone() };
    if protocol::write_message(&mut stream, &Message::Welcome(welcome)).is_err() {
        return Ok(SessionEnd::ConnectionLost);
    }
    let mut last_seq = 0u64;
    let mut status = RigStatus::Running;
    let mut last_command: Option<Instant> = None;
    let end = loop {
        let frame = match rig.capture() {
            Ok(f) => f,
            Err(e) => {
                let _ = protocol::write_message(&mut stream, &Message::Bye { reason: e.to_string() });
                break SessionEnd::RigFailed(e.to_string());
            }
        };
        let captured = Instant::now();
        summary.frames += 1;
        let index = frame.index;
        let msg = Message::Frame(FrameMsg { index, timestamp: frame.timestamp, image: frame.image, truth: frame.truth });
        if protocol::write_message(&mut stream, &msg).is_err() {
            break SessionEnd::ConnectionLost;
        }
        let answer = loop {
            let left = watchdog.saturating_sub(captured.elapsed());
            if left.is_zero() {
                break Answer::Watchdog;
            }
            set_timeout(&stream, left)?;
            match protocol::read_message(&mut stream) {
                Ok(Message::Command(c)) if c.frame_index == index && c.seq > last_seq => break Answer::Command(c, Instant::now()),
                Ok(Message::Command(c)) => {
                    // Stale (an earlier frame's), from the future, or a repeated sequence number.
                    summary.refused += 1;
                    tracing::warn!("refused command {} for frame {} (waiting for frame {index}, last sequence {last_seq})", c.seq, c.frame_index);
                }
                Ok(Message::Bye { reason }) => break Answer::End(SessionEnd::ControllerLeft(reason)),
                Ok(other) => {
                    let e = ProtocolError::Unexpected { expected: "command", got: other.name() };
                    let _ = protocol::write_message(&mut stream, &Message::Bye { reason: e.to_string() });
                    break Answer::End(SessionEnd::Malformed(e));
                }
                Err(ProtocolError::TimedOut) => break Answer::Watchdog,
                Err(ProtocolError::Closed) => break Answer::End(SessionEnd::ConnectionLost),
                Err(e) => {
                    let _ = protocol::write_message(&mut stream, &Message::Bye { reason: e.to_string() });
                    break Answer::End(SessionEnd::Malformed(e));
                }
            }
        };
        let (q_dot, message) = match answer {
            Answer::Command(c, received) => {
                last_seq = c.seq;
                summary.commands += 1;
                summary.latency_ms.push((received - captured).as_secs_f64() * 1e3);
                last_command = Some(received);
                status = RigStatus::Running;
                (c.q_dot, String::new())
            }
            Answer::Watchdog => {
                if status != RigStatus::Watchdog {
                    summary.watchdog_stops += 1;
                    summary.stop_after_ms = last_command.map(|t| t.elapsed().as_secs_f64() * 1e3);
                    tracing::warn!("watchdog: no command for frame {index} within {:.0} ms, legs stopped", watchdog.as_secs_f64() * 1e3);
                }
                status = RigStatus::Watchdog;
                ([0.0; LEGS], format!("no valid command within {:.0} ms: legs stopped", watchdog.as_secs_f64() * 1e3))
            }
            Answer::End(end) => break end,
        };
        if let Err(e) = rig.send(&q_dot) {
            let _ = protocol::write_message(&mut stream, &Message::State(summary.state(last_seq, RigStatus::Stopped, e.to_string())));
            break SessionEnd::RigFailed(e.to_string());
        }
        let state = summary.state(last_seq, status, message);
        on_state(&state);
        if protocol::write_message(&mut stream, &Message::State(state)).is_err() {
            break SessionEnd::ConnectionLost;
        }
        if options.paced {
            let next = Duration::from_secs_f64(period).saturating_sub(captured.elapsed());
            std::thread::sleep(next);
        }
    };
    // The controller is gone (or refused): the legs stop now, whatever they were doing.
    if status == RigStatus::Running {
        summary.stop_after_ms = last_command.map(|t| t.elapsed().as_secs_f64() * 1e3).or(summary.stop_after_ms);
    }
    for _ in 0..options.rest_frames.max(1) {
        if let Err(e) = rig.send(&[0.0; LEGS]) {
            tracing::warn!("stopping the legs after the session: {e}");
            break;
        }
    }
    Ok(end)
}
