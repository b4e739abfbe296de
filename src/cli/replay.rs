//! `jointfree replay run.mcap`: runs vision again on every image a log
//! holds (loop frames through a tracker in frame order, as the loop did) and, when it holds a calibration data set (`/calibration/image`
//! with `/calibration/legs`), calibrates again from those images. The
//! camera and pattern come from the log's `dataset` metadata.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use foxglove::messages::{CompressedImage, FrameTransforms};
use jointfree_calib::{calibrate, CalibParams, Method, Observation};
use jointfree_kinematics::limits::LegState;
use jointfree_kinematics::se3::pose_distance;
use jointfree_scene::dataset::Dataset;
use jointfree_scene::GrayImage;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use prost::Message as _;
use rayon::prelude::*;
use serde_json::json;

use crate::mcap_log::read_log;

/// Arguments of `jointfree replay`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// An MCAP log written by `jointfree servo --mcap` or `jointfree demo`.
    log: PathBuf,
    /// Write the calibration found from the log's data set here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON document on stdout.
    #[arg(long)]
    json: bool,
}

/// The wire form of [`crate::mcap_log::CalibrationLegs`] (field order = tags).
#[derive(Clone, PartialEq, prost::Message)]
struct CalibrationLegsWire {
    #[prost(string, tag = "1")]
    file: String,
    #[prost(string, repeated, tag = "2")]
    legs: Vec<String>,
}

fn leg_state(s: &str) -> Option<LegState> {
    match s {
        "min" => Some(LegState::Min),
        "max" => Some(LegState::Max),
        "free" => Some(LegState::Free),
        _ => None,
    }
}

fn decode_png(bytes: &[u8], what: &str) -> Result<GrayImage> {
    let img = image::load_from_memory(bytes).with_context(|| format!("{what}: the image does not decode"))?;
    Ok(match img {
        image::DynamicImage::ImageLuma16(b) => GrayImage { width: b.width(), height: b.height(), max_value: 65535, data: b.into_raw() },
        other => {
            let g = other.into_luma8();
            GrayImage { width: g.width(), height: g.height(), max_value: 255, data: g.into_raw().into_iter().map(u16::from).collect() }
        }
    })
}

