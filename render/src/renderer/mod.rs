//! The renderer: one wgpu device with its pipelines and buffers, created
//! once per camera ([`setup`]), and the two ways it draws a frame: the
//! pattern alone ([`Renderer::render_pattern`]) and the whole scene with
//! depth ([`Renderer::render_scene`]), each through the sensor and the
//! read-back ([`readback`]).

mod readback;
mod setup;

use std::collections::HashMap;

use jointfree_scene::scenario::ImageSpec;
use jointfree_scene::{Camera, GrayImage};
use nalgebra::Isometry3;

pub(crate) use readback::packed_width;
use readback::{Packed, RowTargets};

use crate::dot_instances::{dot_instances, footprints_overlap, DotGpu, FrameGpu};
use crate::robot::{occluded_by, scene_mesh, solids, MeshVertex};
use crate::sensor::{blur_weights, plate_value, SensorGpu, SensorKey};
use crate::truth::{dot_truth, FrameTruth};
use crate::{PatternLook, RenderError, RobotLook};

/// Tuning of the renderer; the defaults meet the accuracy contract.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Cells per side of the supersampling of edge pixels.
    pub sub_cells: u32,
    /// Newton iterations of the lens undistortion (distorted cameras).
    pub newton_iterations: u32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { sub_cells: 4, newton_iterations: 6 }
    }
}

/// A rendered image and its ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedFrame {
    pub image: GrayImage,
    pub truth: FrameTruth,
}

/// The renderer: a wgpu device with its pipelines and buffers, created once
/// for one camera (image size, intrinsics, distortion).
#[derive(Debug)]
pub struct Renderer {
    camera: Camera,
    options: RenderOptions,
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    blend: bool,
    pattern_module: wgpu::ShaderModule,
    fx_module: wgpu::ShaderModule,
    dot_pl: wgpu::PipelineLayout,
    fx_pl: wgpu::PipelineLayout,
    dot_layout: wgpu::BindGroupLayout,
    /// Dots added onto a float target (general path), and with depth (scene).
    dot_pipeline: wgpu::RenderPipeline,
    dot_depth_pipeline: wgpu::RenderPipeline,
    mesh_pipeline: wgpu::RenderPipeline,
    /// Leave out of the scene mesh what the platform wholly hides (off
    /// only to test that this changes no pixel).
    cull_hidden: bool,
    /// Pipelines that depend on the sensor's switches, made on first use.
    keyed: HashMap<(SensorKey, &'static str), wgpu::RenderPipeline>,
    /// Effect pipelines (blur + sensor), made on first use.
    post_pl: wgpu::PipelineLayout,
    post_pipelines: HashMap<SensorKey, wgpu::RenderPipeline>,
    post_bind: wgpu::BindGroup,
    /// What the effects write: rows of 8-bit and of 16-bit output.
    rows8: RowTargets,
    rows16: RowTargets,
    frame_buf: wgpu::Buffer,
    sensor_buf: wgpu::Buffer,
    sensor_bind: wgpu::BindGroup,
    weights_buf: wgpu::Buffer,
    dots_buf: wgpu::Buffer,
    dots_capacity: usize,
    dot_bind: wgpu::BindGroup,
    mesh_buf: wgpu::Buffer,
    mesh_capacity: usize,
    target_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    fx_bind: wgpu::BindGroup,
    out8: wgpu::Texture,
    out16: wgpu::Texture,
    read_buf: wgpu::Buffer,
}

/// Checks what a frame is rendered from; errors name the key.
fn validate_frame(look: &PatternLook, pose: &Isometry3<f64>, image: &ImageSpec) -> Result<(), RenderError> {
    look.pattern.validate().map_err(|e| RenderError::of_value("pattern.", e))?;
    for (key, v) in [("plate_level", look.plate_level), ("dot_level", look.dot_level)] {
        if !(0.0..=1.0).contains(&v) {
            return Err(RenderError::invalid(key, format!("must be in [0, 1], got {v}")));
        }
    }
    let finite = pose.translation.vector.iter().chain(pose.rotation.coords.iter()).all(|v| v.is_finite());
    if !finite {
        return Err(RenderError::invalid("camera_from_pattern", "must be finite"));
    }
    image.validate().map_err(|e| RenderError::of_value("image.", e))
}

impl Renderer {
    /// The adapter's name and backend, e.g. "llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan)".
    pub fn adapter_name(&self) -> String {
        format!("{} ({:?})", self.info.name, self.info.backend)
    }

    /// Whether the adapter is a CPU (software) one such as lavapipe.
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    pub fn options(&self) -> RenderOptions {
        self.options
    }

    /// Whether the dots are added by blending (else written whole).
    pub fn blends(&self) -> bool {
        self.blend
    }

