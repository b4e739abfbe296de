//! The wgpu side: device, pipelines and buffers, created once per camera.

use std::collections::HashMap;

use jointfree_scene::scenario::ImageSpec;
use jointfree_scene::{Camera, GrayImage};
use nalgebra::{Isometry3, Matrix3, Point2, Point3, Vector2};

use crate::robot::{scene_mesh, MeshVertex};
use crate::truth::{dot_truth, printed_face_seen, rim_point, FrameTruth, RIM_SAMPLES};
use crate::{shaders, PatternLook, RenderError, RobotLook};

const TARGET_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Float;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Depth range of the scene, metres (z_ndc = A − B / Z).
pub(crate) const NEAR: f64 = 0.05;
pub(crate) const FAR: f64 = 50.0;
/// How far in front of the plate's depth a dot is drawn (NDC depth units:
/// about 0.6 mm at 1 m), so it beats the plate but not a leg.
const DOT_DEPTH_BIAS: f32 = 3e-5;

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

/// The sensor switches and output depth a pipeline is specialised for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) struct SensorKey {
    sixteen: bool,
    shot: bool,
    read: bool,
    vignette: bool,
    /// One Box-Muller for two pixels (sensor.wgsl's PAIRED).
    paired: bool,
    radius: u32,
}

/// The largest unit normal sensor.wgsl draws: sqrt(−2 ln u) for its
/// smallest 16-bit uniform, u = 2^−17 (4.8535), rounded up.
const MAX_NORMAL: f64 = 4.86;

impl SensorKey {
    /// `peak`: the frame's brightest irradiance before the sensor (fraction
    /// of full scale; the blur averages and vignetting darkens, so no pixel
    /// exceeds it after exposure times `peak`).
    fn of(image: &ImageSpec, peak: f64) -> Self {
        let shot = image.full_well > 0.0;
        let read = image.read_noise > 0.0;
        // With both noises, the read noise may join the shot noise in one
        // normal only where the well never fills before the read-out: the
        // brightest pixel stays below full scale by more than its largest
        // shot-noise draw.
        let bright = image.exposure * peak;
        let no_clip = !(shot && read) || bright + MAX_NORMAL * (bright / image.full_well).sqrt() < 1.0;
        Self {
            sixteen: image.bit_depth == 16,
            shot,
            read,
            vignette: image.vignetting > 0.0,
            paired: (shot || read) && no_clip,
            radius: blur_radius(image.blur_sigma),
        }
    }

    /// sensor.wgsl's switches, as pipeline constants.
    fn constants(&self) -> Vec<(&'static str, f64)> {
        let flag = |b: bool| if b { 1.0 } else { 0.0 };
        vec![("SHOT", flag(self.shot)), ("READ", flag(self.read)), ("VIGNETTE", flag(self.vignette)), ("PAIRED", flag(self.paired))]
    }

    fn format(&self) -> wgpu::TextureFormat {
        if self.sixteen {
            wgpu::TextureFormat::Rgba16Uint
        } else {
            wgpu::TextureFormat::Rgba8Uint
        }
    }

    fn max_value(&self) -> u16 {
        if self.sixteen {
            65535
        } else {
            255
        }
    }
}

/// Half-width of the blur kernel: 3 σ (the weights are renormalised).
fn blur_radius(sigma: f64) -> u32 {
    if sigma > 0.0 {
        (3.0 * sigma).ceil().max(1.0) as u32
    } else {
        0
    }
}

/// Per-dot instance data, as `DotGpu` in pattern.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct DotGpu {
    h: [[f32; 4]; 3],
    bbox: [f32; 4],
    refs: [f32; 4],
    nref: [f32; 4],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct FrameGpu {
    ndc_scale: [f32; 2],
    inv_f: [f32; 2],
    dist: [f32; 4],
    dist2: [f32; 4],
    misc: [f32; 4],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct SensorGpu {
    size_keys: [u32; 4],
    center: [f32; 2],
    inv_corner2: f32,
    vignetting: f32,
    exposure: f32,
    inv_full_well: f32,
    read_sigma: f32,
    max_value: f32,
    plate: f32,
    pad: [f32; 3],
}
/// Where a frame's packed integers are before the read-back: the output
/// texture (the pattern's direct path) or the effects' row targets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Packed {
    Texture,
    Rows,
}

/// The effects pass's colour attachments: attachment k holds rows
/// k, k + rows, k + 2 rows ... of the packed output (post8 / post4 in
/// effects.wgsl), so that copies with a stride of `rows` image rows
/// interleave them into the read-back buffer.
#[derive(Debug)]
struct RowTargets {
    /// The fragment entry point that writes them.
    entry: &'static str,
    rows: u32,
    textures: Vec<wgpu::Texture>,
    views: Vec<wgpu::TextureView>,
}

