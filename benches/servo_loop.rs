//! Closed-loop iterations per second: render (pattern only) → vision
//! tracking → PBVS control → simulated robot, beside a baseline in the same
//! run that skips the pixels (the true pose as the sensor), so that the
//! ratio survives a noisy machine. `jointfree servo --bench N` (and
//! `jointfree bench`) report the same loop as `loop_hz`.

use criterion::{criterion_group, criterion_main, Criterion};
use jointfree_control::{Controller, ControllerConfig};
use jointfree_render::Renderer;
use jointfree_scene::Scenario;

use jointfree_rig::{CameraSource, LegActuators, NoisyTruthSensor, PoseSensor, SimulatedRig, VisionSensor};

fn iteration(rig: &mut SimulatedRig, sensor: &mut dyn PoseSensor, ctl: &mut Controller, conf: jointfree_scene::Configuration) {
    let frame = rig.capture().expect("frame");
    let m = sensor.measure(&frame);
    let pose = m.camera_from_pattern.map(|p| conf.fixed_from_mobile(&p));
    let cmd = ctl.step(pose.as_ref(), rig.period());
    rig.send(&cmd.q_dot).expect("robot");
}

fn closed_loop(c: &mut Criterion) {
    let s = Scenario::default_scenario();
    let conf = s.camera.configuration;
    let (goal, start) = s.servo_poses();
    let config = ControllerConfig { max_leg_speed: s.servo.max_leg_speed, tolerance_translation: 1e-12, tolerance_rotation: 1e-12, ..Default::default() };
    let mut group = c.benchmark_group("closed_loop");
    group.sample_size(20);

    let mut rig = SimulatedRig::new(&s, s.actuators, start, None).expect("rig");
    let mut sensor = NoisyTruthSensor::new(1e-6, 1e-5, conf, 1);
    let mut ctl = Controller::new(s.nominal_model(), goal, config.clone()).expect("controller");
    group.bench_function("baseline_true_pose_no_render", |b| b.iter(|| iteration(&mut rig, &mut sensor, &mut ctl, conf)));

    let renderer = Renderer::new(&s.camera_model()).expect("a wgpu adapter (lavapipe) for the loop benchmark");
    let mut rig = SimulatedRig::new(&s, s.actuators, start, Some(renderer)).expect("rig");
    let mut sensor = VisionSensor::new(&s);
    let mut ctl = Controller::new(s.nominal_model(), goal, config).expect("controller");
    group.bench_function("pattern_render_vision_control", |b| b.iter(|| iteration(&mut rig, &mut sensor, &mut ctl, conf)));
    group.finish();
}

criterion_group!(benches, closed_loop);
criterion_main!(benches);
