//! The offscreen renderer: many samples per submission, one readback per batch.
//!
//! Samples are tiles of an atlas (`cols × rows` tiles of S × S pixels). Per batch, one command
//! buffer with two render passes and two copies:
//! 1. scene (two targets: linear colour `rgba8unorm-srgb` and labels `rg32float`, plus depth):
//!    per tile the background (a full-tile fill, then shapes or blobs as instanced quads), the
//!    hand, the forearm, a sleeve, the occluders, the skin behind the hand
//!    (`shaders/synth_background.wgsl`,
//!    `shaders/synth_scene.wgsl`). The label target ends up holding the hand's amodal depth Z and
//!    whether it is seen;
//! 2. composite (`rgba8unorm`): blur, grade, vignette, noise (`shaders/synth_composite.wgsl`);
//!
//! then the output and label atlases are copied into one mappable buffer. Two such buffers
//! alternate, so the CPU reads batch k while batch k + 1 renders ([`Renderer::submit`] /
//! [`Renderer::collect`]).
//!
//! Designed for a CPU driver (lavapipe): no multisampling (the composite's blur softens edges),
//! branch-free shaders or pipeline constants for what differs between samples, shapes drawn as
//! geometry rather than looped over per pixel.

use std::num::NonZeroU64;

use crate::error::{Error, Result};
use crate::gpu::shaders;
use crate::gpu::GpuContext;
use crate::hand::Side;
use crate::synth::assets::{Assets, Vertex, TUBE_VERTICES};
use crate::synth::distractors::{Surface, MAX_DISTRACTORS};
use crate::synth::scene::{BackgroundKind, Scene, FAR, MAX_ITEMS, NEAR};
use crate::synth::{MASK_HIDDEN, MASK_VISIBLE};

const SCENE_SHADER: &str = "synth_scene.wgsl";
const BACKGROUND_SHADER: &str = "synth_background.wgsl";
const COMPOSITE_SHADER: &str = "synth_composite.wgsl";
/// Object slots per sample: hand, forearm, sleeve, up to three occluders, then the distractors.
const OCCLUDER_SLOT: usize = 3;
const DISTRACTOR_SLOT: usize = OCCLUDER_SLOT + 3;
const OBJECTS: usize = DISTRACTOR_SLOT + MAX_DISTRACTORS;
/// Background pipelines: one per [`BackgroundKind`].
const FILLS: usize = 6;
const SCENE_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
const OUTPUT_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const LABEL_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rg32Float;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

crate::uniform_struct! {
    /// Mirrors `struct Scene` of the three shaders.
    #[derive(Debug)]
    struct SceneUniform {
        cam: [f32; 4],
        frame: [f32; 4],
        tile: [f32; 4],
        ambient_up: [f32; 4],
        ambient_down: [f32; 4],
        light_dir: [[f32; 4]; 3],
        light_col: [[f32; 4]; 3],
        bg: [f32; 4],
        bg_params: [f32; 4],
        palette: [[f32; 4]; 4],
        grade: [[f32; 4]; 3],
        tone: [f32; 4],
        post: [f32; 4],
        seeds: [u32; 4],
        items: [[f32; 4]; 3 * MAX_ITEMS],
    }
}

crate::uniform_struct! {
    /// Mirrors `struct Object` of `shaders/synth_scene.wgsl`.
    #[derive(Debug, Default)]
    struct ObjectUniform {
        model: [[f32; 4]; 4],
        normal_matrix: [[f32; 4]; 4],
        albedo: [f32; 4],
        albedo2: [f32; 4],
        extra: [f32; 4],
        material: [f32; 4],
    }
}

