//! The rig protocol end to end on the loopback interface, without a GPU: a
//! simulated rig (frames carry the truth, the sensor perturbs it) served in
//! a thread, driven by `RemoteRig`, against the same loop in one process.

use std::io::Write;
use std::net::TcpStream;
use std::thread;
use std::time::{Duration, Instant};

use jointfree_control::{Controller, ControllerConfig, Gain};
use jointfree_kinematics::robot::ActuatorModel;
use jointfree_kinematics::LEGS;
use jointfree_rig::protocol::{self, CommandMsg, FrameMsg, Message, RigStatus, Welcome};
use jointfree_rig::{
    run_servo, CameraSource, Goal, LegActuators, LoopConfig, NoisyTruthSensor, Outcome, RemoteRig, RigError, RigServer, ServeOptions, ServeSummary, ServoRun, SessionEnd, SimulatedRig,
};
use jointfree_scene::{Configuration, Scenario};

fn controller(s: &Scenario) -> Controller {
    let (goal, _) = s.servo_poses();
    let config = ControllerConfig { gain: Gain::Constant(8.0), max_leg_speed: s.servo.max_leg_speed, limits: Some(s.nominal_limits().into()), ..ControllerConfig::default() };
    Controller::new(s.nominal_model(), goal, config).expect("controller")
}

fn run_on(s: &Scenario, rig: &mut (impl CameraSource + LegActuators)) -> ServoRun {
    let (goal, _) = s.servo_poses();
    let mut sensor = NoisyTruthSensor::new(2e-6, 1e-5, s.camera.configuration, 9);
    let lc = LoopConfig { configuration: s.camera.configuration, period: 1.0 / s.servo.frame_rate, timeout: s.servo.timeout, stop_when_converged: true, rest_frames: 3, stall_seconds: None };
    run_servo(rig, &mut sensor, &mut controller(s), &Goal { fixed_from_goal: goal, true_fixed_from_goal: Some(goal) }, &lc, |_, _| {})
}

/// A simulated rig (no renderer) served on a free loopback port, in a thread
/// that gives back the summary and the rig.
/// What the serving thread gives back: the summary and the rig.
type Served = thread::JoinHandle<(Result<ServeSummary, RigError>, SimulatedRig)>;

fn serve(s: &Scenario, options: ServeOptions) -> (String, Served) {
    let (_, start) = s.servo_poses();
    let mut rig = SimulatedRig::new(s, ActuatorModel::ideal(), start, None).expect("rig");
    let server = RigServer::bind("127.0.0.1:0").expect("bind");
    let addr = server.local_addr().expect("address").to_string();
    let h = thread::spawn(move || {
        let r = server.serve(&mut rig, &options, |_| {});
        (r, rig)
    });
    (addr, h)
}

/// Mutations: the leg velocities decoded through f32 (protocol.rs) part
/// the two trajectories at frame 2 (by 5e-12 m; the test wants them equal):
/// fails; every f64 on the wire through f32 is refused by the decoder
/// (quaternion norm 1.00000002): fails.
#[test]
fn the_remote_loop_follows_the_in_process_loop_frame_for_frame() {
    let s = Scenario::default_scenario();
    let (_, start) = s.servo_poses();
    let mut local = SimulatedRig::new(&s, ActuatorModel::ideal(), start, None).expect("rig");
    let a = run_on(&s, &mut local);
    // A long watchdog: this test compares trajectories, a loaded machine must not stop a leg.
    let (addr, h) = serve(&s, ServeOptions { watchdog: Some(Duration::from_secs(10)), once: true, ..ServeOptions::default() });
    let mut remote = RemoteRig::connect(&addr, "test").expect("connect");
    let b = run_on(&s, &mut remote);
    remote.leave("done");
    drop(remote);
    let (summary, rig) = h.join().expect("server thread");
    let summary = summary.expect("served");
    assert_eq!(a.outcome, Outcome::Converged);
    assert_eq!(b.outcome, Outcome::Converged, "{:?}", b.detail());
    assert_eq!(a.records.len(), b.records.len());
    for (x, y) in a.records.iter().zip(&b.records) {
        assert_eq!(x.truth, y.truth, "frame {}", x.index);
        assert_eq!(x.q_dot, y.q_dot, "frame {}", x.index);
    }
    let (fa, fb) = (a.final_true().expect("truth"), b.final_true().expect("truth"));
    assert_eq!(fa, fb);
    assert!(fa.translation < 0.05e-3, "{fa:?}");
    // Every command applied, none refused: the loop's rest commands each answered a frame of their own.
    assert_eq!(summary.commands as usize, b.records.len() - 1 + 3, "{summary:?}");
    assert_eq!((summary.refused, summary.watchdog_stops), (0, 0), "{summary:?}");
    assert!(matches!(summary.last_end, Some(SessionEnd::ControllerLeft(_))), "{:?}", summary.last_end);
    // The rig's robot is where the remote loop's final frame saw it (ideal
    // actuators: at rest, the rig's own rest periods move nothing).
    assert_eq!(Some(rig.robot().pose()), b.final_frame.and_then(|f| f.truth));
}

