//! What one operation costs on the adapter, per SIMD lane: the cost model behind the kernels'
//! shapes (docs/performance.md, "What an operation costs on lavapipe").
//!
//! `cargo bench --bench driver_costs [-- FILTER]`. Every probe is a compute shader whose
//! invocations loop `ITERS` times over a body of independent operations of one kind (loads of
//! one memory space and addressing, stores, subgroup exchanges, FMAs on accumulators of some
//! number); the figure is the median time of 5 dispatches over the operations done, as core
//! nanoseconds per lane (wall time × cores / (invocations × ITERS × operations per body)), and as
//! a multiple of the register FMA's. An operation on a vec4 counts as 4.

use std::time::Instant;

use i2uv::GpuContext;
use wgpu::util::DeviceExt;

const INVOCATIONS: u32 = 64 * 256;
const ITERS: u32 = 2048;

const HEADER: &str = r#"
@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> buf: array<f32>;
@group(0) @binding(2) var<storage, read> buf4: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> out1: array<f32>;
@group(0) @binding(4) var<storage, read_write> out4: array<vec4<f32>>;
@group(0) @binding(5) var tex: texture_2d<f32>;
@group(0) @binding(6) var<uniform> ubo: array<vec4<f32>, 1024>;
struct P { iters: u32, mask: u32, pad0: u32, pad1: u32 }
var<private> acc: array<vec4<f32>, 128>;
var<workgroup> shared_mem: array<vec4<f32>, 1024>;
"#;

fn shader(body: &str) -> String {
    // The sums at the end keep every result alive; the store under an impossible condition keeps
    // the workgroup array from being folded away.
    let keep: String = (0..128).map(|k| format!("a0 += acc[{k}u]; ")).collect();
    format!(
        "{HEADER}
@compute @workgroup_size(32)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(subgroup_invocation_id) sl: u32) {{
    let g = gid.x;
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    var r = vec4<f32>(f32(g));
    if p.iters == 7u {{ shared_mem[g & 1023u] = r; }}
    for (var i = 0u; i < p.iters; i++) {{
{body}
    }}
    {keep}
    let s = a0 + a1 + a2 + a3;
    out1[g] = s.x + s.y + s.z + s.w;
}}"
    )
}

/// `count` lines of `acc[k] = fma(w, r, acc[k])` over the first `accumulators` vec4s.
fn fma_body(accumulators: usize, count: usize) -> String {
    let mut body = String::from("let w = r * 0.5;\n");
    for k in 0..count {
        body += &format!("acc[{0}u] = fma(w, r, acc[{0}u]);\n", k % accumulators);
    }
    body
}

struct Probe {
    name: &'static str,
    body: String,
    /// Lane operations per iteration of the body (a vec4 counts 4).
    ops: f64,
}

