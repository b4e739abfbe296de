//! The rig protocol, version 1: how a controller and a rig in another
//! process (`jointfree rig-sim`, or a real rig's driver) talk over one TCP
//! connection. The README's "Driving a rig over the network" documents it
//! for a driver's author; this module is the reference implementation.
//!
//! Every message is a 12-byte header and a payload, little-endian:
//!
//! | bytes | field |
//! |---|---|
//! | 0-3 | magic `JFRP` |
//! | 4 | protocol version, 1 |
//! | 5 | kind: 1 hello, 2 welcome, 3 frame, 4 command, 5 state, 6 bye |
//! | 6-7 | reserved, 0 |
//! | 8-11 | payload length n (u32), at most [`MAX_PAYLOAD`] |
//! | 12.. | payload, n bytes |
//!
//! Payloads (f64 are IEEE 754 binary64, strings are a u16 byte count and UTF-8):
//! - hello (controller → rig): name (string).
//! - welcome (rig → controller): width u32, height u32, frame period s f64,
//!   watchdog s f64, configuration u8 (0 eye-to-hand, 1 eye-in-hand), name (string).
//! - frame (rig → controller): index u64, capture timestamp s f64, flags u8
//!   (bit 0: image follows, bit 1: truth follows); image: width u32, height
//!   u32, max value u16, bytes per pixel u8 (1 or 2), then width·height
//!   pixels row-major from the top-left (u8, or u16); truth (simulators
//!   only): fixed_from_mobile translation 3 f64 and unit quaternion
//!   (x, y, z, w) 4 f64 (not a rotation vector: the truth travels bit for
//!   bit), leg lengths 6 f64.
//! - command (controller → rig): sequence number u64 (strictly increasing),
//!   the index of the frame it answers u64, six leg velocities m/s f64.
//! - state (rig → controller, after each frame's command or watchdog):
//!   last applied sequence u64, commands applied u64, commands refused u64,
//!   watchdog stops u64, status u8 (0 running, 1 watchdog: legs stopped
//!   for want of a command, 2 stopped: the rig stopped for good), message (string).
//! - bye (either way): reason (string). The sender then closes.
//!
//! A session: the controller connects and sends hello; the rig answers
//! welcome; then, for each frame, the rig sends frame k and waits for the
//! command answering k. A command that arrives in time is applied, one that
//! names another frame or repeats a sequence number is refused (counted,
//! not applied); with no valid command within the watchdog time the rig
//! stops the legs and says `watchdog` in its next state. Either end may
//! send bye. A malformed message (bad magic, another version, unknown kind,
//! a payload too long, too short or with non-finite numbers) ends the
//! session: the rig stops the legs and closes.

use std::io::{Read, Write};

use jointfree_kinematics::{Isometry3, LEGS};
use nalgebra::{Quaternion, Translation3, UnitQuaternion};
use jointfree_scene::{Configuration, GrayImage};
use thiserror::Error;

use crate::SimTruth;

pub const MAGIC: [u8; 4] = *b"JFRP";
pub const VERSION: u8 = 1;
pub const HEADER_LEN: usize = 12;
/// The largest payload: a 16-bit 4096 x 4096 image with room to spare.
pub const MAX_PAYLOAD: u32 = 40 << 20;

