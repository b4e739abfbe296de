//! The Delta robot's synthetic data set: the simulated Delta (true
//! geometry, true stops, the scenario's drives) through the calibration
//! sequence — each arm pressed against each of its stops while the other
//! two visit a grid of angles, then the 8 all-stop combinations — and to
//! free poses, each rendered as the camera sees the pattern, written in the
//! data-set contract with `mechanism = "delta"`, its truth, and the CAD
//! model (cad.toml: the Delta's calibration needs it, the stops do not
//! identify the arm lengths and the arm planes' tilt). Seeded: the same
//! scenario gives a byte-identical folder.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use jointfree_kinematics::delta::SimulatedDelta;
use jointfree_kinematics::{Isometry3, DELTA_LEGS};
use jointfree_render::{PatternLook, Renderer};
use jointfree_scene::dataset::{Dataset, ImageEntry, CALIB_FORMAT};
use jointfree_scene::delta::{arm_states, DeltaCalibrationFile, DeltaLeg, DeltaScenario, DeltaTruth, DeltaTruthImage};
use jointfree_scene::Mechanism;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::synth::{render_images, DatasetOptions, DatasetSummary, Encoders};

/// One image of the Delta's set, before it is rendered.
#[derive(Debug, Clone, PartialEq)]
pub struct DeltaPlannedImage {
    pub file: String,
    /// Per arm, as the rig reports it: `Some(true)` at its upper stop.
    pub stops: [Option<bool>; DELTA_LEGS],
    /// fixed_from_mobile reached by the simulated Delta.
    pub fixed_from_mobile: Isometry3<f64>,
    /// True arm angles there, rad.
    pub arm_angles: [f64; DELTA_LEGS],
    /// Encoder readings: true angle + constant per-arm offset + noise.
    pub joints: [f64; DELTA_LEGS],
}

/// Seed of the rig's own randomness (the stops' repeatability), tied to
/// the scenario's robot so that the set is reproducible.
fn rig_seed(s: &DeltaScenario) -> u64 {
    s.delta.error_seed ^ 0x5EED_DE17
}

/// The stop sequence (kinematics', as calib's `delta_observations` takes its images),
/// the free arms' targets `stop_margin` inside the CAD stops (what the
/// operator knows; the true stops are a few mrad off).
fn stop_sequence(s: &DeltaScenario) -> Vec<([Option<bool>; DELTA_LEGS], [f64; DELTA_LEGS])> {
    jointfree_kinematics::delta::stop_sequence(&s.nominal_limits(), s.delta.stop_grid, s.delta.stop_margin)
}

/// Drives the simulated Delta through the stop sequence, then to `free`
/// random poses (arm angles `stop_margin` inside the CAD stops, settled with
/// the commands off), and records where it got. Each image's stop labels
/// are the rig's `at_stop()`.
pub fn plan_delta_images(s: &DeltaScenario, free: usize) -> Result<Vec<DeltaPlannedImage>> {
    let (truth, limits) = s.truth().context("the scenario's true Delta")?;
    let mut rig = SimulatedDelta::new(truth, limits, s.actuators, s.home_pose(), s.servo.sim_step, rig_seed(s))
        .context("the simulated Delta cannot start at the home pose")?;
    let speed = s.actuators.max_speed.min(s.servo.max_leg_speed);
    let mut encoders = Encoders::<DELTA_LEGS>::new(&s.encoders)?;
    let mut out = Vec::new();
    let mut record = |rig: &SimulatedDelta, file: String, encoders: &mut Encoders<DELTA_LEGS>| {
        let q = rig.joint_angles();
        out.push(DeltaPlannedImage { file, stops: rig.at_stop(), fixed_from_mobile: rig.pose(), arm_angles: q, joints: encoders.read(&q) });
    };
    for (k, (stops, target)) in stop_sequence(s).into_iter().enumerate() {
        let q = rig.joint_angles();
        let moves: [f64; DELTA_LEGS] = std::array::from_fn(|i| if stops[i].is_some() { 0.0 } else { target[i] - q[i] });
        rig.drive_to_stops(stops, moves, speed).with_context(|| format!("driving the Delta to stop configuration {k:02} ({stops:?})"))?;
        record(&rig, format!("images/stops_{k:02}.png"), &mut encoders);
    }
    let cad = s.nominal_limits();
    let margin = s.delta.stop_margin;
    let mut pose_rng = ChaCha8Rng::seed_from_u64(rig_seed(s) ^ 0xF7EE);
    for k in 0..free {
        let q = rig.joint_angles();
        let moves: [f64; DELTA_LEGS] = std::array::from_fn(|i| pose_rng.random_range(cad.min[i] + margin..cad.max[i] - margin) - q[i]);
        rig.drive_to_stops([None; DELTA_LEGS], moves, speed).with_context(|| format!("driving the Delta to free pose {k}"))?;
        // Let the drives settle, commands off.
        rig.apply(&[0.0; DELTA_LEGS], 0.1).with_context(|| format!("settling at free pose {k}"))?;
        record(&rig, format!("images/free_{k:02}.png"), &mut encoders);
    }
    Ok(out)
}