/// A controller that connects and commands a constant velocity for a few
/// frames, then goes silent with the connection open. Mutation: the
/// watchdog stop not latched (counted and timed again on every silent
/// frame, server.rs) reports 10 stops (1 expected) and a stop 1563 ms after
/// the last command: fails.
#[test]
fn the_watchdog_stops_the_legs_when_commands_stop() {
    let s = Scenario::default_scenario();
    // Long enough that a loaded machine does not trip it between the ten
    // commanded frames (each is a capture and a send), short for a test.
    let watchdog = Duration::from_millis(150);
    let (addr, h) = serve(&s, ServeOptions { watchdog: Some(watchdog), once: true, rest_frames: 1, ..ServeOptions::default() });
    let mut remote = RemoteRig::connect(&addr, "test").expect("connect");
    let v = [2e-3, -2e-3, 1e-3, -1e-3, 2e-3, -2e-3];
    let mut q = Vec::new();
    for _ in 0..10 {
        let f = remote.capture().expect("frame");
        q.push(f.truth.expect("truth").leg_lengths);
        remote.send(&v).expect("command");
    }
    let silent = Instant::now();
    // Silent: read what the rig sends for a while, command nothing.
    let mut lengths = Vec::new();
    while silent.elapsed() < Duration::from_millis(1500) {
        let f = remote.capture().expect("the rig keeps sending frames");
        lengths.push(f.truth.expect("truth").leg_lengths);
    }
    assert!(remote.watchdog_reports >= 1, "the rig reported no watchdog stop");
    let state = remote.last_state.clone().expect("state");
    assert_eq!(state.status, RigStatus::Watchdog, "{state:?}");
    remote.leave("done");
    drop(remote);
    let (summary, _) = h.join().expect("server thread");
    let summary = summary.expect("served");
    assert_eq!(summary.commands, 10);
    assert_eq!(summary.watchdog_stops, 1, "{summary:?}");
    let stop = summary.stop_after_ms.expect("stop time");
    println!("watchdog {watchdog:?}: legs stopped {stop:.2} ms after the last command");
    // From the last command to the stop: at most the watchdog, plus the
    // frame's own simulation and sending (no renderer here).
    assert!(stop <= watchdog.as_secs_f64() * 1e3 + 40.0, "legs stopped {stop:.1} ms after the last command (watchdog {watchdog:?})");
    // The legs moved while commanded, and stand still once the lag has died out.
    assert!((q[9][0] - q[0][0]).abs() > 1e-5, "{q:?}");
    let tail = &lengths[lengths.len().saturating_sub(5)..];
    // The first silent frames still carry the last command (one frame of latency).
    assert!(lengths.len() >= 7, "{} frames while silent", lengths.len());
    for w in tail.windows(2) {
        for i in 0..LEGS {
            assert!((w[1][i] - w[0][i]).abs() < 1e-9, "leg {} still moving: {:?}", i + 1, w);
        }
    }
}

/// A fake rig that speaks the protocol by hand: welcome, then `frames`.
fn fake_rig(frames: Vec<FrameMsg>, then_stall: Duration) -> (String, thread::JoinHandle<()>) {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = listener.local_addr().expect("address").to_string();
    let h = thread::spawn(move || {
        let (mut stream, _) = listener.accept().expect("accept");
        let _ = protocol::read_message(&mut stream).expect("hello");
        let w = Welcome { width: 1280, height: 1024, frame_period_s: 0.01, watchdog_s: 0.03, configuration: Configuration::EyeToHand, name: "fake".into() };
        protocol::write_message(&mut stream, &Message::Welcome(w)).expect("welcome");
        for f in frames {
            if protocol::write_message(&mut stream, &Message::Frame(f)).is_err() {
                return;
            }
            // Commands are read and dropped.
            stream.set_read_timeout(Some(Duration::from_millis(200))).expect("timeout");
            let _ = protocol::read_message(&mut stream);
        }
        thread::sleep(then_stall);
    });
    (addr, h)
}

fn truth_frame(index: u64) -> FrameMsg {
    let s = Scenario::default_scenario();
    let (_, start) = s.servo_poses();
    let truth = jointfree_rig::SimTruth { fixed_from_mobile: start, leg_lengths: s.true_model().leg_lengths(&start) };
    FrameMsg { index, timestamp: index as f64 * 0.01, image: None, truth: Some(truth) }
}