/// Why bytes are not a valid message.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ProtocolError {
    #[error("bad magic {0:02x?}: not a jointfree rig-protocol message")]
    BadMagic([u8; 4]),
    #[error("protocol version {got}, this end speaks {VERSION}")]
    Version { got: u8 },
    #[error("unknown message kind {0}")]
    UnknownKind(u8),
    #[error("reserved header bytes {0:02x?}, must be 0")]
    Reserved([u8; 2]),
    #[error("payload of {len} bytes is over the limit of {MAX_PAYLOAD}")]
    TooLarge { len: u32 },
    #[error("{kind} message truncated: {need} bytes needed, {got} there")]
    Truncated { kind: &'static str, need: usize, got: usize },
    #[error("{kind} message has {extra} bytes past its end")]
    TrailingBytes { kind: &'static str, extra: usize },
    #[error("{kind} message: {what}")]
    BadValue { kind: &'static str, what: String },
    #[error("out of order: {0}")]
    OutOfOrder(String),
    #[error("expected a {expected} message, got {got}")]
    Unexpected { expected: &'static str, got: &'static str },
    #[error("connection closed by the other end")]
    Closed,
    #[error("no message within the read timeout")]
    TimedOut,
    #[error("{0}")]
    Io(String),
}

/// What the rig says about itself when a controller connects.
#[derive(Debug, Clone, PartialEq)]
pub struct Welcome {
    pub width: u32,
    pub height: u32,
    pub frame_period_s: f64,
    pub watchdog_s: f64,
    pub configuration: Configuration,
    pub name: String,
}

/// One camera frame on the wire.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameMsg {
    pub index: u64,
    pub timestamp: f64,
    pub image: Option<GrayImage>,
    pub truth: Option<SimTruth>,
}

/// Six leg velocities answering one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandMsg {
    pub seq: u64,
    pub frame_index: u64,
    pub q_dot: [f64; LEGS],
}

/// The rig's status.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RigStatus {
    /// Legs follow the commands.
    Running,
    /// No valid command came within the watchdog time: legs stopped until the next one.
    Watchdog,
    /// The rig stopped for good (a hard stop, an error): see the message.
    Stopped,
}

/// The rig's state after a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct StateMsg {
    pub last_seq: u64,
    pub commands: u64,
    pub refused: u64,
    pub watchdog_stops: u64,
    pub status: RigStatus,
    pub message: String,
}

/// A message of the protocol.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    Hello { name: String },
    Welcome(Welcome),
    Frame(FrameMsg),
    Command(CommandMsg),
    State(StateMsg),
    Bye { reason: String },
}

impl Message {
    fn kind(&self) -> u8 {
        match self {
            Message::Hello { .. } => 1,
            Message::Welcome(_) => 2,
            Message::Frame(_) => 3,
            Message::Command(_) => 4,
            Message::State(_) => 5,
            Message::Bye { .. } => 6,
        }
    }

    /// The kind's name, for messages.
    pub fn name(&self) -> &'static str {
        kind_name(self.kind()).unwrap_or("?")
    }
}

fn kind_name(kind: u8) -> Option<&'static str> {
    Some(match kind {
        1 => "hello",
        2 => "welcome",
        3 => "frame",
        4 => "command",
        5 => "state",
        6 => "bye",
        _ => return None,
    })
}

fn put_str(out: &mut Vec<u8>, s: &str) {
    // Strings are short names and reasons: cut at a char boundary below 64 KiB.
    let mut end = s.len().min(u16::MAX as usize);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    out.extend_from_slice(&(end as u16).to_le_bytes());
    out.extend_from_slice(&s.as_bytes()[..end]);
}