    /// The pattern only (the loop's fast path), with the scenario's image
    /// effects seeded from `image.seed` and `frame_index`. Without blur
    /// this is one plate pass (or a clear) and the dot quads straight into
    /// the integer output; with blur, the float irradiance goes through the
    /// full-frame effect passes.
    pub fn render_pattern(
        &mut self,
        look: &PatternLook,
        camera_from_pattern: &Isometry3<f64>,
        image: &ImageSpec,
        frame_index: u64,
    ) -> Result<RenderedFrame, RenderError> {
        validate_frame(look, camera_from_pattern, image)?;
        let instances = self.upload_dots(look, camera_from_pattern);
        let key = SensorKey::of(image, look.peak_level());
        self.upload_sensor(image, key, look.plate_level, frame_index);
        let mut encoder = self.device.create_command_encoder(&Default::default());
        let direct = key.radius == 0 && !footprints_overlap(&instances);
        let mut src = Packed::Texture;
        if direct {
            let out_view = self.out(key).create_view(&Default::default());
            let noisy = key.shot || key.read || key.vignette;
            let plate = self.keyed_pipeline(false, "plate", key, key.format());
            let dots = self.keyed_pipeline(true, "fs_direct", key, key.format());
            // Without noise or vignetting the plate is one value: a clear;
            // otherwise the plate pass writes every texel.
            let clear = (!noisy).then(|| plate_value(look.plate_level, image, key.max_value()) as f64);
            let mut pass = begin(&mut encoder, &[&out_view], clear, None);
            pass.set_bind_group(1, &self.sensor_bind, &[]);
            if noisy {
                pass.set_pipeline(&plate);
                pass.set_bind_group(0, &self.fx_bind, &[]);
                pass.draw(0..3, 0..1);
            }
            if !instances.is_empty() {
                pass.set_pipeline(&dots);
                pass.set_bind_group(0, &self.dot_bind, &[]);
                pass.draw(0..4, 0..instances.len() as u32);
            }
        } else {
            let mut pass = begin(&mut encoder, &[&self.target_view], Some(look.plate_level), None);
            if !instances.is_empty() {
                pass.set_pipeline(&self.dot_pipeline);
                pass.set_bind_group(0, &self.dot_bind, &[]);
                pass.set_bind_group(1, &self.sensor_bind, &[]);
                pass.draw(0..4, 0..instances.len() as u32);
            }
            drop(pass);
            src = self.effects(&mut encoder, image, key);
        }
        // A uniform plate (a clear) with the dots drawn over it: only the
        // dots' quads need reading back.
        let sparse = direct && !(key.shot || key.read || key.vignette);
        let img = if sparse {
            let fill = plate_value(look.plate_level, image, key.max_value()) as u16;
            self.read_back_quads(encoder, key, &instances, fill)?
        } else {
            self.read_back(encoder, key, src)?
        };
        let truth = FrameTruth { camera_from_pattern: *camera_from_pattern, dots: dot_truth(&self.camera, &look.pattern, camera_from_pattern) };
        Ok(RenderedFrame { image: img, truth })
    }

    /// Base, legs (a Delta's arms and forearms), platform and pattern plate
    /// with depth: legs hide dots, and the truth marks the hidden ones not
    /// visible. A pose the robot cannot take is an error
    /// ([`RenderError::Unreachable`] for a Delta's arm).
    pub fn render_scene(
        &mut self,
        look: &PatternLook,
        robot: &RobotLook,
        camera_from_pattern: &Isometry3<f64>,
        image: &ImageSpec,
        frame_index: u64,
    ) -> Result<RenderedFrame, RenderError> {
        validate_frame(look, camera_from_pattern, image)?;
        robot.validate()?;
        // One set of solids for the drawing and the truth's occlusion test.
        let solids = solids(robot, camera_from_pattern)?;
        let instances = self.upload_dots(look, camera_from_pattern);
        let key = SensorKey::of(image, look.peak_level().max(robot.peak_level()));
        self.upload_sensor(image, key, look.plate_level, frame_index);
        let mesh = scene_mesh(&self.camera, look, robot, &solids, camera_from_pattern, self.cull_hidden);
        if mesh.len() > self.mesh_capacity {
            self.mesh_capacity = mesh.len().next_power_of_two();
            self.mesh_buf = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("mesh"),
                size: (self.mesh_capacity * std::mem::size_of::<MeshVertex>()) as u64,
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
        }
        if !mesh.is_empty() {
            self.queue.write_buffer(&self.mesh_buf, 0, bytemuck::cast_slice(&mesh));
        }
        let mut encoder = self.device.create_command_encoder(&Default::default());
        {
            let mut pass = begin(&mut encoder, &[&self.target_view], Some(robot.background_level), Some(&self.depth_view));
            if !mesh.is_empty() {
                pass.set_pipeline(&self.mesh_pipeline);
                pass.set_vertex_buffer(0, self.mesh_buf.slice(..));
                pass.draw(0..mesh.len() as u32, 0..1);
            }
            if !instances.is_empty() {
                pass.set_pipeline(&self.dot_depth_pipeline);
                pass.set_bind_group(0, &self.dot_bind, &[]);
                pass.set_bind_group(1, &self.sensor_bind, &[]);
                pass.draw(0..4, 0..instances.len() as u32);
            }
        }
        let src = self.effects(&mut encoder, image, key);
        let img = self.read_back(encoder, key, src)?;
        let mut dots = dot_truth(&self.camera, &look.pattern, camera_from_pattern);
        let hidden = occluded_by(&look.pattern, &solids, camera_from_pattern);
        for (d, h) in dots.iter_mut().zip(hidden) {
            d.visible &= !h;
        }
        Ok(RenderedFrame { image: img, truth: FrameTruth { camera_from_pattern: *camera_from_pattern, dots } })
    }

