// Max-pool backward (ops/pool_grad.rs), gather form, two passes.
//
// 1. max_pool2d_argmax: one invocation per output window finds the element the forward
//    (shaders/pool.wgsl) picked, with exactly its rule: start at the window's first in-bounds
//    element, replace when v > m or v is NaN (so the first maximum in row-major order wins, or the
//    last NaN). It stores the element's index within its plane.
// 2. max_pool2d_backward: one invocation per input row adds dy of the windows whose pick lies in
//    that row, in ascending (oy, ox) order; each row of dx has exactly one writer.
// Flat invocation index gid.x + gid.y * row (gpu::grid_1d).

struct Params {
    len: u32,
    row: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    kernel: u32,
    stride: u32,
    pad: u32,
    accumulate: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> argmax: array<u32>;

@compute @workgroup_size(256)
fn max_pool2d_argmax(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let ox = i % params.out_w;
    let t = i / params.out_w;
    let oy = t % params.out_h;
    let plane = t / params.out_h;
    let ys = i32(oy * params.stride) - i32(params.pad);
    let xs = i32(ox * params.stride) - i32(params.pad);
    let y0 = u32(max(ys, 0));
    let x0 = u32(max(xs, 0));
    let y1 = u32(min(ys + i32(params.kernel), i32(params.in_h)));
    let x1 = u32(min(xs + i32(params.kernel), i32(params.in_w)));
    let base = plane * params.in_h * params.in_w;
    var best = y0 * params.in_w + x0;
    var m = x[base + best];
    for (var yy = y0; yy < y1; yy++) {
        let r = yy * params.in_w;
        for (var xx = x0; xx < x1; xx++) {
            let v = x[base + r + xx];
            if v > m || v != v {
                m = v;
                best = r + xx;
            }
        }
    }
    argmax[i] = best;
}

@group(0) @binding(1) var<storage, read> picked: array<u32>;
@group(0) @binding(2) var<storage, read> dy: array<f32>;
@group(0) @binding(3) var<storage, read_write> dx: array<f32>;

// One invocation per input row (plane, iy): it owns that row of dx, clears it (overwrite mode),
// then walks the ≤ ⌈kernel/stride⌉ output rows whose windows cover iy and adds dy of every
// window whose pick lies in this row, in ascending (oy, ox) order.
@compute @workgroup_size(64)
fn max_pool2d_backward(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let iy = i % params.in_h;
    let plane = i / params.in_h;
    let w = params.in_w;
    let row = i * w;
    if params.accumulate == 0u {
        for (var ix = 0u; ix < w; ix++) {
            dx[row + ix] = 0.0;
        }
    }
    // Output rows oy with oy·stride − pad ≤ iy < oy·stride − pad + kernel:
    // oy ∈ [⌈(iy + pad + 1 − kernel)/stride⌉, ⌊(iy + pad)/stride⌋] ∩ [0, out_h).
    let ty = iy + params.pad;
    let k1 = params.kernel - 1u;
    let oy0 = select(0u, (ty - k1 + params.stride - 1u) / params.stride, ty >= k1);
    let oy1 = min(ty / params.stride + 1u, params.out_h);
    let first = iy * w;
    for (var oy = oy0; oy < oy1; oy++) {
        let r = (plane * params.out_h + oy) * params.out_w;
        for (var ox = 0u; ox < params.out_w; ox++) {
            // Unsigned: picks in earlier rows wrap around to large values.
            let col = picked[r + ox] - first;
            if col < w {
                dx[row + col] += dy[r + ox];
            }
        }
    }
}