fn put_f64s(out: &mut Vec<u8>, v: &[f64]) {
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

/// The bytes of one message, header included.
pub fn encode(msg: &Message) -> Vec<u8> {
    // The header first, its length patched in at the end: a frame's pixels
    // are copied once.
    let mut p = Vec::with_capacity(HEADER_LEN + match msg {
        Message::Frame(FrameMsg { image: Some(img), .. }) => img.data.len() * if img.max_value <= 255 { 1 } else { 2 } + 128,
        _ => 64,
    });
    p.extend_from_slice(&MAGIC);
    p.push(VERSION);
    p.push(msg.kind());
    p.extend_from_slice(&[0, 0, 0, 0, 0, 0]);
    match msg {
        Message::Hello { name } => put_str(&mut p, name),
        Message::Welcome(w) => {
            p.extend_from_slice(&w.width.to_le_bytes());
            p.extend_from_slice(&w.height.to_le_bytes());
            put_f64s(&mut p, &[w.frame_period_s, w.watchdog_s]);
            p.push(match w.configuration {
                Configuration::EyeToHand => 0,
                Configuration::EyeInHand => 1,
            });
            put_str(&mut p, &w.name);
        }
        Message::Frame(f) => {
            p.extend_from_slice(&f.index.to_le_bytes());
            put_f64s(&mut p, &[f.timestamp]);
            p.push(u8::from(f.image.is_some()) | u8::from(f.truth.is_some()) << 1);
            if let Some(img) = &f.image {
                p.extend_from_slice(&img.width.to_le_bytes());
                p.extend_from_slice(&img.height.to_le_bytes());
                p.extend_from_slice(&img.max_value.to_le_bytes());
                if img.max_value <= 255 {
                    p.push(1);
                    p.extend(img.data.iter().map(|&v| v.min(255) as u8));
                } else {
                    p.push(2);
                    for v in &img.data {
                        p.extend_from_slice(&v.to_le_bytes());
                    }
                }
            }
            if let Some(t) = &f.truth {
                let tr = t.fixed_from_mobile.translation.vector;
                let q = t.fixed_from_mobile.rotation.coords;
                put_f64s(&mut p, &[tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w]);
                put_f64s(&mut p, &t.leg_lengths);
            }
        }
        Message::Command(c) => {
            p.extend_from_slice(&c.seq.to_le_bytes());
            p.extend_from_slice(&c.frame_index.to_le_bytes());
            put_f64s(&mut p, &c.q_dot);
        }
        Message::State(s) => {
            for v in [s.last_seq, s.commands, s.refused, s.watchdog_stops] {
                p.extend_from_slice(&v.to_le_bytes());
            }
            p.push(match s.status {
                RigStatus::Running => 0,
                RigStatus::Watchdog => 1,
                RigStatus::Stopped => 2,
            });
            put_str(&mut p, &s.message);
        }
        Message::Bye { reason } => put_str(&mut p, reason),
    }
    let len = (p.len() - HEADER_LEN) as u32;
    p[8..12].copy_from_slice(&len.to_le_bytes());
    p
}

/// A payload being read, with its kind for the error messages.
struct Cursor<'a> {
    kind: &'static str,
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], ProtocolError> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len());
        let Some(end) = end else {
            return Err(ProtocolError::Truncated { kind: self.kind, need: self.at.saturating_add(n), got: self.bytes.len() });
        };
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], ProtocolError> {
        let s = self.take(N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    fn u8(&mut self) -> Result<u8, ProtocolError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, ProtocolError> {
        Ok(u16::from_le_bytes(self.array()?))
    }
    fn u32(&mut self) -> Result<u32, ProtocolError> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    fn u64(&mut self) -> Result<u64, ProtocolError> {
        Ok(u64::from_le_bytes(self.array()?))
    }

    /// A finite f64, named for the error.
    fn f64(&mut self, what: &str) -> Result<f64, ProtocolError> {
        let v = f64::from_le_bytes(self.array()?);
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.bad(format!("{what} is not finite ({v})")))
        }
    }

    fn f64s<const N: usize>(&mut self, what: &str) -> Result<[f64; N], ProtocolError> {
        let mut a = [0.0; N];
        for v in &mut a {
            *v = self.f64(what)?;
        }
        Ok(a)
    }

    fn string(&mut self) -> Result<String, ProtocolError> {
        let n = self.u16()? as usize;
        let s = self.take(n)?;
        String::from_utf8(s.to_vec()).map_err(|_| self.bad("string is not UTF-8".into()))
    }

    fn bad(&self, what: String) -> ProtocolError {
        ProtocolError::BadValue { kind: self.kind, what }
    }

    fn finish(&self) -> Result<(), ProtocolError> {
        match self.bytes.len() - self.at {
            0 => Ok(()),
            extra => Err(ProtocolError::TrailingBytes { kind: self.kind, extra }),
        }
    }
}

