//! Device set-up: the headless adapter and device, the shader modules,
//! the layouts, targets and buffers a [`Renderer`] keeps for its camera,
//! and the pipelines specialised by their constants.

use std::collections::HashMap;

use jointfree_scene::Camera;

use super::readback::{packed_width, padded_row, RowTargets};
use super::{RenderOptions, Renderer};
use crate::dot_instances::{DotGpu, FrameGpu};
use crate::robot::MeshVertex;
use crate::sensor::{SensorGpu, SensorKey};
use crate::{shaders, RenderError};

/// The float irradiance target and the scene's depth buffer.
pub(super) const TARGET_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Float;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

impl Renderer {
    /// Opens a headless wgpu adapter (lavapipe here) for this camera. No
    /// adapter: `Err`, never a panic.
    pub fn new(camera: &Camera) -> Result<Renderer, RenderError> {
        Self::with_options(camera, RenderOptions::default())
    }

    pub fn with_options(camera: &Camera, options: RenderOptions) -> Result<Renderer, RenderError> {
        camera.validate().map_err(|e| RenderError::of_value("camera.", e))?;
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

    pub(super) fn keyed_pipeline(&mut self, dots: bool, entry: &'static str, key: SensorKey, format: wgpu::TextureFormat) -> wgpu::RenderPipeline {
        if let Some(p) = self.keyed.get(&(key, entry)) {
            return p.clone();
        }
        let p = self.make_pipeline(dots, entry, key, format, None);
        self.keyed.insert((key, entry), p.clone());
        p
    }

    pub(super) fn make_dot_bind(device: &wgpu::Device, layout: &wgpu::BindGroupLayout, frame: &wgpu::Buffer, dots: &wgpu::Buffer) -> wgpu::BindGroup {
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("dots"),
            layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: frame.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: dots.as_entire_binding() },
            ],
        })
    }
}
