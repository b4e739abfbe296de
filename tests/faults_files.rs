//! Bad input on disk, end to end through `jointfree calibrate`: missing and
//! empty folders, broken dataset.toml files, missing, corrupt, truncated and
//! wrongly sized images, 16-bit / RGB / RGBA images, and what is left too
//! poor to calibrate. Every test damages a copy of the shared foreign-b
//! folder (read-only) in a temporary folder and checks what the user sees:
//! the exit status, the message naming the file / key / image, the JSON
//! summary, calib.toml (written only on success, finite) and, where the
//! run succeeds, its accuracy against foreign-b's truth.toml.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use jointfree_scene::dataset::Calibration;
use serde_json::Value;
mod common;
use common::foreign_b as fb;

fn foreign_b() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/foreign-b")
}

/// A writable copy of foreign-b (dataset.toml, truth.toml, images/).
fn copy_foreign_b(with_images: bool) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    let src = foreign_b();
    for f in ["dataset.toml", "truth.toml"] {
        std::fs::copy(src.join(f), dir.path().join(f)).expect("copy toml");
    }
    std::fs::create_dir(dir.path().join("images")).expect("images/");
    if with_images {
        for e in std::fs::read_dir(src.join("images")).expect("foreign-b images") {
            let e = e.expect("entry");
            std::fs::copy(e.path(), dir.path().join("images").join(e.file_name())).expect("copy image");
        }
    }
    dir
}

fn calibrate(dir: &Path, out: &Path, extra: &[&str]) -> Output {
    let o = Command::new(env!("CARGO_BIN_EXE_jointfree"))
        .arg("calibrate")
        .arg(dir)
        .arg("--out")
        .arg(out)
        .args(extra)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("jointfree runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "jointfree panicked:\n{err}");
    o
}

/// Runs a command that must fail; returns its stderr.
fn refused(dir: &Path, out: &Path, extra: &[&str]) -> String {
    let o = calibrate(dir, out, extra);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success(), "expected a refusal, got success:\n{}\n{err}", String::from_utf8_lossy(&o.stdout));
    assert_eq!(o.status.code(), Some(1), "an error exit, not a signal: {err}");
    err
}

fn json(o: &Output) -> Value {
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("one JSON document on stdout ({e}):\n{}", String::from_utf8_lossy(&o.stdout)))
}

/// Every number in calib.toml is finite and the file follows the contract.
fn assert_finite_calibration(path: &Path) -> Calibration {
    let text = std::fs::read_to_string(path).expect("calib.toml written");
    let lower = text.to_lowercase();
    assert!(!lower.contains("nan") && !lower.contains("inf"), "non-finite number in calib.toml:\n{text}");
    let c = Calibration::load(path).expect("calib.toml follows the contract");
    for l in &c.legs {
        for v in l.sigma_a.iter().chain(l.sigma_b.iter()).flatten().chain(l.rms_residual.iter()) {
            assert!(v.is_finite() && *v >= 0.0, "{v}");
        }
    }
    c
}

#[test]
fn a_missing_or_empty_folder_is_named() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("calib.toml");
    let missing = tmp.path().join("no-such-folder");
    let err = refused(&missing, &out, &[]);
    assert!(err.contains("no-such-folder") && err.contains("no such folder or file"), "{err}");
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).expect("mkdir");
    let err = refused(&empty, &out, &[]);
    assert!(err.contains("empty") && err.contains("the folder is empty"), "{err}");
    // A folder with images but no dataset.toml.
    let d = copy_foreign_b(false);
    std::fs::remove_file(d.path().join("dataset.toml")).expect("rm");
    let err = refused(d.path(), &out, &[]);
    assert!(err.contains("no dataset.toml in this folder"), "{err}");
    assert!(!out.exists(), "nothing written on a refusal");
}

