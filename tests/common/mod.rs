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
    pub const Z_MAX: Spread = Spread { mean: 1.6603, sd: 0.18564 };
}
