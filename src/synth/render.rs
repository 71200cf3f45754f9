//! The offscreen renderer: many samples per submission, one readback per batch.
//!
//! Samples are tiles of an atlas (`cols × rows` tiles of S × S pixels). Per batch, one command
//! buffer with three render passes:
//! 1. scene (S tiles, 4× multisampled `rgba8unorm-srgb` + depth, resolved): hand and forearm
//!    (skin, back faces culled), sleeve and occluders (both sides drawn); the resolved alpha is
//!    the foreground's coverage, its colour premultiplied by it;
//! 2. labels (S tiles, `rg32float` + depth): the hand writes (Z, 1), then the forearm, sleeve
//!    and occluders write only the second channel (0) where they are in front of it; so the first
//!    channel is the hand's amodal depth and the second its visibility;
//! 3. composite (S tiles, `rgba8unorm`): background, resolve, grade, noise (see the shader);
//!
//! then both S-atlases are copied into one mappable buffer. Two such buffers alternate, so the
//! CPU reads batch k while batch k + 1 renders ([`Renderer::submit`] / [`Renderer::collect`]).

use std::num::NonZeroU64;

use crate::error::{Error, Result};
use crate::gpu::shaders;
use crate::gpu::GpuContext;
use crate::hand::Side;
use crate::synth::assets::{Assets, Vertex, TUBE_VERTICES};
use crate::synth::scene::{BackgroundKind, Scene, FAR, MAX_ITEMS, NEAR};
use crate::synth::{MASK_HIDDEN, MASK_VISIBLE};

const SCENE_SHADER: &str = "synth_scene.wgsl";
const COMPOSITE_SHADER: &str = "synth_composite.wgsl";
/// Object slots per sample: hand, forearm, sleeve and up to three occluders.
const OBJECTS: usize = 6;
const SCENE_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
const OUTPUT_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const LABEL_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rg32Float;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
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

