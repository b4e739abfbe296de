//! `jointfree calibrate --method differential LOG.mcap|DIR`: A_i, B_i from
//! recorded servo runs (eq. 18-19): the commanded leg velocities against
//! the poses vision measured, read back from `jointfree servo --mcap` logs.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use jointfree_calib::differential::{calibrate_differential, DifferentialEstimate, RunFrame};
use jointfree_calib::monitor::MonitorConfig;
use jointfree_kinematics::robot::ActuatorModel;
use jointfree_kinematics::se3::pose_from_vectors;
use jointfree_kinematics::{GoughStewart, Matrix6, Vector3, LEGS};
use jointfree_scene::dataset::{CalibLeg, Calibration, CALIB_FORMAT};
use jointfree_scene::Configuration;
use prost::Message as _;
use serde_json::json;

use crate::mcap_log::read_log;

/// The wire form of [`crate::mcap_log::ServoState`] (field order = tags).
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct ServoStateWire {
    #[prost(double, tag = "1")]
    pub time_s: f64,
    #[prost(double, repeated, tag = "8")]
    pub q_dot: Vec<f64>,
    #[prost(string, tag = "12")]
    pub status: String,
    #[prost(double, repeated, tag = "13")]
    pub measured_pose: Vec<f64>,
    #[prost(double, repeated, tag = "14")]
    pub pose_covariance: Vec<f64>,
}

/// One recorded run: its frames, and what its `rig` metadata says.
struct Recorded {
    path: PathBuf,
    frames: Vec<RunFrame>,
    actuators: ActuatorModel,
    latency: usize,
    model: Calibration,
    truth: Option<Calibration>,
}