    fn upload_sensor(&self, image: &ImageSpec, key: SensorKey, plate: f64, frame_index: u64) {
        let s = SensorGpu::new(&self.camera, image, key, plate, frame_index);
        self.queue.write_buffer(&self.sensor_buf, 0, bytemuck::bytes_of(&s));
    }

    /// Blur (if any) and the sensor over the float irradiance, into the
    /// packed row targets (one fragment pass).
    fn effects(&mut self, encoder: &mut wgpu::CommandEncoder, image: &ImageSpec, key: SensorKey) -> Packed {
        if key.radius > 0 {
            let weights = blur_weights(image.blur_sigma);
            self.queue.write_buffer(&self.weights_buf, 0, bytemuck::cast_slice(&weights));
        }
        let pipeline = self.post_pipeline(key);
        let views: Vec<&wgpu::TextureView> = self.rows(key).views.iter().collect();
        // The triangle covers every texel: nothing to clear.
        let mut pass = begin(encoder, &views, None, None);
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &self.post_bind, &[]);
        pass.set_bind_group(1, &self.sensor_bind, &[]);
        pass.draw(0..3, 0..1);
        Packed::Rows
    }

    fn post_pipeline(&mut self, key: SensorKey) -> wgpu::RenderPipeline {
        if let Some(p) = self.post_pipelines.get(&key) {
            return p.clone();
        }
        let mut constants = key.constants();
        constants.push(("RADIUS", key.radius as f64));
        let options = || wgpu::PipelineCompilationOptions { constants: &constants, ..Default::default() };
        let (entry, rows) = (self.rows(key).entry, self.rows(key).rows);
        let targets = vec![Some(wgpu::ColorTargetState { format: key.format(), blend: None, write_mask: wgpu::ColorWrites::ALL }); rows as usize];
        let p = self.device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some(entry),
            layout: Some(&self.post_pl),
            vertex: wgpu::VertexState { module: &self.fx_module, entry_point: Some("vs_main"), compilation_options: options(), buffers: &[] },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState { module: &self.fx_module, entry_point: Some(entry), compilation_options: options(), targets: &targets }),
            multiview_mask: None,
            cache: None,
        });
        self.post_pipelines.insert(key, p.clone());
        p
    }

    /// The frame's uniform and the instances of the dots the camera sees,
    /// uploaded (the buffer grows when needed); returns the instances.
    fn upload_dots(&mut self, look: &PatternLook, camera_from_pattern: &Isometry3<f64>) -> Vec<DotGpu> {
        let instances = dot_instances(&self.camera, look, camera_from_pattern);
        let frame = FrameGpu::new(&self.camera, look);
        self.queue.write_buffer(&self.frame_buf, 0, bytemuck::bytes_of(&frame));
        if instances.len() > self.dots_capacity {
            self.dots_capacity = instances.len().next_power_of_two();
            self.dots_buf = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("dots"),
                size: (self.dots_capacity * std::mem::size_of::<DotGpu>()) as u64,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            self.dot_bind = Self::make_dot_bind(&self.device, &self.dot_layout, &self.frame_buf, &self.dots_buf);
        }
        if !instances.is_empty() {
            self.queue.write_buffer(&self.dots_buf, 0, bytemuck::cast_slice(&instances));
        }
        instances
    }

    #[cfg(feature = "bench")]
    pub(crate) fn device_queue(&self) -> (&wgpu::Device, &wgpu::Queue) {
        (&self.device, &self.queue)
    }

    #[cfg(feature = "bench")]
    pub(crate) fn target_view(&self) -> &wgpu::TextureView {
        &self.target_view
    }

    /// The float irradiance through the effects and read-back, for the
    /// benchmark's baseline (which draws the irradiance itself).
    #[cfg(feature = "bench")]
    pub(crate) fn finish_frame(&mut self, mut encoder: wgpu::CommandEncoder, image: &ImageSpec, frame_index: u64) -> Result<GrayImage, RenderError> {
        // The baseline's levels are fractions of full scale.
        let key = SensorKey::of(image, 1.0);
        self.upload_sensor(image, key, 0.0, frame_index);
        let src = self.effects(&mut encoder, image, key);
        self.read_back(encoder, key, src)
    }
}

