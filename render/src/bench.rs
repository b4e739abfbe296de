//! Frame-rate figures for `jointfree bench` and the criterion benchmark,
//! each with a baseline measured in the same run: the naive renderer that
//! supersamples every pixel of the frame 8 × 8 (baseline.wgsl).

use std::time::Instant;

use jointfree_scene::scenario::ImageSpec;
use nalgebra::{Isometry3, Matrix3};

use crate::{shaders, PatternLook, RenderError, Renderer, RobotLook};

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchOptions {
    /// Frames per figure (after two warm-up frames).
    pub frames: usize,
    /// Frames of the (slow) baseline.
    pub baseline_frames: usize,
    /// Blur and noise of the full-scene figure.
    pub scene_image: ImageSpec,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self {
            frames: 60,
            baseline_frames: 3,
            scene_image: ImageSpec { blur_sigma: 1.0, read_noise: 2.0, full_well: 20000.0, vignetting: 0.2, ..ImageSpec::default() },
        }
    }
}

/// Frames per second, read-back included, and the ratios to the baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchFigures {
    pub adapter: String,
    pub width: u32,
    pub height: u32,
    /// Pattern only, exact anti-aliasing, no blur or noise, 8-bit.
    pub pattern_fps: f64,
    /// Pattern only with the scenario-like noise (read and shot noise).
    pub pattern_noisy_fps: f64,
    /// Base, legs, platform and pattern with depth, blur and noise.
    pub scene_fps: f64,
    /// The naive full-frame 8 × 8 supersampling renderer (every dot tested
    /// per sample), same sensor pass and read-back.
    pub baseline_fps: f64,
    /// The same with a single disc (the reference shader).
    pub baseline_single_disc_fps: f64,
    /// Read-back alone (no drawing): the floor of a frame's cost.
    pub readback_fps: f64,
    /// pattern_fps / baseline_fps.
    pub pattern_speedup: f64,
    /// scene_fps / pattern_fps (the cost of the robot, blur and noise).
    pub scene_to_pattern: f64,
}

/// The naive renderer the benchmarks compare against: one full-screen pass
/// that supersamples every pixel 8 × 8 and tests each sample against every
/// dot (baseline.wgsl), through the same sensor pass and read-back.
#[derive(Debug)]
pub struct NaiveRenderer {
    pipeline: wgpu::RenderPipeline,
    bind: wgpu::BindGroup,
}

impl NaiveRenderer {
    /// The pipeline for `look` seen at `camera_from_pattern` (undistorted),
    /// on `r`'s device; `max_dots` limits the dots tested (1: the
    /// single-disc shader of the reference measurement).
    pub fn new(r: &Renderer, look: &PatternLook, camera_from_pattern: &Isometry3<f64>, max_dots: usize) -> Self {
        let (device, queue) = r.device_queue();
        let c = r.camera();
        // Pixel -> pattern plane homography: inverse of K [r1 r2 t].
        let m = camera_from_pattern.rotation.to_rotation_matrix();
        let m = m.matrix();
        let t = camera_from_pattern.translation.vector;
        let g = c.k() * Matrix3::from_columns(&[m.column(0).into_owned(), m.column(1).into_owned(), t]);
        let gi = g.try_inverse().unwrap_or_else(Matrix3::identity);
        let row = |i: usize| [gi[(i, 0)] as f32, gi[(i, 1)] as f32, gi[(i, 2)] as f32, 0.0f32];
        let mut uniform: Vec<f32> = Vec::new();
        for i in 0..3 {
            uniform.extend(row(i));
        }
        uniform.extend([look.plate_level as f32, look.dot_level as f32, 2.0 / c.width as f32, 2.0 / c.height as f32]);
        let discs: Vec<f32> = look.pattern.dots.iter().take(max_dots.max(1)).flat_map(|d| [d.x as f32, d.y as f32, (d.r * d.r) as f32, 0.0]).collect();
        let ubuf = device.create_buffer(&wgpu::BufferDescriptor { label: Some("baseline"), size: 64, usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false });
        let dbuf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("baseline-discs"),
            size: (discs.len() * 4).max(16) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        queue.write_buffer(&ubuf, 0, bytemuck::cast_slice(&uniform));
        queue.write_buffer(&dbuf, 0, bytemuck::cast_slice(&discs));
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some("baseline.wgsl"), source: wgpu::ShaderSource::Wgsl(shaders::BASELINE.into()) });
        let constants = [("SS", 8.0), ("NDOTS", look.pattern.dots.len().min(max_dots.max(1)) as f64)];
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("baseline"),
            layout: None,
            vertex: wgpu::VertexState { module: &module, entry_point: Some("vs_main"), compilation_options: Default::default(), buffers: &[] },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_main"),
                compilation_options: wgpu::PipelineCompilationOptions { constants: &constants, ..Default::default() },
                targets: &[Some(wgpu::ColorTargetState { format: wgpu::TextureFormat::R32Float, blend: None, write_mask: wgpu::ColorWrites::RED })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("baseline"),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: ubuf.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: dbuf.as_entire_binding() },
            ],
        });
        Self { pipeline, bind }
    }

    /// One frame: the full-screen pass, the sensor, the read-back.
    pub fn frame(&self, r: &mut Renderer, image: &ImageSpec) -> Result<(), RenderError> {
        let mut encoder = r.device_queue().0.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("baseline"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: r.target_view(),
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations { load: wgpu::LoadOp::Clear(wgpu::Color::BLACK), store: wgpu::StoreOp::Store },
                })],
                depth_stencil_attachment: None,
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &self.bind, &[]);
            pass.draw(0..3, 0..1);
        }
        r.finish_frame(encoder, image, 0).map(|_| ())
    }
}