/// The MCAP logs named: a file, or every `*.mcap` in a folder (sorted).
fn log_paths(target: &Path) -> Result<Vec<PathBuf>> {
    if target.is_dir() {
        let mut v: Vec<PathBuf> = std::fs::read_dir(target)
            .with_context(|| format!("reading the folder {}", target.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        v.sort();
        if v.is_empty() {
            bail!("{}: no .mcap servo logs in this folder (record them with `jointfree servo --mcap FILE`)", target.display());
        }
        Ok(v)
    } else if target.exists() {
        Ok(vec![target.to_path_buf()])
    } else {
        bail!("{}: no such MCAP log or folder", target.display())
    }
}

fn read_run(path: &Path) -> Result<Recorded> {
    let log = read_log(path)?;
    let meta = log.metadata.get("rig").with_context(|| format!("{}: no `rig` metadata (the drives' model and the controller's model): record the run with this version's `jointfree servo --mcap`", path.display()))?;
    let get = |key: &str| meta.get(key).with_context(|| format!("{}: the `rig` metadata has no `{key}`", path.display()));
    let actuators: ActuatorModel = toml::from_str(get("actuators.toml")?).with_context(|| format!("{}: rig metadata `actuators.toml`", path.display()))?;
    actuators.validate().with_context(|| format!("{}: rig metadata `actuators.toml`", path.display()))?;
    let latency: usize = get("latency_frames")?.trim().parse().with_context(|| format!("{}: rig metadata `latency_frames` is not a count", path.display()))?;
    let calib = |key: &str| -> Result<Calibration> {
        let c: Calibration = toml::from_str(get(key)?).with_context(|| format!("{}: rig metadata `{key}`", path.display()))?;
        if c.legs.len() != LEGS {
            bail!("{}: rig metadata `{key}` has {} legs, not {LEGS}", path.display(), c.legs.len());
        }
        Ok(c)
    };
    let model = calib("model.toml")?;
    let truth = if meta.contains_key("truth.toml") { Some(calib("truth.toml")?) } else { None };
    let mut frames = Vec::new();
    for (k, m) in log.messages.iter().filter(|m| m.topic == "/servo/state").enumerate() {
        let s = ServoStateWire::decode(m.data.as_slice()).with_context(|| format!("{}: /servo/state message {k} does not decode", path.display()))?;
        if s.status == "rest" {
            continue; // the frame after the run: no command answered it
        }
        if s.q_dot.len() != LEGS || s.q_dot.iter().any(|v| !v.is_finite()) || !s.time_s.is_finite() {
            bail!("{}: /servo/state message {k} (t = {} s) has no six finite leg commands", path.display(), s.time_s);
        }
        let measured = match (s.measured_pose.len(), s.pose_covariance.len()) {
            (6, 36) if s.measured_pose.iter().chain(&s.pose_covariance).all(|v| v.is_finite()) => {
                let p = &s.measured_pose;
                let pose = pose_from_vectors(Vector3::new(p[0], p[1], p[2]), Vector3::new(p[3], p[4], p[5]));
                Some((pose, Matrix6::from_row_slice(&s.pose_covariance)))
            }
            // A frame without a pose, or a sensor without a covariance.
            _ => None,
        };
        frames.push(RunFrame { time: s.time_s, measured, sent: std::array::from_fn(|i| s.q_dot[i]) });
    }
    if frames.len() < 2 {
        bail!("{}: {} servo frames, a run needs more", path.display(), frames.len());
    }
    Ok(Recorded { path: path.to_path_buf(), frames, actuators, latency, model, truth })
}

/// `calibrate --method differential`.
pub fn run(target: &Path, out: &Path, json_out: bool, compare_truth: bool, start: Option<&Path>) -> Result<()> {
    let t0 = Instant::now();
    let runs = log_paths(target)?.iter().map(|p| read_run(p)).collect::<Result<Vec<_>>>()?;
    let first = &runs[0];
    for r in &runs[1..] {
        if r.actuators != first.actuators || r.latency != first.latency {
            bail!("{} and {}: the runs were recorded with different drive models; calibrate them separately", first.path.display(), r.path.display());
        }
    }
    let configuration: Configuration = first.model.configuration;
    let start_model: GoughStewart = match start {
        Some(p) => Calibration::load(p).with_context(|| format!("--start: loading {}", p.display()))?.model(),
        None => first.model.model(),
    };
    let mut config = MonitorConfig::new(first.actuators);
    config.latency_frames = first.latency;
    let frames: Vec<Vec<RunFrame>> = runs.iter().map(|r| r.frames.clone()).collect();
    let ts = Instant::now();
    let est = calibrate_differential(&frames, &start_model, &config).map_err(|e| anyhow::anyhow!("differential calibration of {}: {e}", target.display()))?;
    let solve_ms = ts.elapsed().as_secs_f64() * 1e3;
    let calib = to_calibration(&est, configuration);
    calib.write(out).with_context(|| format!("writing {}", out.display()))?;
    let truth = if compare_truth {
        let t = first.truth.as_ref().with_context(|| format!("--truth: {} holds no true model (a run on the simulator records one)", first.path.display()))?.model();
        Some(errors(&est.model, &t))
    } else {
        None
    };
    let legs: Vec<_> = est
        .legs
        .iter()
        .map(|l| {
            json!({"a": l.a.as_slice(), "b": l.b.as_slice(), "sigma_a": l.sigma_a.as_slice(), "sigma_b": l.sigma_b.as_slice(),
                   "condition": l.condition, "weakest_sigma": l.weakest_sigma, "weakest_direction": l.weakest_direction.as_slice(),
                   "observations": l.observations, "segments": l.segments, "chi2_per_dof": l.chi2_per_dof, "rms_residual": l.rms_residual,
                   "iterations": l.iterations})
        })
        .collect();
    if json_out {
        let mut doc = json!({"method": "differential", "runs": runs.len(), "frames": frames.iter().map(Vec::len).sum::<usize>(),
            "images_used": 0, "images_rejected": [], "legs": legs, "solve_ms": solve_ms, "total_ms": t0.elapsed().as_secs_f64() * 1e3});
        if let Some((per_leg, ra, rb)) = &truth {
            doc["truth"] = json!({"a_error_rms": ra, "b_error_rms": rb, "legs": per_leg.iter().map(|(a, b)| json!({"a_error": a, "b_error": b})).collect::<Vec<_>>()});
        }
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        println!("differential calibration (eq. 18-19) from {} run(s), {} frames; written to {}", runs.len(), frames.iter().map(Vec::len).sum::<usize>(), out.display());
        println!("leg  frames segs  cond     weakest 1σ  σ(A) mm              σ(B) mm              χ²/dof");
        for (i, l) in est.legs.iter().enumerate() {
            println!(
                "{:>3} {:>7} {:>5} {:>8.1} {:>9.4} mm  {:>6.4} {:>6.4} {:>6.4}  {:>6.4} {:>6.4} {:>6.4}  {:.2}",
                i + 1, l.observations, l.segments, l.condition, l.weakest_sigma * 1e3,
                l.sigma_a.x * 1e3, l.sigma_a.y * 1e3, l.sigma_a.z * 1e3, l.sigma_b.x * 1e3, l.sigma_b.y * 1e3, l.sigma_b.z * 1e3, l.chi2_per_dof
            );
        }
        if let Some((_, ra, rb)) = truth {
            println!("against the true model: A_i RMS {:.4} mm, B_i RMS {:.4} mm", ra * 1e3, rb * 1e3);
        }
    }
    Ok(())
}

fn to_calibration(est: &DifferentialEstimate, configuration: Configuration) -> Calibration {
    Calibration {
        format: CALIB_FORMAT.into(),
        method: "differential".into(),
        configuration,
        residual_unit: Some("m".into()),
        legs: est
            .legs
            .iter()
            .map(|l| CalibLeg {
                a: l.a.into(),
                b: l.b.into(),
                q_min: None,
                q_max: None,
                q0: None,
                sigma_a: Some(l.sigma_a.into()),
                sigma_b: Some(l.sigma_b.into()),
                rms_residual: Some(l.rms_residual),
            })
            .collect(),
    }
}

/// Per-leg ‖A − A_true‖, ‖B − B_true‖ and their RMS over the legs (as
/// `calibrate --truth` gives them).
fn errors(m: &GoughStewart, t: &GoughStewart) -> (Vec<(f64, f64)>, f64, f64) {
    let per: Vec<(f64, f64)> = (0..LEGS).map(|i| ((m.a[i] - t.a[i]).norm(), (m.b[i] - t.b[i]).norm())).collect();
    let rms = |f: fn(&(f64, f64)) -> f64| (per.iter().map(|p| f(p).powi(2)).sum::<f64>() / LEGS as f64).sqrt();
    let (ra, rb) = (rms(|p| p.0), rms(|p| p.1));
    (per, ra, rb)
}