/// The header's payload length and kind, checked.
fn parse_header(h: &[u8; HEADER_LEN]) -> Result<(u8, u32), ProtocolError> {
    let magic = [h[0], h[1], h[2], h[3]];
    if magic != MAGIC {
        return Err(ProtocolError::BadMagic(magic));
    }
    if h[4] != VERSION {
        return Err(ProtocolError::Version { got: h[4] });
    }
    let kind = h[5];
    if kind_name(kind).is_none() {
        return Err(ProtocolError::UnknownKind(kind));
    }
    if h[6..8] != [0, 0] {
        return Err(ProtocolError::Reserved([h[6], h[7]]));
    }
    let len = u32::from_le_bytes([h[8], h[9], h[10], h[11]]);
    if len > MAX_PAYLOAD {
        return Err(ProtocolError::TooLarge { len });
    }
    Ok((kind, len))
}

fn parse_payload(kind: u8, payload: &[u8]) -> Result<Message, ProtocolError> {
    let mut c = Cursor { kind: kind_name(kind).unwrap_or("?"), bytes: payload, at: 0 };
    let msg = match kind {
        1 => Message::Hello { name: c.string()? },
        2 => {
            let (width, height) = (c.u32()?, c.u32()?);
            let frame_period_s = c.f64("frame period")?;
            let watchdog_s = c.f64("watchdog")?;
            if frame_period_s <= 0.0 || watchdog_s <= 0.0 {
                return Err(c.bad(format!("frame period {frame_period_s} s and watchdog {watchdog_s} s must be > 0")));
            }
            let configuration = match c.u8()? {
                0 => Configuration::EyeToHand,
                1 => Configuration::EyeInHand,
                v => return Err(c.bad(format!("configuration {v}, expected 0 or 1"))),
            };
            Message::Welcome(Welcome { width, height, frame_period_s, watchdog_s, configuration, name: c.string()? })
        }
        3 => {
            let index = c.u64()?;
            let timestamp = c.f64("timestamp")?;
            let flags = c.u8()?;
            if flags & !3 != 0 {
                return Err(c.bad(format!("flags {flags:#04x}: only bits 0 and 1 are defined")));
            }
            let image = if flags & 1 != 0 {
                let (width, height, max_value, bpp) = (c.u32()?, c.u32()?, c.u16()?, c.u8()?);
                if width == 0 || height == 0 || max_value == 0 {
                    return Err(c.bad(format!("image {width}x{height} with max value {max_value}")));
                }
                if !matches!((bpp, max_value > 255), (1, false) | (2, true)) {
                    return Err(c.bad(format!("{bpp} bytes per pixel for max value {max_value}")));
                }
                let n = (width as usize).checked_mul(height as usize).filter(|n| n.checked_mul(bpp as usize).is_some());
                let Some(n) = n else { return Err(c.bad(format!("image {width}x{height} is too large"))) };
                let raw = c.take(n * bpp as usize)?;
                let data: Vec<u16> = if bpp == 1 { raw.iter().map(|&v| v as u16).collect() } else { raw.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect() };
                if let Some(v) = data.iter().find(|&&v| v > max_value) {
                    return Err(c.bad(format!("pixel value {v} above the max value {max_value}")));
                }
                Some(GrayImage { width, height, max_value, data })
            } else {
                None
            };
            let truth = if flags & 2 != 0 {
                let p: [f64; 7] = c.f64s("truth pose")?;
                let q = Quaternion::new(p[6], p[3], p[4], p[5]);
                if (q.norm() - 1.0).abs() > 1e-9 {
                    return Err(c.bad(format!("truth rotation quaternion of norm {}, expected 1", q.norm())));
                }
                let leg_lengths: [f64; LEGS] = c.f64s("truth leg length")?;
                let pose = Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), UnitQuaternion::new_unchecked(q));
                Some(SimTruth { fixed_from_mobile: pose, leg_lengths })
            } else {
                None
            };
            Message::Frame(FrameMsg { index, timestamp, image, truth })
        }
        4 => {
            let (seq, frame_index) = (c.u64()?, c.u64()?);
            Message::Command(CommandMsg { seq, frame_index, q_dot: c.f64s("leg velocity")? })
        }
        5 => {
            let (last_seq, commands, refused, watchdog_stops) = (c.u64()?, c.u64()?, c.u64()?, c.u64()?);
            let status = match c.u8()? {
                0 => RigStatus::Running,
                1 => RigStatus::Watchdog,
                2 => RigStatus::Stopped,
                v => return Err(c.bad(format!("status {v}, expected 0, 1 or 2"))),
            };
            Message::State(StateMsg { last_seq, commands, refused, watchdog_stops, status, message: c.string()? })
        }
        6 => Message::Bye { reason: c.string()? },
        k => return Err(ProtocolError::UnknownKind(k)),
    };
    c.finish()?;
    Ok(msg)
}