impl Default for SceneUniform {
    fn default() -> Self {
        bytemuck::Zeroable::zeroed()
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct ObjectUniform {
    model: [[f32; 4]; 4],
    normal: [[f32; 4]; 4],
    albedo: [f32; 4],
    albedo2: [f32; 4],
    extra: [f32; 4],
    material: [f32; 4],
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
    count: usize,
    submission: wgpu::SubmissionIndex,
    mapped: std::sync::mpsc::Receiver<std::result::Result<(), wgpu::BufferAsyncError>>,
}

pub struct Renderer {
    pub size: usize,
    /// Samples per pixel of the scene pass (1 or 4).
    pub msaa: u32,
    /// Samples per submission.
    pub batch: usize,
    cols: usize,
    rows: usize,
    hand_vertices: usize,
    scene_stride: u64,
    object_stride: u64,
    skin: wgpu::RenderPipeline,
    object: wgpu::RenderPipeline,
    label_hand: wgpu::RenderPipeline,
    label_arm: wgpu::RenderPipeline,
    label_object: wgpu::RenderPipeline,
    composite_module: wgpu::ShaderModule,
    composite_layout: wgpu::PipelineLayout,
    /// Composite pipelines by (background kind, soft), built on first use.
    composite: Vec<Option<wgpu::RenderPipeline>>,
    scene_group: wgpu::BindGroup,
    object_group: wgpu::BindGroup,
    composite_group: wgpu::BindGroup,
    scene_uniforms: wgpu::Buffer,
    object_uniforms: wgpu::Buffer,
    vertices: wgpu::Buffer,
    occluder_vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    /// The multisampled colour target (resolved into `scene_view`), when multisampling.
    scene_samples: Option<wgpu::TextureView>,
    scene_view: wgpu::TextureView,
    scene_depth: wgpu::TextureView,
    label: wgpu::Texture,
    label_view: wgpu::TextureView,
    label_depth: wgpu::TextureView,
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
    crate::gpu::pipeline::validate_wgsl(file, source)?;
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
    samples: u32,
) -> wgpu::Texture {
    ctx.device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width: w as u32,
            height: h as u32,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: samples,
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

struct MeshPipeline<'a> {
    fragment: &'a str,
    format: wgpu::TextureFormat,
    cull: bool,
    writes: wgpu::ColorWrites,
    samples: u32,
}

impl Renderer {
    /// A renderer for S = `size`, `msaa` (1 or 4) samples per pixel, up to `batch` samples per
    /// submission (fewer if the atlas would exceed the adapter's texture size).
    pub fn new(
        ctx: &GpuContext,
        assets: &Assets,
        size: usize,
        msaa: u32,
        batch: usize,
    ) -> Result<Self> {
        if size == 0 || batch == 0 || !(msaa == 1 || msaa == 4) {
            return Err(Error::InvalidArgument(format!(
                "renderer: size {size} and batch {batch} must be positive, multisampling {msaa} 1 or 4"
            )));
        }
        let max = ctx.limits.max_texture_dimension_2d as usize;
        let max_cols = max / size;
        if max_cols == 0 {
            return Err(Error::InvalidArgument(format!(
                "a {size}-pixel tile exceeds the adapter's {max}-pixel textures"
            )));
        }
        let mut cols = (batch as f64).sqrt().ceil() as usize;
        cols = cols.clamp(1, max_cols);
        let rows = batch.div_ceil(cols).min(max_cols);
        let batch = batch.min(cols * rows);
        let (aw, ah) = (cols * size, rows * size);
        let hand_vertices = assets.fine.vertex_count();
        let per_sample = hand_vertices + 2 * TUBE_VERTICES;
        let align_u = ctx.limits.min_uniform_buffer_offset_alignment.max(16) as u64;
        let scene_stride = align(std::mem::size_of::<SceneUniform>() as u64, align_u);
        let object_stride = align(std::mem::size_of::<ObjectUniform>() as u64, align_u);
        ctx.scoped("building the synthetic-data renderer", || {
            let device = &ctx.device;
            let scene_module = module(ctx, SCENE_SHADER)?;
            let composite_module = module(ctx, COMPOSITE_SHADER)?;
            let scene_size = std::mem::size_of::<SceneUniform>() as u64;
            let object_size = std::mem::size_of::<ObjectUniform>() as u64;
            let scene_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some("synth scene"),
                entries: &[uniform_entry(0, scene_size)],
            });
            let object_layout =
                device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                    label: Some("synth object"),
                    entries: &[uniform_entry(0, object_size)],
                });
            let composite_layout =
                device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                    label: Some("synth composite"),
                    entries: &[
                        uniform_entry(0, scene_size),
                        texture_entry(1),
                        texture_entry(2),
                    ],
                });
            let mesh_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("synth mesh"),
                bind_group_layouts: &[Some(&scene_layout), Some(&object_layout)],
                immediate_size: 0,
            });
            let composite_pipeline_layout =
                device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some("synth composite"),
                    bind_group_layouts: &[Some(&composite_layout)],
                    immediate_size: 0,
                });
            let mesh_pipeline = |p: MeshPipeline| {
                device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                    label: Some(p.fragment),
                    layout: Some(&mesh_layout),
                    vertex: wgpu::VertexState {
                        module: &scene_module,
                        entry_point: Some("vs_mesh"),
                        compilation_options: Default::default(),
                        buffers: &[Some(wgpu::VertexBufferLayout {
                            array_stride: std::mem::size_of::<Vertex>() as u64,
                            step_mode: wgpu::VertexStepMode::Vertex,
                            attributes: &VERTEX_ATTRIBUTES,
                        })],
                    },
                    primitive: wgpu::PrimitiveState {
                        topology: wgpu::PrimitiveTopology::TriangleList,
                        front_face: wgpu::FrontFace::Ccw,
                        cull_mode: p.cull.then_some(wgpu::Face::Back),
                        ..Default::default()
                    },
                    depth_stencil: Some(wgpu::DepthStencilState {
                        format: DEPTH_FORMAT,
                        depth_write_enabled: Some(true),
                        depth_compare: Some(wgpu::CompareFunction::Less),
                        stencil: Default::default(),
                        bias: Default::default(),
                    }),
                    multisample: wgpu::MultisampleState {
                        count: p.samples,
                        ..Default::default()
                    },
                    fragment: Some(wgpu::FragmentState {
                        module: &scene_module,
                        entry_point: Some(p.fragment),
                        compilation_options: Default::default(),
                        targets: &[Some(wgpu::ColorTargetState {
                            format: p.format,
                            blend: None,
                            write_mask: p.writes,
                        })],
                    }),
                    multiview_mask: None,
                    cache: None,
                })
            };
            let all = wgpu::ColorWrites::ALL;
            let green = wgpu::ColorWrites::GREEN;
            let skin = mesh_pipeline(MeshPipeline {
                fragment: "fs_skin",
                format: SCENE_FORMAT,
                cull: true,
                writes: all,
                samples: msaa,
            });
            let object = mesh_pipeline(MeshPipeline {
                fragment: "fs_object",
                format: SCENE_FORMAT,
                cull: false,
                writes: all,
                samples: msaa,
            });
            let label_hand = mesh_pipeline(MeshPipeline {
                fragment: "fs_label_hand",
                format: LABEL_FORMAT,
                cull: true,
                writes: all,
                samples: 1,
            });
            let label_arm = mesh_pipeline(MeshPipeline {
                fragment: "fs_label_other",
                format: LABEL_FORMAT,
                cull: true,
                writes: green,
                samples: 1,
            });
            let label_object = mesh_pipeline(MeshPipeline {
                fragment: "fs_label_other",
                format: LABEL_FORMAT,
                cull: false,
                writes: green,
                samples: 1,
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
            let scene_uniforms = buffer("synth scene uniforms", scene_stride * batch as u64, uniform);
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
            ctx.queue.write_buffer(&occluder_vertices, 0, occluder_bytes);
            let index_bytes: &[u8] = bytemuck::cast_slice(&assets.indices);
            let indices = buffer(
                "synth indices",
                index_bytes.len() as u64,
                wgpu::BufferUsages::INDEX | wgpu::BufferUsages::COPY_DST,
            );
            ctx.queue.write_buffer(&indices, 0, index_bytes);

            let attach = wgpu::TextureUsages::RENDER_ATTACHMENT;
            let scene_tex = texture(
                ctx,
                "synth scene colour",
                aw,
                ah,
                SCENE_FORMAT,
                attach | wgpu::TextureUsages::TEXTURE_BINDING,
                1,
            );
            let scene_msaa = (msaa > 1).then(|| {
                texture(
                    ctx,
                    "synth scene samples",
                    aw,
                    ah,
                    SCENE_FORMAT,
                    attach,
                    msaa,
                )
            });
            let scene_depth = texture(ctx, "synth scene depth", aw, ah, DEPTH_FORMAT, attach, msaa);
            let label = texture(
                ctx,
                "synth labels",
                aw,
                ah,
                LABEL_FORMAT,
                attach | wgpu::TextureUsages::COPY_SRC,
                1,
            );
            let label_depth = texture(ctx, "synth label depth", aw, ah, DEPTH_FORMAT, attach, 1);
            let output = texture(
                ctx,
                "synth output",
                aw,
                ah,
                OUTPUT_FORMAT,
                attach | wgpu::TextureUsages::COPY_SRC,
                1,
            );
            let photo = texture(
                ctx,
                "synth photos",
                aw,
                ah,
                SCENE_FORMAT,
                wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                1,
            );
            let view = |t: &wgpu::Texture| t.create_view(&Default::default());
            let scene_view = view(&scene_tex);
            let photo_view = view(&photo);
            let scene_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("synth scene"),
                layout: &scene_layout,
                entries: &[wgpu::BindGroupEntry {
                    binding: 0,
                    resource: binding(&scene_uniforms, scene_size),
                }],
            });
            let object_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("synth object"),
                layout: &object_layout,
                entries: &[wgpu::BindGroupEntry {
                    binding: 0,
                    resource: binding(&object_uniforms, object_size),
                }],
            });
            let composite_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("synth composite"),
                layout: &composite_layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: binding(&scene_uniforms, scene_size),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::TextureView(&scene_view),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: wgpu::BindingResource::TextureView(&photo_view),
                    },
                ],
            });
            let output_row = align((aw * 4) as u64, 256) as u32;
            let label_row = align((aw * 8) as u64, 256) as u32;
            let staging_size = (output_row as u64 + label_row as u64) * ah as u64;
            let staging = [0, 1].map(|i| Staging {
                buffer: buffer(
                    if i == 0 {
                        "synth readback 0"
                    } else {
                        "synth readback 1"
                    },
                    staging_size,
                    wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                ),
                busy: false,
            });
            Ok(Self {
                size,
                msaa,
                batch,
                cols,
                rows,
                hand_vertices,
                scene_stride,
                object_stride,
                skin,
                object,
                label_hand,
                label_arm,
                label_object,
                composite_module,
                composite_layout: composite_pipeline_layout,
                composite: (0..12).map(|_| None).collect(),
                scene_group,
                object_group,
                composite_group,
                scene_uniforms,
                object_uniforms,
                vertices,
                occluder_vertices,
                indices,
                scene_samples: scene_msaa.as_ref().map(view),
                scene_view,
                scene_depth: view(&scene_depth),
                label_view: view(&label),
                label,
                label_depth: view(&label_depth),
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

    fn composite_index(scene: &Scene) -> usize {
        2 * scene.look.background.kind as usize + scene.look.grade.soft as usize
    }

    /// Builds the composite pipelines `scenes` need.
    fn prepare_composite(&mut self, ctx: &GpuContext, scenes: &[&Scene]) -> Result<()> {
        for s in scenes {
            let k = Self::composite_index(s);
            if self.composite[k].is_some() {
                continue;
            }
            let constants = [("KIND", (k / 2) as f64), ("SOFT", (k % 2) as f64)];
            let options = wgpu::PipelineCompilationOptions {
                constants: &constants,
                zero_initialize_workgroup_memory: false,
            };
            let pipeline = ctx.scoped("building a synthetic-data composite pipeline", || {
                Ok(ctx
                    .device
                    .create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                        label: Some("fs_composite"),
                        layout: Some(&self.composite_layout),
                        vertex: wgpu::VertexState {
                            module: &self.composite_module,
                            entry_point: Some("vs_fullscreen"),
                            compilation_options: Default::default(),
                            buffers: &[],
                        },
                        primitive: Default::default(),
                        depth_stencil: None,
                        multisample: Default::default(),
                        fragment: Some(wgpu::FragmentState {
                            module: &self.composite_module,
                            entry_point: Some("fs_composite"),
                            compilation_options: options,
                            targets: &[Some(OUTPUT_FORMAT.into())],
                        }),
                        multiview_mask: None,
                        cache: None,
                    }))
            })?;
            self.composite[k] = Some(pipeline);
        }
        Ok(())
    }

    fn tile(&self, i: usize) -> (usize, usize) {
        ((i % self.cols) * self.size, (i / self.cols) * self.size)
    }

    fn scene_uniform(&self, i: usize, scene: &Scene) -> SceneUniform {
        let s = self.size as f32;
        let (x, y) = self.tile(i);
        let l = &scene.look;
        let mut light_dir = [[0.0; 4]; 3];
        let mut light_col = [[0.0; 4]; 3];
        for (k, light) in l.lights.iter().take(3).enumerate() {
            light_dir[k] = v4(light.dir, 0.0);
            light_col[k] = v4(light.colour, 0.0);
        }
        let bg = &l.background;
        let g = &l.grade;
        let m = g.matrix();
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
            frame: [s, self.msaa as f32, NEAR, FAR],
            tile: [x as f32, y as f32, 0.0, 0.0],
            ambient_up: v4(l.ambient[0], 0.0),
            ambient_down: v4(l.ambient[1], 0.0),
            light_dir,
            light_col,
            bg: [bg.kind.code(), bg.params[0], bg.params[1], 0.0],
            bg_params: bg.params,
            palette: bg.palette.map(|c| v4(c, 0.0)),
            grade: m.map(|r| v4(r, 0.0)),
            tone: [g.gain, g.contrast, g.gamma, g.noise],
            post: [if g.soft { 1.0 } else { 0.0 }, g.vignette, 0.0, 0.0],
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
        let skin = &l.skin;
        let hand = ObjectUniform {
            model: IDENTITY,
            normal: IDENTITY,
            albedo: v4(skin.albedo, 0.0),
            albedo2: v4(skin.palm, 0.0),
            extra: v4(skin.nail, 0.0),
            material: [skin.specular, skin.shininess, skin.wrap, 0.0],
        };
        let material = |m: &crate::synth::scene::Material, model, normal| ObjectUniform {
            model,
            normal,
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
        for (j, o) in l.occluders.iter().take(OBJECTS - 3).enumerate() {
            out[3 + j] = material(&o.material, o.model, o.normal);
        }
        out
    }

    /// Uploads and submits one batch (at most [`Renderer::batch`] scenes).
    pub fn submit(&mut self, ctx: &GpuContext, scenes: &[&Scene]) -> Result<Pending> {
        let n = scenes.len();
        if n == 0 || n > self.batch {
            return Err(Error::InvalidArgument(format!(
                "a render batch holds 1..={} scenes, {n} given",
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
        self.prepare_composite(ctx, scenes)?;
        ctx.scoped("rendering synthetic samples", || {
            let mut scene_bytes = vec![0u8; self.scene_stride as usize * n];
            let mut object_bytes = vec![0u8; self.object_stride as usize * n * OBJECTS];
            let mut vertex_bytes: Vec<u8> =
                Vec::with_capacity(n * per_sample * std::mem::size_of::<Vertex>());
            for (i, s) in scenes.iter().enumerate() {
                let u = self.scene_uniform(i, s);
                let at = i * self.scene_stride as usize;
                scene_bytes[at..at + std::mem::size_of::<SceneUniform>()]
                    .copy_from_slice(bytemuck::bytes_of(&u));
                for (j, o) in self.object_uniforms(s).iter().enumerate() {
                    let at = (i * OBJECTS + j) * self.object_stride as usize;
                    object_bytes[at..at + std::mem::size_of::<ObjectUniform>()]
                        .copy_from_slice(bytemuck::bytes_of(o));
                }
                vertex_bytes.extend_from_slice(bytemuck::cast_slice(&s.mesh));
                if let (BackgroundKind::Photo, Some(rgba)) =
                    (s.look.background.kind, &s.photo_rgba)
                {
                    let (x, y) = self.tile(i);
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
            ctx.queue.write_buffer(&self.scene_uniforms, 0, &scene_bytes);
            ctx.queue.write_buffer(&self.object_uniforms, 0, &object_bytes);
            ctx.queue.write_buffer(&self.vertices, 0, &vertex_bytes);

            let mut encoder = ctx
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("synth batch"),
                });
            let skip = std::env::var("I2UV_SYNTH_SKIP").unwrap_or_default();
            if !skip.contains("scene") { self.encode_meshes(&mut encoder, scenes, false); }
            if !skip.contains("labels") { self.encode_meshes(&mut encoder, scenes, true); }
            if !skip.contains("composite") {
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
                for (i, scene) in scenes.iter().enumerate() {
                    if let Some(p) = &self.composite[Self::composite_index(scene)] {
                        pass.set_pipeline(p);
                    }
                    let (x, y) = self.tile(i);
                    let s = self.size as f32;
                    pass.set_viewport(x as f32, y as f32, s, s, 0.0, 1.0);
                    pass.set_scissor_rect(x as u32, y as u32, self.size as u32, self.size as u32);
                    pass.set_bind_group(
                        0,
                        &self.composite_group,
                        &[(i as u64 * self.scene_stride) as u32],
                    );
                    pass.draw(0..3, 0..1);
                }
            }
            let rows_used = n.div_ceil(self.cols);
            let height = (rows_used * self.size) as u32;
            let width = (self.cols * self.size) as u32;
            let staging = &self.staging[slot].buffer;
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
                    wgpu::Extent3d {
                        width,
                        height,
                        depth_or_array_layers: 1,
                    },
                );
            }
            let submission = ctx.queue.submit([encoder.finish()]);
            let (tx, rx) = std::sync::mpsc::channel();
            staging.slice(..).map_async(wgpu::MapMode::Read, move |r| {
                let _ = tx.send(r);
            });
            Ok(Pending {
                slot,
                count: n,
                submission,
                mapped: rx,
            })
        })
        .inspect(|_| {
            self.staging[slot].busy = true;
            self.next_slot = 1 - slot;
        })
    }

    fn encode_meshes(&self, encoder: &mut wgpu::CommandEncoder, scenes: &[&Scene], labels: bool) {
        let (colour, resolve, depth) = match (&self.scene_samples, labels) {
            (_, true) => (&self.label_view, None, &self.label_depth),
            (Some(samples), false) => (samples, Some(&self.scene_view), &self.scene_depth),
            (None, false) => (&self.scene_view, None, &self.scene_depth),
        };
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some(if labels { "synth labels" } else { "synth scene" }),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: colour,
                depth_slice: None,
                resolve_target: resolve,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                    store: if resolve.is_some() {
                        wgpu::StoreOp::Discard
                    } else {
                        wgpu::StoreOp::Store
                    },
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: depth,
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
        for (i, s) in scenes.iter().enumerate() {
            let (x, y) = self.tile(i);
            let t = self.size;
            pass.set_viewport(x as f32, y as f32, t as f32, t as f32, 0.0, 1.0);
            pass.set_scissor_rect(x as u32, y as u32, t as u32, t as u32);
            pass.set_bind_group(0, &self.scene_group, &[(i as u64 * self.scene_stride) as u32]);
            let object = |j: usize| ((i * OBJECTS + j) as u64 * self.object_stride) as u32;
            let base = i as i32 * per_sample;
            let (fine, tube) = match s.side {
                Side::Right => (self.fine_right.clone(), self.tube_right.clone()),
                Side::Left => (self.fine_left.clone(), self.tube_left.clone()),
            };
            pass.set_vertex_buffer(0, self.vertices.slice(..));
            // The hand first: in the label pass, what follows may only hide it.
            pass.set_pipeline(if labels { &self.label_hand } else { &self.skin });
            pass.set_bind_group(1, &self.object_group, &[object(0)]);
            pass.draw_indexed(fine, base, 0..1);
            pass.set_pipeline(if labels { &self.label_arm } else { &self.skin });
            pass.set_bind_group(1, &self.object_group, &[object(1)]);
            pass.draw_indexed(tube.clone(), base + vf, 0..1);
            pass.set_pipeline(if labels {
                &self.label_object
            } else {
                &self.object
            });
            if s.look.sleeve.is_some() {
                pass.set_bind_group(1, &self.object_group, &[object(2)]);
                pass.draw_indexed(tube, base + vf + TUBE_VERTICES as i32, 0..1);
            }
            if !s.look.occluders.is_empty() {
                pass.set_vertex_buffer(0, self.occluder_vertices.slice(..));
                for (j, o) in s.look.occluders.iter().take(OBJECTS - 3).enumerate() {
                    let (range, base) = self.occluder_ranges[o.kind].clone();
                    pass.set_bind_group(1, &self.object_group, &[object(3 + j)]);
                    pass.draw_indexed(range, base, 0..1);
                }
            }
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
            let bytes = staging.slice(..).get_mapped_range().map_err(|e| Error::Gpu {
                context: "reading a synthetic batch".into(),
                message: e.to_string(),
            })?;
            let s = self.size;
            let label_offset = self.output_row as usize * self.rows * s;
            let mut out = Vec::with_capacity(pending.count);
            for i in 0..pending.count {
                let (x, y) = self.tile(i);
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
