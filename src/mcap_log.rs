//! The run log: an MCAP file with Foxglove's message schemas, so that a run
//! opens in Foxglove (Image, 3D and Plot panels) as it is.
//!
//! Every frame is flushed to disk as it is logged and the file is written
//! without chunks, so a run killed mid-way leaves a file readable up to its
//! last complete frame (read it with [`read_log`], which tolerates a missing
//! end). Topics:
//! - `/camera/image` CompressedImage (PNG), `/camera/calibration` CameraCalibration
//! - `/camera/dots` ImageAnnotations: detected dots and their ids
//! - `/tf` FrameTransforms: camera→pattern (estimated), camera→pattern_true, camera→base
//! - `/robot/legs` SceneUpdate: the six legs as lines A_i–B_i, in the camera frame
//! - `/servo/state` a structured message: error, gain, leg commands, leg lengths
//! - `/calibration/image` CompressedImage and `/calibration/legs`: the data set
//! - `/monitor/leg1` … `/monitor/leg6` (`servo --monitor`): each leg's
//!   estimated joint shift, its 1σ, the tests' p-values and the alarm
//! - metadata `dataset`: the dataset.toml text that describes camera and pattern;
//!   `rig` (servo runs): the drives' model, the command latency, the
//!   controller's kinematic model and, from the simulator, the true one

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context as _, Result};
use foxglove::messages::{
    CameraCalibration, CircleAnnotation, Color, CompressedImage, FrameTransform, FrameTransforms, ImageAnnotations,
    LinePrimitive, Point2, Point3, Quaternion, SceneEntity, SceneUpdate, TextAnnotation, Timestamp, Vector3,
};
use foxglove::{Channel, ChannelBuilder, Context, McapWriteOptions, McapWriter, McapWriterHandle};
use jointfree_scene::{Camera, GrayImage};
use nalgebra::Isometry3;

/// The servo loop's state at one frame, as Foxglove plots it.
#[derive(Debug, Clone, PartialEq, foxglove::Encode)]
pub struct ServoState {
    pub time_s: f64,
    /// ‖ᵐt_m*‖ and θ as vision measures them.
    pub translation_error_m: f64,
    pub rotation_error_rad: f64,
    /// The same against the true pose (simulation only; NaN-free: 0 when unknown).
    pub true_translation_error_m: f64,
    pub true_rotation_error_rad: f64,
    /// s = (ᵐt_m*, u·θ), eq. 10.
    pub s: Vec<f64>,
    pub lambda: f64,
    /// Leg-velocity commands, m/s.
    pub q_dot: Vec<f64>,
    /// Leg lengths, m, and their limits.
    pub leg_lengths: Vec<f64>,
    pub leg_min: Vec<f64>,
    pub leg_max: Vec<f64>,
    pub status: String,
    /// The measured `fixed_from_mobile` (tx, ty, tz, rx, ry, rz: m, rotation
    /// vector) and the covariance of its fixed-frame error (δt, δθ), 36
    /// values row by row; empty when there is none. What `calibrate --method
    /// differential` reads back.
    pub measured_pose: Vec<f64>,
    pub pose_covariance: Vec<f64>,
}

/// The model monitor's state for one leg at one frame (`servo --monitor`).
#[derive(Debug, Clone, PartialEq, foxglove::Encode)]
pub struct MonitorLeg {
    pub time_s: f64,
    /// Whether this frame's interval said anything about the geometry.
    pub informative: bool,
    /// Estimated shift of B_i (true minus model), pattern frame, m, and 1σ;
    /// empty before the first estimate.
    pub shift_m: Vec<f64>,
    pub sigma_m: Vec<f64>,
    /// Directions of the shift the motion determines (0-3).
    pub determined: u32,
    /// p-values of the shift and fit tests.
    pub p_shift: f64,
    pub p_fit: f64,
    pub alarm: bool,
}

/// Which limit each leg sits at in a calibration image.
#[derive(Debug, Clone, PartialEq, foxglove::Encode)]
pub struct CalibrationLegs {
    pub file: String,
    /// "min", "max" or "free" per leg.
    pub legs: Vec<String>,
}

/// One frame to log; absent parts are skipped.
#[derive(Debug, Clone, Default)]
pub struct Frame<'a> {
    pub time_s: f64,
    pub image: Option<&'a GrayImage>,
    /// Identified dots: pattern index and distorted pixel position.
    pub dots: Vec<(usize, [f64; 2])>,
    pub estimated: Option<Isometry3<f64>>,
    pub truth: Option<Isometry3<f64>>,
    /// Leg end points A_i, B_i in the camera frame.
    pub legs: Option<[[nalgebra::Point3<f64>; 2]; 6]>,
    pub servo: Option<ServoState>,
}