/// Parses one message from the start of `bytes`: the message and the bytes
/// it took, or why the bytes are not one (`Truncated` when more are needed).
pub fn decode(bytes: &[u8]) -> Result<(Message, usize), ProtocolError> {
    let Some(h) = bytes.first_chunk::<HEADER_LEN>() else {
        return Err(ProtocolError::Truncated { kind: "header", need: HEADER_LEN, got: bytes.len() });
    };
    let (kind, len) = parse_header(h)?;
    let end = HEADER_LEN + len as usize;
    if bytes.len() < end {
        return Err(ProtocolError::Truncated { kind: kind_name(kind).unwrap_or("?"), need: end, got: bytes.len() });
    }
    Ok((parse_payload(kind, &bytes[HEADER_LEN..end])?, end))
}

fn io_error(e: std::io::Error) -> ProtocolError {
    match e.kind() {
        std::io::ErrorKind::UnexpectedEof | std::io::ErrorKind::ConnectionReset | std::io::ErrorKind::BrokenPipe | std::io::ErrorKind::ConnectionAborted => ProtocolError::Closed,
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => ProtocolError::TimedOut,
        _ => ProtocolError::Io(e.to_string()),
    }
}

/// Reads one message. The header is read whole before the payload, so a
/// length over the limit is refused before anything is allocated.
pub fn read_message(r: &mut impl Read) -> Result<Message, ProtocolError> {
    let mut h = [0u8; HEADER_LEN];
    read_exact(r, &mut h, true)?;
    let (kind, len) = parse_header(&h)?;
    let mut payload = vec![0u8; len as usize];
    read_exact(r, &mut payload, false)?;
    parse_payload(kind, &payload)
}

/// `read_exact`, telling a clean close before a message from one inside it.
fn read_exact(r: &mut impl Read, buf: &mut [u8], at_start: bool) -> Result<(), ProtocolError> {
    let mut got = 0;
    // Timeouts inside a message are waited out, a bounded number of times:
    // a peer that stops half-way must not hang the reader.
    let mut stalls = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) if got == 0 && at_start => return Err(ProtocolError::Closed),
            Ok(0) => return Err(ProtocolError::Truncated { kind: if at_start { "header" } else { "payload" }, need: buf.len(), got }),
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            // A timeout inside a message would desynchronise the stream:
            // only one before its first byte can be retried.
            Err(e) if got == 0 && at_start => return Err(io_error(e)),
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) && stalls < 100 => stalls += 1,
            Err(e) => return Err(io_error(e)),
        }
    }
    Ok(())
}

