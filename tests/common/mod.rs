//! What several end-to-end tests share: foreign-b's reference figures
//! (`shared/data/foreign-b`, another program's folder). It is fixed data
//! and vision and calibration are deterministic, so its figures do not
//! spread over runs: each bound is the figure times [`foreign_b::MARGIN`],
//! for floating-point differences between machines. Read by
//! tests/foreign_b.rs, tests/detect_cli.rs and tests/faults_files.rs, so
//! that the three hold the same figures.
// Each test crate reads the figures it checks, not all of them.
#![allow(dead_code)]

pub mod foreign_b {
    /// The bound over a figure: 2 %.
    pub const MARGIN: f64 = 1.02;
    /// Pose error RMS over the 68 images, m and rad.
    pub const POSE_T: f64 = 0.00937e-3;
    pub const POSE_R: f64 = 0.1777e-3;
    /// Joint-free (eq. 30) A_i and B_i errors, RMS and largest, m.
    pub const A_RMS: f64 = 0.2144e-3;
    pub const A_MAX: f64 = 0.3228e-3;
    pub const B_RMS: f64 = 0.0380e-3;
    pub const B_MAX: f64 = 0.0615e-3;
    /// With the joint readings (eq. 29): A_i and B_i RMS, m.
    pub const JOINTS_A: f64 = 0.1154e-3;
    pub const JOINTS_B: f64 = 0.0208e-3;
}