const IDENTITY: [[f32; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

fn v4(v: [f32; 3], w: f32) -> [f32; 4] {
    [v[0], v[1], v[2], w]
}

/// One rendered sample, S × S row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Rendered {
    /// RGB bytes (display-encoded).
    pub rgb: Vec<u8>,
    /// The hand's depth Z in metres (0 off the hand), behind occluders too.
    pub depth: Vec<f32>,
    /// [`MASK_VISIBLE`], [`MASK_HIDDEN`] or 0.
    pub mask: Vec<u8>,
}

struct Staging {
    buffer: wgpu::Buffer,
    busy: bool,
}

/// A submitted batch, to be passed to [`Renderer::collect`].
pub struct Pending {
    slot: usize,
    /// The atlas tile of each scene, in order.
    tiles: Vec<usize>,
    submission: wgpu::SubmissionIndex,
    mapped: std::sync::mpsc::Receiver<std::result::Result<(), wgpu::BufferAsyncError>>,
}

pub struct Renderer {
    pub size: usize,
    /// Samples per submission.
    pub batch: usize,
    cols: usize,
    rows: usize,
    hand_vertices: usize,
    scene_stride: u64,
    object_stride: u64,
    hand: wgpu::RenderPipeline,
    arm: wgpu::RenderPipeline,
    object: wgpu::RenderPipeline,
    /// Skin on an occluder mesh: the distractors.
    skin_object: wgpu::RenderPipeline,
    fills: Vec<wgpu::RenderPipeline>,
    /// Item pipelines for shapes and clutter.
    items: [wgpu::RenderPipeline; 2],
    composite: wgpu::RenderPipeline,
    scene_group: wgpu::BindGroup,
    object_group: wgpu::BindGroup,
    photo_group: wgpu::BindGroup,
    composite_group: wgpu::BindGroup,
    scene_uniforms: wgpu::Buffer,
    object_uniforms: wgpu::Buffer,
    vertices: wgpu::Buffer,
    occluder_vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    picture_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    label: wgpu::Texture,
    label_view: wgpu::TextureView,
    output: wgpu::Texture,
    output_view: wgpu::TextureView,
    photo: wgpu::Texture,
    staging: [Staging; 2],
    next_slot: usize,
    output_row: u32,
    label_row: u32,
    fine_right: std::ops::Range<u32>,
    fine_left: std::ops::Range<u32>,
    tube_right: std::ops::Range<u32>,
    tube_left: std::ops::Range<u32>,
    occluder_ranges: Vec<(std::ops::Range<u32>, i32)>,
}

fn align(x: u64, a: u64) -> u64 {
    x.div_ceil(a) * a
}

fn module(ctx: &GpuContext, file: &'static str) -> Result<wgpu::ShaderModule> {
    let source = shaders::source(file).ok_or_else(|| Error::Shader {
        file: file.to_string(),
        message: "not in the embedded shader list (src/gpu/shaders.rs)".into(),
    })?;
    let (naga, info) = crate::gpu::pipeline::validate_wgsl_info(file, source)?;
    // The uniform blocks each shader reads, against the Rust structs that fill them.
    crate::gpu::uniform::check_module::<SceneUniform>(file, &naga, &info, 0, 0)?;
    if file == SCENE_SHADER {
        crate::gpu::uniform::check_module::<ObjectUniform>(file, &naga, &info, 1, 0)?;
    }
    Ok(ctx
        .device
        .create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(file),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        }))
}

fn binding(b: &wgpu::Buffer, size: u64) -> wgpu::BindingResource<'_> {
    wgpu::BindingResource::Buffer(wgpu::BufferBinding {
        buffer: b,
        offset: 0,
        size: NonZeroU64::new(size),
    })
}

fn uniform_entry(binding: u32, size: u64) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::VERTEX | wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: true,
            min_binding_size: NonZeroU64::new(size),
        },
        count: None,
    }
}

fn texture_entry(binding: u32) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Texture {
            sample_type: wgpu::TextureSampleType::Float { filterable: true },
            view_dimension: wgpu::TextureViewDimension::D2,
            multisampled: false,
        },
        count: None,
    }
}

fn texture(
    ctx: &GpuContext,
    label: &str,
    w: usize,
    h: usize,
    format: wgpu::TextureFormat,
    usage: wgpu::TextureUsages,
) -> wgpu::Texture {
    ctx.device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width: w as u32,
            height: h as u32,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage,
        view_formats: &[],
    })
}

const VERTEX_ATTRIBUTES: [wgpu::VertexAttribute; 4] = wgpu::vertex_attr_array![
    0 => Float32x3,
    1 => Float32x3,
    2 => Float32x3,
    3 => Float32x4,
];

/// How a pipeline of the scene pass draws.
struct Draw<'a> {
    module: &'a wgpu::ShaderModule,
    layout: &'a wgpu::PipelineLayout,
    vertex: &'a str,
    fragment: &'a str,
    constants: &'a [(&'a str, f64)],
    /// Mesh pipelines read vertex buffers and test depth; background ones do neither.
    mesh: bool,
    cull: bool,
    blend: Option<wgpu::BlendState>,
    labels: wgpu::ColorWrites,
}

