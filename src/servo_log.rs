//! The servo run's per-frame log as CSV.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use jointfree_kinematics::Isometry3;
use jointfree_rig::{status_name, ErrorNorms, ServoRun};

/// The per-frame log as CSV (one header line, one row per frame; the
/// final rest frame last with status `rest`), written atomically.
/// The joint columns (`qdot0..`, `q_true0..`, `q_model0..`) are the
/// mechanism's: six legs (m), a Delta's three arms (rad).
pub fn write_csv<const N: usize>(run: &ServoRun<N>, path: &Path) -> Result<()> {
    let mut out = String::new();
    out.push_str("frame,time_s,status,t_err_m,r_err_rad,t_err_true_m,r_err_true_rad,lambda,saturation,condition");
    for k in ["tx", "ty", "tz", "rx", "ry", "rz"] {
        let _ = write!(out, ",meas_{k}");
    }
    for k in ["tx", "ty", "tz", "rx", "ry", "rz"] {
        let _ = write!(out, ",true_{k}");
    }
    for i in 0..N {
        let _ = write!(out, ",qdot{i}");
    }
    for i in 0..N {
        let _ = write!(out, ",q_true{i}");
    }
    for i in 0..N {
        let _ = write!(out, ",q_model{i}");
    }
    out.push_str(",reproj_rms_px,vision_ms,control_us,vision_failure\n");
    let num = |v: Option<f64>| v.filter(|x| x.is_finite()).map(|x| format!("{x:.9e}")).unwrap_or_default();
    let pose6 = |p: Option<Isometry3<f64>>| -> Vec<Option<f64>> {
        match p {
            Some(p) => {
                let r = p.rotation.scaled_axis();
                let t = p.translation.vector;
                vec![Some(t.x), Some(t.y), Some(t.z), Some(r.x), Some(r.y), Some(r.z)]
            }
            None => vec![None; 6],
        }
    };
    for (r, status) in run.records.iter().chain(run.final_frame.iter()).map(|r| (r, status_name(r))) {
        let e = r.s.map(|s| ErrorNorms::of(&s));
        let et = r.s_true.map(|s| ErrorNorms::of(&s));
        let mut cells: Vec<String> = vec![
            r.index.to_string(),
            format!("{:.6}", r.time),
            status.to_string(),
            num(e.map(|e| e.translation)),
            num(e.map(|e| e.rotation)),
            num(et.map(|e| e.translation)),
            num(et.map(|e| e.rotation)),
            num(Some(r.lambda)),
            num(Some(r.saturation)),
            num(Some(r.condition)),
        ];
        cells.extend(pose6(r.measured).into_iter().map(num));
        cells.extend(pose6(r.truth).into_iter().map(num));
        cells.extend(r.q_dot.iter().map(|v| num(Some(*v))));
        cells.extend((0..N).map(|i| num(r.leg_lengths_true.map(|q| q[i]))));
        cells.extend((0..N).map(|i| num(r.leg_lengths_model.map(|q| q[i]))));
        cells.push(num(r.reprojection_rms_px));
        cells.push(format!("{:.4}", r.vision_seconds * 1e3));
        cells.push(format!("{:.2}", r.control_seconds * 1e6));
        // Quote the failure text: it may hold commas.
        cells.push(r.vision_failure.as_ref().map(|f| format!("\"{}\"", f.replace('"', "'"))).unwrap_or_default());
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    jointfree_scene::write_atomic(path, out.as_bytes()).with_context(|| format!("writing the servo log {}", path.display()))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use jointfree_control::{Controller, ControllerConfig, Gain};
    use jointfree_kinematics::robot::ActuatorModel;
    use jointfree_rig::{run_servo, Goal, LoopConfig, NoisyTruthSensor, SimulatedRig};
    use jointfree_scene::Scenario;

    /// A short noisy run with ideal actuators at λ = 8 (no GPU), for the tests of the logs and plots.
    pub(crate) fn sample_run() -> ServoRun {
        let s = Scenario::default_scenario();
        let (goal, start) = s.servo_poses();
        let mut rig = SimulatedRig::new(&s, ActuatorModel::ideal(), start, None).expect("rig");
        let mut sensor = NoisyTruthSensor::new(1e-6, 1e-6, s.camera.configuration, 9);
        let config = ControllerConfig { gain: Gain::Constant(8.0), max_leg_speed: s.servo.max_leg_speed, limits: Some(s.nominal_limits().into()), ..ControllerConfig::default() };
        let mut ctl = Controller::new(s.nominal_model(), goal, config).expect("controller");
        let lc = LoopConfig { configuration: s.camera.configuration, period: rig.period(), timeout: s.servo.timeout, stop_when_converged: true, rest_frames: 3, stall_seconds: None };
        run_servo(&mut rig, &mut sensor, &mut ctl, &Goal { fixed_from_goal: goal, true_fixed_from_goal: Some(goal) }, &lc, |_, _| {})
    }

#[test]
    fn the_csv_log_has_every_frame_and_no_nan() {
        let r = sample_run();
        assert!(r.converged);
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("servo.csv");
        write_csv(&r, &path).expect("written");
        let text = std::fs::read_to_string(&path).expect("read back");
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 1 + r.records.len() + 1);
        let columns = lines[0].split(',').count();
        assert!(lines.iter().all(|l| l.split(',').count() == columns));
        assert!(!text.contains("NaN") && !text.contains("inf"));
        assert!(lines.last().is_some_and(|l| l.contains(",rest,")));
    }
}