fn fps(frames: usize, mut f: impl FnMut(u64) -> Result<(), RenderError>) -> Result<f64, RenderError> {
    for k in 0..2 {
        f(k)?;
    }
    let start = Instant::now();
    for k in 0..frames.max(1) {
        f(k as u64 + 2)?;
    }
    Ok(frames.max(1) as f64 / start.elapsed().as_secs_f64())
}

/// Measures the renderer at `camera_from_pattern` on `renderer`'s camera:
/// pattern only (exact anti-aliasing, read-back), pattern with noise, the
/// full scene with blur and noise, read-back alone, and the naive
/// full-frame 8 × 8 supersampling baseline, all in this one run.
pub fn bench_fps(
    renderer: &mut Renderer,
    look: &PatternLook,
    robot: &RobotLook,
    camera_from_pattern: &Isometry3<f64>,
    options: &BenchOptions,
) -> Result<BenchFigures, RenderError> {
    let clean = ImageSpec { read_noise: 0.0, full_well: 0.0, blur_sigma: 0.0, vignetting: 0.0, ..ImageSpec::default() };
    let noisy = ImageSpec { read_noise: 2.0, full_well: 20000.0, ..clean.clone() };
    let n = options.frames;
    let pattern_fps = fps(n, |k| renderer.render_pattern(look, camera_from_pattern, &clean, k).map(|_| ()))?;
    let pattern_noisy_fps = fps(n, |k| renderer.render_pattern(look, camera_from_pattern, &noisy, k).map(|_| ()))?;
    let scene_fps = fps(n, |k| renderer.render_scene(look, robot, camera_from_pattern, &options.scene_image, k).map(|_| ()))?;
    let readback_fps = fps(n, |_| {
        let encoder = renderer.device_queue().0.create_command_encoder(&Default::default());
        renderer.finish_frame(encoder, &clean, 0).map(|_| ())
    })?;
    let baseline = NaiveRenderer::new(renderer, look, camera_from_pattern, usize::MAX);
    let baseline_fps = fps(options.baseline_frames, |_| baseline.frame(renderer, &clean))?;
    let single = NaiveRenderer::new(renderer, look, camera_from_pattern, 1);
    let baseline_single_disc_fps = fps(options.baseline_frames, |_| single.frame(renderer, &clean))?;
    let c = renderer.camera();
    Ok(BenchFigures {
        adapter: renderer.adapter_name(),
        width: c.width,
        height: c.height,
        pattern_fps,
        pattern_noisy_fps,
        scene_fps,
        baseline_fps,
        baseline_single_disc_fps,
        readback_fps,
        pattern_speedup: pattern_fps / baseline_fps,
        scene_to_pattern: scene_fps / pattern_fps,
    })
}