fn scene_pipeline(ctx: &GpuContext, d: Draw) -> wgpu::RenderPipeline {
    let buffers = [Some(wgpu::VertexBufferLayout {
        array_stride: std::mem::size_of::<Vertex>() as u64,
        step_mode: wgpu::VertexStepMode::Vertex,
        attributes: &VERTEX_ATTRIBUTES,
    })];
    ctx.device
        .create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some(d.fragment),
            layout: Some(d.layout),
            vertex: wgpu::VertexState {
                module: d.module,
                entry_point: Some(d.vertex),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: d.constants,
                    zero_initialize_workgroup_memory: false,
                },
                buffers: if d.mesh { &buffers } else { &[] },
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                front_face: wgpu::FrontFace::Ccw,
                cull_mode: d.cull.then_some(wgpu::Face::Back),
                ..Default::default()
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: DEPTH_FORMAT,
                depth_write_enabled: Some(d.mesh),
                depth_compare: Some(if d.mesh {
                    wgpu::CompareFunction::Less
                } else {
                    wgpu::CompareFunction::Always
                }),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: d.module,
                entry_point: Some(d.fragment),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: d.constants,
                    zero_initialize_workgroup_memory: false,
                },
                targets: &[
                    Some(wgpu::ColorTargetState {
                        format: SCENE_FORMAT,
                        blend: d.blend,
                        write_mask: wgpu::ColorWrites::ALL,
                    }),
                    Some(wgpu::ColorTargetState {
                        format: LABEL_FORMAT,
                        blend: None,
                        write_mask: d.labels,
                    }),
                ],
            }),
            multiview_mask: None,
            cache: None,
        })
}