pub fn run(args: Args) -> Result<()> {
    let log = read_log(&args.log)?;
    let Some(text) = log.metadata.get("dataset").and_then(|m| m.get("dataset.toml")) else {
        bail!("{}: no `dataset` metadata (camera and pattern): was it written by jointfree?", args.log.display());
    };
    let root = args.log.parent().map(PathBuf::from).unwrap_or_else(|| PathBuf::from("."));
    let ds = Dataset::from_toml_str(text, &args.log.join("dataset"), root).with_context(|| format!("{}: its dataset metadata", args.log.display()))?;
    let params = jointfree_vision::VisionParams::default();

    // Loop frames: vision again, against the pose logged at the time.
    let images: Vec<(u64, GrayImage)> = log
        .messages
        .iter()
        .filter(|m| m.topic == "/camera/image")
        .map(|m| {
            let msg = CompressedImage::decode(m.data.as_slice()).with_context(|| format!("{}: a /camera/image message does not decode", args.log.display()))?;
            Ok((m.log_time_ns, decode_png(&msg.data, "/camera/image")?))
        })
        .collect::<Result<_>>()?;
    let logged: Vec<(u64, Isometry3<f64>)> = log
        .messages
        .iter()
        .filter(|m| m.topic == "/tf")
        .filter_map(|m| {
            let tf = FrameTransforms::decode(m.data.as_slice()).ok()?;
            let t = tf.transforms.iter().find(|t| t.child_frame_id == "pattern")?;
            let (v, q) = (t.translation.as_ref()?, t.rotation.as_ref()?);
            let rot = UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z));
            Some((m.log_time_ns, Isometry3::from_parts(Translation3::new(v.x, v.y, v.z), rot)))
        })
        .collect();
    // In frame order through a tracker, as the loop ran them, so that the
    // same images give the same poses.
    let mut tracker = jointfree_vision::Tracker::new(ds.camera, ds.pattern.clone(), params.clone());
    let frames: Vec<(bool, Option<(f64, f64)>)> = images
        .iter()
        .map(|(t, img)| match tracker.update(img) {
            Ok(est) => {
                let before = logged.iter().find(|(tl, _)| tl == t).map(|(_, p)| pose_distance(p, &est.camera_from_pattern));
                (true, before)
            }
            Err(_) => (false, None),
        })
        .collect();
    let posed = frames.iter().filter(|f| f.0).count();
    let diffs: Vec<(f64, f64)> = frames.iter().filter_map(|f| f.1).collect();
    let max_dt = diffs.iter().map(|d| d.0).fold(0.0, f64::max);
    let max_dr = diffs.iter().map(|d| d.1).fold(0.0, f64::max);

    // Calibration images.
    let legs: Vec<CalibrationLegsWire> = log
        .messages
        .iter()
        .filter(|m| m.topic == "/calibration/legs")
        .map(|m| CalibrationLegsWire::decode(m.data.as_slice()).with_context(|| format!("{}: a /calibration/legs message does not decode", args.log.display())))
        .collect::<Result<_>>()?;
    let cal_images: Vec<&crate::mcap_log::LoggedMessage> = log.messages.iter().filter(|m| m.topic == "/calibration/image").collect();
    let mut calibration = None;
    if !cal_images.is_empty() {
        if cal_images.len() != legs.len() {
            bail!("{}: {} calibration images but {} leg records", args.log.display(), cal_images.len(), legs.len());
        }
        let obs: Vec<Option<Observation>> = cal_images
            .par_iter()
            .zip(legs.par_iter())
            .map(|(m, l)| {
                let msg = CompressedImage::decode(m.data.as_slice()).ok()?;
                let img = decode_png(&msg.data, &l.file).ok()?;
                let states: Vec<LegState> = l.legs.iter().filter_map(|s| leg_state(s)).collect();
                let states: [LegState; 6] = states.try_into().ok()?;
                let est = jointfree_vision::locate_pattern(&img, &ds.camera, &ds.pattern, &params).ok()?;
                let fm = ds.configuration.fixed_from_mobile(&est.camera_from_pattern);
                Some(Observation::at_limits(fm, states))
            })
            .collect();
        let rejected: Vec<String> = obs.iter().zip(&legs).filter(|(o, _)| o.is_none()).map(|(_, l)| l.file.clone()).collect();
        let obs: Vec<Observation> = obs.into_iter().flatten().collect();
        let cal = calibrate(&obs, &CalibParams { method: Method::JointFree, ..CalibParams::default() })
            .with_context(|| format!("calibrating from the {} images posed in {}", obs.len(), args.log.display()))?;
        if let Some(out) = &args.out {
            cal.to_contract(ds.configuration).write(out).with_context(|| format!("writing {}", out.display()))?;
        }
        calibration = Some((cal, obs.len(), rejected));
    }

    if args.json {
        let mut doc = json!({
            "log": args.log.display().to_string(),
            "complete": log.complete,
            "frames": images.len(),
            "frames_posed": posed,
            "max_difference_to_logged_pose": {"translation": max_dt, "rotation": max_dr},
        });
        if let Some((cal, used, rejected)) = &calibration {
            let v3 = |v: &nalgebra::Vector3<f64>| [v.x, v.y, v.z];
            doc["calibration"] = json!({
                "method": "joint-free", "images_used": used, "images_rejected": rejected,
                "legs": cal.legs.iter().map(|l| json!({"a": v3(&l.a), "b": v3(&l.b), "sigma_a": v3(&l.sigma_a), "sigma_b": v3(&l.sigma_b), "rms_residual": l.rms_residual})).collect::<Vec<_>>(),
                "solve_ms": cal.solve_seconds * 1e3,
            });
        }
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }
    println!("{}: {} ({} messages)", args.log.display(), if log.complete { "complete" } else { "cut short (read to its last complete record)" }, log.messages.len());
    let mut topics: Vec<(&str, &str, &str)> = log.messages.iter().map(|m| (m.topic.as_str(), m.schema.as_str(), m.encoding.as_str())).collect();
    topics.sort();
    topics.dedup();
    for (topic, schema, encoding) in topics {
        println!("  {topic:<22} {:>6} × {} ({encoding})", log.count(topic), if schema.is_empty() { "-" } else { schema });
    }
    if !images.is_empty() {
        println!(
            "loop frames: {} images, {posed} posed again; largest difference to the logged pose {:.3} µm, {:.3} µrad",
            images.len(),
            max_dt * 1e6,
            max_dr * 1e6
        );
    }
    match &calibration {
        Some((cal, used, rejected)) => {
            println!("calibration: {used} images posed, {} rejected{}", rejected.len(), if rejected.is_empty() { String::new() } else { format!(" ({})", rejected.join(", ")) });
            for l in &cal.legs {
                println!(
                    "  leg {}: A = [{:.4}, {:.4}, {:.4}] mm ± [{:.1}, {:.1}, {:.1}] µm, B = [{:.4}, {:.4}, {:.4}] mm ± [{:.1}, {:.1}, {:.1}] µm",
                    l.leg + 1,
                    l.a.x * 1e3,
                    l.a.y * 1e3,
                    l.a.z * 1e3,
                    l.sigma_a.x * 1e6,
                    l.sigma_a.y * 1e6,
                    l.sigma_a.z * 1e6,
                    l.b.x * 1e3,
                    l.b.y * 1e3,
                    l.b.z * 1e3,
                    l.sigma_b.x * 1e6,
                    l.sigma_b.y * 1e6,
                    l.sigma_b.z * 1e6
                );
            }
            if let Some(out) = &args.out {
                println!("wrote {}", out.display());
            }
        }
        None => println!("no calibration images in this log"),
    }
    Ok(())
}
