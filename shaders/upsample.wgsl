// Bilinear ×2 upsampling, align_corners=True (ops/upsample.rs).
//
// Along an axis n_in → n_out, output d samples source coordinate d·(n_in − 1)/(n_out − 1), i.e.
// blends input pixels g = ⌊that⌋ and g + 1. The outputs that share one g form a contiguous run
// [lo(g), lo(g + 1)) of 1 to 3 indices, so one invocation per input cell (g_y, g_x) loads its
// four corners once and writes every output of the cell: about one load per output, and all
// index arithmetic in exact integers. Invocation i = gid.x + gid.y * row (gpu::grid_1d) is the
// flat index of the cell in [N·C, H, W].

struct Params {
    len: u32,
    row: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;

// First output index whose source coordinate is ≥ g: ⌈g·(n_out − 1)/(n_in − 1)⌉ (0 for n_in = 1).
fn first_output(g: u32, n_in: u32, n_out: u32) -> u32 {
    if n_in == 1u {
        return select(n_out, 0u, g == 0u);
    }
    let num = g * (n_out - 1u);
    return (num + n_in - 2u) / (n_in - 1u);
}

// The outputs [lo, hi) of cell g along an axis, and the fraction numerator base g·(n_out − 1).
struct Run {
    lo: u32,
    hi: u32,
}

fn run_of(g: u32, n_in: u32, n_out: u32) -> Run {
    return Run(first_output(g, n_in, n_out), min(first_output(g + 1u, n_in, n_out), n_out));
}

// Weight of pixel g + 1 for output d of cell g: (d·(n_in − 1) − g·(n_out − 1)) / (n_out − 1).
fn frac(d: u32, g: u32, n_in: u32, n_out: u32) -> f32 {
    let den = max(n_out - 1u, 1u);
    return f32(d * (n_in - 1u) - g * (n_out - 1u)) / f32(den);
}

@compute @workgroup_size(256)
fn upsample_bilinear2x(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let gx = i % params.in_w;
    let t = i / params.in_w;
    let gy = t % params.in_h;
    let plane = t / params.in_h;
    let gx1 = min(gx + 1u, params.in_w - 1u);
    let gy1 = min(gy + 1u, params.in_h - 1u);
    let r0 = (plane * params.in_h + gy) * params.in_w;
    let r1 = (plane * params.in_h + gy1) * params.in_w;
    let a = x[r0 + gx];
    let b = x[r0 + gx1];
    let c = x[r1 + gx];
    let d = x[r1 + gx1];
    let ry = run_of(gy, params.in_h, params.out_h);
    let rx = run_of(gx, params.in_w, params.out_w);
    for (var oy = ry.lo; oy < ry.hi; oy++) {
        let wy = frac(oy, gy, params.in_h, params.out_h);
        let left = mix(a, c, wy);
        let right = mix(b, d, wy);
        let o = (plane * params.out_h + oy) * params.out_w;
        for (var ox = rx.lo; ox < rx.hi; ox++) {
            y[o + ox] = mix(left, right, frac(ox, gx, params.in_w, params.out_w));
        }
    }
}