#[test]
fn a_broken_dataset_toml_is_refused_naming_the_file_and_the_key() {
    let original = std::fs::read_to_string(foreign_b().join("dataset.toml")).expect("foreign-b dataset.toml");
    let first_image = original.find("[[image]]").expect("has images");
    // (what is wrong, the damaged text, what the message must say)
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("unknown format", original.replace("jointfree-dataset/1", "jointfree-dataset/9"), vec!["unknown format", "jointfree-dataset/9", "jointfree-dataset/1"]),
        ("missing key", original.replace("fx = 1150.0\n", ""), vec!["missing field `fx`"]),
        ("missing table", original[..original.find("[pattern]").expect("pattern")].to_string(), vec!["missing field `pattern`"]),
        ("wrong type", original.replace("fx = 1150.0", "fx = \"1150\""), vec!["invalid type", "fx"]),
        ("integer expected", original.replace("width = 1024", "width = 1024.5"), vec!["invalid type", "width"]),
        ("NaN", original.replace("cx = 515.2", "cx = nan"), vec!["camera.cx", "finite"]),
        ("negative focal length", original.replace("fy = 1149.0", "fy = -1149.0"), vec!["camera.fy", "focal length"]),
        ("negative dot radius", original.replacen("r = 0.007000", "r = -0.007000", 1), vec!["pattern.dots[0].r"]),
        ("unknown leg state", format!("{}{}", &original[..first_image], original[first_image..].replacen("\"min\"", "\"sideways\"", 1)), vec!["sideways", "min", "max", "free"]),
        ("too many distortion terms", original.replace("0.000000000]", "0.000000000, 0.1]"), vec!["camera.distortion"]),
        ("not TOML", "\u{1}\u{2} [[[ = ".to_string(), vec!["TOML parse error"]),
    ];
    for (what, text, needles) in cases {
        assert_ne!(text, original, "{what}: the damage did not apply");
        let d = copy_foreign_b(false);
        std::fs::write(d.path().join("dataset.toml"), &text).expect("write");
        let out = d.path().join("calib.toml");
        let err = refused(d.path(), &out, &[]);
        assert!(err.contains("dataset.toml"), "{what}: the file is not named:\n{err}");
        for n in needles {
            assert!(err.contains(n), "{what}: message lacks {n:?}:\n{err}");
        }
        assert!(!out.exists(), "{what}: calib.toml written on a refusal");
    }
}

/// The damaged copy of foreign-b used by the next two tests, and which
/// image got which damage with the words its reason must hold.
fn damaged_folder() -> (tempfile::TempDir, Vec<(&'static str, &'static str)>) {
    let d = copy_foreign_b(true);
    let img = |n: &str| d.path().join("images").join(n);
    std::fs::remove_file(img("limits_03.png")).expect("rm");
    let bytes = std::fs::read(img("limits_05.png")).expect("read");
    std::fs::write(img("limits_05.png"), &bytes[..bytes.len() / 3]).expect("truncate");
    std::fs::write(img("limits_07.png"), b"this is not a PNG at all").expect("garbage");
    std::fs::write(img("limits_11.png"), b"").expect("empty file");
    let mut png = std::fs::read(img("limits_13.png")).expect("read");
    // Flip bytes inside the compressed pixel data: the CRC check or inflate fails.
    let mid = png.len() / 2;
    for b in &mut png[mid..mid + 64] {
        *b ^= 0x5a;
    }
    std::fs::write(img("limits_13.png"), &png).expect("corrupt");
    let small = image::open(img("limits_17.png")).expect("decode").resize_exact(512, 384, image::imageops::FilterType::Triangle);
    small.save(img("limits_17.png")).expect("save resized");
    (
        d,
        vec![
            ("images/limits_03.png", "image file not found"),
            // The decoder's own reasons, as the README quotes them.
            ("images/limits_05.png", "images/limits_05.png: cannot decode image: unexpected end of file"),
            ("images/limits_07.png", "images/limits_07.png: cannot decode image: Format error decoding Png: Invalid PNG signature."),
            ("images/limits_11.png", "images/limits_11.png: cannot decode image: unexpected end of file"),
            ("images/limits_13.png", "CRC error"),
            ("images/limits_17.png", "512x384 but the camera is 1024x768"),
        ],
    )
}