#[test]
fn a_stalled_camera_ends_the_run_with_the_reason() {
    let s = Scenario::default_scenario();
    let (addr, h) = fake_rig((0..5).map(truth_frame).collect(), Duration::from_millis(1500));
    let mut remote = RemoteRig::connect(&addr, "test").expect("connect");
    remote.stall_timeout = Duration::from_millis(300);
    let t = Instant::now();
    let run = run_on(&s, &mut remote);
    let Outcome::Error(e) = &run.outcome else { panic!("expected an error, got {:?}", run.outcome) };
    assert!(e.contains("no frame for 300 ms (the camera stalled)"), "{e}");
    assert_eq!(run.records.len(), 5);
    assert!(t.elapsed() < Duration::from_millis(1400), "the stall was noticed after {:?}", t.elapsed());
    drop(remote);
    h.join().expect("fake rig");
}

#[test]
fn lost_and_stale_frames_are_counted_and_too_many_lost_end_the_run() {
    let s = Scenario::default_scenario();
    // 0, 1, then 1 again (stale), 3 (one lost), then a jump of 10.
    let frames = [0, 1, 1, 3, 14].into_iter().map(truth_frame).collect();
    let (addr, h) = fake_rig(frames, Duration::from_millis(10));
    let mut remote = RemoteRig::connect(&addr, "test").expect("connect");
    let run = run_on(&s, &mut remote);
    let Outcome::Error(e) = &run.outcome else { panic!("expected an error, got {:?}", run.outcome) };
    assert!(e.contains("frame 4 was dropped: 10 frames lost in a row (frames 4 to 13)"), "{e}");
    assert_eq!(run.records.iter().map(|r| r.index).collect::<Vec<_>>(), vec![0, 1, 3]);
    assert_eq!((remote.stale_frames, remote.lost_frames), (1, 1));
    drop(remote);
    h.join().expect("fake rig");
}

/// Connects as a controller by hand and reads up to the first frame.
fn raw_controller(addr: &str) -> (TcpStream, FrameMsg) {
    let mut stream = TcpStream::connect(addr).expect("connect");
    stream.set_read_timeout(Some(Duration::from_secs(5))).expect("timeout");
    protocol::write_message(&mut stream, &Message::Hello { name: "raw".into() }).expect("hello");
    assert!(matches!(protocol::read_message(&mut stream), Ok(Message::Welcome(_))));
    let Ok(Message::Frame(f)) = protocol::read_message(&mut stream) else { panic!("no frame") };
    (stream, f)
}

#[test]
fn out_of_order_commands_are_refused_and_malformed_ones_end_the_session_with_the_legs_stopped() {
    let s = Scenario::default_scenario();
    let (addr, h) = serve(&s, ServeOptions { watchdog: Some(Duration::from_secs(5)), once: false, rest_frames: 1, ..ServeOptions::default() });
    // Session 1: a command for a frame not yet sent, and one repeating a sequence number, are refused.
    let (mut c, f) = raw_controller(&addr);
    let cmd = |seq, frame_index| Message::Command(CommandMsg { seq, frame_index, q_dot: [1e-3; LEGS] });
    protocol::write_message(&mut c, &cmd(1, f.index + 5)).expect("send");
    protocol::write_message(&mut c, &cmd(1, f.index)).expect("send");
    let Ok(Message::State(st)) = protocol::read_message(&mut c) else { panic!("no state") };
    assert_eq!((st.commands, st.refused, st.last_seq), (1, 1, 1), "{st:?}");
    let Ok(Message::Frame(f2)) = protocol::read_message(&mut c) else { panic!("no frame") };
    protocol::write_message(&mut c, &cmd(1, f2.index)).expect("send");
    protocol::write_message(&mut c, &cmd(2, f2.index)).expect("send");
    let Ok(Message::State(st)) = protocol::read_message(&mut c) else { panic!("no state") };
    assert_eq!((st.commands, st.refused, st.last_seq), (2, 2, 2), "{st:?}");
    // Then garbage: the rig says why in a bye and closes.
    let _ = protocol::read_message(&mut c); // next frame
    c.write_all(b"GARBAGE GARBAGE GARBAGE").expect("send");
    let mut saw_bye = None;
    while let Ok(m) = protocol::read_message(&mut c) {
        if let Message::Bye { reason } = m {
            saw_bye = Some(reason);
        }
    }
    let reason = saw_bye.expect("a bye naming the fault");
    assert!(reason.contains("bad magic"), "{reason}");
    // Session 2: a truncated command, then the connection drops.
    let (mut c, f) = raw_controller(&addr);
    let bytes = protocol::encode(&cmd(1, f.index));
    c.write_all(&bytes[..bytes.len() - 7]).expect("send");
    drop(c);
    // Session 3: a controller that closes at once, then a clean one that leaves, to end the server.
    drop(raw_controller(&addr).0);
    let mut remote = RemoteRig::connect(&addr, "last").expect("connect");
    remote.capture().expect("frame");
    remote.send(&[0.0; LEGS]).expect("command");
    remote.capture().expect("frame");
    // The sessions so far ended without a panic, and the rig still serves.
    drop(remote);
    // The server runs until the process ends (once = false): no join. Its
    // thread must still be alive after four sessions.
    thread::sleep(Duration::from_millis(100));
    assert!(!h.is_finished(), "the rig stopped serving");
}
