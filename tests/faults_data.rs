//! What is already on disk survives a failed write: calib.toml, dataset.toml
//! and the images are replaced atomically (temporary file, fsync, rename),
//! so a write that fails, or a process killed while writing, leaves the
//! previous file whole. The kill is real: the binary runs under a file-size
//! limit (`prlimit --fsize`), and the kernel stops it with SIGXFSZ in the
//! middle of writing. (The SIGKILL test of an MCAP run is tests/mcap_kill.rs.)

use std::path::{Path, PathBuf};
use std::process::Command;

use jointfree_scene::dataset::{CalibLeg, Calibration, Dataset, CALIB_FORMAT};
use jointfree_scene::{write_atomic, Configuration, GrayImage};

fn foreign_b() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/foreign-b")
}

/// `jointfree ARGS` under a file-size limit of `bytes`; returns the exit signal.
fn run_limited(bytes: u64, args: &[&std::ffi::OsStr]) -> std::process::ExitStatus {
    let status = Command::new("prlimit")
        .arg(format!("--fsize={bytes}"))
        .arg(env!("CARGO_BIN_EXE_jointfree"))
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap_or_else(|e| panic!("prlimit (util-linux) is needed for this test: {e}"));
    status
}

fn killed_by_sigxfsz(status: &std::process::ExitStatus) -> bool {
    use std::os::unix::process::ExitStatusExt;
    status.signal() == Some(25)
}

#[test]
fn calibrate_killed_while_writing_leaves_the_previous_calib_toml() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("calib.toml");
    // A previous, valid result.
    let ok = Command::new(env!("CARGO_BIN_EXE_jointfree")).arg("calibrate").arg(foreign_b()).arg("--out").arg(&out).output().expect("runs");
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
    let before = std::fs::read(&out).expect("calib.toml");
    assert!(before.len() > 1000);
    // Again, killed by the kernel once 600 bytes of the new file are written.
    let status = run_limited(600, &["calibrate".as_ref(), foreign_b().as_os_str(), "--method".as_ref(), "joints".as_ref(), "--out".as_ref(), out.as_os_str()]);
    assert!(killed_by_sigxfsz(&status), "expected a SIGXFSZ kill mid-write, got {status}");
    assert_eq!(std::fs::read(&out).expect("calib.toml still there"), before, "the previous calib.toml changed");
    Calibration::load(&out).expect("and it still loads");
    // What the killed run left is its own temporary file, never calib.toml.
    for e in std::fs::read_dir(dir.path()).expect("dir") {
        let name = e.expect("entry").file_name().to_string_lossy().into_owned();
        assert!(name == "calib.toml" || name.starts_with(".calib.toml.tmp-"), "unexpected {name}");
    }
}

#[test]
fn dataset_killed_while_writing_leaves_the_previous_folder_readable() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("set");
    let args = |out: &Path| -> Vec<std::ffi::OsString> { vec!["dataset".into(), "--out".into(), out.as_os_str().to_owned(), "--free".into(), "0".into()] };
    let ok = Command::new(env!("CARGO_BIN_EXE_jointfree")).args(args(&out)).output().expect("runs");
    assert!(ok.status.success(), "jointfree dataset (needs a GPU adapter, lavapipe in CI): {}", String::from_utf8_lossy(&ok.stderr));
    let toml_before = std::fs::read(out.join("dataset.toml")).expect("dataset.toml");
    let images: Vec<PathBuf> = std::fs::read_dir(out.join("images")).expect("images").map(|e| e.expect("entry").path()).collect();
    assert_eq!(images.len(), 64);
    let pixels_before: Vec<GrayImage> = images.iter().map(|p| GrayImage::load_png(p).expect("png")).collect();
    // Rewrite the same folder, killed by the kernel in the middle of an image.
    let a = args(&out);
    let status = run_limited(20_000, &a.iter().map(|s| s.as_os_str()).collect::<Vec<_>>());
    assert!(killed_by_sigxfsz(&status), "expected a SIGXFSZ kill mid-write, got {status}");
    assert_eq!(std::fs::read(out.join("dataset.toml")).expect("dataset.toml"), toml_before, "dataset.toml changed");
    Dataset::load(&out).expect("the folder still loads");
    // Every image is whole: the same scenario renders the same pixels, so
    // old or rewritten, each decodes to what it was.
    for (p, before) in images.iter().zip(&pixels_before) {
        let now = GrayImage::load_png(p).unwrap_or_else(|e| panic!("{} no longer decodes: {e}", p.display()));
        assert_eq!(&now, before, "{}", p.display());
    }
}

#[test]
fn a_refused_or_failed_write_leaves_the_previous_file_intact() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("calib.toml");
    let leg = CalibLeg { a: [0.1, 0.2, 0.3], b: [0.01, 0.02, 0.0], q_min: Some(0.28), q_max: Some(0.4), q0: None, sigma_a: None, sigma_b: None, rms_residual: Some(1e-7) };
    let mut c = Calibration { format: CALIB_FORMAT.into(), method: "joint-free".into(), configuration: Configuration::EyeToHand, residual_unit: Some("m".into()), legs: vec![leg; 6] };
    c.write(&path).expect("first write");
    let before = std::fs::read(&path).expect("read");
    // A NaN is refused before anything touches the disk.
    c.legs[3].b[1] = f64::NAN;
    let e = c.write(&path).expect_err("NaN refused");
    assert!(e.to_string().contains("non-finite"), "{e}");
    assert_eq!(std::fs::read(&path).expect("read"), before);
    // A rename that fails (the target is a folder): the folder is left as
    // it was, the error names it, and no temporary file stays behind.
    let folder = dir.path().join("taken");
    std::fs::create_dir(&folder).expect("mkdir");
    std::fs::write(folder.join("inside.txt"), b"keep").expect("write");
    let e = write_atomic(&folder, b"new contents").expect_err("cannot replace a folder");
    assert!(e.to_string().contains("taken"), "{e}");
    assert_eq!(std::fs::read(folder.join("inside.txt")).expect("read"), b"keep");
    let left: Vec<String> = std::fs::read_dir(dir.path()).expect("dir").map(|e| e.expect("entry").file_name().to_string_lossy().into_owned()).collect();
    assert!(left.iter().all(|n| !n.contains(".tmp-")), "temporary file left: {left:?}");
    assert_eq!(std::fs::read(&path).expect("read"), before);
}