/// An MCAP run log being written, and or a live view of the same topics
/// served to Foxglove over its WebSocket protocol: both are sinks of one
/// context, so every frame logged reaches both.
pub struct RunLog {
    path: Option<PathBuf>,
    // Channels and the writer hold the context weakly: it must outlive them.
    _ctx: Arc<Context>,
    handle: Option<McapWriterHandle<BufWriter<File>>>,
    live: Option<foxglove::WebSocketServerHandle>,
    camera: Camera,
    image: Channel<CompressedImage>,
    calibration: Channel<CameraCalibration>,
    dots: Channel<ImageAnnotations>,
    tf: Channel<FrameTransforms>,
    legs: Channel<SceneUpdate>,
    servo: Channel<ServoState>,
    calib_image: Channel<CompressedImage>,
    calib_legs: Channel<CalibrationLegs>,
    monitor: Vec<Channel<MonitorLeg>>,
}

impl std::fmt::Debug for RunLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunLog").field("path", &self.path).finish_non_exhaustive()
    }
}

fn stamp(t: f64) -> u64 {
    // Simulated seconds as nanoseconds since the epoch; negative or
    // non-finite times are clamped to 0 rather than written.
    if t.is_finite() && t > 0.0 {
        (t * 1e9).round() as u64
    } else {
        0
    }
}

fn ts(t: f64) -> Option<Timestamp> {
    let n = stamp(t);
    Some(Timestamp::new((n / 1_000_000_000) as u32, (n % 1_000_000_000) as u32))
}

fn png_bytes(img: &GrayImage) -> Result<Vec<u8>> {
    use image::ImageEncoder;
    let mut bytes = Vec::new();
    let enc = image::codecs::png::PngEncoder::new_with_quality(
        &mut bytes,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Sub,
    );
    if img.bit_depth() == 8 {
        enc.write_image(&img.to_u8(), img.width, img.height, image::ExtendedColorType::L8)?;
    } else {
        let ne: Vec<u8> = img.data.iter().flat_map(|v| v.to_ne_bytes()).collect();
        enc.write_image(&ne, img.width, img.height, image::ExtendedColorType::L16)?;
    }
    Ok(bytes)
}

fn transform(parent: &str, child: &str, t: f64, pose: &Isometry3<f64>) -> FrameTransform {
    let q = pose.rotation;
    let v = pose.translation.vector;
    FrameTransform {
        timestamp: ts(t),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 { x: v.x, y: v.y, z: v.z }),
        rotation: Some(Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }),
    }
}

impl RunLog {
    /// Creates the log (replacing any file there), with the data-set
    /// description stored as metadata so that `jointfree replay` can run
    /// vision on the images again.
    pub fn create(path: &Path, camera: &Camera, dataset_toml: &str) -> Result<Self> {
        Self::open(Some(path), None, camera, dataset_toml)
    }

