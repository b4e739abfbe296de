//! Frames per second at 1280x1024 grey with read-back: the pattern alone
//! (exact anti-aliasing), the full scene with blur and noise, and the
//! naive full-frame 8x8 supersampling renderer as the baseline, all in one
//! run so that the ratios survive a noisy machine.

use criterion::{criterion_group, criterion_main, Criterion};
use jointfree_render::{NaiveRenderer, PatternLook, Renderer, RobotLook};
use jointfree_scene::scenario::ImageSpec;
use jointfree_scene::Scenario;

fn render(c: &mut Criterion) {
    let s = Scenario::default_scenario();
    let mut r = Renderer::new(&s.camera_model()).unwrap_or_else(|e| panic!("the benchmark needs a wgpu adapter: {e}"));
    eprintln!("adapter: {}", r.adapter_name());
    let look = PatternLook::from_scenario(&s);
    let robot = RobotLook::from_scenario(&s);
    let (_, start) = s.servo_poses();
    let pose = s.camera_from_pattern(&start);
    let clean = ImageSpec { read_noise: 0.0, ..ImageSpec::default() };
    let noisy = s.image.clone();
    let scene_fx = ImageSpec { blur_sigma: 1.0, read_noise: 2.0, full_well: 20000.0, vignetting: 0.2, ..ImageSpec::default() };

    let mut g = c.benchmark_group("render_1280x1024_readback");
    g.sample_size(20);
    g.bench_function("pattern_exact_aa", |b| {
        let mut k = 0;
        b.iter(|| {
            k += 1;
            r.render_pattern(&look, &pose, &clean, k).expect("render")
        })
    });
    g.bench_function("pattern_scenario_noise", |b| {
        let mut k = 0;
        b.iter(|| {
            k += 1;
            r.render_pattern(&look, &pose, &noisy, k).expect("render")
        })
    });
    g.bench_function("scene_blur_noise", |b| {
        let mut k = 0;
        b.iter(|| {
            k += 1;
            r.render_scene(&look, &robot, &pose, &scene_fx, k).expect("render")
        })
    });
    g.sample_size(10);
    let naive = NaiveRenderer::new(&r, &look, &pose, 1);
    g.bench_function("baseline_full_frame_8x8_single_disc", |b| b.iter(|| naive.frame(&mut r, &clean).expect("render")));
    g.finish();
}

criterion_group!(benches, render);
criterion_main!(benches);