/// The CAD model as a calib.toml (method "cad"): what the robot's drawing
/// gives, the start of the Delta's calibration.
pub fn cad_file(s: &DeltaScenario) -> DeltaCalibrationFile {
    let (model, limits) = (s.nominal_model(), s.nominal_limits());
    DeltaCalibrationFile {
        format: CALIB_FORMAT.into(),
        mechanism: Mechanism::Delta,
        method: "cad".into(),
        configuration: s.camera.configuration,
        residual_unit: None,
        legs: (0..DELTA_LEGS).map(|i| DeltaLeg::of(&model, &limits, i)).collect(),
    }
}

/// Writes the Delta data set of scenario `s` into `root`: `images/*.png`,
/// then `truth.toml`, `cad.toml` and `dataset.toml` last (each atomic), so
/// a stopped run leaves no description of images that are not there.
/// `progress(done, total)` after each image.
pub fn write_delta_dataset(s: &DeltaScenario, root: &Path, options: &DatasetOptions, progress: &mut dyn FnMut(usize, usize)) -> Result<DatasetSummary> {
    let start = Instant::now();
    let free = options.free_images.unwrap_or(s.free_images);
    let images_dir = root.join("images");
    std::fs::create_dir_all(&images_dir).with_context(|| format!("creating {}", images_dir.display()))?;
    let camera = s.camera_model();
    // Open the GPU first: a missing adapter should fail before the simulation.
    let mut renderer = Renderer::new(&camera).context("opening the renderer")?;
    let t_sim = Instant::now();
    let planned = plan_delta_images(s, free)?;
    let simulate_ms = t_sim.elapsed().as_secs_f64() * 1e3;
    let look = PatternLook { pattern: s.pattern(), plate_level: s.pattern.plate_level, dot_level: s.pattern.dot_level };
    let frames: Vec<(String, Isometry3<f64>)> = planned.iter().map(|im| (im.file.clone(), s.camera_from_pattern(&im.fixed_from_mobile))).collect();
    let t_render = Instant::now();
    let hidden = render_images(&mut renderer, &look, &s.image, root, &frames, progress)?;
    let render_ms = t_render.elapsed().as_secs_f64() * 1e3;

    let (truth_model, limits) = s.truth().context("the scenario's true Delta")?;
    let images = planned
        .iter()
        .zip(&frames)
        .map(|(im, (_, cp))| DeltaTruthImage { file: im.file.clone(), translation: cp.translation.vector.into(), rotation: cp.rotation.scaled_axis().into(), arm_angles: im.arm_angles })
        .collect();
    DeltaTruth::new(&truth_model, &limits, images).write(&root.join("truth.toml")).context("writing truth.toml")?;
    cad_file(s).write(&root.join("cad.toml")).context("writing cad.toml")?;
    let dataset: Dataset<DELTA_LEGS> = Dataset {
        root: root.to_path_buf(),
        mechanism: Mechanism::Delta,
        configuration: s.camera.configuration,
        camera,
        pattern: look.pattern.clone(),
        images: planned.iter().map(|im| ImageEntry { file: im.file.clone(), legs: arm_states(&im.stops), joints: Some(im.joints) }).collect(),
    };
    dataset.write().context("writing dataset.toml")?;
    let stop_images = planned.len() - free;
    Ok(DatasetSummary {
        root: root.to_path_buf(),
        images: planned.len(),
        limit_images: stop_images,
        free_images: free,
        images_with_hidden_dots: hidden,
        adapter: renderer.adapter_name(),
        simulate_ms,
        render_ms,
        total_ms: start.elapsed().as_secs_f64() * 1e3,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_kinematics::limits::LegState;
    use jointfree_scene::delta::stops_of;
    use jointfree_scene::GrayImage;

    /// Two runs of the built-in Delta give the same bytes; the contract's
    /// readers take the folder; every stop label is where the true arm is
    /// (at its true stop within the repeatability), every free image has its
    /// arms inside the stops; the encoders read the truth plus a constant
    /// offset; the image shows the dots where the truth's pose puts them.
    /// Mutation: each image's labels flipped from the rig's `at_stop()`
    /// (`s.map(|b| !b)` in `plan_delta_images`) labels stops_00 at arm 1's
    /// upper stop ([Max, Free, Free]): fails.
    #[test]
    fn same_seed_same_folder_and_the_contract_reads_it() {
        let s = DeltaScenario::delta_scenario();
        let a = tempfile::tempdir().expect("tempdir");
        let b = tempfile::tempdir().expect("tempdir");
        let opts = DatasetOptions { free_images: Some(2) };
        let sa = write_delta_dataset(&s, a.path(), &opts, &mut |_, _| {}).expect("first set");
        write_delta_dataset(&s, b.path(), &opts, &mut |_, _| {}).expect("second set");
        let (fa, fb) = (crate::synth::tests::folder_bytes(a.path()), crate::synth::tests::folder_bytes(b.path()));
        let stop_images = 6 * s.delta.stop_grid.pow(2) + 8;
        assert_eq!(fa.len(), stop_images + 2 + 3, "images + dataset.toml + truth.toml + cad.toml");
        for ((na, ba), (nb, bb)) in fa.iter().zip(&fb) {
            assert_eq!(na, nb);
            assert!(ba == bb, "{na} differs between two runs with the same seed");
        }
        assert_eq!((sa.images, sa.limit_images, sa.free_images), (stop_images + 2, stop_images, 2));
        let d = Dataset::<DELTA_LEGS>::read(a.path()).expect("dataset.toml follows the contract");
        assert_eq!(d.mechanism, Mechanism::Delta);
        assert_eq!(jointfree_scene::dataset::dataset_mechanism(a.path()).expect("mechanism"), Mechanism::Delta);
        assert!(Dataset::load(a.path()).is_err(), "the hexapod's reader refuses a Delta's folder");
        let t = DeltaTruth::load(a.path()).expect("truth.toml follows the contract");
        let cad = DeltaCalibrationFile::load(&a.path().join("cad.toml")).expect("cad.toml follows the contract");
        assert_eq!(cad.method, "cad");
        assert_eq!(cad.model().expect("cad model"), (s.nominal_model(), s.nominal_limits()));
        assert_eq!(d.images[0].file, "images/stops_00.png");
        assert_eq!(d.images[0].legs, [LegState::Min, LegState::Free, LegState::Free]);
        assert_eq!(d.images[s.delta.stop_grid.pow(2)].legs, [LegState::Max, LegState::Free, LegState::Free]);
        assert_eq!(d.images[stop_images - 1].legs, [LegState::Max; 3]);
        let (_, lim) = t.model().expect("true model");
        let offset0 = d.images[0].joints.expect("joints")[0] - t.images[0].arm_angles[0];
        for (im, tr) in d.images.iter().zip(&t.images) {
            assert_eq!(im.file, tr.file);
            let stops = stops_of(&im.legs);
            for (i, (&q, stop)) in tr.arm_angles.iter().zip(stops).enumerate() {
                match stop {
                    Some(at_max) => {
                        let stop = if at_max { lim.max[i] } else { lim.min[i] };
                        assert!((q - stop).abs() < 8.0 * s.actuators.limit_repeatability + 1e-9, "{} arm {i}: {q} against the stop {stop}", im.file);
                    }
                    None => assert!(q > lim.min[i] + 1e-3 && q < lim.max[i] - 1e-3, "{} arm {i}: free at {q}", im.file),
                }
            }
            let off = im.joints.expect("joints")[0] - tr.arm_angles[0];
            assert!((off - offset0).abs() < 10.0 * s.encoders.noise_sigma + 1e-12);
        }
        assert!(d.images[stop_images..].iter().all(|im| im.legs == [LegState::Free; 3]));
        // The image is the one its truth pose gives.
        let k = stop_images - 1;
        let img = GrayImage::load_png(&a.path().join(&d.images[k].file)).expect("png");
        assert_eq!((img.width, img.height), (s.camera.width, s.camera.height));
        let dots = jointfree_render::dot_truth(&s.camera_model(), &s.pattern(), &t.images[k].camera_from_pattern());
        assert!(dots.iter().all(|d| d.visible));
        for dt in &dots {
            let (x, y) = (dt.centroid_px.x.round() as u32, dt.centroid_px.y.round() as u32);
            let v = img.get(x, y) as f64 / 255.0;
            assert!((v - s.pattern.dot_level).abs() < 0.06, "dot {} centre grey {v}", dt.id);
        }
    }
}