    /// An MCAP file at `path`, a live Foxglove WebSocket server on `live`
    /// (HOST:PORT), or both. The server is up when this returns.
    pub fn open(path: Option<&Path>, live: Option<&str>, camera: &Camera, dataset_toml: &str) -> Result<Self> {
        // A context of our own: several logs may be open at once (tests).
        let ctx: Arc<Context> = Context::new();
        let handle = match path {
            Some(path) => {
                if path.exists() {
                    std::fs::remove_file(path).with_context(|| format!("replacing {}", path.display()))?;
                }
                if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
                }
                let options = McapWriteOptions::new().use_chunks(false).compression(None);
                Some(McapWriter::with_options(options).context(&ctx).create_new_buffered_file(path).with_context(|| format!("creating MCAP log {}", path.display()))?)
            }
            None => None,
        };
        let live = match live {
            Some(addr) => {
                let (host, port) = addr.rsplit_once(':').with_context(|| format!("--live {addr:?}: expected HOST:PORT"))?;
                let port: u16 = port.parse().with_context(|| format!("--live {addr:?}: the port must be a number from 0 to 65535"))?;
                let server = foxglove::WebSocketServer::new()
                    .name("jointfree")
                    .bind(host, port)
                    .context(&ctx)
                    .start_blocking()
                    .with_context(|| format!("starting the live Foxglove server on {addr}"))?;
                tracing::info!("live view for Foxglove on ws://{host}:{} (Open connection → Foxglove WebSocket)", server.port());
                Some(server)
            }
            None => None,
        };
        let ch = |topic: &str| ChannelBuilder::new(topic).context(&ctx);
        let log = Self {
            path: path.map(Path::to_path_buf),
            camera: *camera,
            image: ch("/camera/image").build(),
            calibration: ch("/camera/calibration").build(),
            dots: ch("/camera/dots").build(),
            tf: ch("/tf").build(),
            legs: ch("/robot/legs").build(),
            servo: ch("/servo/state").build(),
            calib_image: ch("/calibration/image").build(),
            calib_legs: ch("/calibration/legs").build(),
            monitor: (1..=6).map(|i| ch(&format!("/monitor/leg{i}")).build()).collect(),
            handle,
            live,
            _ctx: ctx,
        };
        if let Some(h) = &log.handle {
            let mut meta = BTreeMap::new();
            meta.insert("dataset.toml".to_string(), dataset_toml.to_string());
            h.write_metadata("dataset", meta).context("writing MCAP metadata")?;
        }
        log.log_calibration(0.0);
        log.flush()?;
        Ok(log)
    }

    /// The MCAP file, where there is one.
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }


    fn log_calibration(&self, t: f64) {
        let c = &self.camera;
        self.calibration.log_with_time(
            &CameraCalibration {
                timestamp: ts(t),
                frame_id: "camera".into(),
                width: c.width,
                height: c.height,
                distortion_model: "plumb_bob".into(),
                d: c.distortion.to_vec(),
                k: vec![c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0],
                r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                p: vec![c.fx, 0.0, c.cx, 0.0, 0.0, c.fy, c.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            },
            stamp(t),
        );
    }

    fn flush(&self) -> Result<()> {
        match (&self.handle, &self.path) {
            (Some(h), Some(p)) => h.flush().with_context(|| format!("writing {}", p.display())),
            _ => Ok(()),
        }
    }

    /// Logs one image of the calibration data set with its leg states.
    pub fn log_calibration_image(&self, time_s: f64, file: &str, legs: &[&str; 6], image: &GrayImage) -> Result<()> {
        self.calib_image.log_with_time(
            &CompressedImage { timestamp: ts(time_s), frame_id: "camera".into(), data: png_bytes(image)?.into(), format: "png".into() },
            stamp(time_s),
        );
        self.calib_legs.log_with_time(
            &CalibrationLegs { file: file.into(), legs: legs.iter().map(|s| s.to_string()).collect() },
            stamp(time_s),
        );
        self.flush()
    }

    /// Stores a metadata record (written at once; a log cut short keeps it).
    pub fn write_metadata(&self, name: &str, entries: BTreeMap<String, String>) -> Result<()> {
        if let Some(h) = &self.handle {
            h.write_metadata(name, entries).context("writing MCAP metadata")?;
        }
        self.flush()
    }

    /// Logs the monitor's state of the six legs (flushed with the next frame).
    pub fn log_monitor(&self, time_s: f64, legs: &[MonitorLeg]) {
        for (channel, leg) in self.monitor.iter().zip(legs) {
            channel.log_with_time(leg, stamp(time_s));
        }
    }

    /// Logs one loop frame and flushes it to disk.
    pub fn log_frame(&self, f: &Frame<'_>) -> Result<()> {
        let t = f.time_s;
        let n = stamp(t);
        if let Some(img) = f.image {
            self.image.log_with_time(
                &CompressedImage { timestamp: ts(t), frame_id: "camera".into(), data: png_bytes(img)?.into(), format: "png".into() },
                n,
            );
        }
        let green = Some(Color { r: 0.1, g: 0.9, b: 0.2, a: 1.0 });
        let ann = ImageAnnotations {
            timestamp: ts(t),
            circles: f
                .dots
                .iter()
                .map(|(_, p)| CircleAnnotation {
                    timestamp: ts(t),
                    position: Some(Point2 { x: p[0], y: p[1] }),
                    diameter: 12.0,
                    thickness: 2.0,
                    fill_color: None,
                    outline_color: green,
                    metadata: vec![],
                })
                .collect(),
            points: vec![],
            texts: f
                .dots
                .iter()
                .map(|(id, p)| TextAnnotation {
                    timestamp: ts(t),
                    position: Some(Point2 { x: p[0] + 8.0, y: p[1] - 8.0 }),
                    text: id.to_string(),
                    font_size: 14.0,
                    text_color: green,
                    background_color: None,
                    metadata: vec![],
                })
                .collect(),
            metadata: vec![],
        };
        self.dots.log_with_time(&ann, n);
        let mut transforms = Vec::new();
        if let Some(p) = &f.estimated {
            transforms.push(transform("camera", "pattern", t, p));
        }
        if let Some(p) = &f.truth {
            transforms.push(transform("camera", "pattern_true", t, p));
        }
        if !transforms.is_empty() {
            self.tf.log_with_time(&FrameTransforms { transforms }, n);
        }
        if let Some(legs) = &f.legs {
            let points = legs.iter().flat_map(|[a, b]| [*a, *b]).map(|p| Point3 { x: p.x, y: p.y, z: p.z }).collect();
            self.legs.log_with_time(
                &SceneUpdate {
                    deletions: vec![],
                    entities: vec![SceneEntity {
                        timestamp: ts(t),
                        frame_id: "camera".into(),
                        id: "legs".into(),
                        lifetime: None,
                        frame_locked: false,
                        metadata: vec![],
                        arrows: vec![],
                        cubes: vec![],
                        spheres: vec![],
                        cylinders: vec![],
                        lines: vec![LinePrimitive {
                            r#type: foxglove::messages::line_primitive::Type::LineList as i32,
                            pose: None,
                            thickness: 4.0,
                            scale_invariant: true,
                            points,
                            color: Some(Color { r: 0.9, g: 0.6, b: 0.1, a: 1.0 }),
                            colors: vec![],
                            indices: vec![],
                        }],
                        triangles: vec![],
                        texts: vec![],
                        models: vec![],
                    }],
                },
                n,
            );
        }
        if let Some(s) = &f.servo {
            self.servo.log_with_time(s, n);
        }
        self.flush()
    }

    /// Writes the summary and closes the file; stops the live server.
    pub fn finish(self) -> Result<()> {
        if let Some(live) = self.live {
            live.stop().wait_blocking();
        }
        if let (Some(h), Some(p)) = (self.handle, &self.path) {
            h.close().with_context(|| format!("closing {}", p.display()))?;
        }
        Ok(())
    }
}

