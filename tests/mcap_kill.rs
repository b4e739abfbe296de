//! A servo run killed with SIGKILL mid-way leaves an MCAP log that reads
//! back to its last complete frame, and `jointfree replay` poses its images
//! again to the pose logged at the time.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn a_killed_run_leaves_a_readable_log() {
    let dir = tempfile::tempdir().expect("tempdir");
    let log = dir.path().join("killed.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_jointfree"))
        .args(["servo", "--ideal", "--gain", "3", "--timeout", "60", "--mcap"])
        .arg(&log)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("starts");
    // Wait until several frames are on disk, then kill it without warning.
    // Each frame carries its 1280x1024 8-bit image (1.3 MB): 400 kB, the
    // old threshold, was reached with the first frame, and a kill then
    // left 1 or 2 frames depending on the poll's phase.
    let frame_bytes = 1280 * 1024;
    let start = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(20));
        let size = std::fs::metadata(&log).map(|m| m.len()).unwrap_or(0);
        if size > 6 * frame_bytes || start.elapsed() > Duration::from_secs(60) {
            break;
        }
        if let Ok(Some(status)) = child.try_wait() {
            panic!("the servo run ended before it could be killed: {status}");
        }
    }
    child.kill().expect("SIGKILL");
    let _ = child.wait();
    let out = Command::new(env!("CARGO_BIN_EXE_jointfree")).arg("replay").arg(&log).arg("--json").output().expect("replay runs");
    assert!(out.status.success(), "replay failed: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(v["complete"], false, "a killed run has no summary section");
    let frames = v["frames"].as_u64().expect("frames");
    assert!(frames >= 3, "only {frames} frames survived");
    assert_eq!(v["frames_posed"].as_u64(), Some(frames), "every surviving image poses again");
    // Vision is deterministic: the pose found again is the pose logged.
    let dt = v["max_difference_to_logged_pose"]["translation"].as_f64().expect("number");
    let dr = v["max_difference_to_logged_pose"]["rotation"].as_f64().expect("number");
    assert!(dt < 1e-9 && dr < 1e-9, "replayed poses differ from the log by {dt} m, {dr} rad");
}
