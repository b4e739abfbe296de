//! Synthetic data sets: the simulated rig driven to its 64 joint-limit
//! configurations (and to free poses), each rendered as the camera would
//! see it, with encoder readings and the ground truth, written in the
//! data-set contract (`shared/formats.md`). Everything is seeded: the same
//! scenario gives a byte-identical folder.

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

use anyhow::{anyhow, Context, Result};
use jointfree_kinematics::limits::{limit_states, LegState};
use jointfree_kinematics::robot::SimulatedRobot;
use jointfree_kinematics::{Isometry3, LEGS};
use jointfree_render::{PatternLook, Renderer};
use jointfree_scene::dataset::{Dataset, ImageEntry, Truth, TruthImage, TruthLeg};
use jointfree_scene::{GrayImage, Scenario};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// What to generate.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DatasetOptions {
    /// Images at free poses after the 64 joint-limit ones (the scenario's
    /// `free_images` when `None`).
    pub free_images: Option<usize>,
}

/// One image of the set, before it is rendered.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedImage {
    pub file: String,
    pub legs: [LegState; LEGS],
    /// fixed_from_mobile reached by the simulated rig.
    pub fixed_from_mobile: Isometry3<f64>,
    /// True leg lengths there.
    pub leg_lengths: [f64; LEGS],
    /// Encoder readings: true length + constant per-leg offset + noise.
    pub joints: [f64; LEGS],
}

/// What was written.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSummary {
    pub root: PathBuf,
    pub images: usize,
    pub limit_images: usize,
    pub free_images: usize,
    /// Images in which some dot is not fully visible.
    pub images_with_hidden_dots: usize,
    pub adapter: String,
    pub simulate_ms: f64,
    pub render_ms: f64,
    pub total_ms: f64,
}

/// Seed of the rig's own randomness (stops' repeatability), tied to the
/// scenario's robot so that the set is reproducible.
fn rig_seed(s: &Scenario) -> u64 {
    s.robot.error_seed ^ 0x5EED_0001
}

/// Simulated encoders of `N` joints: each reads the true joint plus a
/// constant offset (drawn once) plus noise, seeded from the scenario.
#[derive(Debug)]
pub struct Encoders<const N: usize> {
    offsets: [f64; N],
    noise: Normal<f64>,
    rng: ChaCha8Rng,
}

impl<const N: usize> Encoders<N> {
    pub fn new(spec: &jointfree_scene::scenario::EncoderSpec) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
        let normal = |sigma: f64| Normal::new(0.0, sigma).map_err(|e| anyhow!("encoder noise sigma {sigma}: {e}"));
        let offset_dist = normal(spec.offset_sigma)?;
        let noise = normal(spec.noise_sigma)?;
        let offsets = std::array::from_fn(|_| offset_dist.sample(&mut rng));
        Ok(Self { offsets, noise, rng })
    }

    pub fn read(&mut self, q: &[f64; N]) -> [f64; N] {
        std::array::from_fn(|i| q[i] + self.offsets[i] + self.noise.sample(&mut self.rng))
    }
}

/// Drives the simulated rig (true geometry, true limits, the scenario's
/// actuators) through the 64 joint-limit configurations in order, then to
/// `free` random poses inside the stroke, and records where it got.
pub fn plan_images(s: &Scenario, free: usize) -> Result<Vec<PlannedImage>> {
    let limits = s.true_limits();
    let dt = s.servo.sim_step;
    let mut robot = SimulatedRobot::new(s.true_model(), limits, s.actuators, s.home_pose(), dt, rig_seed(s))
        .context("the simulated rig cannot start at the home pose")?;
    let speed = s.actuators.max_speed.min(s.servo.max_leg_speed);
    let mut encoders = Encoders::<LEGS>::new(&s.encoders)?;
    let mut out = Vec::with_capacity(64 + free);
    for index in 0..64usize {
        let at_max: [bool; LEGS] = std::array::from_fn(|i| index >> i & 1 == 1);
        let pose = robot.drive_to_limits(at_max, speed).with_context(|| format!("driving the rig to joint-limit configuration {index:02}"))?;
        let q = robot.leg_lengths();
        out.push(PlannedImage { file: format!("images/limits_{index:02}.png"), legs: limit_states(index), fixed_from_mobile: pose, leg_lengths: q, joints: encoders.read(&q) });
    }
    // Free poses: random leg lengths in the middle 70 % of each stroke,
    // reached by a proportional joint-space move.
    let mut pose_rng = ChaCha8Rng::seed_from_u64(rig_seed(s) ^ 0xF7EE);
    for k in 0..free {
        let target: [f64; LEGS] = std::array::from_fn(|i| {
            let (lo, hi) = (limits.min[i], limits.max[i]);
            let mid = 0.5 * (lo + hi);
            mid + (hi - lo) * 0.35 * pose_rng.random_range(-1.0..1.0)
        });
        let step = 0.02;
        for _ in 0..2000 {
            let q = robot.leg_lengths();
            let err = (0..LEGS).map(|i| (target[i] - q[i]).abs()).fold(0.0, f64::max);
            if err < 2e-5 {
                break;
            }
            let cmd: [f64; LEGS] = std::array::from_fn(|i| ((target[i] - q[i]) / 0.1).clamp(-speed, speed));
            robot.apply(&cmd, step).with_context(|| format!("driving the rig to free pose {k}"))?;
        }
        // Let the actuators settle, commands off.
        robot.apply(&[0.0; LEGS], 0.1).with_context(|| format!("settling at free pose {k}"))?;
        let q = robot.leg_lengths();
        out.push(PlannedImage { file: format!("images/free_{k:02}.png"), legs: [LegState::Free; LEGS], fixed_from_mobile: robot.pose(), leg_lengths: q, joints: encoders.read(&q) });
    }
    Ok(out)
}