/// A message read back from a log.
#[derive(Debug, Clone)]
pub struct LoggedMessage {
    pub topic: String,
    pub schema: String,
    pub encoding: String,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

/// What a log holds, read leniently: a file cut short (a killed run) yields
/// every message before the cut and `complete == false`.
#[derive(Debug, Clone, Default)]
pub struct LogContents {
    pub messages: Vec<LoggedMessage>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub complete: bool,
}

impl LogContents {
    pub fn count(&self, topic: &str) -> usize {
        self.messages.iter().filter(|m| m.topic == topic).count()
    }
}

/// Reads a log written by [`RunLog`] (or any unchunked MCAP file).
pub fn read_log(path: &Path) -> Result<LogContents> {
    use mcap::records::Record;
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    // The reader only fails on its first record, which a truncated log may
    // also do: the magic tells a log cut short from a file of another kind.
    const MAGIC: &[u8] = b"\x89MCAP0\r\n";
    if !bytes.starts_with(MAGIC) {
        anyhow::bail!("{} is not an MCAP file (it does not start with the MCAP magic bytes)", path.display());
    }
    let reader = mcap::read::LinearReader::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .with_context(|| format!("{} is not an MCAP file", path.display()))?;
    let mut out = LogContents::default();
    let mut schemas: BTreeMap<u16, String> = BTreeMap::new();
    let mut channels: BTreeMap<u16, (String, u16, String)> = BTreeMap::new();
    for rec in reader {
        let Ok(rec) = rec else {
            return Ok(out); // cut short: keep what came before
        };
        match rec {
            Record::Schema { header, .. } => {
                schemas.insert(header.id, header.name.clone());
            }
            Record::Channel(c) => {
                channels.insert(c.id, (c.topic.clone(), c.schema_id, c.message_encoding.clone()));
            }
            Record::Message { header, data } => {
                if let Some((topic, sid, enc)) = channels.get(&header.channel_id) {
                    out.messages.push(LoggedMessage {
                        topic: topic.clone(),
                        schema: schemas.get(sid).cloned().unwrap_or_default(),
                        encoding: enc.clone(),
                        log_time_ns: header.log_time,
                        data: data.into_owned(),
                    });
                }
            }
            Record::Metadata(m) => {
                out.metadata.insert(m.name.clone(), m.metadata.clone());
            }
            Record::Footer(_) => out.complete = true,
            _ => {}
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> Camera {
        Camera { width: 32, height: 24, fx: 40.0, fy: 40.0, cx: 15.5, cy: 11.5, distortion: [0.0; 5] }
    }

    #[test]
    fn every_channel_reads_back_with_its_schema_and_count() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("run.mcap");
        let log = RunLog::create(&path, &camera(), "format = \"jointfree-dataset/1\"").expect("create");
        let img = GrayImage::new(32, 24, 255);
        log.log_calibration_image(0.0, "images/limits_00.png", &["min"; 6], &img).expect("calib image");
        let pose = Isometry3::translation(0.0, 0.0, 1.0);
        let frames = 5;
        for k in 0..frames {
            let f = Frame {
                time_s: k as f64 * 0.01,
                image: Some(&img),
                dots: vec![(0, [3.0, 4.0]), (1, [10.0, 4.0])],
                estimated: Some(pose),
                truth: Some(pose),
                legs: Some([[nalgebra::Point3::new(0.0, 0.0, 1.5), nalgebra::Point3::new(0.0, 0.1, 1.0)]; 6]),
                servo: Some(ServoState {
                    time_s: k as f64 * 0.01,
                    translation_error_m: 0.1,
                    rotation_error_rad: 0.2,
                    true_translation_error_m: 0.1,
                    true_rotation_error_rad: 0.2,
                    s: vec![0.0; 6],
                    lambda: 3.0,
                    q_dot: vec![0.0; 6],
                    leg_lengths: vec![0.3; 6],
                    leg_min: vec![0.28; 6],
                    leg_max: vec![0.4; 6],
                    status: "running".into(),
                    measured_pose: vec![0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                    pose_covariance: vec![0.0; 36],
                }),
            };
            log.log_frame(&f).expect("frame");
        }
        log.finish().expect("finish");
        let c = read_log(&path).expect("read");
        assert!(c.complete);
        let expect = [
            ("/camera/image", "foxglove.CompressedImage", frames),
            ("/camera/calibration", "foxglove.CameraCalibration", 1),
            ("/camera/dots", "foxglove.ImageAnnotations", frames),
            ("/tf", "foxglove.FrameTransforms", frames),
            ("/robot/legs", "foxglove.SceneUpdate", frames),
            ("/servo/state", "", frames),
            ("/calibration/image", "foxglove.CompressedImage", 1),
            ("/calibration/legs", "", 1),
        ];
        for (topic, schema, n) in expect {
            assert_eq!(c.count(topic), n, "{topic}");
            let m = c.messages.iter().find(|m| m.topic == topic).expect("present");
            if !schema.is_empty() {
                assert_eq!(m.schema, schema, "{topic}");
            }
            assert_eq!(m.encoding, "protobuf", "{topic}");
        }
        assert!(c.metadata["dataset"]["dataset.toml"].contains("jointfree-dataset/1"));
        // The logged image decodes to the image that was logged.
        let m = c.messages.iter().find(|m| m.topic == "/camera/image").expect("image");
        let msg = <CompressedImage as prost::Message>::decode(m.data.as_slice()).expect("decodes");
        let back = image::load_from_memory(&msg.data).expect("png").into_luma8();
        assert_eq!(back.into_raw(), img.to_u8());
    }

    #[test]
    fn a_log_cut_short_reads_back_to_its_last_complete_frame() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("cut.mcap");
        let log = RunLog::create(&path, &camera(), "").expect("create");
        for k in 0..10 {
            log.log_frame(&Frame { time_s: k as f64, estimated: Some(Isometry3::identity()), ..Default::default() }).expect("frame");
        }
        // Simulate a kill: the file as it stands now, cut in the middle of the
        // last record, without the summary the close would write.
        let bytes = std::fs::read(&path).expect("read");
        std::mem::forget(log);
        let cut = dir.path().join("cut2.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() - 5]).expect("write");
        let c = read_log(&cut).expect("readable");
        assert!(!c.complete);
        assert_eq!(c.count("/tf"), 9);
        let whole = dir.path().join("whole.mcap");
        std::fs::write(&whole, &bytes).expect("write");
        assert_eq!(read_log(&whole).expect("readable").count("/tf"), 10);
    }
}
