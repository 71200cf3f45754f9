// The parameter block and bindings of the vectorised conv kernels (conv2d.wgsl,
// conv2d_winograd.wgsl), included by `// #include`; mirrored by `Params` in ops/conv2d.rs.

struct Params {
    h: u32,
    w: u32,
    oh: u32,
    ow: u32,
    cin: u32,
    cout: u32,
    n: u32,
    c0: u32,
    c1: u32,
    c2: u32,
    // Runs of 8 columns per output row, blocks of output rows per image (U rows for
    // conv2d.wgsl, 2 for the Winograd kernel), pixel groups in all (padded to a multiple of 8
    // where the lanes of a subgroup share weight loads).
    cols: u32,
    blocks: u32,
    groups: u32,
    // groups * output-channel blocks.
    invocations: u32,
    // Invocations per row of the dispatch grid (gpu::grid_1d).
    row: u32,
    // Offset of the shift vectors in `epi` (in vec4s); the scales start at 0.
    shift_at: u32,
    // The epilogue at run time, read by the Winograd and pointwise kernels (conv2d.wgsl
    // compiles it in as ACT and RES): 0 no activation, 1 ReLU, 2 sigmoid; 1: add the residual.
    act: u32,
    res: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> wt: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> epi: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> x0: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> x1: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> x2: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read> res: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> out: array<vec4<f32>>;
