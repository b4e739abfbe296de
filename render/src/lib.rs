//! Headless wgpu renderer of the camera images of a planar dot pattern (and
//! of the robot that carries it: the hexapod or the Delta), with exact
//! ground truth.
//!
//! # Conventions
//! - Frames: `camera` is OpenCV's (x right, y down, z forward); `pattern`
//!   has its dots in the z = 0 plane. Poses are `Isometry3<f64>` named
//!   `a_from_b`: a frame is rendered for `camera_from_pattern`.
//! - Units: metres; grey levels are fractions of full scale in [0, 1].
//! - Pixels follow OpenCV: (0, 0) is the centre of the top-left pixel and
//!   the image covers [−0.5, w − 0.5] × [−0.5, h − 0.5]. wgpu's fragment
//!   centres sit at +0.5; the shaders subtract it (a test proves there is no
//!   half-pixel shift).
//! - Geometry is f64 on the CPU; f32 only inside the shaders, relative to an
//!   integer reference pixel per dot so that no precision is lost.
//!
//! # What it takes and gives
//! [`Renderer::new`] opens a headless adapter (Mesa's lavapipe here) for
//! one [`Camera`]; [`Renderer::render_pattern`] renders the pattern alone
//! and [`Renderer::render_scene`] the whole robot with depth (legs hide
//! dots), both with the scenario's image effects ([`ImageSpec`]: blur,
//! vignetting, shot and read noise, exposure, saturation, 8/16-bit), each
//! returning a [`RenderedFrame`]: the [`GrayImage`] in memory and its
//! [`FrameTruth`]. [`dot_truth`] computes the same truth on the CPU alone.
//! The feature `bench` adds `bench_fps` and the naive baseline renderer
//! (`NaiveRenderer`) for `jointfree bench` and the criterion benchmark.
//!
//! # Layout
//! `renderer/` (the device set-up, the two draw paths, the read-back),
//! `dot_instances` (each dot's quad and homography, on the CPU), `sensor`
//! (the sensor pipelines' switches and uniform), `clip` (the depth range),
//! `robot/` (its look and solids, `mesh`, `occlusion`), `truth`; the WGSL
//! in `render/shaders/`.
//!
//! # Image formation
//! The pattern is perspective-exact and lens-exact: every sample's pixel is
//! undistorted (OpenCV's k1 k2 p1 p2 k3, Newton) to its ideal ray and
//! intersected with the pattern plane. Anti-aliasing is area coverage:
//! each dot is an instanced quad over its projected footprint; pixels well
//! inside or outside are classified whole, and pixels the edge crosses are
//! split into `SUB` × `SUB` cells, each covered exactly by the local edge
//! line (the error left is the edge's curvature within a cell: measured
//! < 0.06 % of a pixel per pixel at the default 4 × 4). Loop bounds and
//! effect switches are pipeline constants, not uniforms.
//!
//! The sensor (`render/shaders/sensor.wgsl`): vignetting 1 − v·r²/r_corner² about
//! the principal point, exposure, shot noise (Gaussian, variance =
//! signal / full well), saturation at full scale, read noise (σ in 8-bit
//! levels), rounding to 8 or 16 bits. Noise is a hash of (seed, frame,
//! pixel): a frame is reproducible and independent of the others. Where
//! the frame's brightest level cannot fill the well before the read-out
//! (checked on the CPU), each pixel takes one normal for shot and read
//! noise together, their variances added, and one Box-Muller serves two
//! pixels; otherwise each pixel draws its own two normals and saturates
//! between them. Both give the model's distribution.
//!
//! Two paths, because on lavapipe each full-frame texture read costs about
//! 1-2 ms and the shading of the dots almost nothing:
//! - fast (pattern, no blur, dot footprints apart): the plate is a clear
//!   (or, with noise or vignetting, one full-frame pass that reads
//!   nothing), then the dot quads write the final integers over it;
//! - general (blur, touching footprints, or the scene): the float
//!   irradiance is drawn (dots added by blending; the scene's meshes with
//!   depth, the dots depth-tested on the plate so legs hide them, and with
//!   an ideal lens the base and legs left out where the platform provably
//!   hides them), then one
//!   fragment pass (separable blur + sensor) writes packed integers, each
//!   fragment 4 pixels of 8 rows (4 at 16 bits) into as many colour
//!   attachments, which the read-back copies interleaved. Not a compute
//!   pass: lavapipe writes a storage buffer one SIMD lane at a time, but a
//!   fragment's outputs as vectors.
//!
//! Full-frame work handles 4 horizontal pixels at a time (one packed word
//! of the grey image), which shares the blur's reads between neighbours;
//! the outputs' memory is the grey image's.