/// Renders each `(file, camera_from_pattern)` of `frames` (the pattern
/// only, frame index = its position, so the noise is seeded) and writes it
/// as `root/file`, PNG encoding beside the rendering; `progress(done,
/// total)` after each image. Returns how many images have a dot not fully
/// in view. The first error names its image.
pub fn render_images(
    renderer: &mut Renderer,
    look: &PatternLook,
    image: &jointfree_scene::scenario::ImageSpec,
    root: &Path,
    frames: &[(String, Isometry3<f64>)],
    progress: &mut dyn FnMut(usize, usize),
) -> Result<usize> {
    let (tx, rx) = mpsc::sync_channel::<(PathBuf, GrayImage)>(4);
    let writer = std::thread::spawn(move || -> Result<()> {
        for (path, image) in rx {
            image.save_png(&path).with_context(|| format!("writing {}", path.display()))?;
        }
        Ok(())
    });
    let mut hidden = 0;
    let mut render_err = None;
    for (k, (file, camera_from_pattern)) in frames.iter().enumerate() {
        let frame = match renderer.render_pattern(look, camera_from_pattern, image, k as u64) {
            Ok(f) => f,
            Err(e) => {
                render_err = Some(anyhow!(e).context(format!("rendering {file}")));
                break;
            }
        };
        if frame.truth.dots.iter().any(|d| !d.visible) {
            hidden += 1;
        }
        if tx.send((root.join(file), frame.image)).is_err() {
            break; // the writer stopped: its error is reported below
        }
        progress(k + 1, frames.len());
    }
    drop(tx);
    let written = writer.join().map_err(|_| anyhow!("the PNG writer thread panicked"))?;
    if let Some(e) = render_err {
        return Err(e);
    }
    written?;
    Ok(hidden)
}

