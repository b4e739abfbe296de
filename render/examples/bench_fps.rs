//! Prints the renderer's frame rates (and the baseline's, same run) for the
//! default scenario at the servo task's start pose:
//! `cargo run --release -p jointfree-render --example bench_fps`.

use jointfree_render::{bench_fps, BenchOptions, PatternLook, Renderer, RobotLook};
use jointfree_scene::Scenario;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let s = Scenario::default_scenario();
    let mut r = Renderer::new(&s.camera_model())?;
    let (_, start) = s.servo_poses();
    let pose = s.camera_from_pattern(&start);
    let f = bench_fps(&mut r, &PatternLook::from_scenario(&s), &RobotLook::from_scenario(&s), &pose, &BenchOptions::default())?;
    println!("{f:#?}");
    Ok(())
}