/// A render pass over colour targets `views`, each cleared to `clear` (None:
/// kept, for a pass that overwrites every texel: on lavapipe a 1280x1024
/// clear costs about 0.5 ms), and optionally a depth buffer cleared to the
/// far plane.
fn begin<'a>(encoder: &'a mut wgpu::CommandEncoder, views: &[&wgpu::TextureView], clear: Option<f64>, depth: Option<&'a wgpu::TextureView>) -> wgpu::RenderPass<'a> {
    let attachments: Vec<Option<wgpu::RenderPassColorAttachment>> = views
        .iter()
        .map(|view| {
            Some(wgpu::RenderPassColorAttachment {
                view,
                depth_slice: None,
                resolve_target: None,
                // Every channel: packed targets hold 4 pixels a texel.
                ops: wgpu::Operations { load: clear.map_or(wgpu::LoadOp::Load, |c| wgpu::LoadOp::Clear(wgpu::Color { r: c, g: c, b: c, a: c })), store: wgpu::StoreOp::Store },
            })
        })
        .collect();
    encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
        label: None,
        color_attachments: &attachments,
        depth_stencil_attachment: depth.map(|view| wgpu::RenderPassDepthStencilAttachment {
            view,
            depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(1.0), store: wgpu::StoreOp::Discard }),
            stencil_ops: None,
        }),
        timestamp_writes: None,
        occlusion_query_set: None,
        multiview_mask: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Leaving out what the platform hides changes no pixel, at poses where
    /// it leaves out the base and legs and at poses where it cannot.
    /// Mutation: `Occluder::hides` with `any` for `all` (a leg culled once one
    /// of its vertices is behind the platform) changes 133274 pixels at pose
    /// 1: fails.
    #[test]
    fn culling_hidden_parts_changes_no_pixel() {
        let s = jointfree_scene::Scenario::default_scenario();
        let mut r = Renderer::new(&s.camera_model()).unwrap_or_else(|e| panic!("no GPU adapter (lavapipe in CI): {e}"));
        let (look, robot) = (PatternLook::from_scenario(&s), RobotLook::from_scenario(&s));
        let (goal, start) = s.servo_poses();
        let tilt = |v: [f64; 6]| s.home_pose() * Isometry3::new(nalgebra::Vector3::new(v[0], v[1], v[2]), nalgebra::Vector3::new(v[3], v[4], v[5]));
        let poses = [s.home_pose(), start, goal, tilt([0.03, -0.02, 0.02, 0.25, -0.2, 0.4]), tilt([-0.05, 0.04, -0.03, -0.35, 0.3, -0.8]), tilt([0.0, 0.0, -0.05, 0.5, 0.0, 0.0])];
        let spec = ImageSpec { bit_depth: 16, blur_sigma: 1.0, read_noise: 2.0, full_well: 20000.0, vignetting: 0.2, ..ImageSpec::default() };
        let mut culled_any = false;
        for (k, base_from_platform) in poses.iter().enumerate() {
            let pose = s.camera_from_pattern(base_from_platform);
            let parts = solids(&robot, &pose).expect("a hexapod takes every pose");
            let full = scene_mesh(&r.camera, &look, &robot, &parts, &pose, false).len();
            let culled = scene_mesh(&r.camera, &look, &robot, &parts, &pose, true).len();
            culled_any |= culled < full;
            r.cull_hidden = true;
            let a = r.render_scene(&look, &robot, &pose, &spec, 3).expect("renders").image;
            r.cull_hidden = false;
            let b = r.render_scene(&look, &robot, &pose, &spec, 3).expect("renders").image;
            let differ = a.data.iter().zip(&b.data).filter(|(x, y)| x != y).count();
            println!("pose {k}: {} of {} mesh vertices drawn, {differ} pixels differ", culled, full);
            assert_eq!(differ, 0, "pose {k}: culling changed {differ} pixels");
        }
        assert!(culled_any, "no pose culled anything: the test shows nothing");
    }
}
