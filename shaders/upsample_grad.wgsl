// Backward of bilinear ×2 upsampling, align_corners=True (ops/upsample_grad.rs).
//
// Along an axis n_in → n_out, output d reads input pixel g with the hat weight
// max(0, den − |d·(n_in − 1) − g·(n_out − 1)|) / den, den = n_out − 1 (1 when n_out = 1, where
// n_in = 1 and the weight is 1), in exact integers up to the final division. The outputs that read
// g are those with source coordinate in (g − 1, g + 1): [first_output(g − 1), first_output(g + 1)).
//
// Gather: invocation i = gid.x + gid.y * row (gpu::grid_1d) owns input pixels
// (plane, gy, 4·bx .. 4·bx + 3), i = (plane · in_h + gy) · blocks_w + bx, and sums over the window
// of outputs they read, rows then columns in increasing order: deterministic, no atomics.

struct Params {
    len: u32,
    row: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    blocks_w: u32,
    accumulate: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> grad_y: array<f32>;
@group(0) @binding(2) var<storage, read_write> grad_x: array<f32>;

// First output index whose source coordinate is ≥ g: ⌈g·(n_out − 1)/(n_in − 1)⌉ (0 for n_in = 1).
fn first_output(g: u32, n_in: u32, n_out: u32) -> u32 {
    if n_in == 1u {
        return select(n_out, 0u, g == 0u);
    }
    return (g * (n_out - 1u) + n_in - 2u) / (n_in - 1u);
}

// First output reading pixel g (source coordinate > g − 1; ≥ is harmless: its weight is 0).
fn lo_of(g: u32, n_in: u32, n_out: u32) -> u32 {
    if g == 0u {
        return 0u;
    }
    return first_output(g - 1u, n_in, n_out);
}

fn hi_of(g: u32, n_in: u32, n_out: u32) -> u32 {
    return min(first_output(g + 1u, n_in, n_out), n_out);
}

@compute @workgroup_size(64)
fn upsample_bilinear2x_backward(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let bx = i % params.blocks_w;
    let t = i / params.blocks_w;
    let gy = t % params.in_h;
    let plane = t / params.in_h;
    let gx0 = 4u * bx;
    let gx_last = min(gx0 + 3u, params.in_w - 1u);

    let den_y = i32(max(params.out_h - 1u, 1u));
    let den_x = i32(max(params.out_w - 1u, 1u));
    let inv_y = 1.0 / f32(den_y);
    let inv_x = 1.0 / f32(den_x);
    let step_y = i32(params.in_h - 1u);
    let step_x = i32(params.in_w - 1u);
    let cy = i32(gy) * i32(params.out_h - 1u);
    // g·(n_out − 1) for the four pixels of the block.
    let cx = (vec4<i32>(i32(gx0)) + vec4<i32>(0, 1, 2, 3)) * i32(params.out_w - 1u);

    let y_lo = lo_of(gy, params.in_h, params.out_h);
    let y_hi = hi_of(gy, params.in_h, params.out_h);
    let x_lo = lo_of(gx0, params.in_w, params.out_w);
    let x_hi = hi_of(gx_last, params.in_w, params.out_w);

    var acc = vec4<f32>(0.0);
    for (var oy = y_lo; oy < y_hi; oy++) {
        let wy = f32(max(den_y - abs(i32(oy) * step_y - cy), 0)) * inv_y;
        let o = (plane * params.out_h + oy) * params.out_w;
        var racc = vec4<f32>(0.0);
        for (var ox = x_lo; ox < x_hi; ox++) {
            let num = abs(vec4<i32>(i32(ox) * step_x) - cx);
            let wx = vec4<f32>(max(vec4<i32>(den_x) - num, vec4<i32>(0))) * inv_x;
            racc += wx * grad_y[o + ox];
        }
        acc += wy * racc;
    }

    let base = (plane * params.in_h + gy) * params.in_w;
    let count = gx_last + 1u - gx0;
    for (var k = 0u; k < count; k++) {
        let at = base + gx0 + k;
        if params.accumulate != 0u {
            grad_x[at] = grad_x[at] + acc[k];
        } else {
            grad_x[at] = acc[k];
        }
    }
}