impl RowTargets {
    fn new(device: &wgpu::Device, format: wgpu::TextureFormat, entry: &'static str, rows: u32, packed_width: u32, height: u32) -> Self {
        let textures: Vec<wgpu::Texture> = (0..rows)
            .map(|_| {
                device.create_texture(&wgpu::TextureDescriptor {
                    label: Some("effect-rows"),
                    size: wgpu::Extent3d { width: packed_width, height: height.div_ceil(rows), depth_or_array_layers: 1 },
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D2,
                    format,
                    usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
                    view_formats: &[],
                })
            })
            .collect();
        let views = textures.iter().map(|t| t.create_view(&Default::default())).collect();
        Self { entry, rows, textures, views }
    }
}

/// Bytes per row of a texture copy: padded to wgpu's 256-byte alignment.
fn padded_row(width: u32, bytes_per_pixel: u32) -> u32 {
    (width * bytes_per_pixel).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT
}

fn depth_coefficients() -> (f64, f64) {
    (FAR / (FAR - NEAR), FAR * NEAR / (FAR - NEAR))
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Checks the image effects; errors name the key.
pub(crate) fn validate_image(image: &ImageSpec) -> Result<(), RenderError> {
    if image.bit_depth != 8 && image.bit_depth != 16 {
        return Err(RenderError::invalid("image.bit_depth", format!("must be 8 or 16, got {}", image.bit_depth)));
    }
    for (key, v) in [
        ("image.blur_sigma", image.blur_sigma),
        ("image.read_noise", image.read_noise),
        ("image.full_well", image.full_well),
        ("image.exposure", image.exposure),
    ] {
        if !v.is_finite() || v < 0.0 {
            return Err(RenderError::invalid(key, format!("must be finite and >= 0, got {v}")));
        }
    }
    if !(0.0..1.0).contains(&image.vignetting) {
        return Err(RenderError::invalid("image.vignetting", format!("must be in [0, 1), got {}", image.vignetting)));
    }
    if image.blur_sigma > 20.0 {
        return Err(RenderError::invalid("image.blur_sigma", format!("at most 20 pixels, got {}", image.blur_sigma)));
    }
    Ok(())
}

fn validate_look(look: &PatternLook, pose: &Isometry3<f64>) -> Result<(), RenderError> {
    look.pattern.validate().map_err(|(k, r)| RenderError::invalid(format!("pattern.{k}"), r))?;
    for (key, v) in [("plate_level", look.plate_level), ("dot_level", look.dot_level)] {
        if !(0.0..=1.0).contains(&v) {
            return Err(RenderError::invalid(key, format!("must be in [0, 1], got {v}")));
        }
    }
    let finite = pose.translation.vector.iter().chain(pose.rotation.coords.iter()).all(|v| v.is_finite());
    if !finite {
        return Err(RenderError::invalid("camera_from_pattern", "must be finite"));
    }
    Ok(())
}

impl Renderer {
    /// Opens a headless wgpu adapter (lavapipe here) for this camera. No
    /// adapter: `Err`, never a panic.
    pub fn new(camera: &Camera) -> Result<Renderer, RenderError> {
        Self::with_options(camera, RenderOptions::default())
    }

    pub fn with_options(camera: &Camera, options: RenderOptions) -> Result<Renderer, RenderError> {
        camera.validate().map_err(|(k, r)| RenderError::invalid(format!("camera.{k}"), r))?;
        if options.sub_cells == 0 || options.sub_cells > 64 {
            return Err(RenderError::invalid("sub_cells", format!("must be in 1..=64, got {}", options.sub_cells)));
        }
        // Vulkan (lavapipe here), Metal or DX12 unless WGPU_BACKEND says
        // otherwise: probing GL/EGL without a display only adds noise.
        let mut descriptor = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        if std::env::var_os("WGPU_BACKEND").is_none() {
            descriptor.backends = wgpu::Backends::PRIMARY;
        }
        let instance = wgpu::Instance::new(descriptor);
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
            .map_err(|e| RenderError::NoAdapter { reason: e.to_string() })?;
        let info = adapter.get_info();
        let blend = adapter.features().contains(wgpu::Features::FLOAT32_BLENDABLE);
        let required_features = if blend { wgpu::Features::FLOAT32_BLENDABLE } else { wgpu::Features::empty() };
        let limits = adapter.limits();
        let side = limits.max_texture_dimension_2d;
        if camera.width > side || camera.height > side {
            return Err(RenderError::TooLarge { width: camera.width, height: camera.height, limit: side });
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("jointfree-render"),
            required_features,
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(|e| RenderError::NoDevice { adapter: info.name.clone(), reason: e.to_string() })?;
        let (w, h) = (camera.width, camera.height);

        let module = |label: &str, src: &str| {
            device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some(label), source: wgpu::ShaderSource::Wgsl(src.into()) })
        };
        let pattern_module = module("pattern.wgsl", &shaders::with_sensor(shaders::PATTERN));
        let fx_module = module("effects.wgsl", &shaders::with_sensor(shaders::EFFECTS));
        let mesh_module = module("mesh.wgsl", shaders::MESH);

        let vf = wgpu::ShaderStages::VERTEX_FRAGMENT;
        let uniform_entry = |binding, visibility| wgpu::BindGroupLayoutEntry {
            binding,
            visibility,
            ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Uniform, has_dynamic_offset: false, min_binding_size: None },
            count: None,
        };
        let storage_entry = |binding, visibility| wgpu::BindGroupLayoutEntry {
            binding,
            visibility,
            ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Storage { read_only: true }, has_dynamic_offset: false, min_binding_size: None },
            count: None,
        };
        let dot_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("dots"),
            entries: &[uniform_entry(0, vf), storage_entry(1, vf)],
        });
        let sensor_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("sensor"),
            entries: &[uniform_entry(0, vf)],
        });
        let fs = wgpu::ShaderStages::FRAGMENT;
        let post_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("post"),
            entries: &[
                // Read as a storage image: on lavapipe its loads cost far less
                // than a sampled texture's texel fetches.
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: fs,
                    ty: wgpu::BindingType::StorageTexture { access: wgpu::StorageTextureAccess::ReadOnly, format: TARGET_FORMAT, view_dimension: wgpu::TextureViewDimension::D2 },
                    count: None,
                },
                uniform_entry(1, fs),
            ],
        });
        let post_pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("post"),
            bind_group_layouts: &[Some(&post_layout), Some(&sensor_layout)],
            immediate_size: 0,
        });
        // The plate pass reads nothing of group 0 (the layout only keeps the
        // group numbers of effects.wgsl).
        let fx_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some("effects"), entries: &[uniform_entry(1, vf)] });
        let dot_pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("dots"),
            bind_group_layouts: &[Some(&dot_layout), Some(&sensor_layout)],
            immediate_size: 0,
        });
        let fx_pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("effects"),
            bind_group_layouts: &[Some(&fx_layout), Some(&sensor_layout)],
            immediate_size: 0,
        });
        let mesh_pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor { label: Some("mesh"), bind_group_layouts: &[], immediate_size: 0 });

        // Textures and buffers.
        let texture = |label: &str, format, usage, width| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: wgpu::Extent3d { width, height: h, depth_or_array_layers: 1 },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let sampled_target = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::STORAGE_BINDING;
        let target = texture("irradiance", TARGET_FORMAT, sampled_target, w);
        let depth = texture("depth", DEPTH_FORMAT, wgpu::TextureUsages::RENDER_ATTACHMENT, w);
        // Packed targets: 4 horizontal pixels a texel (see effects.wgsl).
        let pw = packed_width(w);
        let copied_target = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
        let out8 = texture("out8", wgpu::TextureFormat::Rgba8Uint, copied_target, pw);
        let out16 = texture("out16", wgpu::TextureFormat::Rgba16Uint, copied_target, pw);
        let target_view = target.create_view(&Default::default());
        let depth_view = depth.create_view(&Default::default());
        let buffer = |label: &str, size: u64, usage| device.create_buffer(&wgpu::BufferDescriptor { label: Some(label), size, usage, mapped_at_creation: false });
        let rows8 = RowTargets::new(&device, wgpu::TextureFormat::Rgba8Uint, "post8", 8, pw, h);
        let rows16 = RowTargets::new(&device, wgpu::TextureFormat::Rgba16Uint, "post4", 4, pw, h);
        // Room for the effects' last strip of rows past the image's end.
        let read_rows = [&rows8, &rows16].iter().map(|t| h.div_ceil(t.rows) * t.rows).max().unwrap_or(h);
        let read_buf = buffer("read-back", padded_row(pw, 8) as u64 * read_rows as u64, wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST);
        let uniform_usage = wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST;
        let frame_buf = buffer("frame", std::mem::size_of::<FrameGpu>() as u64, uniform_usage);
        let sensor_buf = buffer("sensor", std::mem::size_of::<SensorGpu>() as u64, uniform_usage);
        let weights_buf = buffer("blur-weights", 4 * 256, uniform_usage);
        let dots_capacity = 64;
        let dots_buf = buffer("dots", (dots_capacity * std::mem::size_of::<DotGpu>()) as u64, wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST);
        let mesh_capacity = 16384;
        let mesh_buf = buffer("mesh", (mesh_capacity * std::mem::size_of::<MeshVertex>()) as u64, wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST);
        let dot_bind = Self::make_dot_bind(&device, &dot_layout, &frame_buf, &dots_buf);
        let sensor_bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("sensor"),
            layout: &sensor_layout,
            entries: &[wgpu::BindGroupEntry { binding: 0, resource: sensor_buf.as_entire_binding() }],
        });
        let fx_bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("effects"),
            layout: &fx_layout,
            entries: &[wgpu::BindGroupEntry { binding: 1, resource: weights_buf.as_entire_binding() }],
        });
        let post_bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("post"),
            layout: &post_layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: wgpu::BindingResource::TextureView(&target_view) },
                wgpu::BindGroupEntry { binding: 1, resource: weights_buf.as_entire_binding() },
            ],
        });

        let mesh_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("mesh"),
            layout: Some(&mesh_pl),
            vertex: wgpu::VertexState {
                module: &mesh_module,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<MeshVertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &wgpu::vertex_attr_array![0 => Float32x4, 1 => Float32],
                })],
            },
            primitive: wgpu::PrimitiveState { topology: wgpu::PrimitiveTopology::TriangleList, ..Default::default() },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: DEPTH_FORMAT,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: wgpu::StencilState::default(),
                bias: wgpu::DepthBiasState::default(),
            }),
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &mesh_module,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState { format: TARGET_FORMAT, blend: None, write_mask: wgpu::ColorWrites::RED })],
            }),
            multiview_mask: None,
            cache: None,
        });

        let mut r = Renderer {
            camera: *camera,
            options,
            device,
            queue,
            info,
            blend,
            dot_pipeline: mesh_pipeline.clone(),
            dot_depth_pipeline: mesh_pipeline.clone(),
            mesh_pipeline,
            cull_hidden: true,
            pattern_module,
            fx_module,
            dot_pl,
            fx_pl,
            dot_layout,
            keyed: HashMap::new(),
            post_pl,
            post_pipelines: HashMap::new(),
            post_bind,
            rows8,
            rows16,
            frame_buf,
            sensor_buf,
            sensor_bind,
            weights_buf,
            dots_buf,
            dots_capacity,
            dot_bind,
            mesh_buf,
            mesh_capacity,
            target_view,
            depth_view,
            fx_bind,
            out8,
            out16,
            read_buf,
        };
        let key = SensorKey { sixteen: false, shot: false, read: false, vignette: false, paired: false, radius: 0 };
        r.dot_pipeline = r.make_pipeline(true, "fs_main", key, TARGET_FORMAT, None);
        r.dot_depth_pipeline = r.make_pipeline(
            true,
            "fs_depth",
            key,
            TARGET_FORMAT,
            Some(wgpu::DepthStencilState {
                format: DEPTH_FORMAT,
                depth_write_enabled: Some(false),
                depth_compare: Some(wgpu::CompareFunction::LessEqual),
                stencil: wgpu::StencilState::default(),
                bias: wgpu::DepthBiasState::default(),
            }),
        );
        Ok(r)
    }

    /// A dot (`dots`) or full-frame (effects) pipeline specialised by its
    /// pipeline constants.
    fn make_pipeline(&self, dots: bool, entry: &str, key: SensorKey, format: wgpu::TextureFormat, depth: Option<wgpu::DepthStencilState>) -> wgpu::RenderPipeline {
        let c = &self.camera;
        let newton = if c.has_distortion() { self.options.newton_iterations.max(1) } else { 0 };
        let flag = |b: bool| if b { 1.0 } else { 0.0 };
        let mut constants = key.constants();
        let packed = format != TARGET_FORMAT;
        if dots {
            constants.extend([("SUB", self.options.sub_cells as f64), ("NEWTON", newton as f64), ("BLEND", flag(self.blend)), ("PACKED", flag(packed))]);
        } else {
            constants.push(("RADIUS", key.radius as f64));
        }
        let options = || wgpu::PipelineCompilationOptions { constants: &constants, ..Default::default() };
        let (module, layout) = if dots { (&self.pattern_module, &self.dot_pl) } else { (&self.fx_module, &self.fx_pl) };
        let additive = dots && format == TARGET_FORMAT && self.blend;
        let blend = additive.then_some(wgpu::BlendState {
            color: wgpu::BlendComponent { src_factor: wgpu::BlendFactor::One, dst_factor: wgpu::BlendFactor::One, operation: wgpu::BlendOperation::Add },
            alpha: wgpu::BlendComponent::REPLACE,
        });
        self.device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some(entry),
            layout: Some(layout),
            vertex: wgpu::VertexState { module, entry_point: Some("vs_main"), compilation_options: options(), buffers: &[] },
            primitive: wgpu::PrimitiveState {
                topology: if dots { wgpu::PrimitiveTopology::TriangleStrip } else { wgpu::PrimitiveTopology::TriangleList },
                ..Default::default()
            },
            depth_stencil: depth,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module,
                entry_point: Some(entry),
                compilation_options: options(),
                targets: &[Some(wgpu::ColorTargetState { format, blend, write_mask: if packed { wgpu::ColorWrites::ALL } else { wgpu::ColorWrites::RED } })],
            }),
            multiview_mask: None,
            cache: None,
        })
    }

    fn keyed_pipeline(&mut self, dots: bool, entry: &'static str, key: SensorKey, format: wgpu::TextureFormat) -> wgpu::RenderPipeline {
        if let Some(p) = self.keyed.get(&(key, entry)) {
            return p.clone();
        }
        let p = self.make_pipeline(dots, entry, key, format, None);
        self.keyed.insert((key, entry), p.clone());
        p
    }

    fn make_dot_bind(device: &wgpu::Device, layout: &wgpu::BindGroupLayout, frame: &wgpu::Buffer, dots: &wgpu::Buffer) -> wgpu::BindGroup {
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("dots"),
            layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: frame.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: dots.as_entire_binding() },
            ],
        })
    }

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
        validate_look(look, camera_from_pattern)?;
        validate_image(image)?;
        let instances = self.dot_instances(look, camera_from_pattern);
        self.upload_dots(&instances, look);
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

    /// Reads back only the packed texels around each dot's quad, over an
    /// image filled with the plate value the target was cleared to: the
    /// same image as [`Self::read_back`] of the whole frame, without the
    /// full-frame copy and conversion that were most of a clean frame's
    /// cost. Falls back to the whole frame when the quads are too large.
    fn read_back_quads(&mut self, mut encoder: wgpu::CommandEncoder, key: SensorKey, instances: &[DotGpu], fill: u16) -> Result<GrayImage, RenderError> {
        let (w, h) = (self.camera.width, self.camera.height);
        let bpp = if key.sixteen { 2u32 } else { 1 };
        let pw = packed_width(w);
        // Texel rects [x0, x1) x [y0, y1), a texel beyond what the quad can
        // shade on every side (reading cleared texels is harmless).
        let rects: Vec<(u32, u32, u32, u32)> = instances
            .iter()
            .filter_map(|d| {
                let [x0, y0, x1, y1] = d.bbox.map(|v| v as f64);
                let tx0 = (((x0 + 0.5) / 4.0).floor() - 1.0).clamp(0.0, pw as f64) as u32;
                let tx1 = (((x1 + 0.5) / 4.0).ceil() + 1.0).clamp(0.0, pw as f64) as u32;
                let ty0 = (y0.floor() - 1.0).clamp(0.0, h as f64) as u32;
                let ty1 = (y1.ceil() + 2.0).clamp(0.0, h as f64) as u32;
                (tx1 > tx0 && ty1 > ty0).then_some((tx0, ty0, tx1, ty1))
            })
            .collect();
        let row_bytes = |r: &(u32, u32, u32, u32)| padded_row(r.2 - r.0, 4 * bpp);
        let total: u64 = rects.iter().map(|r| row_bytes(r) as u64 * (r.3 - r.1) as u64).sum();
        if total > self.read_buf.size() / 2 {
            return self.read_back(encoder, key, Packed::Texture);
        }
        let mut offsets = Vec::with_capacity(rects.len());
        let mut offset = 0u64;
        for r in &rects {
            let row = row_bytes(r);
            encoder.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo { texture: self.out(key), mip_level: 0, origin: wgpu::Origin3d { x: r.0, y: r.1, z: 0 }, aspect: wgpu::TextureAspect::All },
                wgpu::TexelCopyBufferInfo { buffer: &self.read_buf, layout: wgpu::TexelCopyBufferLayout { offset, bytes_per_row: Some(row), rows_per_image: Some(r.3 - r.1) } },
                wgpu::Extent3d { width: r.2 - r.0, height: r.3 - r.1, depth_or_array_layers: 1 },
            );
            offsets.push(offset);
            offset += row as u64 * (r.3 - r.1) as u64;
        }
        self.queue.submit([encoder.finish()]);
        let mut data = vec![fill; w as usize * h as usize];
        if offset == 0 {
            return Ok(GrayImage { width: w, height: h, max_value: key.max_value(), data });
        }
        self.with_mapped(offset, |view| {
            for (r, &off) in rects.iter().zip(&offsets) {
                let row = row_bytes(r) as usize;
                // Pixels of the rect inside the image (the last texel may pass its edge).
                let (px0, px1) = ((r.0 * 4) as usize, ((r.2 * 4).min(w)) as usize);
                for (k, y) in (r.1..r.3).enumerate() {
                    let line = &view[off as usize + k * row..][..(px1 - px0) * bpp as usize];
                    let out = &mut data[y as usize * w as usize + px0..y as usize * w as usize + px1];
                    if key.sixteen {
                        for (o, b) in out.iter_mut().zip(line.chunks_exact(2)) {
                            *o = u16::from_ne_bytes([b[0], b[1]]);
                        }
                    } else {
                        for (o, &b) in out.iter_mut().zip(line) {
                            *o = b as u16;
                        }
                    }
                }
            }
        })?;
        Ok(GrayImage { width: w, height: h, max_value: key.max_value(), data })
    }

    /// Base, legs, platform and pattern plate with depth: legs hide dots, and
    /// the truth marks the hidden ones not visible.
    pub fn render_scene(
        &mut self,
        look: &PatternLook,
        robot: &RobotLook,
        camera_from_pattern: &Isometry3<f64>,
        image: &ImageSpec,
        frame_index: u64,
    ) -> Result<RenderedFrame, RenderError> {
        validate_look(look, camera_from_pattern)?;
        validate_image(image)?;
        robot.validate()?;
        let instances = self.dot_instances(look, camera_from_pattern);
        self.upload_dots(&instances, look);
        let key = SensorKey::of(image, look.peak_level().max(robot.peak_level()));
        self.upload_sensor(image, key, look.plate_level, frame_index);
        let mesh = scene_mesh(&self.camera, look, robot, camera_from_pattern, self.cull_hidden);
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
        let hidden = crate::robot::occluded_dots(&look.pattern, robot, camera_from_pattern);
        for (d, h) in dots.iter_mut().zip(hidden) {
            d.visible &= !h;
        }
        Ok(RenderedFrame { image: img, truth: FrameTruth { camera_from_pattern: *camera_from_pattern, dots } })
    }

    fn out(&self, key: SensorKey) -> &wgpu::Texture {
        if key.sixteen {
            &self.out16
        } else {
            &self.out8
        }
    }

    fn rows(&self, key: SensorKey) -> &RowTargets {
        if key.sixteen {
            &self.rows16
        } else {
            &self.rows8
        }
    }

    fn upload_sensor(&self, image: &ImageSpec, key: SensorKey, plate: f64, frame_index: u64) {
        let c = &self.camera;
        let (w, h) = (c.width, c.height);
        let corners = [(-0.5, -0.5), (w as f64 - 0.5, -0.5), (-0.5, h as f64 - 0.5), (w as f64 - 0.5, h as f64 - 0.5)];
        let corner2 = corners.iter().map(|&(x, y)| (x - c.cx).powi(2) + (y - c.cy).powi(2)).fold(0.0, f64::max);
        let noise_key = splitmix(splitmix(image.seed) ^ frame_index.wrapping_mul(0xD1B5_4A32_D192_ED03));
        let s = SensorGpu {
            size_keys: [w, h, noise_key as u32, (noise_key >> 32) as u32],
            center: [c.cx as f32, c.cy as f32],
            inv_corner2: (1.0 / corner2.max(1.0)) as f32,
            vignetting: image.vignetting as f32,
            exposure: image.exposure as f32,
            inv_full_well: if image.full_well > 0.0 { (1.0 / image.full_well) as f32 } else { 0.0 },
            read_sigma: (image.read_noise / 255.0) as f32,
            max_value: key.max_value() as f32,
            plate: plate as f32,
            pad: [0.0; 3],
        };
        self.queue.write_buffer(&self.sensor_buf, 0, bytemuck::bytes_of(&s));
    }

    /// Blur (if any) and the sensor over the float irradiance, into the
    /// packed row targets (one fragment pass).
    fn effects(&mut self, encoder: &mut wgpu::CommandEncoder, image: &ImageSpec, key: SensorKey) -> Packed {
        if key.radius > 0 {
            let r = key.radius as i64;
            let raw: Vec<f64> = (-r..=r).map(|k| (-0.5 * (k as f64 / image.blur_sigma).powi(2)).exp()).collect();
            let sum: f64 = raw.iter().sum();
            let weights: Vec<f32> = raw.iter().map(|v| (v / sum) as f32).collect();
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

    /// Copies the integer output to the mapped buffer and reads it.
    fn read_back(&mut self, mut encoder: wgpu::CommandEncoder, key: SensorKey, src: Packed) -> Result<GrayImage, RenderError> {
        let (w, h) = (self.camera.width, self.camera.height);
        let bpp = if key.sixteen { 2 } else { 1 };
        let pw = packed_width(w);
        let row = padded_row(pw, 4 * bpp);
        // The effects' attachment k holds image rows k, k + n, ...: copies
        // with a stride of n rows interleave them (n = 1: one whole texture).
        let (textures, n) = match src {
            Packed::Texture => (std::slice::from_ref(self.out(key)), 1),
            Packed::Rows => (self.rows(key).textures.as_slice(), self.rows(key).rows),
        };
        for (k, texture) in textures.iter().enumerate() {
            encoder.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo { texture, mip_level: 0, origin: wgpu::Origin3d::ZERO, aspect: wgpu::TextureAspect::All },
                wgpu::TexelCopyBufferInfo {
                    buffer: &self.read_buf,
                    layout: wgpu::TexelCopyBufferLayout { offset: k as u64 * row as u64, bytes_per_row: Some(n * row), rows_per_image: None },
                },
                wgpu::Extent3d { width: pw, height: h.div_ceil(n), depth_or_array_layers: 1 },
            );
        }
        self.queue.submit([encoder.finish()]);
        let data = self.with_mapped(row as u64 * h as u64, |view| {
            let mut data = Vec::with_capacity(w as usize * h as usize);
            for line in view.chunks_exact(row as usize) {
                let line = &line[..(w * bpp) as usize];
                if key.sixteen {
                    data.extend(line.chunks_exact(2).map(|b| u16::from_ne_bytes([b[0], b[1]])));
                } else {
                    data.extend(line.iter().map(|&b| b as u16));
                }
            }
            data
        })?;
        Ok(GrayImage { width: w, height: h, max_value: key.max_value(), data })
    }

    /// Waits for the submitted work, maps the first `bytes` of the
    /// read-back buffer, hands them to `f` and unmaps.
    fn with_mapped<T>(&self, bytes: u64, f: impl FnOnce(&[u8]) -> T) -> Result<T, RenderError> {
        let slice = self.read_buf.slice(0..bytes);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        let err = |e: &dyn std::fmt::Display| RenderError::Readback { reason: e.to_string() };
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| err(&e))?;
        rx.recv().map_err(|e| err(&e))?.map_err(|e| err(&e))?;
        let out = {
            let view = slice.get_mapped_range().map_err(|e| err(&e))?;
            f(&view)
        };
        self.read_buf.unmap();
        Ok(out)
    }

    pub(crate) fn device_queue(&self) -> (&wgpu::Device, &wgpu::Queue) {
        (&self.device, &self.queue)
    }

    pub(crate) fn target_view(&self) -> &wgpu::TextureView {
        &self.target_view
    }

    /// The float irradiance through the effects and read-back, for the
    /// benchmark's baseline (which draws the irradiance itself).
    pub(crate) fn finish_frame(&mut self, mut encoder: wgpu::CommandEncoder, image: &ImageSpec, frame_index: u64) -> Result<GrayImage, RenderError> {
        // The baseline's levels are fractions of full scale.
        let key = SensorKey::of(image, 1.0);
        self.upload_sensor(image, key, 0.0, frame_index);
        let src = self.effects(&mut encoder, image, key);
        self.read_back(encoder, key, src)
    }

    fn upload_dots(&mut self, instances: &[DotGpu], look: &PatternLook) {
        let c = &self.camera;
        let (a, b) = depth_coefficients();
        let [k1, k2, p1, p2, k3] = c.distortion;
        let frame = FrameGpu {
            ndc_scale: [2.0 / c.width as f32, 2.0 / c.height as f32],
            inv_f: [(1.0 / c.fx) as f32, (1.0 / c.fy) as f32],
            dist: [k1 as f32, k2 as f32, p1 as f32, p2 as f32],
            dist2: [k3 as f32, a as f32, b as f32, DOT_DEPTH_BIAS],
            misc: [look.plate_level as f32, 2.0 / packed_width(c.width) as f32, 0.0, 0.0],
        };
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
            self.queue.write_buffer(&self.dots_buf, 0, bytemuck::cast_slice(instances));
        }
    }

    /// Instance data of every dot the camera can see: its footprint and the
    /// homography from the pixel (or ideal normalised) offset to its unit disc.
    pub(crate) fn dot_instances(&self, look: &PatternLook, camera_from_pattern: &Isometry3<f64>) -> Vec<DotGpu> {
        let c = &self.camera;
        if !printed_face_seen(&look.pattern, camera_from_pattern) {
            return Vec::new();
        }
        let r = camera_from_pattern.rotation.to_rotation_matrix();
        let rm = r.matrix();
        let t = camera_from_pattern.translation.vector;
        let normal = rm.column(2).into_owned();
        let plane_c = normal.dot(&t);
        if plane_c.abs() < 1e-12 {
            return Vec::new(); // the camera lies in the pattern plane
        }
        // G: (n, 1) -> homogeneous pattern-plane (x, y, 1); see pattern.wgsl.
        let rt = rm.transpose();
        let m = rt - (rt * t) * normal.transpose() / plane_c;
        let g = Matrix3::from_rows(&[m.row(0).into_owned(), m.row(1).into_owned(), (normal / plane_c).transpose()]);
        let delta = (look.dot_level - look.plate_level) as f32;
        let distorted = c.has_distortion();
        let (w, h) = (c.width as f64, c.height as f64);
        let mut out = Vec::with_capacity(look.pattern.dots.len());
        for dot in &look.pattern.dots {
            // Footprint: the projected rim, padded for the curvature between
            // samples and the half pixel each side.
            let mut lo = Vector2::new(f64::INFINITY, f64::INFINITY);
            let mut hi = -lo;
            let mut behind = false;
            for k in 0..RIM_SAMPLES {
                let theta = 2.0 * std::f64::consts::PI * k as f64 / RIM_SAMPLES as f64;
                match c.project(&rim_point(dot, camera_from_pattern, theta)) {
                    Some(p) => {
                        lo = lo.inf(&p.coords);
                        hi = hi.sup(&p.coords);
                    }
                    None => behind = true,
                }
            }
            if behind {
                continue; // a disc crossing the focal plane is not an image
            }
            let pad = 1.5 + 0.01 * (hi - lo).max();
            let x0 = ((lo.x - pad).floor() - 0.5).max(-0.5);
            let y0 = ((lo.y - pad).floor() - 0.5).max(-0.5);
            let x1 = ((hi.x + pad).ceil() + 0.5).min(w - 0.5);
            let y1 = ((hi.y + pad).ceil() + 0.5).min(h - 0.5);
            if x1 <= x0 || y1 <= y0 {
                continue;
            }
            let centre = c.project(&(camera_from_pattern * Point3::new(dot.x, dot.y, 0.0))).unwrap_or(Point2::new(lo.x, lo.y));
            let ref_px = Point2::new(centre.x.round().clamp(0.0, w - 1.0), centre.y.round().clamp(0.0, h - 1.0));
            let ref_d = c.pixel_to_normalized(&ref_px);
            let ref_n = if distorted { c.undistort(ref_d) } else { ref_d };
            let local = Matrix3::new(1.0 / dot.r, 0.0, -dot.x / dot.r, 0.0, 1.0 / dot.r, -dot.y / dot.r, 0.0, 0.0, 1.0);
            let shift = if distorted {
                Matrix3::new(1.0, 0.0, ref_n.x, 0.0, 1.0, ref_n.y, 0.0, 0.0, 1.0)
            } else {
                Matrix3::new(1.0 / c.fx, 0.0, ref_n.x, 0.0, 1.0 / c.fy, ref_n.y, 0.0, 0.0, 1.0)
            };
            let hm = local * g * shift;
            let row = |i: usize| [hm[(i, 0)] as f32, hm[(i, 1)] as f32, hm[(i, 2)] as f32, 0.0];
            out.push(DotGpu {
                h: [row(0), row(1), row(2)],
                bbox: [x0 as f32, y0 as f32, x1 as f32, y1 as f32],
                refs: [ref_px.x as f32, ref_px.y as f32, ref_d.x as f32, ref_d.y as f32],
                nref: [ref_n.x as f32, ref_n.y as f32, delta, 0.0],
            });
        }
        out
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

/// The plate's output value without noise or vignetting, exactly as the
/// shader computes it (f32, round half to even).
fn plate_value(plate: f64, image: &ImageSpec, max_value: u16) -> u32 {
    let v = plate as f32 * image.exposure as f32;
    (v * max_value as f32).round_ties_even().clamp(0.0, max_value as f32) as u32
}

/// Width of the packed targets: 4 pixels a texel.
fn packed_width(width: u32) -> u32 {
    width.div_ceil(4)
}

/// Whether two dots' quads share a packed fragment (the fast path writes
/// each group of 4 pixels from one dot only).
fn footprints_overlap(instances: &[DotGpu]) -> bool {
    let packed = |b: [f32; 4]| [((b[0] + 0.5) / 4.0).floor(), b[1], ((b[2] + 0.5) / 4.0).ceil(), b[3]];
    for (i, a) in instances.iter().enumerate() {
        for b in &instances[i + 1..] {
            let (a, b) = (packed(a.bbox), packed(b.bbox));
            if a[0] < b[2] && b[0] < a[2] && a[1] < b[3] && b[1] < a[3] {
                return true;
            }
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Leaving out what the platform hides changes no pixel, at poses where
    /// it leaves out the base and legs and at poses where it cannot.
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
            let full = scene_mesh(&r.camera, &look, &robot, &pose, false).len();
            let culled = scene_mesh(&r.camera, &look, &robot, &pose, true).len();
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

    #[test]
    fn max_normal_bounds_the_largest_box_muller_radius() {
        // sensor.wgsl's smallest u1 is half a step of 16 bits.
        let largest = (-2.0 * (0.5f64 / 65536.0).ln()).sqrt();
        assert!(largest <= MAX_NORMAL && MAX_NORMAL - largest < 0.01, "largest radius {largest}");
    }

    #[test]
    fn normals_pair_only_where_the_well_cannot_fill_before_the_read_out() {
        let both = ImageSpec { read_noise: 2.0, full_well: 20000.0, ..ImageSpec::default() };
        // 0.85 + 4.86 sqrt(0.85 / 20000) = 0.882; the bound is at 0.96622.
        assert!(SensorKey::of(&both, 0.85).paired);
        // At full scale the shot noise fills the well half the time.
        assert!(!SensorKey::of(&both, 1.0).paired);
        // The bound sits where the largest draw reaches full scale.
        let edge = |v: f64| v + MAX_NORMAL * (v / both.full_well).sqrt();
        let (below, above) = (0.9660, 0.9665);
        assert!(edge(below) < 1.0 && edge(above) > 1.0);
        assert!(SensorKey::of(&both, below).paired && !SensorKey::of(&both, above).paired);
        // Exposure scales the brightest pixel.
        assert!(!SensorKey::of(&ImageSpec { exposure: 1.2, ..both.clone() }, 0.85).paired);
        // One noise alone always pairs; no noise needs no normals.
        assert!(SensorKey::of(&ImageSpec { full_well: 0.0, ..both.clone() }, 1.0).paired);
        assert!(SensorKey::of(&ImageSpec { read_noise: 0.0, ..both.clone() }, 1.0).paired);
        assert!(!SensorKey::of(&ImageSpec::default(), 0.85).paired);
    }
}