fn probes() -> Vec<Probe> {
    let p = |name, body: &str, ops| Probe {
        name,
        body: body.to_string(),
        ops,
    };
    vec![
        Probe {
            name: "fma, 8 vec4 accumulators (registers)",
            body: fma_body(8, 128),
            ops: 512.0,
        },
        Probe {
            name: "fma, 32 vec4 accumulators",
            body: fma_body(32, 128),
            ops: 512.0,
        },
        Probe {
            name: "fma, 128 vec4 accumulators (spilled)",
            body: fma_body(128, 128),
            ops: 512.0,
        },
        p(
            "storage load f32, own address per lane",
            "let o = (i * 64u + g) & 0xfffffu; a0.x += buf[o]; a1.x += buf[o ^ 1024u]; a2.x += buf[o ^ 2048u]; a3.x += buf[o ^ 4096u];",
            4.0,
        ),
        p(
            "storage load f32, one address for all lanes",
            "let o = (i * 64u) & 0xfffffu; a0.x += buf[o]; a1.x += buf[o ^ 1024u]; a2.x += buf[o ^ 2048u]; a3.x += buf[o ^ 4096u];",
            4.0,
        ),
        p(
            "storage load vec4, own address per lane",
            "let o = (i * 64u + g) & 0x3ffffu; a0 += buf4[o]; a1 += buf4[o ^ 1024u]; a2 += buf4[o ^ 2048u]; a3 += buf4[o ^ 4096u];",
            16.0,
        ),
        p(
            "storage store f32, own address per lane",
            "let o = (i * 64u + g) & 0xffffu; out1[o] = r.x; out1[o ^ 1024u] = r.y; out1[o ^ 2048u] = r.z; out1[o ^ 4096u] = r.w; r += 1.0;",
            4.0,
        ),
        p(
            "storage store vec4, own address per lane",
            "let o = (i * 64u + g) & 0x3fffu; out4[o] = r; out4[o ^ 1024u] = r; out4[o ^ 2048u] = r; out4[o ^ 4096u] = r; r += 1.0;",
            16.0,
        ),
        p(
            "workgroup load vec4, own address per lane",
            "let o = (i * 64u + g) & 1023u; a0 += shared_mem[o]; a1 += shared_mem[o ^ 1u]; a2 += shared_mem[o ^ 2u]; a3 += shared_mem[o ^ 4u];",
            16.0,
        ),
        p(
            "uniform load vec4, own address per lane",
            "let o = (i + g) & 1023u; a0 += ubo[o]; a1 += ubo[o ^ 1u]; a2 += ubo[o ^ 2u]; a3 += ubo[o ^ 4u];",
            16.0,
        ),
        p(
            "texture load rgba32float, own texel per lane",
            "let x = i32(g & 511u); let y = i32(i & 511u); a0 += textureLoad(tex, vec2<i32>(x, y), 0); a1 += textureLoad(tex, vec2<i32>(x ^ 1, y), 0); a2 += textureLoad(tex, vec2<i32>(x ^ 2, y), 0); a3 += textureLoad(tex, vec2<i32>(x ^ 4, y), 0);",
            16.0,
        ),
        p(
            "subgroupBroadcast vec4",
            "a0 += subgroupBroadcast(r + a0, 1u); a1 += subgroupBroadcast(r + a1, 2u); a2 += subgroupBroadcast(r + a2, 3u); a3 += subgroupBroadcast(r + a3, 5u);",
            16.0,
        ),
        p(
            "subgroupShuffle vec4",
            "a0 += subgroupShuffle(r + a0, (sl + 1u) & 7u); a1 += subgroupShuffle(r + a1, (sl + 2u) & 7u); a2 += subgroupShuffle(r + a2, (sl + 3u) & 7u); a3 += subgroupShuffle(r + a3, (sl + 5u) & 7u);",
            16.0,
        ),
        p(
            "u32 division, own divisor per lane",
            "let q = p.mask + i + (g & 3u); a0.x += f32((g + i) / q); a1.x += f32((g * 3u + i) / q); a2.x += f32((g + 7u * i) / q); a3.x += f32((g ^ i) / q);",
            4.0,
        ),
    ]
}

struct Resources {
    layout: wgpu::BindGroupLayout,
    bind_group: wgpu::BindGroup,
}

fn resources(ctx: &GpuContext) -> Resources {
    let dev = &ctx.device;
    let data: Vec<f32> = (0..1 << 20).map(|i| (i % 7) as f32 * 1e-3).collect();
    let init = |usage, bytes: &[u8]| {
        dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("driver_costs"),
            contents: bytes,
            usage,
        })
    };
    let params = init(
        wgpu::BufferUsages::UNIFORM,
        bytemuck::cast_slice(&[ITERS, 1023u32, 0, 0]),
    );
    let input = init(wgpu::BufferUsages::STORAGE, bytemuck::cast_slice(&data));
    let output = |size| {
        dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("driver_costs out"),
            size,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        })
    };
    let (out1, out4) = (output(1 << 18), output(1 << 18));
    let ubo = init(
        wgpu::BufferUsages::UNIFORM,
        bytemuck::cast_slice(&data[..4096]),
    );
    let size = wgpu::Extent3d {
        width: 512,
        height: 512,
        depth_or_array_layers: 1,
    };
    let texture = dev.create_texture(&wgpu::TextureDescriptor {
        label: Some("driver_costs texture"),
        size,
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    ctx.queue.write_texture(
        wgpu::TexelCopyTextureInfo {
            texture: &texture,
            mip_level: 0,
            origin: wgpu::Origin3d::ZERO,
            aspect: wgpu::TextureAspect::All,
        },
        bytemuck::cast_slice(&data[..512 * 512 * 4]),
        wgpu::TexelCopyBufferLayout {
            offset: 0,
            bytes_per_row: Some(512 * 16),
            rows_per_image: None,
        },
        size,
    );
    let view = texture.create_view(&Default::default());
    let entry = |binding, ty| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty,
        count: None,
    };
    let storage = |read_only| wgpu::BindingType::Buffer {
        ty: wgpu::BufferBindingType::Storage { read_only },
        has_dynamic_offset: false,
        min_binding_size: None,
    };
    let uniform = wgpu::BindingType::Buffer {
        ty: wgpu::BufferBindingType::Uniform,
        has_dynamic_offset: false,
        min_binding_size: None,
    };
    let layout = dev.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("driver_costs"),
        entries: &[
            entry(0, uniform),
            entry(1, storage(true)),
            entry(2, storage(true)),
            entry(3, storage(false)),
            entry(4, storage(false)),
            entry(
                5,
                wgpu::BindingType::Texture {
                    sample_type: wgpu::TextureSampleType::Float { filterable: false },
                    view_dimension: wgpu::TextureViewDimension::D2,
                    multisampled: false,
                },
            ),
            entry(6, uniform),
        ],
    });
    let bind_group = dev.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("driver_costs"),
        layout: &layout,
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: params.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: input.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 2,
                resource: input.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 3,
                resource: out1.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 4,
                resource: out4.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 5,
                resource: wgpu::BindingResource::TextureView(&view),
            },
            wgpu::BindGroupEntry {
                binding: 6,
                resource: ubo.as_entire_binding(),
            },
        ],
    });
    Resources { layout, bind_group }
}