/// Writes the data set of scenario `s` into `root`: `images/*.png`,
/// `dataset.toml`, `truth.toml`. `progress(done, total)` is called after
/// each image. Files are written atomically; the TOML files last, so a
/// stopped run leaves no description of images that are not there.
pub fn write_dataset(s: &Scenario, root: &Path, options: &DatasetOptions, progress: &mut dyn FnMut(usize, usize)) -> Result<DatasetSummary> {
    let start = Instant::now();
    let free = options.free_images.unwrap_or(s.free_images);
    let images_dir = root.join("images");
    std::fs::create_dir_all(&images_dir).with_context(|| format!("creating {}", images_dir.display()))?;
    let camera = s.camera_model();
    // Open the GPU first: a missing adapter should fail before the simulation.
    let mut renderer = Renderer::new(&camera).context("opening the renderer")?;
    let t_sim = Instant::now();
    let planned = plan_images(s, free)?;
    let simulate_ms = t_sim.elapsed().as_secs_f64() * 1e3;
    let look = PatternLook::from_scenario(s);
    let total = planned.len();
    let frames: Vec<(String, Isometry3<f64>)> = planned.iter().map(|im| (im.file.clone(), s.camera_from_pattern(&im.fixed_from_mobile))).collect();
    let t_render = Instant::now();
    let hidden = render_images(&mut renderer, &look, &s.image, root, &frames, progress)?;
    let render_ms = t_render.elapsed().as_secs_f64() * 1e3;

    let truth_model = s.true_model();
    let limits = s.true_limits();
    let truth = Truth::new(
        (0..LEGS)
            .map(|i| TruthLeg { a: truth_model.a[i].into(), b: truth_model.b[i].into(), q_min: limits.min[i], q_max: limits.max[i] })
            .collect(),
        planned
            .iter()
            .map(|im| {
                let cp = s.camera_from_pattern(&im.fixed_from_mobile);
                TruthImage { file: im.file.clone(), translation: cp.translation.vector.into(), rotation: cp.rotation.scaled_axis().into(), leg_lengths: im.leg_lengths }
            })
            .collect(),
    );
    truth.write(&root.join("truth.toml")).context("writing truth.toml")?;
    let dataset: Dataset = Dataset {
        root: root.to_path_buf(),
        mechanism: jointfree_scene::Mechanism::GoughStewart,
        configuration: s.camera.configuration,
        camera,
        pattern: look.pattern.clone(),
        images: planned.iter().map(|im| ImageEntry { file: im.file.clone(), legs: im.legs, joints: Some(im.joints) }).collect(),
    };
    dataset.write().context("writing dataset.toml")?;
    Ok(DatasetSummary {
        root: root.to_path_buf(),
        images: total,
        limit_images: 64,
        free_images: free,
        images_with_hidden_dots: hidden,
        adapter: renderer.adapter_name(),
        simulate_ms,
        render_ms,
        total_ms: start.elapsed().as_secs_f64() * 1e3,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn folder_bytes(root: &Path) -> Vec<(String, Vec<u8>)> {
        let mut files = Vec::new();
        let mut stack = vec![root.to_path_buf()];
        while let Some(dir) = stack.pop() {
            for e in std::fs::read_dir(&dir).expect("readable") {
                let p = e.expect("entry").path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    let rel = p.strip_prefix(root).expect("inside").display().to_string();
                    files.push((rel, std::fs::read(&p).expect("read")));
                }
            }
        }
        files.sort();
        files
    }

    #[test]
    fn same_seed_same_folder_and_the_contract_reads_it() {
        let s = Scenario::default_scenario();
        let a = tempfile::tempdir().expect("tempdir");
        let b = tempfile::tempdir().expect("tempdir");
        let opts = DatasetOptions { free_images: Some(2) };
        let sa = write_dataset(&s, a.path(), &opts, &mut |_, _| {}).expect("first set");
        write_dataset(&s, b.path(), &opts, &mut |_, _| {}).expect("second set");
        let (fa, fb) = (folder_bytes(a.path()), folder_bytes(b.path()));
        assert_eq!(fa.len(), 66 + 2, "66 images + dataset.toml + truth.toml");
        for ((na, ba), (nb, bb)) in fa.iter().zip(&fb) {
            assert_eq!(na, nb);
            assert!(ba == bb, "{na} differs between two runs with the same seed");
        }
        assert_eq!(sa.images, 66);
        let d = Dataset::load(a.path()).expect("dataset.toml follows the contract");
        let t = Truth::load(a.path()).expect("truth.toml follows the contract");
        assert_eq!(d.images.iter().filter(|i| i.all_at_limits()).count(), 64);
        assert_eq!(d.images[5].file, "images/limits_05.png");
        assert_eq!(d.images[5].legs[0], LegState::Max);
        assert_eq!(d.images[5].legs[1], LegState::Min);
        // Each limit image's true lengths sit at the true stops, within the
        // stops' repeatability, and the encoders read them plus an offset
        // that is constant across images.
        let lim = s.true_limits();
        let offset0 = d.images[0].joints.expect("joints")[0] - t.images[0].leg_lengths[0];
        for (im, tr) in d.images.iter().zip(&t.images).take(64) {
            for i in 0..LEGS {
                let stop = if im.legs[i] == LegState::Max { lim.max[i] } else { lim.min[i] };
                assert!((tr.leg_lengths[i] - stop).abs() < 8.0 * s.actuators.limit_repeatability + 1e-9, "{} leg {i}", im.file);
            }
            let off = im.joints.expect("joints")[0] - tr.leg_lengths[0];
            assert!((off - offset0).abs() < 10.0 * s.encoders.noise_sigma + 1e-12);
        }
        // The image is the one its truth pose gives.
        let img = GrayImage::load_png(&a.path().join("images/limits_63.png")).expect("png");
        assert_eq!((img.width, img.height), (s.camera.width, s.camera.height));
        let cp = t.images[63].camera_from_pattern();
        let dots = jointfree_render::dot_truth(&s.camera_model(), &s.pattern(), &cp);
        for dt in dots.iter().filter(|d| d.visible) {
            let (x, y) = (dt.centroid_px.x.round() as u32, dt.centroid_px.y.round() as u32);
            let v = img.get(x, y) as f64 / 255.0;
            assert!((v - s.pattern.dot_level).abs() < 0.06, "dot {} centre grey {v}", dt.id);
        }
    }
}
