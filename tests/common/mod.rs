//! What several end-to-end tests share: the bounds on foreign-b's figures
//! (`shared/data/foreign-b`, another program's folder). The folder is one
//! noise draw of its image formation, so each figure's bound is that
//! formation's spread: its mean and sd over the folder redrawn from its
//! truth with fresh noise (tests/foreign_b.rs
//! `foreign_b_redrawn_from_its_truth_is_calibrated_as_its_formation_allows`,
//! `JOINTFREE_SEED=0..7`: 160 folders). Read by tests/foreign_b.rs,
//! tests/detect_cli.rs, tests/faults_files.rs and vision/tests/foreign_b.rs.
// Each test crate reads the figures it checks, not all of them.
#![allow(dead_code)]

pub mod foreign_b {
    /// A figure's mean and sd over foreign-b's formation redrawn from its
    /// truth with fresh noise: the folder itself is one such draw.
    #[derive(Debug, Clone, Copy)]
    pub struct Spread {
        pub mean: f64,
        pub sd: f64,
    }
    /// foreign-b's image formation, found from its pixels
    /// (vision/tests/blur_efficiency.rs): plate and dot levels, the white
    /// noise's σ, grey levels of 8 bits; σ of the Gaussian on the pixel
    /// grid, px; point samples a pixel, per side.
    pub const PLATE_LEVEL: f64 = 30.6;
    pub const DOT_LEVEL: f64 = 229.5;
    pub const NOISE_SIGMA: f64 = 1.53;
    pub const BLUR_SIGMA: f64 = 0.6;
    pub const SAMPLES: usize = 6;

    /// foreign-b's image `k` redrawn from its true pose with noise draw
    /// `draw` and `samples` x `samples` point samples a pixel (its own
    /// [`SAMPLES`], or many for the exact area): the same image for the
    /// same (k, draw) in every test that redraws the folder.
    pub fn redrawn_image(ds: &jointfree_scene::dataset::Dataset, camera_from_pattern: &nalgebra::Isometry3<f64>, k: usize, draw: u64, samples: usize) -> jointfree_scene::GrayImage {
        let model = noise_free(ds, camera_from_pattern, samples);
        let mut g = jointfree_vision::synthetic::Gaussian::new(draw * 10_000 + k as u64 + 11);
        let mut img = jointfree_scene::GrayImage::new(ds.camera.width, ds.camera.height, 255);
        // (Off the model's pixels its coverage is 0, as the dense model's was there.)
        let mut covered = model.iter().peekable();
        for (i, p) in img.data.iter_mut().enumerate() {
            let c = covered.next_if(|&&(j, _)| j as usize == i).map_or(0.0, |&(_, c)| c);
            *p = (PLATE_LEVEL + (DOT_LEVEL - PLATE_LEVEL) * c + NOISE_SIGMA * g.sample()).round().clamp(0.0, 255.0) as u16;
        }
        img
    }

    /// The noise-free coverage of foreign-b's pattern at a pose with
    /// `samples` x `samples` point samples a pixel: (pixel index, coverage)
    /// where it is not 0, in pixel order. Kept for the test binary's run:
    /// its tests redraw each pose many times (20 folders in
    /// tests/foreign_b.rs), and the model, dozens of back-projections an
    /// edge pixel and a blur of the whole frame, was most of their time;
    /// the pixels a dot reaches are a few per cent of the frame.
    fn noise_free(ds: &jointfree_scene::dataset::Dataset, camera_from_pattern: &nalgebra::Isometry3<f64>, samples: usize) -> std::sync::Arc<Vec<(u32, f64)>> {
        type Models = std::collections::HashMap<(usize, Vec<u64>), std::sync::Arc<Vec<(u32, f64)>>>;
        static MODELS: std::sync::OnceLock<std::sync::Mutex<Models>> = std::sync::OnceLock::new();
        // Keyed by the bits of the pose and the camera (the pattern is
        // foreign-b's: no other folder is redrawn).
        let (t, q, c) = (camera_from_pattern.translation.vector, camera_from_pattern.rotation.coords, &ds.camera);
        let values = [t.x, t.y, t.z, q.x, q.y, q.z, q.w, c.fx, c.fy, c.cx, c.cy].into_iter().chain(c.distortion);
        let key = (samples, values.map(f64::to_bits).chain([c.width as u64, c.height as u64]).collect());
        let models = MODELS.get_or_init(Default::default);
        if let Some(m) = models.lock().expect("no test panicked holding it").get(&key) {
            return m.clone();
        }
        let dense = jointfree_vision::synthetic::point_sampled(&ds.camera, &ds.pattern, camera_from_pattern, samples, BLUR_SIGMA);
        let sparse: Vec<(u32, f64)> = dense.iter().enumerate().filter(|(_, &c)| c != 0.0).map(|(i, &c)| (i as u32, c)).collect();
        let m = std::sync::Arc::new(sparse);
        models.lock().expect("no test panicked holding it").insert(key, m.clone());
        m
    }

    impl Spread {
        /// The bound on one draw, the folder's included: mean + 4 sd.
        pub fn bound(&self) -> f64 {
            self.mean + 4.0 * self.sd
        }
    }
    /// Pose error RMS over the 68 images, m and rad.
    pub const POSE_T: Spread = Spread { mean: 0.00935e-3, sd: 0.00054e-3 };
    pub const POSE_R: Spread = Spread { mean: 0.17178e-3, sd: 0.00835e-3 };
    /// Joint-free (eq. 30) A_i and B_i errors, RMS and largest, m.
    pub const A_RMS: Spread = Spread { mean: 0.18859e-3, sd: 0.02655e-3 };
    pub const A_MAX: Spread = Spread { mean: 0.30266e-3, sd: 0.04864e-3 };
    pub const B_RMS: Spread = Spread { mean: 0.03977e-3, sd: 0.00378e-3 };
    pub const B_MAX: Spread = Spread { mean: 0.07094e-3, sd: 0.01111e-3 };
    /// With the joint readings (eq. 29): A_i and B_i RMS, m.
    pub const JOINTS_A: Spread = Spread { mean: 0.10935e-3, sd: 0.03174e-3 };
    pub const JOINTS_B: Spread = Spread { mean: 0.02126e-3, sd: 0.00220e-3 };
    /// The two methods' largest difference of a point, m, and in combined σ.
    pub const DISAGREEMENT: Spread = Spread { mean: 0.29814e-3, sd: 0.03615e-3 };
    /// Pose error / the bound of the formation with the exact pixel area
    /// (vision/tests/blur_efficiency.rs), over the 68 poses: from
    /// `print_foreign_b_ratio_spread`, 80 redrawn folders (1.822-2.080).
    pub const BOUND_RATIO: Spread = Spread { mean: 1.9639, sd: 0.0504 };
    /// `jointfree camera`'s |cx error| (px) from foreign-b's guess (5 %
    /// off, no distortion, k3 held), over 32 folders redrawn with its 6 x 6
    /// samples (tests/camera_rendered.rs
    /// `foreign_b_camera_redrawn_from_its_truth_holds_its_sigma_with_the_exact_pixel_area`'s
    /// log, `JOINTFREE_SEED=0..3`: draws 0-31): every draw's error is
    /// negative (−0.117 to −0.283 px), the sampling's bias.
    pub const CX_6X6: Spread = Spread { mean: 0.1948, sd: 0.0467 };
    pub const Z_MAX: Spread = Spread { mean: 1.6603, sd: 0.18564 };
}