#[test]
fn damaged_images_are_listed_with_reasons_and_the_rest_calibrates() {
    let (d, damage) = damaged_folder();
    let out = d.path().join("calib.toml");
    let o = calibrate(d.path(), &out, &["--json", "--truth"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = json(&o);
    let rejected = v["images_rejected"].as_array().expect("images_rejected");
    let listed: Vec<(&str, &str)> = rejected.iter().map(|r| (r["file"].as_str().expect("file"), r["reason"].as_str().expect("reason"))).collect();
    assert_eq!(listed.len(), damage.len(), "rejected: {listed:#?}");
    for (file, words) in &damage {
        let (_, reason) = listed.iter().find(|(f, _)| f == file).unwrap_or_else(|| panic!("{file} not listed in {listed:#?}"));
        assert!(reason.contains(words), "{file}: reason {reason:?} lacks {words:?}");
    }
    // The 64 limit images less the 6 damaged ones feed the calibration.
    assert_eq!(v["images_used"], 58);
    // Still accurate against truth.toml: the undamaged run gives A 0.27 mm,
    // B 0.17 mm RMS (tests/foreign_b.rs); 58 of 64 images cost little.
    let (a, b) = (v["truth"]["a_error_rms"].as_f64().expect("a"), v["truth"]["b_error_rms"].as_f64().expect("b"));
    println!("58 of 64 limit images: A error RMS {:.3} mm, B {:.3} mm", a * 1e3, b * 1e3);
    assert!(a < 0.4e-3 && b < 0.1e-3, "A {a:e} m, B {b:e} m RMS");
    let c = assert_finite_calibration(&out);
    assert_eq!(c.legs.len(), 6);

    // The text report lists the same images with the same reasons.
    std::fs::remove_file(&out).expect("rm");
    let o = calibrate(d.path(), &out, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    for (file, words) in &damage {
        let line = text.lines().find(|l| l.starts_with(&format!("rejected {file}:"))).unwrap_or_else(|| panic!("no line for {file}:\n{text}"));
        assert!(line.contains(words), "{line}");
    }
    assert_finite_calibration(&out);
}

#[test]
fn sixteen_bit_rgb_and_rgba_images_are_read_and_posed() {
    let d = copy_foreign_b(true);
    let mut kinds = [0usize; 3];
    let mut names: Vec<PathBuf> = std::fs::read_dir(d.path().join("images")).expect("dir").map(|e| e.expect("entry").path()).collect();
    names.sort();
    for (k, p) in names.iter().enumerate() {
        let g = image::open(p).expect("decode").into_luma8();
        match k % 3 {
            0 => image::DynamicImage::ImageLuma8(g).into_luma16().save(p),
            1 => image::DynamicImage::ImageLuma8(g).into_rgb8().save(p),
            _ => image::DynamicImage::ImageLuma8(g).into_rgba8().save(p),
        }
        .expect("save converted");
        // The files really are what the test says they are.
        let color = image::open(p).expect("decode").color();
        let want = [image::ColorType::L16, image::ColorType::Rgb8, image::ColorType::Rgba8][k % 3];
        assert_eq!(color, want, "{}", p.display());
        kinds[k % 3] += 1;
    }
    assert!(kinds.iter().all(|&n| n >= 20), "{kinds:?}");
    let out = d.path().join("calib.toml");
    let o = calibrate(d.path(), &out, &["--json", "--truth"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = json(&o);
    assert_eq!(v["images_rejected"].as_array().map(Vec::len), Some(0), "{:#}", v["images_rejected"]);
    assert_eq!(v["images_used"], 64);
    // Posed as the 8-bit originals are: the conversions are exact (a 16-bit
    // level is the 8-bit one times 257, a colour pixel three equal
    // channels), so every figure is the originals' but for rounding (the
    // 16-bit levels' arithmetic rounds otherwise: 1e-8 of a figure, measured).
    let orig = copy_foreign_b(true);
    let o8 = calibrate(orig.path(), &orig.path().join("calib.toml"), &["--json", "--truth"]);
    assert!(o8.status.success(), "{}", String::from_utf8_lossy(&o8.stderr));
    let v8 = json(&o8);
    let (t, t8) = (&v["truth"], &v8["truth"]);
    for key in ["pose_translation_error_rms", "pose_rotation_error_rms", "a_error_rms", "b_error_rms"] {
        let (x, x8) = (t[key].as_f64().unwrap_or_else(|| panic!("{key}: {}", t[key])), t8[key].as_f64().unwrap_or_else(|| panic!("{key}: {}", t8[key])));
        println!("16-bit / RGB / RGBA: {key} {x:e}; 8-bit originals {x8:e}");
        assert!((x - x8).abs() <= 1e-6 * x8.abs(), "{key}: {x:e} against the originals' {x8:e}");
    }
    // And as well as the folder allows (tests/common: one draw's spread).
    let (pt, a) = (t["pose_translation_error_rms"].as_f64().expect("pt"), t["a_error_rms"].as_f64().expect("a"));
    assert!(pt < fb::POSE_T.bound() && a < fb::A_RMS.bound(), "pose error {pt:e} m, A {a:e} m");
    assert_finite_calibration(&out);
}

/// foreign-b with only its first `n` limit images on disk (the rest listed
/// but missing), and a previous calib.toml that a refusal must leave alone.
fn with_limit_images(n: usize) -> (tempfile::TempDir, std::path::PathBuf) {
    let d = copy_foreign_b(true);
    for k in n..64 {
        std::fs::remove_file(d.path().join(format!("images/limits_{k:02}.png"))).expect("rm");
    }
    let out = d.path().join("calib.toml");
    std::fs::write(&out, "previous result\n").expect("write");
    (d, out)
}

#[test]
fn too_few_limit_poses_refuse_and_say_so_and_keep_the_previous_result() {
    let (d, out) = with_limit_images(8);
    let err = refused(d.path(), &out, &[]);
    assert!(err.contains("too few poses at a joint limit") && err.contains("at least") && err.contains("56 rejected") && err.contains("nothing written"), "{err}");
    // The rejected images are listed, each named.
    assert_eq!(err.lines().filter(|l| l.starts_with("rejected images/limits_") && l.contains("image file not found")).count(), 56, "{err}");
    assert_eq!(std::fs::read_to_string(&out).expect("read"), "previous result\n", "a refusal must not touch the previous calib.toml");
    // --json: the refusal as a document, with the rejected images.
    let o = calibrate(d.path(), &out, &["--json"]);
    assert!(!o.status.success());
    let v = json(&o);
    assert!(v["error"].as_str().is_some_and(|e| e.contains("too few poses at a joint limit")), "{v:#}");
    assert_eq!(v["images_rejected"].as_array().map(Vec::len), Some(56));
    // Without the free images, eight readings per leg are too few for the joint method too.
    for k in 0..4 {
        std::fs::remove_file(d.path().join(format!("images/free_{k:02}.png"))).expect("rm");
    }
    let err = refused(d.path(), &out, &["--method", "joints"]);
    assert!(err.contains("too few poses with joint readings") && err.contains("joints needs at least"), "{err}");
    assert_eq!(std::fs::read_to_string(&out).expect("read"), "previous result\n");
}

/// Enough limit images for the count (12 of them, joint-free needs 11 a
/// leg) but too few for the closed-form start, whose linear system has 17
/// unknowns: one equation an image.
#[test]
fn too_few_for_the_closed_form_start_refuse_and_say_so() {
    let (d, out) = with_limit_images(12);
    let err = refused(d.path(), &out, &[]);
    assert!(
        err.contains("too few or too similar poses: the closed-form start for leg 1 failed (12 equations for 17 linear unknowns)") && err.contains("52 rejected") && err.contains("nothing written"),
        "{err}"
    );
    assert_eq!(std::fs::read_to_string(&out).expect("read"), "previous result\n", "a refusal must not touch the previous calib.toml");
    let v = json(&calibrate(d.path(), &out, &["--json"]));
    assert!(v["error"].as_str().is_some_and(|e| e.contains("closed-form start for leg 1 failed")), "{v:#}");
}

#[test]
fn degenerate_poses_refuse_and_say_so() {
    // Every limit image the same picture: 64 labels, one pose.
    let d = copy_foreign_b(true);
    let same = d.path().join("images/limits_00.png");
    for k in 1..64 {
        std::fs::copy(&same, d.path().join(format!("images/limits_{k:02}.png"))).expect("copy");
    }
    let out = d.path().join("calib.toml");
    let err = refused(d.path(), &out, &[]);
    assert!(err.contains("degenerate poses") && err.contains("vary too little") && err.contains("leg "), "{err}");
    assert!(!out.exists());
}
