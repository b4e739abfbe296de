//! A minimal real-rig adapter: the camera through OpenCV's VideoCapture
//! (a device index, a video file or a GStreamer pipeline), the legs through
//! the rig protocol to the rig's driver, vision and the PBVS law here.
//!
//! ```text
//! cargo run --release -p jointfree-rig --example real_rig -- \
//!     DATASET_DIR CALIB_TOML CAMERA RIG_ADDR tx,ty,tz,rx,ry,rz
//! ```
//! DATASET_DIR holds the dataset.toml that describes the camera and the
//! pattern; CALIB_TOML is `jointfree calibrate`'s result; the goal is the
//! pattern's pose camera_from_pattern (what `jointfree detect` prints). The
//! driver at RIG_ADDR answers the protocol and sends frames (without images:
//! they only pace the commands) at the camera's rate.

use std::error::Error;
use std::path::Path;

use jointfree_control::{Controller, ControllerConfig, Gain};
use jointfree_kinematics::se3::pose_from_vectors;
use jointfree_kinematics::Vector3;
use jointfree_rig::{run_servo, Goal, LoopConfig, RemoteRig, Rig, VideoSource, VisionSensor};
use jointfree_scene::dataset::{Calibration, Dataset};

fn main() -> Result<(), Box<dyn Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [dataset, calib, camera, rig_addr, goal] = args.as_slice() else {
        return Err("usage: real_rig DATASET_DIR CALIB_TOML CAMERA RIG_ADDR tx,ty,tz,rx,ry,rz".into());
    };
    let ds = Dataset::load(Path::new(dataset))?;
    let calibration = Calibration::load(Path::new(calib))?;
    let g: Vec<f64> = goal.split(',').map(str::parse).collect::<Result<_, _>>()?;
    if g.len() != 6 || g.iter().any(|v| !v.is_finite()) {
        return Err(format!("goal {goal:?}: expected 6 finite comma-separated numbers").into());
    }
    let camera_from_goal = pose_from_vectors(Vector3::new(g[0], g[1], g[2]), Vector3::new(g[3], g[4], g[5]));
    let fixed_from_goal = ds.configuration.fixed_from_mobile(&camera_from_goal);

    // The legs: the driver tells its frame period and watchdog.
    let legs = RemoteRig::connect(rig_addr, "real_rig example")?;
    let period = legs.welcome().frame_period_s;
    println!("rig `{}`: {:.0} Hz, watchdog {:.0} ms", legs.welcome().name, 1.0 / period, legs.welcome().watchdog_s * 1e3);
    let camera = VideoSource::open(camera, ds.camera.width, ds.camera.height, period)?;
    let mut rig = Rig { camera, actuators: legs };

    let mut sensor = VisionSensor::for_camera(ds.camera, ds.pattern.clone());
    let config = ControllerConfig { gain: Gain::paper_adaptive(), max_leg_speed: 0.01, ..ControllerConfig::default() };
    let mut controller = Controller::new(calibration.model(), fixed_from_goal, config)?;
    let loop_config = LoopConfig { configuration: ds.configuration, period, timeout: 30.0, stop_when_converged: true, rest_frames: 3, stall_seconds: Some(1.0) };
    let goal = Goal { fixed_from_goal, true_fixed_from_goal: None };
    let run = run_servo(&mut rig, &mut sensor, &mut controller, &goal, &loop_config, |r, _| {
        if let Some(s) = r.s {
            println!("t = {:6.3} s  |t| = {:.4} mm  θ = {:.4} mrad  {}", r.time, s.fixed_rows::<3>(0).norm() * 1e3, s.fixed_rows::<3>(3).norm() * 1e3, jointfree_rig::status_name(r));
        }
    });
    rig.actuators.leave("done");
    println!("{} after {} frames{}", run.stopped_because(), run.iterations, run.detail().map(|d| format!(": {d}")).unwrap_or_default());
    Ok(())
}