/// Median seconds of 5 dispatches of `body` (after one that compiles it).
fn time_probe(ctx: &GpuContext, res: &Resources, body: &str) -> i2uv::Result<f64> {
    let dev = &ctx.device;
    let pipeline = ctx.scoped("building a probe", || {
        let module = dev.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("driver_costs probe"),
            source: wgpu::ShaderSource::Wgsl(shader(body).into()),
        });
        let layout = dev.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("driver_costs"),
            bind_group_layouts: &[Some(&res.layout)],
            immediate_size: 0,
        });
        Ok(
            dev.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some("driver_costs probe"),
                layout: Some(&layout),
                module: &module,
                entry_point: Some("main"),
                compilation_options: Default::default(),
                cache: None,
            }),
        )
    })?;
    let run = || -> i2uv::Result<f64> {
        let start = Instant::now();
        ctx.scoped("running a probe", || {
            let mut encoder = dev.create_command_encoder(&Default::default());
            {
                let mut pass = encoder.begin_compute_pass(&Default::default());
                pass.set_pipeline(&pipeline);
                pass.set_bind_group(0, &res.bind_group, &[]);
                pass.dispatch_workgroups(INVOCATIONS / 32, 1, 1);
            }
            ctx.queue.submit([encoder.finish()]);
            Ok(())
        })?;
        ctx.wait()?;
        Ok(start.elapsed().as_secs_f64())
    };
    run()?;
    let mut times = (0..5).map(|_| run()).collect::<i2uv::Result<Vec<f64>>>()?;
    times.sort_by(f64::total_cmp);
    Ok(times[2])
}

fn main() {
    let ctx = GpuContext::new()
        .unwrap_or_else(|e| panic!("the driver probes need a GPU adapter (lavapipe will do): {e}"));
    let filter = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with('-'))
        .unwrap_or_default();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
    println!("adapter: {} ({})", ctx.info.name, ctx.info.driver_info);
    println!("core ns per lane operation ({cores} cores; a vec4 operation counts 4 lanes' worth)");
    let res = resources(&ctx);
    let mut fma = None;
    for probe in probes() {
        // The register FMA (the first probe) always runs: it is the unit.
        if fma.is_some() && !probe.name.contains(filter.as_str()) {
            continue;
        }
        let seconds = time_probe(&ctx, &res, &probe.body)
            .unwrap_or_else(|e| panic!("probe '{}': {e}", probe.name));
        let lane_ops = INVOCATIONS as f64 * ITERS as f64 * probe.ops;
        let ns = seconds * cores * 1e9 / lane_ops;
        let base = *fma.get_or_insert(ns);
        println!(
            "{:46} {:7.3} ns  {:6.1}× a register FMA",
            probe.name,
            ns,
            ns / base
        );
    }
}