#[cfg(feature = "bench")]
mod bench;
mod clip;
mod dot_instances;
mod error;
mod renderer;
mod robot;
mod sensor;
mod truth;

/// Frame-rate figures against the naive baseline renderer: for
/// `jointfree bench` and the criterion benchmark only (feature `bench`).
#[cfg(feature = "bench")]
pub use bench::{bench_fps, BenchFigures, BenchOptions, NaiveRenderer};
pub use error::RenderError;
pub use renderer::{RenderOptions, RenderedFrame, Renderer};
pub use robot::{occluded_dots, DeltaLinkage, Linkage, RobotLook};
pub use truth::{dot_truth, DotTruth, FrameTruth};

pub use jointfree_scene::scenario::ImageSpec;
pub use jointfree_scene::{Camera, GrayImage, Pattern};

/// The WGSL sources of render/shaders/, embedded at compile time (and
/// validated by a CPU test, tests/shaders.rs).
pub(crate) mod shaders {
    pub const PATTERN: &str = include_str!("../shaders/pattern.wgsl");
    pub const MESH: &str = include_str!("../shaders/mesh.wgsl");
    pub const EFFECTS: &str = include_str!("../shaders/effects.wgsl");
    /// The naive renderer of the benchmarks.
    #[cfg(feature = "bench")]
    pub const BASELINE: &str = include_str!("../shaders/baseline.wgsl");
    pub const SENSOR: &str = include_str!("../shaders/sensor.wgsl");

    /// A shader that starts with `// requires: sensor.wgsl` is compiled
    /// with the sensor's functions prepended.
    pub fn with_sensor(source: &str) -> String {
        format!("{SENSOR}\n{source}")
    }

    #[cfg(test)]
    mod tests {
        /// Mutation: `MESH` embedding pattern.wgsl (a copied `include_str!`) fails;
        /// it passed while only PATTERN and EFFECTS were compared.
        #[test]
        fn the_embedded_shaders_are_the_files() {
            let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
            let read = |n: &str| std::fs::read_to_string(dir.join(n)).expect("readable");
            assert_eq!(super::PATTERN, read("pattern.wgsl"));
            assert_eq!(super::MESH, read("mesh.wgsl"));
            assert_eq!(super::EFFECTS, read("effects.wgsl"));
            assert_eq!(super::SENSOR, read("sensor.wgsl"));
            #[cfg(feature = "bench")]
            assert_eq!(super::BASELINE, read("baseline.wgsl"));
        }
    }
}

/// How the pattern looks: grey levels as fractions of full scale.
#[derive(Debug, Clone, PartialEq)]
pub struct PatternLook {
    pub pattern: Pattern,
    pub plate_level: f64,
    pub dot_level: f64,
}

impl PatternLook {
    /// The scenario's pattern and its grey levels.
    pub fn from_scenario(s: &jointfree_scene::Scenario) -> Self {
        Self { pattern: s.pattern(), plate_level: s.pattern.plate_level, dot_level: s.pattern.dot_level }
    }

    /// The brightest irradiance the pattern gives a pixel (its coverage
    /// blends the two levels).
    pub(crate) fn peak_level(&self) -> f64 {
        self.plate_level.max(self.dot_level)
    }
}