impl Renderer {
    /// A renderer for S = `size`, up to `batch` samples per submission (fewer if the atlas would
    /// exceed the adapter's texture size).
    pub fn new(ctx: &GpuContext, assets: &Assets, size: usize, batch: usize) -> Result<Self> {
        if size == 0 || batch == 0 {
            return Err(Error::InvalidArgument(format!(
                "renderer: size {size} and batch {batch} must be positive"
            )));
        }
        let max = ctx.limits.max_texture_dimension_2d as usize;
        let max_cols = max / size;
        if max_cols == 0 {
            return Err(Error::InvalidArgument(format!(
                "a {size}-pixel tile exceeds the adapter's {max}-pixel textures"
            )));
        }
        let cols = ((batch as f64).sqrt().ceil() as usize).clamp(1, max_cols);
        let rows = batch.div_ceil(cols).min(max_cols);
        let batch = batch.min(cols * rows);
        let (aw, ah) = (cols * size, rows * size);
        let hand_vertices = assets.fine.vertex_count();
        let per_sample = hand_vertices + 2 * TUBE_VERTICES;
        let align_u = ctx.limits.min_uniform_buffer_offset_alignment.max(16) as u64;
        let scene_size = std::mem::size_of::<SceneUniform>() as u64;
        let object_size = std::mem::size_of::<ObjectUniform>() as u64;
        let scene_stride = align(scene_size, align_u);
        let object_stride = align(object_size, align_u);
        ctx.scoped("building the synthetic-data renderer", || {
            let device = &ctx.device;
            let scene_module = module(ctx, SCENE_SHADER)?;
            let background_module = module(ctx, BACKGROUND_SHADER)?;
            let composite_module = module(ctx, COMPOSITE_SHADER)?;
            let layout = |label: &str, entries: &[wgpu::BindGroupLayoutEntry]| {
                device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                    label: Some(label),
                    entries,
                })
            };
            let scene_layout = layout("synth scene", &[uniform_entry(0, scene_size)]);
            let object_layout = layout("synth object", &[uniform_entry(0, object_size)]);
            let photo_layout = layout("synth photo", &[texture_entry(0)]);
            let composite_layout = layout(
                "synth composite",
                &[
                    uniform_entry(0, scene_size),
                    texture_entry(1),
                    wgpu::BindGroupLayoutEntry {
                        binding: 2,
                        visibility: wgpu::ShaderStages::FRAGMENT,
                        ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                        count: None,
                    },
                ],
            );
            let pipeline_layout = |label: &str, groups: &[Option<&wgpu::BindGroupLayout>]| {
                device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some(label),
                    bind_group_layouts: groups,
                    immediate_size: 0,
                })
            };
            let mesh_layout =
                pipeline_layout("synth mesh", &[Some(&scene_layout), Some(&object_layout)]);
            let background_layout = pipeline_layout(
                "synth background",
                &[Some(&scene_layout), Some(&photo_layout)],
            );
            let composite_pipeline_layout =
                pipeline_layout("synth composite", &[Some(&composite_layout)]);

            let mesh = |fragment, cull, labels| {
                scene_pipeline(
                    ctx,
                    Draw {
                        module: &scene_module,
                        layout: &mesh_layout,
                        vertex: "vs_mesh",
                        fragment,
                        constants: &[],
                        mesh: true,
                        cull,
                        blend: None,
                        labels,
                    },
                )
            };
            // The hand writes its labels; what is drawn after it may only mark it hidden.
            let hand = mesh("fs_hand", true, wgpu::ColorWrites::ALL);
            let arm = mesh("fs_arm", true, wgpu::ColorWrites::GREEN);
            let object = mesh("fs_object", false, wgpu::ColorWrites::GREEN);
            let skin_object = mesh("fs_skin_object", false, wgpu::ColorWrites::GREEN);
            let background = |vertex, fragment, kind: usize, blend| {
                scene_pipeline(
                    ctx,
                    Draw {
                        module: &background_module,
                        layout: &background_layout,
                        vertex,
                        fragment,
                        constants: &[("KIND", kind as f64)],
                        mesh: false,
                        cull: false,
                        blend,
                        labels: wgpu::ColorWrites::empty(),
                    },
                )
            };
            let fills = (0..FILLS)
                .map(|k| background("vs_fill", "fs_fill", k, None))
                .collect();
            let blend = Some(wgpu::BlendState::ALPHA_BLENDING);
            let items = [
                background("vs_item", "fs_item", BackgroundKind::Shapes as usize, blend),
                background(
                    "vs_item",
                    "fs_item",
                    BackgroundKind::Clutter as usize,
                    blend,
                ),
            ];
            let composite = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some("fs_composite"),
                layout: Some(&composite_pipeline_layout),
                vertex: wgpu::VertexState {
                    module: &composite_module,
                    entry_point: Some("vs_fullscreen"),
                    compilation_options: Default::default(),
                    buffers: &[],
                },
                primitive: Default::default(),
                depth_stencil: None,
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &composite_module,
                    entry_point: Some("fs_composite"),
                    compilation_options: Default::default(),
                    targets: &[Some(OUTPUT_FORMAT.into())],
                }),
                multiview_mask: None,
                cache: None,
            });

            let buffer = |label: &str, size: u64, usage: wgpu::BufferUsages| {
                device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(label),
                    size: size.max(16),
                    usage,
                    mapped_at_creation: false,
                })
            };
            let uniform = wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST;
            let scene_uniforms =
                buffer("synth scene uniforms", scene_stride * batch as u64, uniform);
            let object_uniforms = buffer(
                "synth object uniforms",
                object_stride * (batch * OBJECTS) as u64,
                uniform,
            );
            let vertex_usage = wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST;
            let vertices = buffer(
                "synth vertices",
                (batch * per_sample * std::mem::size_of::<Vertex>()) as u64,
                vertex_usage,
            );
            let occluder_bytes: &[u8] = bytemuck::cast_slice(&assets.occluder_vertices);
            let occluder_vertices = buffer(
                "synth occluder vertices",
                occluder_bytes.len() as u64,
                vertex_usage,
            );
            ctx.queue
                .write_buffer(&occluder_vertices, 0, occluder_bytes);
            let index_bytes: &[u8] = bytemuck::cast_slice(&assets.indices);
            let indices = buffer(
                "synth indices",
                index_bytes.len() as u64,
                wgpu::BufferUsages::INDEX | wgpu::BufferUsages::COPY_DST,
            );
            ctx.queue.write_buffer(&indices, 0, index_bytes);

            let attach = wgpu::TextureUsages::RENDER_ATTACHMENT;
            let copy = wgpu::TextureUsages::COPY_SRC;
            let sampled = wgpu::TextureUsages::TEXTURE_BINDING;
            let picture = texture(ctx, "synth picture", aw, ah, SCENE_FORMAT, attach | sampled);
            let depth = texture(ctx, "synth depth", aw, ah, DEPTH_FORMAT, attach);
            let label = texture(ctx, "synth labels", aw, ah, LABEL_FORMAT, attach | copy);
            let output = texture(ctx, "synth output", aw, ah, OUTPUT_FORMAT, attach | copy);
            let photo = texture(
                ctx,
                "synth photos",
                aw,
                ah,
                SCENE_FORMAT,
                sampled | wgpu::TextureUsages::COPY_DST,
            );
            let view = |t: &wgpu::Texture| t.create_view(&Default::default());
            let picture_view = view(&picture);
            let photo_view = view(&photo);
            let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
                label: Some("synth bilinear"),
                mag_filter: wgpu::FilterMode::Linear,
                min_filter: wgpu::FilterMode::Linear,
                ..Default::default()
            });
            let group = |label: &str, layout, entries: &[wgpu::BindGroupEntry]| {
                device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some(label),
                    layout,
                    entries,
                })
            };
            let scene_group = group(
                "synth scene",
                &scene_layout,
                &[wgpu::BindGroupEntry {
                    binding: 0,
                    resource: binding(&scene_uniforms, scene_size),
                }],
            );
            let object_group = group(
                "synth object",
                &object_layout,
                &[wgpu::BindGroupEntry {
                    binding: 0,
                    resource: binding(&object_uniforms, object_size),
                }],
            );
            let photo_group = group(
                "synth photo",
                &photo_layout,
                &[wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(&photo_view),
                }],
            );
            let composite_group = group(
                "synth composite",
                &composite_layout,
                &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: binding(&scene_uniforms, scene_size),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::TextureView(&picture_view),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: wgpu::BindingResource::Sampler(&sampler),
                    },
                ],
            );
            let output_row = align((aw * 4) as u64, 256) as u32;
            let label_row = align((aw * 8) as u64, 256) as u32;
            let staging_size = (output_row as u64 + label_row as u64) * ah as u64;
            let staging = ["synth readback 0", "synth readback 1"].map(|label| Staging {
                buffer: buffer(
                    label,
                    staging_size,
                    wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                ),
                busy: false,
            });
            Ok(Self {
                size,
                batch,
                cols,
                rows,
                hand_vertices,
                scene_stride,
                object_stride,
                hand,
                arm,
                object,
                skin_object,
                fills,
                items,
                composite,
                scene_group,
                object_group,
                photo_group,
                composite_group,
                scene_uniforms,
                object_uniforms,
                vertices,
                occluder_vertices,
                indices,
                picture_view,
                depth_view: view(&depth),
                label_view: view(&label),
                label,
                output_view: view(&output),
                output,
                photo,
                staging,
                next_slot: 0,
                output_row,
                label_row,
                fine_right: assets.fine_right.clone(),
                fine_left: assets.fine_left.clone(),
                tube_right: assets.tube_right.clone(),
                tube_left: assets.tube_left.clone(),
                occluder_ranges: assets.occluder_ranges.clone(),
            })
        })
    }

    fn tile(&self, i: usize) -> (usize, usize) {
        ((i % self.cols) * self.size, (i / self.cols) * self.size)
    }

    fn scene_uniform(&self, tile: usize, scene: &Scene) -> SceneUniform {
        let (x, y) = self.tile(tile);
        let l = &scene.look;
        let mut light_dir = [[0.0; 4]; 3];
        let mut light_col = [[0.0; 4]; 3];
        for (k, light) in l.lights.iter().take(3).enumerate() {
            light_dir[k] = v4(light.dir, 0.0);
            light_col[k] = v4(light.colour, 0.0);
        }
        let bg = &l.background;
        let g = &l.grade;
        let mut items = [[0.0; 4]; 3 * MAX_ITEMS];
        for (k, item) in bg.items.iter().take(MAX_ITEMS).enumerate() {
            items[3 * k..3 * k + 3].copy_from_slice(item);
        }
        SceneUniform {
            cam: [
                scene.k.fx as f32,
                scene.k.fy as f32,
                scene.k.cx as f32,
                scene.k.cy as f32,
            ],
            frame: [self.size as f32, g.blur, NEAR, FAR],
            tile: [x as f32, y as f32, 0.0, 0.0],
            ambient_up: v4(l.ambient[0], 0.0),
            ambient_down: v4(l.ambient[1], 0.0),
            light_dir,
            light_col,
            bg: [bg.kind.code(), bg.params[0], bg.params[1], bg.outline],
            bg_params: bg.params,
            palette: bg.palette.map(|c| v4(c, 0.0)),
            grade: g.matrix().map(|r| v4(r, 0.0)),
            tone: [g.gain, g.contrast, g.gamma, g.noise],
            post: [g.vignette, 0.0, 0.0, 0.0],
            seeds: [
                bg.seed,
                (scene.index as u32) ^ 0x9e37_79b9,
                l.lights.len().min(3) as u32,
                bg.items.len().min(MAX_ITEMS) as u32,
            ],
            items,
        }
    }

    fn object_uniforms(&self, scene: &Scene) -> [ObjectUniform; OBJECTS] {
        let l = &scene.look;
        let skin = |s: &crate::synth::scene::Skin, model, normal| ObjectUniform {
            model,
            normal_matrix: normal,
            albedo: v4(s.albedo, 0.0),
            albedo2: v4(s.palm, 0.0),
            extra: v4(s.nail, 0.0),
            material: [s.specular, s.shininess, s.wrap, 0.0],
        };
        let hand = skin(&l.skin, IDENTITY, IDENTITY);
        let material = |m: &crate::synth::scene::Material, model, normal| ObjectUniform {
            model,
            normal_matrix: normal,
            albedo: v4(m.albedo, 0.0),
            albedo2: v4(m.albedo2, m.pattern_scale),
            extra: [0.0, 0.0, 0.0, m.pattern as f32],
            material: [m.specular, m.shininess, 0.1, 0.0],
        };
        let mut out = [ObjectUniform::default(); OBJECTS];
        out[0] = hand;
        out[1] = hand;
        if let Some(m) = &l.sleeve {
            out[2] = material(m, IDENTITY, IDENTITY);
        }
        for (j, o) in l
            .occluders
            .iter()
            .take(DISTRACTOR_SLOT - OCCLUDER_SLOT)
            .enumerate()
        {
            out[OCCLUDER_SLOT + j] = material(&o.material, o.model, o.normal);
        }
        for (j, d) in l.distractors.iter().take(MAX_DISTRACTORS).enumerate() {
            out[DISTRACTOR_SLOT + j] = match &d.surface {
                Surface::Skin(s) => skin(s, d.model, d.normal),
                Surface::Material(m) => material(m, d.model, d.normal),
            };
        }
        out
    }

    /// Uploads and submits one batch (at most [`Renderer::batch`] scenes), scene i on tile i.
    pub fn submit(&mut self, ctx: &GpuContext, scenes: &[&Scene]) -> Result<Pending> {
        let tiles: Vec<usize> = (0..scenes.len()).collect();
        self.submit_on(ctx, scenes, &tiles)
    }

    /// Like [`Renderer::submit`], scene i on atlas tile `tiles[i]` (distinct, below
    /// [`Renderer::batch`]). Where a tile lies moves the rasteriser's interpolation in the last
    /// bits, so a sample equals the one [`crate::synth::Generator::run`] made with the same
    /// batch only on the same tile (index mod batch).
    pub fn submit_on(
        &mut self,
        ctx: &GpuContext,
        scenes: &[&Scene],
        tiles: &[usize],
    ) -> Result<Pending> {
        let n = scenes.len();
        if n == 0 || n > self.batch {
            return Err(Error::InvalidArgument(format!(
                "a render batch holds 1..={} scenes, {n} given",
                self.batch
            )));
        }
        let mut taken = vec![false; self.batch];
        let fits = tiles.len() == n
            && tiles
                .iter()
                .all(|&t| t < self.batch && !std::mem::replace(&mut taken[t], true));
        if !fits {
            return Err(Error::InvalidArgument(format!(
                "render tiles {tiles:?} for {n} scenes: one distinct tile below {} each",
                self.batch
            )));
        }
        let slot = self.next_slot;
        if self.staging[slot].busy {
            return Err(Error::InvalidArgument(
                "both readback buffers are in flight: collect a batch first".into(),
            ));
        }
        let per_sample = self.hand_vertices + 2 * TUBE_VERTICES;
        for s in scenes {
            if s.size != self.size || s.mesh.len() != per_sample {
                return Err(Error::InvalidArgument(format!(
                    "scene {} (size {}, {} render vertices) does not fit a renderer of size {} ({per_sample} vertices)",
                    s.index,
                    s.size,
                    s.mesh.len(),
                    self.size
                )));
            }
        }
        let pending = ctx.scoped("rendering synthetic samples", || {
            self.upload(ctx, scenes, tiles);
            let mut encoder = ctx
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("synth batch"),
                });
            self.encode_scene(&mut encoder, scenes, tiles);
            self.encode_composite(&mut encoder, tiles);
            let staging = &self.staging[slot].buffer;
            let last = tiles.iter().max().copied().unwrap_or(0);
            let rows_used = last / self.cols + 1;
            let extent = wgpu::Extent3d {
                width: (self.cols * self.size) as u32,
                height: (rows_used * self.size) as u32,
                depth_or_array_layers: 1,
            };
            let label_offset = self.output_row as u64 * (self.rows * self.size) as u64;
            for (texture, offset, row) in [
                (&self.output, 0, self.output_row),
                (&self.label, label_offset, self.label_row),
            ] {
                encoder.copy_texture_to_buffer(
                    wgpu::TexelCopyTextureInfo {
                        texture,
                        mip_level: 0,
                        origin: wgpu::Origin3d::ZERO,
                        aspect: wgpu::TextureAspect::All,
                    },
                    wgpu::TexelCopyBufferInfo {
                        buffer: staging,
                        layout: wgpu::TexelCopyBufferLayout {
                            offset,
                            bytes_per_row: Some(row),
                            rows_per_image: None,
                        },
                    },
                    extent,
                );
            }
            let submission = ctx.queue.submit([encoder.finish()]);
            let (tx, rx) = std::sync::mpsc::channel();
            staging.slice(..).map_async(wgpu::MapMode::Read, move |r| {
                let _ = tx.send(r);
            });
            Ok(Pending {
                slot,
                tiles: tiles.to_vec(),
                submission,
                mapped: rx,
            })
        })?;
        self.staging[slot].busy = true;
        self.next_slot = 1 - slot;
        Ok(pending)
    }

    fn upload(&self, ctx: &GpuContext, scenes: &[&Scene], tiles: &[usize]) {
        let n = scenes.len();
        let per_sample = self.hand_vertices + 2 * TUBE_VERTICES;
        let mut scene_bytes = vec![0u8; self.scene_stride as usize * n];
        let mut object_bytes = vec![0u8; self.object_stride as usize * n * OBJECTS];
        let mut vertex_bytes: Vec<u8> =
            Vec::with_capacity(n * per_sample * std::mem::size_of::<Vertex>());
        for (i, s) in scenes.iter().enumerate() {
            let u = self.scene_uniform(tiles[i], s);
            let at = i * self.scene_stride as usize;
            scene_bytes[at..at + std::mem::size_of::<SceneUniform>()]
                .copy_from_slice(bytemuck::bytes_of(&u));
            for (j, o) in self.object_uniforms(s).iter().enumerate() {
                let at = (i * OBJECTS + j) * self.object_stride as usize;
                object_bytes[at..at + std::mem::size_of::<ObjectUniform>()]
                    .copy_from_slice(bytemuck::bytes_of(o));
            }
            vertex_bytes.extend_from_slice(bytemuck::cast_slice(&s.mesh));
            if let (BackgroundKind::Photo, Some(rgba)) = (s.look.background.kind, &s.photo_rgba) {
                let (x, y) = self.tile(tiles[i]);
                ctx.queue.write_texture(
                    wgpu::TexelCopyTextureInfo {
                        texture: &self.photo,
                        mip_level: 0,
                        origin: wgpu::Origin3d {
                            x: x as u32,
                            y: y as u32,
                            z: 0,
                        },
                        aspect: wgpu::TextureAspect::All,
                    },
                    rgba,
                    wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(self.size as u32 * 4),
                        rows_per_image: None,
                    },
                    wgpu::Extent3d {
                        width: self.size as u32,
                        height: self.size as u32,
                        depth_or_array_layers: 1,
                    },
                );
            }
        }
        ctx.queue
            .write_buffer(&self.scene_uniforms, 0, &scene_bytes);
        ctx.queue
            .write_buffer(&self.object_uniforms, 0, &object_bytes);
        ctx.queue.write_buffer(&self.vertices, 0, &vertex_bytes);
    }

    fn encode_scene(&self, encoder: &mut wgpu::CommandEncoder, scenes: &[&Scene], tiles: &[usize]) {
        let clear = |view| {
            Some(wgpu::RenderPassColorAttachment {
                view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                    store: wgpu::StoreOp::Store,
                },
            })
        };
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("synth scene"),
            color_attachments: &[clear(&self.picture_view), clear(&self.label_view)],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &self.depth_view,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Discard,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
        let per_sample = (self.hand_vertices + 2 * TUBE_VERTICES) as i32;
        let vf = self.hand_vertices as i32;
        let t = self.size;
        for (i, s) in scenes.iter().enumerate() {
            let (x, y) = self.tile(tiles[i]);
            pass.set_viewport(x as f32, y as f32, t as f32, t as f32, 0.0, 1.0);
            pass.set_scissor_rect(x as u32, y as u32, t as u32, t as u32);
            pass.set_bind_group(
                0,
                &self.scene_group,
                &[(i as u64 * self.scene_stride) as u32],
            );
            // The background: a fill, then shapes or blobs.
            let bg = &s.look.background;
            pass.set_bind_group(1, &self.photo_group, &[]);
            pass.set_pipeline(&self.fills[bg.kind as usize]);
            pass.draw(0..3, 0..1);
            let items = bg.items.len().min(MAX_ITEMS) as u32;
            if items > 0 {
                let k = usize::from(bg.kind == BackgroundKind::Clutter);
                pass.set_pipeline(&self.items[k]);
                pass.draw(0..6, 0..items);
            }
            let object = |j: usize| ((i * OBJECTS + j) as u64 * self.object_stride) as u32;
            let base = i as i32 * per_sample;
            let (fine, tube) = match s.side {
                Side::Right => (self.fine_right.clone(), self.tube_right.clone()),
                Side::Left => (self.fine_left.clone(), self.tube_left.clone()),
            };
            pass.set_vertex_buffer(0, self.vertices.slice(..));
            // The hand first: what follows may only mark it hidden in the labels.
            pass.set_pipeline(&self.hand);
            pass.set_bind_group(1, &self.object_group, &[object(0)]);
            pass.draw_indexed(fine, base, 0..1);
            pass.set_pipeline(&self.arm);
            pass.set_bind_group(1, &self.object_group, &[object(1)]);
            pass.draw_indexed(tube.clone(), base + vf, 0..1);
            pass.set_pipeline(&self.object);
            if s.look.sleeve.is_some() {
                pass.set_bind_group(1, &self.object_group, &[object(2)]);
                pass.draw_indexed(tube, base + vf + TUBE_VERTICES as i32, 0..1);
            }
            pass.set_vertex_buffer(0, self.occluder_vertices.slice(..));
            let occluders = s
                .look
                .occluders
                .iter()
                .take(DISTRACTOR_SLOT - OCCLUDER_SLOT);
            for (j, o) in occluders.enumerate() {
                let (range, base) = self.occluder_ranges[o.kind].clone();
                pass.set_bind_group(1, &self.object_group, &[object(OCCLUDER_SLOT + j)]);
                pass.draw_indexed(range, base, 0..1);
            }
            for (j, d) in s.look.distractors.iter().take(MAX_DISTRACTORS).enumerate() {
                let (range, base) = self.occluder_ranges[d.part.mesh()].clone();
                pass.set_pipeline(match d.surface {
                    Surface::Skin(_) => &self.skin_object,
                    Surface::Material(_) => &self.object,
                });
                pass.set_bind_group(1, &self.object_group, &[object(DISTRACTOR_SLOT + j)]);
                pass.draw_indexed(range, base, 0..1);
            }
        }
    }

    fn encode_composite(&self, encoder: &mut wgpu::CommandEncoder, tiles: &[usize]) {
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("synth composite"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &self.output_view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: None,
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_pipeline(&self.composite);
        let t = self.size;
        for (i, &tile) in tiles.iter().enumerate() {
            let (x, y) = self.tile(tile);
            pass.set_viewport(x as f32, y as f32, t as f32, t as f32, 0.0, 1.0);
            pass.set_scissor_rect(x as u32, y as u32, t as u32, t as u32);
            pass.set_bind_group(
                0,
                &self.composite_group,
                &[(i as u64 * self.scene_stride) as u32],
            );
            pass.draw(0..3, 0..1);
        }
    }

    /// Waits for a submitted batch and reads it back.
    pub fn collect(&mut self, ctx: &GpuContext, pending: Pending) -> Result<Vec<Rendered>> {
        let slot = pending.slot;
        ctx.device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(pending.submission),
                timeout: None,
            })
            .map_err(|e| Error::Gpu {
                context: "waiting for a synthetic batch".into(),
                message: e.to_string(),
            })?;
        let mapped = pending.mapped.recv().map_err(|_| Error::Gpu {
            context: "reading a synthetic batch".into(),
            message: "map callback never ran".into(),
        });
        let staging = &self.staging[slot].buffer;
        let result = (|| {
            mapped?.map_err(|e| Error::Gpu {
                context: "mapping a synthetic batch".into(),
                message: e.to_string(),
            })?;
            let bytes = staging
                .slice(..)
                .get_mapped_range()
                .map_err(|e| Error::Gpu {
                    context: "reading a synthetic batch".into(),
                    message: e.to_string(),
                })?;
            let s = self.size;
            let label_offset = self.output_row as usize * self.rows * s;
            let mut out = Vec::with_capacity(pending.tiles.len());
            for &tile in &pending.tiles {
                let (x, y) = self.tile(tile);
                let mut rgb = Vec::with_capacity(s * s * 3);
                let mut depth = Vec::with_capacity(s * s);
                let mut mask = Vec::with_capacity(s * s);
                for r in 0..s {
                    let at = (y + r) * self.output_row as usize + x * 4;
                    for px in bytes[at..at + s * 4].chunks_exact(4) {
                        rgb.extend_from_slice(&px[..3]);
                    }
                    let at = label_offset + (y + r) * self.label_row as usize + x * 8;
                    let row: &[f32] = bytemuck::cast_slice(&bytes[at..at + s * 8]);
                    for px in row.chunks_exact(2) {
                        let z = px[0];
                        let hand = z > 0.0;
                        depth.push(if hand { z } else { 0.0 });
                        mask.push(match (hand, px[1] > 0.5) {
                            (true, true) => MASK_VISIBLE,
                            (true, false) => MASK_HIDDEN,
                            _ => 0,
                        });
                    }
                }
                out.push(Rendered { rgb, depth, mask });
            }
            drop(bytes);
            Ok(out)
        })();
        staging.unmap();
        self.staging[slot].busy = false;
        ctx.take_uncaptured("reading a synthetic batch")?;
        result
    }

    /// Renders `scenes` (any number), batch after batch.
    pub fn render(&mut self, ctx: &GpuContext, scenes: &[Scene]) -> Result<Vec<Rendered>> {
        let mut out = Vec::with_capacity(scenes.len());
        for chunk in scenes.chunks(self.batch) {
            let refs: Vec<&Scene> = chunk.iter().collect();
            let pending = self.submit(ctx, &refs)?;
            out.extend(self.collect(ctx, pending)?);
        }
        Ok(out)
    }
}
