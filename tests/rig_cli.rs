//! The simulated rig in its own process: `jointfree rig-sim` renders the
//! frames (lavapipe here) and moves the legs, `jointfree servo --rig` runs
//! vision and control in another process, over the rig protocol on the
//! loopback interface. No adapter: these tests fail, loudly.

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStderr, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// The two tests run one after the other: each starts two or three
/// processes that render and run vision, and the kill test's bound holds
/// for a machine that is not also running the other.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn jointfree() -> Command {
    Command::new(env!("CARGO_BIN_EXE_jointfree"))
}

/// Starts `rig-sim --listen 127.0.0.1:0 --once --json ARGS` and reads the
/// address it bound from its stderr.
// The child goes back to the caller, which waits on it (`finish`).
#[allow(clippy::zombie_processes)]
fn rig_sim(args: &[&str]) -> (Child, String, BufReader<ChildStderr>) {
    let mut child = jointfree()
        .args(["rig-sim", "--listen", "127.0.0.1:0", "--once", "--json"])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig-sim starts");
    let mut err = BufReader::new(child.stderr.take().expect("stderr"));
    let mut line = String::new();
    loop {
        line.clear();
        let n = err.read_line(&mut line).unwrap_or(0);
        if n == 0 {
            // Reap it before failing, so no zombie outlives the test.
            let _ = child.kill();
            let _ = child.wait();
            panic!("rig-sim ended before listening");
        }
        if let Some(addr) = line.trim().strip_prefix("rig-sim: listening on ") {
            return (child, addr.to_string(), err);
        }
    }
}

/// Waits for rig-sim to exit by itself (no longer than `limit`), and parses its JSON.
fn finish(mut child: Child, limit: Duration) -> Value {
    let t = Instant::now();
    while child.try_wait().expect("status").is_none() {
        if t.elapsed() > limit {
            let _ = child.kill();
            panic!("rig-sim did not exit within {limit:?} after its controller left");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().expect("output");
    assert!(out.status.success(), "rig-sim failed");
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("JSON on stdout ({e}): {}", String::from_utf8_lossy(&out.stdout)))
}

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for k in path {
        x = &x[*k];
    }
    x.as_f64().unwrap_or_else(|| panic!("{path:?} is not a number in {v:#}"))
}

#[test]
fn servo_over_the_protocol_follows_the_in_process_run() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // A long watchdog, so that a loaded machine stops no leg: the two runs
    // must then be the same run, frame for frame.
    // Ideal actuators, so that the rig's own rest after the run moves nothing.
    let (child, addr, _err) = rig_sim(&["--watchdog-ms", "5000", "--ideal"]);
    let out = jointfree().args(["servo", "--gain", "8", "--json", "--rig", &addr]).output().expect("servo runs");
    assert!(out.status.success(), "servo --rig failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let remote: Value = serde_json::from_slice(&out.stdout).expect("servo JSON");
    let rig = finish(child, Duration::from_secs(30));
    let out = jointfree().args(["servo", "--gain", "8", "--json", "--ideal"]).output().expect("servo runs");
    assert!(out.status.success(), "servo failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let local: Value = serde_json::from_slice(&out.stdout).expect("servo JSON");
    println!("remote: {remote:#}\nrig-sim: {rig:#}");
    assert_eq!(remote["stopped_because"], "converged", "{remote:#}");
    assert_eq!(remote["iterations"], local["iterations"]);
    for k in ["translation_error", "rotation_error"] {
        assert_eq!(remote["final_true"][k], local["final_true"][k], "{k}: remote {remote:#} local {local:#}");
        // The rig's own account of where its robot came to rest, against the goal.
        let (a, b) = (num(&rig, &["final_true", k]), num(&remote, &["final_true", k]));
        assert!((a - b).abs() <= 1e-15, "{k}: rig says {a}, controller saw {b}");
    }
    assert!(num(&remote, &["final_true", "translation_error"]) <= 0.05e-3, "{remote:#}");
    assert_eq!(num(&rig, &["watchdog_stops"]), 0.0, "{rig:#}");
    assert_eq!(num(&rig, &["refused"]), 0.0, "{rig:#}");
    // Every frame's command, and the three rest commands.
    assert_eq!(num(&rig, &["commands"]), num(&remote, &["iterations"]) - 1.0 + 3.0, "{rig:#}");
    assert_eq!(rig["ended"], "controller_left");
    assert!(num(&rig, &["latency_ms", "p50"]) > 0.0);
}

#[test]
fn a_killed_controller_leaves_the_legs_stopped_within_the_watchdog() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // The default watchdog: 3 frame periods, 30 ms at 100 fps.
    let (child, addr, _err) = rig_sim(&[]);
    let mut servo = jointfree()
        .args(["servo", "--gain", "3", "--tol-translation", "1e-12", "--tol-rotation", "1e-12", "--timeout", "60", "--rig", &addr])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("servo starts");
    std::thread::sleep(Duration::from_millis(1500));
    assert!(servo.try_wait().expect("status").is_none(), "the servo run ended before it could be killed");
    servo.kill().expect("SIGKILL");
    let _ = servo.wait();
    let rig = finish(child, Duration::from_secs(10));
    println!("{rig:#}");
    assert_eq!(rig["ended"], "connection_lost", "{rig:#}");
    assert!(num(&rig, &["commands"]) >= 20.0, "{rig:#}");
    let stop = num(&rig, &["stop_after_ms"]);
    // From the last command to the stop: at most the watchdog (30 ms) plus
    // rendering the frame after the last command.
    assert!(stop <= 30.0 + 30.0, "legs stopped {stop} ms after the last command");
    // And they stay stopped: no drift of any leg over 10 more frame periods.
    assert!(num(&rig, &["leg_drift_after_stop_m"]) < 1e-6, "{rig:#}");
}

#[test]
fn a_rig_whose_camera_differs_from_the_scenario_is_refused_before_any_command() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (child, addr, _err) = rig_sim(&[]);
    // The controller's scenario: the default one with a 640x512 camera.
    let text = String::from_utf8(jointfree().args(["scenario"]).output().expect("scenario").stdout).expect("UTF-8");
    let text = text.replace("width = 1280", "width = 640").replace("height = 1024", "height = 512");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("small.toml");
    std::fs::write(&path, text).expect("write");
    let out = jointfree().args(["servo", "--scenario", path.to_str().expect("path"), "--rig", &addr]).output().expect("servo runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains(&format!("Error: the rig at {addr} has a 1280x1024 eye-to-hand camera but the scenario's is 640x512 eye-to-hand")), "{err}");
    let rig = finish(child, Duration::from_secs(10));
    assert_eq!(num(&rig, &["commands"]), 0.0, "{rig:#}");
    // The controller says bye and closes while the rig sends its first
    // frame: the rig sees one or the other first.
    assert!(rig["ended"] == "controller_left" || rig["ended"] == "connection_lost", "{rig:#}");
    assert!(num(&rig, &["leg_drift_after_stop_m"]) < 1e-9, "{rig:#}");
}