/// Writes one message and flushes it.
pub fn write_message(w: &mut impl Write, msg: &Message) -> Result<(), ProtocolError> {
    w.write_all(&encode(msg)).and_then(|()| w.flush()).map_err(io_error)
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_kinematics::se3::pose_from_vectors;
    use jointfree_kinematics::Vector3;

    pub(crate) fn samples() -> Vec<Message> {
        let mut img8 = GrayImage::new(5, 3, 255);
        img8.data.iter_mut().enumerate().for_each(|(i, v)| *v = (i * 17 % 256) as u16);
        let mut img16 = GrayImage::new(2, 2, 4095);
        img16.data.copy_from_slice(&[0, 4095, 1234, 7]);
        let truth = SimTruth { fixed_from_mobile: pose_from_vectors(Vector3::new(0.01, -0.02, 1.0), Vector3::new(3.0, 0.1, -0.2)), leg_lengths: [0.3, 0.31, 0.32, 0.33, 0.34, 0.35] };
        vec![
            Message::Hello { name: "controller é".into() },
            Message::Welcome(Welcome { width: 1280, height: 1024, frame_period_s: 0.01, watchdog_s: 0.03, configuration: Configuration::EyeInHand, name: "rig-sim".into() }),
            Message::Frame(FrameMsg { index: 7, timestamp: 0.07, image: Some(img8), truth: Some(truth) }),
            Message::Frame(FrameMsg { index: 8, timestamp: 0.08, image: Some(img16), truth: None }),
            Message::Frame(FrameMsg { index: 9, timestamp: 0.09, image: None, truth: Some(truth) }),
            Message::Command(CommandMsg { seq: 3, frame_index: 7, q_dot: [1e-3, -2e-3, 0.0, 5e-4, 0.01, -0.02] }),
            Message::State(StateMsg { last_seq: 3, commands: 4, refused: 1, watchdog_stops: 2, status: RigStatus::Watchdog, message: "no command for 30 ms".into() }),
            Message::Bye { reason: "done".into() },
        ]
    }

    #[test]
    fn every_message_round_trips_through_bytes_and_a_stream() {
        for m in samples() {
            let bytes = encode(&m);
            let (back, used) = decode(&bytes).expect("decodes");
            assert_eq!(used, bytes.len());
            assert_eq!(back, m, "{}", m.name());
            let mut r = std::io::Cursor::new(bytes.clone());
            assert_eq!(encode(&read_message(&mut r).expect("reads")), bytes);
            assert_eq!(read_message(&mut r), Err(ProtocolError::Closed), "a clean end after the message");
        }
    }

    #[test]
    fn malformed_messages_are_refused_with_the_cause() {
        let cmd = encode(&Message::Command(CommandMsg { seq: 1, frame_index: 0, q_dot: [0.0; LEGS] }));
        let mut bad = cmd.clone();
        bad[0] = b'X';
        assert!(matches!(decode(&bad), Err(ProtocolError::BadMagic(_))));
        let mut bad = cmd.clone();
        bad[4] = 2;
        assert_eq!(decode(&bad).map(|_| ()), Err(ProtocolError::Version { got: 2 }));
        let mut bad = cmd.clone();
        bad[5] = 42;
        assert_eq!(decode(&bad).map(|_| ()), Err(ProtocolError::UnknownKind(42)));
        let mut bad = cmd.clone();
        bad[8..12].copy_from_slice(&(MAX_PAYLOAD + 1).to_le_bytes());
        assert!(matches!(decode(&bad), Err(ProtocolError::TooLarge { .. })));
        // Truncated at every length: never a message, never a panic.
        for n in 0..cmd.len() {
            assert!(matches!(decode(&cmd[..n]), Err(ProtocolError::Truncated { .. })), "{n} bytes");
            let mut r = std::io::Cursor::new(cmd[..n].to_vec());
            let e = read_message(&mut r).expect_err("truncated");
            assert!(matches!(e, ProtocolError::Truncated { .. } | ProtocolError::Closed), "{n}: {e}");
        }
        // A NaN velocity.
        let mut bad = cmd.clone();
        bad[HEADER_LEN + 16..HEADER_LEN + 24].copy_from_slice(&f64::NAN.to_le_bytes());
        assert!(matches!(decode(&bad), Err(ProtocolError::BadValue { .. })), "{:?}", decode(&bad));
        // A payload longer than its kind.
        let mut bad = cmd.clone();
        bad.push(0);
        bad[8..12].copy_from_slice(&((cmd.len() - HEADER_LEN + 1) as u32).to_le_bytes());
        assert_eq!(decode(&bad).map(|_| ()), Err(ProtocolError::TrailingBytes { kind: "command", extra: 1 }));
        // A pixel above the stated max value.
        let mut img = GrayImage::new(1, 1, 4095);
        img.data[0] = 4095;
        let mut bytes = encode(&Message::Frame(FrameMsg { index: 0, timestamp: 0.0, image: Some(img), truth: None }));
        let n = bytes.len();
        bytes[n - 2..].copy_from_slice(&5000u16.to_le_bytes());
        assert!(matches!(decode(&bytes), Err(ProtocolError::BadValue { .. })));
    }
}
